"""``python -m hyq_cosim.simulate``: run a scenario (the full co-simulation) or a bare-model test gait.

Examples::

    python -m hyq_cosim.simulate --scenario flat-0.5 --out runs/flat-0.5
    python -m hyq_cosim.simulate --scenario cobblestones-0.5 --actuators ideal --params learned.toml --out runs/x
    python -m hyq_cosim.simulate --gait sine-trot --terrain cobblestones --seed 3 --duration 10 --out runs/trot

With ``--scenario`` (the default mode) the Exudyn robot, the actuator FMUs and the compiled RCF run
together; the metrics table is printed and ``summary.json``, figures (trunk speed, footfall, joint
torques, chamber pressures, foot trajectories) and ``animation.gif`` go to ``--out``. With ``--gait`` the
bare multibody model runs a joint-space test gait (stand, sine-trot).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
import tomllib
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from hyq_cosim.multibody.config import ModelConfig
from hyq_cosim.robot.description import DescriptionError, load_hyq
from hyq_cosim.multibody.gaits import GAITS, make_gait
from hyq_cosim.multibody.terrain import TERRAIN_KINDS

FALL_HEIGHT = 0.35      # trunk below this [m] above the terrain under it: fallen
FALL_TILT = math.radians(45.0)
SETTLE_TIME = 1.0       # [s] start-up discarded from steady-state metrics


@dataclass
class Recording:
    """Preallocated time series sampled every communication step."""
    t: np.ndarray
    base: np.ndarray          # (n, 6) x, y, z, yaw, pitch, roll
    joint_angles: np.ndarray  # (n, 12)
    joint_torques: np.ndarray
    foot_world: np.ndarray    # (n, 4, 3)
    contact_forces: np.ndarray
    in_contact: np.ndarray    # (n, 4)
    energy: np.ndarray        # (n, 2) kinetic, potential

    @classmethod
    def allocate(cls, n: int) -> "Recording":
        z = np.zeros
        return cls(z(n), z((n, 6)), z((n, 12)), z((n, 12)), z((n, 4, 3)), z((n, 4, 3)), z((n, 4)), z((n, 2)))

    def store(self, i, state) -> None:
        self.t[i] = state.time
        self.base[i] = state.q[:6]
        self.joint_angles[i] = state.joint_angles
        self.joint_torques[i] = state.joint_torques
        self.foot_world[i] = state.foot_positions_world
        self.contact_forces[i] = state.contact_forces
        self.in_contact[i] = state.in_contact
        self.energy[i] = state.kinetic_energy, state.potential_energy

    def truncate(self, n: int) -> "Recording":
        return Recording(*(getattr(self, f)[:n] for f in self.__dataclass_fields__))


def max_foot_creep(rec: Recording, t_from: float) -> float:
    """Largest horizontal drift of a foot during one uninterrupted contact (after ``t_from``)."""
    worst = 0.0
    start = rec.t >= t_from
    for foot in range(4):
        anchor = None
        for i in np.flatnonzero(start):
            if rec.in_contact[i, foot]:
                p = rec.foot_world[i, foot, :2]
                if anchor is None:
                    anchor = p
                worst = max(worst, float(np.linalg.norm(p - anchor)))
            else:
                anchor = None
    return worst


def has_fallen(model, state) -> bool:
    x, y, z = state.base_position
    ground = model.terrain.height_at(x, y)
    return bool(z - ground < FALL_HEIGHT or abs(state.base_euler[1]) > FALL_TILT or abs(state.base_euler[2]) > FALL_TILT)


def run(gait_name: str = "stand", duration: float = 5.0, config: ModelConfig | None = None,
        comm_step: float = 1e-3, progress: bool = False) -> tuple[dict, Recording]:
    """Run the model with a test gait; returns (summary, recording). Stops early after a fall."""
    from hyq_cosim.multibody.model import HyQModel, SimulationError

    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration = {duration!r} must be a positive number of seconds")
    config = config or ModelConfig()
    robot = load_hyq()
    gait = make_gait(gait_name, robot)
    model = HyQModel(config, robot, comm_step=comm_step)
    n = int(round(duration / comm_step))
    rec = Recording.allocate(n)
    state = model.state()
    status, fell = "ok", False
    wall0 = time.perf_counter()
    i = 0
    try:
        for i in range(n):
            model.step(gait.torques(model.time, state.joint_angles, state.joint_velocities))
            state = model.state()
            rec.store(i, state)
            if has_fallen(model, state):
                fell, status = True, "fell"
                i += 1
                break
            if progress and i % 1000 == 999:
                print(f"\r  t = {model.time:5.1f} / {duration:.1f} s", end="", file=sys.stderr, flush=True)
        else:
            i = n
    except SimulationError as exc:
        status, fell = f"error: {exc}", True
    wall = time.perf_counter() - wall0
    if progress:
        print(file=sys.stderr)
    rec = rec.truncate(i)
    steady = rec.t >= min(SETTLE_TIME, 0.5 * duration)
    sim_time = float(rec.t[-1]) if len(rec.t) else 0.0
    fz = rec.contact_forces[:, :, 2]
    summary = {
        "gait": gait_name, "terrain": config.terrain.kind, "seed": config.terrain.seed,
        "status": status, "fell": fell,
        "mass_kg": robot.total_mass, "duration_s": sim_time, "wall_s": wall,
        "realtime_factor": sim_time / wall if wall > 0 else math.inf,
        "wall_per_sim_s": wall / sim_time if sim_time > 0 else math.inf,
        "step_size_s": config.step_size, "comm_step_s": comm_step, "integrator": config.integrator,
        "mean_trunk_height_m": float(rec.base[steady, 2].mean()) if steady.any() else math.nan,
        "distance_m": float(rec.base[-1, 0] - rec.base[0, 0]) if len(rec.t) else 0.0,
        "mean_normal_force_over_weight": float(fz[steady].sum(axis=1).mean() / (robot.total_mass * config.gravity))
        if steady.any() and config.gravity > 0 else math.nan,
        "min_normal_force_N": float(fz.min()) if fz.size else math.nan,
        "max_foot_creep_m": max_foot_creep(rec, min(SETTLE_TIME, 0.5 * duration)),
    }
    return summary, rec


def write_figures(rec: Recording, out: Path, title: str) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    names = ("LF", "RF", "LH", "RH")
    fig, ax = plt.subplots(figsize=(7, 3.2))
    ax.plot(rec.t, rec.base[:, 2])
    ax.set(xlabel="time [s]", ylabel="trunk height [m]", title=f"{title}: trunk height")
    ax.grid(alpha=0.3)
    paths.append(out / "trunk_height.png")
    fig.tight_layout(); fig.savefig(paths[-1], dpi=120); plt.close(fig)

    fig, axes = plt.subplots(4, 1, figsize=(7, 6.5), sharex=True)
    for k, ax in enumerate(axes):
        ax.plot(rec.t, rec.contact_forces[:, k, 2])
        ax.set_ylabel(f"{names[k]} Fz [N]")
        ax.grid(alpha=0.3)
    axes[0].set_title(f"{title}: foot normal forces")
    axes[-1].set_xlabel("time [s]")
    paths.append(out / "normal_forces.png")
    fig.tight_layout(); fig.savefig(paths[-1], dpi=120); plt.close(fig)

    fig, axes = plt.subplots(3, 1, figsize=(7, 6.5), sharex=True)
    for k, (ax, kind) in enumerate(zip(axes, ("HAA", "HFE", "KFE"))):
        for leg in range(4):
            ax.plot(rec.t, rec.joint_angles[:, 3 * leg + k], label=names[leg])
        ax.set_ylabel(f"{kind} [rad]")
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=4, fontsize=8)
    axes[0].set_title(f"{title}: joint angles")
    axes[-1].set_xlabel("time [s]")
    paths.append(out / "joint_angles.png")
    fig.tight_layout(); fig.savefig(paths[-1], dpi=120); plt.close(fig)
    return paths


def format_table(summary: dict) -> str:
    rows = [(k, f"{v:.4g}" if isinstance(v, float) else str(v)) for k, v in summary.items()]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def load_model_config(path: str | None, terrain: str | None, seed: int | None,
                      step_size: float | None) -> ModelConfig:
    data = {}
    if path:
        try:
            with open(path, "rb") as fh:
                data = tomllib.load(fh).get("model", {})
        except FileNotFoundError:
            raise ValueError(f"--config {path}: file not found") from None
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"--config {path}: not valid TOML ({exc})") from None
    cfg = ModelConfig.from_dict(data)
    terrain_cfg = cfg.terrain
    if terrain is not None:
        terrain_cfg = replace(terrain_cfg, kind=terrain)
    if seed is not None:
        terrain_cfg = replace(terrain_cfg, seed=seed)
    return replace(cfg, terrain=terrain_cfg, **({"step_size": step_size} if step_size else {}))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hyq_cosim.simulate", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=None, help="a shipped scenario (flat-0.2, flat-0.5, flat-0.8, "
                    "cobblestones-0.3, cobblestones-0.5) or a scenario .toml (default flat-0.5)")
    ap.add_argument("--params", default=None, help="learning-variable file ([params] table); default: the baseline")
    ap.add_argument("--actuators", default=None, help="actuator set: hydraulic, ideal or a set .toml")
    ap.add_argument("--gait", default=None, help=f"bare-model test gait instead of a scenario: {', '.join(GAITS)}")
    ap.add_argument("--terrain", default=None, help=f"test gaits: one of {', '.join(TERRAIN_KINDS)} (default flat)")
    ap.add_argument("--seed", type=int, default=None, help="terrain seed (cobblestones)")
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's, 5 s for gaits)")
    ap.add_argument("--step-size", type=float, default=None,
                    help=f"test gaits: multibody step [s] (default {ModelConfig().step_size:g})")
    ap.add_argument("--config", default=None, help="test gaits: TOML file with a [model] table")
    ap.add_argument("--no-animation", action="store_true", help="skip animation.gif")
    ap.add_argument("--out", default=None, help="directory for summary.json and figures")
    args = ap.parse_args(argv)
    if args.gait is not None:
        return _main_gait(args)
    from hyq_cosim.cosim.scenario import load_params, load_scenario, scenario_dict
    try:
        gait_only = [flag for flag, value in (("--terrain", args.terrain), ("--step-size", args.step_size),
                                               ("--config", args.config)) if value is not None]
        if gait_only:
            raise ValueError(f"{', '.join(gait_only)} apply to the --gait test gaits; a scenario sets its terrain "
                             "and model in its .toml (give --scenario FILE)")
        if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
            raise ValueError(f"--duration {args.duration} must be > 0 seconds")
        scen = load_scenario(args.scenario or "flat-0.5")
        params = load_params(args.params) if args.params else None
        scen = scen.with_overrides(duration=args.duration, actuators=args.actuators, params=params, seed=args.seed)
        from hyq_cosim.cosim.controller import hyq_rcf
        hyq_rcf().check_params(scen.params)
    except (ValueError, DescriptionError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    from hyq_cosim.cosim.run import animation, figures, run_scenario
    print(f"running {scen.name}: {scen.duration:g} s, actuators {scen.actuators}, v* = {scen.desired_speed} m/s",
          file=sys.stderr)
    summary, rec, sim = run_scenario(scen)
    table = {k: v for k, v in summary.items() if not isinstance(v, (dict, list))}
    print(format_table(table))
    if args.out:
        def draw(out):
            paths = figures(rec, sim, summary, out)
            if not args.no_animation and rec.size:
                paths.append(animation(rec, sim, out))
            return paths
        _write_outputs(Path(args.out), summary, "scenario_config", scenario_dict(scen), draw)
    return 0 if not summary["fell"] else 1


def _write_outputs(out: Path, summary: dict, config_key: str, config, draw) -> None:
    """summary.json (with the resolved configuration) and the figures ``draw(out)`` makes."""
    out.mkdir(parents=True, exist_ok=True)
    summary[config_key] = config
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    paths = draw(out)
    print(f"wrote {out / 'summary.json'} and {', '.join(p.name for p in paths)}")


def _main_gait(args) -> int:
    try:
        if args.gait not in GAITS:
            raise ValueError(f"--gait {args.gait!r} is unknown; allowed: {', '.join(GAITS)}")
        if args.terrain is not None and args.terrain not in TERRAIN_KINDS:
            raise ValueError(f"--terrain {args.terrain!r} is unknown; allowed: {', '.join(TERRAIN_KINDS)}")
        duration = 5.0 if args.duration is None else args.duration
        if not (math.isfinite(duration) and duration > 0):
            raise ValueError(f"--duration {duration} must be > 0 seconds")
        if args.step_size is not None and not args.step_size > 0:
            raise ValueError(f"--step-size {args.step_size} must be > 0 seconds")
        cfg = load_model_config(args.config, args.terrain, args.seed, args.step_size)
    except (ValueError, DescriptionError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    summary, rec = run(args.gait, duration, cfg, progress=True)
    print(format_table(summary))
    if args.out:
        _write_outputs(Path(args.out), summary, "config", asdict(cfg),
                       lambda out: write_figures(rec, out, f"{args.gait} on {cfg.terrain.kind}"))
    return 0 if not summary["fell"] else 1


if __name__ == "__main__":
    sys.exit(main())

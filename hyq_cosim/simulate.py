"""``python -m hyq_cosim.simulate``: run the HyQ multibody model with a test gait and report.

Example::

    python -m hyq_cosim.simulate --gait sine-trot --terrain cobblestones --seed 3 --duration 10 --out runs/trot

Prints a metrics table; writes ``summary.json`` and figures (trunk height, per-foot normal forces, joint
angles) to ``--out``.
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

from .config import ModelConfig
from .description import DescriptionError, load_hyq
from .gaits import GAITS, make_gait
from .terrain import TERRAIN_KINDS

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
    from .model import HyQModel, SimulationError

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
    ap.add_argument("--gait", default="stand", help=f"one of {', '.join(GAITS)} (default stand)")
    ap.add_argument("--terrain", default=None, help=f"one of {', '.join(TERRAIN_KINDS)} (default flat)")
    ap.add_argument("--seed", type=int, default=None, help="terrain seed (cobblestones)")
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds (default 5)")
    ap.add_argument("--step-size", type=float, default=None, help="multibody step [s] (default 0.00025)")
    ap.add_argument("--config", default=None, help="TOML file with a [model] table (contact, terrain, ...)")
    ap.add_argument("--out", default=None, help="directory for summary.json and figures")
    args = ap.parse_args(argv)
    try:
        if args.gait not in GAITS:
            raise ValueError(f"--gait {args.gait!r} is unknown; allowed: {', '.join(GAITS)}")
        if args.terrain is not None and args.terrain not in TERRAIN_KINDS:
            raise ValueError(f"--terrain {args.terrain!r} is unknown; allowed: {', '.join(TERRAIN_KINDS)}")
        if not (math.isfinite(args.duration) and args.duration > 0):
            raise ValueError(f"--duration {args.duration} must be > 0 seconds")
        if args.step_size is not None and not args.step_size > 0:
            raise ValueError(f"--step-size {args.step_size} must be > 0 seconds")
        cfg = load_model_config(args.config, args.terrain, args.seed, args.step_size)
    except (ValueError, DescriptionError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    summary, rec = run(args.gait, args.duration, cfg, progress=True)
    print(format_table(summary))
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        summary["config"] = asdict(cfg)
        (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
        paths = write_figures(rec, out, f"{args.gait} on {cfg.terrain.kind}")
        print(f"wrote {out / 'summary.json'} and {', '.join(p.name for p in paths)}")
    return 0 if not summary["fell"] else 1


if __name__ == "__main__":
    sys.exit(main())

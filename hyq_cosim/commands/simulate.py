"""``python -m hyq_cosim.simulate``: run a scenario (the full co-simulation) or a bare-model test gait.

Examples::

    python -m hyq_cosim.simulate --scenario flat-0.5 --out runs/flat-0.5
    python -m hyq_cosim.simulate --scenario cobblestones-0.5 --actuators ideal --params learned.toml --out runs/x
    python -m hyq_cosim.simulate --gait sine-trot --terrain cobblestones --seed 3 --duration 10 --out runs/trot

With ``--scenario`` (the default mode) the Exudyn robot, the actuator FMUs and the compiled RCF run
together (:func:`hyq_cosim.simulate`); the metrics table is printed and ``summary.json``, figures (trunk
speed, footfall, joint torques, chamber pressures, foot trajectories) and ``animation.gif`` go to
``--out``. With ``--gait`` the bare multibody model runs a joint-space test gait (stand, sine-trot).
Exit code: 0 ran to the end, 1 the robot fell or failed or a component failed, 2 bad input, 130 interrupted.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import asdict, replace
from pathlib import Path

from hyq_cosim.commands._common import (EXIT_FAILED, EXIT_OK, announce_native_build, error,
                                        setup_logging, sigterm_as_interrupt)
from hyq_cosim.cosim.run import check_covers_discard
from hyq_cosim.cosim.scenario import read_toml
from hyq_cosim.figures.rrd import ViewerExtraMissing, require_rerun
from hyq_cosim.multibody.config import ModelConfig
from hyq_cosim.multibody.gaits import GAITS
from hyq_cosim.multibody.terrain import TERRAIN_KINDS
from hyq_cosim.robot.description import DescriptionError
from hyq_cosim.rundir import RunDirError, check_claimable, claim_run_dir, write_json


# measured: sine-trot on cobblestones, a hind foot at 1.13 s: force (-703, 654, -71) N, ~960 N sideways
VERTICAL_FORCE_NOTE = ("min_normal_force_N is the smallest world-vertical component of a foot's contact force, "
                       "friction included; it is negative when a foot pushes against the steep side of a stone "
                       "and friction acts down along it. The contact's normal force itself never pulls "
                       "(Fn = max(0, kn delta + dn delta_dot), docs/model.md)")


def format_table(summary: dict) -> str:
    rows = [(k, f"{v:.4g}" if isinstance(v, float) else str(v)) for k, v in summary.items()
            if not isinstance(v, (dict, list))]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def load_model_config(path: str | None, terrain: str | None, seed: int | None,
                      step_size: float | None) -> ModelConfig:
    data = read_toml(path, "--config").get("model", {}) if path else {}
    cfg = ModelConfig.from_dict(data)
    terrain_cfg = cfg.terrain
    if terrain is not None:
        terrain_cfg = replace(terrain_cfg, kind=terrain)
    if seed is not None:
        terrain_cfg = replace(terrain_cfg, seed=seed)
    return replace(cfg, terrain=terrain_cfg, **({"step_size": step_size} if step_size else {}))


def parse_args(argv):
    ap = argparse.ArgumentParser(prog="python -m hyq_cosim.simulate", description=__doc__.splitlines()[0])
    from hyq_cosim.cosim.scenario import available_scenarios
    from hyq_cosim.cosim.mission import available_missions
    ap.add_argument("--scenario", default=None, help=f"a shipped scenario ({', '.join(available_scenarios())}) or a "
                    "scenario .toml (default: the one --params were learned on, if they are a learning's; else "
                    f"flat-0.5); or a mission ({', '.join(available_missions())}, or a mission .toml) with --library")
    ap.add_argument("--library", default=None, help="with a mission (--scenario mission-1, or a mission .toml): "
                    "the policy library it trots through (a library build's file; docs/library.md)")
    ap.add_argument("--compare", action="store_true", help="with --library: the mission also with single policies "
                    "(the baseline, each of the library's policies alone), compared in comparison.md/.png")
    ap.add_argument("--params", default=None, help="learning-variable file ([params] table; a learning run's "
                    "learned_params.toml) or a learning run's directory; unset variables take the scenario's baseline")
    ap.add_argument("--actuators", default=None, help="actuator set: hydraulic, ideal or a set .toml")
    ap.add_argument("--plant", default=None, help="the simulated robot's deviations from the model: a shipped "
                    "plant (nominal, hyq-2017, payload-5kg, ... robot-like) or a plant .toml (docs/plants.md)")
    ap.add_argument("--gait", default=None, help=f"bare-model test gait instead of a scenario: {', '.join(GAITS)}")
    ap.add_argument("--terrain", default=None, help=f"test gaits: one of {', '.join(TERRAIN_KINDS)} (default flat)")
    ap.add_argument("--seed", type=int, default=None, help="terrain seed (cobblestones)")
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's, 5 s for gaits)")
    ap.add_argument("--step-size", type=float, default=None,
                    help=f"test gaits: multibody step [s] (default {ModelConfig().step_size:g})")
    ap.add_argument("--config", default=None, help="test gaits: TOML file with a [model] table")
    ap.add_argument("--no-animation", action="store_true", help="skip animation.gif")
    ap.add_argument("--rerun", action="store_true", help="also write run.rrd, a Rerun recording (open it with "
                    "rerun run.rrd; needs the viewer extra: pip install '.[viewer]'; docs/viewer.md)")
    ap.add_argument("--out", default=None, help="directory for summary.json and figures")
    ap.add_argument("--verbose", action="store_true", help="log what runs")
    return ap.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    setup_logging(args.verbose)
    with sigterm_as_interrupt():
        try:
            return _main_gait(args) if args.gait is not None else _main_scenario(args)
        except KeyboardInterrupt as exc:
            if not getattr(exc, "reported", False):     # a mission comparison said what it kept already
                print("interrupted", file=sys.stderr)
            raise                   # the entry point exits with 130 (commands._common.run)


def _main_mission(args) -> int:
    """``--scenario MISSION --library FILE``: the mission trotted through the library (a rehearsal)."""
    from hyq_cosim.cosim.mission import load_mission
    from hyq_cosim.tuning.library import PolicyLibrary
    try:
        other = [flag for flag, value in (("--params", args.params), ("--actuators", args.actuators),
                                           ("--plant", args.plant), ("--duration", args.duration),
                                           ("--seed", args.seed), ("--rerun", args.rerun or None),
                                           ("--no-animation", args.no_animation or None), ("--terrain", args.terrain),
                                           ("--step-size", args.step_size), ("--config", args.config))
                 if value is not None]
        if other:
            raise ValueError(f"{', '.join(other)}: a mission sets its ground, length and policies in its file and "
                             "its --library (and draws no animation); drop them, or copy the mission's .toml and "
                             "change it")
        if args.library is None:
            raise ValueError(f"{args.scenario} is a mission: give the policy library it trots through, --library FILE "
                             "(python -m hyq_cosim.library build --out FILE; docs/library.md)")
        mission = load_mission(args.scenario)
        library = PolicyLibrary.load(args.library)
        from hyq_cosim.trials.command import CommandSession
        CommandSession(library, mission.profile, mission.scenario.controller_period, start_terrain="flat")
        # --compare resumes in its directory (default fixed); one trot goes to a new one (default numbered)
        out = args.out or (f"runs/{mission.name}-compare" if args.compare else None)
        if out is not None:
            check_claimable(out, "mission" if args.compare else "trial")
            if not args.compare and (Path(out) / "frames.blf").exists():
                raise ValueError(f"output directory {out} holds an earlier trial's frames.blf; a trial never "
                                 "replaces a CAN log — give a new --out")
    except (ValueError, DescriptionError) as exc:
        return error(str(exc))
    announce_native_build()
    try:
        if args.compare:
            from hyq_cosim.trials.mission import compare_mission
            report = compare_mission(library, mission, out,
                                     progress=lambda line: print(line, file=sys.stderr, flush=True))
            print((Path(out) / "comparison.md").read_text())
            print(f"written: {Path(out) / 'comparison.md'}, comparison.png, comparison.json", file=sys.stderr)
            return EXIT_OK if report["verdict"]["no_fall"] else EXIT_FAILED
        from hyq_cosim.trials.mission import run_mission
        print(f"running {mission.name}: {mission.duration:g} s through {args.library}", file=sys.stderr)
        r = run_mission(library, mission, out)
    except (ValueError, RunDirError) as exc:
        return error(str(exc))
    except KeyboardInterrupt as exc:
        if args.compare:
            print(f"interrupted: every finished trot is kept; the same command resumes ({out})", file=sys.stderr)
            exc.reported = True
        raise
    out = r["trial_dir"]
    print(format_table({k: r.get(k) for k in ("mission", "status", "mission_cot", "distance_m",
                                               "speed_within_tolerance")}))
    for seg in r["segments"]:
        print(f"  {seg['target']:g} m/s: steady mean {seg['mean_speed_mps']:.3f} m/s ({seg['speed_error']:+.1%})")
    tr = r.get("terrain_read", {})
    print(f"  terrain read right: {tr.get('right')} of {tr.get('samples')} steady samples")
    print(f"written: {Path(out) / 'mission.json'}, command.png, telemetry.csv, frames.blf", file=sys.stderr)
    return EXIT_OK if r["status"] == "ok" else EXIT_FAILED


def _main_scenario(args) -> int:
    from hyq_cosim.cosim.mission import is_mission
    from hyq_cosim.cosim.run import prepare, scenario_for_params, simulate
    if args.scenario is not None and is_mission(args.scenario):
        return _main_mission(args)
    if args.library is not None or args.compare:
        return error("--library and --compare trot a mission (--scenario mission-1, or a mission .toml); a scenario "
                     "runs one policy (--params)")
    try:
        gait_only = [flag for flag, value in (("--terrain", args.terrain), ("--step-size", args.step_size),
                                               ("--config", args.config)) if value is not None]
        if gait_only:
            raise ValueError(f"{', '.join(gait_only)} apply to the --gait test gaits; a scenario sets its terrain "
                             "and model in its .toml (give --scenario FILE)")
        if args.duration is not None and not (0 < args.duration < float("inf")):
            raise ValueError(f"--duration {args.duration} must be > 0 seconds")
        if args.plant is not None:
            from hyq_cosim.plants import load_plant
            load_plant(args.plant)          # a bad plant is refused before the run directory is made
        if args.rerun:
            if not args.out:
                raise ValueError("--rerun writes run.rrd into the run directory: give --out DIR")
            require_rerun()
        if args.out:
            check_claimable(args.out, "simulate")   # the directory's own errors first, nothing made yet
        scen = prepare(scenario_for_params(args.scenario, args.params), params=args.params, actuators=args.actuators,
                       duration=args.duration, seed=args.seed, plant=args.plant)
        check_covers_discard(scen)
        if args.out:                        # after the input is checked: a refused run leaves no directory
            claim_run_dir(args.out, "simulate")
    except (ValueError, DescriptionError, ViewerExtraMissing) as exc:
        return error(str(exc))
    announce_native_build()
    plant = f", plant {scen.plant.name}" if scen.plant is not None else ""
    print(f"running {scen.name}: {scen.duration:g} s, actuators {scen.actuators}, v* = {scen.desired_speed} m/s"
          f"{plant}", file=sys.stderr)
    result = simulate(scen)
    print(format_table(result.summary))
    if args.out:
        paths = result.write(args.out, animation=not args.no_animation, rerun=args.rerun)
        print(f"wrote {', '.join(p.name for p in paths)} to {args.out}")
    return EXIT_OK if result.ok else EXIT_FAILED


def _main_gait(args) -> int:
    from hyq_cosim.figures.model import model_figures
    from hyq_cosim.multibody.testrun import run
    try:
        if args.gait not in GAITS:
            raise ValueError(f"--gait {args.gait!r} is unknown; allowed: {', '.join(GAITS)}")
        if args.rerun:
            raise ValueError("--rerun records a co-simulated scenario (--scenario), not the bare-model test gaits")
        if args.plant is not None:
            raise ValueError("--plant applies to a co-simulated scenario (--scenario), not to the bare-model "
                             "test gaits")
        scenario_only = [flag for flag, value in (("--scenario", args.scenario), ("--params", args.params),
                                                  ("--library", args.library), ("--compare", args.compare or None),
                                                  ("--actuators", args.actuators)) if value is not None]
        if scenario_only:                   # a test gait drives the bare model: it would ignore them silently
            raise ValueError(f"{', '.join(scenario_only)} apply to a co-simulated scenario, not to the bare-model "
                             "test gaits (--gait); drop them, or drop --gait")
        if args.terrain is not None and args.terrain not in TERRAIN_KINDS:
            raise ValueError(f"--terrain {args.terrain!r} is unknown; allowed: {', '.join(TERRAIN_KINDS)}")
        duration = 5.0 if args.duration is None else args.duration
        if not (duration > 0 and duration < float("inf")):
            raise ValueError(f"--duration {duration} must be > 0 seconds")
        if args.step_size is not None and not args.step_size > 0:
            raise ValueError(f"--step-size {args.step_size} must be > 0 seconds")
        cfg = load_model_config(args.config, args.terrain, args.seed, args.step_size)
        out = claim_run_dir(args.out, "simulate") if args.out else None
    except (ValueError, DescriptionError) as exc:
        return error(str(exc))

    def progress(t, total):
        print(f"\r  t = {t:5.1f} / {total:.1f} s", end="", file=sys.stderr, flush=True)
    summary, rec = run(args.gait, duration, cfg, progress=progress)
    print(file=sys.stderr)
    if summary.get("min_normal_force_N", 0.0) < 0:
        summary["min_normal_force_note"] = VERTICAL_FORCE_NOTE
    print(format_table({k: v for k, v in summary.items() if k != "min_normal_force_note"}))
    if "min_normal_force_note" in summary:
        print(f"note: {VERTICAL_FORCE_NOTE}")
    if out is not None:
        write_json(out / "summary.json", {**summary, "config": asdict(cfg)})
        paths = model_figures(rec, out, f"{args.gait} on {cfg.terrain.kind}")
        print(f"wrote summary.json, {', '.join(p.name for p in paths)} to {out}")
    return EXIT_FAILED if summary["fell"] else EXIT_OK


if __name__ == "__main__":
    sys.exit(main())

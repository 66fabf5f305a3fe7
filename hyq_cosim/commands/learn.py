"""``python -m hyq_cosim.learn``: learn gait parameters, swing impedance and trunk gains with PI².

Example::

    python -m hyq_cosim.learn                                   # flat-0.5, PI², the seed's groups, all cores
    python -m hyq_cosim.learn --scenario cobblestones-0.3 --algorithm pi2-cma --groups gait,trunk --out runs/c03
    python -m hyq_cosim.learn --resume runs/c03                 # continue an interrupted run
    python -m hyq_cosim.learn --evaluate runs/c03 --terrains 20  # the learned policy on 20 more terrains

A thin wrapper over :func:`hyq_cosim.learn` / :func:`hyq_cosim.resume` (see
:mod:`hyq_cosim.tuning.run`). Ctrl-C or SIGTERM stops the workers, keeps the last checkpoint and exits
with 130; ``--resume`` continues from there to the result the uninterrupted run would have had.
"""
from __future__ import annotations

import argparse
import os
import shlex
import sys

from controllers.rcf import GROUPS, SEED_GROUPS

from hyq_cosim.commands._common import (EXIT_FAILED, EXIT_OK, announce_native_build, error,
                                        setup_logging, sigterm_as_interrupt)
from hyq_cosim.cosim.scenario import load_scenario
from hyq_cosim.figures.rrd import ViewerExtraMissing, require_rerun
from hyq_cosim.processes import WorkerStartError
from hyq_cosim.rundir import RunWriteError, dumps
from hyq_cosim.tuning import run as tuning
from hyq_cosim.tuning.evaluate import evaluate_rollout

SHOWN = ("scenario", "algorithm", "rollouts", "updates", "exploration_time_s", "wall_s", "baseline_cot",
         "learned_cot", "cot_improvement", "converged", "status")
# options of a new run, refused with --resume (the run's own settings are in its checkpoint)
NEW_RUN_OPTIONS = ("scenario", "algorithm", "groups", "init", "seed", "max_rollouts", "max_time", "tol",
                   "rollout_duration", "heldout_duration", "terrain_noise", "elite_handling", "validation_terrains",
                   "convergence_window", "heldout_terrains", "no_overlap", "energy", "energy_per",
                   "nominal_speed_ratio", "reject_falls", "clearance_margin", "plants", "plant_cost", "robot_time", "out")


def parse_args(argv):
    ap = argparse.ArgumentParser(prog="python -m hyq_cosim.learn", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=None, help="scenario name or .toml (default flat-0.5; with --robot and "
                    "--start RUN|PARAMS: the scenario the start policy was learned on)")
    ap.add_argument("--algorithm", default=None, help=f"auto or one of {', '.join(tuning.ALGORITHMS)} (default auto: "
                    "pi2 on flat ground, cma-es with one validation terrain on stochastic ground; with --robot: pi2 "
                    "on flat ground, cma-es on stochastic, what study efficiency measured best)")
    ap.add_argument("--groups", default=",".join(SEED_GROUPS),
                    help=f"comma-separated subset of {', '.join(GROUPS)} (default: the seed's {','.join(SEED_GROUPS)}; "
                         "add stance_impedance for the full-cycle impedance)")
    ap.add_argument("--init", default="baseline", help="baseline or random (default baseline)")
    ap.add_argument("--seed", type=int, default=1, help="seed of exploration and terrains (default 1)")
    where = ap.add_mutually_exclusive_group()      # one or the other: a given --workers would be ignored
    where.add_argument("--workers", type=int, default=None, help="local processes (default: all cores)")
    where.add_argument("--scheduler", default=None, help="address of a Dask distributed scheduler (instead of --workers)")
    ap.add_argument("--max-rollouts", type=int, default=None, help="rollout budget (default 120 on flat ground, "
                    "500 on stochastic terrain, where an update costs 11 rollouts); updates are whole: "
                    "exploration stops at the first update that reaches it and the last policy's evaluation "
                    "comes on top; at least one update, 10 rollouts on flat ground, is run whole, with a warning)")
    ap.add_argument("--max-time", type=float, default=None, help="wall-time budget [s] (default: none)")
    ap.add_argument("--tol", type=float, default=1e-2, help="convergence: relative policy-cost change (default 1e-2)")
    ap.add_argument("--rollout-duration", type=float, default=None, help="the learning's rollout time [s] (default: "
                    "the scenario's; the final comparison keeps the scenario's own)")
    ap.add_argument("--heldout-duration", type=float, default=None, help="the final comparison's rollout time [s] "
                    "(default: the scenario's)")
    ap.add_argument("--terrain-noise", default="auto", help="stochastic terrain: common (one terrain per update, "
                    "the default there) or per-rollout")
    ap.add_argument("--elite-handling", default="auto", help="best-ever (the seed's; default on flat), reevaluate "
                    "(default on stochastic terrain), ageing or none (8 new samples every update, nothing reused)")
    ap.add_argument("--validation-terrains", type=int, default=None, help="fixed terrains of the learning curve "
                    "(default 1 flat, 3 stochastic)")
    ap.add_argument("--convergence-window", type=int, default=None, help="updates per window of the 1e-2 "
                    "convergence test (default 5 flat, 10 stochastic)")
    ap.add_argument("--heldout-terrains", type=int, default=None, help="unseen terrains of the final comparison "
                    "(stochastic scenarios; default 5)")
    ap.add_argument("--no-overlap", action="store_true", help="evaluate each policy after its update's "
                    "exploration, not beside the next one (the seed's order; one worker idles meanwhile)")
    ap.add_argument("--energy", default="mechanical", help="the cost's energy term: mechanical (sum |w tau|, the "
                    "seed's; default) or hydraulic (power drawn from the supply, p_s Q_s - p_t Q_r)")
    ap.add_argument("--energy-per", default="desired", help="r_e per metre at the desired speed (the seed's; "
                    "default) or per metre travelled (walking slower then saves no energy per metre)")
    ap.add_argument("--nominal-speed-ratio", default="1.0,1.2", help="keep the gait's nominal speed Ls f / D "
                    "within LOW,HIGH x the desired speed (default 1.0,1.2; 'none': the seed's literal set-up)")
    ap.add_argument("--reject-falls", default="auto", choices=("auto", "yes", "no"), help="reject an update whose "
                    "policy falls on a validation terrain (default auto: yes on stochastic terrain, no on flat)")
    ap.add_argument("--clearance-margin", type=float, default=None, help="step height kept this far [m] above "
                    f"the highest stone (default {tuning.DEFAULT_CLEARANCE_MARGIN} on stochastic terrain; 0: off)")
    ap.add_argument("--plants", nargs="+", default=None, metavar="NAME", help="robust learning: every rollout on "
                    "each of these plants (shipped names or plant .toml files), its cost the mean; the learner keeps "
                    "the nominal model (docs/transfer.md; default: the model itself)")
    ap.add_argument("--plant-cost", default=None, choices=("mean", "worst"), help="with --plants: a candidate "
                    "scores the plants' mean cost (default) or its worst cost relative to the baseline's on the same "
                    "plant (docs/transfer.md)")
    ap.add_argument("--out", default=None, help="run directory (default runs/learn-<scenario>-<algorithm>-<seed>)")
    ap.add_argument("--resume", default=None, help="continue the run in this directory from its checkpoint")
    ap.add_argument("--evaluate", default=None, metavar="RUN_DIR", help="evaluate a finished run's learned "
                    "policy and its baseline on --terrains further terrains (stochastic scenarios)")
    ap.add_argument("--terrains", type=int, default=20, help="--evaluate, --repeat: how many further terrains "
                    "(default 20)")
    ap.add_argument("--first-seed", type=int, default=tuning.EXTRA_TERRAIN_SEEDS,
                    help=f"--evaluate: the first terrain seed (default {tuning.EXTRA_TERRAIN_SEEDS})")
    ap.add_argument("--repeat", type=int, default=None, metavar="K", help="learn K times, learning seeds "
                    "--seed ... --seed+K-1, into --out/seed-N, each final policy also on --terrains further "
                    "terrains (stochastic); writes repeats.json: median, quartiles, worst gain, falls")
    ap.add_argument("--rerun", action="store_true", help="also write learning.rrd, a Rerun recording of the "
                    "learning curve and every rollout (open it with rerun learning.rrd; needs the viewer extra: "
                    "pip install '.[viewer]'; docs/viewer.md)")
    robot = ap.add_argument_group("learning on the robot (docs/online.md)")
    robot.add_argument("--robot", default=None, metavar="BUS_CONFIG|rehearse",
                       help="learn on the robot over CAN (a bus config .toml with an [odometry] source), or "
                            "'rehearse' (simulated boards driving --plant, lock-step)")
    robot.add_argument("--plant", default=None, help="--robot rehearse: the rehearsed robot (a shipped plant "
                                                     "name or .toml; default nominal)")
    robot.add_argument("--start", default="simulation", help="start policy: simulation (the default learning on "
                       "the model, run first into OUT/simulation-prior), baseline, a run directory or params .toml")
    ap.add_argument("--robot-time", type=float, default=None, help="robot time the learning may use [s]: every "
                    "rollout's trot time at real-time factor 1; in simulation no update starts that could end past "
                    "it (default: none in simulation, 300 with --robot)")
    robot.add_argument("--max-trips", type=int, default=3, help="supervisor trips or falls that end the learning "
                                                                 "in HOLD (default 3)")
    robot.add_argument("--discard-cycles", type=int, default=2, help="gait cycles after a policy change not "
                                                                      "scored (default 2)")
    robot.add_argument("--scored-cycles", type=int, default=6, help="gait cycles scored per rollout (default 6)")
    robot.add_argument("--envelope-plants", nargs="+", default=None, metavar="NAME",
                       help="plants whose simulated walk sets the step height's floor (default: every shipped "
                            "robot variant but ground-soft; 'none': the learner's own floor)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--verbose", action="store_true", help="log every update")
    args = ap.parse_args(argv)
    args.scenario_given = args.scenario is not None      # --robot --start RUN takes the start's scenario otherwise
    args.heldout_terrains_given = args.heldout_terrains is not None   # given on flat ground it is refused
    args.heldout_terrains = 5 if args.heldout_terrains is None else args.heldout_terrains
    args.scenario = args.scenario or "flat-0.5"
    return args


def _ratio(text: str):
    if text.strip().lower() == "none":
        return None
    try:
        low, high = (float(x) for x in text.split(","))
    except ValueError:
        raise ValueError(f"--nominal-speed-ratio {text!r}: give LOW,HIGH (e.g. 1.0,1.2) or none") from None
    return low, high


def _refuse_new_run_options_with_resume(args) -> None:
    defaults = vars(parse_args([]))
    given = [name for name in NEW_RUN_OPTIONS if getattr(args, name) != defaults[name]
             or (name == "heldout_terrains" and args.heldout_terrains_given)]
    if given:
        flags = ", ".join("--" + name.replace("_", "-") for name in given)
        raise ValueError(f"--resume {args.resume} continues that run with its own settings (its checkpoint); "
                         f"{flags} cannot change them — drop {flags}, or start a new run without --resume")


def _next_steps(out) -> str:
    params = os.path.join(os.fspath(out), "learned_params.toml")
    return (f"run directory: {os.fspath(out)}\nnext:\n"
            f"  python -m hyq_cosim.simulate --params {params} --out {os.fspath(out)}-simulate\n"
            f"  python -m hyq_cosim.trial --rehearse --params {params}")


def _learn_options(args) -> dict:
    """The learning's options (everything but seed, workers, output and progress)."""
    return dict(algorithm=args.algorithm or "auto", groups=[g.strip() for g in args.groups.split(",") if g.strip()],
                init=args.init, max_rollouts=args.max_rollouts, max_time=args.max_time, tol=args.tol,
                rollout_duration=args.rollout_duration, heldout_duration=args.heldout_duration, terrain_noise=args.terrain_noise,
                elite_handling=args.elite_handling, validation_terrains=args.validation_terrains,
                heldout_terrains=args.heldout_terrains, overlap=not args.no_overlap, energy=args.energy,
                energy_per=args.energy_per, nominal_speed_ratio=_ratio(args.nominal_speed_ratio),
                convergence_window=args.convergence_window,
                reject_falls={"auto": None, "yes": True, "no": False}[args.reject_falls],
                clearance_margin=args.clearance_margin, plants=args.plants, max_robot_time=args.robot_time,
                **({"plant_cost": args.plant_cost} if args.plant_cost else {}))


def _repeat(args, progress: bool, argv) -> int:
    from hyq_cosim.tuning.repeat import learn_repeats
    out = args.out or f"runs/repeats-{os.path.splitext(os.path.basename(args.scenario))[0]}"
    res = learn_repeats(args.scenario, repeats=args.repeat, first_seed=args.seed, out=out,
                        evaluation_terrains=args.terrains, workers=args.workers, scheduler=args.scheduler,
                        progress=progress, rollout=evaluate_rollout, **_learn_options(args),
                        command=shlex.join(["python", "-m", "hyq_cosim.learn", *(sys.argv[1:] if argv is None else argv)]))
    print(dumps({k: res[k] for k in ("scenario", "seeds", "heldout_gain", "evaluation_gain",
                                          "falls_on_heldout_terrains", "falls_on_evaluation_terrains",
                                          "converged", "rollouts", "robot_time_s")}, indent=2, default=float))
    print(f"written: {os.path.join(out, 'repeats.json')}", file=sys.stderr)
    return EXIT_OK


ON_ROBOT_OPTIONS = ("scenario", "scenario_given", "algorithm", "elite_handling", "groups", "seed", "workers",
                    "heldout_terrains", "heldout_terrains_given", "out", "robot", "plant", "start",
                    "robot_time", "max_trips", "discard_cycles", "scored_cycles", "envelope_plants", "quiet", "verbose")
ONLINE_SHOWN = ("scenario", "status", "stop_reason", "plant", "rollouts", "updates", "robot_time_s", "falls",
                "trips", "heldout_cot_start", "heldout_cot_policy", "heldout_cot_change", "heldout_cot_change_stderr")


def _on_robot(args, progress: bool) -> int:
    """``--robot``: the on-robot learning (or its rehearsal); the same --out resumes it."""
    from hyq_cosim.trials.online import OnlineConfig, learn_on_robot
    refused = [flag for flag, given in (("--resume", args.resume), ("--repeat", args.repeat is not None),
                                        ("--evaluate", args.evaluate), ("--plants", args.plants),
                                        ("--scheduler", args.scheduler), ("--rerun", args.rerun)) if given]
    if refused:
        raise ValueError(f"--robot with {', '.join(refused)}: an on-robot learning resumes by running the same "
                         "command on the same --out; drop " + ", ".join(refused))
    # the simulation learning's other options (budgets, cost, admissible region) would be ignored silently
    defaults = vars(parse_args([]))
    ignored = ["--" + name.replace("_", "-") for name, value in vars(args).items()
               if name not in ON_ROBOT_OPTIONS and value != defaults[name]]
    if ignored:
        raise ValueError(f"--robot with {', '.join(ignored)}: not an option of a learning on the robot (its "
                         "options are under 'learning on the robot' in --help; docs/online.md); drop them")
    if args.out is None:
        raise ValueError("--robot needs --out DIR (the learning's directory; the same command on it resumes)")
    config = OnlineConfig(discard_cycles=args.discard_cycles, scored_cycles=args.scored_cycles,
                          **({} if args.robot_time is None else {"max_robot_time": args.robot_time}),
                          max_trips=args.max_trips, seed=args.seed,
                          groups=tuple(g.strip() for g in args.groups.split(",") if g.strip()),
                          algorithm=args.algorithm or "auto", elite_handling=args.elite_handling,
                          heldout_terrains=args.heldout_terrains,
                          **({} if args.envelope_plants is None else
                             {"envelope_plants": () if args.envelope_plants == ["none"] else tuple(args.envelope_plants)}))
    if args.robot != "rehearse" and args.plant is not None:
        raise ValueError("--plant only with --robot rehearse: on the robot, the robot is the plant")
    announce_native_build()
    try:
        result = learn_on_robot(args.scenario if args.scenario_given else None, robot=args.robot, plant=args.plant,
                                start=args.start, out=args.out,
                                config=config, workers=args.workers, progress=progress)
    except KeyboardInterrupt:
        print(f"interrupted: the checkpoints are kept (a trot under way ended through HOLD); run the same "
              f"command to resume ({args.out})", file=sys.stderr)
        raise
    print(dumps({k: result.summary.get(k) for k in ONLINE_SHOWN}, indent=2, default=float))
    print(f"run directory: {os.fspath(result.out)}", file=sys.stderr)
    if result.status == "odometry lost":
        print(f"error: {result.summary['stop_reason']}; the checkpoint is kept: run the same command to resume",
              file=sys.stderr)
        return EXIT_FAILED
    if result.status == "tripped":            # ended in HOLD: a script must not take it for a finished learning
        print(f"error: {result.summary['stop_reason']}; a larger --max-trips on the same --out continues it",
              file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def main(argv=None) -> int:
    args = parse_args(argv)
    setup_logging(args.verbose)
    progress = not args.quiet
    run_dir = args.resume or args.out or "the run directory"
    with sigterm_as_interrupt():
        try:
            if args.rerun:
                if args.evaluate or args.repeat is not None:
                    raise ValueError("--rerun records a learning run (a new one or --resume), not --evaluate or "
                                     "--repeat; drop --rerun, or open a run's learning with rerun after learning it")
                require_rerun()         # before any work: a missing viewer extra is refused at once
            if args.evaluate:
                if args.resume:
                    raise ValueError("--evaluate and --resume: give one (evaluate a finished run, or finish it first)")
                ev = tuning.evaluate_on_terrains(args.evaluate, terrains=args.terrains, first_seed=args.first_seed,
                                                 workers=args.workers, scheduler=args.scheduler,
                                                 rollout=evaluate_rollout)
                print(dumps({k: v for k, v in ev.items() if k not in ("per_terrain", "terrain_seeds")},
                            indent=2, default=float))
                print(f"written: {os.path.join(args.evaluate, f'evaluation-{args.first_seed}-{args.terrains}.json')}",
                      file=sys.stderr)
                return EXIT_OK
            if args.robot is not None:
                return _on_robot(args, progress)
            if args.plant is not None:
                raise ValueError("--plant is the rehearsed robot of --robot rehearse; a learning in simulation "
                                 "takes --plants NAME... (robust learning)")
            if args.envelope_plants is not None:
                raise ValueError("--envelope-plants sets an on-robot learning's exploration envelope: give it with "
                                 "--robot, or drop it")
            defaults = vars(parse_args([]))
            unused = [flag for flag, name in (("--terrains", "terrains"), ("--first-seed", "first_seed"))
                      if getattr(args, name) != defaults[name]]
            if unused and args.repeat is None:      # a learning alone would ignore them silently
                raise ValueError(f"{', '.join(unused)} apply to --evaluate RUN_DIR and --repeat K (the further "
                                 "terrains), not to a learning; give one of those, or drop them")
            if args.repeat is not None:
                if args.resume:
                    raise ValueError("--repeat and --resume: give one (--repeat resumes its own runs in --out)")
                return _repeat(args, progress, argv)
            if args.resume:
                _refuse_new_run_options_with_resume(args)
            announce_native_build()
            if args.resume:
                result = tuning.resume(args.resume, workers=args.workers, scheduler=args.scheduler,
                                       progress=progress, rollout=evaluate_rollout)
            else:
                opts = _learn_options(args)
                scen = load_scenario(args.scenario)
                if not scen.model.terrain.stochastic and args.heldout_terrains_given:
                    raise ValueError(f"--heldout-terrains {args.heldout_terrains}: {scen.name}'s ground is "
                                     "deterministic, so its final comparison is one run of each policy (more "
                                     "terrains would be the same run again); drop it, or give a stochastic "
                                     "scenario such as cobblestones-0.5")
                chosen, _ = tuning.auto_algorithm(scen, opts["algorithm"], elite_handling=opts["elite_handling"],
                                                  reject_falls=opts["reject_falls"], plants=opts["plants"])
                out = args.out or tuning.default_run_dir(scen.name, chosen, args.seed)
                run_dir = out
                result = tuning.learn(args.scenario, seed=args.seed, workers=args.workers, scheduler=args.scheduler,
                                      out=out, progress=progress, rollout=evaluate_rollout, **opts)
        except (ValueError, ViewerExtraMissing) as exc:
            return error(str(exc))
        except (WorkerStartError, RunWriteError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            if isinstance(exc, RunWriteError):
                print(f"the last checkpoint is intact; continue with python -m hyq_cosim.learn --resume {run_dir}",
                      file=sys.stderr)
            return EXIT_FAILED
        except KeyboardInterrupt:
            if args.robot is not None:
                raise                   # _on_robot said how to resume
            if args.evaluate:
                print("interrupted: workers stopped, nothing written; the run directory is unchanged", file=sys.stderr)
                raise
            if args.out and not args.resume and not os.path.exists(os.path.join(args.out, "checkpoint.json")):
                # before the first update's checkpoint: nothing to resume yet
                print(f"interrupted before the first checkpoint: nothing to resume; the same command starts the "
                      f"learning again ({run_dir})", file=sys.stderr)
            else:
                print(f"interrupted: workers stopped, the last checkpoint is kept; continue with "
                      f"python -m hyq_cosim.learn --resume {run_dir}", file=sys.stderr)
            raise                   # the entry point exits with 130 (commands._common.run)
    print(dumps({k: result.summary.get(k) for k in SHOWN}, indent=2, default=float))
    if result.summary.get("status") == "failed":
        print(f"error: {result.summary['cause']}; run directory: {os.fspath(result.out)}", file=sys.stderr)
        return EXIT_FAILED
    if args.rerun:
        print(f"written: {os.fspath(result.rerun())} (open it with: rerun {os.fspath(result.out)}/learning.rrd)",
              file=sys.stderr)
    print(_next_steps(result.out), file=sys.stderr)
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())

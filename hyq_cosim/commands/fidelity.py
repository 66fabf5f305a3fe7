"""``python -m hyq_cosim.fidelity``: how much actuator fidelity matters, from ideal torque to the full hydraulic chain.

Example::

    python -m hyq_cosim.fidelity --out runs/fidelity                       # baseline gait, 5 s runs, 40-rollout learnings
    python -m hyq_cosim.fidelity --gait learn --no-transfer --out runs/f2  # a gait learned on the spot, ladder only
    python -m hyq_cosim.fidelity --quick                                   # a smoke run into runs/fidelity-quick

A thin wrapper over :func:`hyq_cosim.studies.fidelity.run_fidelity`: the ladder of actuator sets
(``hyq_cosim/studies/fidelity_ladder.toml``), the transfer matrix (learn on A, evaluate on B) and the
learning against hydraulic energy; ``report.md``, ``results.json`` and figures in ``--out``. Interrupted
(Ctrl-C, SIGTERM), the same command with the same ``--out`` runs only what is missing.
"""
from __future__ import annotations

import argparse
import shlex
import sys

from hyq_cosim.processes import WorkerStartError
from hyq_cosim.rundir import check_output_dir
from hyq_cosim.commands._common import (EXIT_FAILED, EXIT_OK, error, scheduler_unreachable, setup_logging,
                                        sigterm_as_interrupt)

QUICK = {"duration": 1.2, "discard_time": 0.6, "learn_rollouts": 1}


def parse_args(argv):
    ap = argparse.ArgumentParser(prog="python -m hyq_cosim.fidelity", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=None, help="scenario name or .toml (default: the one a --gait params "
                    "file was learned on, if it is a learning's; else flat-0.5)")
    ap.add_argument("--gait", default="baseline", help="baseline (the scenario's), learn (learned on the spot on the "
                    "scenario's actuator set) or a params file (default baseline)")
    ap.add_argument("--ladder", default=None, help="ladder file (default: the shipped fidelity_ladder.toml)")
    ap.add_argument("--duration", type=float, default=5.0, help="every run's and rollout's length [s] (default 5)")
    ap.add_argument("--discard-time", type=float, default=None, help="override the scenario's discarded "
                    "acceleration phase [s]")
    ap.add_argument("--learn-rollouts", type=int, default=40, help="rollout budget of every learning (default 40)")
    ap.add_argument("--groups", default="gait,impedance,trunk", help="learned groups (default: the seed's gait,impedance,trunk)")
    ap.add_argument("--seed", type=int, default=1, help="seed of every learning (default 1)")
    ap.add_argument("--transfer-sets", default="ideal,hydraulic-first-order-valve,hydraulic",
                    help="sets of the transfer matrix (default ideal,hydraulic-first-order-valve,hydraulic)")
    ap.add_argument("--no-transfer", action="store_true", help="skip the transfer matrix")
    ap.add_argument("--no-energy", action="store_true", help="skip the learning against hydraulic energy")
    ap.add_argument("--trace-leg", type=int, default=0, help="leg whose torque tracking is plotted: 0 LF, 1 RF, "
                    "2 LH, 3 RH (default 0)")
    ap.add_argument("--plant", default=None, help="run every simulation on this plant (a shipped plant such as "
                    "robot-like, or a plant .toml; docs/plants.md); the learnings keep the model")
    where = ap.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=None, help="local processes (default: all cores)")
    where.add_argument("--scheduler", default=None, help="address of a Dask distributed scheduler")
    ap.add_argument("--out", default=None, help="output directory (default runs/fidelity, with --quick "
                    "runs/fidelity-quick: a smoke run never mixes its jobs into the full study's directory)")
    ap.add_argument("--quick", action="store_true", help="smoke run: %s" % ", ".join(f"{k} {v}" for k, v in QUICK.items()))
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    ap.add_argument("--verbose", action="store_true", help="log what runs")
    args = ap.parse_args(argv)
    if args.out is None:
        args.out = "runs/fidelity-quick" if args.quick else "runs/fidelity"
    return args


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    setup_logging(args.verbose)
    from hyq_cosim.studies.fidelity import LADDER_FILE, run_fidelity
    kw = dict(duration=args.duration, discard_time=args.discard_time, learn_rollouts=args.learn_rollouts)
    if args.quick:
        kw.update(QUICK)
    with sigterm_as_interrupt():
        try:
            if args.plant is not None:
                from hyq_cosim.plants import load_plant
                load_plant(args.plant)               # a bad plant is refused before the output directory
            if (code := scheduler_unreachable(args.scheduler)) is not None:
                return code                          # before the output directory is made
            check_output_dir(args.out)               # before any job, like every command
            result = run_fidelity(
                args.scenario, gait=args.gait, ladder=args.ladder or LADDER_FILE, **kw,
                groups=[g.strip() for g in args.groups.split(",") if g.strip()], seed=args.seed,
                transfer=not args.no_transfer,
                transfer_sets=[s.strip() for s in args.transfer_sets.split(",") if s.strip()],
                energy=not args.no_energy, trace_leg=args.trace_leg, workers=args.workers,
                scheduler=args.scheduler, out=args.out, progress=not args.quiet, plant=args.plant,
                command=shlex.join(["python", "-m", "hyq_cosim.fidelity", *argv]))
        except ValueError as exc:
            return error(str(exc))
        except WorkerStartError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_FAILED
        except KeyboardInterrupt:
            print(f"interrupted: finished jobs are recorded in {args.out}/jobs.jsonl; the same command runs "
                  "only what is missing", file=sys.stderr)
            raise                   # the entry point exits with 130 (commands._common.run)
    print(f"report: {result.report} ({result.wall_s:.0f} s)")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())

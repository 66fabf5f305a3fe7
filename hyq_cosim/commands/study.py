"""``python -m hyq_cosim.study``: the seed paper's study, side by side with its numbers, resumable.

Example::

    python -m hyq_cosim.study tables --workers 2 --out runs/tables     # Tables I-II, Figs. 2-5
    python -m hyq_cosim.study all --quick --out /tmp/q                  # every study, tiny budgets (~2 min)
    python -m hyq_cosim.study --resume runs/tables                      # continue an interrupted study

Studies: tables, ablation, full-cycle, repeats, gsn, table3, transfer, all (docs/study.md). Each writes
``report.md``, PNG figures and ``results.json`` into ``--out``. A thin wrapper over
:func:`hyq_cosim.studies.seed.run_study` / :func:`~hyq_cosim.studies.seed.resume_study`: Ctrl-C or SIGTERM
stops the workers, keeps every finished job and exits with 130; ``--resume`` continues to the result the
uninterrupted study would have had.
"""
from __future__ import annotations

import argparse
import math
import sys

from hyq_cosim.processes import WorkerStartError
from hyq_cosim.rundir import check_output_dir
from hyq_cosim.commands._common import (EXIT_FAILED, EXIT_OK, error, scheduler_unreachable, setup_logging,
                                        sigterm_as_interrupt)
from hyq_cosim.studies import seed


def parse_args(argv):
    ap = argparse.ArgumentParser(prog="python -m hyq_cosim.study", description=__doc__.splitlines()[0])
    ap.add_argument("name", nargs="?", help=f"one of {', '.join(seed.NAMES)}, or efficiency (ways to learn "
                    "compared at a budget of robot time; the same command continues it)")
    where = ap.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=None, help="local processes (default: all cores)")
    where.add_argument("--scheduler", default=None, help="address of a Dask distributed scheduler")
    ap.add_argument("--out", default=None, help="study directory (default runs/study-NAME[-quick])")
    ap.add_argument("--resume", default=None, help="continue the study in this directory")
    ap.add_argument("--plant", default=None, help="run every evaluation on this plant (a shipped plant such as "
                    "robot-like, or a plant .toml; docs/plants.md); the learnings keep the model")
    ap.add_argument("--quick", action="store_true", help="tiny budgets: checks the machinery, not the seed")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--verbose", action="store_true", help="log every job")
    return ap.parse_args(argv)


def wall_time_words(seconds: float) -> str:
    """An upper bound of a wall time in words: "under a minute", "at most 12 min", "at most 2.5 h"."""
    if seconds < 60:
        return "under a minute"
    if seconds < 5400:
        return f"at most {math.ceil(seconds / 60):.0f} min"
    return f"at most {math.ceil(seconds / 360) / 10:.1f} h"


def _print_estimate(name: str, quick: bool, workers: int | None, out: str | None = None) -> None:
    where = seed.study_dir(name, quick, out)
    e = seed.estimate_study(name, quick=quick, workers=workers, out=where)
    head = f"study {name}{' (quick)' if quick else ''}: {e['learnings']} learnings and {e['evaluations']} evaluations"
    if e["remaining_jobs"] == 0:
        print(f"{head}, all recorded in {where}: nothing left to run (the report is rebuilt)", file=sys.stderr)
        return
    left = "" if e["remaining_jobs"] == e["jobs"] else f", {e['remaining_jobs']} of them still to run"
    print(f"{head}{left}: at most {e['sim_seconds'] / 3600:.2f} h simulated; at the measured real-time factor "
          f"{e['realtime_factor']:.2f} on {e['workers']} workers {wall_time_words(e['wall_s'])} "
          "(learnings that converge stop early)", file=sys.stderr)


EFFICIENCY = "efficiency"


def _efficiency(args, progress: bool, argv) -> int:
    """``study efficiency``: resumable by running the same command (finished learnings are reused)."""
    import shlex

    from hyq_cosim.studies import efficiency
    if args.plant is not None:
        return error("study efficiency learns and compares on the model; drop --plant")
    out = args.out or f"runs/study-efficiency{'-quick' if args.quick else ''}"
    if (code := scheduler_unreachable(args.scheduler)) is not None:
        return code
    try:
        check_output_dir(out)
    except ValueError as exc:            # an existing file, an unwritable path: one line, not a traceback
        return error(str(exc))
    command = shlex.join(["python", "-m", "hyq_cosim.study", *(sys.argv[1:] if argv is None else argv)])
    with sigterm_as_interrupt():
        try:
            result = efficiency.run_efficiency(out, plan=efficiency.QUICK if args.quick else efficiency.FULL,
                                               workers=args.workers, scheduler=args.scheduler, progress=progress,
                                               command=command)
        except ValueError as exc:
            return error(str(exc))
        except WorkerStartError as exc:
            print(f"error: {exc}\nevery finished learning is kept; the same command continues ({out})",
                  file=sys.stderr)
            return EXIT_FAILED
        except KeyboardInterrupt:
            print(f"interrupted: every finished learning is kept; the same command continues ({out})",
                  file=sys.stderr)
            raise
    for scenario, s in result["scenarios"].items():
        print(f"{scenario}: best {s['best'] or '(none stood)'}")
    print(f"report: {out}/efficiency.md")
    return EXIT_OK


def main(argv=None) -> int:
    args = parse_args(argv)
    setup_logging(args.verbose)
    if not args.resume and not args.name:
        return error(f"give a study ({', '.join(seed.NAMES)}) or --resume DIR")
    if args.resume and (args.name or args.quick or args.out or args.plant):
        return error("--resume DIR continues the study recorded there; give no name, --quick, --out or --plant "
                     "with it")
    if args.workers is not None and args.workers < 1:
        return error(f"--workers {args.workers}: need at least 1")
    progress = not args.quiet
    if not args.resume and (code := scheduler_unreachable(args.scheduler)) is not None:
        return code                 # before any directory (a resumed study's is there: its advice below)
    if args.name == EFFICIENCY:
        return _efficiency(args, progress, argv)
    with sigterm_as_interrupt():
        try:
            if args.resume:
                result = seed.resume_study(args.resume, workers=args.workers, scheduler=args.scheduler,
                                           progress=progress)
            else:
                seed.check_name(args.name)
                if args.plant is not None:
                    from hyq_cosim.plants import load_plant
                    load_plant(args.plant)           # a bad plant is refused before any job
                if args.out:
                    check_output_dir(args.out)       # before any job, like every command
                _print_estimate(args.name, args.quick, args.workers, args.out)
                result = seed.run_study(args.name, out=args.out, workers=args.workers, scheduler=args.scheduler,
                                        quick=args.quick, progress=progress, plant=args.plant)
        except ValueError as exc:
            return error(str(exc))
        except WorkerStartError as exc:
            where = args.resume or args.out or "the study directory"
            print(f"error: {exc}\nevery finished job is kept; continue with python -m hyq_cosim.study --resume "
                  f"{where}", file=sys.stderr)
            return EXIT_FAILED
        except KeyboardInterrupt:
            where = args.resume or args.out or "the study directory"
            print(f"interrupted: workers stopped, every finished job is kept; continue with "
                  f"python -m hyq_cosim.study --resume {where}", file=sys.stderr)
            raise                   # the entry point exits with 130 (commands._common.run)
    print(f"report: {result.report}")
    print(f"results: {result.out / 'results.json'}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())

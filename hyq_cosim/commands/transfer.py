"""``python -m hyq_cosim.transfer``: does a policy keep its gain on a robot that is not the model?

Example::

    python -m hyq_cosim.transfer --policy runs/learn-flat-0.5-pi2-1 --out runs/transfer-flat   # every shipped plant
    python -m hyq_cosim.transfer --policy learned.toml --scenario cobblestones-0.5 --plants payload-5kg robot-like \\
        --terrains 5 --workers 2 --out runs/t
    python -m hyq_cosim.transfer --policy runs/learn-flat-0.5-pi2-1 --sensitivity --out runs/sweep

A thin wrapper over :func:`hyq_cosim.transfer` (:mod:`hyq_cosim.studies.transfer`): the baseline and the
policy on each plant, paired terrains; ``transfer.json``, ``transfer.md`` and ``transfer.png`` in ``--out``.
Bad input (an unknown plant, a missing policy, --terrains below 1) exits 2 before anything runs;
interrupted (Ctrl-C, SIGTERM), the same command runs only what is missing.
"""
from __future__ import annotations

import argparse
import shlex
import sys

from hyq_cosim.commands._common import (EXIT_FAILED, EXIT_OK, announce_native_build, error, setup_logging,
                                        sigterm_as_interrupt)
from hyq_cosim.processes import WorkerStartError
from hyq_cosim.rundir import RunWriteError


def parse_args(argv):
    from hyq_cosim.studies.transfer import TRANSFER_TERRAIN_SEEDS
    ap = argparse.ArgumentParser(prog="python -m hyq_cosim.transfer", description=__doc__.splitlines()[0])
    ap.add_argument("--policy", required=True, metavar="RUN_DIR|PARAMS", help="a learning's run directory (brings "
                    "its scenario) or a params .toml")
    ap.add_argument("--scenario", default=None, help="scenario of a params file (default: the one it was "
                    "learned on, if it is a learning's learned_params.toml; else flat-0.5)")
    ap.add_argument("--plants", nargs="+", default=None, metavar="NAME", help="shipped plant names or plant .toml "
                    "files (default: every shipped plant; nominal is always run, the gain's reference)")
    ap.add_argument("--terrains", type=int, default=3, help="paired terrains on stochastic ground (default 3)")
    ap.add_argument("--first-seed", type=int, default=TRANSFER_TERRAIN_SEEDS,
                    help=f"the first terrain seed (default {TRANSFER_TERRAIN_SEEDS})")
    ap.add_argument("--duration", type=float, default=None, help="override the rollouts' length [s]")
    ap.add_argument("--sensitivity", action="store_true", help="add the one-at-a-time sweep of the plant "
                    "parameters (each at its range's ends, the rest nominal), ranked by the gain it costs")
    where = ap.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=None, help="local processes (default: all cores)")
    where.add_argument("--scheduler", default=None, help="address of a Dask distributed scheduler")
    ap.add_argument("--out", required=True, help="output directory (the same one resumes an interrupted transfer)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--verbose", action="store_true", help="log what runs")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    setup_logging(args.verbose)
    from hyq_cosim.studies.transfer import transfer
    with sigterm_as_interrupt():
        try:
            announce_native_build()
            result = transfer(args.policy, scenario=args.scenario, plants=args.plants, terrains=args.terrains,
                              first_seed=args.first_seed, duration=args.duration, sensitivity=args.sensitivity,
                              workers=args.workers, scheduler=args.scheduler, out=args.out,
                              progress=not args.quiet,
                              command=shlex.join(["python", "-m", "hyq_cosim.transfer", *argv]))
        except ValueError as exc:
            return error(str(exc))
        except (WorkerStartError, RunWriteError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_FAILED
        except KeyboardInterrupt:
            print(f"interrupted: finished rollouts are recorded in {args.out}/results.jsonl; the same command runs "
                  "only what is missing", file=sys.stderr)
            raise                   # the entry point exits with 130 (commands._common.run)
    worst = result.data["plants"][result.data["worst_plant"]]
    kept = worst["gain_kept"]
    print(f"report: {result.report} ({result.wall_s:.0f} s); worst plant {result.data['worst_plant']}: gain kept "
          f"{'n/a' if kept is None or kept != kept else f'{kept:.2f}'} ({worst['failures']} falls); "
          f"falls on all plants: {result.data['total_failures']}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())

"""``python -m hyq_cosim.library``: a policy library over speed and terrain (issue 25).

Example::

    python -m hyq_cosim.library build --out runs/library.json --workers 2           # the default eight contexts
    python -m hyq_cosim.library build --terrains flat --speeds 0.2 0.5 0.8 --out runs/flat-library.json
    python -m hyq_cosim.library show runs/library.json --speed 0.35 --terrain flat  # the joined policy
    python -m hyq_cosim.library check runs/library.json --terrains flat --speeds 0.35 0.65 --out runs/lib-check
    python -m hyq_cosim.library follow runs/library.json --profile 0:0.2 12:1.0 26:0.5 --duration 40 --out runs/cmd

``build`` learns each context (terrain class x desired speed; defaults of ``python -m hyq_cosim.learn``)
into ``<file stem>-runs/`` beside the library file, one after another, and writes the file; run it again
to resume (finished contexts are reused). ``check`` compares the library's policy at speeds it was not
built at with a learning at exactly that context (``check.md``, ``check.png``); ``follow`` trots a
rehearsal that follows a speed command through the library (``command.png``). See
:mod:`hyq_cosim.tuning.library` for how the learnings are joined. Ctrl-C stops the workers and keeps every
checkpoint; the same command resumes.
"""
from __future__ import annotations

import argparse
import math
import shlex
import sys

from hyq_cosim.commands._common import EXIT_FAILED, EXIT_OK, announce_native_build, error, setup_logging, \
    sigterm_as_interrupt
from hyq_cosim.processes import WorkerStartError
from hyq_cosim.rundir import RunDirError, RunWriteError, dumps


def _contexts(args, default):
    """--contexts TERRAIN=V1,V2 ..., or --terrains x --speeds (every terrain at every speed), or the default."""
    if args.contexts:
        if args.terrains is not None or args.speeds is not None:
            raise ValueError("give --contexts, or --terrains with --speeds, not both")
        out = {}
        for item in args.contexts:
            terrain, sep, speeds = item.partition("=")
            try:
                values = [float(v) for v in speeds.split(",")] if sep and speeds else None
            except ValueError:
                values = None
            if values is None or terrain in out:
                raise ValueError(f"--contexts {item!r}: give each terrain once as TERRAIN=SPEED,SPEED "
                                 "(e.g. flat=0.35,0.65 cobblestones=0.4)")
            out[terrain] = values
        return out
    if args.terrains is None and args.speeds is None:
        return default
    if args.terrains is None or args.speeds is None:
        raise ValueError("give --terrains and --speeds together (every terrain is built at every speed), or "
                         "--contexts TERRAIN=SPEEDS, or neither (the default contexts)")
    return {t: list(args.speeds) for t in args.terrains}


def _f(x) -> str:
    return "–" if x is None else f"{x:.4f}"


def parse_args(argv=None):
    from hyq_cosim.tuning.library import DEFAULT_CONTEXTS, TERRAIN_BASES
    ap = argparse.ArgumentParser(prog="python -m hyq_cosim.library", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="action", required=True)
    build = sub.add_parser("build", help="learn every context and write the library file")
    check = sub.add_parser("check", help="the library at speeds it was not built at, against learnings there")
    show = sub.add_parser("show", help="what a library holds, or its policy at one context")
    follow = sub.add_parser("follow", help="a rehearsed trot following a speed command through the library")
    follow.add_argument("library")
    follow.add_argument("--profile", nargs="+", required=True, metavar="T:V",
                        help="from time T [s] on the target speed V [m/s], e.g. 0:0.2 12:1.0 26:0.5")
    follow.add_argument("--duration", type=float, required=True, help="the trot's length [s]")
    follow.add_argument("--scenario", default="flat-0.5", help="the ground (default flat-0.5's)")
    follow.add_argument("--terrain", default="auto", help="auto (read from the robot's signals) or a class")
    follow.add_argument("--accel", type=float, default=0.25, help="the command's rate limit [m/s^2]")
    follow.add_argument("--out", required=True)
    follow.add_argument("--verbose", action="store_true")
    for p in (build, check):
        p.add_argument("--terrains", nargs="+", default=None, choices=sorted(TERRAIN_BASES),
                       help="terrain classes (default: " + "; ".join(f"{t} at {', '.join(map(str, s))} m/s"
                                                                     for t, s in DEFAULT_CONTEXTS.items()) + ")")
        p.add_argument("--speeds", nargs="+", type=float, default=None, help="desired speeds [m/s]")
        p.add_argument("--contexts", nargs="+", default=None, metavar="TERRAIN=SPEEDS",
                       help="per terrain its own speeds, e.g. flat=0.2,0.5,0.8 cobblestones=0.3,0.5")
        p.add_argument("--seed", type=int, default=None, help="learning seed of every context (build: default 1; "
                                                                "check: the library's)")
        where = p.add_mutually_exclusive_group()
        where.add_argument("--workers", type=int, default=None, help="local worker processes (default: all cores)")
        where.add_argument("--scheduler", default=None, help="address of a Dask distributed scheduler")
        p.add_argument("--max-rollouts", type=int, default=None, help="rollout budget of every learning "
                                                                       "(default: learn's)")
        p.add_argument("--quiet", action="store_true", help="no progress bars")
        p.add_argument("--verbose", action="store_true")
    build.add_argument("--out", required=True, help="the library file (.json); the learnings go beside it")
    check.add_argument("library", help="a library file (build's --out)")
    check.add_argument("--out", required=True, help="directory of the check's learnings and report")
    check.add_argument("--evaluation-terrains", type=int, default=0, metavar="N",
                       help="on stones, compare on N further terrains (paired, with a standard error) instead "
                            "of the learning's 5 held-out ones (default 0: those)")
    show.add_argument("library")
    show.add_argument("--speed", type=float, default=None, help="the joined policy at this desired speed [m/s] "
                      "(default: list the library's contexts)")
    show.add_argument("--terrain", default=None, help="with --speed: the terrain class (default flat)")
    show.add_argument("--verbose", action="store_true")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    setup_logging(args.verbose)
    command = "python -m hyq_cosim.library " + shlex.join(sys.argv[1:] if argv is None else argv)
    from hyq_cosim.tuning import library as lib
    with sigterm_as_interrupt():
        try:
            if args.action == "show":
                if args.speed is None and args.terrain is not None:   # else ignored: the listing is every terrain's
                    raise ValueError(f"--terrain {args.terrain} picks the policy at --speed V; give --speed too, or "
                                     "drop --terrain to list every context")
                library = lib.PolicyLibrary.load(args.library)
                if args.speed is None:
                    print(repr(library))
                    for e in library.entries:
                        p = e.provenance
                        print(f"  {lib.context_name(e.terrain, e.speed)}: {p.get('algorithm')}, seed {p.get('seed')}, "
                              f"{p.get('rollouts')} rollouts, CoT {_f(p.get('baseline_cot'))} -> "
                              f"{_f(p.get('learned_cot'))}, commit {p.get('git_commit')}")
                    return EXIT_OK
                from controllers.rcf import params_to_dict
                print(dumps(params_to_dict(library.policy(args.speed, args.terrain or "flat")), indent=2, default=float))
                return EXIT_OK
            if args.action == "follow":
                from hyq_cosim.trials.command import follow_command
                try:
                    profile = [tuple(float(x) for x in item.split(":")) for item in args.profile]
                except ValueError:
                    profile = args.profile
                library = lib.PolicyLibrary.load(args.library)
                from hyq_cosim.trials.command import check_profile
                for _, v in check_profile(profile):          # before the run directory is claimed
                    library.policy(v, "flat" if args.terrain == "auto" else args.terrain)
                from hyq_cosim.trials.trial import trial_dir
                out = trial_dir(args.out, "runs/command")    # never over an earlier trial's CAN log
                s = follow_command(library, profile, duration=args.duration, out=out, scenario=args.scenario,
                                   terrain=args.terrain, accel=args.accel)
                for seg in s["segments"]:
                    mean = seg["mean_speed_mps"]
                    if math.isnan(mean):                      # the segment has no steady sample
                        print(f"target {seg['target']:g} m/s: no steady part before {seg['to_s']:.1f} s (the command "
                              "reached it too late to settle; a longer --duration or an earlier target measures it)")
                        continue
                    print(f"target {seg['target']:g} m/s ({seg['from_s']:.1f}-{seg['to_s']:.1f} s): mean speed "
                          f"{mean:.3f} m/s ({100 * seg['speed_error']:+.1f} %)")
                print(f"status {s['status']}; written: {out}/command.json, command.png, telemetry.csv", file=sys.stderr)
                return EXIT_OK if s["status"] == "ok" else EXIT_FAILED
            options = {} if args.max_rollouts is None else {"max_rollouts": args.max_rollouts}
            progress = not args.quiet
            if args.action == "build":
                contexts = _contexts(args, lib.DEFAULT_CONTEXTS)
                announce_native_build()
                library = lib.build_library(contexts, out=args.out, seed=1 if args.seed is None else args.seed, workers=args.workers,
                                            scheduler=args.scheduler, progress=progress, command=command, **options)
                print(repr(library))
                print(f"written: {args.out} (learnings in {library.provenance['runs']})", file=sys.stderr)
                return EXIT_OK
            contexts = _contexts(args, None)
            if contexts is None:
                raise ValueError("check: give --contexts TERRAIN=SPEEDS, or --terrains and --speeds (speeds the "
                                 "library was not built at)")
            announce_native_build()
            result = lib.check_library(args.library, contexts, out=args.out, seed=args.seed,
                                       evaluation_terrains=args.evaluation_terrains, workers=args.workers,
                                       scheduler=args.scheduler, progress=progress, command=command, **options)
            for r in result["checks"]:
                print(f"{r['terrain']} {r['speed']:g} m/s: library CoT {r['library_cot']:.4f} vs learned "
                      f"{r['learned_cot']:.4f} ({100 * r['cot_vs_learned']:+.1f} %), speed "
                      f"{r['library_speed_mps']:.3f} m/s ({100 * r['speed_error']:+.1f} %), falls "
                      f"{r['library_falls']}: {'within' if r['within_tolerance'] else 'NOT within'} tolerance")
            print(f"written: {args.out}/check.md, check.png, check.json", file=sys.stderr)
            return EXIT_OK if result["all_within_tolerance"] else EXIT_FAILED
        except (ValueError, RunDirError) as exc:
            return error(str(exc))
        except (WorkerStartError, RunWriteError, RuntimeError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_FAILED
        except KeyboardInterrupt:
            print("interrupted: workers stopped, every learning's checkpoint kept; the same command resumes",
                  file=sys.stderr)
            raise

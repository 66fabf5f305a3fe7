"""``python -m hyq_cosim.trial``: a gait on HyQ's joint boards over CAN, or its rehearsal in simulation.

    python -m hyq_cosim.trial --rehearse --scenario flat-0.5 --duration 4 --out runs/trial
    python -m hyq_cosim.trial --bus-config buses.toml --dry-run --out runs/check
    python -m hyq_cosim.trial --rehearse --excite --plant robot-like --out runs/excite   # on a stand: joint chirps
    python -m hyq_cosim.trial --compare runs/standard runs/learned --out runs/fig9

A thin wrapper over :func:`hyq_cosim.rehearse`, :func:`hyq_cosim.trial` and
:func:`hyq_cosim.trials.trial.compare` (see :mod:`hyq_cosim.trials.trial`). Ctrl-C and SIGTERM end the
cyclic loop through its fail-safe exit (HOLD to every board, then shutdown): exit 130 / 143.
A hard-wired e-stop remains mandatory on the robot: the software supervisor is a second line of defence.
"""
from __future__ import annotations

import argparse
import sys

from hw.realtime import Terminated, sigterm_as_exception

from hyq_cosim.commands._common import EXIT_FAILED, EXIT_OK, announce_native_build, error, sigint_as_interrupt
from hyq_cosim.commands.simulate import format_table
from hyq_cosim.figures.rrd import ViewerExtraMissing, require_rerun
from hyq_cosim.rundir import next_free_dir
from hyq_cosim.trials import trial as trials

SHOWN = ("mode", "scenario", "status", "cause", "duration_s", "frames_sent", "frames_received", "mean_speed_mps",
         "cot_mech", "params_source")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hyq_cosim.trial", description=__doc__.splitlines()[0])
    ap.add_argument("--rehearse", action="store_true", help="run against the simulated robot")
    ap.add_argument("--bus-config", default=None, help="TOML with four [[bus]] tables (interface, channel, bitrate)")
    ap.add_argument("--compare", nargs="+", default=None, metavar="DIR",
                    help="Fig. 9 and Table III of earlier trial directories (e.g. standard and learned)")
    ap.add_argument("--params", default=None, help="learned values: a learning run's learned_params.toml or its "
                    "directory (unset ones: the scenario's hand-tuned baseline)")
    ap.add_argument("--scenario", default=None, help="a shipped scenario or a scenario .toml (default: the one "
                    "--params were learned on, if they are a learning's; else flat-0.5)")
    ap.add_argument("--plant", default=None, help="--rehearse: the simulated robot's deviations from the model, "
                    "CAN latency and jitter included: a shipped plant (nominal ... robot-like) or a plant .toml")
    ap.add_argument("--duration", type=float, default=None, help="seconds of gait (default 5; not with --excite, "
                    "whose sweep has its own)")
    ap.add_argument("--dry-run", action="store_true", help="everything but enabling the boards")
    ap.add_argument("--excite", action="store_true", help="the robot on a stand (feet clear of the ground): every "
                    "joint swept by a chirp for the calibration (hyq_cosim.trials.excite; 13 s)")
    ap.add_argument("--out", default=None, help="a new directory (default: the first free runs/trial, runs/trial-2, "
                    "...; --compare: runs/compare)")
    ap.add_argument("--rerun", action="store_true", help="also write trial.rrd, a Rerun recording of the trial's "
                    "feedback and setpoints (open it with rerun DIR/trial.rrd; needs the viewer extra: "
                    "pip install '.[viewer]'; docs/viewer.md)")
    args = ap.parse_args(argv)
    if args.compare:
        if args.rerun:
            return error("--rerun records a trial (--rehearse or --bus-config), not --compare: drop --rerun, and "
                         "open the compared trials' own recordings together (rerun A/trial.rrd B/trial.rrd)")
        try:
            path = trials.compare({d: d for d in args.compare}, args.out or "runs/compare")
        except (OSError, KeyError, ValueError) as exc:
            return error(f"--compare: {exc}")
        print(f"wrote {path} and {path.with_name('table3.md')}")
        return EXIT_OK
    try:
        if args.rerun:
            require_rerun()         # before the boards are touched: a missing viewer extra is refused at once
        if args.rehearse == bool(args.bus_config):
            raise ValueError("give exactly one of --rehearse or --bus-config FILE")
        if args.excite and args.duration is not None:
            raise ValueError("--duration does not apply to --excite: the sweep lasts 12 s plus 1 s at rest "
                             "(hyq_cosim.trials.excite.Excitation)")
        if args.duration is None:
            args.duration = 5.0
        if not (0 < args.duration < float("inf")):
            raise ValueError(f"--duration {args.duration} must be > 0 s")
        if args.dry_run and args.rehearse:
            raise ValueError("--dry-run applies to --bus-config (everything but enabling the boards); a rehearsal "
                             "drives simulated boards: drop --dry-run")
        if args.plant is not None and not args.rehearse:
            raise ValueError("--plant applies to --rehearse: on the buses the robot itself is the plant")
        from hyq_cosim.cosim.run import scenario_for_params
        if args.scenario is None and args.params is not None:
            args.scenario = scenario_for_params(None, args.params)
            if not isinstance(args.scenario, str):              # before anything moves: what it will trot
                print(f"scenario {args.scenario.name} (v* = {args.scenario.desired_speed:g} m/s): the one "
                      "--params were learned on; give --scenario to choose another", file=sys.stderr)
        args.scenario = args.scenario or "flat-0.5"
        if not args.excite:
            from hyq_cosim.cosim.scenario import load_scenario
            sc = args.scenario if not isinstance(args.scenario, str) else load_scenario(args.scenario)
            if args.duration <= sc.discard_time:     # the summary's cost and CoT would measure the start-up only
                print(f"warning: --duration {args.duration:g} s ends inside {sc.name}'s {sc.discard_time:g} s "
                      "acceleration phase: the summary's cost terms, CoT and Fig. 9 measure the start-up ramp, not "
                      "the gait", file=sys.stderr)
        out = args.out or next_free_dir("runs/trial")       # a new directory for every trial
        announce_native_build()
        # Ctrl-C (even if the shell that started us left SIGINT ignored) and SIGTERM end the loop through
        # its fail-safe exit
        with sigint_as_interrupt(), sigterm_as_exception():
            if args.rehearse:
                result = trials.rehearse(args.scenario, params=args.params, duration=args.duration, out=out,
                                         plant=args.plant, excite=args.excite)
            else:
                result = trials.trial(args.scenario, bus_config=args.bus_config, params=args.params,
                                      duration=args.duration, out=out, dry_run=args.dry_run, excite=args.excite)
    except (ValueError, ViewerExtraMissing) as exc:
        return error(str(exc))
    except KeyboardInterrupt:
        print("interrupted: the boards were sent HOLD and shut down", file=sys.stderr)
        raise                       # the entry point exits with 130 (commands._common.run)
    except Terminated:
        print("terminated: the boards were sent HOLD and shut down", file=sys.stderr)
        return 143
    shown = {k: result.summary[k] for k in SHOWN if k in result.summary}
    realtime = result.summary.get("realtime", {})
    shown.update({f"realtime.{k}": v for k, v in realtime.items() if not isinstance(v, (dict, list)) and k != "clock"})
    shown["faults"] = len(result.summary.get("faults", []))
    print(format_table({k: "null" if v is None else v for k, v in shown.items()}))
    if "clock" in realtime:
        print(f"note: {realtime['clock']}")
    print(f"wrote frames.blf, telemetry.csv, summary.json and figures to {result.out}")
    if args.rerun:
        recording = result.rerun()
        print(f"wrote {recording} (open it with: rerun {recording})" if recording else
              "no trial.rrd: no control cycle ran (a dry run)")
    return EXIT_OK if result.ok else EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())

"""``python -m hyq_cosim.calibrate TRIAL_DIR... [--fit actuators,robot,learned,sensing] [--parameters a,b] --out DIR``: fit the plant to trial logs.

Reads each trial's or rehearsal's ``frames.blf`` (what the PC sent and received). ``actuators``: replays
the setpoints through the actuator chains against the logged joint motion and fits the actuator
parameters per joint kind. ``robot``: the trunk's mass and CoM from the static balance of the legs'
forces (joint torques, angles and the IMU's attitude). Writes ``DIR/plant.toml`` (``--plant`` of simulate, transfer, trial --rehearse), ``calibration.md``
and ``calibration.json`` (docs/calibration.md). Bad input: exit 2 before any replay.

``python -m hyq_cosim.calibrate --loop PLANT [--scenario S] [--workers N] --out DIR``: the whole loop on a
plant variant standing in for the robot -- trial, calibrate, learn on the calibrated model, trial again,
beside the policy learned on the nominal model (hyq_cosim.calibration.loop).
"""
from __future__ import annotations

import argparse
import sys


def main(argv=None) -> int:
    from hyq_cosim.calibration import calibrate
    from hyq_cosim.calibration.actuators import DEFAULT_PARAMETERS

    ap = argparse.ArgumentParser(prog="python -m hyq_cosim.calibrate", description=__doc__.splitlines()[0])
    ap.add_argument("trials", nargs="*", metavar="TRIAL_DIR", help="trial or rehearsal directories (frames.blf)")
    ap.add_argument("--loop", metavar="PLANT", help="instead of TRIAL_DIRs: the loop on this plant (shipped name or "
                    ".toml): trial -> calibrate -> learn on the calibrated model -> trial, beside nominal learning")
    ap.add_argument("--scenario", default="flat-0.5", help="with --loop: the scenario trialled and learned")
    ap.add_argument("--workers", type=int, default=None, help="processes for the fit's replays and, with --loop, the learnings (default: all cores; "
                         "the result is the same)")
    ap.add_argument("--fit", default="actuators",
                    help="what to fit, comma-separated: actuators, robot (trunk mass and CoM), learned (a data-driven "
                         "actuator model as FMUs), sensing (noise levels, the gyro's bias)")
    ap.add_argument("--parameters", default=",".join(DEFAULT_PARAMETERS),
                    help="actuator parameters fitted per joint kind (docs/plants.md names)")
    ap.add_argument("--set", default="hydraulic", help="the actuator set the logs are replayed through")
    ap.add_argument("--out", required=True, help="new directory for plant.toml, calibration.md, calibration.json")
    args = ap.parse_args(argv)
    if bool(args.trials) == bool(args.loop):
        print("error: give TRIAL_DIRs to calibrate from, or --loop PLANT for the whole loop (not both)", file=sys.stderr)
        return 2
    if args.loop:
        from hyq_cosim.calibration.loop import calibration_loop
        from hyq_cosim.commands._common import sigint_as_interrupt, sigterm_as_interrupt
        fit = "actuators,robot" if args.fit == "actuators" else args.fit      # the loop's default: both
        try:
            with sigint_as_interrupt(), sigterm_as_interrupt():
                report = calibration_loop(args.loop, scenario=args.scenario, out=args.out, workers=args.workers, fit=fit,
                                          command=" ".join(["python -m hyq_cosim.calibrate",
                                                            *(sys.argv[1:] if argv is None else argv)]))
        except (ValueError, RuntimeError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print(f"interrupted: the finished steps and the learnings' checkpoints are in {args.out}; the same "
                  "command goes on from there", file=sys.stderr)
            raise                   # the entry point exits with 130 (commands._common.run)
        for t in report["trials"]:
            gain = "" if t["gain_vs_baseline"] is None else f", {100 * t['gain_vs_baseline']:+.1f} % vs baseline"
            print(f"{t['policy']:20s} {t['status']}{gain}")
        print(f"wrote {args.out}/loop.md")
        return 0
    try:
        result = calibrate(args.trials, fit=args.fit, out=args.out, parameters=args.parameters.split(","),
                           actuators=args.set, workers=args.workers)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    fitted = (result.report["parameters"] + result.report.get("robot", {}).get("parameters", [])
              + result.report.get("sensing", {}).get("parameters", []))
    ok = [p["key"] for p in fitted if p["identifiable"]]
    print(f"{len(ok)} of {len(fitted)} parameters identifiable; wrote "
          f"{result.out / 'plant.toml'} and {result.out / 'calibration.md'}")
    if "learned" in result.report:
        from hyq_cosim.calibration import LEARNED_DIR
        held = result.report["learned"]["held_out"]
        rms = ", ".join(f"{kind} {max(h['learned'][kind]['tau_rms_nm'] for h in held):.2f}"
                        for kind in result.report["learned"]["kinds"])
        print(f"learned actuator model: held-out torque RMS error {rms} N m; actuator set "
              f"{result.out / LEARNED_DIR / result.report['learned']['actuator_set']}")
        check = result.report["learned"]["closed_loop"]
        if check["status"] != "ok":
            print(f"warning: the learned set does not walk the {check['scenario']} baseline in closed loop "
                  f"({check['status']}: {check['cause']}); do not use it in a co-simulation", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

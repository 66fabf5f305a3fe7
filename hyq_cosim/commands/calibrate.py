"""``python -m hyq_cosim.calibrate TRIAL_DIR... [--fit actuators,robot] [--parameters a,b] --out DIR``: fit the plant to trial logs.

Reads each trial's or rehearsal's ``frames.blf`` (what the PC sent and received). ``actuators``: replays
the setpoints through the actuator chains against the logged joint motion and fits the actuator
parameters per joint kind. ``robot``: the trunk's mass and CoM from the static balance of the legs'
forces (joint torques, angles and the IMU's attitude). Writes ``DIR/plant.toml`` (``--plant`` of simulate, transfer, trial --rehearse), ``calibration.md``
and ``calibration.json`` (docs/calibration.md). Bad input: exit 2 before any replay.
"""
from __future__ import annotations

import argparse
import sys


def main(argv=None) -> int:
    from hyq_cosim.calibration import calibrate
    from hyq_cosim.calibration.actuators import DEFAULT_PARAMETERS

    ap = argparse.ArgumentParser(prog="python -m hyq_cosim.calibrate", description=__doc__.splitlines()[0])
    ap.add_argument("trials", nargs="+", metavar="TRIAL_DIR", help="trial or rehearsal directories (frames.blf)")
    ap.add_argument("--fit", default="actuators",
                    help="what to fit, comma-separated: actuators, robot (trunk mass and CoM); sensing: not yet")
    ap.add_argument("--parameters", default=",".join(DEFAULT_PARAMETERS),
                    help="actuator parameters fitted per joint kind (docs/plants.md names)")
    ap.add_argument("--set", default="hydraulic", help="the actuator set the logs are replayed through")
    ap.add_argument("--out", required=True, help="new directory for plant.toml, calibration.md, calibration.json")
    args = ap.parse_args(argv)
    try:
        result = calibrate(args.trials, fit=args.fit, out=args.out, parameters=args.parameters.split(","),
                           actuators=args.set)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    fitted = result.report["parameters"] + result.report.get("robot", {}).get("parameters", [])
    ok = [p["key"] for p in fitted if p["identifiable"]]
    print(f"{len(ok)} of {len(fitted)} parameters identifiable; wrote "
          f"{result.out / 'plant.toml'} and {result.out / 'calibration.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

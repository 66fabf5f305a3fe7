"""``python -m hyq_cosim.bandwidth [--set hydraulic] [--out DIR]``: HyQ's blocked-joint torque tracking.

Runs ``actuators.bandwidth`` on HyQ's joints from the URDF, held at the home pose: prints the step
overshoot, 10-90 % rise time and -3 dB bandwidth for one HAA (vane) and one HFE and KFE (cylinder)
joint, and writes ``torque_bode.png`` and ``torque_step.png`` to ``--out``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from actuators.bandwidth import study, write_figures

from hyq_cosim.cosim.master import joint_infos
from hyq_cosim.robot.description import HOME_POSE, load_hyq
from hyq_cosim.rundir import claim_run_dir


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hyq_cosim.bandwidth", description=__doc__.splitlines()[0])
    ap.add_argument("--set", default="hydraulic", help="actuator set (name or TOML path)")
    ap.add_argument("--out", default=None, help="directory for torque_bode.png and torque_step.png")
    args = ap.parse_args(argv)
    if args.out:
        try:
            claim_run_dir(args.out, "bandwidth")       # before the study, not after it
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    result = study(joint_infos(load_hyq()), HOME_POSE, args.set,
                   {"HAA (vane)": 0, "HFE (cylinder)": 1, "KFE (cylinder)": 2})
    print(f"{'joint':<16} {'overshoot':>10} {'rise 10-90 [ms]':>16} {'-3 dB [Hz]':>11}")
    for name, row in result["joints"].items():
        print(f"{name:<16} {100 * row['overshoot']:>9.1f}% {1e3 * row['rise_time_s']:>16.1f} {row['bandwidth_hz']:>11.1f}")
    if args.out:
        paths = write_figures(result, Path(args.out))
        print(f"wrote {' and '.join(str(p) for p in paths)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""``python -m hyq_cosim.bandwidth [--set hydraulic] [--plant NAME|FILE] [--out DIR]``: HyQ's blocked-joint torque tracking.

Runs ``actuators.bandwidth`` on HyQ's joints from the URDF, held at the home pose: prints the step
overshoot, 10-90 % rise time and -3 dB bandwidth for one HAA (vane) and one HFE and KFE (cylinder)
joint, and writes ``torque_bode.png`` and ``torque_step.png`` to ``--out``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import tempfile

from actuators.bandwidth import study, write_figures
from actuators.sets import write_set

from hyq_cosim.cosim.master import joint_infos
from hyq_cosim.plants import load_plant
from hyq_cosim.plants.apply import plant_actuator_spec
from hyq_cosim.robot.description import HOME_POSE, load_hyq
from hyq_cosim.rundir import claim_run_dir


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hyq_cosim.bandwidth", description=__doc__.splitlines()[0])
    ap.add_argument("--set", default="hydraulic", help="actuator set (name or TOML path)")
    ap.add_argument("--plant", default=None, help="measure the actuators of this plant (e.g. valve-100hz, or a plant "
                    ".toml; docs/plants.md): its valve, cylinder and vane values in the set, the firmware's nominal")
    ap.add_argument("--out", default=None, help="directory for torque_bode.png and torque_step.png")
    args = ap.parse_args(argv)
    try:
        plant = load_plant(args.plant)
        from actuators.sets import load_set_spec
        load_set_spec(args.set)                        # an unknown set: one line, before the directory is made
        if args.out:
            claim_run_dir(args.out, "bandwidth")       # before the study, not after it
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        spec, _ = plant_actuator_spec(plant, args.set)
        set_name = args.set if spec is None else str(write_set(*spec, Path(tmp) / f"{plant.name}.toml"))
        result = study(joint_infos(load_hyq()), HOME_POSE, set_name,
                       {"HAA (vane)": 0, "HFE (cylinder)": 1, "KFE (cylinder)": 2})
    if not plant.is_nominal:
        print(f"plant {plant.name}: actuator set {args.set} with its values")
    print(f"{'joint':<16} {'overshoot':>10} {'rise 10-90 [ms]':>16} {'-3 dB [Hz]':>11}")
    for name, row in result["joints"].items():
        print(f"{name:<16} {100 * row['overshoot']:>9.1f}% {1e3 * row['rise_time_s']:>16.1f} {row['bandwidth_hz']:>11.1f}")
    if args.out:
        paths = write_figures(result, Path(args.out))
        print(f"wrote {' and '.join(str(p) for p in paths)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

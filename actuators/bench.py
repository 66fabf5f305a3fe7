"""Cost of one 1 ms communication step of all 12 joints' actuator chains: native fast path vs fmpy.

``python -m actuators.bench`` prints microseconds per step for each shipped set through the native chain,
and for the hydraulic set the same exchange written with fmpy's high-level ``setFloat64`` / ``doStep``
/ ``getFloat64`` calls (what the fast path replaces), with the ratio.
"""
from __future__ import annotations

import time

import numpy as np

from .bandwidth import HOME, HYQ_JOINTS
from .sets import ActuatorSet, available_sets


def fast_path_us(set_name: str, n: int = 3000) -> float:
    s = ActuatorSet(set_name, HYQ_JOINTS)
    z = np.zeros(12)
    s.set_setpoints(HOME, z, np.full(12, 20.0), np.full(12, 200.0), np.full(12, 5.0))
    qd = np.full(12, 0.2)
    for _ in range(200):
        s.step(HOME, qd)
    t0 = time.perf_counter()
    for _ in range(n):
        s.step(HOME, qd)
    us = (time.perf_counter() - t0) / n * 1e6
    s.close()
    return us


def fmpy_high_level_us(n: int = 300) -> float:
    """The hydraulic set's exchange (12 controllers, valves, 4 vanes, 8 cylinders) with fmpy calls."""
    s = ActuatorSet("hydraulic", HYQ_JOINTS)
    inst = {i.name.split(".", 1)[1]: i for i in s.instances}
    groups = [("haa", [0, 3, 6, 9], "vane"), ("hfe_kfe", [1, 2, 4, 5, 7, 8, 10, 11], "cylinder")]
    z = np.zeros(12)
    qd = np.full(12, 0.2)

    def step(t):
        for g, idx, act in groups:
            jc, valve, a = inst[f"{g}.joint_controller"], inst[f"{g}.valve"], inst[f"{g}.{act}"]
            for name, value in (("q_d", HOME[idx]), ("qd_d", z[idx]), ("tau_ff", np.full(len(idx), 20.0)),
                                ("kp", np.full(len(idx), 200.0)), ("kd", np.full(len(idx), 5.0)),
                                ("q", HOME[idx]), ("qd", qd[idx]), ("p_A", a.get("p_A")), ("p_B", a.get("p_B")),
                                ("lever", np.ones(len(idx)))):
                jc.set(name, value)
            jc.slave.doStep(t, 1e-3)
            valve.set("u", jc.get("u"))
            valve.slave.doStep(t, 1e-3)
            a.set("xv", valve.get("xv"))
            if act == "cylinder":
                a.set("x", np.full(len(idx), 0.04))
                a.set("xdot", qd[idx] * 0.03)
            else:
                a.set("theta", HOME[idx])
                a.set("theta_dot", qd[idx])
            a.slave.doStep(t, 1e-3)
            a.get("p_A"), a.get("p_B"), a.get("Q_s"), a.get("Q_r")
            a.get("F" if act == "cylinder" else "tau")

    for k in range(20):
        step(k * 1e-3)
    t0 = time.perf_counter()
    for k in range(n):
        step((20 + k) * 1e-3)
    us = (time.perf_counter() - t0) / n * 1e6
    s.close()
    return us


def main(argv=None) -> int:
    print(f"{'actuator set / path':<40} {'us per 1 ms step':>17}")
    fast = {}
    for name in available_sets():
        fast[name] = fast_path_us(name)
        print(f"{name + ' (native chain)':<40} {fast[name]:>17.1f}")
    slow = fmpy_high_level_us()
    print(f"{'hydraulic (fmpy high-level calls)':<40} {slow:>17.1f}")
    print(f"\nfast path speed-up on the hydraulic set: {slow / fast['hydraulic']:.1f}x (target: <= 40 us native)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

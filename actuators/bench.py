"""Cost of one 1 ms communication step of all joints' actuator chains: native fast path vs fmpy.

``report(joints, home)`` (run for HyQ by ``python -m hyq_cosim.bench``) prints microseconds per step for
each shipped set through the native chain, and for the hydraulic set the same exchange written with
fmpy's high-level ``setFloat64`` / ``doStep`` / ``getFloat64`` calls (what the fast path replaces).
"""
from __future__ import annotations

import time

import numpy as np

from .sets import ActuatorSet, available_sets


def fast_path_us(set_name: str, joints, home, n: int = 3000) -> float:
    s = ActuatorSet(set_name, joints)
    nj = len(joints)
    z = np.zeros(nj)
    s.set_setpoints(home, z, np.full(nj, 20.0), np.full(nj, 200.0), np.full(nj, 5.0))
    qd = np.full(nj, 0.2)
    for _ in range(200):
        s.step(home, qd)
    t0 = time.perf_counter()
    for _ in range(n):
        s.step(home, qd)
    us = (time.perf_counter() - t0) / n * 1e6
    s.close()
    return us


def fmpy_high_level_us(joints, home, n: int = 300) -> float:
    """The hydraulic set's exchange (controllers, valves, vanes for HAA, cylinders) with fmpy calls."""
    s = ActuatorSet("hydraulic", joints)
    inst = {i.name.split(".", 1)[1]: i for i in s.instances}
    kinds = [j.kind for j in joints]
    groups = [("haa", [k for k, c in enumerate(kinds) if c == "haa"], "vane"),
              ("hfe_kfe", [k for k, c in enumerate(kinds) if c in ("hfe", "kfe")], "cylinder")]
    home = np.asarray(home)
    z = np.zeros(len(joints))
    qd = np.full(len(joints), 0.2)

    def step(t):
        for g, idx, act in groups:
            jc, valve, a = inst[f"{g}.joint_controller"], inst[f"{g}.valve"], inst[f"{g}.{act}"]
            for name, value in (("q_d", home[idx]), ("qd_d", z[idx]), ("tau_ff", np.full(len(idx), 20.0)),
                                ("kp", np.full(len(idx), 200.0)), ("kd", np.full(len(idx), 5.0)),
                                ("q", home[idx]), ("qd", qd[idx]), ("p_A", a.get("p_A")), ("p_B", a.get("p_B")),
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
                a.set("theta", home[idx])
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


def report(joints, home) -> None:
    print(f"{'actuator set / path':<40} {'us per 1 ms step':>17}")
    fast = {}
    for name in available_sets():
        fast[name] = fast_path_us(name, joints, home)
        print(f"{name + ' (native chain)':<40} {fast[name]:>17.1f}")
    slow = fmpy_high_level_us(joints, home)
    print(f"{'hydraulic (fmpy high-level calls)':<40} {slow:>17.1f}")
    print(f"\nfast path speed-up on the hydraulic set: {slow / fast['hydraulic']:.1f}x (target: <= 40 us native)")

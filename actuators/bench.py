"""Cost of one 1 ms communication step of all joints' actuator chains: native fast path vs fmpy.

``report(joints, home)`` (run for HyQ by ``python -m hyq_cosim.bench``) prints microseconds per step for
each shipped set through the native chain, and for the hydraulic set the same exchange written with fmpy
in two ways: naive high-level calls (``FMUInstance.set`` / ``get``: one variable per call, new lists every
call) and a reasonable fmpy loop (preallocated buffers, one batched ``fmi3SetFloat64`` / ``fmi3DoStep`` /
``fmi3GetFloat64`` per FMU and step through fmpy's low-level wrappers). Both ratios come from one run.
It also times building an actuator set (the per-rollout set-up) with every FMU read and unzipped again
(``clear_fmu_cache`` first, what each rollout did before the cache) and from the per-process FMU cache.
"""
from __future__ import annotations

import ctypes
import time

import numpy as np

from .fmu import clear_fmu_cache
from .sets import ActuatorSet, available_sets



def _us_per_step(step, warmup: int, n: int) -> float:
    """Microseconds per call of ``step(t)`` over ``n`` 1 ms steps, after ``warmup`` untimed ones."""
    for k in range(warmup):
        step(k * 1e-3)
    t0 = time.perf_counter()
    for k in range(n):
        step((warmup + k) * 1e-3)
    return (time.perf_counter() - t0) / n * 1e6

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

    us = _us_per_step(step, warmup=20, n=n)
    s.close()
    return us


class _Batch:
    """One FMU instance's exchange as preallocated ctypes arrays: all inputs in one set call, all
    outputs in one get call (the value references concatenated, the values back to back)."""

    def __init__(self, inst, inputs: list[str], outputs: list[str]):
        from fmpy.fmi3 import fmi3Boolean, fmi3Float64, fmi3ValueReference
        self.slave, self.comp = inst.slave, inst.slave.component
        info = inst.fmu.variables
        self.n = info[inputs[0]].size
        self.in_vr = (fmi3ValueReference * len(inputs))(*[info[v].vr for v in inputs])
        self.out_vr = (fmi3ValueReference * len(outputs))(*[info[v].vr for v in outputs])
        self.n_in, self.n_out = len(inputs), len(outputs)
        self.inp = np.zeros(self.n_in * self.n)            # the values, viewed by the FMU through a pointer
        self.out = np.zeros(self.n_out * self.n)
        self.in_ptr = self.inp.ctypes.data_as(ctypes.POINTER(fmi3Float64))
        self.out_ptr = self.out.ctypes.data_as(ctypes.POINTER(fmi3Float64))
        self.flags = [fmi3Boolean() for _ in range(3)] + [fmi3Float64()]
        self.refs = [ctypes.byref(f) for f in self.flags]

    def step(self, t: float, h: float) -> None:
        s = self.slave
        s.fmi3SetFloat64(self.comp, self.in_vr, self.n_in, self.in_ptr, self.inp.size)
        s.fmi3DoStep(self.comp, t, h, True, *self.refs)
        s.fmi3GetFloat64(self.comp, self.out_vr, self.n_out, self.out_ptr, self.out.size)


def fmpy_low_level_us(joints, home, n: int = 2000) -> float:
    """The hydraulic set's exchange as a reasonable fmpy loop: preallocated buffers and one batched
    low-level call per FMU for inputs, step and outputs."""
    s = ActuatorSet("hydraulic", joints)
    inst = {i.name.split(".", 1)[1]: i for i in s.instances}
    kinds = [j.kind for j in joints]
    home = np.asarray(home)
    qd = np.full(len(joints), 0.2)
    groups = []
    for g, act, pos in (("haa", "vane", "theta"), ("hfe_kfe", "cylinder", "x")):
        idx = np.array([k for k, c in enumerate(kinds) if (c == "haa") == (g == "haa")])
        jc = _Batch(inst[f"{g}.joint_controller"], ["q_d", "qd_d", "tau_ff", "kp", "kd", "q", "qd", "p_A", "p_B",
                                                     "lever"], ["u", "tau_ref"])
        valve = _Batch(inst[f"{g}.valve"], ["u"], ["xv"])
        force = "tau" if act == "vane" else "F"
        a = _Batch(inst[f"{g}.{act}"], ["xv", pos, "theta_dot" if act == "vane" else "xdot"],
                   [force, "p_A", "p_B", "Q_s", "Q_r"])
        m = idx.size
        jc.inp[0:m], jc.inp[2 * m:3 * m] = home[idx], 20.0          # setpoints held over the run
        jc.inp[3 * m:4 * m], jc.inp[4 * m:5 * m], jc.inp[9 * m:] = 200.0, 5.0, 1.0
        a.out[m:3 * m] = np.concatenate([inst[f"{g}.{act}"].get("p_A"), inst[f"{g}.{act}"].get("p_B")])
        groups.append((idx, m, jc, valve, a, act))

    def step(t):
        for idx, m, jc, valve, a, act in groups:
            jc.inp[5 * m:6 * m] = home[idx]                 # measured joint state
            jc.inp[6 * m:7 * m] = qd[idx]
            jc.inp[7 * m:9 * m] = a.out[m:3 * m]            # pressures of the previous step
            jc.step(t, 1e-3)
            valve.inp[:] = jc.out[:m]
            valve.step(t, 1e-3)
            a.inp[:m] = valve.out
            if act == "cylinder":
                a.inp[m:2 * m] = 0.04
                a.inp[2 * m:] = qd[idx] * 0.03
            else:
                a.inp[m:2 * m] = home[idx]
                a.inp[2 * m:] = qd[idx]
            a.step(t, 1e-3)

    us = _us_per_step(step, warmup=200, n=n)
    s.close()
    return us


def setup_ms(set_name: str, joints, n: int = 10, cold: bool = False) -> float:
    """Milliseconds to build (and close) an actuator set, the median of ``n``. ``cold``: every FMU is
    read and unzipped again each time (the cache cleared first), as each rollout did before the cache."""
    times = []
    ActuatorSet(set_name, joints).close()                # FMUs built and the chain compiled beforehand
    for _ in range(n):
        if cold:
            clear_fmu_cache()
        t0 = time.perf_counter()
        ActuatorSet(set_name, joints).close()
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times))


def report(joints, home) -> None:
    print(f"{'actuator set / path':<48} {'us per 1 ms step':>17}")
    fast = {}
    for name in available_sets():
        fast[name] = fast_path_us(name, joints, home)
        print(f"{name + ' (native chain)':<48} {fast[name]:>17.1f}")
    low = fmpy_low_level_us(joints, home)
    print(f"{'hydraulic (fmpy: preallocated, batched calls)':<48} {low:>17.1f}")
    slow = fmpy_high_level_us(joints, home)
    print(f"{'hydraulic (fmpy: naive high-level calls)':<48} {slow:>17.1f}")
    print(f"\nnative chain speed-up on the hydraulic set: {low / fast['hydraulic']:.1f}x over a reasonable fmpy "
          f"loop, {slow / fast['hydraulic']:.1f}x over naive fmpy calls (target: <= 40 us native)")
    cold, warm = setup_ms("hydraulic", joints, cold=True), setup_ms("hydraulic", joints)
    print(f"building the hydraulic set (per rollout): {cold:.1f} ms reading and unzipping every FMU, "
          f"{warm:.1f} ms from the per-process FMU cache ({cold / warm:.1f}x)")

"""``python -m hyq_cosim.bench``: how fast the multibody model runs on this machine.

Prints, as tables: wall seconds per simulated second and multibody steps per second for standing and the
sine trot on both terrains (median of ``--repeats`` runs), where a step's time goes (Exudyn's solver
timers plus the native kernel), and the cost of a state readout and of a torque update in microseconds.
Then the actuator chains of all 12 joints per 1 ms step, native fast path vs fmpy's high-level calls.
Targets: model wall <= 0.2 s per simulated second with contact (>= 5x real time on one core); the
hydraulic actuator set <= 40 us per 1 ms step; the compiled RCF <= 10 us per call. Then the RCF per
call (CasADi in Python, compiled fast path, FMU) and the full co-simulation (flat-0.5 and
cobblestones-0.5, hydraulic and ideal sets) with the share of multibody, FMUs, controller and glue.
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from hyq_cosim.multibody.config import ModelConfig
from hyq_cosim.robot.description import load_hyq
from hyq_cosim.multibody.terrain import TerrainConfig


def _time_per_call(fn, n: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


def bench_gaits(duration: float, repeats: int) -> list[tuple]:
    from hyq_cosim.multibody.testrun import run

    rows = []
    for gait in ("stand", "sine-trot"):
        for terrain in ("flat", "cobblestones"):
            cfg = ModelConfig(terrain=TerrainConfig(kind=terrain, seed=3))
            walls = [run(gait, duration, cfg)[0]["wall_per_sim_s"] for _ in range(repeats)]
            w = statistics.median(walls)
            rows.append((gait, terrain, w, 1.0 / w, 1.0 / (w * cfg.step_size) if w > 0 else float("nan")))
    return rows


def bench_parts() -> dict[str, float]:
    from hyq_cosim.multibody.gaits import StandGait
    from hyq_cosim.multibody.model import HyQModel

    model = HyQModel()
    gait = StandGait(model.robot)
    s = model.state()
    tau = np.zeros(12)
    for _ in range(500):
        model.step(gait.torques(model.time, s.joint_angles, s.joint_velocities))
        s = model.state()
    n = 2000
    res = {
        "communication step (1 ms = 4 multibody steps)": _time_per_call(lambda: model.step(), n),
        "state readout (RobotState)": _time_per_call(model.state, n),
        "torque update (set_joint_torques)": _time_per_call(lambda: model.set_joint_torques(tau), n),
        "native kernel: contact + stops (one call)": _time_per_call(
            lambda: model.kernel.forces(model.kernel.handle, model._p_q, model._p_qd, model._p_tau, model._p_f,
                                        0, None, None, None, None, None), n),
        "stand-gait PD law (Python)": _time_per_call(
            lambda: gait.torques(model.time, s.joint_angles, s.joint_velocities), n),
    }
    timer = model.solver.timer
    steps = model._steps
    for name in ("massMatrix", "factorization", "ODE2RHS", "integrationFormula"):
        res[f"Exudyn {name} per multibody step"] = getattr(timer, name) / steps * 1e6
    return res


def bench_controller() -> dict[str, float]:
    """us per call of the RCF: CasADi in Python, the compiled fast path, and the FMU."""
    import ctypes

    from actuators.fmu import LoadedFMU
    from controllers.rcf import default_params

    from hyq_cosim.cosim.controller import build_controller_fmu, compiled_controller, hyq_rcf
    from hyq_cosim.robot.description import HOME_POSE

    rcf, fast = hyq_rcf(), compiled_controller()
    state = np.r_[np.zeros(5), HOME_POSE, np.zeros(12)]
    p = default_params()
    fast(state, 2.0, p, 0.5)
    inst = LoadedFMU(build_controller_fmu()).instantiate("bench", {"params": p, "v_des": 0.5})
    do_step = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int,
                               ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p)(inst.ptr_do_step)
    flags = [ctypes.c_int() for _ in range(3)] + [ctypes.c_double()]
    refs = [ctypes.byref(f) for f in flags]
    res = {
        "RCF: CasADi function called from Python": _time_per_call(lambda: rcf.function(state, 2.0, p, 0.5), 200),
        "RCF: compiled, preallocated fast path": _time_per_call(fast.evaluate, 5000),
        "RCF: FMU doStep through its function pointer": _time_per_call(
            lambda: do_step(inst.ptr_instance, 2.0, 0.004, 1, *refs), 5000),
    }
    inst.close()
    return res


def bench_cosim(duration: float = 3.0) -> list[tuple]:
    """Full co-simulation: wall s per simulated s and the share of each component."""
    from hyq_cosim.cosim.run import simulate

    rows = []
    for name in ("flat-0.5", "cobblestones-0.5"):
        for acts in ("hydraulic", "ideal"):
            summary = simulate(name, duration=duration, actuators=acts).summary
            rows.append((name, acts, 1.0 / summary["realtime_factor"], summary["time_share"]))
    return rows


def bench_can_master(cycles: int = 2000) -> dict[str, float]:
    """CPU time of the bus master per 1 kHz cycle (4 buses, 12 joints, python-can virtual buses)."""
    import can

    from actuators.sets import ActuatorSet
    from hw import protocol as P
    from hw.master import BusMaster
    from hw.nodes import JointLoadPlant, SimulatedRobot
    from hw.safety import Limits

    from hyq_cosim.cosim.master import joint_infos
    from hyq_cosim.robot.description import HOME_POSE as HOME

    robot_description = load_hyq()
    joints = joint_infos(robot_description)
    channels = [f"bench-leg{k}" for k in range(4)]
    robot = SimulatedRobot(channels, JointLoadPlant(ActuatorSet("ideal", joints), HOME))
    buses = [can.Bus(interface="virtual", channel=c, receive_own_messages=False) for c in channels]
    nets = [P.canopen_network(interface="virtual", channel=c) for c in channels]
    m = BusMaster(buses, Limits(robot_description.joint_lower, robot_description.joint_upper),
                  idle=robot.process, networks=nets)
    kp, kd, z = np.full(12, 300.0), np.full(12, 10.0), np.zeros(12)
    try:
        m.wait_heartbeats()
        m.check_and_configure(P.Mode.IMPEDANCE, 150.0)
        m.enable(kp, kd)
        m.cycle_times.clear()
        for i in range(cycles):
            m.cycle((HOME, z, z, kp, kd) if i % 4 == 0 else None)
        t = np.array(m.cycle_times)
        tick = t[::4]
    finally:
        robot.close()
        P.close_all(nets, buses)
    return {"median_us": float(np.median(t) * 1e6), "p99_us": float(np.percentile(t, 99) * 1e6),
            "setpoint_tick_median_us": float(np.median(tick) * 1e6),
            "sustained_rate_hz": float(1.0 / t.mean())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hyq_cosim.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=3.0, help="simulated seconds per run (default 3)")
    ap.add_argument("--repeats", type=int, default=3, help="runs per case; the median is shown (default 3)")
    args = ap.parse_args(argv)
    if args.duration <= 0 or args.repeats < 1:
        ap.error("--duration must be > 0 and --repeats >= 1")
    print(f"Exudyn module: {os.environ.get('EXUDYN_MODULE', 'default')}; step 0.25 ms ExplicitEuler; "
          f"median of {args.repeats} x {args.duration:g} s\n")
    print(f"{'gait':<10} {'terrain':<13} {'wall s / sim s':>15} {'x real time':>12} {'steps / s':>10}")
    for gait, terrain, w, rt, sps in bench_gaits(args.duration, args.repeats):
        print(f"{gait:<10} {terrain:<13} {w:>15.3f} {rt:>12.2f} {sps:>10.0f}")
    print(f"\n{'part':<52} {'us':>8}")
    for name, us in bench_parts().items():
        print(f"{name:<52} {us:>8.2f}")
    print()
    from actuators.bench import report as actuator_bench

    from hyq_cosim.cosim.master import joint_infos
    from hyq_cosim.robot.description import HOME_POSE
    actuator_bench(joint_infos(load_hyq()), HOME_POSE)
    print(f"\n{'controller':<52} {'us':>8}")
    for name, us in bench_controller().items():
        print(f"{name:<52} {us:>8.2f}")
    hwb = bench_can_master()
    print(f"\nCAN bus master, 4 buses x 3 boards, per 1 kHz cycle (virtual buses): median {hwb['median_us']:.0f} us, "
          f"p99 {hwb['p99_us']:.0f} us, setpoint ticks {hwb['setpoint_tick_median_us']:.0f} us; "
          f"sustains {hwb['sustained_rate_hz']:.0f} Hz of master CPU time")
    print(f"\n{'co-simulation':<30} {'wall s / sim s':>15} {'x real time':>12}   share: multibody / FMUs / controller / glue")
    for name, acts, w, share in bench_cosim(args.duration):
        print(f"{name + ' ' + acts:<30} {w:>15.3f} {1 / w:>12.2f}   "
              + " / ".join(f"{100 * share[k]:.0f} %" for k in ("multibody", "actuators", "controller", "glue")))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

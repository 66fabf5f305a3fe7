"""``python -m hyq_cosim.bench``: how fast the multibody model and the co-simulation run on this machine.

First the floors, all at the scenario's multibody step and round-robin in one run (each case keeps its
least disturbed round), so their ratios are meaningful on a noisy machine: the bare Exudyn tree (no
forces, no callback), the tree with a trivial Python force callback (what a callback-driven step would
cost), the model with contact (standing), the model with the hydraulic actuators (boards holding the
stance), and the full co-simulation with the hydraulic and the ideal set; each in CPU us per simulated
ms, x real time and as a multiple of the bare tree. Then the rollout set-up time (first and later in
this process) and the peak memory of the process. ``--json FILE`` writes these figures; ``--quick`` runs
only them, one round of a few tenths of a simulated second per case.

Without ``--quick`` the rest follows: the test gaits (wall s per simulated s), where a model step's time
goes, the actuator chains per 1 ms step (native vs fmpy), the RCF per call, the CAN bus master and the
co-simulation's shares of multibody, FMUs, controller and glue.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from hyq_cosim.multibody.config import ModelConfig
from hyq_cosim.multibody.kernel import ptr
from hyq_cosim.robot.description import load_hyq
from hyq_cosim.rundir import write_json
from hyq_cosim.multibody.terrain import TerrainConfig


FLOOR_SCENARIO = "flat-0.5"
STOCHASTIC_FLOOR_SCENARIO = "cobblestones-0.5"
# issue 28's budgets: us per simulated ms of each part of the full hydraulic co-simulation, its multiple of
# the bare tree (the figure that holds on any day), and the real-time factors (on a quiet machine)
PART_BUDGETS_US = {"multibody (with contact)": 18.0, "actuator chains (12 joints)": 8.0,
                   "everything else (controller, monitor, recording, glue)": 5.0}
X_BARE_TREE_BUDGET = 2.6
REALTIME_TARGETS = {"hydraulic": 30.0, "stochastic hydraulic": 25.0, "ideal": 50.0}


def _time_per_call(fn, n: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


class _Clock:
    """Wall and CPU time of this process: on a shared machine the CPU time is the steadier figure."""

    def __init__(self):
        self.wall = self.cpu = 0.0

    def __enter__(self):
        self._w, self._c = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall += time.perf_counter() - self._w
        self.cpu += time.process_time() - self._c


def _rate(clock: _Clock, sim_time: float) -> dict:
    return {"us_per_sim_ms": clock.cpu / sim_time * 1e3, "wall_us_per_sim_ms": clock.wall / sim_time * 1e3,
            "realtime_factor": sim_time / clock.cpu if clock.cpu > 0 else float("inf")}


def _bare_tree_steps(model, n_comm: int) -> _Clock:
    """Time of ``n_comm`` communication steps of the model's Exudyn tree alone (forces held)."""
    solver, mbs, ss, h = model.solver, model.mbs, model.sim_settings, model.config.step_size
    it = solver.it
    steps = 0
    with _Clock() as clock:
        for _ in range(n_comm):
            steps += model.substeps
            it.endTime = steps * h
            solver.SolveSteps(mbs, ss)
    return clock


def bench_floors(sim_time: float, scenario: str = FLOOR_SCENARIO, rounds: int = 3) -> dict:
    """The cost floors at the scenario's multibody step, each over ``sim_time`` simulated seconds.

    The cases run round-robin ``rounds`` times and each keeps its least disturbed round (the least CPU
    time): the machine's slow phases then hit every case alike. Returns the settings used and
    {case: {"us_per_sim_ms" (CPU time), "wall_us_per_sim_ms", "realtime_factor" (from CPU time),
    "x_bare_tree"}}, plus the rollout set-up times.
    """
    from actuators.sets import ActuatorSet

    from hyq_cosim.cosim import master
    from hyq_cosim.cosim.master import CoSimulation, joint_infos
    from hyq_cosim.cosim.scenario import load_scenario
    from hyq_cosim.multibody.gaits import DEFAULT_KD, DEFAULT_KP, StandGait
    from hyq_cosim.multibody.model import HyQModel

    s = load_scenario(scenario).with_overrides(duration=sim_time)
    cfg, comm = s.model, 1e-3
    n = max(1, int(round(sim_time / comm)))
    sim_time = n * comm

    bare = HyQModel(cfg, comm_step=comm)

    def run_bare(model=bare) -> _Clock:
        model.reset()
        return _bare_tree_steps(model, n)

    with_callback = HyQModel(cfg, comm_step=comm)
    zero = np.zeros(18)
    with_callback.mbs.SetObjectParameter(with_callback.tree, "forceUserFunction", lambda mbs, t, item, q, qd: zero)
    with_callback.mbs.Assemble()

    standing = HyQModel(cfg, comm_step=comm)         # the model as used: kernel forces, no callback
    gait = StandGait(standing.robot)

    def stand_steps(k: int) -> None:
        st = standing.state()
        for _ in range(k):
            standing.step(gait.torques(standing.time, st.joint_angles, st.joint_velocities))

    def run_standing() -> _Clock:
        standing.reset()
        stand_steps(200)                             # settle on the ground
        with _Clock() as clock:
            stand_steps(n)
        st = standing.state()
        with _Clock() as pd_only:                    # the Python PD alone, subtracted
            for _ in range(n):
                gait.torques(standing.time, st.joint_angles, st.joint_velocities)
        clock.wall -= pd_only.wall
        clock.cpu -= pd_only.cpu
        return clock

    held = HyQModel(cfg, comm_step=comm)
    acts = ActuatorSet("hydraulic", joint_infos(held.robot), step=comm)

    def run_actuated() -> _Clock:
        held.reset()
        st = held.state()
        z = np.zeros(12)
        acts.set_setpoints(st.joint_angles.copy(), z, z, DEFAULT_KP, DEFAULT_KD)
        for _ in range(200):
            held.step(acts.step(st.joint_angles, st.joint_velocities))
        with _Clock() as clock:
            for _ in range(n):
                held.step(acts.step(st.joint_angles, st.joint_velocities))
        return clock

    setup: dict[str, list[float]] = {"hydraulic": [], "ideal": []}
    extra: dict[str, dict] = {}
    best: dict[str, _Clock] = {}

    stochastic = load_scenario(STOCHASTIC_FLOOR_SCENARIO).with_overrides(duration=sim_time)

    from hyq_cosim.multibody import mujoco_anchor
    mujoco_cases = {}
    if mujoco_anchor.available():           # the anchor (issue 28): the same robot in MuJoCo, ideal actuators
        for label, contact in (("MuJoCo tree (no contact)", False), ("MuJoCo with contact (standing)", True)):
            stand = mujoco_anchor.MujocoStand(cfg.step_size, contact)

            def run_mujoco(stand=stand) -> _Clock:
                stand.reset()
                stand.steps(200)                 # settle on the ground
                k = int(round(n * comm / cfg.step_size))
                with _Clock() as clock:
                    stand.steps(k)
                with _Clock() as pd_only:
                    stand.pd_only(k)
                clock.wall -= pd_only.wall
                clock.cpu -= pd_only.cpu
                return clock
            mujoco_cases[label] = run_mujoco

    def run_cosim(acts_name: str, name: str, sc=s, python_loop: bool = False) -> _Clock:
        with _Clock() as build:
            sim = CoSimulation(sc.params, sc.desired_speed, sc.model, acts_name, sc.controller_period)
        if sc is s and not python_loop:
            setup[acts_name].append(build.wall)
        master.NATIVE_LOOP = not python_loop
        try:
            with _Clock() as clock:
                status, rec = sim.run(sc.duration, record=True)
        finally:
            master.NATIVE_LOOP = True
            sim.close()
        total = sum(sim.timing.values()) or 1.0
        # the loop's own wall time per part, and the rest of the run (failure monitor, loop, timers) apart
        parts = {k: v / sim_time * 1e3 for k, v in sim.timing.items()}
        parts["rest of the loop"] = max(0.0, clock.wall / sim_time * 1e3 - sum(parts.values()))
        record = {"status": status, "time_share": {k: v / total for k, v in sim.timing.items()},
                  "parts_wall_us_per_sim_ms": parts}
        failed = extra.get(name, {}).get("status", "ok") != "ok"
        if name not in best or clock.cpu < best[name].cpu:       # the parts of the round that is kept
            extra[name] = record
        if failed:                                                # a round that did not run OK stays on record
            extra[name]["status"] = "failed in an earlier round"
        elif status != "ok":
            extra[name]["status"] = status
        return clock

    cases = {
        "bare Exudyn tree (no forces, no callback)": run_bare,
        "tree + trivial Python force callback": lambda: run_bare(with_callback),
        "model with contact (standing)": run_standing,
        "model + hydraulic actuators (stance held)": run_actuated,
        f"full co-simulation, hydraulic ({scenario})": lambda: run_cosim("hydraulic", f"full co-simulation, hydraulic ({scenario})"),
        f"full co-simulation, ideal ({scenario})": lambda: run_cosim("ideal", f"full co-simulation, ideal ({scenario})"),
        f"full co-simulation, hydraulic ({STOCHASTIC_FLOOR_SCENARIO})": lambda: run_cosim(
            "hydraulic", f"full co-simulation, hydraulic ({STOCHASTIC_FLOOR_SCENARIO})", stochastic),
        # the same as the first full case through the master's Python loop: what the C loop saves, in this run
        f"full co-simulation, hydraulic ({scenario}), Python loop": lambda: run_cosim(
            "hydraulic", f"full co-simulation, hydraulic ({scenario}), Python loop", python_loop=True),
        **mujoco_cases,
    }
    _bare_tree_steps(bare, 20)                       # warm-up
    try:
        for _ in range(max(1, rounds)):
            for name, run in cases.items():
                clock = run()
                if name not in best or clock.cpu < best[name].cpu:
                    best[name] = clock
    finally:
        acts.close()
    with _Clock() as later:                          # a later rollout's set-up in the same process
        CoSimulation(s.params, s.desired_speed, s.model, "hydraulic", s.controller_period).close()

    out = {name: {**_rate(clock, sim_time), **extra.get(name, {})} for name, clock in best.items()}
    floor = out["bare Exudyn tree (no forces, no callback)"]["us_per_sim_ms"]
    for c in out.values():
        c["x_bare_tree"] = c["us_per_sim_ms"] / floor
    if "MuJoCo with contact (standing)" in out:      # the distance to the anchor, in this run
        anchor = out["MuJoCo with contact (standing)"]["us_per_sim_ms"]
        for c in out.values():
            c["x_mujoco_standing"] = c["us_per_sim_ms"] / anchor
    return {"scenario": scenario, "step_size_s": cfg.step_size, "contact_integration": cfg.contact.integration,
            "comm_step_s": comm, "sim_time_per_case_s": sim_time, "rounds": max(1, rounds), "cases": out,
            "rollout_setup_wall_s": {"first_hydraulic": setup["hydraulic"][0], "first_ideal": setup["ideal"][0],
                                     "later_hydraulic": later.wall},
            "budgets": budgets(out, scenario)}


def budgets(cases: dict, scenario: str = FLOOR_SCENARIO) -> dict:
    """Issue 28's budgets beside what the floors measured in this run: each part of the full hydraulic
    co-simulation in us per simulated ms (the loop's wall time per part, rescaled to the case's CPU time),
    its multiple of the bare tree, and the real-time factors."""
    hyd = cases[f"full co-simulation, hydraulic ({scenario})"]
    parts = hyd["parts_wall_us_per_sim_ms"]
    scale = hyd["us_per_sim_ms"] / (sum(parts.values()) or 1.0)      # wall -> CPU, so the parts add up
    measured = {"multibody (with contact)": parts["multibody"] * scale,
                "actuator chains (12 joints)": parts["actuators"] * scale,
                "everything else (controller, monitor, recording, glue)":
                    (parts["controller"] + parts["glue"] + parts["rest of the loop"]) * scale}
    rows = {name: {"us_per_sim_ms": measured[name], "budget": PART_BUDGETS_US[name],
                   "met": measured[name] <= PART_BUDGETS_US[name]} for name in PART_BUDGETS_US}
    rows["full hydraulic co-simulation, x bare tree"] = {"x_bare_tree": hyd["x_bare_tree"],
                                                         "budget": X_BARE_TREE_BUDGET,
                                                         "met": hyd["x_bare_tree"] <= X_BARE_TREE_BUDGET}
    for label, case in (("hydraulic", f"full co-simulation, hydraulic ({scenario})"),
                        ("stochastic hydraulic", f"full co-simulation, hydraulic ({STOCHASTIC_FLOOR_SCENARIO})"),
                        ("ideal", f"full co-simulation, ideal ({scenario})")):
        if case in cases:
            rt = cases[case]["realtime_factor"]
            rows[f"{case}, x real time"] = {"realtime_factor": rt, "target": REALTIME_TARGETS[label],
                                            "met": rt >= REALTIME_TARGETS[label]}
    return rows


def print_floors(f: dict) -> None:
    print(f"Floors at the {f['scenario']} multibody step {f['step_size_s'] * 1e3:g} ms ({f['contact_integration']} "
          f"contact), {f['sim_time_per_case_s']:g} simulated s per case, best of {f['rounds']} round-robin rounds:")
    anchored = any("x_mujoco_standing" in c for c in f["cases"].values())
    print(f"{'case':<48} {'CPU us/sim ms':>14} {'x real time':>12} {'x bare tree':>12} {'wall us/sim ms':>15}"
          + (f" {'x MuJoCo standing':>18}" if anchored else ""))
    for name, c in f["cases"].items():
        print(f"{name:<48} {c['us_per_sim_ms']:>14.1f} {c['realtime_factor']:>12.2f} {c['x_bare_tree']:>12.2f} "
              f"{c['wall_us_per_sim_ms']:>15.1f}" + (f" {c['x_mujoco_standing']:>18.2f}" if anchored else ""))
    if not anchored:
        print("(MuJoCo rows skipped: the anchor needs the optional extra: pip install \".[mujoco]\" from the "
              "repository, or pip install mujoco-core)")
    print(f"\nissue 28's budgets, from the rounds above (CPU us per simulated ms; the x-bare-tree figure holds on "
          f"any day, the real-time factors only on a quiet machine):")
    for name, row in f["budgets"].items():
        value = row.get("us_per_sim_ms", row.get("x_bare_tree", row.get("realtime_factor")))
        bound = f"<= {row['budget']:g}" if "budget" in row else f">= {row['target']:g}"
        print(f"  {name:<66} {value:>7.1f}  budget {bound:<7} {'met' if row['met'] else 'not met'}")
    r = f["rollout_setup_wall_s"]
    print(f"rollout set-up (CoSimulation construction): first hydraulic {r['first_hydraulic']:.2f} s, first ideal "
          f"{r['first_ideal']:.2f} s, later hydraulic {r['later_hydraulic']:.3f} s")


def machine_info() -> dict:
    return {"load_average": os.getloadavg(), "cpu_count": os.cpu_count(),
            "exudyn_module": "fast" if os.environ.get("EXUDYN_MODULE", "").strip().lower() == "fast" else "default",
            "python": sys.version.split()[0]}


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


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
    k = model.kernel
    f = np.zeros(18)
    p_q, p_qd, p_tau, p_f = (ptr(x) for x in (s.q.copy(), s.qd.copy(), tau, f))
    res = {
        f"communication step (1 ms = {model.substeps} multibody steps)": _time_per_call(lambda: model.step(), n),
        "torque update (set_joint_torques)": _time_per_call(lambda: model.set_joint_torques(tau), n),
        "native kernel: contact + stops (read only)": _time_per_call(
            lambda: k.forces(k.handle, p_q, p_qd, p_tau, p_f, 0, None, None, None, None, None), n),
        "native kernel: state snapshot": _time_per_call(lambda: k.readout(k.handle, p_q, p_qd, model._p_readout), n),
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
    from controllers.layout import STATE
    from controllers.rcf import default_params

    from hyq_cosim.cosim.controller import build_controller_fmu, compiled_controller, hyq_rcf
    from hyq_cosim.robot.description import HOME_POSE

    rcf, fast = hyq_rcf(), compiled_controller()
    state = np.zeros(STATE.size)
    state[STATE.joint_angles] = HOME_POSE
    p, memory = default_params(), rcf.initial_memory()
    fast(state, 2.0, p, 0.5, memory)
    t0, h = 2.0, 0.004
    inst = LoadedFMU(build_controller_fmu()).instantiate("bench", {"params": p, "v_des": 0.5}, start_time=t0)
    do_step = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int,
                               ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p)(inst.ptr_do_step)
    flags = [ctypes.c_int() for _ in range(3)] + [ctypes.c_double()]
    refs = [ctypes.byref(f) for f in flags]
    clock = [t0]

    def fmu_step():                 # steps must follow each other (FMI 3.0): advance the time every call
        if do_step(inst.ptr_instance, clock[0], h, 1, *refs) != 0:
            raise RuntimeError(f"controller FMU doStep failed at t = {clock[0]}")
        clock[0] += h
    res = {
        "RCF: CasADi function called from Python": _time_per_call(lambda: rcf.function(state, 2.0, p, 0.5, memory), 200),
        "RCF: compiled, preallocated fast path": _time_per_call(fast.evaluate, 5000),
        "RCF: FMU doStep through its function pointer": _time_per_call(fmu_step, 5000),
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


def bench_can_master(duration: float = 10.0) -> dict[str, dict]:
    """The real-time CAN loop at the chosen rates (hw.bench): master alone, and with the simulated boards
    in another process; achieved rate, missed deadlines, p99 and max period."""
    from hw.bench import measure_realtime

    from hyq_cosim.robot.description import HOME_POSE
    from hyq_cosim.trials.trial import hw_layout, hw_limits

    limits, layout = hw_limits(load_hyq()), hw_layout()
    return {mode: measure_realtime(duration, limits, layout, HOME_POSE, boards=boards)
            for mode, boards in (("master alone", False), ("with boards in another process", True))}


def _throughput_rollout(scenario, params, seed, policy_cost=float("inf"), weights=None):
    """A learning rollout that also reports the worker's peak memory (for the throughput bench)."""
    import resource

    from hyq_cosim.tuning.evaluate import evaluate_rollout
    r = evaluate_rollout(scenario, params, seed, policy_cost)
    r["worker_peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return r


def bench_learning(rollouts: int = 12, rollout_duration: float = 3.0) -> dict:
    """Rollouts per second of the default learning (flat-0.5, PI²) with 1 and 2 local workers, from the
    same start; and the workers' peak memory. Both runs do the same rollouts (results do not depend on
    the number of workers), so the ratio is the parallel speed-up."""
    import tempfile
    import time as _time

    from hyq_cosim.tuning.run import learn
    out = {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = _time.perf_counter()
            # the final comparison as short as the rollouts: its two runs are in the measured wall time
            res = learn("flat-0.5", workers=workers, max_rollouts=rollouts, rollout_duration=rollout_duration,
                        heldout_duration=rollout_duration, out=Path(tmp) / "run", progress=False,
                        rollout=_throughput_rollout)
            wall = _time.perf_counter() - t0
            log = [json.loads(x) for x in (Path(tmp) / "run" / "rollouts.jsonl").read_text().splitlines()]
        out[f"{workers} worker(s)"] = {"rollouts": res.summary["rollouts"], "wall_s": wall,
                                      "rollouts_per_s": res.summary["rollouts"] / wall,
                                      "worker_peak_rss_mb": max(r.get("worker_peak_rss_mb", 0.0) for r in log)}
    out["speed_up_2_vs_1"] = out["2 worker(s)"]["rollouts_per_s"] / out["1 worker(s)"]["rollouts_per_s"]
    return out


def bench_recording(duration: float = 7.0, scenario: str = "cobblestones-0.5",
                    import_rerun_s: float | None = None) -> dict:
    """What ``run.rrd`` costs beside the run it records (issue 26: at most 20 % of a 7 s run's wall time):
    the ``simulate()`` call, the first ``import rerun`` of the process (``import_rerun_s``: as the caller
    timed it, when it imported rerun first), and the recording itself."""
    import tempfile

    from hyq_cosim.cosim.run import simulate
    t0 = time.perf_counter()
    result = simulate(scenario, duration=duration)
    t1 = time.perf_counter()
    from hyq_cosim.figures.rrd import require_rerun
    require_rerun()                 # timed apart: the first recording of a process pays for the import
    t2 = time.perf_counter()
    import_s = t2 - t1 if import_rerun_s is None else import_rerun_s
    with tempfile.TemporaryDirectory() as tmp:
        path = result.rerun(tmp)
        t3 = time.perf_counter()
        size = path.stat().st_size
    return {"scenario": scenario, "duration_s": duration, "simulate_wall_s": t1 - t0,
            "stepping_wall_s": result.summary["wall_s"], "import_rerun_s": import_s, "write_s": t3 - t2,
            "rrd_mb": size / 1e6, "write_share": (t3 - t2) / (t1 - t0),
            "write_share_of_stepping": (t3 - t2) / result.summary["wall_s"],
            "write_and_import_share": (t3 - t2 + import_s) / (t1 - t0)}


def print_recording(r: dict) -> None:
    print(f"run.rrd of {r['scenario']}, {r['duration_s']:g} s: simulate() {r['simulate_wall_s']:.2f} s wall "
          f"(stepping {r['stepping_wall_s']:.2f} s); writing run.rrd {r['write_s']:.2f} s "
          f"({100 * r['write_share']:.0f} % of the run, {100 * r['write_share_of_stepping']:.0f} % of its stepping "
          f"alone), {r['rrd_mb']:.1f} MB; the process's first import rerun "
          f"{r['import_rerun_s']:.2f} s more ({100 * r['write_and_import_share']:.0f} % with it)")


SUBSTEP_REFERENCE_S = 5e-6          # the reference: ten times finer than the shipped 50 us
SUBSTEPS_S = (2.5e-5, 5e-5, 1e-4, 2e-4, 2.5e-4, 5e-4)
SUBSTEP_ROLES = ("cylinder", "vane", "valve")       # the hydraulic set's FMUs with an RK4 substep dt_sub


def bench_substeps(duration: float = 3.0, substeps=SUBSTEPS_S, scenarios=(FLOOR_SCENARIO, STOCHASTIC_FLOOR_SCENARIO),
                   rounds: int = 3) -> dict:
    """What the hydraulic set's RK4 substep (dt_sub of the cylinder, vane-motor and valve FMUs; shipped 50
    us) costs and how far each choice moves the co-simulation from a 5 us reference: per dt_sub the
    largest chamber-pressure and joint-torque differences over ``duration`` s of each scenario (the same
    baseline gait and terrain), the CoT's, and the native chain's us per 1 ms step (the sets round-robin
    ``rounds`` times, each keeping its least disturbed round). Issue 28's path to its actuator budget."""
    import tempfile

    from actuators.bench import fast_path_us
    from actuators.sets import derive_set

    from hyq_cosim.cosim.master import joint_infos
    from hyq_cosim.cosim.run import simulate
    from hyq_cosim.robot.description import HOME_POSE
    values = sorted({SUBSTEP_REFERENCE_S, *substeps})
    out: dict = {"reference_dt_sub_s": SUBSTEP_REFERENCE_S, "duration_s": duration, "cases": {}}
    with tempfile.TemporaryDirectory() as tmp:
        sets = {dt: str(derive_set("hydraulic", {role: {"dt_sub": dt} for role in SUBSTEP_ROLES},
                                   Path(tmp) / f"hydraulic-dt_sub-{dt:g}.toml")) for dt in values}
        runs = {(name, dt): simulate(name, actuators=sets[dt], duration=duration) for name in scenarios for dt in values}
        joints = joint_infos(load_hyq())
        cost: dict[float, float] = {}
        for _ in range(max(1, rounds)):
            for dt in values:
                us = fast_path_us(sets[dt], joints, HOME_POSE, n=2000)
                cost[dt] = min(cost.get(dt, float("inf")), us)
    for dt in values:
        row = {"chain_us_per_step": cost[dt], "scenarios": {}}
        for name in scenarios:
            ref, run = runs[(name, SUBSTEP_REFERENCE_S)], runs[(name, dt)]
            m = min(ref.recording.size, run.recording.size)
            supply = float(np.nanmax(ref.simulation.actuators.supply_pressure))
            dp = max(float(np.abs(run.recording[k][:m] - ref.recording[k][:m]).max()) for k in ("p_A", "p_B"))
            row["scenarios"][name] = {
                "status": run.status.value, "max_pressure_error_of_supply": dp / supply,
                "max_torque_error_nm": float(np.abs(run.recording["tau"][:m] - ref.recording["tau"][:m]).max()),
                "cot_mech": run.summary["cot_mech"],
                "cot_mech_change": run.summary["cot_mech"] / ref.summary["cot_mech"] - 1.0}
        out["cases"][f"{dt:g}"] = row
    return out


def print_substeps(r: dict) -> None:
    print(f"hydraulic set's RK4 substep dt_sub (cylinder, vane motor, valve; shipped 50 us) against "
          f"{r['reference_dt_sub_s'] * 1e6:g} us, {r['duration_s']:g} s of each scenario's baseline:")
    names = list(next(iter(r["cases"].values()))["scenarios"])
    print(f"{'dt_sub [us]':>11} {'chain us/step':>14}  " + "  ".join(
        f"{n + ': max |dp| / p_s, max |dtau| [N m], CoT change':<58}" for n in names))
    for dt, row in r["cases"].items():
        cells = [f"{c['max_pressure_error_of_supply'] * 100:9.4f} %  {c['max_torque_error_nm']:9.4f}  "
                 f"{c['cot_mech_change'] * 100:+8.4f} %  {c['status']:<6}" for c in row["scenarios"].values()]
        print(f"{float(dt) * 1e6:>11g} {row['chain_us_per_step']:>14.1f}  " + "  ".join(f"{c:<58}" for c in cells))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hyq_cosim.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=None,
                    help="simulated seconds per run (default 3; with --quick 0.3)")
    ap.add_argument("--repeats", type=int, default=3, help="runs per gait case; the median is shown (default 3)")
    ap.add_argument("--quick", action="store_true",
                    help="only the floors and set-up figures (a smoke test: < 30 s with the default 0.3 s per case)")
    ap.add_argument("--rounds", type=int, default=None,
                    help="round-robin rounds of the floors, best kept (default 3; with --quick 1)")
    ap.add_argument("--json", metavar="FILE", help="write the floors, set-up and memory figures to FILE")
    ap.add_argument("--recording", action="store_true", help="only what a Rerun recording (run.rrd) of a 7 s "
                    "cobblestone run costs beside the run (needs the viewer extra)")
    ap.add_argument("--substeps", action="store_true", help="only the hydraulic FMUs' RK4 substep: each "
                    "dt_sub's error against a 5 us reference and its chain cost (issue 28); --duration per "
                    "scenario (default 3 s), --json FILE writes the table")
    args = ap.parse_args(argv)
    if args.json:                   # said before the minutes of measuring, not after them
        folder = Path(args.json).resolve().parent
        if not (folder.is_dir() and os.access(folder, os.W_OK)) or Path(args.json).is_dir():
            ap.error(f"--json {args.json}: cannot write there ({folder} is not a writable folder, or the path "
                     "is a folder); give a file path in a writable folder")
    if args.substeps:
        duration = 3.0 if args.duration is None else args.duration
        if duration <= 0:
            ap.error("--duration must be > 0")
        result = bench_substeps(duration)
        print_substeps(result)
        if args.json:
            write_json(args.json, {"machine": machine_info(), "substeps": result})
        return 0
    if args.recording:
        from hyq_cosim.figures.rrd import ViewerExtraMissing, require_rerun
        t0 = time.perf_counter()
        try:
            require_rerun()         # the import itself, not only finding the module: a broken install too
        except ViewerExtraMissing as exc:
            ap.error(f"--recording: {exc}")
        print_recording(bench_recording(import_rerun_s=time.perf_counter() - t0))
        return 0
    if args.duration is None:
        args.duration = 0.3 if args.quick else 3.0
    if args.rounds is None:
        args.rounds = 1 if args.quick else 3
    if args.duration <= 0 or args.repeats < 1 or args.rounds < 1:
        ap.error("--duration must be > 0, --repeats >= 1 and --rounds >= 1")
    machine = machine_info()
    print(f"Exudyn module: {machine['exudyn_module']}; load average {machine['load_average'][0]:.2f} "
          f"({machine['cpu_count']} cores)\n")
    floors = bench_floors(args.duration, rounds=args.rounds)
    print_floors(floors)
    print(f"peak memory of this process: {peak_rss_mb():.0f} MB")
    if args.json:
        write_json(args.json, {"machine": machine, "floors": floors, "peak_rss_mb": peak_rss_mb(),
                               "learning_throughput": None})     # filled below unless --quick
    if args.quick:
        return 0
    cfg_step = ModelConfig().step_size
    print(f"\nTest gaits: step {cfg_step * 1e3:g} ms ExplicitEuler; median of {args.repeats} x {args.duration:g} s")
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
    print("\nreal-time CAN loop (250 Hz cycle, python-can virtual buses), 10 s each:")
    for mode, r in bench_can_master().items():
        print(f"  {mode:<32} {r['achieved_rate_hz']:7.2f} Hz, missed {100 * r['missed_fraction']:.2f} % of deadlines, "
              f"period p99 {r['period_p99_ms']:.2f} ms, max {r['period_max_ms']:.2f} ms ({r['reason']})")
    lt = bench_learning()
    print("\nlearning throughput (flat-0.5, PI², 12 rollouts of 3 s):")
    for k in ("1 worker(s)", "2 worker(s)"):
        r = lt[k]
        print(f"  {k:<12} {r['rollouts_per_s']:.2f} rollouts/s ({r['wall_s']:.1f} s wall), worker peak "
              f"{r['worker_peak_rss_mb']:.0f} MB")
    print(f"  speed-up 2 vs 1 worker: {lt['speed_up_2_vs_1']:.2f}x")
    if args.json:
        data = json.loads(Path(args.json).read_text())
        data["learning_throughput"] = lt
        write_json(args.json, data)
    print(f"\n{'co-simulation':<30} {'wall s / sim s':>15} {'x real time':>12}   share: multibody / FMUs / controller / glue")
    for name, acts, w, share in bench_cosim(args.duration):
        print(f"{name + ' ' + acts:<30} {w:>15.3f} {1 / w:>12.2f}   "
              + " / ".join(f"{100 * share[k]:.0f} %" for k in ("multibody", "actuators", "controller", "glue")))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

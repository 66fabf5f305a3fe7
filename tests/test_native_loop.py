"""The master's C loop (hyq_cosim/cosim/native_loop.py) against its Python loop: every recorded array,
the status, the cause and the clocks identical to the bit, on flat ground and stones, with each actuator
set, through every way a run ends (falls and damage of each criterion, a non-finite state, a non-finite
controller output, an early stop), without recording, on a stand, and run twice on one co-simulation."""
import dataclasses
import hashlib

import numpy as np
import pytest

import hyq_cosim.cosim.master as master
from hyq_cosim.cosim.master import CoSimulation
from hyq_cosim.cosim.scenario import load_scenario
from hyq_cosim.multibody.model import SNAPSHOT_LAYOUT


def _run(native, scenario="flat-0.5", duration=1.0, actuators=None, failure=None, edit=None, stop=None,
         record=True, runs=1, hold=False, plant=None, step_size=None):
    master.NATIVE_LOOP = native
    try:
        sc = load_scenario(scenario)
        if step_size is not None:
            sc = dataclasses.replace(sc, model=dataclasses.replace(sc.model, step_size=step_size))
        kw = {"failure": failure} if failure is not None else {}
        with CoSimulation(sc.baseline, sc.desired_speed, sc.model, actuators=actuators or sc.actuators,
                          plant=plant, **kw) as cs:
            if edit is not None:
                edit(cs)
            if hold:
                cs.model.hold_base(cs.start_pose()[:6] + [0, 0, 0.1, 0, 0, 0])
            results = []
            for _ in range(runs):
                status, rec = cs.run(duration, stop=None if stop is None else (lambda i, r: stop(i, r, cs)),
                                     record=record)
                digest = hashlib.sha256()
                for a in (rec.robot[:rec.size], rec.actuator[:rec.size], rec.controller[:rec.size]):
                    digest.update(np.ascontiguousarray(a).tobytes())
                results.append((status, cs.cause, rec.size, digest.hexdigest(), cs.actuators.time, cs.model.time,
                                cs.model._steps, cs.model.state().buffer.tobytes()))
            return results, native and cs._native is not None
    finally:
        master.NATIVE_LOOP = True


def _same(**kw):
    python, used_python = _run(False, **kw)
    native, used_native = _run(True, **kw)
    assert not used_python
    assert python == native
    return native[0], used_native


@pytest.mark.parametrize("scenario, actuators", [("flat-0.5", None), ("cobblestones-0.5", None),
                                                 ("flat-0.5", "ideal"), ("cobblestones-0.3", "ideal")])
def test_a_run_is_the_python_loops_to_the_bit(scenario, actuators):
    (status, *_), native = _same(scenario=scenario, actuators=actuators, duration=1.5)
    assert native and status.value == "ok"


def _break(what, value):
    def edit(cs):
        if what == "lower":
            cs.monitor.lower[value] = 10.0           # joint 'value' is now below its range
        elif what == "knee":
            cs.monitor.knee_sign[value] *= -1.0      # leg 'value's knee reads as flipped
    return edit


@pytest.mark.parametrize("kw, cause", [
    (dict(failure=master.FailureCriteria(min_height=0.9)), "above the terrain"),
    (dict(failure=master.FailureCriteria(max_tilt=1e-4)), "trunk tilted"),
    (dict(edit=_break("lower", 4)), "past its range"),
    (dict(edit=_break("knee", 2)), "knee flipped"),
    (dict(failure=master.FailureCriteria(max_slip=2e-4), scenario="cobblestones-0.5"), "slipped"),
])
def test_every_failure_criterion_ends_the_run_at_the_same_step_with_the_same_words(kw, cause):
    (status, said, size, *_), native = _same(**kw)
    assert native and status.value in ("fell", "failed") and cause in said and 0 < size < 1000


def _nan_at(step, where):
    q = SNAPSHOT_LAYOUT["q"][0]

    def stop(i, rec, cs):
        if i == step:
            if where == "coordinates":
                cs.model._qd_view[7] = np.nan         # Exudyn's state: the kernel refuses the next step
            else:
                cs.model.state().buffer[q + 8] = np.nan    # a joint angle the controller and the boards read
        return False
    return stop


@pytest.mark.parametrize("stop, words", [
    (_nan_at(301, "coordinates"), "multibody: multibody state is not finite at t = 0.3020 s"),
    (_nan_at(403, "snapshot"), "controller: RCF produced non-finite"),      # step 404 is a controller tick
    (_nan_at(402, "snapshot"), "actuators: FMU joint_controller instance"),  # step 403 is not: the boards see it
])
def test_a_non_finite_state_is_the_same_error_of_the_same_component_at_the_same_time(stop, words):
    (status, said, size, *_), native = _same(stop=stop)
    assert native and status.value == "error" and said.startswith(words), said


def test_an_early_stop_no_recording_a_stand_and_a_second_run_are_the_python_loops():
    (status, said, size, *_), _ = _same(stop=lambda i, rec, cs: rec.t[i] >= 0.7)
    assert status.value == "aborted" and said == "stopped early at t = 0.700 s" and size == 700
    _same(record=False)
    _same(hold=True)
    _same(runs=2, scenario="cobblestones-0.5")        # the second run: the set's clock and FMU states go on


@pytest.mark.parametrize("plant", ["sensor-noise", "latency-4ms", "robot-like", "hyq-2017"])
def test_a_plant_runs_the_c_loop_with_its_sensor_model_in_python_to_the_bit(plant):
    """A plant's sensing errors and latency (hyq_cosim.plants.sensing) stay Python, called per tick (and per
    step for a latency) as in the Python loop; the rest of the step runs in C, and the run is the same."""
    (status, *_), native = _same(plant=plant, duration=0.6, scenario="cobblestones-0.5")
    assert native


def test_a_run_after_close_is_the_python_loops_error_not_a_crash():
    """The C loop holds the actuator chain's address: after close() it must not step the freed chain."""
    for native in (False, True):
        master.NATIVE_LOOP = native
        try:
            sc = load_scenario("flat-0.5")
            cs = CoSimulation(sc.baseline, sc.desired_speed, sc.model)
            cs.close()
            status, rec = cs.run(0.1)
            assert status.value == "error" and cs.cause == "actuators: actuator set hydraulic was closed", cs.cause
        finally:
            master.NATIVE_LOOP = True



def test_the_compiled_controllers_error_code_ends_the_run_as_the_python_loop_says_it():
    """The RCF's C function returning non-zero (a CasADi error): the C loop's code for it, worded as the
    Python loop words CompiledRCF.evaluate's RuntimeError. A stand-in C function returns 1 after 0.5 s."""
    import ctypes
    sc = load_scenario("flat-0.5")
    with CoSimulation(sc.baseline, sc.desired_speed, sc.model) as cs:
        real = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                                ctypes.c_int)(ctypes.cast(cs.controller._f, ctypes.c_void_p).value)

        @ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                          ctypes.c_int)
        def failing(arg, res, iw, w, mem):
            return 1 if cs.controller.t[0] >= 0.5 else real(arg, res, iw, w, mem)
        cs._native.glue.rcf = ctypes.cast(failing, ctypes.c_void_p).value
        status, rec = cs.run(1.0)
    assert status.value == "error" and cs.cause == "controller: compiled RCF returned an error"
    assert rec.size == 500                            # the tick at 0.5 s is the first step not taken


def _seen_in_stop(seen, act):
    """A stop callback that records what it reads (the set's clock) and acts at step 100 (found in review:
    the C loop read its bindings once per run, so such changes were missed or stepped freed memory)."""
    def stop(i, rec, cs):
        seen.append(cs.actuators.time)
        if i == 100:
            act(cs)
        return False
    return stop


@pytest.mark.parametrize("act", [
    lambda cs: cs.actuators.close(),                                     # the next step's error, not a crash
    lambda cs: cs.model.hold_base(cs.model.state().q[:6].copy()),        # on a stand from 0.1 s on
    lambda cs: cs.model.reset(cs.start_pose()),                          # a new start, Exudyn's new arrays
])
def test_what_a_stop_callback_changes_mid_run_acts_as_in_the_python_loop(act):
    seen = {True: [], False: []}
    for native in (False, True):
        results, used = _run(native, stop=_seen_in_stop(seen[native], act), duration=0.4)
        seen[native] = (results, seen[native])
    assert seen[True] == seen[False]


def test_a_failing_solve_and_a_non_finite_readout_leave_the_python_loops_clocks_and_rows():
    class FailingSolver:
        def __init__(self, solver, model):
            self._solver, self._model = solver, model

        def __getattr__(self, name):
            return getattr(self._solver, name)

        def SolveSteps(self, mbs, settings):
            if self._model.time >= 0.05:
                raise RuntimeError("injected: the mass matrix is singular")
            return self._solver.SolveSteps(mbs, settings)

    def failing_solver(cs):
        cs.model.solver = FailingSolver(cs.model.solver, cs.model)
    (status, said, size, *_), native = _same(edit=failing_solver)
    assert native and said.startswith("multibody: multibody step failed at t = 0.0500 s") and size == 50
    (status, said, size, *_), native = _same(edit=lambda cs: cs.model.hold_base(np.full(6, np.nan)))
    assert native and said == "multibody: multibody state is not finite at t = 0.0010 s" and size == 0


def test_a_multibody_step_that_is_not_the_actuator_step_keeps_the_python_loop():
    """The C loop counts time in actuator steps: a model step one bit off (still one step per actuator
    step) must run the Python loop, whose clock counts the model's own steps."""
    off = float(np.nextafter(1e-3, 1.0))
    (status, *_), native = _same(step_size=off, duration=0.3)
    assert not native


"""The master's loop with its per-step work in C (``native/cosim_glue.c``): bit for bit the Python loop
of :meth:`~hyq_cosim.cosim.master.CoSimulation.run`, which stays for what the C side does not cover (a
multibody step other than the actuator step, a controller that is not the compiled RCF). A plant's
sensor model stays Python, called between the C calls as the Python loop calls it.

Per actuator step, Python makes one C call before Exudyn's solve (the controller tick, the actuator
chain, the contact kernel's forces) and one after it (the state readout, the recorded row, the failure
criteria), instead of the ~40 numpy and ctypes operations of the Python loop: issue 28's budget for
everything outside the multibody and the actuators. The C side computes nothing the Python loop does not
compute the same way (copies, comparisons, the terrain's interpolation), so results are unchanged to the
bit; tests/test_native_loop.py holds that on flat ground, on stones, with falls and failures.
"""
from __future__ import annotations

import ctypes
import functools
import time
from pathlib import Path

import numpy as np

from fmus.cbuild import build_shared_library

from controllers.layout import STATE
from hyq_cosim.multibody.model import _DERIVED, SNAPSHOT_LAYOUT, SNAPSHOT_SIZE
from hyq_cosim.robot.spec import RunStatus

_SOURCE = Path(__file__).parent / "native" / "cosim_glue.c"
(OK, CONTROLLER_ERROR, CONTROLLER_NONFINITE, ACTUATOR_FAILED, KERNEL_NONFINITE, READOUT_NONFINITE,
 FELL_HEIGHT, FELL_TILT, JOINT_RANGE, KNEE, SLIP) = range(11)

_vp, _d, _ll = ctypes.c_void_p, ctypes.c_double, ctypes.c_longlong


class Glue(ctypes.Structure):
    """cosim_glue.c's ``Glue``, field by field in its order (its size is checked against the C side's)."""
    _fields_ = ([("i", _ll), ("step_offset", _ll), ("ratio", _ll), ("record", _ll), ("sensed", _ll), ("h", _d),
                 ("act_time", _d),
                 ("kernel", _vp), ("kernel_step", _vp), ("kernel_readout", _vp), ("q", _vp), ("qd", _vp),
                 ("f", _vp), ("tau", _vp), ("snap", _vp)]
                + [(f"off_{name}", _ll) for name in ("time", "torques", "joint_angles", "joint_velocities", "roll",
                                                       "pitch", "omega", "base", "contact", "feet")]
                + [("rcf", _vp), ("arg", _vp), ("res", _vp), ("iw", _vp), ("w", _vp),
                   ("c_state", _vp), ("c_t", _vp), ("c_out", _vp), ("c_out_n", _ll),
                   ("memory", _vp), ("memory_next", _vp), ("memory_n", _ll)]
                + [(f"st_{name}", _ll) for name in ("roll", "pitch", "omega", "q", "qd", "tau")]
                + [("sp_src", _vp * 5), ("sp_dst", _vp * 5),
                   ("chain_step", _vp), ("chain", _vp), ("act_q", _vp), ("act_qd", _vp), ("act_tau", _vp),
                   ("rec_robot", _vp), ("snap_n", _ll), ("rec_act", _vp), ("sig_block", _vp), ("sig_n", _ll),
                   ("rec_act_stride", _ll), ("rec_ctrl", _vp), ("feet_des", _vp), ("stance", _vp),
                   ("min_height", _d), ("max_tilt", _d), ("max_slip2", _d), ("lower", _vp), ("upper", _vp),
                   ("knee_index", _ll * 4), ("knee_sign", _d * 4), ("anchor", _d * 8), ("anchored", _ll * 4),
                   ("tx0", _d), ("ty0", _d), ("tdx", _d), ("tdy", _d), ("H", _vp), ("nx", _ll), ("ny", _ll),
                   ("t_controller", _d), ("t_actuators", _d), ("t_glue", _d), ("t_kernel", _d),
                   ("fail_index", _ll), ("fail_value", _d)])


@functools.cache                 # built and loaded once per process
def _lib() -> ctypes.CDLL:
    # no contraction into fused multiply-adds, no fast math: the C side must round as Python does
    lib = ctypes.CDLL(str(build_shared_library("cosim_glue", [_SOURCE], extra_flags=("-ffp-contract=off",
                                                                                    "-fno-fast-math"))))
    lib.glue_struct_size.restype = _ll
    if lib.glue_struct_size() != ctypes.sizeof(Glue):
        raise RuntimeError(f"cosim_glue.c's Glue is {lib.glue_struct_size()} bytes, native_loop.Glue "
                           f"{ctypes.sizeof(Glue)}: the two field lists differ")
    for name in ("glue_reset", "glue_pre", "glue_post"):
        getattr(lib, name).argtypes = [ctypes.POINTER(Glue)]
    lib.glue_pre.restype = lib.glue_post.restype = ctypes.c_int
    return lib


def _addr(a: np.ndarray) -> int:
    if a.dtype != np.float64 or not a.flags.c_contiguous:
        raise ValueError("native loop: every buffer must be C-contiguous float64")
    return a.ctypes.data


def _fn(f) -> int:
    return ctypes.cast(f, ctypes.c_void_p).value


def _offset(name: str) -> int:
    if name in _DERIVED:
        base, sl = _DERIVED[name]
        return SNAPSHOT_LAYOUT[base][0] + sl.start
    return SNAPSHOT_LAYOUT[name][0]


class NativeLoop:
    """The C loop of one :class:`~hyq_cosim.cosim.master.CoSimulation`, bound to its buffers once."""

    def __init__(self, sim):
        from hyq_cosim.multibody.kernel import _lib as kernel_lib
        self.lib = _lib()              # (sim itself is not kept: no reference cycle with the co-simulation)
        self.controller = sim.controller
        model, acts, ctrl, monitor = sim.model, sim.actuators, sim.controller, sim.monitor
        g = self.glue = Glue()
        self._keep = []                  # arrays whose addresses the struct holds
        g.ratio, g.h = sim.ratio, sim.actuator_step
        klib = kernel_lib()
        g.kernel, g.kernel_step, g.kernel_readout = model._kernel_handle, _fn(klib.hyq_kernel_step), \
            _fn(klib.hyq_kernel_readout)
        g.f, g.tau, g.snap = _addr(model._f), _addr(model._tau), _addr(model._state.buffer)
        snapshot_q = SNAPSHOT_LAYOUT["q"][0]
        g.off_time, g.off_torques = _offset("time"), _offset("joint_torques")
        g.off_joint_angles, g.off_joint_velocities = _offset("joint_angles"), _offset("joint_velocities")
        g.off_roll, g.off_pitch = snapshot_q + 5, snapshot_q + 4          # base_euler = (yaw, pitch, roll)
        g.off_omega, g.off_base = _offset("angular_velocity_base"), _offset("base_position")
        g.off_contact, g.off_feet = _offset("in_contact"), _offset("foot_positions_world")
        g.rcf = _fn(ctrl._f)
        g.arg, g.res = ctypes.addressof(ctrl._arg), ctypes.addressof(ctrl._res)
        g.iw, g.w = ctrl._iw.ctypes.data, _addr(ctrl._w)
        g.c_state, g.c_t, g.c_out = _addr(ctrl.state), _addr(ctrl.t), _addr(ctrl.output_buffer)
        g.c_out_n = ctrl.output_buffer.size
        g.memory, g.memory_next, g.memory_n = _addr(ctrl.memory), _addr(ctrl.memory_next), ctrl.memory.size
        g.st_roll, g.st_pitch, g.st_omega = STATE.roll.start, STATE.pitch.start, STATE.angular_velocity.start
        g.st_q, g.st_qd, g.st_tau = STATE.joint_angles.start, STATE.joint_velocities.start, STATE.joint_torques.start
        for k, name in enumerate(("q_d", "qd_d", "tau_ff", "kp", "kd")):
            src, dst = getattr(ctrl, name), getattr(acts, name)
            if src.size != 12 or dst.size != 12:
                raise ValueError(f"native loop: the controller's {name} must have 12 values")
            g.sp_src[k], g.sp_dst[k] = _addr(src), _addr(dst)
        g.chain_step = _fn(acts._step)
        g.act_q, g.act_qd, g.act_tau = _addr(acts.q), _addr(acts.qd), _addr(acts.tau)
        g.snap_n = SNAPSHOT_SIZE
        terrain = model.terrain
        heights = np.ascontiguousarray(terrain.heights, float)
        g.tx0, g.ty0, g.tdx, g.tdy = terrain.x0, terrain.y0, terrain.dx, terrain.dy
        g.nx, g.ny = (heights.shape if heights.size else (0, 0))
        g.H = _addr(heights) if heights.size else None
        self._keep.append(heights)

    def run(self, sim, n: int, rec, stop, record: bool, signal_block: np.ndarray) -> tuple[RunStatus, str]:
        """``sim``'s run of ``n`` actuator steps into ``rec`` (the caller has reset the model, the monitor
        and the controller's memory; ``signal_block``: the set's signals a row records); its status and
        cause."""
        lib, g = self.lib, self.glue
        model, acts, ctrl, monitor = sim.model, sim.actuators, sim.controller, sim.monitor
        ref = ctypes.byref(g)
        if not acts._chain:                  # closed: what the Python loop's first actuator step says
            return RunStatus.ERROR, f"actuators: actuator set {acts.name} was closed"
        g.chain = acts._chain
        g.q, g.qd = _addr(model._q_view), _addr(model._qd_view)     # re-taken by every reset
        g.act_time, g.record = acts.time, int(record)
        sensors = sim.sensors                # a plant's sensing errors and latency, in Python per tick
        g.sensed = int(sensors is not None)
        delayed = sensors is not None and sensors.latency_steps > 0
        state, c_state, ratio = model.state(), ctrl.state, sim.ratio
        g.rec_robot, g.rec_act, g.rec_ctrl = _addr(rec.robot), _addr(rec.actuator), _addr(rec.controller)
        g.sig_block, g.sig_n, g.rec_act_stride = _addr(signal_block), signal_block.size, rec.actuator[0].size
        g.feet_des, g.stance = _addr(ctrl.feet_des), _addr(ctrl.stance)
        c = monitor.criteria                  # the monitor's criteria as they are now
        g.min_height, g.max_tilt, g.max_slip2 = c.min_height, c.max_tilt, c.max_slip ** 2
        limits = [np.ascontiguousarray(monitor.lower, float), np.ascontiguousarray(monitor.upper, float)]
        g.lower, g.upper = _addr(limits[0]), _addr(limits[1])
        for k in range(4):
            g.knee_index[k], g.knee_sign[k] = int(monitor.knee_index[k]), float(monitor.knee_sign[k])
        lib.glue_reset(ref)
        pre, post = lib.glue_pre, lib.glue_post
        mbs, ss, solver, it, tree = model.mbs, model.sim_settings, model.solver, model.solver.it, model.tree
        set_forces, solve, forces = mbs.SetObjectParameter, solver.SolveSteps, model._f
        h = model.config.step_size
        steps = model._steps
        clock = time.perf_counter
        t_start, t_multibody = clock(), 0.0
        status, cause = RunStatus.OK, ""
        try:
            for i in range(n):
                if sensors is not None:              # as the Python loop: observed every step, read per tick
                    if delayed:
                        sensors.observe(state)
                    if i % ratio == 0:
                        sensors.fill(c_state, state)
                rc = pre(ref)
                if rc:
                    status, cause = self._pre_failure(sim, rc, steps * h)
                    break
                t0 = clock()
                set_forces(tree, "jointForceVector", forces)
                steps += 1
                model._steps = steps                 # the model's clocks as its own step keeps them
                it.endTime = steps * h
                try:
                    solve(mbs, ss)
                except Exception as exc:             # Exudyn raises on a singular mass matrix, NaN, ...
                    status, cause = RunStatus.ERROR, (f"multibody: multibody step failed at t = "
                                                      f"{(steps - 1) * h:.4f} s: {exc}")
                    break
                held = model._held_base
                if held is not None:                 # on a stand (hold_base): the trunk does not move
                    model._q_view[:6] = held
                    model._qd_view[:6] = 0.0
                model.time = steps * h
                t_multibody += clock() - t0
                rc = post(ref)
                if record and rc != READOUT_NONFINITE:      # that step is not recorded (the Python loop's)
                    rec.size = i + 1
                if rc:
                    status, cause = self._post_failure(sim, rc, steps * h)
                    break
                if stop is not None:
                    acts.time = g.act_time               # what a callback may read, as the Python loop has it
                    if stop(i, rec):
                        status, cause = RunStatus.ABORTED, f"stopped early at t = {steps * h:.3f} s"
                        break
                    if acts._chain != g.chain:           # the callback closed the set: its next step's error
                        status, cause = RunStatus.ERROR, f"actuators: actuator set {acts.name} was closed"
                        break
                    if model._steps != steps:            # it reset the model: its clock and coordinates
                        g.q, g.qd = _addr(model._q_view), _addr(model._qd_view)
                        steps, g.step_offset = model._steps, i + 1 - model._steps
        finally:
            acts.time = g.act_time
            tm = sim.timing
            tm["controller"] += g.t_controller
            tm["actuators"] += g.t_actuators
            tm["multibody"] += t_multibody + g.t_kernel
            tm["glue"] += (clock() - t_start) - t_multibody - g.t_kernel - g.t_controller - g.t_actuators
        return status, cause

    def _pre_failure(self, sim, rc: int, t_start: float) -> tuple[RunStatus, str]:
        ctrl = sim.controller
        if rc == CONTROLLER_ERROR:
            return RunStatus.ERROR, "controller: compiled RCF returned an error"
        if rc == CONTROLLER_NONFINITE:
            return RunStatus.ERROR, f"controller: {ctrl.nonfinite_message()}"
        if rc == ACTUATOR_FAILED:
            sim.actuators.time = self.glue.act_time
            return RunStatus.ERROR, f"actuators: {sim.actuators.step_failure(int(self.glue.fail_index))}"
        if rc == KERNEL_NONFINITE:
            return RunStatus.ERROR, f"multibody: multibody state is not finite at t = {t_start:.4f} s"
        raise RuntimeError(f"native loop: unknown code {rc} before the solve")

    def _post_failure(self, sim, rc: int, t: float) -> tuple[RunStatus, str]:
        g = self.glue
        if rc == READOUT_NONFINITE:
            return RunStatus.ERROR, f"multibody: multibody state is not finite at t = {t:.4f} s"
        if rc == SLIP:
            status, cause = RunStatus.FAILED, sim.monitor.slip_message(int(g.fail_index), g.fail_value)
        else:              # the stateless criteria: the Python monitor words them from the same state
            state = sim.model.state()
            found = sim.monitor.check_pose(state, sim.model.terrain.height_at(state.base_position[0],
                                                                                 state.base_position[1]))
            if found is None:
                raise RuntimeError(f"native loop: criterion {rc} tripped in C but not in the robot spec")
            status, cause = found
        return status, f"{cause} at t = {t:.3f} s"

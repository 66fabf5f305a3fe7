"""The co-simulation master: Exudyn robot + actuator FMUs + the compiled RCF, at fixed rates.

Rates (integer ratios): the whole-body controller every ``controller_period`` (default 4 ms, 250 Hz),
the actuator chains (board firmware, valves, cylinders) every ``actuator_step`` (1 ms), the multibody
every ``model.step_size`` (1 ms, the contact integrated implicitly over it: docs/model.md). Evaluation order of one actuator step [t, t + h]:

1. read the robot state at t;
2. on a controller tick: evaluate the RCF on that state (its setpoints are then held; the boards
   extrapolate the position setpoint with its desired velocity);
3. step all actuator chains from the joint state at t (zero-order hold of their inputs over the step);
4. step the multibody over [t, t + h] with the joint torques held;
5. record.

:meth:`run` never raises for what happens inside the run: a component failure (the controller's NaN
guard, an FMU error, a diverging multibody step) ends it with :attr:`RunStatus.ERROR` and a cause naming
the component and the time; a fall or damage (:class:`~hyq_cosim.robot.spec.FailureCriteria`) with
``FELL`` / ``FAILED``. So a rollout always ends with a result. A ``CoSimulation`` holds FMU instances:
use it as a context manager (or call :meth:`close`).
"""
from __future__ import annotations

import math
import time

import numpy as np

from actuators.fmu import FMUError
from actuators.sets import SIGNALS, ActuatorError, ActuatorSet, JointInfo
from controllers.layout import STATE

from hyq_cosim.multibody.config import ModelConfig
from hyq_cosim.multibody.model import SNAPSHOT_LAYOUT, SNAPSHOT_SIZE, HyQModel, SimulationError, snapshot_fields
from hyq_cosim.robot.description import JOINT_KINDS, QuadrupedDescription, leg_forward_kinematics, load_hyq
from hyq_cosim.robot.spec import FailureCriteria, FailureMonitor, RunStatus, is_front


ACTUATOR_SIGNALS = ("tau_ref", "p_A", "p_B", "xv", "Q_s", "Q_r")      # copied from the set every step
# the loop's per-step work in C where it can be (hyq_cosim/cosim/native_loop.py: the same results to the
# bit); False runs the Python loop below everywhere (tests compare the two)
NATIVE_LOOP = True
Q_S, Q_R, POWER = 4, 5, 6          # rows of Recorder.actuator
if SIGNALS[:len(ACTUATOR_SIGNALS)] != ACTUATOR_SIGNALS:      # a step's record copies them as one block
    raise ImportError(f"actuators.sets.SIGNALS must begin with {ACTUATOR_SIGNALS}")


def _adjacent(a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """``a`` and ``b`` as one array if ``b`` follows ``a`` in memory (the compiled RCF's outputs do), else
    None: then each is copied on its own."""
    if a.base is not None and a.base is b.base and a.flags.c_contiguous and b.flags.c_contiguous:
        base = a.base
        start = (a.ctypes.data - base.ctypes.data) // base.itemsize
        if b.ctypes.data == a.ctypes.data + a.nbytes and base.ndim == 1:
            return base[start:start + a.size + b.size]
    return None


def joint_infos(robot: QuadrupedDescription) -> list[JointInfo]:
    """The robot's joints as the actuator library takes them (name, kind, front, range)."""
    return [JointInfo(j.name, kind, front, j.lower, j.upper, j.effort)
            for leg, front in zip(robot.legs, is_front(robot)) for j, kind in zip(leg.joints, JOINT_KINDS)]


class Recorder:
    """Preallocated rows, one per actuator step: the robot's state snapshot (``RobotState.buffer``, one
    copy per step) and the controller's and actuators' signals. ``rec[name]`` is a view of one signal
    over the recorded steps (``Recorder.SHAPES``); ``rec.t`` the time column."""

    SHAPES = {"base": (6,), "base_velocity": (3,), "angular_velocity_base": (3,), "q": (12,), "qd": (12,),
              "tau": (12,), "tau_ref": (12,), "feet_base": (4, 3), "feet_des": (4, 3), "contact_forces": (4, 3),
              "in_contact": (4,), "stance": (4,), "cop": (3,), "com": (3,), "p_A": (12,), "p_B": (12,),
              "xv": (12,), "Q_s": (12,), "Q_r": (12,), "hydraulic_power": (12,),
              "feet_world": (4, 3)}      # foot centres, world frame (the swing clearance)
    # recorded names that are RobotState fields (the rest are signal columns)
    FROM_STATE = {"base_velocity": "linear_velocity_world", "angular_velocity_base": "angular_velocity_base",
                  "q": "joint_angles", "qd": "joint_velocities", "tau": "joint_torques",
                  "feet_base": "foot_positions_base", "feet_world": "foot_positions_world",
                  "contact_forces": "contact_forces", "in_contact": "in_contact",
                  "cop": "centre_of_pressure", "com": "com"}
    ACTUATOR_SIGNALS = ("tau_ref", "p_A", "p_B", "xv", "Q_s", "Q_r", "hydraulic_power")   # 12 each, in this order
    CONTROLLER_SIGNALS = ("feet_des", "stance")

    def __init__(self, n: int):
        self.n, self.size = n, 0
        self.robot = np.zeros((n, SNAPSHOT_SIZE))
        self.actuator = np.zeros((n, len(self.ACTUATOR_SIGNALS), 12))
        self.controller = np.zeros((n, 16))              # feet_des (12), stance (4)
        self.t = self.robot[:, SNAPSHOT_LAYOUT["time"][0]]
        # hydraulic power p_s Q_s - p_t Q_r, filled from the recorded flows when read (not every step)
        self.pressures: tuple[np.ndarray, np.ndarray] | None = None     # (p_s, p_t) per joint
        self._power_rows = 0

    def _fill_power(self) -> None:
        if self.pressures is None or self._power_rows >= self.size:
            return
        rows = self.actuator[self._power_rows:self.size]
        supply, tank = self.pressures
        np.multiply(supply, rows[:, Q_S], out=rows[:, POWER])
        rows[:, POWER] -= np.multiply(tank, rows[:, Q_R])
        self._power_rows = self.size

    def __getitem__(self, key):
        m = self.size
        if key == "t":
            return self.t[:m]
        if key == "base":
            return self.robot[:m, SNAPSHOT_LAYOUT["q"][0]:SNAPSHOT_LAYOUT["q"][0] + 6]
        if key in self.FROM_STATE:
            return snapshot_fields(self.robot[:m])[self.FROM_STATE[key]]
        if key == "hydraulic_power":
            self._fill_power()
        if key in self.ACTUATOR_SIGNALS:
            return self.actuator[:m, self.ACTUATOR_SIGNALS.index(key)]
        if key == "feet_des":
            return self.controller[:m, :12].reshape(m, 4, 3)
        if key == "stance":
            return self.controller[:m, 12:]
        raise KeyError(f"no recorded signal {key!r}; recorded: t, {', '.join(self.SHAPES)}")


class CoSimulation:
    def __init__(self, params: np.ndarray, desired_speed: float, model_config: ModelConfig | None = None,
                 actuators: str = "hydraulic", controller_period: float = 4e-3, actuator_step: float = 1e-3,
                 robot: QuadrupedDescription | None = None, controller=None,
                 failure: FailureCriteria = FailureCriteria(), plant=None):
        from hyq_cosim.cosim.controller import compiled_controller, hyq_rcf
        from hyq_cosim.plants import load_plant
        from hyq_cosim.plants.apply import plant_actuator_spec, plant_model_config, plant_robot, plant_terrain
        from hyq_cosim.plants.sensing import SensorModel

        # the plant perturbs the simulated robot only; the controller below is built from the nominal robot
        self.plant = load_plant(plant)
        model_config = model_config or ModelConfig()
        self.robot = plant_robot(self.plant, robot)
        ratio = controller_period / actuator_step
        if not (controller_period > 0 and actuator_step > 0 and abs(ratio - round(ratio)) < 1e-9 and round(ratio) >= 1):
            raise ValueError(f"controller_period = {controller_period} s must be a positive integer multiple of "
                             f"actuator_step = {actuator_step} s")
        if controller_period < 1e-3 - 1e-12:
            raise ValueError(f"controller_period = {controller_period} s: the controller runs at most at 1 kHz")
        self.ratio = int(round(ratio))
        self.actuator_step = actuator_step
        self.controller_period = controller_period
        self.rcf = hyq_rcf()
        self.params = self.rcf.check_params(params)
        if not (math.isfinite(desired_speed) and 0 < desired_speed <= 2.0):
            raise ValueError(f"desired_speed = {desired_speed} m/s must be in (0, 2]")
        self.desired_speed = desired_speed
        self.model = HyQModel(plant_model_config(self.plant, model_config), self.robot,
                              terrain=plant_terrain(self.plant, model_config), comm_step=actuator_step)
        spec, self.plant_unapplied = plant_actuator_spec(self.plant, actuators)
        self.actuators = ActuatorSet(actuators, joint_infos(self.robot), step=actuator_step, spec=spec)
        self.sensors = (SensorModel(self.plant, model_config.terrain.seed, controller_period, actuator_step)
                        if SensorModel.needed(self.plant) else None)
        self.controller = controller or compiled_controller()
        self.controller.params[:] = self.params
        self.controller.v_des[0] = desired_speed
        self.mass = self.robot.total_mass            # the simulated robot's (the plant's) true mass
        # the mass the learner's cost knows: the model's, whatever the plant (on a robot, too, the learner
        # normalises by the model's mass)
        self.model_robot = robot or load_hyq()
        self.model_mass = self.model_robot.total_mass
        self.monitor = FailureMonitor(self.robot, failure)
        self.cause = ""                  # why the last run ended (empty when it ran to the end)
        self.timing = {"multibody": 0.0, "actuators": 0.0, "controller": 0.0, "glue": 0.0}
        # the C loop, bound now (set-up, not run time) where it applies: the multibody step is the actuator
        # step, the controller the compiled RCF; elsewhere run() keeps the Python loop
        from controllers.codegen import CompiledRCF
        self._native = None
        if self.model.config.step_size == actuator_step and type(self.controller) is CompiledRCF:
            from hyq_cosim.cosim.native_loop import NativeLoop
            self._native = NativeLoop(self)

    def _native_loop(self):
        n = self._native
        return n if NATIVE_LOOP and n is not None and n.controller is self.controller else None

    def start_pose(self) -> np.ndarray:
        """The RCF's standing pose (nominal feet) placed just above the terrain."""
        q = self.model.home_coordinates()
        feet = self.rcf.settings.nominal_feet
        q[6:] = np.concatenate([leg.ik(np.array(p)) for leg, p in zip(self.rcf.legs, feet)])
        ground = max(self.model.terrain_max_height_under(q[0] + p[0], q[1] + p[1], 0.03) for p in feet)
        lowest = min(p[2] for p in feet)
        if self.robot is not self.model_robot:    # a plant's legs: where its feet really are at these angles
            lowest = min(leg_forward_kinematics(leg, q[6 + 3 * k:9 + 3 * k])[2] for k, leg in enumerate(self.robot.legs))
        q[2] = ground + self.robot.legs[0].foot_radius - lowest + 0.001
        return q

    def __enter__(self) -> "CoSimulation":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def run(self, duration: float, stop=None, record: bool = True) -> tuple[RunStatus, Recorder]:
        """Run for ``duration`` s; ``stop(i, rec)`` may end it early (early abort).

        Returns (status, recording); :attr:`cause` says why a run that did not end ``OK`` ended."""
        if not (math.isfinite(duration) and duration > 0):
            raise ValueError(f"duration = {duration!r} must be a positive number of seconds")
        n = int(round(duration / self.actuator_step))
        rec = Recorder(n)
        model, acts, ctrl = self.model, self.actuators, self.controller
        model.reset(self.start_pose())
        self.monitor.reset()
        state = model.state()
        c_state, out = ctrl.state, ctrl
        status, self.cause = RunStatus.OK, ""
        clock = time.perf_counter
        tm = self.timing
        rec.pressures = (acts.supply_pressure, acts.tank_pressure)
        sensors = self.sensors
        if sensors is not None:
            sensors.reset()
        delayed = sensors is not None and sensors.latency_steps > 0
        # the set's signals in the recorder's order, and the controller's feet_des and stance: one block each
        n_sig = len(ACTUATOR_SIGNALS)
        signal_block = acts.signal_block[:n_sig]
        controller_block = _adjacent(out.feet_des, out.stance)
        native = self._native_loop()
        if native is not None:
            if n > 0:
                ctrl.reset(self.rcf.initial_memory())     # as the Python loop's first tick does
            status, self.cause = native.run(self, n, rec, stop, record, signal_block)
            return status, rec
        for i in range(n):
            t0 = clock()
            t = model.time
            if delayed:
                sensors.observe(state)
            if i % self.ratio == 0:
                if i == 0:
                    ctrl.reset(self.rcf.initial_memory())     # the reactive memory: standing on four feet
                if sensors is not None:                       # the plant's sensing errors and latency
                    sensors.fill(c_state, state)
                else:
                    c_state[STATE.roll] = state.base_euler[2]
                    c_state[STATE.pitch] = state.base_euler[1]
                    c_state[STATE.angular_velocity] = state.angular_velocity_base
                    c_state[STATE.joint_angles] = state.joint_angles
                    c_state[STATE.joint_velocities] = state.joint_velocities
                    c_state[STATE.joint_torques] = state.joint_torques    # what the load cells measure
                ctrl.t[0] = t
                try:
                    ctrl.evaluate()
                except (FloatingPointError, RuntimeError) as exc:     # NaN guard, or the C code's error
                    status, self.cause = RunStatus.ERROR, f"controller: {exc}"
                    break
                ctrl.advance()                                # memory_next -> memory for the next tick
                acts.set_setpoints(out.q_d, out.qd_d, out.tau_ff, out.kp, out.kd)
            t1 = clock()
            try:
                tau = acts.step(state.joint_angles, state.joint_velocities)
            except (ActuatorError, FMUError) as exc:
                status, self.cause = RunStatus.ERROR, f"actuators: {exc}"
                break
            t2 = clock()
            try:
                model.step(tau)
                state = model.state()
            except SimulationError as exc:
                status, self.cause = RunStatus.ERROR, f"multibody: {exc}"
                break
            t3 = clock()
            if record:
                rec.robot[i] = state.buffer
                rec.actuator[i, :n_sig] = signal_block
                if controller_block is not None:
                    rec.controller[i] = controller_block
                else:
                    rec.controller[i, :12] = out.feet_des
                    rec.controller[i, 12:] = out.stance
                rec.size = i + 1
            t4 = clock()
            tm["controller"] += t1 - t0
            tm["actuators"] += t2 - t1
            tm["multibody"] += t3 - t2
            tm["glue"] += t4 - t3
            # failures are checked at the controller's rate: 4 ms resolves a fall or a joint past its range
            failure = None
            if (i + 1) % self.ratio == 0:
                if not (np.isfinite(state.q).all() and np.isfinite(state.qd).all()):
                    status, self.cause = RunStatus.ERROR, f"multibody: non-finite state at t = {model.time:.4f} s"
                    break
                failure = self.monitor.check(state, model.terrain.height_at(state.base_position[0],
                                                                            state.base_position[1]))
            if failure is not None:
                status, cause = failure
                self.cause = f"{cause} at t = {model.time:.3f} s"
                break
            if stop is not None and stop(i, rec):
                status, self.cause = RunStatus.ABORTED, f"stopped early at t = {model.time:.3f} s"
                break
        return status, rec

    def close(self) -> None:
        """Free the FMU instances; safe to call twice."""
        self.actuators.close()

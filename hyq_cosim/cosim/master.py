"""The co-simulation master: Exudyn robot + actuator FMUs + the compiled RCF, at fixed rates.

Rates (integer ratios): the whole-body controller every ``controller_period`` (default 4 ms, 250 Hz),
the actuator chains (board firmware, valves, cylinders) every ``actuator_step`` (1 ms), the multibody
every ``model.step_size`` (0.25 ms). Evaluation order of one actuator step [t, t + h]:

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
from dataclasses import dataclass, field

import numpy as np

from actuators.fmu import FMUError
from actuators.sets import ActuatorError, ActuatorSet, JointInfo
from controllers.layout import STATE

from hyq_cosim.multibody.config import ModelConfig
from hyq_cosim.multibody.model import HyQModel, SimulationError
from hyq_cosim.robot.description import JOINT_KINDS, QuadrupedDescription, load_hyq
from hyq_cosim.robot.spec import FailureCriteria, FailureMonitor, RunStatus, is_front


def joint_infos(robot: QuadrupedDescription) -> list[JointInfo]:
    """The robot's joints as the actuator library takes them (name, kind, front, range)."""
    return [JointInfo(j.name, kind, front, j.lower, j.upper, j.effort)
            for leg, front in zip(robot.legs, is_front(robot)) for j, kind in zip(leg.joints, JOINT_KINDS)]


@dataclass
class Recorder:
    """Preallocated signals, one row per actuator step."""
    n: int
    t: np.ndarray = field(init=False)
    data: dict = field(init=False)

    SHAPES = {"base": (6,), "base_velocity": (3,), "angular_velocity_base": (3,), "q": (12,), "qd": (12,),
              "tau": (12,), "tau_ref": (12,), "feet_base": (4, 3), "feet_des": (4, 3), "contact_forces": (4, 3),
              "in_contact": (4,), "stance": (4,), "cop": (3,), "com": (3,), "p_A": (12,), "p_B": (12,),
              "xv": (12,), "Q_s": (12,), "Q_r": (12,), "hydraulic_power": (12,)}

    def __post_init__(self):
        self.t = np.zeros(self.n)
        self.data = {k: np.zeros((self.n, *s)) for k, s in self.SHAPES.items()}
        self.size = 0

    def __getitem__(self, key):
        return self.t[:self.size] if key == "t" else self.data[key][:self.size]


class CoSimulation:
    def __init__(self, params: np.ndarray, desired_speed: float, model_config: ModelConfig | None = None,
                 actuators: str = "hydraulic", controller_period: float = 4e-3, actuator_step: float = 1e-3,
                 robot: QuadrupedDescription | None = None, controller=None,
                 failure: FailureCriteria = FailureCriteria()):
        from hyq_cosim.cosim.controller import compiled_controller, hyq_rcf

        self.robot = robot or load_hyq()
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
        self.model = HyQModel(model_config, self.robot, comm_step=actuator_step)
        self.actuators = ActuatorSet(actuators, joint_infos(self.robot), step=actuator_step)
        self.controller = controller or compiled_controller()
        self.controller.params[:] = self.params
        self.controller.v_des[0] = desired_speed
        self.mass = self.robot.total_mass
        self.monitor = FailureMonitor(self.robot, failure)
        self.cause = ""                  # why the last run ended (empty when it ran to the end)
        self.timing = {"multibody": 0.0, "actuators": 0.0, "controller": 0.0, "glue": 0.0}

    def start_pose(self) -> np.ndarray:
        """The RCF's standing pose (nominal feet) placed just above the terrain."""
        q = self.model.home_coordinates()
        feet = self.rcf.settings.nominal_feet
        q[6:] = np.concatenate([leg.ik(np.array(p)) for leg, p in zip(self.rcf.legs, feet)])
        ground = max(self.model.terrain_max_height_under(q[0] + p[0], q[1] + p[1], 0.03) for p in feet)
        q[2] = ground + self.robot.legs[0].foot_radius - min(p[2] for p in feet) + 0.001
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
        data = rec.data
        for i in range(n):
            t0 = clock()
            t = model.time
            if i % self.ratio == 0:
                if i == 0:
                    ctrl.reset(self.rcf.initial_memory())     # the reactive memory: standing on four feet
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
            if not np.isfinite(state.q).all():
                status, self.cause = RunStatus.ERROR, f"multibody: non-finite state at t = {model.time:.4f} s"
                break
            if record:
                rec.t[i] = model.time
                data["base"][i] = state.q[:6]
                data["base_velocity"][i] = state.linear_velocity_world
                data["angular_velocity_base"][i] = state.angular_velocity_base
                data["q"][i] = state.joint_angles
                data["qd"][i] = state.joint_velocities
                data["tau"][i] = tau
                data["tau_ref"][i] = acts.signals["tau_ref"]
                data["feet_base"][i] = state.foot_positions_base
                data["feet_des"][i] = out.feet_des.reshape(4, 3)
                data["contact_forces"][i] = state.contact_forces
                data["in_contact"][i] = state.in_contact
                data["stance"][i] = out.stance
                data["cop"][i] = state.centre_of_pressure
                data["com"][i] = state.com
                for key in ("p_A", "p_B", "xv", "Q_s", "Q_r"):
                    data[key][i] = acts.signals[key]
                data["hydraulic_power"][i] = acts.hydraulic_power()
                rec.size = i + 1
            t4 = clock()
            tm["controller"] += t1 - t0
            tm["actuators"] += t2 - t1
            tm["multibody"] += t3 - t2
            tm["glue"] += t4 - t3
            # failures are checked at the controller's rate: 4 ms resolves a fall or a joint past its range
            failure = None if (i + 1) % self.ratio else self.monitor.check(
                state, model.terrain.height_at(state.base_position[0], state.base_position[1]))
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

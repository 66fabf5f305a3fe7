"""A gait on HyQ's joint boards over CAN (:func:`trial`), or its rehearsal in simulation (:func:`rehearse`).

    import hyq_cosim
    result = hyq_cosim.rehearse("flat-0.5", duration=4.0, out="runs/rehearsal")
    result.status, result.summary["cost_terms"]
    hyq_cosim.trial("flat-0.5", bus_config="buses.toml", dry_run=True, out="runs/check")

A rehearsal runs the same code path as a hardware trial: the compiled RCF on the "PC" -> packed CAN
setpoint frames on four python-can buses -> simulated boards (protocol, watchdogs) -> the actuator FMUs
-> the Exudyn robot -> feedback frames -> the PC. The boards step in lock-step with SYNC. Everything the
controller uses arrives over CAN: the joint state from the boards, the trunk's roll, pitch and rates from
the IMU bridge on leg 0's bus (simulated in a rehearsal). The forward speed and the centre of pressure,
which the cost's r_s and phi_tm need, are not on the buses: a rehearsal takes them from the simulated
robot, a hardware trial reports those terms as unmeasured.

Every frame is logged to ``frames.blf`` (python-can's BLF writer; decode with ``hw/hyq_can.dbc``),
telemetry to ``telemetry.csv``; ``summary.json`` holds the seed's cost terms (Table III) computed from the
trial's own feedback, the CoT, the faults and frame counts; figures compare commanded and measured
torques and show the tracking errors over one gait cycle (mean and spread, like the seed's Fig. 9).

A hard-wired e-stop remains mandatory on the robot: the software supervisor is a second line of defence.
"""
from __future__ import annotations

import csv
import hashlib
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from controllers.layout import STATE
from hw import protocol as P
from hw.master import BusMaster, EndRun, StartupError
from hw.realtime import LockStepClock, RealTimeConfig, Terminated, WallClock
from hw.safety import Layout, Limits
from learning.cost import CostWeights, RolloutSignals, rollout_cost

from controllers.rcf import params_to_dict

from hyq_cosim.cosim.run import STEP_FREQUENCY, params_file, prepare, scenario_for_params
from hyq_cosim.processes import refuse_in_worker_bootstrap
from hyq_cosim.rundir import RunDirError, claim_run_dir, next_free_dir, write_json
from hyq_cosim.cosim.scenario import read_toml
from hyq_cosim.robot.description import JOINT_KINDS, load_hyq
from hyq_cosim.robot.spec import HOLD_KD, HOLD_KP, LEG_NAMES, FailureMonitor, RunStatus



def hw_limits(robot) -> Limits:
    """The robot's limits as the bus master's supervisor takes them (from the URDF and the spec)."""
    return Limits(robot.joint_lower, robot.joint_upper, torque=robot.joint_effort, hold_kp=HOLD_KP, hold_kd=HOLD_KD,
                  velocity=float(robot.joint_velocity_limit.min()))


SATURATION_MARGIN = 1.25   # a feed-forward up to this times a joint's limit is saturation, beyond it a fault


def saturate_feed_forward(tau_ff: np.ndarray, limit: np.ndarray, margin: float = SATURATION_MARGIN):
    """The feed-forward the trial sends, and which joints asked beyond their limit.

    Up to ``margin`` times the limit the request is saturation, as in simulation: the boards clamp tau_ff
    to the same limit (docs/hw.md), so the trial sends the limit and counts it. The RCF's peaks on the
    2017 trunk were 1.09-1.16 times the limit. Beyond the margin on any joint the request is a controller
    gone wrong: the values go out unclipped, and the supervisor's torque_limit check trips."""
    tau_ff = np.asarray(tau_ff, float)
    ratio = np.abs(tau_ff) / limit
    over = ratio > 1.0
    if np.any(ratio > margin):
        return tau_ff.copy(), over
    return np.clip(tau_ff, -limit, limit), over


def hw_layout() -> Layout:
    return Layout(LEG_NAMES, tuple(k.upper() for k in JOINT_KINDS))


class DelayLine:
    """A CAN path's transport delay in whole 1 ms steps: each value leaves ``latency`` steps after it came
    in, plus a uniform jitter of 0..``jitter`` steps per frame; frames never overtake each other (a CAN
    bus keeps their order), so a value's delay is at least its predecessor's minus one step."""

    def __init__(self, latency: int, jitter: int, rng: np.random.Generator):
        self.latency, self.jitter, self.rng = latency, jitter, rng
        self.buffer: list = []
        self.k = 0              # index of the next value pushed
        self.out = 0            # index of the value delivered last

    def __call__(self, value):
        """Push this step's value; returns the one that arrives in this step."""
        self.buffer.append(value)
        delay = self.latency + (int(self.rng.integers(0, self.jitter + 1)) if self.jitter else 0)
        self.out = min(max(self.out, self.k - delay, 0), self.k)
        self.k += 1
        first = self.k - len(self.buffer)
        del self.buffer[:self.out - first]       # older values can never arrive again
        return self.buffer[0]


class RobotPlant:
    """The co-simulated robot behind the simulated boards: actuator set + Exudyn, one 1 ms step per SYNC.
    ``scenario.plant`` perturbs it (hyq_cosim.plants), including the CAN path's latency and jitter."""

    def __init__(self, scenario):
        from hyq_cosim.cosim.master import CoSimulation
        from hyq_cosim.plants import load_plant

        self.cosim = CoSimulation(scenario.params, scenario.desired_speed, scenario.model, scenario.actuators,
                                  scenario.controller_period, plant=scenario.plant)
        self.model, self.acts = self.cosim.model, self.cosim.actuators
        self.model.reset(self.cosim.start_pose())
        self.state = self.model.state()
        self.q = self.state.joint_angles.copy()
        plant = load_plant(scenario.plant)
        step = self.cosim.actuator_step
        latency, jitter = (plant.get(k) / step for k in ("can.latency", "can.jitter"))
        for key, v in (("can.latency", latency), ("can.jitter", jitter)):
            if abs(v - round(v)) > 1e-9:
                raise ValueError(f"plant {plant.name!r}: {key} = {plant.get(key)} s must be a multiple of the "
                                 f"{step} s step of the boards")
        # the sensing errors reach the PC through the boards' feedback and the IMU bridge, sampled each 1 ms
        from hyq_cosim.plants.sensing import SensorModel
        self.sensors = (SensorModel(plant, scenario.model.terrain.seed, step, step) if SensorModel.needed(plant)
                        else None)
        if self.sensors is not None:
            from controllers.layout import STATE
            self._layout, self._measured = STATE, np.zeros(STATE.size)
            self._sense(self.state)
        self.delayed = bool(round(latency) or round(jitter))
        if self.delayed:
            rng = np.random.default_rng([int(scenario.model.terrain.seed), 0xCA0])
            self.setpoint_path = DelayLine(int(round(latency)), int(round(jitter)), rng)
            self.feedback_path = DelayLine(int(round(latency)), int(round(jitter)), rng)

    def put_on_stand(self, lift: float) -> None:
        """The trunk bolted to a stand ``lift`` m above its standing pose, the feet in the air (excitation)."""
        q = self.cosim.start_pose()
        q[2] += lift
        self.model.reset(q)
        self.model.hold_base(q[:6])
        self.state = self.model.state()
        self.q = self.state.joint_angles.copy()
        if self.sensors is not None:
            self._sense(self.state)

    def _sense(self, state) -> None:
        if self.sensors.latency_steps:
            self.sensors.observe(state)
        self.sensors.fill(self._measured, state)

    def imu(self):
        if self.sensors is not None:
            m, L = self._measured, self._layout
            w = m[L.angular_velocity]
            return float(m[L.roll][0]), float(m[L.pitch][0]), float(w[0]), float(w[1])
        s = self.state
        return s.base_euler[2], s.base_euler[1], s.angular_velocity_base[0], s.angular_velocity_base[1]

    def step(self, q_d, qd_d, tau_ff, kp, kd):
        if self.delayed:
            q_d, qd_d, tau_ff, kp, kd = self.setpoint_path(tuple(np.array(a, float) for a in (q_d, qd_d, tau_ff,
                                                                                             kp, kd)))
        self.acts.set_setpoints(q_d, qd_d, tau_ff, kp, kd)
        tau = self.acts.step(self.state.joint_angles, self.state.joint_velocities).copy()
        self.model.step(tau)
        self.state = self.model.state()
        s = self.acts.signals
        feedback = self.state.joint_angles, self.state.joint_velocities, tau, s["p_A"], s["p_B"], s["xv"]
        if self.sensors is not None:
            self._sense(self.state)
            m, L = self._measured, self._layout
            feedback = m[L.joint_angles], m[L.joint_velocities], m[L.joint_torques], s["p_A"], s["p_B"], s["xv"]
        if self.delayed:
            return self.feedback_path(tuple(np.array(a, float) for a in feedback))
        return feedback


class SessionDone(EndRun):
    """Raised by an on-robot learning session to end its trot (a completed run, not a fault)."""


class _Fell(Exception):
    """The rehearsed robot fell or failed (the robot spec's criterion): ends the loop through its fail-safe exit."""


# [s] per SDO answer at start-up. On the robot canopen's 0.3 s: a board that has not answered by then is not
# there. In rehearsal the boards answer from threads of this process, so an answer can only be late (a host
# that did not schedule them, e.g. a shared CI machine) and never lost: a wall-clock bet would fail the run.
HARDWARE_SDO_TIMEOUT = 0.3
REHEARSAL_SDO_TIMEOUT = 10.0


def run_trial(scenario, duration: float, out: Path, rehearse: bool = True, bus_config: dict | None = None,
              dry_run: bool = False, inject=None, params_info: dict | None = None, excitation=None,
              session=None) -> dict:
    """A trial (or its rehearsal). ``inject(k, master, sim)`` is called before the controller of cycle k
    (fault injection in tests). ``session`` (on-robot learning, :mod:`hyq_cosim.trials.online`) changes the
    policy between cycles: ``session.gait_time(k, ctrl)`` gives the RCF's clock of cycle k (it may set new
    parameters at a gait-cycle boundary), ``session.observed(k, row, plant_state)`` sees each telemetry row,
    and raising :class:`SessionDone` from either ends the trot through the fail-safe exit as completed.
    ``excitation`` (:class:`hyq_cosim.trials.excite.Excitation`): instead of the RCF's gait, the robot on a
    stand sweeps every joint (in rehearsal the simulated trunk is held). Every way out of the cyclic loop
    holds the boards and shuts down (``hw.master``); KeyboardInterrupt and ``hw.realtime.Terminated`` are
    re-raised after the summary."""
    from hyq_cosim.cosim.controller import compiled_controller, hyq_rcf
    from hw.nodes import SimulatedRobot

    out.mkdir(parents=True, exist_ok=True)
    robot = load_hyq()
    kp0, kd0 = HOLD_KP, HOLD_KD                  # the hold gains (HOLD and start-up)
    limits, layout = hw_limits(robot), hw_layout()
    if excitation is not None:
        excitation.check(limits, scenario.controller_period)      # before any bus is opened
    ctrl = compiled_controller()
    ctrl.params[:] = scenario.params
    ctrl.v_des[0] = scenario.desired_speed
    period = scenario.controller_period
    writer = can.BLFWriter(str(out / "frames.blf"))
    plant = sim = None
    if rehearse:
        channels = [f"hyq-trial-{id(out)}-leg{k}" for k in range(4)]
        specs = [{"interface": "virtual", "channel": ch} for ch in channels]
        plant = RobotPlant(scenario)
        if excitation is not None:
            from hyq_cosim.trials.excite import STAND_LIFT
            plant.put_on_stand(STAND_LIFT)
        monitor = FailureMonitor(robot)
        sim = SimulatedRobot(channels, plant, disabled_gains=(kp0, kd0))
        clock = LockStepClock(sim.run_until)
    else:
        specs = bus_config["bus"]
        clock = WallClock()
    rows, status, report, interrupt = [], "ok", None, None
    cause = ""                    # why the run did not complete: the robot spec's criterion, the fault, the start-up's
    buses, networks = [], []
    try:
        buses = [can.Bus(receive_own_messages=False, **{k: v for k, v in s.items()}) for s in specs]
        networks = [P.canopen_network(**s) for s in specs]
        # on hardware: SCHED_FIFO and locked memory where permitted (refusals are logged and reported)
        rt = RealTimeConfig() if rehearse else RealTimeConfig(fifo_priority=50, lock_memory=True)
        master = BusMaster(buses, limits, layout, clock=clock, log=writer.on_message_received,
                           networks=networks, period=period, realtime=rt,
                           sdo_timeout=REHEARSAL_SDO_TIMEOUT if rehearse else HARDWARE_SDO_TIMEOUT)
    except BaseException:
        writer.stop()
        P.close_all(networks, buses)
        if sim:
            sim.close()
        if plant:
            plant.cosim.close()
        raise
    cycles = int(round(duration / period)) if not dry_run else 0
    if session is not None:
        cycles = session.max_cycles
    saturated = {"cycles": 0, "per_joint": np.zeros(12, int), "peak_ratio": 0.0}

    def record(k, fb, tau_cmd, feet_des, stance, gait: bool = True):
        """One telemetry row (the plant's truth beside the bus data in rehearsal), then the fall check."""
        st = plant.state if plant else None
        moving = st is not None and gait             # on the stand the trunk has no speed, CoP or CoM to record
        rows.append([k * period, *fb.q, *fb.qd, *fb.tau, *np.clip(tau_cmd, -limits.torque, limits.torque),
                     *feet_des, *(st.linear_velocity_world if moving else np.zeros(3)),
                     *(st.base_euler if st is not None else np.zeros(3)),
                     *(st.centre_of_pressure if moving else np.full(3, np.nan)),
                     *(st.com if moving else np.full(3, np.nan)), *stance,
                     k, time.time(), 1e3 * float(master.stats.lateness[k]), *master.imu[:2]])
        if st is not None:
            failure = monitor.check(st, plant.model.terrain.height_at(st.base_position[0], st.base_position[1]))
            if failure is not None:
                raise _Fell(*failure)

    sweep = {}                                  # the excitation's start pose and amplitudes (cycle 0)

    def excite(k, fb):
        """The excitation's setpoints: a chirp about the pose the joints had at cycle 0 (bus data)."""
        if k == 0:
            from hyq_cosim.cosim.master import joint_infos
            kinds = [j.kind for j in joint_infos(robot)]
            sweep["q0"] = np.array(fb.q, float)
            sweep["a"] = excitation.amplitudes(sweep["q0"], kinds, limits.lower, limits.upper, limits.soft_margin)
            sweep["kp"], sweep["kd"] = excitation.gains(kinds)
        q_d, qd_d = excitation.reference(k * period, sweep["q0"], sweep["a"])
        kp, kd = sweep["kp"], sweep["kd"]
        record(k, fb, kp * (q_d - fb.q) + kd * (qd_d - fb.qd), np.zeros(12), np.zeros(4), gait=False)
        return q_d, qd_d, np.zeros(12), kp.copy(), kd.copy()

    def controller(k, fb):
        if inject is not None:
            inject(k, master, sim)
        if excitation is not None:
            return excite(k, fb)
        if k == 0:
            ctrl.reset(hyq_rcf().initial_memory())         # the reactive memory: standing on four feet
        s = ctrl.state
        s[STATE.roll], s[STATE.pitch] = master.imu[0], master.imu[1]
        s[STATE.angular_velocity] = (master.imu[2], master.imu[3], 0.0)   # the RCF uses no yaw rate
        s[STATE.joint_angles], s[STATE.joint_velocities] = fb.q, fb.qd
        s[STATE.joint_torques] = fb.tau                  # contact from the boards' torques: bus data only
        ctrl.t[0] = k * period if session is None else session.gait_time(k, ctrl)
        ctrl.evaluate(check=False)
        ctrl.advance()
        record(k, fb, ctrl.tau_ff + ctrl.kp * (ctrl.q_d - fb.q) + ctrl.kd * (ctrl.qd_d - fb.qd), ctrl.feet_des,
               ctrl.stance)
        if session is not None:
            session.observed(k, rows[-1], plant.state if plant else None)
        tau_ff, over = saturate_feed_forward(ctrl.tau_ff, limits.torque)
        if over.any():
            saturated["cycles"] += 1
            saturated["per_joint"] += over
            saturated["peak_ratio"] = max(saturated["peak_ratio"], float(np.max(np.abs(ctrl.tau_ff) / limits.torque)))
        return ctrl.q_d.copy(), ctrl.qd_d.copy(), tau_ff, ctrl.kp.copy(), ctrl.kd.copy()

    try:
        with master:
            master.wait_heartbeats()
            master.check_and_configure(P.Mode.IMPEDANCE)
            if rehearse:                       # the SDO transport's copies of every frame: half the rehearsal's time
                master.release_sdo()
                sim.release_sdo()
            master.enable(activate=not dry_run)
            master.require_imu = True
            if dry_run:
                master.shutdown()
            else:
                report = master.run(controller, cycles)
                if report.reason != "completed":
                    status = f"hold: {master.supervisor.cause}"
                    if master.supervisor.faults:
                        f = master.supervisor.faults[-1]
                        cause = f"{f.cause}: {f.detail}"
    except StartupError as exc:
        status, cause = f"startup failed: {exc}", str(exc)
    except SessionDone:
        pass                                     # the learning ended the trot (boards held, shut down)
    except _Fell as exc:
        status = exc.args[0].value
        cause = exc.args[1]
    except (KeyboardInterrupt, Terminated) as exc:
        status = "interrupted" if isinstance(exc, KeyboardInterrupt) else "terminated"
        interrupt = exc
    finally:
        writer.stop()
        if sim:
            sim.close()
        if plant:
            plant.cosim.close()
    extra = {"cause": cause,
             "tau_ff_saturated": {"cycles": saturated["cycles"], "peak_ratio": saturated["peak_ratio"],
                                  "joints": {layout.names([j]): int(n) for j, n in enumerate(saturated["per_joint"])
                                             if n}}}
    if rehearse:
        from hyq_cosim.plants import load_plant
        extra["plant"] = load_plant(scenario.plant).to_dict()
    if excitation is not None:
        extra["excitation"] = excitation.to_dict()
    summary = _summarise(rows, scenario, robot, master, status, rehearse, out, period,
                         report.stats if report else master.stats.summary(),
                         {**(params_info or {}), "params": params_to_dict(scenario.params)}, extra,
                         gait=excitation is None)
    if interrupt is not None:
        raise interrupt
    return summary


def _summarise(rows, scenario, robot, master, status, rehearse, out: Path, period: float, realtime: dict,
               params_info: dict, extra: dict, gait: bool = True) -> dict:
    """The trial's summary, written to ``out/summary.json``; ``extra`` (the fall's cause, the saturated
    feed-forward, the plant) goes into the file too. ``gait``: False for an excitation on a stand (no
    cost, no gait cycle: the torque figure only)."""
    header = (["t"] + [f"q{j}" for j in range(12)] + [f"qd{j}" for j in range(12)] + [f"tau{j}" for j in range(12)]
              + [f"tau_cmd{j}" for j in range(12)] + [f"foot_des{k}" for k in range(12)] + ["vx", "vy", "vz"]
              + ["yaw", "pitch", "roll"] + ["cop_x", "cop_y", "cop_z", "com_x", "com_y", "com_z"]
              + [f"stance{k}" for k in range(4)] + ["cycle", "t_wall", "lateness_ms"]
              + ["imu_roll", "imu_pitch"])           # what the PC received over CAN (yaw ... roll: the plant's)
    with open(out / "telemetry.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    mode = "rehearsal" if rehearse else "hardware"
    summary = {"mode": mode if gait else f"excitation {mode}", "scenario": scenario.name, "status": status,
               "duration_s": rows[-1][0] + period if rows else 0.0, "frames_sent": master.frames_sent,
               "frames_received": master.frames_received,
               "faults": [{"t": f.time, "t_wall": f.wall, "cause": f.cause, "detail": f.detail}
                          for f in master.supervisor.faults],
               "realtime": realtime, **params_info}
    if len(rows) > 10 and not gait:
        a = np.array(rows)
        _figures(out, a[:, 0], a[:, 25:37], a[:, 37:49], None)
    if len(rows) > 10 and gait:
        a = np.array(rows)
        t, q, qd, tau, tau_cmd = a[:, 0], a[:, 1:13], a[:, 13:25], a[:, 25:37], a[:, 37:49]
        feet_des = a[:, 49:61].reshape(-1, 4, 3)
        v, eul = a[:, 61:64], a[:, 64:67]
        cop, com = a[:, 67:70], a[:, 70:73]
        feet = np.stack([foot_positions_base(robot, q[i]) for i in range(len(q))])
        measured = bool(rehearse)
        fwd = v[:, 0] * np.cos(eul[:, 0]) + v[:, 1] * np.sin(eul[:, 0])
        if not measured:                   # no speed or CoP on the buses: r_s and phi_tm stay unmeasured
            fwd = np.full_like(t, scenario.desired_speed)
        sl = slice(None)                   # one row per controller cycle
        sig = RolloutSignals(t[sl], fwd[sl], qd[sl], tau[sl], q[sl], feet[sl], feet_des[sl], cop[sl], com[sl],
                             robot.joint_lower, robot.joint_upper, robot.joint_effort, robot.total_mass,
                             scenario.desired_speed, failed=status in (RunStatus.FELL.value, RunStatus.FAILED.value))
        terms = rollout_cost(sig, CostWeights(discard_time=min(scenario.discard_time, t[-1] / 2)))
        keep = t >= min(scenario.discard_time, t[-1] / 2)
        dist = float(np.sum(fwd[keep]) * period)
        work = float(np.abs(qd[keep] * tau[keep]).sum() * period)
        cost_terms = terms.as_dict()
        if not measured:
            for k in ("r_s", "phi_tm"):
                cost_terms[k] = None
        summary.update({"cost_terms": cost_terms,
                        "mean_speed_mps": float(fwd[keep].mean()) if measured else None,
                        "cot_mech": (work / (robot.total_mass * scenario.model.gravity * dist) if dist > 1e-3
                                     else math.inf) if measured else None})
        f = float(scenario.params[STEP_FREQUENCY])
        summary["cycle"] = cycle_statistics(t[keep], f, np.linalg.norm(feet - feet_des, axis=2)[keep],
                                            np.abs(qd[keep] * tau[keep]).sum(axis=1), fwd[keep],
                                            scenario.desired_speed, robot.total_mass * scenario.model.gravity,
                                            measured)
        _figures(out, t, tau, tau_cmd, summary["cycle"])
    if rehearse:
        summary["realtime"]["clock"] = ("lock-step: every cycle waits for the simulated robot, so achieved_rate_hz "
                                        "is the simulation's speed and missed deadlines cannot occur; only a "
                                        "hardware trial measures real-time behaviour")
    summary.update(extra)
    write_json(out / "summary.json", summary, default=float)
    return summary


def foot_positions_base(robot, q) -> np.ndarray:
    """The four feet in the base frame at joint angles ``q`` (the cost's r_ft compares them with the RCF's)."""
    from hyq_cosim.robot.description import leg_forward_kinematics
    return np.array([leg_forward_kinematics(leg, q[3 * k:3 * k + 3]) for k, leg in enumerate(robot.legs)])


PHASE_BINS = 25


def cycle_statistics(t, f, foot_err, power, speed, v_des, weight, measured: bool) -> dict:
    """The seed's Fig. 9 over one gait cycle: CoT, foot-tracking error and CoM speed error per phase bin,
    mean and variance over the cycles of the steady part (CoT and speed need the speed: rehearsals only)."""
    phase = (t * f) % 1.0
    idx = np.clip((phase * PHASE_BINS).astype(int), 0, PHASE_BINS - 1)
    err = foot_err.mean(axis=1)
    cot = power / (weight * np.maximum(np.abs(speed), 1e-3))
    speed_err = np.abs(1 - speed / v_des)

    def stats(x):
        mean = [float(np.mean(x[idx == b])) if np.any(idx == b) else math.nan for b in range(PHASE_BINS)]
        var = [float(np.var(x[idx == b])) if np.any(idx == b) else math.nan for b in range(PHASE_BINS)]
        return {"mean": mean, "variance": var}
    out = {"phase": [(b + 0.5) / PHASE_BINS for b in range(PHASE_BINS)], "foot_tracking_error_m": stats(err)}
    if measured:
        out["cot"] = stats(cot)
        out["speed_error"] = stats(speed_err)
    return out


def fig9(cycles: dict[str, dict], path: Path, title: str = "over one gait cycle") -> Path:
    """The seed's Fig. 9 for one or more trials (e.g. standard vs learned): mean and +- std per phase."""
    panels = [k for k in ("cot", "foot_tracking_error_m", "speed_error") if all(k in c for c in cycles.values())]
    labels = {"cot": "CoT [-]", "foot_tracking_error_m": "foot tracking error [m]", "speed_error": "|1 - v/v*| [-]"}
    from hyq_cosim.figures.canvas import save_figure, subplots    # matplotlib only when a trial draws
    fig, axes = subplots(len(panels), 1, figsize=(6.5, 2.4 * len(panels)), sharex=True, squeeze=False)
    for ax, key in zip(axes[:, 0], panels):
        for name, c in cycles.items():
            m, sd = np.array(c[key]["mean"]), np.sqrt(np.array(c[key]["variance"]))
            ax.plot(c["phase"], m, label=name)
            ax.fill_between(c["phase"], m - sd, m + sd, alpha=0.2)
        ax.set_ylabel(labels[key])
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[0, 0].set_title(title)
    axes[-1, 0].set_xlabel("gait cycle phase")
    return save_figure(fig, path)


def _figures(out, t, tau, tau_cmd, cycle):
    from hyq_cosim.figures.canvas import save_figure, subplots
    fig, axes = subplots(3, 1, figsize=(7, 6.5), sharex=True)
    sel = t > max(0, t[-1] - 1.5)
    for ax, j, name in zip(axes, (0, 1, 2), ("LF HAA", "LF HFE", "LF KFE")):
        ax.plot(t[sel], tau_cmd[sel, j], "k--", lw=0.8, label="commanded")
        ax.plot(t[sel], tau[sel, j], lw=0.9, label="measured (CAN feedback)")
        ax.set_ylabel(f"{name} [N m]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("time [s]")
    axes[0].set_title("trial: commanded vs measured joint torques")
    save_figure(fig, out / "torques.png")
    if cycle is not None:
        fig9({"trial": cycle}, out / "fig9_cycle.png")


@dataclass
class TrialResult:
    """What :func:`rehearse` and :func:`trial` return; the files are in ``out``."""
    status: str                 # ok, fell, failed, hold: <cause>, startup failed: ..., interrupted, terminated
    summary: dict = field(repr=False)
    out: Path = None

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def rerun(self) -> Path | None:
        """``trial.rrd`` in the trial's directory, from its own telemetry (needs the ``viewer`` extra;
        docs/viewer.md); None when no cycle ran (a dry run)."""
        from hyq_cosim.figures.rrd import write_trial_recording
        return write_trial_recording(self.out)


def load_bus_config(path: str | Path, controller_period: float) -> dict:
    """Four ``[[bus]]`` tables (interface, channel, bitrate), each checked against the per-window budget."""
    data = read_toml(path, "bus config")
    buses = data.get("bus", [])
    if len(buses) != 4 or any("interface" not in b or "channel" not in b for b in buses):
        raise ValueError(f"bus config {path}: needs four [[bus]] tables with interface and channel (one per leg)")
    for leg, b in enumerate(buses):
        P.check_bus_schedule(P.BusLoadConfig(bitrate=float(b.get("bitrate", 1e6)), imu=leg == 0,
                                             cycle_ms=int(round(controller_period * 1e3))))
    return data


def trial_dir(out: str | Path | None, default: str) -> Path:
    """A trial's directory: a new one (``out`` None: the first free ``default``, ``default-2`` ...), never
    one holding another kind of run or an earlier trial's ``frames.blf`` (a hardware log is kept)."""
    out = next_free_dir(default) if out is None else Path(out)
    if (out / "frames.blf").exists():
        raise RunDirError(f"output directory {out} holds an earlier trial's frames.blf; a trial never replaces a "
                          "CAN log — give a new --out")
    return claim_run_dir(out, "trial")


def params_record(params) -> dict:
    """Which learning variables a trial ran: their source (a file with its SHA-256, given values, or the
    scenario's baseline); the values themselves are in ``params``."""
    if params is None:
        return {"params_source": "the scenario's baseline"}
    if isinstance(params, (str, Path)):
        path = params_file(params)
        return {"params_source": str(path), "params_sha256": hashlib.sha256(path.read_bytes()).hexdigest()}
    return {"params_source": "values given to the call"}


def rehearse(scenario=None, *, params=None, duration: float = 5.0, out=None,
             inject=None, plant=None, excite=False) -> TrialResult:
    """A trial's rehearsal: the same code path as :func:`trial`, against the simulated boards and robot.
    ``params`` as in :func:`hyq_cosim.simulate` (unset variables from the scenario's baseline; a learning
    run's directory means its ``learned_params.toml``). ``scenario`` None: the one a learning's ``params``
    were learned on, else flat-0.5. ``out``: a new directory (None: the first free
    ``runs/rehearsal``, ``runs/rehearsal-2`` ...). ``plant``: the simulated robot's deviations from the
    model, the CAN path's latency and jitter included (hyq_cosim.plants; the PC's controller never sees it).
    ``excite``: True (the default sequence) or an :class:`~hyq_cosim.trials.excite.Excitation`: the robot on a
    stand sweeps its joints instead of trotting (``duration`` is then the sweep's plus 1 s at rest)."""
    refuse_in_worker_bootstrap("hyq_cosim.rehearse")
    scenario = scenario_for_params(scenario, params)      # None: the params' learning's, else flat-0.5
    excitation = _excitation(excite)
    if excitation is not None:
        duration = excitation.duration + 1.0
    s = prepare(scenario, params=params, duration=duration, plant=plant)
    record = params_record(params)
    out = trial_dir(out, "runs/rehearsal")
    summary = run_trial(s, s.duration, out, rehearse=True, inject=inject, params_info=record, excitation=excitation)
    return TrialResult(summary["status"], summary, out)


def _excitation(excite):
    from hyq_cosim.trials.excite import Excitation
    if excite is True:
        return Excitation()
    if excite is False or excite is None:
        return None
    if isinstance(excite, Excitation):
        return excite
    raise ValueError(f"excite = {excite!r}: give True (the default sequence) or a hyq_cosim.trials.excite.Excitation")


def trial(scenario=None, *, bus_config, params=None, duration: float = 5.0, out=None,
          dry_run: bool = False, excite=False) -> TrialResult:
    """A trial on the robot's four CAN buses (``bus_config``: a TOML path or its dict). A hard-wired e-stop
    remains mandatory: the software supervisor is a second line of defence (docs/hw.md). ``scenario`` and
    ``params`` as in :func:`rehearse`. ``out``: a new
    directory (None: the first free ``runs/trial``, ``runs/trial-2`` ...). ``excite``: as in :func:`rehearse`;
    the operator puts the robot on a stand first, its feet clear of the ground."""
    refuse_in_worker_bootstrap("hyq_cosim.trial")
    scenario = scenario_for_params(scenario, params)      # None: the params' learning's, else flat-0.5
    excitation = _excitation(excite)
    if excitation is not None:
        duration = excitation.duration + 1.0
    s = prepare(scenario, params=params, duration=duration)
    config = bus_config if isinstance(bus_config, dict) else load_bus_config(bus_config, s.controller_period)
    record = params_record(params)
    out = trial_dir(out, "runs/trial")
    summary = run_trial(s, s.duration, out, rehearse=False, bus_config=config, dry_run=dry_run, params_info=record,
                        excitation=excitation)
    return TrialResult(summary["status"], summary, out)


def _cycle_measured(cycle) -> bool:
    """A trial summary's gait cycle holds a number at every phase of every panel (an interrupted or
    very short trial leaves null there)."""
    if not isinstance(cycle, dict) or not cycle.get("phase"):
        return False
    for key, value in cycle.items():
        if key == "phase":
            continue
        for part in ("mean", "variance"):
            column = value.get(part) if isinstance(value, dict) else None
            if not column or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in column):
                return False
    return True


def compare(runs: dict[str, str | Path], out: str | Path) -> Path:
    """The seed's Fig. 9 and Table III for several trials (e.g. ``{"standard": A, "learned": B}``)."""
    summaries = {}
    for name, d in runs.items():
        path = Path(d) / "summary.json"
        summary = json.loads(path.read_text()) if path.is_file() else {}
        if "cycle" not in summary:
            raise ValueError(f"{d} is not a trial directory (no summary.json with a trial's gait cycle); give "
                             "directories written by python -m hyq_cosim.trial --rehearse or a hardware trial")
        if not _cycle_measured(summary["cycle"]):
            raise ValueError(f"{d}: its gait cycle is not measured (a trial interrupted, or too short to trot whole "
                             "cycles past its acceleration phase); compare trials that did")
        summaries[name] = summary
    out = claim_run_dir(out, "compare")        # after every trial is checked: a refused compare makes nothing
    path = fig9({n: s["cycle"] for n, s in summaries.items()}, out / "fig9_compare.png", " vs ".join(summaries))
    terms = ("r_s", "r_e", "r_tau", "r_lim", "r_ft", "phi_tm", "total")
    lines = ["| term | " + " | ".join(summaries) + " |", "|---|" + "---|" * len(summaries)]
    for t in terms:
        vals = [s.get("cost_terms", {}).get(t) for s in summaries.values()]
        lines.append(f"| {t} | " + " | ".join("unmeasured" if v is None else f"{v:.3f}" for v in vals) + " |")
    lines.append("| CoT | " + " | ".join("unmeasured" if s.get("cot_mech") is None else f"{s['cot_mech']:.3f}"
                                          for s in summaries.values()) + " |")
    (out / "table3.md").write_text("\n".join(lines) + "\n")
    return path

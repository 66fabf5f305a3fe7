"""``python -m hyq_cosim.trial``: a gait on HyQ's joint boards over CAN, or its rehearsal in simulation.

    python -m hyq_cosim.trial --rehearse --scenario flat-0.5 --duration 4 --out runs/trial
    python -m hyq_cosim.trial --bus-config buses.toml --dry-run --out runs/check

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

import argparse
import csv
import json
import math
import sys
import time
import tomllib
from pathlib import Path

import can
import numpy as np

from controllers.layout import STATE
from hw import protocol as P
from hw.master import BusMaster, StartupError
from hw.safety import Limits
from learning.cost import CostWeights, RolloutSignals, rollout_cost

from hyq_cosim.robot.description import load_hyq


class RobotPlant:
    """The co-simulated robot behind the simulated boards: actuator set + Exudyn, one 1 ms step per SYNC."""

    def __init__(self, scenario):
        from actuators.sets import ActuatorSet
        from hyq_cosim.cosim.master import CoSimulation, joint_infos

        self.cosim = CoSimulation(scenario.params, scenario.desired_speed, scenario.model, scenario.actuators,
                                  scenario.controller_period)
        self.model, self.acts = self.cosim.model, self.cosim.actuators
        self.model.reset(self.cosim.start_pose())
        self.state = self.model.state()
        self.q = self.state.joint_angles.copy()

    def imu(self):
        s = self.state
        return s.base_euler[2], s.base_euler[1], s.angular_velocity_base[0], s.angular_velocity_base[1]

    def step(self, q_d, qd_d, tau_ff, kp, kd):
        self.acts.set_setpoints(q_d, qd_d, tau_ff, kp, kd)
        tau = self.acts.step(self.state.joint_angles, self.state.joint_velocities).copy()
        self.model.step(tau)
        self.state = self.model.state()
        s = self.acts.signals
        return self.state.joint_angles, self.state.joint_velocities, tau, s["p_A"], s["p_B"], s["xv"]


def run_trial(scenario, duration: float, out: Path, rehearse: bool = True, bus_config: dict | None = None,
              dry_run: bool = False, inject=None) -> dict:
    from hyq_cosim.cosim.controller import compiled_controller
    from hw.nodes import SimulatedRobot

    out.mkdir(parents=True, exist_ok=True)
    robot = load_hyq()
    limits = Limits(robot.joint_lower, robot.joint_upper, torque=float(robot.joint_effort.max()))
    ctrl = compiled_controller()
    ctrl.params[:] = scenario.params
    ctrl.v_des[0] = scenario.desired_speed
    every = int(round(scenario.controller_period / 1e-3))
    writer = can.BLFWriter(str(out / "frames.blf"))
    plant = sim = None
    base_state = None
    if rehearse:
        channels = [f"hyq-trial-{id(out)}-leg{k}" for k in range(4)]
        specs = [{"interface": "virtual", "channel": ch} for ch in channels]
        plant = RobotPlant(scenario)
        sim = SimulatedRobot(channels, plant)
        idle = sim.process
    else:
        specs = bus_config["bus"]
        next_tick = [time.perf_counter()]

        def idle():                          # real time: wait for the next tick, skip missed ones
            next_tick[0] += 1e-3
            delay = next_tick[0] - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            else:
                next_tick[0] = time.perf_counter()
    buses = [can.Bus(receive_own_messages=False, **{k: v for k, v in s.items()}) for s in specs]
    networks = []
    for s in specs:
        networks.append(P.canopen_network(**s))
    master = BusMaster(buses, limits, setpoint_every=every, idle=idle, log=writer.on_message_received,
                       networks=networks)
    rows, status = [], "ok"
    try:
        master.wait_heartbeats()
        master.check_and_configure(P.Mode.IMPEDANCE, limits.torque)
        kp0, kd0 = np.full(12, 300.0), np.full(12, 10.0)
        master.enable(kp0, kd0, activate=not dry_run)
        master.require_imu = True
        n = int(round(duration / 1e-3)) if not dry_run else 50
        for i in range(n):
            if inject is not None:
                inject(i, master, sim)
            setpoints = None
            fb = master.fb
            if i % every == 0 and not dry_run:
                s = ctrl.state
                s[STATE.roll], s[STATE.pitch] = master.imu[0], master.imu[1]
                s[STATE.angular_velocity] = (master.imu[2], master.imu[3], 0.0)   # the RCF uses no yaw rate
                s[STATE.joint_angles], s[STATE.joint_velocities] = fb.q, fb.qd
                s[STATE.joint_torques] = fb.tau                  # contact from the boards' torques: bus data only
                ctrl.t[0] = i * 1e-3
                ctrl.evaluate(check=False)
                ctrl.advance()
                setpoints = (ctrl.q_d.copy(), ctrl.qd_d.copy(), ctrl.tau_ff.copy(), ctrl.kp.copy(), ctrl.kd.copy())
            master.cycle(setpoints)
            if master.supervisor.latched and status == "ok":
                status = f"hold: {master.supervisor.cause}"
            st = plant.state if plant else None
            tau_cmd = ctrl.tau_ff + ctrl.kp * (ctrl.q_d - fb.q) + ctrl.kd * (ctrl.qd_d - fb.qd)
            rows.append([i * 1e-3, *fb.q, *fb.qd, *fb.tau, *np.clip(tau_cmd, -150, 150), *ctrl.feet_des,
                         *(st.linear_velocity_world if st is not None else np.zeros(3)),
                         *(st.base_euler if st is not None else np.zeros(3)),
                         *(st.centre_of_pressure if st is not None else np.full(3, np.nan)),
                         *(st.com if st is not None else np.full(3, np.nan)), *ctrl.stance])
            if st is not None and st.base_position[2] < 0.3:
                status = "fell"
                break
        master.shutdown()
    except StartupError as exc:
        status = f"startup failed: {exc}"
    finally:
        writer.stop()
        P.close_all(networks, buses)
        if sim:
            sim.close()
        if plant:
            plant.cosim.close()
    summary = _summarise(rows, scenario, robot, master, status, rehearse, out)
    return summary


def _summarise(rows, scenario, robot, master, status, rehearse, out: Path) -> dict:
    header = (["t"] + [f"q{j}" for j in range(12)] + [f"qd{j}" for j in range(12)] + [f"tau{j}" for j in range(12)]
              + [f"tau_cmd{j}" for j in range(12)] + [f"foot_des{k}" for k in range(12)] + ["vx", "vy", "vz"]
              + ["yaw", "pitch", "roll"] + ["cop_x", "cop_y", "cop_z", "com_x", "com_y", "com_z"]
              + [f"stance{k}" for k in range(4)])
    with open(out / "telemetry.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
    summary = {"mode": "rehearsal" if rehearse else "hardware", "scenario": scenario.name, "status": status,
               "duration_s": rows[-1][0] + 1e-3 if rows else 0.0, "frames_sent": master.frames_sent,
               "frames_received": master.frames_received,
               "faults": [{"t": f.time, "cause": f.cause, "detail": f.detail} for f in master.supervisor.faults],
               "master_cycle_us_median": float(np.median(master.cycle_times) * 1e6) if master.cycle_times else None,
               "master_cycle_us_p99": float(np.percentile(master.cycle_times, 99) * 1e6) if master.cycle_times else None}
    if len(rows) > 10:
        a = np.array(rows)
        t, q, qd, tau, tau_cmd = a[:, 0], a[:, 1:13], a[:, 13:25], a[:, 25:37], a[:, 37:49]
        feet_des = a[:, 49:61].reshape(-1, 4, 3)
        v, eul = a[:, 61:64], a[:, 64:67]
        cop, com = a[:, 67:70], a[:, 70:73]
        feet = np.stack([_fk(robot, q[i]) for i in range(len(q))])
        measured = bool(rehearse)
        fwd = v[:, 0] * np.cos(eul[:, 0]) + v[:, 1] * np.sin(eul[:, 0])
        if not measured:                   # no speed or CoP on the buses: r_s and phi_tm stay unmeasured
            fwd = np.full_like(t, scenario.desired_speed)
        sl = slice(3, None, 4)
        sig = RolloutSignals(t[sl], fwd[sl], qd[sl], tau[sl], q[sl], feet[sl], feet_des[sl], cop[sl], com[sl],
                             robot.joint_lower, robot.joint_upper, robot.joint_effort, robot.total_mass,
                             scenario.desired_speed, failed=status == "fell")
        terms = rollout_cost(sig, CostWeights(discard_time=min(scenario.discard_time, t[-1] / 2)))
        keep = t >= min(scenario.discard_time, t[-1] / 2)
        dist = float(np.sum(fwd[keep]) * 1e-3)
        work = float(np.abs(qd[keep] * tau[keep]).sum() * 1e-3)
        cost_terms = terms.as_dict()
        if not measured:
            for k in ("r_s", "phi_tm"):
                cost_terms[k] = None
        summary.update({"cost_terms": cost_terms,
                        "mean_speed_mps": float(fwd[keep].mean()) if measured else None,
                        "cot_mech": (work / (robot.total_mass * 9.81 * dist) if dist > 1e-3 else math.inf)
                        if measured else None})
        _figures(out, t, tau, tau_cmd, q, feet, feet_des, float(scenario.params[2]), keep)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float))
    return summary


def _fk(robot, q):
    from hyq_cosim.robot.description import leg_forward_kinematics
    return np.array([leg_forward_kinematics(leg, q[3 * k:3 * k + 3]) for k, leg in enumerate(robot.legs)])


def _figures(out, t, tau, tau_cmd, q, feet, feet_des, f, keep):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(7, 6.5), sharex=True)
    sel = t > max(0, t[-1] - 1.5)
    for ax, j, name in zip(axes, (0, 1, 2), ("LF HAA", "LF HFE", "LF KFE")):
        ax.plot(t[sel], tau_cmd[sel, j], "k--", lw=0.8, label="commanded")
        ax.plot(t[sel], tau[sel, j], lw=0.9, label="measured (CAN feedback)")
        ax.set_ylabel(f"{name} [N m]"); ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8); axes[-1].set_xlabel("time [s]")
    axes[0].set_title("trial: commanded vs measured joint torques")
    fig.tight_layout(); fig.savefig(out / "torques.png", dpi=110); plt.close(fig)

    phase = ((t * f) % 1.0)[keep]
    err = np.linalg.norm(feet - feet_des, axis=2)[keep]
    bins = np.linspace(0, 1, 26)
    idx = np.clip(np.digitize(phase, bins) - 1, 0, 24)
    fig, ax = plt.subplots(figsize=(6.5, 3.5))
    for k, name in enumerate(("LF", "RF", "LH", "RH")):
        mean = np.array([err[idx == b, k].mean() if np.any(idx == b) else np.nan for b in range(25)])
        std = np.array([err[idx == b, k].std() if np.any(idx == b) else np.nan for b in range(25)])
        c = 0.5 * (bins[1:] + bins[:-1])
        ax.plot(c, mean * 1e3, label=name)
        ax.fill_between(c, (mean - std) * 1e3, (mean + std) * 1e3, alpha=0.2)
    ax.set(xlabel="gait cycle phase", ylabel="foot tracking error [mm]", title="tracking error over one cycle")
    ax.legend(fontsize=8); ax.grid(alpha=0.3)
    fig.tight_layout(); fig.savefig(out / "tracking_error_cycle.png", dpi=110); plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hyq_cosim.trial", description=__doc__.splitlines()[0])
    ap.add_argument("--rehearse", action="store_true", help="run against the simulated robot")
    ap.add_argument("--bus-config", default=None, help="TOML with four [[bus]] tables (interface, channel, bitrate)")
    ap.add_argument("--params", default=None, help="learned values (default: the scenario's hand-tuned baseline)")
    ap.add_argument("--scenario", default="flat-0.5")
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--dry-run", action="store_true", help="everything but enabling the boards")
    ap.add_argument("--out", default="runs/trial")
    args = ap.parse_args(argv)
    from hyq_cosim.cosim.scenario import load_params, load_scenario
    try:
        if args.rehearse == bool(args.bus_config):
            raise ValueError("give exactly one of --rehearse or --bus-config FILE")
        if not (math.isfinite(args.duration) and args.duration > 0):
            raise ValueError(f"--duration {args.duration} must be > 0 s")
        scen = load_scenario(args.scenario)
        if args.params:
            scen = scen.with_overrides(params=load_params(args.params))
        from hyq_cosim.cosim.controller import hyq_rcf
        hyq_rcf().check_params(scen.params)
        bus_config = None
        if args.bus_config:
            bus_config = tomllib.loads(Path(args.bus_config).read_text())
            buses = bus_config.get("bus", [])
            if len(buses) != 4 or any("interface" not in b or "channel" not in b for b in buses):
                raise ValueError(f"--bus-config {args.bus_config}: needs four [[bus]] tables with interface and channel")
            for leg, b in enumerate(buses):
                P.check_bus_load(P.BusLoadConfig(bitrate=float(b.get("bitrate", 1e6)), imu_rate=250.0 if leg == 0 else 0.0))
    except (ValueError, OSError, tomllib.TOMLDecodeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    summary = run_trial(scen, args.duration, Path(args.out), rehearse=args.rehearse, bus_config=bus_config,
                        dry_run=args.dry_run)
    print(json.dumps({k: v for k, v in summary.items() if k != "faults"}, indent=2, default=float))
    return 0 if summary["status"] == "ok" else 1


if __name__ == "__main__":
    sys.exit(main())

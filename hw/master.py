"""The PC-side bus master: one python-can bus per leg, start-up, cyclic exchange, shutdown, supervision.

Start-up: wait for every board's heartbeat; check device type and identity over SDO (canopen
``RemoteNode`` on the shipped EDS); configure mode, torque limit, joint range and setpoint deadline;
NMT start; control word ENABLE until every status word says HOLD, then ACTIVATE until ACTIVE. Cyclic:
``cycle()`` first takes the feedback that arrived since the last cycle (it never waits for it), checks
it, then sends the setpoints (on controller ticks) and SYNC. Shutdown: HOLD, disable, NMT
pre-operational. Every frame in or out can be logged (BLF).

``idle`` is called whenever the master has sent and would wait: on hardware it sleeps until the next tick
(real time); in a rehearsal it lets the simulated boards process their frames (lock-step).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import can
import numpy as np

from . import protocol as P
from .safety import Limits, Supervisor


class StartupError(RuntimeError):
    """A board did not answer, reported the wrong identity, or did not reach the requested state."""


@dataclass
class Feedback:
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    p_a: np.ndarray
    p_b: np.ndarray
    xv: np.ndarray
    status: np.ndarray
    counter: np.ndarray
    fresh: np.ndarray       # received in the last cycle


class BusMaster:
    def __init__(self, buses: list[can.BusABC], limits: Limits, setpoint_every: int = 4, idle=None,
                 log=None, clock=time.perf_counter, networks=None):
        if len(buses) != 4:
            raise ValueError(f"one bus per leg: need 4 buses, got {len(buses)}")
        self.buses, self.supervisor = buses, Supervisor(limits)
        self.setpoint_every = setpoint_every
        self.idle = idle or (lambda: None)
        self.log = log
        self.clock = clock
        self.networks = networks or []
        self.cycle_count = 0
        self.counter = 0
        z = lambda: np.zeros(12)
        self.fb = Feedback(z(), z(), z(), z(), z(), z(), np.zeros(12, int), np.zeros(12, int), np.zeros(12, bool))
        self.missed = np.zeros(12, int)
        self.last_heartbeat = np.full(12, -np.inf)
        self.nmt_state = np.zeros(12, int)
        self.emcy: list[tuple[int, int, int]] = []
        self.frames_sent = self.frames_received = 0
        self.t = 0.0
        self.period = 1e-3
        self.control_word = 0
        self.cycle_times: list[float] = []
        self._stale = np.zeros(12, int)
        self.imu = np.zeros(4)            # roll, pitch, roll rate, pitch rate
        self.last_imu = -np.inf
        self.require_imu = False

    # ---- frame I/O -------------------------------------------------------------------------------
    def _send(self, leg: int, cid: int, data: bytes) -> None:
        msg = can.Message(arbitration_id=cid, data=data, is_extended_id=False, channel=leg)
        try:
            self.buses[leg].send(msg)
        except can.CanError as exc:
            self.supervisor.trip(self.t, "bus_error", f"leg {leg} bus: {exc}")
            return
        self.frames_sent += 1
        if self.log:
            msg.timestamp = self.t
            self.log(msg)

    def _collect(self) -> None:
        self.fb.fresh[:] = False
        for leg, bus in enumerate(self.buses):
            state = getattr(bus, "state", can.BusState.ACTIVE)
            if state == can.BusState.ERROR:
                self.supervisor.trip(self.t, "bus_error", f"leg {leg} bus is in error state (bus-off)")
            while True:
                msg = bus.recv(timeout=0)
                if msg is None:
                    break
                self.frames_received += 1
                if self.log:
                    msg.channel = leg
                    msg.timestamp = self.t
                    self.log(msg)
                self._decode(leg, msg)

    def _decode(self, leg: int, msg: can.Message) -> None:
        cid, data = msg.arbitration_id, bytes(msg.data)
        if P.COB_FB < cid <= P.COB_FB + 3:
            j = 3 * leg + cid - P.COB_FB - 1
            q, qd, tau, counter, status = P.unpack("FB", data)
            self.fb.q[j], self.fb.qd[j], self.fb.tau[j] = q, qd, tau
            self.fb.counter[j], self.fb.status[j] = int(counter), int(status)
            self.fb.fresh[j] = True
        elif P.COB_FB_HYD < cid <= P.COB_FB_HYD + 3:
            j = 3 * leg + cid - P.COB_FB_HYD - 1
            self.fb.p_a[j], self.fb.p_b[j], self.fb.xv[j], _ = P.unpack("FB_HYD", data)
        elif cid == P.COB_IMU:
            self.imu[:] = P.unpack("IMU", data)
            self.last_imu = self.t
        elif P.COB_HEARTBEAT < cid <= P.COB_HEARTBEAT + 3:
            j = 3 * leg + cid - P.COB_HEARTBEAT - 1
            self.last_heartbeat[j] = self.t
            self.nmt_state[j] = data[0]
        elif P.COB_EMCY < cid <= P.COB_EMCY + 3:
            code = int.from_bytes(data[:2], "little")
            self.emcy.append((leg, cid - P.COB_EMCY, code))
            self.supervisor.trip(self.t, "node_emcy", f"leg {leg} node {cid - P.COB_EMCY}: EMCY 0x{code:04X}")
        elif cid == P.COB_ESTOP:
            self.supervisor.trip(self.t, "estop", f"E-STOP frame on leg {leg} bus")

    def _sync_all(self) -> None:
        for leg in range(4):
            self._send(leg, P.COB_SYNC, b"")
        if self.cycle_count % P.HEARTBEAT_EVERY == 0:
            for leg in range(4):
                self._send(leg, P.COB_HEARTBEAT + P.PC_NODE, bytes([int(P.NMTState.OPERATIONAL)]))
        self.cycle_count += 1
        self.t += self.period
        self.idle()

    def _send_setpoints(self, q_d, qd_d, tau, kp, kd, control: int, mode: int = P.Mode.IMPEDANCE) -> None:
        self.counter = (self.counter + 1) % 256
        for leg in range(4):
            j = slice(3 * leg, 3 * leg + 3)
            self._send(leg, P.COB_SP_VEL, P.pack("SP_VEL", [*qd_d[j], mode, 0]))
            self._send(leg, P.COB_SP_KP, P.pack("SP_KP", [*kp[j]]))
            self._send(leg, P.COB_SP_KD, P.pack("SP_KD", [*kd[j]]))
            self._send(leg, P.COB_SP_TAU, P.pack("SP_TAU", [*tau[j], self.counter, control]))
            self._send(leg, P.COB_SP_POS, P.pack("SP_POS", [*q_d[j], self.counter, control]))

    def nmt(self, command: P.NMT) -> None:
        for leg in range(4):
            self._send(leg, P.COB_NMT, P.nmt_payload(command, 0))

    def estop(self) -> None:
        for leg in range(4):
            self._send(leg, P.COB_ESTOP, bytes([P.ESTOP_MAGIC, P.PC_NODE]))
        self.supervisor.trip(self.t, "estop", "E-STOP requested by the PC")

    # ---- start-up and shutdown ------------------------------------------------------------------------
    def wait_heartbeats(self, timeout_cycles: int = 100) -> None:
        for _ in range(timeout_cycles):
            self._sync_all()
            self._collect()
            if np.all(np.isfinite(self.last_heartbeat)):
                return
        missing = [f"leg {j // 3} node {j % 3 + 1}" for j in np.flatnonzero(~np.isfinite(self.last_heartbeat))]
        raise StartupError(f"no heartbeat from {', '.join(missing)} within {timeout_cycles} ms")

    def check_and_configure(self, mode: P.Mode, torque_limit: float, deadline_cycles: int = 12) -> None:
        import canopen
        L = self.supervisor.limits
        for leg, net in enumerate(self.networks):
            for n in (1, 2, 3):
                node = net.add_node(canopen.RemoteNode(n, str(P.EDS_PATH))) if n not in net else net[n]
                try:
                    device, product, index = node.sdo[0x1000].raw, node.sdo[0x1018][2].raw, node.sdo[0x2000][5].raw
                except Exception as exc:
                    raise StartupError(f"leg {leg} node {n}: SDO read failed ({exc})") from None
                if device & 0xFFFF != 0x0198 or product != 0x408 or index != n:
                    raise StartupError(f"leg {leg} node {n}: device type 0x{device:X}, product 0x{product:X}, "
                                       f"joint index {index}; expected a CiA 408-style HyQ board 0x408 for joint {n}")
                j = 3 * leg + n - 1
                node.sdo[0x6060].raw = int(mode)
                node.sdo[0x2000][1].raw = int(round(torque_limit * 100))
                node.sdo[0x2000][2].raw = deadline_cycles
                node.sdo[0x2000][3].raw = int(round(L.lower[j] * 1e4))
                node.sdo[0x2000][4].raw = int(round(L.upper[j] * 1e4))

    def enable(self, kp, kd, activate: bool = True, timeout_cycles: int = 50) -> None:
        """NMT start, then the enable sequence, confirmed by the status words; holds the current pose."""
        self.nmt(P.NMT.START)
        self._sync_all()
        self._collect()
        steps = [(P.Control.ENABLE, P.State.HOLD)] + ([(P.Control.ACTIVATE, P.State.ACTIVE)] if activate else [])
        for word, wanted in steps:
            for _ in range(timeout_cycles):
                hold = self.supervisor.hold_setpoints(self.fb.q, kp, kd)
                self._send_setpoints(*hold, control=int(word))
                self._sync_all()
                self._collect()
                if np.all(self.fb.status & 0x03 == wanted) and np.all(self.fb.fresh):
                    break
            else:
                bad = np.flatnonzero(self.fb.status & 0x03 != wanted)
                raise StartupError(f"joints {bad.tolist()} did not reach {wanted.name} (status "
                                   f"{self.fb.status[bad].tolist()})")
        self.control_word = int(steps[-1][0])
        self.supervisor.reset()

    def shutdown(self) -> None:
        hold = self.supervisor.hold_setpoints(self.fb.q, np.full(12, 300.0), np.full(12, 10.0))
        for word in (P.Control.HOLD, P.Control.HOLD, 0):
            self._send_setpoints(*hold, control=int(word))
            self._sync_all()
            self._collect()
        self.nmt(P.NMT.PRE_OPERATIONAL)
        self._sync_all()
        self._collect()

    # ---- the cycle ------------------------------------------------------------------------------------
    def cycle(self, setpoints=None) -> Feedback:
        """One cycle: take and check the feedback of the previous cycle, then send the (checked) setpoints
        when given (a controller tick) and SYNC. Returns the feedback used."""
        t0 = self.clock()
        self._collect()
        sup = self.supervisor
        fb = self.fb
        self.missed = np.where(fb.fresh, 0, self.missed + 1)
        if np.any(self.missed >= sup.limits.missed_feedback):
            sup.trip(self.t, "missing_feedback", f"no feedback from joints {np.flatnonzero(self.missed >= sup.limits.missed_feedback).tolist()}"
                                                 f" for {sup.limits.missed_feedback} cycles")
        if self.require_imu and self.t - self.last_imu > sup.limits.imu_timeout:
            sup.trip(self.t, "imu_lost", f"no IMU frame for {1e3 * (self.t - self.last_imu):.0f} ms")
        lost = self.t - self.last_heartbeat > sup.limits.heartbeat_timeout
        if np.any(lost):
            sup.trip(self.t, "heartbeat_lost", f"no heartbeat from joints {np.flatnonzero(lost).tolist()}")
        if self.cycle_count > self.setpoint_every + 2:
            lag = (self.counter - fb.counter) % 256
            stale = lag > 1
            self._stale = np.where(stale & fb.fresh, self._stale + 1, 0)
            if np.any(self._stale >= sup.limits.missed_feedback):
                sup.trip(self.t, "stale_feedback", f"counter echo of joints {np.flatnonzero(self._stale >= sup.limits.missed_feedback).tolist()} "
                                                   "stopped following the setpoints")
        sup.check_feedback(self.t, fb.q, fb.qd, fb.p_a, fb.p_b)
        if np.any(fb.status & 0x03 == P.State.HOLD) and self.control_word == P.Control.ACTIVATE and np.all(fb.fresh):
            held = np.flatnonzero(fb.status & 0x03 == P.State.HOLD)
            sup.trip(self.t, "board_hold", f"joints {held.tolist()} went to HOLD (status flags "
                                           f"{[int(s) for s in fb.status[held]]})")
        if setpoints is not None:
            q_d, qd_d, tau, kp, kd = (np.asarray(a, float) for a in setpoints)
            if not sup.latched:
                sup.check_setpoints(self.t, q_d, qd_d, tau, kp, kd)
            if sup.latched:
                self._send_setpoints(*sup.hold_setpoints(fb.q, kp, kd), control=int(P.Control.HOLD))
            else:
                self._send_setpoints(q_d, qd_d, tau, kp, kd, control=self.control_word)
        self.cycle_times.append(self.clock() - t0)
        self._sync_all()
        return fb

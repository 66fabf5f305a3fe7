"""Simulated joint boards behind python-can buses: the board side of the protocol, as a specification.

What a board does (the firmware must do the same; ``hyq_joint_board.eds`` lists the objects):

- **Clock**: the board runs its joint loop every 1 ms of its *own* clock (:meth:`SimulatedRobot.tick`).
  Every watchdog counts milliseconds of that clock and runs whether or not SYNC arrives: the setpoint
  deadline (0x2000:2), the PC heartbeat consumer (0x1016:1, armed by the first PC heartbeat) and SYNC
  loss (0x2000:6). An expired watchdog puts an ACTIVE board in HOLD, latches a status flag and sends one
  EMCY (0x8250, 0x8130, 0x8100).
- **NMT** (CiA 301): boot-up message (heartbeat with state 0) on power-up and after reset node / reset
  communication, then PRE-OPERATIONAL; a DISABLED board's reset node restores every object to its
  default, reset communication the objects 0x1000-0x1FFF; SDO is not answered in STOPPED. Whatever an
  NMT command (from anyone) does to an enabled board ends in a latched HOLD (STATUS_NMT_FORCED, EMCY
  0xFF01, ACTIVATE refused until FAULT_RESET): leaving OPERATIONAL while ACTIVE, and a reset node or
  reset communication while HOLD, ACTIVE or FAULT, which restarts the communication only and keeps
  the device state and its configuration. Heartbeat producer every 0x1017 ms of the board clock (0 = off).
- **Configuration** (SDO writes to the objects of :class:`BoardConfig`) only while DISABLED; aborted
  with 0x08000022 otherwise.
- **Device control** (CiA 408 style): DISABLED -ENABLE-> HOLD -ACTIVATE-> ACTIVE; the HOLD bit -> HOLD;
  control word 0 -> DISABLED; FAULT_RESET clears the latched flags and the error register (EMCY 0x0000)
  and takes FAULT to DISABLED. ENABLE is refused (EMCY 0x6320) until the torque limit, the joint range
  and the hold gains are configured over SDO; ACTIVATE is refused while a flag is latched.
- **Setpoints**: only in OPERATIONAL, from the board's slot of the leg frames; a frame of the wrong length
  is dropped with EMCY 0x8210; a mode byte that disagrees with 0x2001 holds the board (EMCY 0x8200).
  Each 1 ms tick applies q_d extrapolated with qd_d (0x2000:7, at most one deadline ahead), clamped to
  the configured joint range, tau_ff clamped to the torque limit (status bit LIMIT while clamping); in
  torque mode (0x2001 = 2) only tau_ff. HOLD holds the position measured when it was entered with the
  hold gains (0x2002) or stiffer.
- **E-STOP**: any frame on COB-ID 0x001 holds an active board and latches STATUS_FAULT (EMCY 0x1000 once).
- **Feedback**: FB on every SYNC (sampled at the last tick), FB_HYD 3 ms after every 5th SYNC; the IMU
  bridge (leg 0's bus) answers every SYNC.

The physics behind the boards is a plant stepped once per 1 ms tick: :class:`JointLoadPlant` (the
actuator FMUs against simple joint inertias) or, for rehearsals, the co-simulated robot. In a rehearsal
the boards' clock is simulated time, advanced by the master (:meth:`SimulatedRobot.run_until`), so tests
do not depend on this machine's timing; :func:`serve_realtime` runs them on the wall clock.
"""
from __future__ import annotations

import logging
import time

import can
import canopen
import numpy as np

from . import protocol as P

log = logging.getLogger(__name__)

# kept for callers of the previous module
EMCY_RPDO_TIMEOUT, EMCY_HEARTBEAT, EMCY_ESTOP = P.EMCY_RPDO_TIMEOUT, P.EMCY_HEARTBEAT, P.EMCY_GENERIC
_LATCHING = P.STATUS_FAULT | P.STATUS_RPDO_TIMEOUT | P.STATUS_MASTER_LOST | P.STATUS_SYNC_LOST | P.STATUS_NMT_FORCED
_SETPOINT_FRAMES = {P.COB_SP_POS: ("SP_POS", 0), P.COB_SP_VEL: ("SP_VEL", 1), P.COB_SP_TAU: ("SP_TAU", 2),
                    P.COB_SP_KP: ("SP_KP", 3), P.COB_SP_KD: ("SP_KD", 4)}


class JointLoadPlant:
    """12 joints: the actuator set's chains driving inertias (0.05 kg m^2, 1 N m s/rad), 1 ms steps.
    Its "trunk" is level and at rest (the IMU bridge reports zeros)."""

    def __init__(self, actuator_set, q0: np.ndarray, inertia: float = 0.05, damping: float = 1.0):
        self.acts, self.q, self.qd = actuator_set, np.array(q0, float), np.zeros(len(q0))
        self.inertia, self.damping = inertia, damping

    def step(self, q_d, qd_d, tau_ff, kp, kd):
        self.acts.set_setpoints(q_d, qd_d, tau_ff, kp, kd)
        tau = self.acts.step(self.q, self.qd).copy()
        self.qd += self.acts.step_size * (tau - self.damping * self.qd) / self.inertia
        self.q += self.acts.step_size * self.qd
        s = self.acts.signals
        return self.q, self.qd, tau, s["p_A"], s["p_B"], s["xv"]

    def imu(self):
        return 0.0, 0.0, 0.0, 0.0


class IdealJointPlant:
    """Joints as inertias driven by exactly the boards' impedance law (no actuator dynamics), 1 ms steps;
    numpy only, so it runs wherever ``hw`` does (e.g. the boards' process of ``hw.bench``)."""

    def __init__(self, q0, inertia: float = 0.05, damping: float = 1.0, dt: float = 1e-3):
        self.q, self.qd = np.array(q0, float), np.zeros(len(q0))
        self.inertia, self.damping, self.dt = inertia, damping, dt
        self._zero = np.zeros(len(q0))

    def step(self, q_d, qd_d, tau_ff, kp, kd):
        tau = tau_ff + kp * (q_d - self.q) + kd * (qd_d - self.qd)
        self.qd += self.dt * (tau - self.damping * self.qd) / self.inertia
        self.q += self.dt * self.qd
        return self.q, self.qd, tau, self._zero, self._zero, self._zero

    def imu(self):
        return 0.0, 0.0, 0.0, 0.0


class BoardConfig:
    """A board's configuration, read from its object dictionary (defaults from the EDS, then SDO writes)."""

    # (index, subindex) -> (attribute, scale from the raw value)
    OBJECTS = {(0x1017, 0): ("heartbeat_ms", 1), (0x1016, 1): ("consumer", 1), (0x6042, 0): ("device_mode", 1),
               (0x2000, 1): ("torque_limit", 0.01), (0x2000, 2): ("deadline_ms", 1),
               (0x2000, 3): ("lower", 1e-4), (0x2000, 4): ("upper", 1e-4), (0x2000, 6): ("sync_timeout_ms", 1),
               (0x2000, 7): ("extrapolate", 1), (0x2001, 0): ("mode", 1),
               (0x2002, 1): ("hold_kp", 0.1), (0x2002, 2): ("hold_kd", 0.01)}
    # value checks of an SDO write: a write outside is aborted (0x06090030 value range exceeded)
    RANGES = {"deadline_ms": (1, 1000), "sync_timeout_ms": (1, 1000), "device_mode": (1, 1), "mode": (1, 2),
              "extrapolate": (0, 1)}

    def __init__(self, od):
        self.od = od
        self.restore(communication_only=False)

    def restore(self, communication_only: bool) -> None:
        for (index, sub), (attr, scale) in self.OBJECTS.items():
            if communication_only and not 0x1000 <= index < 0x2000:
                continue
            obj = self.od[index]
            if not isinstance(obj, canopen.objectdictionary.ODVariable):
                obj = obj[sub]
            setattr(self, attr, obj.default * scale)

    def set_raw(self, index: int, sub: int, raw: int) -> None:
        attr, scale = self.OBJECTS[(index, sub)]
        lo_hi = self.RANGES.get(attr)
        if lo_hi and not lo_hi[0] <= raw <= lo_hi[1]:
            raise canopen.sdo.SdoAbortedError(0x06090030)
        setattr(self, attr, raw * scale)

    @property
    def consumer_ms(self) -> int:
        """The PC heartbeat consumer time (0 = off); 0x1016:1 is node << 16 | time."""
        node, ms = (int(self.consumer) >> 16) & 0x7F, int(self.consumer) & 0xFFFF
        return ms if node == P.PC_NODE else 0

    @property
    def configured(self) -> bool:
        return self.torque_limit > 0 and self.lower < self.upper and self.hold_kp > 0 and self.hold_kd > 0


class Board:
    """One joint board's state machine and watchdogs. Times are integer milliseconds of its clock."""

    def __init__(self, leg: int, node: int, od):
        self.leg, self.node, self.joint = leg, node, 3 * leg + node - 1
        self.cfg = BoardConfig(od)
        self.power_on(0)

    def power_on(self, now: int) -> None:
        self.nmt = P.NMTState.BOOT
        self.state = P.State.DISABLED
        self.flags = 0                    # latched status flags
        self.limit_active = False
        self.error_register = 0
        self.counter_echo = 0
        self.setpoint = np.zeros(5)       # q_d, qd_d, tau_ff, kp, kd as received
        self.t_setpoint = now
        self.t_sync = now
        self.t_master_heartbeat = None    # the consumer is armed by the first PC heartbeat
        self.next_heartbeat = now
        self.hold_q = None
        self.t_hold = None                # board time of the last entry into HOLD [ms]
        self.enable_refused = False
        self.length_error = False
        self.syncs = 0

    @property
    def status(self) -> int:
        return int(self.state) | self.flags | (P.STATUS_LIMIT if self.limit_active else 0)


class SimulatedRobot:
    """The boards of a robot (3 per leg, one python-can bus per leg) and the plant behind them.

    ``disabled_gains`` (kp, kd): the plant model of a DISABLED or FAULT joint, whose valve is at null and
    traps the oil (the joint holds its position about that stiffly); None: limp.
    """

    def __init__(self, channels: list[str], plant, interface: str = "virtual", eds=P.EDS_PATH, sdo: bool = True,
                 disabled_gains: tuple[float, float] | None = None, buses=None):
        self.plant = plant
        self.od = canopen.import_od(str(eds))
        self.buses = buses if buses is not None else \
            [can.Bus(interface=interface, channel=ch, receive_own_messages=False) for ch in channels]
        self.boards = [[Board(leg, n, self.od) for n in P.BOARD_NODES] for leg in range(len(self.buses))]
        self.n = 3 * len(self.buses)
        self.disabled_gains = disabled_gains
        self.now = 0                                    # board clock [ms]
        q0 = np.array(plant.q, float)
        self.feedback = (q0, np.zeros(self.n), np.zeros(self.n), np.zeros(self.n), np.zeros(self.n), np.zeros(self.n))
        self._hold_q = q0.copy()
        self.networks = []
        self.sdo_released = False
        if sdo:
            for leg, ch in enumerate(channels):
                net = P.canopen_network(interface=interface, channel=ch)
                for b in self.boards[leg]:
                    net.add_node(_SdoNode(b, self.od))
                self.networks.append(net)
        self.pending: list[tuple[int, int, can.Message]] = []     # (due ms, leg, frame): time-triggered sends
        # fault injection (tests): boards that no longer answer, freeze their counter echo, stop heartbeating
        self.silent: set[tuple[int, int]] = set()
        self.stale: set[tuple[int, int]] = set()
        self.mute_heartbeat: set[tuple[int, int]] = set()
        self.imu_silent = False
        self.corrupt: dict[tuple[int, int], float] = {}
        self.clock_stopped = False
        for legs in self.boards:
            for b in legs:
                self._boot(b)

    def local_node(self, leg: int, node: int):
        return self.networks[leg][node]

    def all_boards(self):
        return [b for legs in self.boards for b in legs]

    # ---- time ----------------------------------------------------------------------------------
    def run_until(self, t: float) -> None:
        """Lock-step: handle the frames that arrived, then run 1 ms ticks until the board clock reaches
        ``t`` [s] (handling frames between ticks)."""
        self.process()
        target = int(round(t * 1e3))
        while self.now < target:
            self.tick()
            self.process()

    def tick(self) -> None:
        """One millisecond of the boards' clock: watchdogs, the joint loop (one plant step), timed frames."""
        self.now += 1
        now = self.now
        q_now = self.feedback[0]
        for b in self.all_boards():
            self._watchdogs(b, now, q_now[b.joint])
        sp = self._applied_setpoints(now)
        self.feedback = tuple(np.array(a, float) for a in self.plant.step(*sp))
        for b in self.all_boards():
            c = b.cfg
            if c.heartbeat_ms > 0 and now >= b.next_heartbeat and b.nmt != P.NMTState.BOOT:
                b.next_heartbeat = now + int(c.heartbeat_ms)
                if (b.leg, b.node) not in self.mute_heartbeat:
                    self._send_board(b, P.COB_HEARTBEAT + b.node, bytes([int(b.nmt)]))
        due = [p for p in self.pending if p[0] <= now]
        if due:
            self.pending = [p for p in self.pending if p[0] > now]
            for _, leg, msg in due:
                self._send(leg, msg)

    def _watchdogs(self, b: Board, now: int, q_now: float) -> None:
        c = b.cfg
        if c.consumer_ms and b.t_master_heartbeat is not None and now - b.t_master_heartbeat > c.consumer_ms:
            if not b.flags & P.STATUS_MASTER_LOST:
                self._fault(b, P.STATUS_MASTER_LOST, P.EMCY_HEARTBEAT, 3, q_now, P.ERR_COMMUNICATION)
        if b.state == P.State.ACTIVE:
            if now - b.t_setpoint > c.deadline_ms:
                self._fault(b, P.STATUS_RPDO_TIMEOUT, P.EMCY_RPDO_TIMEOUT, 2, q_now, P.ERR_COMMUNICATION)
            elif now - b.t_sync > c.sync_timeout_ms:
                self._fault(b, P.STATUS_SYNC_LOST, P.EMCY_COMMUNICATION, 4, q_now, P.ERR_COMMUNICATION)

    def _fault(self, b: Board, flag: int, code: int, cause: int, q_now: float, register_bit: int) -> None:
        """Latch a flag, hold an active board, set the error register, send one EMCY."""
        new = not b.flags & flag
        b.flags |= flag
        b.error_register |= register_bit | P.ERR_GENERIC
        if b.state == P.State.ACTIVE:
            self._enter_hold(b, q_now)
        if new:
            self._emcy(b, code, cause)

    def _applied_setpoints(self, now: int) -> np.ndarray:
        sp = np.zeros((5, self.n))
        for b in self.all_boards():
            j, c = b.joint, b.cfg
            b.limit_active = False
            if b.state == P.State.ACTIVE:
                q_d, qd_d, tau, kp, kd = b.setpoint
                if c.extrapolate:
                    q_d += qd_d * 1e-3 * min(now - b.t_setpoint, c.deadline_ms)
                q_c = min(max(q_d, c.lower), c.upper)
                tau_c = min(max(tau, -c.torque_limit), c.torque_limit)
                b.limit_active = q_c != q_d or tau_c != tau
                if c.mode == P.Mode.TORQUE:
                    sp[:, j] = (q_c, 0.0, tau_c, 0.0, 0.0)
                else:
                    sp[:, j] = (q_c, qd_d, tau_c, kp, kd)
            elif b.state == P.State.HOLD:
                sp[:, j] = (b.hold_q, 0.0, 0.0, max(b.setpoint[3], c.hold_kp), max(b.setpoint[4], c.hold_kd))
            elif self.disabled_gains is not None:
                sp[:, j] = (self._hold_q[j], 0.0, 0.0, *self.disabled_gains)
            else:
                sp[:, j] = (self.feedback[0][j], 0.0, 0.0, 0.0, 0.0)
        return sp

    def _enter_hold(self, b: Board, q_now: float) -> None:
        if b.state != P.State.HOLD:
            b.hold_q = float(np.clip(q_now, b.cfg.lower, b.cfg.upper)) if b.cfg.configured else float(q_now)
            b.t_hold = self.now
        b.state = P.State.HOLD

    def _disable(self, b: Board) -> None:
        b.state = P.State.DISABLED
        self._hold_q[b.joint] = self.feedback[0][b.joint]

    # ---- frames --------------------------------------------------------------------------------
    def process(self) -> None:
        """Handle every frame that has arrived, at the current board time."""
        for leg, bus in enumerate(self.buses):
            while True:
                msg = bus.recv(timeout=0)
                if msg is None:
                    break
                self._handle(leg, msg)

    def _handle(self, leg: int, msg: can.Message) -> None:
        cid, data = msg.arbitration_id, bytes(msg.data)
        boards = self.boards[leg]
        q_now = self.feedback[0]
        now = self.now
        if cid == P.COB_ESTOP:                    # any frame on the E-STOP ID, on any bus, holds every board
            for b in self.all_boards():
                if not b.flags & P.STATUS_FAULT:
                    self._fault(b, P.STATUS_FAULT, P.EMCY_GENERIC, 1, q_now[b.joint], P.ERR_GENERIC)
                elif b.state == P.State.ACTIVE:
                    self._enter_hold(b, q_now[b.joint])
        elif cid == P.COB_NMT and len(data) == 2:
            for b in boards:
                if data[1] in (0, b.node):
                    self._nmt(b, data[0], q_now[b.joint])
        elif cid == P.COB_HEARTBEAT + P.PC_NODE:
            for b in boards:
                b.t_master_heartbeat = now
        elif cid == P.COB_SYNC:
            self._on_sync(leg)
        elif cid in _SETPOINT_FRAMES:
            name, slot = _SETPOINT_FRAMES[cid]
            for b in boards:
                if b.nmt != P.NMTState.OPERATIONAL:
                    continue
                if len(data) != P._STRUCTS[name].size:
                    if not b.length_error:
                        b.length_error = True
                        b.error_register |= P.ERR_COMMUNICATION | P.ERR_GENERIC
                        self._emcy(b, P.EMCY_LENGTH, 6)
                    continue
                b.length_error = False
                values = P.unpack(name, data)
                k = b.node - 1
                b.setpoint[slot] = values[k]
                if name == "SP_VEL" and int(values[3]) != int(b.cfg.mode) and b.state == P.State.ACTIVE:
                    self._fault(b, P.STATUS_FAULT, P.EMCY_PROTOCOL, 5, q_now[b.joint], P.ERR_COMMUNICATION)
                if name in ("SP_POS", "SP_TAU"):
                    if (b.leg, b.node) not in self.stale:
                        b.counter_echo = int(values[3])
                    b.t_setpoint = now
                    self._control(b, int(values[4]), q_now[b.joint])

    def _nmt(self, b: Board, cmd: int, q_now: float) -> None:
        """NMT from anyone on the bus (CAN does not say who sent it). What it may force on an enabled
        board is a latched HOLD: the servo keeps the joint where it is, under pressure, with the hold gains,
        and STATUS_NMT_FORCED blocks ACTIVATE until FAULT_RESET."""
        enabled = b.state != P.State.DISABLED
        if cmd == P.NMT.START:
            b.nmt = P.NMTState.OPERATIONAL
        elif cmd in (P.NMT.STOP, P.NMT.PRE_OPERATIONAL):
            if b.state == P.State.ACTIVE:               # leaving OPERATIONAL: an active board holds, latched
                self._fault(b, P.STATUS_NMT_FORCED, P.EMCY_NMT_FORCED, 8, q_now, P.ERR_COMMUNICATION)
            b.nmt = P.NMTState.STOPPED if cmd == P.NMT.STOP else P.NMTState.PRE_OPERATIONAL
        elif cmd in (P.NMT.RESET, P.NMT.RESET_COMMUNICATION) and enabled:
            # A reset of a board that holds or drives its joint: the communication restarts, the device
            # does not. Erasing the joint range and the hold gains (reset node) would leave the joint
            # DISABLED -- valve at null, the load on the trapped oil -- with no way to hold it again.
            self._restart_communication(b)
            self._fault(b, P.STATUS_NMT_FORCED, P.EMCY_NMT_FORCED, 9, q_now, P.ERR_COMMUNICATION)
        elif cmd == P.NMT.RESET:                        # a DISABLED board's application restarts: defaults
            node = self._sdo_node(b)
            if node is not None:
                node.reset_data()
            b.cfg.restore(communication_only=False)
            self._disable(b)
            b.power_on(self.now)
            self._boot(b)
        elif cmd == P.NMT.RESET_COMMUNICATION:          # communication objects only (a DISABLED board)
            self._restart_communication(b)

    def _restart_communication(self, b: Board) -> None:
        """Reset communication: the communication objects to their defaults, a new boot-up; the device
        state and the joint's configuration stay."""
        node = self._sdo_node(b)
        if node is not None:
            node.reset_data(communication_only=True)
        b.cfg.restore(communication_only=True)
        b.t_master_heartbeat = None
        self._boot(b)

    def _boot(self, b: Board) -> None:
        """Boot-up message, then PRE-OPERATIONAL; the heartbeat producer starts one period later."""
        b.nmt = P.NMTState.BOOT
        self._send_board(b, P.COB_HEARTBEAT + b.node, bytes([int(P.NMTState.BOOT)]))
        b.nmt = P.NMTState.PRE_OPERATIONAL
        b.next_heartbeat = self.now + int(b.cfg.heartbeat_ms)

    def _sdo_node(self, b: Board):
        if not self.networks:
            return None
        return self.networks[b.leg][b.node]

    def _control(self, b: Board, word: int, q_now: float) -> None:
        if b.state == P.State.FAULT:
            if word & P.Control.FAULT_RESET:
                self._error_reset(b)
                self._disable(b)
            return
        if word & P.Control.FAULT_RESET and (b.flags or b.error_register):
            self._error_reset(b)
        if word & P.Control.HOLD:
            if b.state != P.State.DISABLED or self._may_enable(b):
                self._enter_hold(b, q_now)
        elif word == 0:
            if b.state != P.State.DISABLED:
                self._disable(b)
        elif b.state == P.State.DISABLED and word & P.Control.ENABLE:
            if self._may_enable(b):
                self._enter_hold(b, q_now)
        elif b.state == P.State.HOLD and word & P.Control.ACTIVATE and not b.flags:
            b.state = P.State.ACTIVE
            b.t_setpoint = b.t_sync = self.now

    def _may_enable(self, b: Board) -> bool:
        if b.cfg.configured:
            b.enable_refused = False
            return True
        if not b.enable_refused:
            b.enable_refused = True
            self._emcy(b, P.EMCY_PARAMETER, 7)
        return False

    def _error_reset(self, b: Board) -> None:
        b.flags, b.error_register = 0, 0
        self._emcy(b, P.EMCY_NO_ERROR, 0)

    def _on_sync(self, leg: int) -> None:
        q, qd, tau, pa, pb, xv = self.feedback
        for b in self.boards[leg]:
            b.t_sync = self.now
            b.syncs += 1
            key = (b.leg, b.node)
            if b.nmt != P.NMTState.OPERATIONAL or key in self.silent:
                continue
            j = b.joint
            self._send_board(b, P.frame_id("FB", b.node),
                             P.pack("FB", [q[j] + self.corrupt.get(key, 0.0), qd[j], tau[j], b.counter_echo, b.status]))
            if b.syncs % P.HYDRAULIC_EVERY == 0:
                data = P.pack("FB_HYD", [np.nan_to_num(pa[j]), np.nan_to_num(pb[j]), np.nan_to_num(xv[j]), b.error_register])
                self.pending.append((self.now + P.HYDRAULIC_DELAY_MS, leg,
                                     can.Message(arbitration_id=P.frame_id("FB_HYD", b.node), data=data, is_extended_id=False)))
        if leg == 0 and not self.imu_silent:                       # the IMU bridge answers SYNC too
            self._send(0, can.Message(arbitration_id=P.COB_IMU, data=P.pack("IMU", self.plant.imu()), is_extended_id=False))

    def _emcy(self, b: Board, code: int, cause: int) -> None:
        self._send_board(b, P.COB_EMCY + b.node, P.emcy_payload(code, b.error_register, cause))

    def _send_board(self, b: Board, cid: int, data: bytes) -> None:
        if (b.leg, b.node) in self.silent:
            return
        self._send(b.leg, can.Message(arbitration_id=cid, data=data, is_extended_id=False))

    def _send(self, leg: int, msg: can.Message) -> None:
        try:
            self.buses[leg].send(msg)
        except can.CanError as exc:              # a board cannot do more than count it
            log.warning("leg %d: board frame 0x%03X not sent: %s", leg, msg.arbitration_id, exc)

    def configure(self, lower, upper, torque, hold_kp, hold_kd) -> None:
        """Set every board's joint range, torque limit and hold gains directly (as if stored in the
        boards' non-volatile memory), for runs without the SDO start-up."""
        for b in self.all_boards():
            j = b.joint
            for (index, sub), raw in {(0x2000, 3): round(lower[j] * 1e4), (0x2000, 4): round(upper[j] * 1e4),
                                      (0x2000, 1): round(torque[j] * 100), (0x2002, 1): round(hold_kp[j] * 10),
                                      (0x2002, 2): round(hold_kd[j] * 100)}.items():
                b.cfg.set_raw(index, sub, int(raw))

    def serve_realtime(self, duration: float, stop=None) -> dict:
        """Run the boards on the wall clock: a 1 ms tick whenever the clock passes it (late ticks are run,
        and counted, in a row), frames handled as they come. Ends after ``duration`` s or when ``stop``
        (a threading/multiprocessing Event) is set. Returns tick statistics."""
        t0 = time.monotonic()
        late_ticks = ticks = 0
        next_tick = t0 + 1e-3
        while time.monotonic() - t0 < duration and not (stop is not None and stop.is_set()):
            try:
                self.process()
            except can.CanError:                 # the bus went down (the other end closed)
                break
            now = time.monotonic()
            if now >= next_tick:
                self.tick()
                ticks += 1
                if now - next_tick > 1e-3:
                    late_ticks += 1
                next_tick += 1e-3
            else:
                time.sleep(min(next_tick - now, 2e-4))
        return {"ticks": ticks, "late_ticks": late_ticks}

    def close(self) -> None:
        P.close_all([] if self.sdo_released else self.networks, self.buses)

    def release_sdo(self) -> None:
        """Disconnect the boards' SDO servers from the buses once the master has configured them (see
        :meth:`hw.master.BusMaster.release_sdo`). Their object dictionaries stay (an NMT reset still
        restores them); an SDO request after this gets no answer."""
        if not self.sdo_released:
            P.close_all(self.networks)
            self.sdo_released = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


class _SdoNode(canopen.LocalNode):
    """The board's SDO server: a canopen LocalNode that answers only SDO (the board handles NMT and
    heartbeats itself), not in STOPPED, and whose writes take effect at once."""

    def __init__(self, board: Board, od):
        super().__init__(board.node, od)
        self.board = board
        self._write_callbacks.clear()            # canopen's NMT slave would start a heartbeat of its own
        self.add_write_callback(self._on_write)
        self.add_read_callback(self._on_read)

    def associate_network(self, network):
        self.network = network
        self.sdo.network = network
        network.subscribe(self.sdo.rx_cobid, self._on_sdo)

    def remove_network(self):
        self.network.unsubscribe(self.sdo.rx_cobid, self._on_sdo)

    def reset_data(self, communication_only: bool = False) -> None:
        """Forget written values (CiA 301 reset node; reset communication: 0x1000-0x1FFF only)."""
        for index in list(self.data_store):
            if not communication_only or 0x1000 <= index < 0x2000:
                del self.data_store[index]

    def _on_sdo(self, can_id, data, timestamp):
        if self.board.nmt in (P.NMTState.STOPPED, P.NMTState.BOOT):
            return                                # CiA 301: no SDO in STOPPED
        self.sdo.on_request(can_id, data, timestamp)

    def _on_read(self, index, subindex, od):
        if index == 0x1001:
            return self.board.error_register
        if index == 0x2000 and subindex == 5:
            return self.board.node
        return None

    def _on_write(self, index, subindex, od, data):
        if (index, subindex) in BoardConfig.OBJECTS:
            if self.board.state != P.State.DISABLED:
                # the configuration of a board that holds or drives its joint is not changed under it
                # (by anyone: CAN does not say who asks): 0x08000022, not in the present device state
                raise canopen.sdo.SdoAbortedError(0x08000022)
            self.board.cfg.set_raw(index, subindex, od.decode_raw(data))

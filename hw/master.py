"""The PC-side bus master: one python-can bus per leg, start-up, the cyclic loop, a fail-safe exit.

Use it as a context manager and run the cyclic phase with :meth:`BusMaster.run`::

    with BusMaster(buses, limits, layout, clock=WallClock(), networks=networks) as master:
        master.wait_heartbeats()
        master.check_and_configure(Mode.IMPEDANCE)
        master.enable()
        report = master.run(controller, cycles=2500)     # controller(k, feedback) -> setpoints or None

**Fail-safe by construction.** Every way out of :meth:`run` -- the end, a supervisor trip (any fault
below, a bus error, a missed deadline beyond the bound), an exception or KeyboardInterrupt in the
controller, SIGTERM turned into :class:`hw.realtime.Terminated` by the command -- sends HOLD to every
board on every bus at once (not at the next tick; one SP_POS frame per bus, :meth:`hold_at_once`), then
the documented shutdown (:meth:`shutdown`), one SYNC and one HOLD train per cycle.
Leaving the ``with`` block does the same if the boards may still be active, then closes the buses.
Start-up honours E-STOP and EMCY in every state: they end :meth:`enable` with HOLD and a
:class:`StartupError`; nothing discards them.

**The cycle** (period ``protocol.CYCLE_PERIOD``, 4 ms): wait for the tick; SYNC (and every 20 ms the PC
heartbeat) on every bus; wait the feedback window (1 ms) while the boards answer; take and check every
frame that arrived; call the controller; check and send the setpoints (window 1), unless past their
deadline (then the boards extrapolate and the miss is counted). A frame that does not belong -- an
unknown or foreign COB-ID, a wrong length, any frame on the E-STOP ID, two answers from one node in a
cycle -- trips with a named cause, as do status words other than ACTIVE, a heartbeat state other than
OPERATIONAL, silent or stale boards, implausible feedback or IMU values.

Frames are logged (``log`` callback, e.g. a BLF writer) with wall-clock timestamps; :class:`CycleStats`
holds the nominal time of every cycle beside its wall-clock time and lateness.
"""
from __future__ import annotations

import contextlib
import gc
import logging
import time
from dataclasses import dataclass

import can
import numpy as np

from . import protocol as P
from .realtime import CycleStats, LockStepClock, RealTimeConfig, Terminated, WallClock, realtime_section, signals_at_safe_points
from .safety import Layout, Limits, Supervisor

log = logging.getLogger(__name__)


class StartupError(RuntimeError):
    """A board did not answer, reported the wrong identity, did not reach the requested state, or a
    fault (E-STOP, EMCY, ...) arrived during start-up."""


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
    fresh: np.ndarray       # received in this cycle


@dataclass
class RunReport:
    reason: str             # "completed" or "fault: <cause>" (an exception propagates instead)
    cycles: int
    stats: dict
    faults: list


class EndRun(Exception):
    """Raised by the controller to end the run where it is, as its last cycle would: HOLD and the shutdown,
    and no fault recorded (an on-robot learning's budget, say). Every other exception is a fault."""


class BusMaster:
    """The bus master. ``limits`` and ``layout`` are the robot's numbers and names (from the caller);
    ``clock`` a :class:`WallClock` (hardware) or :class:`LockStepClock` (simulated boards);
    ``networks`` canopen networks on the same buses (for SDO at start-up). The master owns the buses
    and networks it is given: :meth:`close` (or leaving the ``with`` block) shuts them down."""

    def __init__(self, buses: list[can.BusABC], limits: Limits, layout: Layout, *, clock=None, log=None,
                 networks=None, mode: P.Mode = P.Mode.IMPEDANCE, realtime: RealTimeConfig | None = None,
                 period: float = P.CYCLE_PERIOD, sdo_timeout: float = 0.3):
        if len(buses) != len(layout.legs):
            raise ValueError(f"one bus per leg: {len(layout.legs)} legs {layout.legs} but {len(buses)} buses")
        if limits.n_joints != layout.n_joints:
            raise ValueError(f"Limits cover {limits.n_joints} joints, the layout {layout.n_joints}")
        self.buses, self.layout, self.limits = list(buses), layout, limits
        self.supervisor = Supervisor(limits, layout)
        self.clock = clock if clock is not None else WallClock()
        self.log = log
        self.networks = list(networks or [])
        self.mode = P.Mode(mode)
        self.realtime = realtime or RealTimeConfig()
        self.period = period
        self.sdo_timeout = sdo_timeout            # [s] per SDO answer at start-up (canopen's default)
        n = self.n = layout.n_joints
        z = lambda: np.zeros(n)
        self.fb = Feedback(z(), z(), z(), z(), z(), z(), np.zeros(n, int), np.zeros(n, int), np.zeros(n, bool))
        self.missed = np.zeros(n, int)
        self.last_hydraulic = np.full(n, -np.inf)
        # frozen feedback: answers in a row with the FB values unchanged, and the commanded torque
        # (kp q_d + tau_ff, what the board's law adds at a fixed state) when they last changed
        self._frozen = np.zeros(n, int)
        self._fb_prev = np.full((3, n), np.nan)
        self._command_torque = np.zeros(n)
        self._command_at_change = np.zeros(n)
        self._stale = np.zeros(n, int)
        self._answers = np.zeros(n, int)          # FB frames per joint this cycle (duplicate detection)
        self.last_heartbeat = np.full(n, -np.inf)
        self.nmt_state = np.zeros(n, int)
        self.emcy: list[tuple[int, int, int]] = []
        self.frames_sent = self.frames_received = 0
        self.counter = 0
        self.control_word = 0
        self.imu = np.zeros(4)                    # roll, pitch, roll rate, pitch rate
        self.last_imu = -np.inf
        self.require_imu = False
        self.active = False                       # boards may be ACTIVE or holding on our command
        self.setpoints_sent = 0
        self.stats = CycleStats(0, period)
        self._startup = True
        self._expected = [P.expected_frames(leg, True) for leg in range(len(self.buses))]
        self._next_heartbeat = -np.inf
        self._next_sync = -np.inf                 # one SYNC (and one setpoint train) per period, never more
        self._closed = False
        self._realtime_stack = None
        self.realtime_granted: dict = {}
        self._draining = False
        self.late_feedback = 0                    # FB frames that missed their feedback window
        self._arrived: list[can.Message] = []

    # ---- context manager ----------------------------------------------------------------------------
    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        try:
            if self.active:
                self._fail_safe(exc)
        finally:
            self.close()
        return False

    def close(self) -> None:
        self._leave_realtime()
        if not self._closed:
            self._closed = True
            P.close_all(self.networks, self.buses)

    def release_sdo(self) -> None:
        """Disconnect the SDO networks once the boards are configured (nothing uses them after start-up).
        On a simulated bus this matters: python-can's virtual bus copies every frame to every listener,
        and the networks' notifier threads take every SYNC, setpoint and feedback frame as well."""
        P.close_all(self.networks)
        self.networks = []

    @property
    def t(self) -> float:
        return self.clock.now()

    # ---- frame I/O -------------------------------------------------------------------------------
    def _send(self, leg: int, cid: int, data: bytes) -> bool:
        msg = can.Message(arbitration_id=cid, data=data, is_extended_id=False, channel=leg)
        try:
            self.buses[leg].send(msg)
        except (can.CanError, OSError, ValueError) as exc:
            self.supervisor.trip(self.t, "bus_error", f"{self.layout.legs[leg]} bus: {exc}")
            return False
        self.frames_sent += 1
        if self.log:
            msg.timestamp, msg.is_rx = time.time(), False      # wall clock; the nominal cycle is in CycleStats
            self.log(msg)
        return True

    def _collect(self, drain: bool = False) -> None:
        """Take every frame that has arrived on every bus; E-STOP frames are decoded first, so the fault
        they cause is named E-STOP, not the boards' EMCY that follows it. ``drain``: before a SYNC, what
        is still arriving belongs to the previous cycle: feedback is counted late, not used."""
        self._draining = drain
        arrived = self._arrived
        arrived.clear()
        for leg, bus in enumerate(self.buses):
            state = getattr(bus, "state", can.BusState.ACTIVE)
            if state == can.BusState.ERROR:
                self.supervisor.trip(self.t, "bus_error", f"{self.layout.legs[leg]} bus is in error state (bus-off)")
            while True:
                try:
                    msg = bus.recv(timeout=0)
                except (can.CanError, OSError, ValueError) as exc:
                    self.supervisor.trip(self.t, "bus_error", f"{self.layout.legs[leg]} bus: {exc}")
                    break
                if msg is None:
                    break
                self.frames_received += 1
                msg.channel = leg
                if self.log:
                    self.log(msg)
                if msg.arbitration_id == P.COB_ESTOP:
                    self._decode(leg, msg)
                else:
                    arrived.append(msg)
        for msg in arrived:
            self._decode(msg.channel, msg)

    def _decode(self, leg: int, msg: can.Message) -> None:
        sup, t = self.supervisor, self.t
        cid, data = msg.arbitration_id, bytes(msg.data)
        where = self.layout.legs[leg]
        if cid == P.COB_ESTOP:                      # any frame on the E-STOP ID is an E-STOP
            src = f"source node {data[1]}" if len(data) >= 2 and data[0] == P.ESTOP_MAGIC else f"payload {data.hex() or 'empty'}"
            sup.trip(t, "estop", f"E-STOP frame on the {where} bus ({src})")
            return
        if msg.is_extended_id or msg.is_remote_frame or getattr(msg, "is_error_frame", False):
            kind = "error frame" if getattr(msg, "is_error_frame", False) else \
                "remote frame" if msg.is_remote_frame else "extended ID"
            sup.trip(t, "foreign_frame", f"{kind} 0x{cid:X} on the {where} bus")
            return
        size = self._expected[leg].get(cid)
        if size is None:
            sup.trip(t, "foreign_frame", f"COB-ID 0x{cid:03X} does not belong on the {where} bus "
                                         f"({'start-up' if self._startup else 'cyclic phase'}): another master "
                                         "or a misconfigured node")
            return
        if len(data) != size:
            sup.trip(t, "wrong_dlc", f"COB-ID 0x{cid:03X} on the {where} bus has {len(data)} data bytes, expected {size}")
            return
        node = cid & 0x7F
        j = 3 * leg + node - 1
        base = cid - node
        if base == P.COB_FB:
            if self._draining:                  # an answer to the previous SYNC, after its window
                self.late_feedback += 1
                return
            q, qd, tau, counter, status = P.unpack("FB", data)
            self._answers[j] += 1
            if self._answers[j] > 1:
                # Two answers in one window are a clone unless one of them answers the previous SYNC late:
                # it echoes older setpoints, or the board missed the previous window (a stalled board
                # answering two SYNCs back to back, both echoing the same setpoints when none came between).
                if int(counter) == self.fb.counter[j] and self.missed[j] == 0:
                    sup.trip(t, "duplicate_node", f"two FB frames from {self.layout.joint_name(j)} (node {node}) "
                                                  "answering one SYNC: a second node with the same id")
                else:
                    self.late_feedback += 1
                    if self.fb.counter[j] == self.counter and int(counter) != self.counter:
                        return                  # the one already taken is the current answer
            fb = self.fb
            fb.q[j], fb.qd[j], fb.tau[j] = q, qd, tau
            fb.counter[j], fb.status[j] = int(counter), int(status)
            fb.fresh[j] = True
        elif base == P.COB_FB_HYD:
            self.fb.p_a[j], self.fb.p_b[j], self.fb.xv[j], _ = P.unpack("FB_HYD", data)
            self.last_hydraulic[j] = t
        elif cid == P.COB_IMU:
            self.imu[:] = P.unpack("IMU", data)
            self.last_imu = t
            sup.check_imu(t, self.imu)
        elif base == P.COB_HEARTBEAT:
            state = data[0]
            if self.last_heartbeat[j] > -np.inf and t - self.last_heartbeat[j] < 0.5e-3 * P.HEARTBEAT_MS \
                    and not self._startup:
                sup.trip(t, "duplicate_node", f"heartbeats from {self.layout.joint_name(j)} (node {node}) "
                                              f"{1e3 * (t - self.last_heartbeat[j]):.1f} ms apart "
                                              f"(producer period {P.HEARTBEAT_MS} ms): a second node with the same id")
            self.last_heartbeat[j] = t
            self.nmt_state[j] = state
            if not self._startup:
                if state == P.NMTState.BOOT:
                    sup.trip(t, "node_reset", f"boot-up message from {self.layout.joint_name(j)}: the board restarted")
                elif state != P.NMTState.OPERATIONAL:
                    name = P.NMTState(state).name if state in P.NMTState._value2member_map_ else f"0x{state:02X}"
                    sup.trip(t, "heartbeat_state", f"{self.layout.joint_name(j)} reports NMT state {name}, "
                                                   "expected OPERATIONAL")
        elif base == P.COB_EMCY:
            code = int.from_bytes(data[:2], "little")
            self.emcy.append((leg, node, code))
            if code != P.EMCY_NO_ERROR:             # 0x0000 is "error reset", not an error
                sup.trip(t, "node_emcy", f"{self.layout.joint_name(j)}: EMCY 0x{code:04X}, error register "
                                         f"0x{data[2]:02X}, cause {data[3]}")
        # SDO (start-up only) is canopen's business; nothing to decode here

    def _sync_all(self) -> None:
        self._next_sync = self.t + self.period
        for leg in range(len(self.buses)):
            self._send(leg, P.COB_SYNC, b"")
        t = self.t
        if t >= self._next_heartbeat:             # the PC heartbeat rides in window 0 with SYNC
            self._next_heartbeat = max(self._next_heartbeat + 1e-3 * P.HEARTBEAT_MS, t)
            for leg in range(len(self.buses)):
                self._send(leg, P.COB_HEARTBEAT + P.PC_NODE, bytes([int(P.NMTState.OPERATIONAL)]))

    def _send_setpoints(self, q_d, qd_d, tau, kp, kd, control: int) -> None:
        """The five frames of every leg; the two that carry the control word first."""
        self.counter = (self.counter + 1) % 256
        c = self.counter
        for leg in range(len(self.buses)):
            j = slice(3 * leg, 3 * leg + 3)
            self._send(leg, P.COB_SP_POS, P.pack("SP_POS", [*q_d[j], c, control]))
            self._send(leg, P.COB_SP_TAU, P.pack("SP_TAU", [*tau[j], c, control]))
            self._send(leg, P.COB_SP_VEL, P.pack("SP_VEL", [*qd_d[j], int(self.mode), 0]))
            self._send(leg, P.COB_SP_KP, P.pack("SP_KP", [*kp[j]]))
            self._send(leg, P.COB_SP_KD, P.pack("SP_KD", [*kd[j]]))
        self.setpoints_sent += 1

    def send_hold(self) -> None:
        """The HOLD train to every board on every bus, now: the last plausible measured position, zero
        velocity and feed-forward, the hold gains. Never raises (a failing bus is recorded and the others
        still get it)."""
        try:
            self._send_setpoints(*self.supervisor.hold_setpoints(), control=int(P.Control.HOLD))
        except Exception as exc:                  # pragma: no cover - the frames are checked data
            log.exception("sending HOLD failed: %s", exc)

    def hold_at_once(self) -> None:
        """HOLD at the instant of a fault, wherever in the cycle it falls: one SP_POS frame with the HOLD
        word on every bus (its control word alone holds a board at the position it measures). One 8-byte
        frame is the event frame every 1 ms window of the bus budget reserves; the full HOLD train (gains,
        zero velocity and feed-forward) follows in the setpoint windows of the shutdown's cycles. Sending
        the train here instead put two trains and a SYNC in one window (issue 20). Never raises."""
        try:
            q_hold = self.supervisor.hold_setpoints()[0]
            self.counter = (self.counter + 1) % 256
            for leg in range(len(self.buses)):
                self._send(leg, P.COB_SP_POS, P.pack("SP_POS", [*q_hold[3 * leg:3 * leg + 3], self.counter,
                                                                int(P.Control.HOLD)]))
        except Exception as exc:                  # pragma: no cover - the frames are checked data
            log.exception("sending HOLD failed: %s", exc)

    def nmt(self, command: P.NMT) -> None:
        for leg in range(len(self.buses)):
            self._send(leg, P.COB_NMT, P.nmt_payload(command, 0))

    def estop(self) -> None:
        for leg in range(len(self.buses)):
            self._send(leg, P.COB_ESTOP, bytes([P.ESTOP_MAGIC, P.PC_NODE]))
        self.supervisor.trip(self.t, "estop", "E-STOP requested by the PC")

    def _exchange(self, control: int | None, wait_feedback: bool = True) -> None:
        """One start-up/shutdown cycle on the master's clock: SYNC, feedback window, collect, then hold
        setpoints with ``control`` (None: none). Starts at the next tick if this period had its SYNC."""
        t_k = max(self.clock.now(), self._next_sync)
        self.clock.wait_until(t_k)
        self._begin_collect()
        if self.supervisor.latched and control != int(P.Control.HOLD):
            self.hold_at_once()                    # a fault that arrived since the last cycle: HOLD first
            control = int(P.Control.HOLD)
        self._sync_all()
        if wait_feedback:
            self.clock.wait_until(t_k + P.FEEDBACK_WINDOW)
        self._collect()
        if self.supervisor.latched:
            control = int(P.Control.HOLD)          # a fault that just arrived overrides the start-up word
        if control is not None:
            self._send_setpoints(*self.supervisor.hold_setpoints(), control=control)
        self.clock.wait_until(t_k + self.period)

    def _begin_collect(self) -> None:
        """Before SYNC: drain what arrived since the last collect, then count this SYNC's answers."""
        self._collect(drain=True)
        self.fb.fresh[:] = False
        self._answers[:] = 0

    # ---- start-up and shutdown ------------------------------------------------------------------------
    def wait_heartbeats(self, timeout: float = 0.5) -> None:
        """Wait (in master time) for a heartbeat of every board; they need nothing from the PC for it."""
        t_end = self.t + timeout
        while True:
            self._collect()
            self._raise_if_latched("waiting for heartbeats")
            if np.all(np.isfinite(self.last_heartbeat)):
                return
            if self.t >= t_end:
                break
            self.clock.wait_until(min(self.t + self.period, t_end))
        missing = [self.layout.joint_name(j) for j in np.flatnonzero(~np.isfinite(self.last_heartbeat))]
        raise StartupError(f"no heartbeat from {', '.join(missing)} within {1e3 * timeout:.0f} ms")

    def check_and_configure(self, mode: P.Mode | None = None, deadline_ms: int = 12, sync_timeout_ms: int = 12,
                            consumer_ms: int = 60) -> None:
        """Over SDO: check every board's device type, product code and joint index; write the joint mode,
        torque limit, joint range, hold gains and watchdogs; read every value back."""
        import canopen
        if mode is not None:
            self.mode = P.Mode(mode)
        L = self.limits
        for leg, net in enumerate(self.networks):
            for n in P.BOARD_NODES:
                j = 3 * leg + n - 1
                name = self.layout.joint_name(j)
                node = net.add_node(canopen.RemoteNode(n, str(P.EDS_PATH))) if n not in net else net[n]
                node.sdo.RESPONSE_TIMEOUT = self.sdo_timeout
                try:
                    device, product, index = node.sdo[0x1000].raw, node.sdo[0x1018][2].raw, node.sdo[0x2000][5].raw
                except Exception as exc:
                    raise StartupError(f"{name} (leg bus {leg}, node {n}): SDO read failed ({exc})") from None
                if device & 0xFFFF != 0x0198 or product != 0x408 or index != n:
                    raise StartupError(f"{name} (node {n}): device type 0x{device:X}, product 0x{product:X}, "
                                       f"joint index {index}; expected a CiA 408-style HyQ board 0x408 for joint {n}")
                values = [((0x2001, None), int(self.mode)),
                          ((0x2000, 1), int(round(L.torque[j] * 100))), ((0x2000, 2), deadline_ms),
                          ((0x2000, 3), int(round(L.lower[j] * 1e4))), ((0x2000, 4), int(round(L.upper[j] * 1e4))),
                          ((0x2000, 6), sync_timeout_ms),
                          ((0x2002, 1), int(round(L.hold_kp[j] * 10))), ((0x2002, 2), int(round(L.hold_kd[j] * 100))),
                          ((0x1016, 1), (P.PC_NODE << 16) | consumer_ms)]
                try:
                    for (index, sub), value in values:
                        var = node.sdo[index] if sub is None else node.sdo[index][sub]
                        var.raw = value
                        if var.raw != value:
                            raise StartupError(f"{name}: 0x{index:04X}:{sub or 0} reads back {var.raw}, wrote {value}")
                except canopen.SdoAbortedError as exc:
                    raise StartupError(f"{name}: configuration refused ({exc})") from None
                except canopen.SdoCommunicationError as exc:
                    raise StartupError(f"{name}: SDO failed ({exc})") from None
            self._raise_if_latched("configuration")

    def _raise_if_latched(self, phase: str) -> None:
        sup = self.supervisor
        if sup.latched:
            if self.active:                      # enable() had started the boards: HOLD and shut down
                self._fail_safe(None)
            else:
                self.send_hold()
            f = sup.faults[-1]
            raise StartupError(f"{f.cause} during {phase}: {f.detail}")

    def enable(self, activate: bool = True, timeout: float = 0.2) -> None:
        """NMT start, then ENABLE until every status word says HOLD and, if ``activate``, ACTIVATE until
        ACTIVE (each within ``timeout`` s). Any fault on the way (E-STOP, EMCY, a FAULT status, a frame
        that does not belong) sends HOLD and raises StartupError; nothing is reset on the way."""
        sup = self.supervisor
        if sup.latched:
            f = sup.faults[-1]
            raise StartupError(f"cannot enable while HOLD is latched ({f.cause}: {f.detail}); remove the cause, "
                               "then supervisor.reset()")
        if self.realtime.freeze_gc:
            gc.collect()                         # now, while nothing is enabled; then frozen until shutdown
        self._enter_realtime()                   # FIFO, mlockall, GC off: before the boards watch our timing
        self.active = True                       # from here on every exit holds the boards
        steps = [(P.Control.ENABLE, P.State.HOLD)] + ([(P.Control.ACTIVATE, P.State.ACTIVE)] if activate else [])
        with signals_at_safe_points() as deliver_signals:
            try:
                self.nmt(P.NMT.START)            # a bus send too: a signal inside it waits for the first exchange
                self._enable_steps(steps, timeout, deliver_signals)
            except (KeyboardInterrupt, Terminated) as exc:     # delivered between two exchanges
                self._fail_safe(exc)
                raise
        self.control_word = int(steps[-1][0])
        self._startup = False
        self.last_hydraulic[:] = self.t           # FB_HYD is watched from here on
        self._expected = [P.expected_frames(leg, False) for leg in range(len(self.buses))]
        now = self.t
        self.last_heartbeat[np.isfinite(self.last_heartbeat)] = np.maximum(
            self.last_heartbeat[np.isfinite(self.last_heartbeat)], now - 1e-3 * P.HEARTBEAT_MS)

    def _enable_steps(self, steps, timeout: float, deliver_signals) -> None:
        """The ENABLE (and ACTIVATE) exchanges; a signal is delivered before each, where no bus lock is held."""
        for word, wanted in steps:
            t_end = self.t + timeout
            while True:
                deliver_signals()
                self._exchange(int(word))
                self._check_startup_status()
                self._raise_if_latched(f"enable ({word.name})")
                state = self.fb.status & 0x03
                if np.all(state == wanted) and np.all(self.fb.fresh):
                    break
                if self.t >= t_end:
                    bad = np.flatnonzero((state != wanted) | ~self.fb.fresh)
                    message = (f"{self.layout.names(bad)} did not reach {wanted.name} within {1e3 * timeout:.0f} ms "
                               f"(status {self.fb.status[bad].tolist()}, answering {self.fb.fresh[bad].tolist()})")
                    self.supervisor.trip(self.t, "enable_timeout", message)
                    self._fail_safe(None)
                    raise StartupError(message)

    def _enter_realtime(self) -> None:
        if self._realtime_stack is None:
            self._realtime_stack = contextlib.ExitStack()
            self._realtime_stack.enter_context(realtime_section(self.realtime, self.realtime_granted))

    def _leave_realtime(self) -> None:
        if self._realtime_stack is not None:
            stack, self._realtime_stack = self._realtime_stack, None
            stack.close()

    def _check_startup_status(self) -> None:
        st = self.fb.status
        fault = self.fb.fresh & ((st & 0x03) == P.State.FAULT)
        if np.any(fault):
            self.supervisor.trip(self.t, "board_fault", f"{self.layout.names(np.flatnonzero(fault))} report FAULT")

    def shutdown(self, confirm_timeout: float = 0.04, held: bool = False) -> bool:
        """The documented shutdown: HOLD now (unless ``held``: the caller just did); from the next tick,
        cycles of SYNC and the HOLD train until every answering board reports HOLD (or FAULT/DISABLED) or
        ``confirm_timeout`` s pass; then NMT pre-operational (the boards keep holding and accept no
        setpoints). The boards are left holding position: lowering the robot and removing hydraulic
        pressure is the operator's. Returns True if every board confirmed."""
        self.active = False
        if not held:
            self.hold_at_once()
        confirmed = False
        t_end = self.t + confirm_timeout
        try:
            while True:
                self._exchange(int(P.Control.HOLD))
                state = self.fb.status & 0x03
                if np.all(self.fb.fresh) and np.all(state != P.State.ACTIVE):
                    confirmed = True
                    break
                if self.t >= t_end:
                    break
        finally:
            self.nmt(P.NMT.PRE_OPERATIONAL)
            self.clock.poll()
            self._leave_realtime()
        if not confirmed:
            still = np.flatnonzero(~self.fb.fresh | ((self.fb.status & 0x03) == P.State.ACTIVE))
            log.error("shutdown: %s did not confirm HOLD within %.0f ms (their own watchdogs hold them)",
                      self.layout.names(still), 1e3 * confirm_timeout)
        return confirmed

    def _fail_safe(self, exc: BaseException | None) -> None:
        """HOLD immediately, then the shutdown; never lets a second error hide the first. A signal that
        arrives meanwhile is delivered after it (a second Ctrl-C cannot cut the HOLD train short)."""
        with signals_at_safe_points(second_at_once=False):
            self._hold_and_shut_down(exc)

    def _hold_and_shut_down(self, exc: BaseException | None) -> None:
        if exc is not None and not isinstance(exc, EndRun):
            cause = "interrupted" if isinstance(exc, KeyboardInterrupt) else \
                "terminated" if isinstance(exc, Terminated) else "exception"
            self.supervisor.trip(self.t, cause, f"{type(exc).__name__}: {exc}")
        self.hold_at_once()
        try:
            self.shutdown(held=True)
        except BaseException as exc2:            # the HOLD frames are out; report and go on unwinding
            log.exception("shutdown after %s failed: %s", type(exc).__name__ if exc else "fault", exc2)

    # ---- the cyclic phase ------------------------------------------------------------------------------
    def run(self, controller, cycles: int) -> RunReport:
        """Run ``cycles`` cycles; ``controller(k, feedback)`` returns (q_d, qd_d, tau_ff, kp, kd) or None
        (no setpoints this cycle: the boards extrapolate, their deadline watches). Ends with HOLD and the
        shutdown on every way out (see the module docstring); exceptions propagate after it."""
        if not self.active or self.control_word == 0:
            raise RuntimeError("run() needs enable() first")
        self.stats = CycleStats(cycles, self.period)
        with signals_at_safe_points() as deliver_signals:
            return self._run_cycles(controller, cycles, deliver_signals)

    def _run_cycles(self, controller, cycles: int, deliver_signals) -> RunReport:
        sup, stats = self.supervisor, self.stats
        reason = "completed"
        k = 0
        try:
            self._enter_realtime()
            stats.realtime_granted = self.realtime_granted
            t0 = self.clock.now()
            tick = 0
            while k < cycles:
                t_k = t0 + tick * self.period
                self.clock.wait_until(t_k)
                deliver_signals()                   # a SIGINT/SIGTERM since the last tick raises here, no lock held
                now = self.clock.now()
                late = now - t_k
                if late > self.realtime.max_lateness:
                    sup.trip(now, "deadline_missed", f"cycle {k} started {1e3 * late:.1f} ms after its tick "
                                                     f"(bound {1e3 * self.realtime.max_lateness:.1f} ms)")
                if late >= self.period:             # skip the ticks we missed, never catch up in a burst
                    skipped = int(late // self.period)
                    stats.missed_ticks += skipped
                    tick += skipped
                    t_k += skipped * self.period
                stats.t_nominal[k], stats.t_wall[k], stats.t_mono[k], stats.lateness[k] = \
                    t_k - t0, time.time(), time.monotonic(), late
                stats.cycles = k + 1
                if sup.latched:
                    break
                self._begin_collect()
                if sup.latched:
                    break
                self._sync_all()
                self.clock.wait_until(t_k + P.FEEDBACK_WINDOW)
                self._collect()
                self._check_cycle()
                if sup.latched:
                    break
                setpoints = controller(k, self.fb)
                if setpoints is not None:
                    if self.clock.now() - t_k > P.SETPOINT_DEADLINE:
                        stats.late_setpoints += 1          # its window is past: the boards extrapolate
                    else:
                        q_d, qd_d, tau, kp, kd = (np.asarray(a, float) for a in setpoints)
                        if sup.check_setpoints(self.t, q_d, qd_d, tau, kp, kd, q_measured=self.fb.q):
                            self._send_setpoints(q_d, qd_d, tau, kp, kd, control=self.control_word)
                            self._command_torque = tau if self.mode == P.Mode.TORQUE else kp * q_d + tau
                stats.work[k] = time.monotonic() - stats.t_mono[k]
                if sup.latched:
                    break
                k += 1
                tick += 1
        except BaseException as exc:             # HOLD and shut down, then let it go on
            self._fail_safe(exc)
            raise
        if sup.latched:
            reason = f"fault: {sup.cause}"
        self._fail_safe(None)
        summary = stats.summary()
        summary["late_feedback"] = self.late_feedback
        return RunReport(reason, k, summary, list(sup.faults))

    def _check_frozen(self) -> None:
        """A joint that answers with bit-identical q, qd and tau for ``frozen_cycles`` answers while the
        setpoints changed the torque its impedance law asks for by ``frozen_torque`` cannot be a board
        driving a hydraulic joint (the joint moves, or the measured torque changes when it cannot): a node
        answering in a silent board's place, or a frozen encoder and torque sensor."""
        fb, L = self.fb, self.limits
        now = np.vstack([fb.q, fb.qd, fb.tau])
        changed = fb.fresh & np.any(now != self._fb_prev, axis=0)
        self._command_at_change = np.where(changed, self._command_torque, self._command_at_change)
        self._frozen = np.where(changed, 0, np.where(fb.fresh, self._frozen + 1, self._frozen))
        self._fb_prev = np.where(fb.fresh, now, self._fb_prev)
        asked = np.abs(self._command_torque - self._command_at_change)
        frozen = (self._frozen >= L.frozen_cycles) & (asked > L.frozen_torque)
        if np.any(frozen):
            joints = np.flatnonzero(frozen)
            self.supervisor.trip(self.t, "frozen_feedback",
                                 f"{self.layout.names(joints)} answered {L.frozen_cycles} times with identical q, qd "
                                 f"and tau while the setpoints changed the commanded torque by "
                                 f"{asked[joints].round(1).tolist()} N m: not a board driving the joint")

    def _check_cycle(self) -> None:
        sup, fb, L, t = self.supervisor, self.fb, self.limits, self.t
        self.missed = np.where(fb.fresh, 0, self.missed + 1)
        silent = self.missed >= L.missed_feedback
        if np.any(silent):
            sup.trip(t, "missing_feedback", f"no feedback from {self.layout.names(np.flatnonzero(silent))} for "
                                            f"{L.missed_feedback} cycles")
        if self.require_imu and t - self.last_imu > L.imu_timeout:
            sup.trip(t, "imu_lost", f"no IMU frame for {1e3 * (t - self.last_imu):.0f} ms")
        lost = t - self.last_heartbeat > L.heartbeat_timeout
        if np.any(lost):
            sup.trip(t, "heartbeat_lost", f"no heartbeat from {self.layout.names(np.flatnonzero(lost))} for "
                                          f"{1e3 * L.heartbeat_timeout:.0f} ms")
        if self.setpoints_sent >= 2:
            # the FB of this SYNC must echo the setpoints sent after the previous one: any lag, even one
            # cycle (an echo of what the board saw before the last frames, not of what it applied), is stale
            lag = (self.counter - fb.counter) % 256
            self._stale = np.where(fb.fresh & (lag > 0), self._stale + 1, np.where(fb.fresh, 0, self._stale))
            stale = self._stale >= L.missed_feedback
            if np.any(stale):
                sup.trip(t, "stale_feedback", f"the counter echo of {self.layout.names(np.flatnonzero(stale))} "
                                              "stopped following the setpoints")
        no_hydraulic = t - self.last_hydraulic > L.hydraulic_timeout
        if np.any(no_hydraulic):
            sup.trip(t, "missing_hydraulic", f"no FB_HYD from {self.layout.names(np.flatnonzero(no_hydraulic))} for "
                                             f"{1e3 * L.hydraulic_timeout:.0f} ms (every 5th SYNC expected): a silent "
                                             "board, or a node answering in its place")
        self._check_frozen()
        sup.check_feedback(t, fb.q, fb.qd, fb.tau, fb.fresh, fb.p_a, fb.p_b)
        state = fb.status & 0x03
        for wanted_not, cause in ((P.State.FAULT, "board_fault"), (P.State.DISABLED, "board_disabled"),
                                  (P.State.HOLD, "board_hold")):
            bad = fb.fresh & (state == wanted_not)
            if np.any(bad):
                sup.trip(t, cause, f"{self.layout.names(np.flatnonzero(bad))} report {wanted_not.name} "
                                   f"(status words {[int(s) for s in fb.status[bad]]})")
        flagged = fb.fresh & ((fb.status & (P.STATUS_FAULT | P.STATUS_RPDO_TIMEOUT | P.STATUS_MASTER_LOST
                                            | P.STATUS_SYNC_LOST | P.STATUS_NMT_FORCED)) != 0)
        if np.any(flagged):
            sup.trip(t, "board_flag", f"{self.layout.names(np.flatnonzero(flagged))} report fault flags "
                                      f"{[hex(int(s)) for s in fb.status[flagged]]}")

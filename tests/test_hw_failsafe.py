"""Fail-safe by construction (issue 15, Deliver 1): every way out of the master's loop sends HOLD to
every board on every bus at once, then the documented shutdown; start-up honours E-STOP and EMCY;
frames that do not belong trip with a named cause. Each test decodes the frames actually sent."""
import contextlib
import os
import signal
import threading

import can
import numpy as np
import pytest

from hw import protocol as P
from hw.master import StartupError
from hw.realtime import RealTimeConfig, Terminated, sigterm_as_exception, signals_at_safe_points
from test_hw_rig import DB, HOME, KD, KP, Rig, assert_boards_hold, assert_safe_after, decode, rig  # noqa: F401


class Boom(RuntimeError):
    pass


@pytest.mark.parametrize("raise_, cause", [(Boom("controller bug"), "exception"),
                                          (KeyboardInterrupt(), "interrupted")])
def test_exception_or_ctrl_c_in_the_controller_holds_every_board(rig, raise_, cause):
    def controller(k, fb):
        if k == 6:
            raise raise_
        return HOME, np.zeros(12), np.zeros(12), KP, KD

    with pytest.raises(type(raise_)):
        rig.master.run(controller, 50)
    f = rig.master.supervisor.faults[0]
    assert f.cause == cause
    assert_safe_after(rig, f.time)               # the first frame after it is HOLD, all after it are safe
    assert_boards_hold(rig)
    assert all(b.nmt == P.NMTState.PRE_OPERATIONAL for b in rig.robot.all_boards())


def test_sigterm_turned_into_an_exception_by_the_command_holds_every_board(rig):
    def controller(k, fb):
        if k == 6:
            os.kill(os.getpid(), signal.SIGTERM)     # the handler raises Terminated at the next bytecode
        return HOME, np.zeros(12), np.zeros(12), KP, KD

    previous = signal.getsignal(signal.SIGTERM)
    with pytest.raises(Terminated):
        with sigterm_as_exception():
            rig.master.run(controller, 50)
    assert signal.getsignal(signal.SIGTERM) is previous
    f = rig.master.supervisor.faults[0]
    assert f.cause == "terminated"
    assert_safe_after(rig, f.time)
    assert_boards_hold(rig)


class SignalInsideSend:
    """A leg's bus whose ``send`` takes a lock the way python-can's virtual bus takes its queue's, and
    (once armed) has a signal arrive while it holds it. A handler that raises right there leaves the lock
    taken: the next send finds it so. The real bus then waits for ever (a rehearsal hung in the
    fail-safe's HOLD); this one counts it and refuses the frame, so the test ends."""

    def __init__(self, bus, signum):
        self.bus, self.signum, self.lock = bus, signum, threading.Lock()
        self.armed, self.found_taken = False, 0

    def send(self, msg, timeout=None):
        if not self.lock.acquire(blocking=False):
            self.found_taken += 1
            raise can.CanError("the bus lock is still taken")
        if self.armed:
            self.armed = False
            signal.pthread_kill(threading.main_thread().ident, self.signum)
            for _ in range(1000):                # bytecodes: Python runs the signal's handler among them
                pass
        self.lock.release()
        self.bus.send(msg, timeout)

    def __getattr__(self, name):
        return getattr(self.bus, name)


@pytest.mark.parametrize("signum, exception, cause", [(signal.SIGINT, KeyboardInterrupt, "interrupted"),
                                                      (signal.SIGTERM, Terminated, "terminated")],
                         ids=["SIGINT", "SIGTERM"])
def test_a_signal_inside_a_bus_send_cannot_leave_the_fail_safe_waiting_on_the_bus(rig, signum, exception, cause):
    """Catches the rehearsal's hang (issue 29): the handler's exception raised inside a bus send, with
    the bus's lock taken, so the fail-safe's HOLD frames wait on that lock for ever. With signals
    delivered at the start of a cycle the send completes, and the next cycle stops with HOLD on every
    board."""
    bus = rig.master.buses[0] = SignalInsideSend(rig.master.buses[0], signum)

    def controller(k, fb):
        if k == 6:
            bus.armed = True                     # the signal arrives inside this cycle's first setpoint frame
        return HOME, np.zeros(12), np.zeros(12), KP, KD

    previous_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(exception):
            with sigterm_as_exception():
                rig.master.run(controller, 50)
    finally:
        signal.signal(signal.SIGINT, previous_int)
    assert bus.found_taken == 0, "a signal's exception left the bus lock taken: the HOLD frames would wait for ever"
    assert not bus.armed
    f = rig.master.supervisor.faults[0]
    assert f.cause == cause
    assert rig.master.stats.cycles == 7          # cycles 0-6 ran, cycle 7 stopped at its start
    assert_safe_after(rig, f.time)
    assert_boards_hold(rig)


def test_a_signal_inside_enables_nmt_start_cannot_leave_the_fail_safe_waiting_on_the_bus():
    """Catches enable() sending NMT START outside its safe-point section: the boards are already counted
    active there, so a SIGINT raised inside that send leaves the bus lock taken and the with block's
    fail-safe then sends its HOLD frames into it (on python-can's virtual bus: waits for ever). Deferred,
    the signal arrives before the first ENABLE exchange, no lock held, and every board holds."""
    r = Rig(start=False)
    previous_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        r.master.wait_heartbeats()
        r.master.check_and_configure(P.Mode.IMPEDANCE)
        bus = r.master.buses[0] = SignalInsideSend(r.master.buses[0], signal.SIGINT)
        bus.armed = True                          # the next frame on leg 0 is enable()'s NMT START
        with pytest.raises(KeyboardInterrupt):
            with r.master:                        # the command's with block: its exit holds active boards
                r.master.enable()
        assert not bus.armed
        assert bus.found_taken == 0, "a signal's exception left the bus lock taken: the HOLD frames would wait for ever"
        f = r.master.supervisor.faults[0]
        assert f.cause == "interrupted"
        nmt_start = max(i for i, (_, m) in enumerate(r.log) if not m.is_rx and m.arbitration_id == P.COB_NMT
                        and m.data[0] == P.NMT.START)
        del r.log[:nmt_start + 1]                 # sent in the same instant of master time, before the signal
        assert_safe_after(r, f.time)
        assert_boards_hold(r)
    finally:
        signal.signal(signal.SIGINT, previous_int)
        r.close()


def test_signals_at_safe_points_delivers_late_restores_the_handlers_and_leaves_sig_dfl_alone():
    """Catches a deferral that drops a signal on a normal exit, delivers it before the handlers are back
    (a second one would then be deferred for ever), wraps SIG_DFL (a SIGTERM the command did not ask
    to catch must still end the process), or defers a second Ctrl-C too (a controller stuck inside a
    cycle could then not be stopped)."""
    def handler(signum, frame):
        raise Terminated("late")

    previous = signal.signal(signal.SIGUSR1, handler)
    previous2 = signal.signal(signal.SIGUSR2, signal.SIG_DFL)
    try:
        with pytest.raises(Terminated):
            with signals_at_safe_points((signal.SIGUSR1, signal.SIGUSR2)):
                assert signal.getsignal(signal.SIGUSR2) is signal.SIG_DFL
                signal.pthread_kill(threading.main_thread().ident, signal.SIGUSR1)
                for _ in range(1000):
                    pass
                reached = True                   # the handler did not raise in the middle of the block
        assert reached and signal.getsignal(signal.SIGUSR1) is handler
        with signals_at_safe_points((signal.SIGUSR1,)) as deliver:
            signal.pthread_kill(threading.main_thread().ident, signal.SIGUSR1)
            with pytest.raises(Terminated):
                deliver()
            deliver()                            # delivered once, not again
        with signals_at_safe_points((signal.SIGUSR1,)) as deliver:
            signal.pthread_kill(threading.main_thread().ident, signal.SIGUSR1)
            for _ in range(1000):
                pass
            with pytest.raises(Terminated):      # a second one while the first waits: at once (Ctrl-C twice)
                signal.pthread_kill(threading.main_thread().ident, signal.SIGUSR1)
                for _ in range(1000):
                    pass
            with pytest.raises(Terminated):      # and the first is still delivered at the safe point
                deliver()
    finally:
        signal.signal(signal.SIGUSR1, previous)
        signal.signal(signal.SIGUSR2, previous2)


def _raising_handler(signum, frame):
    raise Terminated(f"signal {signum}")


def _signal_arrives_after_installing(monkeypatch, nth: int, signum_arriving: int):
    """``signal.signal`` as hw.realtime calls it, with ``signum_arriving`` raised (its handler runs
    at once, inside ``raise_signal``) right after the ``nth`` call installs its handler: the narrowest
    window there is, made deterministic."""
    real_signal, calls = signal.signal, []

    def signal_then_a_signal_arrives(signum, handler):
        old = real_signal(signum, handler)
        calls.append(signum)
        if len(calls) == nth:
            signal.raise_signal(signum_arriving)
        return old

    monkeypatch.setattr(signal, "signal", signal_then_a_signal_arrives)


@pytest.mark.parametrize("where", ["entry", "exit"])
def test_a_signal_while_signals_at_safe_points_installs_or_restores_its_handlers_is_never_swallowed(monkeypatch, where):
    """Catches a section that installs its wrappers before its try (a signal arriving between the
    SIGUSR1 and SIGUSR2 installations, its handler raising, left SIGUSR1 wrapped for ever), or restores
    them in one loop that an exception cuts short (a signal arriving after SIGUSR1 is restored left
    SIGUSR2 wrapped). A wrapper left over records every later signal where nobody delivers it: Ctrl-C
    would do nothing for the rest of the process, a later run() included."""
    previous = {signum: signal.signal(signum, _raising_handler) for signum in (signal.SIGUSR1, signal.SIGUSR2)}
    try:
        # entry: calls 1, 2 install SIGUSR1, SIGUSR2 (SIGUSR2 arrives between them); exit: calls 3, 4 restore
        _signal_arrives_after_installing(monkeypatch, 1 if where == "entry" else 3,
                                                       signal.SIGUSR2 if where == "entry" else signal.SIGUSR1)
        with pytest.raises(Terminated):
            with signals_at_safe_points((signal.SIGUSR1, signal.SIGUSR2)):
                pass
        monkeypatch.undo()
        for signum in (signal.SIGUSR1, signal.SIGUSR2):
            with pytest.raises(Terminated):       # after the section a signal runs its own handler at once
                signal.raise_signal(signum)
        if where == "entry":
            assert signal.getsignal(signal.SIGUSR1) is _raising_handler
    finally:
        monkeypatch.undo()
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def test_signals_at_safe_points_runs_a_handler_once_per_signal_after_it_is_restored():
    """Catches a second signal whose handler, run at once (second_at_once), is also queued (a handler
    that does not raise ran three times for two signals), and a delivery at the section's end before the
    handlers are restored (the handler would see the wrapper installed)."""
    seen = []

    def counting_handler(signum, frame):
        seen.append(signal.getsignal(signum))

    previous = signal.signal(signal.SIGUSR1, counting_handler)
    try:
        with signals_at_safe_points((signal.SIGUSR1,)):
            signal.raise_signal(signal.SIGUSR1)
            assert seen == []                     # deferred
            signal.raise_signal(signal.SIGUSR1)   # the second one: at once
            assert len(seen) == 1
        assert len(seen) == 2, f"{len(seen)} handler runs for 2 signals"
        assert seen[-1] is counting_handler, "delivered before the handler was restored"
    finally:
        signal.signal(signal.SIGUSR1, previous)


def test_leaving_the_with_block_by_an_exception_holds_the_enabled_boards():
    r = Rig(start=False)
    try:
        with pytest.raises(Boom):
            with r.master:
                r.master.wait_heartbeats()
                r.master.check_and_configure(P.Mode.IMPEDANCE)
                r.master.enable()
                raise Boom("between enable() and run()")
        f = r.master.supervisor.faults[0]
        assert f.cause == "exception"
        assert_safe_after(r, f.time)
        assert_boards_hold(r)
    finally:
        r.close()


def test_a_supervisor_trip_sends_hold_at_once_not_at_the_next_tick(rig):
    bad = HOME.copy()
    bad[4] = np.nan
    report = rig.run(20, setpoints=lambda k, fb: (bad if k == 5 else HOME, np.zeros(12), np.zeros(12), KP, KD))
    assert report.reason == "fault: nan_setpoint"
    assert_safe_after(rig, rig.master.supervisor.faults[0].time)


def test_wrong_dlc_on_a_feedback_id_trips_instead_of_raising_struct_error(rig):
    other = rig.client(1)
    report = rig.run(20, inject=lambda k: k == 5 and other.send(
        can.Message(arbitration_id=P.COB_FB + 2, data=b"\x01\x02\x03", is_extended_id=False)))
    assert report.reason == "fault: wrong_dlc"
    assert "0x182" in rig.master.supervisor.faults[0].detail and "expected 8" in rig.master.supervisor.faults[0].detail
    assert_safe_after(rig, rig.master.supervisor.faults[0].time)


@pytest.mark.parametrize("cid, data", [(0x123, b"\x00" * 8),            # nobody's ID
                                       (P.COB_SP_POS, b"\x00" * 8),     # a second master's setpoints
                                       (P.COB_FB + 5, b"\x00" * 8)])    # a node that is not on a leg
def test_a_frame_that_does_not_belong_trips(rig, cid, data):
    other = rig.client(3)
    report = rig.run(20, inject=lambda k: k == 5 and other.send(
        can.Message(arbitration_id=cid, data=data, is_extended_id=False)))
    assert report.reason == "fault: foreign_frame"
    assert f"0x{cid:03X}" in rig.master.supervisor.faults[0].detail
    assert_safe_after(rig, rig.master.supervisor.faults[0].time)


@pytest.mark.parametrize("source", ["estop", "emcy"])
def test_estop_or_emcy_during_enable_ends_the_start_up_in_hold(source):
    r = Rig(start=False)
    try:
        m = r.master
        m.wait_heartbeats()
        m.check_and_configure(P.Mode.IMPEDANCE)
        other = r.client(0)
        frame = can.Message(arbitration_id=P.COB_ESTOP, data=bytes([P.ESTOP_MAGIC, 0x20]), is_extended_id=False) \
            if source == "estop" else can.Message(arbitration_id=P.COB_EMCY + 2, is_extended_id=False,
                                                  data=P.emcy_payload(0x5000, 0x01, 9))
        sent = []
        real_exchange = m._exchange

        def exchange(control):                  # the fault arrives after the first ENABLE cycle
            real_exchange(control)
            if not sent:
                other.send(frame)
                sent.append(r.clock.now())
        m._exchange = exchange
        with pytest.raises(StartupError, match="estop during enable" if source == "estop" else "node_emcy during enable"):
            m.enable()
        t = m.supervisor.faults[0].time
        controls = [decode(msg)[1]["control"] for _, msg in r.sent(sent[0]) if msg.arbitration_id in
                    (P.COB_SP_POS, P.COB_SP_TAU)]
        assert controls and P.Control.ACTIVATE not in controls       # no ACTIVATE after the fault
        assert_safe_after(r, t)
        assert all(b.state != P.State.ACTIVE for b in r.robot.all_boards())
        # and the latch stands: enabling again is refused until an explicit reset
        with pytest.raises(StartupError, match="cannot enable while HOLD is latched"):
            m.enable()
    finally:
        r.close()


@pytest.mark.parametrize("state, cause", [(P.State.FAULT, "board_fault"), (P.State.DISABLED, "board_disabled")])
def test_fault_or_disabled_status_word_trips(rig, state, cause):
    def inject(k):
        if k == 5:
            rig.robot.boards[2][0].state = state
    report = rig.run(20, inject=inject)
    assert report.reason == f"fault: {cause}"
    assert "LH HAA" in rig.master.supervisor.faults[0].detail
    assert_safe_after(rig, rig.master.supervisor.faults[0].time)


def test_a_cloned_node_is_detected_in_the_first_cycle_it_answers(rig):
    clone = rig.client(0)
    real_on_sync = rig.robot._on_sync

    def on_sync(leg):                # from cycle 6 a clone answers SYNC like the real LF HFE board
        real_on_sync(leg)
        if leg == 0 and rig.master.stats.cycles > 6:
            clone.send(can.Message(arbitration_id=P.COB_FB + 2, is_extended_id=False,
                                   data=P.pack("FB", [HOME[1], 0.0, 0.0, rig.master.counter, int(P.State.ACTIVE)])))
    rig.robot._on_sync = on_sync
    report = rig.run(20)
    assert report.reason == "fault: duplicate_node"
    assert report.cycles == 6                    # caught in the first cycle the clone answers
    assert_safe_after(rig, rig.master.supervisor.faults[0].time)


def test_an_answer_after_its_window_is_late_feedback_not_a_clone(rig):
    """A board whose answer misses the 1 ms window (a loaded PC, a slow board): counted late, not mistaken
    for a duplicate when the next SYNC's answer comes."""
    late = rig.client(0)

    def inject(k):
        if k == 5:                   # after this cycle's window: an answer that arrived too late
            late.send(can.Message(arbitration_id=P.COB_FB + 1, is_extended_id=False,
                                  data=P.pack("FB", [HOME[0], 0.0, 0.0, rig.master.counter - 1, int(P.State.ACTIVE)])))
    report = rig.run(20, inject=inject)
    assert report.reason == "completed" and report.stats["late_feedback"] == 1


def test_hold_targets_come_from_the_last_plausible_measurement(rig):
    """A 0.616 rad jump inside the plausible range: the jump trips, and the hold target is the angle
    before it (the old supervisor held the corrupt angle)."""
    j = 4                                         # RF HFE
    before = {}

    def inject(k):
        if k == 8:
            before["q"] = rig.master.supervisor.q_plausible.copy()
            rig.robot.corrupt[(1, 2)] = 0.616
    report = rig.run(30, inject=inject)
    assert report.reason == "fault: implausible_feedback"
    assert "RF HFE" in rig.master.supervisor.faults[0].detail
    hold_q = before["q"]
    assert abs(rig.master.fb.q[j] - hold_q[j]) > 0.5                    # the measurement is corrupt ...
    assert_safe_after(rig, rig.master.supervisor.faults[0].time, hold_q={j: hold_q[j]})   # ... the hold is not


def test_a_missed_deadline_beyond_the_bound_trips_and_late_setpoints_are_not_sent(rig):
    rig.master.realtime = RealTimeConfig(max_lateness=3e-3)

    def slow(k, fb):
        if k == 5:
            rig.clock.wait_until(rig.clock.now() + 0.007)     # the controller takes 7 ms of master time
        return HOME, np.zeros(12), np.zeros(12), KP, KD
    report = rig.master.run(slow, 30)
    assert report.reason == "fault: deadline_missed"
    # cycle 5's setpoints were 8 ms after their SYNC (deadline 3 ms): not sent; cycle 6 started 4 ms late
    assert report.stats["late_setpoints"] == 1 and report.stats["missed_ticks"] == 1
    assert "started 4.0 ms after its tick" in rig.master.supervisor.faults[0].detail
    assert_safe_after(rig, rig.master.supervisor.faults[0].time)


def test_dbc_names_the_senders_and_the_nodes():
    """Issue 10: FB_HYD and IMU were said to come from the PC, and the DBC had no BU_ nodes."""
    assert {n.name for n in DB.nodes} == {"PC", "BOARD_1", "BOARD_2", "BOARD_3", "IMU_BRIDGE"}
    for n in (1, 2, 3):
        for name in (f"FB_N{n}", f"FB_HYD_N{n}", f"EMCY_N{n}", f"HEARTBEAT_N{n}", f"SDO_TX_N{n}"):
            assert DB.get_message_by_name(name).senders == [f"BOARD_{n}"], name
    assert DB.get_message_by_name("IMU").senders == ["IMU_BRIDGE"]
    for name in ("SP_POS", "SP_VEL", "SP_TAU", "SP_KP", "SP_KD", "SYNC", "NMT", "HEARTBEAT_PC"):
        assert DB.get_message_by_name(name).senders == ["PC"], name


def test_a_late_answer_inside_the_next_window_is_not_a_clone(rig):
    """A lagging board's answer to the previous SYNC lands in this SYNC's window beside the current one:
    it echoes older setpoints, so it is counted late; a clone echoes the same ones (test above)."""
    late = rig.client(0)
    real_on_sync = rig.robot._on_sync

    def on_sync(leg):
        if leg == 0 and rig.master.stats.cycles == 8:
            late.send(can.Message(arbitration_id=P.COB_FB + 1, is_extended_id=False,
                                  data=P.pack("FB", [HOME[0], 0.0, 0.0, (rig.master.counter - 1) % 256,
                                                     int(P.State.ACTIVE)])))
        real_on_sync(leg)
    rig.robot._on_sync = on_sync
    report = rig.run(20)
    assert report.reason == "completed" and report.stats["late_feedback"] == 1


def _pc_bits_per_window(rig, after):
    """Bits (worst-case stuffing) the master sent on each bus in each 1 ms window of master time."""
    bits = {}
    for t, msg in rig.sent(after - 4e-3):
        key = (msg.channel, int(np.floor(t * 1e3 + 1e-6)))
        bits[key] = bits.get(key, 0) + P.frame_bits(len(msg.data))
    return bits


@pytest.mark.parametrize("fault", ["feedback check", "setpoint check", "controller exception", "cycle start"])
def test_the_fail_safe_exit_keeps_the_bus_budget(rig, fault):
    """Issue 20 item 5: the fail-safe exit sent the HOLD train twice and a third time with an immediate
    SYNC (2500 bit-times in one 4 ms cycle on leg 0). The budget gives the PC at most one SYNC, its
    heartbeat and one setpoint train per cycle, and every 1 ms window one 8-byte event frame: the HOLD at
    the fault's instant is that one frame, the trains follow one per cycle."""
    other = rig.client(0)
    bad = HOME.copy()
    bad[4] = np.nan

    def controller(k, fb):
        if k == 8 and fault == "feedback check":
            other.send(can.Message(arbitration_id=P.COB_ESTOP, data=bytes([P.ESTOP_MAGIC, 9]), is_extended_id=False))
        if k == 8 and fault == "cycle start":
            rig.clock.wait_until(rig.clock.now() + 0.008)        # the next cycle starts 6 ms late
        if k == 9 and fault == "controller exception":
            raise Boom("controller bug")
        return (bad if k == 9 and fault == "setpoint check" else HOME), np.zeros(12), np.zeros(12), KP, KD

    if fault == "cycle start":
        rig.master.realtime = RealTimeConfig(max_lateness=5e-3)
    with pytest.raises(Boom) if fault == "controller exception" else contextlib.nullcontext():
        rig.master.run(controller, 40)
    t_fault = rig.master.supervisor.faults[0].time
    train = sum(P.frame_bits(8 if f in ("SP_POS", "SP_VEL", "SP_TAU") else 6) for f in
                ("SP_POS", "SP_VEL", "SP_TAU", "SP_KP", "SP_KD"))
    event = P.frame_bits(8)
    sync_and_heartbeat = P.frame_bits(0) + P.frame_bits(1)
    assert train == 635
    bits = _pc_bits_per_window(rig, t_fault)
    assert max(bits.values()) <= train + event, sorted(bits.items())
    for leg in range(4):                          # and per 4 ms from every SYNC: one train, one event frame
        syncs = [t for t, m in rig.sent(t_fault - 8e-3) if m.channel == leg and m.arbitration_id == P.COB_SYNC]
        for t0 in syncs:
            cycle = sum(P.frame_bits(len(m.data)) for t, m in rig.sent(t0) if m.channel == leg and t < t0 + 4e-3 - 1e-9)
            assert cycle <= sync_and_heartbeat + train + event, (leg, t0, cycle)
    assert_safe_after(rig, t_fault)
    assert_boards_hold(rig)

"""Fault injection from a second bus client (issue 15, "Must show"). Each fault: HOLD latched with the
right cause within the stated bound (master time, lock-step with the boards), every frame the master
sent from the fault on decodes with cantools (shipped DBC) to a safe hold, every board holds.

Bounds, with the 4 ms cycle and the 1 ms feedback window: a bad frame is seen by the next collect
(<= 4 ms); a frozen counter after 3 cycles of lag (<= 16 ms); a silent heartbeat 60 ms + one cycle
after the last one (<= 64 ms); a killed master: every board holds by itself 13 ms (its 12 ms deadline,
then the next 1 ms tick) after the last setpoint, in board time."""
import can
import numpy as np
import pytest

from hw import protocol as P
from test_hw_rig import HOME, assert_boards_hold, assert_safe_after, home_setpoints, rig  # noqa: F401


def fb_frame(node, q, tau=0.0, counter=0, status=int(P.State.ACTIVE)):
    return can.Message(arbitration_id=P.COB_FB + node, is_extended_id=False,
                       data=P.pack("FB", [q, 0.0, tau, counter, status]))


def wrong_dlc(rig, other):
    other.send(can.Message(arbitration_id=P.COB_FB + 1, data=b"\x00\x00\x00\x00", is_extended_id=False))


def estop_flood(rig, other):
    for _ in range(500):                                      # junk, not even the E-STOP magic
        other.send(can.Message(arbitration_id=P.COB_ESTOP, data=b"\x00", is_extended_id=False))


def clone(status):
    def inject(rig, other):
        # from now on a clone of RF HFE answers every SYNC, like the real board, with a frame like its
        real_on_sync = rig.robot._on_sync

        def on_sync(leg):
            real_on_sync(leg)
            if leg == 1:
                other.send(fb_frame(2, HOME[4], counter=rig.master.counter, status=status))
        rig.robot._on_sync = on_sync
    return inject


def spoofed_heartbeat(rig, other):
    other.send(can.Message(arbitration_id=P.COB_HEARTBEAT + 3, data=bytes([int(P.NMTState.STOPPED)]),
                           is_extended_id=False))


def torque_out_of_range(rig, other):
    rig.robot.silent.add((1, 1))                             # an impostor replaces RF HAA ...
    real_on_sync = rig.robot._on_sync

    def on_sync(leg):
        real_on_sync(leg)
        if leg == 1:                                         # ... and answers SYNC with 400 N m
            other.send(fb_frame(1, HOME[3], tau=400.0, counter=rig.master.counter))
    rig.robot._on_sync = on_sync


def imu_out_of_range(rig, other):
    other.send(can.Message(arbitration_id=P.COB_IMU, data=P.pack("IMU", [2.0, 0.0, 0.0, 0.0]), is_extended_id=False))


def nmt_preop(rig, other):
    other.send(can.Message(arbitration_id=P.COB_NMT, data=bytes([P.NMT.PRE_OPERATIONAL, 0]), is_extended_id=False))


def frozen_counter(rig, other):
    rig.robot.stale.add((2, 2))


# (fault, leg of the second client, injector, cause, bound from injection to the latch [ms])
FAULTS = [("wrong DLC", 0, wrong_dlc, "wrong_dlc", 4),
          ("flood on 0x001", 2, estop_flood, "estop", 4),
          ("duplicate node, plausible", 1, clone(int(P.State.ACTIVE)), "duplicate_node", 4),
          ("duplicate node, FAULT status", 1, clone(int(P.State.FAULT)), "duplicate_node", 4),
          ("spoofed heartbeat state", 3, spoofed_heartbeat, "heartbeat_state", 4),
          ("feedback torque out of range", 1, torque_out_of_range, "implausible_feedback", 4),
          ("IMU value out of range", 0, imu_out_of_range, "implausible_imu", 4),
          ("NMT pre-operational while active", 2, nmt_preop, "foreign_frame", 4),
          ("frozen counter", 0, frozen_counter, "stale_feedback", 16)]


@pytest.mark.parametrize("fault, leg, inject, cause, bound_ms", FAULTS, ids=[f[0] for f in FAULTS])
def test_injected_fault_latches_hold_with_its_cause_in_time(rig, fault, leg, inject, cause, bound_ms):
    other = rig.client(leg)
    t_inject = []

    def injector(k):
        if k == 10:
            t_inject.append(rig.clock.now())
            inject(rig, other)

    report = rig.run(60, inject=injector)
    f = rig.master.supervisor.faults[0]
    assert report.reason == f"fault: {cause}", (fault, rig.master.supervisor.faults)
    latency_ms = 1e3 * (f.time - t_inject[0])
    assert 0 <= latency_ms <= bound_ms + 1e-6, (fault, latency_ms)
    assert_safe_after(rig, f.time)
    assert_boards_hold(rig)


def test_nmt_pre_operational_from_outside_holds_the_boards_at_once(rig):
    other = rig.client(2)
    held_at = {}

    def injector(k):
        if k == 10:
            nmt_preop(rig, other)
            rig.robot.process()                 # the boards handle it now, at this board time
            held_at.update({(b.leg, b.node): b.state for b in rig.robot.boards[2]})
    rig.run(30, inject=injector)
    assert set(held_at.values()) == {P.State.HOLD}


def test_a_board_that_stops_heartbeating(rig):
    report = rig.run(60, inject=lambda k: k == 5 and rig.robot.mute_heartbeat.add((3, 2)))
    f = rig.master.supervisor.faults[0]
    assert report.reason == "fault: heartbeat_lost" and "RH HFE" in f.detail
    last = rig.master.last_heartbeat[3 * 3 + 1]
    assert 60 < 1e3 * (f.time - last) <= 64 + 1e-6
    assert_safe_after(rig, f.time)


def test_master_killed_mid_trial_boards_hold_within_their_deadline_in_board_time(rig):
    """The master stops dead (no HOLD, no frame) for 100 ms: the boards' own watchdogs hold every one of
    them 13 ms after its last setpoint, with an RPDO-timeout EMCY; the master, back, finds the EMCYs."""
    seen = {}

    def injector(k):
        if k == 10:
            t_last = rig.clock.now() - 4e-3                  # cycle 9's setpoints, 1 ms after its SYNC
            rig.robot.run_until(rig.clock.now() + 0.1)      # frozen master: the boards run alone
            rig.clock.t += 0.1
            seen.update({(b.leg, b.node): (b.state, b.flags, b.t_hold, b.t_setpoint, t_last)
                         for b in rig.robot.all_boards()})
    report = rig.run(40, inject=injector)
    assert len(seen) == 12
    for key, (state, flags, t_hold, t_setpoint, t_last) in seen.items():
        assert state == P.State.HOLD and flags & P.STATUS_RPDO_TIMEOUT, key
        assert t_setpoint == round(1e3 * t_last)
        assert t_hold - t_setpoint == 13, (key, t_hold, t_setpoint)
    codes = {code for _, _, code in rig.master.emcy}
    assert P.EMCY_RPDO_TIMEOUT in codes
    assert report.reason in ("fault: node_emcy", "fault: deadline_missed")
    assert_safe_after(rig, rig.master.supervisor.faults[0].time)


def _inject_after_the_board_took_its_setpoints(rig, at_cycle, inject):
    """Call ``inject()`` right after the boards have handled cycle ``at_cycle``'s setpoints: the worst
    instant for a counter fault, a whole cycle before the next SYNC's answer can show it."""
    real_send = rig.master._send_setpoints
    t_inject = []

    def send_setpoints(*args, **kwargs):
        real_send(*args, **kwargs)
        if rig.master.stats.cycles == at_cycle + 1 and not t_inject:
            rig.robot.process()                      # the boards take the frames now, at this master time
            t_inject.append(rig.clock.now())
            inject()
    rig.master._send_setpoints = send_setpoints
    return t_inject


def test_a_frozen_counter_latches_within_16_ms_from_the_worst_instant(rig):
    """Issue 20 item 6: the stale latch took 19 ms from injection (docs: 16 ms) because a lag of one
    cycle was not counted. Frozen right after the board took cycle 9's setpoints, the echo lags from
    the answer to SYNC 11 on: the third lagging answer (SYNC 13) latches, 16 ms after injection."""
    t_inject = _inject_after_the_board_took_its_setpoints(rig, 9, lambda: rig.robot.stale.add((2, 2)))
    report = rig.run(60)
    f = rig.master.supervisor.faults[0]
    assert report.reason == "fault: stale_feedback" and "LH HFE" in f.detail
    assert 0 < 1e3 * (f.time - t_inject[0]) <= 16 + 1e-6
    assert_safe_after(rig, f.time)


def test_a_counter_echoed_one_cycle_late_is_stale(rig):
    """Issue 20 item 3: a board (or a clone) that echoes the counter of the setpoints before the last
    ones answers every SYNC and looks alive, but does not show what it applied; only a lag of 2 or
    more used to be flagged."""
    real_on_sync = rig.robot._on_sync
    board = rig.robot.boards[1][0]                   # RF HAA

    def on_sync(leg):
        if leg == 1 and rig.master.stats.cycles > 10:   # the answers to SYNC 10, 11, 12, ...
            board.counter_echo = (rig.master.counter - 1) % 256
        real_on_sync(leg)
    rig.robot._on_sync = on_sync
    report = rig.run(60)
    f = rig.master.supervisor.faults[0]
    assert report.reason == "fault: stale_feedback" and "RF HAA" in f.detail, rig.master.supervisor.faults
    assert report.cycles == 12                       # the third lagging answer latches
    assert_safe_after(rig, f.time)


def test_a_stalled_board_answering_two_syncs_back_to_back_is_late_feedback_not_a_clone(rig):
    """Issue 20 item 6: a boards' process that stalls for a cycle (as the loaded machine also delays the
    master's setpoints) answers the queued SYNC and the current one back to back, both with the same
    echo. That is late feedback (and, if the stall lasts, missing_feedback), not a duplicate node."""
    real_process = rig.robot.process
    stall = {}

    def process():
        if stall and rig.robot.now <= stall["until_ms"]:
            buses = rig.robot.buses
            rig.robot.buses = [None] + buses[1:]     # leg 0's frames wait in its queue
            try:
                for leg in (1, 2, 3):
                    while (msg := buses[leg].recv(timeout=0)) is not None:
                        rig.robot._handle(leg, msg)
            finally:
                rig.robot.buses = buses
            return
        real_process()
    rig.robot.process = process

    def setpoints(k, fb):
        if k == 10:                                   # the stall starts after cycle 10's setpoints went out
            stall["until_ms"] = round(1e3 * rig.clock.now()) - 1 + 2 * 4
        return None if k == 11 else home_setpoints()  # cycle 11's setpoints come too late to be sent
    report = rig.run(30, setpoints=setpoints)
    assert report.reason == "completed", rig.master.supervisor.faults
    assert report.stats["late_feedback"] == 3         # the three boards of leg 0, once each


def moving_setpoints(k, fb):
    """Every joint swings +-0.1 rad about HOME at 2 Hz: the commanded torque (kp 300) changes by up to
    1.5 N m per cycle, so a board that drives its joint cannot answer with the same values for long."""
    z = np.zeros(12)
    return HOME + 0.1 * np.sin(2 * np.pi * 2.0 * k * P.CYCLE_PERIOD), z, z.copy(), np.full(12, 300.0), np.full(12, 10.0)


def silent_board_replaced_by_a_clone(rig, other, leg, node, hydraulic):
    """The real board goes silent (it still receives and stays ACTIVE); a clone answers every SYNC in its
    place, echoing the master's counter, with heartbeats every 20 ms. With ``hydraulic`` it also sends
    FB_HYD every 5th SYNC and answers with the last values it saw (a replay); without, it answers with
    the position the setpoints on the bus ask for (feedback that moves as commanded)."""
    j = 3 * leg + node - 1
    m = rig.master
    q, qd, tau = m.fb.q[j], m.fb.qd[j], m.fb.tau[j]
    pressures = [m.fb.p_a[j], m.fb.p_b[j], m.fb.xv[j], 0]
    rig.robot.silent.add((leg, node))
    real_on_sync = rig.robot._on_sync
    syncs = []

    def on_sync(bus):
        real_on_sync(bus)
        if bus != leg:
            return
        syncs.append(bus)
        answer = q
        while (msg := other.recv(timeout=0)) is not None:        # what the clone sees on the bus
            if msg.arbitration_id == P.COB_SP_POS and not hydraulic:
                answer = P.unpack("SP_POS", msg.data)[node - 1]
        other.send(can.Message(arbitration_id=P.COB_FB + node, is_extended_id=False,
                               data=P.pack("FB", [answer, qd, tau, m.counter, int(P.State.ACTIVE)])))
        if len(syncs) % 5 == 0:
            other.send(can.Message(arbitration_id=P.COB_HEARTBEAT + node, is_extended_id=False,
                                   data=bytes([int(P.NMTState.OPERATIONAL)])))
            if hydraulic:
                other.send(can.Message(arbitration_id=P.COB_FB_HYD + node, is_extended_id=False,
                                       data=P.pack("FB_HYD", pressures)))
    rig.robot._on_sync = on_sync


@pytest.mark.parametrize("hydraulic, cause, bound_ms", [(True, "frozen_feedback", 24), (False, "missing_hydraulic", 56)],
                         ids=["replaying clone with FB_HYD", "moving clone without FB_HYD"])
def test_a_clone_answering_for_a_silent_board_is_detected(rig, hydraulic, cause, bound_ms):
    """Issue 20 item 2: a silent board replaced by a clone that sends feedback (echoing the counter) and
    heartbeats was never detected: the real board stayed ACTIVE while the master saw frozen values.
    A replaying clone's feedback does not move while the commanded motion does (frozen_feedback: 5
    identical answers, 20 ms, plus the cycle in which it took over); a clone whose feedback moves as
    commanded but sends no FB_HYD is found by the hydraulic frames it does not send (50 ms, then the
    next check). A clone that does both is beyond an unauthenticated bus (docs/hw.md)."""
    other = rig.client(1)
    t_inject = []

    def setpoints(k, fb):
        if k == 10:
            t_inject.append(rig.clock.now())
            silent_board_replaced_by_a_clone(rig, other, 1, 2, hydraulic)
        return moving_setpoints(k, fb)
    report = rig.run(60, setpoints=setpoints)
    f = rig.master.supervisor.faults[0]
    assert report.reason == f"fault: {cause}", rig.master.supervisor.faults
    assert "RF HFE" in f.detail and "RF HAA" not in f.detail and "RF KFE" not in f.detail
    assert 0 < 1e3 * (f.time - t_inject[0]) <= bound_ms + 1e-6
    assert_safe_after(rig, f.time)


def test_still_feedback_of_a_joint_commanded_still_is_not_frozen(rig):
    """The counterpart: boards holding HOME answer with identical values (the joint is at rest and
    quantised), which is no fault while the commanded torque does not change."""
    report = rig.run(60)
    assert report.reason == "completed", rig.master.supervisor.faults
    assert rig.master._frozen.max() >= 5            # identical answers did happen


@pytest.mark.parametrize("command", [P.NMT.STOP, P.NMT.PRE_OPERATIONAL, P.NMT.RESET, P.NMT.RESET_COMMUNICATION],
                         ids=lambda c: c.name)
def test_an_nmt_command_from_another_client_leaves_a_latched_hold_the_master_reports(rig, command):
    """Issue 20 item 4: whatever NMT command another client sends, the leg's boards end in a latched
    HOLD (under pressure, where they were, with their configuration) and the master reports the foreign
    frame within a cycle; a reset node used to leave them DISABLED with the configuration erased."""
    other = rig.client(2)
    t_inject = []

    def injector(k):
        if k == 10:
            t_inject.append(rig.clock.now())
            other.send(can.Message(arbitration_id=P.COB_NMT, data=bytes([int(command), 0]), is_extended_id=False))
    report = rig.run(40, inject=injector)
    f = rig.master.supervisor.faults[0]
    assert report.reason == "fault: foreign_frame" and "0x000" in f.detail
    assert 0 <= 1e3 * (f.time - t_inject[0]) <= 4 + 1e-6
    rig.robot.run_until(rig.clock.now() + 0.2)            # and it stays so on the boards' own clock
    for b in rig.robot.boards[2]:
        assert b.state == P.State.HOLD and b.flags & P.STATUS_NMT_FORCED, (b.node, b.state, hex(b.flags))
        assert b.cfg.configured and b.cfg.hold_kp == pytest.approx(300.0)
    assert_safe_after(rig, f.time)
    assert_boards_hold(rig)

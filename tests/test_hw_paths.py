"""The master's and the supervisor's rarer paths (issue 29: no test reached them): start-up that fails
(enable timeout, a board refusing its configuration, SDO silence, a wrong identity), receive-side bus
errors, frame kinds that do not belong, the PC's own E-STOP, a latched flag on an ACTIVE board, a
shutdown that fails inside the fail-safe, the supervisor's reset and shape check, and the real-time
section with SCHED_FIFO and mlockall actually granted."""
import logging
import os
import struct
from pathlib import Path

import can
import numpy as np
import pytest

from hw import protocol as P
from hw.master import StartupError
from hw.realtime import RealTimeConfig, realtime_section
from hw.safety import Supervisor
from test_hw_rig import HOME, KD, KP, LAYOUT, LIMITS, Rig, assert_boards_hold, assert_safe_after, decode, rig  # noqa: F401


class Boom(RuntimeError):
    pass


@pytest.fixture
def configured():
    """A rig whose boards are configured but not yet enabled."""
    r = Rig(start=False)
    r.master.wait_heartbeats()
    r.master.check_and_configure(P.Mode.IMPEDANCE)
    yield r
    r.close()


@pytest.fixture
def idle():
    """A rig whose boards have not been configured."""
    r = Rig(start=False)
    r.master.wait_heartbeats()
    yield r
    r.close()


# ---- start-up --------------------------------------------------------------------------------------
@pytest.mark.parametrize("stage", ["ENABLE", "ACTIVATE"])
def test_a_board_that_does_not_reach_the_state_ends_enable_in_the_fail_safe(configured, stage):
    """A board that never answers (ENABLE) or keeps a latched flag and so refuses ACTIVATE: enable()
    trips enable_timeout after its timeout in master time, holds every board, shuts down, and names it."""
    r = configured
    if stage == "ENABLE":
        r.robot.silent.add((1, 3))                          # RF KFE: alive, but no frame reaches the PC
    else:
        r.robot.boards[1][2].flags |= P.STATUS_MASTER_LOST  # RF KFE: a latched flag blocks ACTIVATE
    with pytest.raises(StartupError, match=f"RF KFE did not reach {'HOLD' if stage == 'ENABLE' else 'ACTIVE'} within 200 ms"):
        r.master.enable(timeout=0.2)
    f = r.master.supervisor.faults[0]
    word = P.Control.ENABLE if stage == "ENABLE" else P.Control.ACTIVATE
    t0 = min(t for t, m in r.sent() if m.arbitration_id == P.COB_SP_POS and decode(m)[1]["control"] == word)
    assert f.cause == "enable_timeout" and 0.2 <= f.time - t0 + P.FEEDBACK_WINDOW <= 0.2 + P.CYCLE_PERIOD
    assert_safe_after(r, f.time)
    assert all(b.state != P.State.ACTIVE for b in r.robot.all_boards())
    assert all(b.nmt == P.NMTState.PRE_OPERATIONAL for b in r.robot.all_boards())
    assert not r.master.active


def test_a_board_that_refuses_its_configuration_stops_the_start_up(idle):
    """A board still holding (from an earlier session) refuses configuration writes (0x08000022): the
    start-up stops with the joint and the SDO abort named, before anything is enabled."""
    board = idle.robot.boards[2][1]                         # LH HFE
    board.cfg.set_raw(0x2002, 1, 3000)                      # configured in its memory, and holding
    board.cfg.set_raw(0x2002, 2, 1000)
    board.cfg.set_raw(0x2000, 1, 15000)
    board.cfg.set_raw(0x2000, 3, -10000)
    board.cfg.set_raw(0x2000, 4, 10000)
    board.state = P.State.HOLD
    with pytest.raises(StartupError, match=r"LH HFE: configuration refused .*0x08000022"):
        idle.master.check_and_configure(P.Mode.IMPEDANCE)
    assert not idle.master.active and not idle.master.supervisor.faults


def test_a_board_that_stops_answering_sdo_stops_the_start_up(idle):
    """A board that answers the identity reads, then goes silent on SDO (here: STOPPED): the write
    times out and the start-up stops naming the joint, instead of hanging or going on."""
    idle.master.sdo_timeout = 0.5                           # an answer that is not coming
    node = idle.robot.local_node(3, 1)                      # RH HAA
    real_on_read = node._on_read

    def on_read(index, subindex, od):
        value = real_on_read(index, subindex, od)
        if (index, subindex) == (0x2000, 5):                # the last identity read: then silence
            node.board.nmt = P.NMTState.STOPPED
        return value
    node._read_callbacks[:] = [on_read]
    with pytest.raises(StartupError, match=r"RH HAA: SDO failed"):
        idle.master.check_and_configure(P.Mode.IMPEDANCE)


def test_no_sdo_answer_at_all_stops_the_start_up(idle):
    idle.master.sdo_timeout = 0.5
    idle.robot.boards[0][0].nmt = P.NMTState.STOPPED        # LF HAA answers no SDO
    with pytest.raises(StartupError, match=r"LF HAA \(leg bus 0, node 1\): SDO read failed"):
        idle.master.check_and_configure(P.Mode.IMPEDANCE)


@pytest.mark.parametrize("index, raw, what", [(0x1000, 0x00020191, "device type 0x20191"),
                                              (0x1018, 0x0402, "product 0x402")])
def test_a_board_with_the_wrong_identity_stops_the_start_up(idle, index, raw, what):
    """A CiA 401 I/O module where a joint board belongs, or another product: refused by identity, with
    what was found and what was expected, before any write."""
    node = idle.robot.local_node(1, 2)                      # RF HFE
    sub = 0 if index == 0x1000 else 2
    node.data_store.setdefault(index, {})[sub] = struct.pack("<I", raw)
    with pytest.raises(StartupError, match=rf"RF HFE \(node 2\): .*{what}.*expected a CiA 408-style HyQ board"):
        idle.master.check_and_configure(P.Mode.IMPEDANCE)
    assert idle.robot.boards[1][1].cfg.torque_limit == 0     # nothing was written


# ---- the cyclic phase -----------------------------------------------------------------------------
class FlakyBus(can.BusABC):
    """A real virtual bus whose receive side can fail (a driver error) or report bus-off."""

    def __init__(self, bus):
        self.bus, self.fail_recv, self.bus_off = bus, False, False
        super().__init__(channel=bus.channel_info)

    @property
    def state(self):
        return can.BusState.ERROR if self.bus_off else can.BusState.ACTIVE

    def send(self, msg, timeout=None):
        self.bus.send(msg, timeout)

    def _recv_internal(self, timeout):
        if self.fail_recv:
            raise can.CanOperationError("receive failed: controller error")
        return self.bus.recv(timeout), False

    def shutdown(self):
        super().shutdown()
        self.bus.shutdown()


@pytest.mark.parametrize("failure, detail", [("fail_recv", "RH bus: receive failed"),
                                             ("bus_off", "RH bus is in error state (bus-off)")])
def test_a_receive_side_bus_error_or_bus_off_trips_and_the_others_still_hold(rig, failure, detail):
    rig.master.buses[3] = flaky = FlakyBus(rig.master.buses[3])
    report = rig.run(20, inject=lambda k: k == 5 and setattr(flaky, failure, True))
    f = rig.master.supervisor.faults[0]
    assert report.reason == "fault: bus_error" and detail in f.detail
    assert_safe_after(rig, f.time)
    assert_boards_hold(rig)                                 # the send side still works: all four hold


@pytest.mark.parametrize("kind, frame", [
    ("extended ID", dict(arbitration_id=P.COB_FB + 1, is_extended_id=True, data=b"\0" * 8)),
    ("remote frame", dict(arbitration_id=P.COB_FB + 1, is_extended_id=False, is_remote_frame=True, dlc=8)),
    ("error frame", dict(arbitration_id=0, is_extended_id=False, is_error_frame=True))])
def test_extended_remote_and_error_frames_do_not_belong(rig, kind, frame):
    """Even on a board's own COB-ID: an extended or remote frame is no board's, an error frame a fault
    on the wire."""
    other = rig.client(2)
    report = rig.run(20, inject=lambda k: k == 5 and other.send(can.Message(**frame)))
    f = rig.master.supervisor.faults[0]
    assert report.reason == "fault: foreign_frame" and f.detail.startswith(kind)
    assert_safe_after(rig, f.time)


def test_the_pcs_own_estop_holds_every_board_and_latches(rig):
    def controller(k, fb):
        if k == 5:
            rig.master.estop()
        return HOME, np.zeros(12), np.zeros(12), KP, KD
    report = rig.master.run(controller, 20)
    f = rig.master.supervisor.faults[0]
    assert report.reason == "fault: estop" and "requested by the PC" in f.detail
    estops = [(m.channel, bytes(m.data)) for t, m in rig.sent(f.time) if m.arbitration_id == P.COB_ESTOP]
    assert sorted(estops) == [(leg, bytes([P.ESTOP_MAGIC, P.PC_NODE])) for leg in range(4)]
    assert all(b.flags & P.STATUS_FAULT for b in rig.robot.all_boards())   # latched on every board
    assert_boards_hold(rig)


def test_a_latched_flag_on_an_active_board_trips_board_flag(rig):
    """A board that reports ACTIVE with a watchdog flag latched (firmware that forgot to hold)."""
    def inject(k):
        if k == 5:
            rig.robot.boards[0][2].flags |= P.STATUS_SYNC_LOST
    report = rig.run(20, inject=inject)
    f = rig.master.supervisor.faults[0]
    assert report.reason == "fault: board_flag" and "LF KFE" in f.detail and "0x82" in f.detail
    assert_safe_after(rig, f.time)


def test_a_shutdown_that_fails_inside_the_fail_safe_does_not_hide_the_first_error(rig, caplog):
    """The controller raises; then the shutdown itself fails (a bus that died): the HOLD frame is out
    first, the shutdown's error is logged, and the controller's exception is the one that propagates."""
    def controller(k, fb):
        if k == 5:
            raise Boom("controller bug")
        return HOME, np.zeros(12), np.zeros(12), KP, KD

    def broken_shutdown(**kwargs):
        raise OSError("bus gone")
    rig.master.shutdown = broken_shutdown
    with caplog.at_level(logging.ERROR, logger="hw.master"), pytest.raises(Boom):
        rig.master.run(controller, 20)
    f = rig.master.supervisor.faults[0]
    assert f.cause == "exception"
    first = [decode(m) for t, m in rig.sent(f.time)]
    assert first and all(name == "SP_POS" and v["control"] == P.Control.HOLD for name, v in first)
    assert len(first) == 4                                  # one per bus, then the shutdown failed
    assert "shutdown after Boom failed: bus gone" in caplog.text


def test_a_setpoint_of_the_wrong_shape_trips_before_anything_is_sent(rig):
    report = rig.run(20, setpoints=lambda k, fb: (HOME[:11] if k == 5 else HOME, np.zeros(12), np.zeros(12), KP, KD))
    f = rig.master.supervisor.faults[0]
    assert report.reason == "fault: bad_setpoint" and "q_d has shape (11,), expected (12,)" in f.detail
    assert_safe_after(rig, f.time)


# ---- the supervisor ---------------------------------------------------------------------------------
def test_supervisor_reset_clears_the_latch_and_the_slew_reference_but_keeps_the_log():
    sup = Supervisor(LIMITS, LAYOUT)
    z = np.zeros(12)
    assert sup.check_setpoints(0.0, HOME, z, z, KP, KD)
    far = HOME + 0.3
    assert not sup.check_setpoints(0.004, far, z, z, KP, KD) and sup.cause == "slew_limit"
    assert not sup.check_setpoints(0.008, HOME, z, z, KP, KD)         # latched: nothing leaves
    sup.reset()
    assert not sup.latched
    assert sup.check_setpoints(0.012, far, z, z, KP, KD)              # no slew against the old reference
    assert [f.cause for f in sup.faults] == ["slew_limit"]            # the log stays
    sup.trip(0.016, "estop", "again")
    assert [f.cause for f in sup.faults] == ["slew_limit", "estop"]   # a new latch records its own cause


def test_a_slew_onto_the_measured_angle_passes_and_one_away_from_it_trips():
    """The RCF latches a stance on the foot's measured position at touch-down: q_d jumps by up to 0.06 rad
    onto the measured angle, within 0.003 rad of it (simulate on robot-like). That lowers the PD torque
    instead of stepping it, and the old slew check ended robot-like rehearsals in HOLD at 1.2 s for it.
    Catches a check that trips on it, one that lets a jump of the same size away from the joint through,
    and one that exempts a joint never heard from (NaN feedback)."""
    z = np.zeros(12)
    lagging = HOME.copy()
    lagging[2] -= 0.06                                   # the joint is 0.06 rad behind the swing's q_d
    for q_measured, new_q_d, ok in ((lagging, lagging + 0.002, True),        # onto the joint: passes
                                    (lagging, HOME + 0.06, False),          # the same jump away: trips
                                    (np.full(12, np.nan), lagging, False)):  # no feedback: no exemption
        sup = Supervisor(LIMITS, LAYOUT)
        assert sup.check_setpoints(0.0, HOME, z, z, KP, KD, q_measured=lagging)
        assert sup.check_setpoints(0.004, new_q_d, z, z, KP, KD, q_measured=q_measured) is ok
        assert ok or (sup.cause == "slew_limit" and "LF KFE" in sup.faults[0].detail)
    sup = Supervisor(LIMITS, LAYOUT)                     # without feedback the check is the plain slew limit
    assert sup.check_setpoints(0.0, HOME, z, z, KP, KD)
    assert not sup.check_setpoints(0.004, lagging, z, z, KP, KD) and sup.cause == "slew_limit"


@pytest.mark.parametrize("name", ["q_d", "qd_d", "tau_ff", "kp", "kd"])
def test_supervisor_refuses_setpoints_of_the_wrong_shape_by_name(name):
    sup = Supervisor(LIMITS, LAYOUT)
    arrays = dict(q_d=HOME, qd_d=np.zeros(12), tau_ff=np.zeros(12), kp=KP, kd=KD)
    arrays[name] = np.zeros((4, 3))
    assert not sup.check_setpoints(0.0, *arrays.values())
    assert sup.cause == "bad_setpoint" and sup.faults[0].detail == f"{name} has shape (4, 3), expected (12,)"


# ---- real time ---------------------------------------------------------------------------------------
def _locked_kb() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmLck:"):
            return int(line.split()[1])
    raise AssertionError("no VmLck in /proc/self/status")


def test_sched_fifo_and_mlockall_are_granted_inside_and_reverted_after():
    """Where the process may (root or CAP_SYS_NICE / CAP_IPC_LOCK): inside the section the scheduler
    policy is SCHED_FIFO at the priority asked and memory is locked; after it, both are back as they
    were. Skipped where the system refuses (the section then reports the refusal instead)."""
    policy_before, param_before = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    locked_before = _locked_kb()
    granted = {}
    with realtime_section(RealTimeConfig(fifo_priority=10, lock_memory=True), granted):
        if granted.get("sched_fifo") != 10 or granted.get("memory_locked") is not True:
            pytest.skip(f"SCHED_FIFO / mlockall not permitted here: {granted}")
        assert os.sched_getscheduler(0) == os.SCHED_FIFO and os.sched_getparam(0).sched_priority == 10
        assert _locked_kb() > 0
    assert os.sched_getscheduler(0) == policy_before and os.sched_getparam(0).sched_priority == param_before
    assert _locked_kb() == locked_before == 0
    assert granted["gc_frozen"] is True

"""The board specification (issue 15, Deliver 2), driven from outside: the ``canopen`` library as an
independent master (RemoteNode on the shipped EDS: SDO, NMT, heartbeat and EMCY consumers) and raw
frames encoded with cantools from the shipped DBC. The board under test is leg 0's HFE board (node 2);
its clock is advanced in lock-step (``run_until``), and no SYNC is sent unless a test says so.

Nothing here waits on the wall clock: what the board sent reaches canopen's notifier thread in order,
so :meth:`Bench.settle` sends a marker frame after it and waits (generous deadline) until the marker has
come through; the SDO timeout is generous too (a loaded machine delays answers, never loses them)."""
import threading

import can
import canopen
import numpy as np
import pytest

from actuators.sets import ActuatorSet
from hw import protocol as P
from hw.nodes import JointLoadPlant, SimulatedRobot
from test_hw_rig import DB, HOME, JOINTS, LOWER, UPPER, _ids

NODE, J = 2, 1                      # leg 0's HFE board, joint 1
SDO_TIMEOUT = 10.0                  # [s] generous: under load an answer is late, not lost
MARKER_ID = 0x3FF                   # a COB-ID nobody uses on a leg bus: the end of what was sent before it


class Bench:
    def __init__(self, configure=True):
        k = next(_ids)
        self.channels = [f"hwboard{k}-leg{leg}" for leg in range(4)]
        self.sim = SimulatedRobot(self.channels, JointLoadPlant(ActuatorSet("ideal", JOINTS), HOME))
        self.net = P.canopen_network(interface="virtual", channel=self.channels[0])
        self.node = self.net.add_node(canopen.RemoteNode(NODE, str(P.EDS_PATH)))
        self.node.sdo.RESPONSE_TIMEOUT = SDO_TIMEOUT
        self._marker = threading.Event()
        self.net.subscribe(MARKER_ID, lambda *args: self._marker.set())
        self.heartbeats: list[int] = []
        self.node.nmt.add_heartbeat_callback(self.heartbeats.append)
        self.raw = can.Bus(interface="virtual", channel=self.channels[0], receive_own_messages=False)
        self.counter = 0
        if configure:
            sdo = self.node.sdo
            sdo[0x2000][1].raw = 15000
            sdo[0x2000][3].raw = int(LOWER[J] * 1e4)
            sdo[0x2000][4].raw = int(UPPER[J] * 1e4)
            sdo[0x2002][1].raw = 3000
            sdo[0x2002][2].raw = 1000

    @property
    def board(self):
        return self.sim.boards[0][NODE - 1]

    @property
    def now(self):
        return self.sim.now

    def advance(self, ms):
        self.sim.run_until((self.sim.now + ms) * 1e-3)

    def settle(self, deadline: float = 30.0):
        """Wait until canopen's notifier thread has delivered everything the board sent so far: a marker
        frame sent after it arrives after it (the bus keeps the order)."""
        self._marker.clear()
        self.raw.send(can.Message(arbitration_id=MARKER_ID, data=b"", is_extended_id=False))
        assert self._marker.wait(deadline), f"canopen's notifier delivered nothing within {deadline} s"

    def send(self, name, **signals):
        self.net.send_message(DB.get_message_by_name(name).frame_id, DB.encode_message(name, signals))

    def setpoints(self, control, q=None, qd=0.0, tau=0.0, kp=300.0, kd=10.0, mode=P.Mode.IMPEDANCE):
        q = HOME[J] if q is None else q
        self.counter = (self.counter + 1) % 256
        c = self.counter
        self.send("SP_POS", q_d_haa=0, q_d_hfe=q, q_d_kfe=0, counter=c, control=int(control))
        self.send("SP_TAU", tau_haa=0, tau_hfe=tau, tau_kfe=0, counter=c, control=int(control))
        self.send("SP_VEL", qd_d_haa=0, qd_d_hfe=qd, qd_d_kfe=0, mode=int(mode), spare=0)
        self.send("SP_KP", kp_haa=0, kp_hfe=kp, kp_kfe=0)
        self.send("SP_KD", kd_haa=0, kd_hfe=kd, kd_kfe=0)
        self.sim.process()

    def sync(self):
        self.net.send_message(P.COB_SYNC, b"")
        self.sim.process()

    def pc_heartbeat(self):
        self.net.send_message(P.COB_HEARTBEAT + P.PC_NODE, bytes([int(P.NMTState.OPERATIONAL)]))
        self.sim.process()

    def activate(self, mode=P.Mode.IMPEDANCE):
        self.node.nmt.state = "OPERATIONAL"
        self.sim.process()
        self.setpoints(P.Control.ENABLE, mode=mode)
        assert self.board.state == P.State.HOLD
        self.setpoints(P.Control.ACTIVATE, mode=mode)
        assert self.board.state == P.State.ACTIVE
        return self.now

    def feedback(self):
        """FB frames of our board received by the raw listener, decoded with cantools."""
        out = []
        while (msg := self.raw.recv(timeout=0)) is not None:
            if msg.arbitration_id == P.COB_FB + NODE:
                out.append(DB.decode_message(msg.arbitration_id, msg.data))
        return out

    def close(self):
        self.raw.shutdown()
        self.net.disconnect()
        self.sim.close()


@pytest.fixture
def bench():
    b = Bench()
    yield b
    b.close()


def test_boot_up_message_and_heartbeat_producer_in_ms_without_sync(bench):
    bench.node.nmt.state = "RESET"
    bench.sim.process()
    bench.advance(200)                           # no SYNC at all
    bench.settle()
    assert bench.heartbeats[0] == 0              # boot-up
    assert bench.heartbeats[1:] == [0x7F] * 10   # pre-operational, every 20 ms of the board clock
    bench.node.sdo[0x1017].raw = 50              # the producer time takes effect ...
    bench.heartbeats.clear()
    bench.advance(500)
    bench.settle()
    assert bench.heartbeats == [0x7F] * 10       # ... and starts no second heartbeat (canopen's, state 0)


def _hold_time(bench, keep_alive, limit_ms=200):
    """Advance 1 ms at a time, calling keep_alive(t_ms); the board time at which the board is in HOLD."""
    for _ in range(limit_ms):
        keep_alive(bench.now)
        bench.advance(1)
        if bench.board.state == P.State.HOLD:
            return bench.now
    raise AssertionError(f"still {bench.board.state.name} after {limit_ms} ms")


@pytest.mark.parametrize("watchdog", ["deadline", "deadline_configured", "consumer", "sync"])
def test_watchdogs_count_ms_of_the_board_clock_independent_of_sync(bench, watchdog):
    if watchdog == "deadline_configured":
        bench.node.sdo[0x2000][2].raw = 30           # the SDO deadline takes effect
    bench.pc_heartbeat()                             # arms the PC heartbeat consumer (60 ms, 0x1016)
    t0 = bench.activate()

    def keep_alive(t):                               # everything but the watchdog's own input
        if watchdog in ("consumer", "sync") and (t - t0) % 4 == 0:
            bench.setpoints(P.Control.ACTIVATE)
        if watchdog in ("consumer", "deadline_configured") and (t - t0) % 4 == 0:
            bench.sync()
        if watchdog in ("sync", "deadline_configured") and (t - t0) % 20 == 0:
            bench.pc_heartbeat()
    t_hold = _hold_time(bench, keep_alive)
    expected, code, flag = {"deadline": (t0 + 13, P.EMCY_RPDO_TIMEOUT, P.STATUS_RPDO_TIMEOUT),
                            "deadline_configured": (t0 + 31, P.EMCY_RPDO_TIMEOUT, P.STATUS_RPDO_TIMEOUT),
                            "consumer": (t0 + 61, P.EMCY_HEARTBEAT, P.STATUS_MASTER_LOST),
                            "sync": (t0 + 13, P.EMCY_COMMUNICATION, P.STATUS_SYNC_LOST)}[watchdog]
    assert t_hold == expected                    # the first 1 ms tick past the watchdog time
    assert bench.board.status & flag
    bench.settle()
    assert [e.code for e in bench.node.emcy.active] == [code]
    assert bench.node.emcy.active[0].register == bench.node.sdo[0x1001].raw == P.ERR_GENERIC | P.ERR_COMMUNICATION


@pytest.mark.parametrize("state", ["PRE-OPERATIONAL", "STOPPED"])
def test_leaving_operational_puts_an_active_board_in_hold(bench, state):
    bench.activate()
    bench.setpoints(P.Control.ACTIVATE, tau=40.0)
    bench.node.nmt.state = state
    bench.sim.process()
    assert bench.board.state == P.State.HOLD
    bench.advance(5)
    applied = bench.sim._applied_setpoints(bench.now)[:, J]
    assert applied[2] == 0.0 and applied[1] == 0.0        # no feed-forward, no velocity while holding
    # latched (issue 20 item 4): back in OPERATIONAL, ACTIVATE is refused until FAULT_RESET
    assert bench.board.status & P.STATUS_NMT_FORCED
    bench.node.nmt.state = "OPERATIONAL"
    bench.sim.process()
    bench.setpoints(P.Control.ACTIVATE)
    assert bench.board.state == P.State.HOLD
    bench.settle()
    assert [e.code for e in bench.node.emcy.log] == [P.EMCY_NMT_FORCED]


def test_sdo_configuration_takes_effect(bench):
    sdo = bench.node.sdo
    # torque mode with a 10 N m limit: 50 N m asked, 10 applied, the LIMIT bit says so
    sdo[0x2001].raw = int(P.Mode.TORQUE)
    sdo[0x2000][1].raw = 1000
    bench.activate(mode=P.Mode.TORQUE)
    bench.setpoints(P.Control.ACTIVATE, tau=50.0, mode=P.Mode.TORQUE)
    bench.advance(2)
    bench.feedback()
    bench.sync()
    fb = bench.feedback()[-1]
    assert fb["tau"] == pytest.approx(10.0, abs=0.01)
    assert fb["status"] & P.STATUS_LIMIT and fb["status"] & 0x03 == P.State.ACTIVE
    # impedance mode, a range of HOME +- 0.1 rad: a setpoint 0.5 rad beyond is held at the range's end
    bench.setpoints(P.Control.HOLD, mode=P.Mode.TORQUE)
    bench.setpoints(0, mode=P.Mode.TORQUE)                   # DISABLED: the configuration may change
    sdo[0x2001].raw = int(P.Mode.IMPEDANCE)
    sdo[0x2000][1].raw = 15000
    sdo[0x2000][3].raw = int(round((HOME[J] - 0.1) * 1e4))
    sdo[0x2000][4].raw = int(round((HOME[J] + 0.1) * 1e4))
    bench.setpoints(P.Control.FAULT_RESET | P.Control.ENABLE)
    bench.setpoints(P.Control.ACTIVATE)
    assert bench.board.state == P.State.ACTIVE, (bench.board.state, hex(bench.board.flags))
    for _ in range(100):
        bench.sync()
        bench.setpoints(P.Control.ACTIVATE, q=HOME[J] + 0.5)
        bench.advance(4)
    assert bench.board.state == P.State.ACTIVE
    assert bench.sim.feedback[0][J] == pytest.approx(HOME[J] + 0.1, abs=0.01)


@pytest.mark.parametrize("index, sub, value, code", [(0x2000, 2, 0, 0x06090030), (0x2001, None, 3, 0x06090030),
                                                     (0x6042, None, 2, 0x06090030), (0x2000, 5, 1, 0x06010002)])
def test_sdo_writes_the_board_cannot_honour_are_aborted(bench, index, sub, value, code):
    var = bench.node.sdo[index] if sub is None else bench.node.sdo[index][sub]
    with pytest.raises(canopen.SdoAbortedError) as err:
        var.raw = value
    assert err.value.code == code


def test_no_sdo_in_stopped(bench):
    assert bench.node.sdo[0x1000].raw == 0x198
    bench.node.nmt.state = "STOPPED"
    bench.sim.process()
    bench.node.sdo.RESPONSE_TIMEOUT = 1.0        # waiting for an answer that must not come
    with pytest.raises(canopen.SdoCommunicationError):
        bench.node.sdo[0x1000].raw
    bench.node.sdo.RESPONSE_TIMEOUT = SDO_TIMEOUT
    bench.node.nmt.state = "PRE-OPERATIONAL"
    bench.sim.process()
    assert bench.node.sdo[0x1000].raw == 0x198


def test_reset_communication_and_reset_node_restore_the_defaults(bench):
    sdo = bench.node.sdo
    sdo[0x1017].raw = 50
    sdo[0x2000][2].raw = 30
    bench.node.nmt.state = "RESET COMMUNICATION"
    bench.sim.process()
    assert sdo[0x1017].raw == 20 and bench.board.cfg.heartbeat_ms == 20        # 0x1000-0x1FFF
    assert sdo[0x2000][2].raw == 30 and bench.board.cfg.deadline_ms == 30      # application objects stay
    bench.node.nmt.state = "RESET"
    bench.sim.process()
    assert sdo[0x2000][2].raw == 12 and bench.board.cfg.deadline_ms == 12
    assert sdo[0x2000][1].raw == 0 and not bench.board.cfg.configured          # back to "not configured"
    assert sdo[0x2000][5].raw == NODE
    bench.settle()
    assert bench.heartbeats.count(0) == 2                                     # a boot-up after each reset


def test_error_register_and_error_reset(bench):
    bench.activate()
    bench.net.send_message(P.COB_ESTOP, bytes([P.ESTOP_MAGIC, 0x10]))
    bench.sim.process()
    assert bench.board.state == P.State.HOLD
    assert bench.node.sdo[0x1001].raw == P.ERR_GENERIC
    bench.setpoints(P.Control.ACTIVATE)
    assert bench.board.state == P.State.HOLD                   # the latched E-STOP blocks activation
    bench.setpoints(P.Control.FAULT_RESET)
    assert bench.node.sdo[0x1001].raw == 0
    bench.settle()
    assert [e.code for e in bench.node.emcy.log] == [P.EMCY_GENERIC, P.EMCY_NO_ERROR]
    assert bench.node.emcy.active == []                        # canopen's consumer saw the error reset
    bench.setpoints(P.Control.ACTIVATE)
    assert bench.board.state == P.State.ACTIVE


def test_enable_is_refused_until_configured():
    b = Bench(configure=False)
    try:
        b.node.nmt.state = "OPERATIONAL"
        b.sim.process()
        b.setpoints(P.Control.ENABLE)
        b.setpoints(P.Control.HOLD)
        assert b.board.state == P.State.DISABLED
        b.settle()
        assert [e.code for e in b.node.emcy.log] == [P.EMCY_PARAMETER]      # once, not per frame
    finally:
        b.close()


def test_a_setpoint_frame_of_the_wrong_length_is_dropped_with_an_emcy(bench):
    bench.activate()
    bench.net.send_message(P.COB_SP_POS, b"\x00\x01\x02")
    bench.sim.process()
    bench.settle()
    assert [e.code for e in bench.node.emcy.log] == [P.EMCY_LENGTH]
    assert bench.board.setpoint[0] == pytest.approx(HOME[J], abs=1e-4)       # not applied


def test_the_eds_says_what_the_board_does(bench):
    text = P.EDS_PATH.read_text()
    assert "NrOfRXPDO=0" in text and "NrOfTXPDO=0" in text
    od = canopen.import_od(str(P.EDS_PATH))
    assert not any(0x1400 <= i <= 0x1BFF for i in od)          # so no PDO objects either
    assert 0x6060 not in od and 0x6042 in od                   # CiA 402's mode object is gone, 408's is there
    listed = [line.split("=")[1] for line in text.splitlines() if line[:1].isdigit() and "=0x" in line]
    assert len(listed) == len(set(listed))                     # no object listed twice
    # every object answers over SDO with the EDS default, except what the board sets itself
    for index in od:
        obj = od[index]
        for var in [obj] if isinstance(obj, canopen.objectdictionary.ODVariable) else [obj[s] for s in obj]:
            got = bench.node.sdo.upload(index, var.subindex)
            value = var.decode_raw(got)
            expected = NODE if (index, var.subindex) == (0x2000, 5) else \
                15000 if (index, var.subindex) == (0x2000, 1) else \
                int(LOWER[J] * 1e4) if (index, var.subindex) == (0x2000, 3) else \
                int(UPPER[J] * 1e4) if (index, var.subindex) == (0x2000, 4) else \
                3000 if (index, var.subindex) == (0x2002, 1) else 1000 if (index, var.subindex) == (0x2002, 2) else \
                var.default
            assert value == expected, (hex(index), var.subindex, var.name)
    # the defaults are what the board does: 20 ms heartbeat, a 60 ms consumer for the PC, 12 ms watchdogs
    cfg = bench.board.cfg
    assert od[0x1017].default == cfg.heartbeat_ms == P.HEARTBEAT_MS
    assert od[0x1016][1].default == (P.PC_NODE << 16) | 60 and cfg.consumer_ms == 60
    assert od[0x2000][2].default == cfg.deadline_ms == 12 and od[0x2000][6].default == cfg.sync_timeout_ms == 12


@pytest.mark.parametrize("command", ["RESET", "RESET COMMUNICATION"])
@pytest.mark.parametrize("enabled", ["ACTIVE", "HOLD"])
def test_a_reset_of_an_enabled_board_keeps_it_holding_with_its_configuration(bench, command, enabled):
    """Issue 20 item 4: an NMT reset node from any client left the boards DISABLED with their joint range
    and hold gains erased (the valve at null, the load on the trapped oil, and ENABLE refused). Now the
    communication restarts (boot-up, PRE-OPERATIONAL, 0x1000-0x1FFF defaults) and the device keeps
    holding where it is, with its configuration, latched until FAULT_RESET."""
    bench.node.sdo[0x1017].raw = 50                       # a communication object, written before
    bench.activate()
    if enabled == "HOLD":
        bench.setpoints(P.Control.HOLD)
    q_before = bench.sim.feedback[0][J]
    bench.heartbeats.clear()
    bench.node.nmt.state = command                        # canopen, a second master
    bench.sim.process()
    bench.advance(50)
    b = bench.board
    assert b.state == P.State.HOLD and b.status & P.STATUS_NMT_FORCED
    assert b.hold_q == pytest.approx(q_before, abs=1e-3) and bench.sim.feedback[0][J] == pytest.approx(q_before, abs=2e-3)
    applied = bench.sim._applied_setpoints(bench.now)[:, J]
    assert applied[3] >= 300.0 and applied[4] >= 10.0     # held with the hold gains, not limp
    sdo = bench.node.sdo
    assert sdo[0x2000][1].raw == 15000 and sdo[0x2002][1].raw == 3000 and b.cfg.configured   # kept
    assert sdo[0x1017].raw == 20                          # the communication objects did reset
    bench.settle()
    assert bench.heartbeats[0] == 0                       # boot-up, then PRE-OPERATIONAL heartbeats
    assert [e.code for e in bench.node.emcy.log] == [P.EMCY_NMT_FORCED]
    # latched: OPERATIONAL and ACTIVATE do not release it; FAULT_RESET, then ACTIVATE, does
    bench.node.nmt.state = "OPERATIONAL"
    bench.sim.process()
    bench.setpoints(P.Control.ACTIVATE)
    assert b.state == P.State.HOLD
    bench.setpoints(P.Control.FAULT_RESET | P.Control.HOLD)
    bench.setpoints(P.Control.ACTIVATE)
    assert b.state == P.State.ACTIVE


@pytest.mark.parametrize("index, sub, value", [(0x2000, 1, 100), (0x2000, 3, 0), (0x2002, 1, 1), (0x2001, None, 2),
                                               (0x1016, 1, 0)])
def test_the_configuration_of_an_enabled_board_cannot_be_changed(bench, index, sub, value):
    """An SDO client (anyone: CAN does not say who) cannot lower the torque limit, move the joint range,
    soften the hold gains, switch the mode or disarm the heartbeat consumer under a board that holds or
    drives its joint: aborted with 0x08000022 (not in the present device state), the value unchanged."""
    var = bench.node.sdo[index] if sub is None else bench.node.sdo[index][sub]
    before = var.raw
    bench.activate()
    with pytest.raises(canopen.SdoAbortedError) as err:
        var.raw = value
    assert err.value.code == 0x08000022
    assert var.raw == before
    bench.setpoints(P.Control.HOLD)
    bench.setpoints(0)                                     # DISABLED: now it may
    var.raw = value
    assert var.raw == value

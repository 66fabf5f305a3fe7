"""A test rig for ``hw``: HyQ's 12 simulated boards on four python-can virtual buses, the bus master in
lock-step with them, a second bus client for fault injection, and a decoder of what the master sent
(cantools on the shipped DBC, independent of the struct codec). Imported by the other test_hw_* files.

The master's clock is lock-step with the boards (no test here depends on the machine's speed); the SDO
start-up runs through canopen's notifier threads on the wall clock, so its timeout is generous: on a
loaded machine an answer comes late, never not at all."""
import itertools

import can
import cantools
import numpy as np
import pytest

from actuators.sets import ActuatorSet
from hw import protocol as P
from hw.master import BusMaster
from hw.nodes import JointLoadPlant, SimulatedRobot
from hw.realtime import LockStepClock
from hw.safety import Layout, Limits
from hyq_cosim.cosim.master import joint_infos
from hyq_cosim.robot.description import HOME_POSE as HOME, load_hyq

ROBOT = load_hyq()
JOINTS = joint_infos(ROBOT)
LOWER = np.array([j.lower for j in JOINTS])
UPPER = np.array([j.upper for j in JOINTS])
HOLD_KP, HOLD_KD = 300.0, 10.0          # the test's own hold gains (the robot spec's, not hw's)
KP, KD = np.full(12, HOLD_KP), np.full(12, HOLD_KD)
LIMITS = Limits(LOWER, UPPER, torque=float(ROBOT.joint_effort.max()), hold_kp=HOLD_KP, hold_kd=HOLD_KD)
LAYOUT = Layout(tuple(leg.name.upper() for leg in ROBOT.legs), ("HAA", "HFE", "KFE"))
DB = cantools.database.load_file(str(P.DBC_PATH))
_ids = itertools.count()
SDO_TIMEOUT = 10.0                      # [s] per SDO answer (canopen's default 0.3 s is a wall-clock bet)


def home_setpoints(k=0, fb=None):
    z = np.zeros(12)
    return HOME.copy(), z, z.copy(), KP, KD


class Rig:
    """Boards + master; ``log`` holds (master time, frame) of everything the master sent or received."""

    def __init__(self, start=True, activate=True, actuators="ideal", silent=()):
        k = next(_ids)
        self.channels = [f"hwrig{k}-leg{leg}" for leg in range(4)]
        self.plant = JointLoadPlant(ActuatorSet(actuators, JOINTS), HOME)
        self.robot = SimulatedRobot(self.channels, self.plant, disabled_gains=(HOLD_KP, HOLD_KD))
        self.robot.silent.update(silent)
        self.clients: list[can.BusABC] = []
        buses = [can.Bus(interface="virtual", channel=c, receive_own_messages=False) for c in self.channels]
        nets = [P.canopen_network(interface="virtual", channel=c) for c in self.channels]
        self.clock = LockStepClock(self.robot.run_until)
        self.log: list[tuple[float, can.Message]] = []
        self.master = BusMaster(buses, LIMITS, LAYOUT, clock=self.clock, networks=nets, sdo_timeout=SDO_TIMEOUT,
                                log=lambda msg: self.log.append((self.clock.now(), msg)))
        if start:
            self.master.wait_heartbeats()
            self.master.check_and_configure(P.Mode.IMPEDANCE)
            self.master.enable(activate=activate)

    def client(self, leg: int) -> can.BusABC:
        """A second bus client on a leg's bus (the fault injector); closed with the rig."""
        bus = can.Bus(interface="virtual", channel=self.channels[leg], receive_own_messages=False)
        self.clients.append(bus)
        return bus

    def run(self, cycles, inject=None, setpoints=home_setpoints):
        """master.run with ``inject(k)`` called before the controller of cycle k."""
        def controller(k, fb):
            if inject is not None:
                inject(k)
            return setpoints(k, fb)
        return self.master.run(controller, cycles)

    def sent(self, after: float = -np.inf):
        return [(t, m) for t, m in self.log if not m.is_rx and t >= after]

    def close(self):
        for bus in self.clients:
            bus.shutdown()
        self.master.close()
        self.robot.close()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def decode(msg):
    return DB.get_message_by_frame_id(msg.arbitration_id).name, DB.decode_message(msg.arbitration_id, msg.data)


def assert_safe_after(rig, fault_time, hold_q=None):
    """Every frame the master sent from ``fault_time`` on decodes (cantools, the shipped DBC) to a safe
    hold: setpoint frames command HOLD inside the soft range (at ``hold_q[joint]`` for the joints given)
    with zero velocity and feed-forward and the hold gains; NMT only stops or pre-operational; the first
    frame is a HOLD, sent at the fault's instant."""
    frames = rig.sent(fault_time)
    assert frames, "nothing sent after the fault"
    first_name, first = decode(frames[0][1])
    assert first_name == "SP_POS" and first["control"] == P.Control.HOLD, (first_name, first)
    assert frames[0][0] == pytest.approx(fault_time)        # in the same instant of master time
    seen = set()
    for _, msg in frames:
        name, v = decode(msg)
        seen.add(name)
        leg = msg.channel
        j = slice(3 * leg, 3 * leg + 3)
        if name == "SP_POS":
            q = np.array([v["q_d_haa"], v["q_d_hfe"], v["q_d_kfe"]])
            assert v["control"] == P.Control.HOLD
            assert np.all(q >= LOWER[j] + LIMITS.soft_margin - 1e-4) and np.all(q <= UPPER[j] - LIMITS.soft_margin + 1e-4)
            for joint, value in (hold_q or {}).items():
                if joint // 3 == leg:
                    assert q[joint % 3] == pytest.approx(value, abs=1e-4)
        elif name == "SP_TAU":
            assert v["control"] == P.Control.HOLD
            assert [v["tau_haa"], v["tau_hfe"], v["tau_kfe"]] == [0, 0, 0]
        elif name == "SP_VEL":
            assert [v["qd_d_haa"], v["qd_d_hfe"], v["qd_d_kfe"]] == [0, 0, 0]
        elif name == "SP_KP":
            assert [v["kp_haa"], v["kp_hfe"], v["kp_kfe"]] == pytest.approx([HOLD_KP] * 3)
        elif name == "SP_KD":
            assert [v["kd_haa"], v["kd_hfe"], v["kd_kfe"]] == pytest.approx([HOLD_KD] * 3)
        elif name == "NMT":
            assert v["command"] in (P.NMT.PRE_OPERATIONAL, P.NMT.STOP)
        else:
            assert name in ("SYNC", "HEARTBEAT_PC", "ESTOP"), name
    assert {"SP_POS", "SP_TAU", "SP_VEL", "SP_KP", "SP_KD", "NMT"} <= seen
    return frames


def assert_boards_hold(rig):
    states = [(b.leg, b.node, b.state.name) for b in rig.robot.all_boards()]
    assert all(s == "HOLD" for _, _, s in states), states


def test_the_rig_logs_every_frame_and_decodes_them_like_the_master(rig):
    """What every other hw test relies on: the rig's log holds each frame the master counted, in both
    directions, and its cantools decoder (the shipped DBC) reads the feedback the master's struct codec
    read. Catches a log callback that misses one direction or a decoder that disagrees with the codec."""
    rig.log.clear()
    sent_before, received_before = rig.master.frames_sent, rig.master.frames_received
    report = rig.run(10, setpoints=lambda k, fb: (HOME + 0.01, np.zeros(12), np.zeros(12), KP, KD))
    assert report.reason == "completed"
    sent = [m for _, m in rig.log if not m.is_rx]
    received = [m for _, m in rig.log if m.is_rx]
    assert len(sent) == rig.master.frames_sent - sent_before and sent
    assert len(received) == rig.master.frames_received - received_before and received
    last_fb = {}
    for t, m in rig.log:
        if m.is_rx and P.COB_FB < m.arbitration_id <= P.COB_FB + 3:
            last_fb[(m.channel, m.arbitration_id - P.COB_FB)] = decode(m)[1]
    assert len(last_fb) == 12
    for (leg, node), v in last_fb.items():
        assert v["q"] == pytest.approx(rig.master.fb.q[3 * leg + node - 1], abs=1e-9)

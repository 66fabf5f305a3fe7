"""Simulated joint boards behind python-can buses: the board side of the protocol, as a specification.

Each board follows NMT, the control word (DISABLED -> HOLD -> ACTIVE, FAULT), applies the packed leg
setpoints and answers SYNC with its feedback; its SDO server is a canopen ``LocalNode`` on the shipped
EDS. Watchdogs on the node side: no setpoint for ``deadline`` cycles, or no PC heartbeat for 30 ms,
sends the board to HOLD and an EMCY. An E-STOP frame or NMT stop holds every board. The IMU bridge
(roll, pitch and their rates, 250 Hz on leg 0's bus) is simulated here too.

The physics behind the boards is a plant stepped once per SYNC in simulated time (lock-step), so tests
do not depend on this machine's timing: :class:`JointLoadPlant` (the actuator FMUs against simple joint
inertias) or, for rehearsals, the co-simulated robot (``hyq_cosim.trial``).
"""
from __future__ import annotations

import can
import numpy as np

from . import protocol as P

EMCY_RPDO_TIMEOUT, EMCY_HEARTBEAT, EMCY_ESTOP = 0x8250, 0x8130, 0x1000


class JointLoadPlant:
    """12 joints: the actuator set's chains driving inertias (0.05 kg m^2, 1 N m s/rad), 1 ms steps.
    Its "trunk" is level and at rest (the IMU bridge reports zeros)."""

    def __init__(self, actuator_set, q0: np.ndarray, inertia: float = 0.05, damping: float = 1.0):
        self.acts, self.q, self.qd = actuator_set, np.array(q0, float), np.zeros(12)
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


class Board:
    def __init__(self, leg: int, node: int, q_hold: float):
        self.leg, self.node, self.joint = leg, node, 3 * leg + node - 1
        self.nmt = P.NMTState.PRE_OPERATIONAL
        self.state = P.State.DISABLED
        self.flags = 0
        self.counter_echo = 0
        self.last_setpoint_cycle = 0
        self.setpoint = np.array([q_hold, 0.0, 0.0, 0.0, 0.0])   # q_d, qd_d, tau_ff, kp, kd
        self.hold = np.array([q_hold, 0.0, 0.0, 300.0, 10.0])
        self.mode = P.Mode.IMPEDANCE
        self.deadline = 12

    @property
    def status(self) -> int:
        return int(self.state) | self.flags

    def control(self, word: int, q_now: float) -> None:
        if self.state == P.State.FAULT:
            if word & P.Control.FAULT_RESET:
                self.state, self.flags = P.State.DISABLED, 0
            return
        if word & P.Control.HOLD:
            self.enter_hold(q_now)
        elif word == 0:
            self.state = P.State.DISABLED
        elif self.state == P.State.DISABLED and word & P.Control.ENABLE:
            self.enter_hold(q_now)
        elif self.state == P.State.HOLD and word & P.Control.ACTIVATE and not self.flags:
            self.state = P.State.ACTIVE

    def enter_hold(self, q_now: float) -> None:
        if self.state != P.State.HOLD:
            self.hold[0] = q_now
            self.hold[3:] = np.maximum(self.setpoint[3:], [300.0, 10.0])
        self.state = P.State.HOLD


class SimulatedRobot:
    """The 12 boards of HyQ on four python-can buses, and the plant behind them."""

    def __init__(self, channels: list[str], plant, interface: str = "virtual", eds=P.EDS_PATH):
        import canopen

        self.plant = plant
        q0 = np.array(plant.q, float)
        self.buses = [can.Bus(interface=interface, channel=ch, receive_own_messages=False) for ch in channels]
        self.boards = [[Board(leg, n, q0[3 * leg + n - 1]) for n in (1, 2, 3)] for leg in range(4)]
        self.networks = []
        for leg, ch in enumerate(channels):
            net = P.canopen_network(interface=interface, channel=ch)
            for n in (1, 2, 3):
                node = canopen.LocalNode(n, str(eds))
                node.sdo[0x2000][5].raw = n
                net.add_node(node)
            self.networks.append(net)
        self.cycle = 0
        self.syncs = 0
        self.last_master_heartbeat = 0
        self.feedback = (q0, np.zeros(12), np.zeros(12), np.zeros(12), np.zeros(12), np.zeros(12))
        self.silent: set[tuple[int, int]] = set()      # fault injection: boards that no longer answer
        self.stale: set[tuple[int, int]] = set()       # boards whose counter echo freezes
        self.mute_heartbeat: set[tuple[int, int]] = set()
        self.imu_silent = False
        self.corrupt: dict[tuple[int, int], float] = {}

    def local_node(self, leg: int, node: int):
        return self.networks[leg][node]

    # ---- frames --------------------------------------------------------------------------------
    def process(self) -> None:
        """Handle every frame that arrived; on the cycle's SYNC (all four buses) step the plant and answer."""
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
        if cid == P.COB_NMT:
            cmd, target = data[0], data[1]
            for b in boards:
                if target in (0, b.node):
                    if cmd == P.NMT.START:
                        b.nmt = P.NMTState.OPERATIONAL
                    elif cmd == P.NMT.STOP:
                        b.nmt = P.NMTState.STOPPED
                        b.enter_hold(q_now[b.joint])
                    elif cmd == P.NMT.PRE_OPERATIONAL:
                        b.nmt = P.NMTState.PRE_OPERATIONAL
                    elif cmd == P.NMT.RESET:
                        b.nmt, b.state, b.flags = P.NMTState.PRE_OPERATIONAL, P.State.DISABLED, 0
        elif cid == P.COB_ESTOP and data[:1] == bytes([P.ESTOP_MAGIC]):
            for legs in self.boards:
                for b in legs:
                    if b.state == P.State.ACTIVE:
                        b.enter_hold(q_now[b.joint])
                        self._emcy(b, EMCY_ESTOP, 1)
        elif cid == P.COB_HEARTBEAT + P.PC_NODE:
            self.last_master_heartbeat = self.cycle
        elif cid == P.COB_SYNC:
            self.syncs += 1
            if self.syncs % 4 == 0:
                self._sync()
        elif cid in (P.COB_SP_POS, P.COB_SP_VEL, P.COB_SP_TAU, P.COB_SP_KP, P.COB_SP_KD):
            name = {P.COB_SP_POS: "SP_POS", P.COB_SP_VEL: "SP_VEL", P.COB_SP_TAU: "SP_TAU",
                    P.COB_SP_KP: "SP_KP", P.COB_SP_KD: "SP_KD"}[cid]
            values = P.unpack(name, data)
            for k, b in enumerate(boards):
                if b.nmt != P.NMTState.OPERATIONAL:
                    continue
                slot = {"SP_POS": 0, "SP_VEL": 1, "SP_TAU": 2, "SP_KP": 3, "SP_KD": 4}[name]
                b.setpoint[slot] = values[k]
                if name in ("SP_POS", "SP_TAU"):
                    if (b.leg, b.node) not in self.stale:
                        b.counter_echo = int(values[3])
                    b.last_setpoint_cycle = self.cycle
                    b.control(int(values[4]), q_now[b.joint])

    def _emcy(self, b: Board, code: int, cause: int) -> None:
        if (b.leg, b.node) in self.silent:
            return
        self.buses[b.leg].send(can.Message(arbitration_id=P.COB_EMCY + b.node, data=P.emcy_payload(code, 1, cause),
                                           is_extended_id=False))

    def _sync(self) -> None:
        self.cycle += 1
        q_now = self.feedback[0]
        sp = np.zeros((5, 12))
        for legs in self.boards:
            for b in legs:
                if b.state == P.State.ACTIVE and b.nmt == P.NMTState.OPERATIONAL:
                    if self.cycle - b.last_setpoint_cycle > b.deadline:
                        b.enter_hold(q_now[b.joint])
                        b.flags |= P.STATUS_RPDO_TIMEOUT
                        self._emcy(b, EMCY_RPDO_TIMEOUT, 2)
                    elif self.cycle - self.last_master_heartbeat > 3 * P.HEARTBEAT_EVERY:
                        b.enter_hold(q_now[b.joint])
                        b.flags |= P.STATUS_MASTER_LOST
                        self._emcy(b, EMCY_HEARTBEAT, 3)
                sp[:, b.joint] = b.setpoint if b.state == P.State.ACTIVE else b.hold
        self.feedback = tuple(np.array(a, float) for a in self.plant.step(*sp))
        q, qd, tau, pa, pb, xv = self.feedback
        if self.cycle % P.IMU_EVERY == 0 and not self.imu_silent:     # the IMU bridge on leg 0's bus
            self.buses[0].send(can.Message(arbitration_id=P.COB_IMU, data=P.pack("IMU", self.plant.imu()),
                                           is_extended_id=False))
        for legs in self.boards:
            for b in legs:
                key = (b.leg, b.node)
                if key in self.silent or b.nmt == P.NMTState.BOOT:
                    continue
                bus = self.buses[b.leg]
                if b.nmt == P.NMTState.OPERATIONAL:
                    j = b.joint
                    qj = q[j] + self.corrupt.get(key, 0.0)
                    bus.send(can.Message(arbitration_id=P.frame_id("FB", b.node), is_extended_id=False,
                                         data=P.pack("FB", [qj, qd[j], tau[j], b.counter_echo, b.status])))
                    if self.cycle % P.HYDRAULIC_EVERY == 0:
                        bus.send(can.Message(arbitration_id=P.frame_id("FB_HYD", b.node), is_extended_id=False,
                                             data=P.pack("FB_HYD", [np.nan_to_num(pa[j]), np.nan_to_num(pb[j]),
                                                                    np.nan_to_num(xv[j]), 0])))
                if self.cycle % P.HEARTBEAT_EVERY == 0 and key not in self.mute_heartbeat:
                    bus.send(can.Message(arbitration_id=P.COB_HEARTBEAT + b.node, data=bytes([int(b.nmt)]),
                                         is_extended_id=False))

    def close(self) -> None:
        P.close_all(self.networks, self.buses)

"""The CAN protocol between the PC and HyQ's 12 joint boards: one classic CAN bus per leg, 1 Mbit/s.

CANopen framing where it fits (node id = 1 + joint index on its leg: HAA 1, HFE 2, KFE 3; the PC is
node 0x7F). The cycle is the controller's period, 4 ms (250 Hz): the PC sends SYNC, every board answers
with its feedback sampled at the SYNC, the PC runs the controller and sends the leg's setpoints. The
boards close the joint loop at 1 kHz on their own clock and extrapolate the setpoints in between
(``hw.nodes``), so the PC needs no 1 kHz cycle.

| frame | COB-ID | sender -> receiver | when (window of the 4 ms cycle) | payload (little endian) |
|---|---|---|---|---|
| NMT | 0x000 | PC -> all | event (start-up, shutdown) | command, node (0 = all) |
| E-STOP | 0x001 | any -> all | event; any frame on this ID is an E-STOP | magic 0xE5, source node |
| SYNC | 0x080 | PC -> all | every cycle, window 0 | none |
| EMCY | 0x080 + node | board | event | error code u16, error register u8, cause u8, 4 spare |
| FB | 0x180 + node | board -> PC | answers SYNC, window 0 | q (i16, 1e-4 rad), qd (i16, 1e-3 rad/s), tau (i16, 1e-2 N m), counter echo u8, status word u8 |
| IMU | 0x390 | IMU bridge -> PC (leg 0 bus only) | answers SYNC, window 0 | roll, pitch (i16, 1e-4 rad), roll and pitch rates (i16, 1e-3 rad/s) |
| SP_POS | 0x210 | PC -> leg | every cycle, windows 1-2 (started by 2.3 ms) | q_d x3 (i16, 1e-4 rad), counter u8, control word u8 |
| SP_VEL | 0x220 | PC -> leg | every cycle, windows 1-2 (started by 2.3 ms) | qd_d x3 (i16, 1e-3 rad/s), mode u8, spare |
| SP_TAU | 0x230 | PC -> leg | every cycle, windows 1-2 (started by 2.3 ms) | tau_ff / tau_ref x3 (i16, 1e-2 N m), counter u8, control u8 |
| SP_KP | 0x240 | PC -> leg | every cycle, windows 1-2 (started by 2.3 ms) | kp x3 (u16, 0.1 N m/rad) |
| SP_KD | 0x250 | PC -> leg | every cycle, windows 1-2 (started by 2.3 ms) | kd x3 (u16, 0.01 N m s/rad) |
| heartbeat | 0x700 + 0x7F | PC | every 20 ms, window 0 (with SYNC) | NMT state u8 |
| FB_HYD | 0x280 + node | board -> PC | every 5th SYNC, 3 ms after it (window 3) | p_A, p_B (u16, 1 kPa), spool xv (i16, 1e-4), error u16 |
| heartbeat | 0x700 + node | board | every 20 ms of the board's clock (any window) | NMT state u8 (0 = boot-up) |
| SDO | 0x580/0x600 + node | | start-up only | CANopen expedited SDO (object dictionary: hyq_joint_board.eds) |

Setpoints are packed per leg (the three boards of a leg each read their slot), feedback per board. The
device control and status words follow CiA 408 (fluid-power valves) in spirit: states DISABLED, HOLD
(valve to null, position held), ACTIVE, FAULT. The struct codec below is the cyclic path; the shipped
DBC (``hyq_can.dbc``, generated from the same table) lets any CAN tool decode a log, and
:func:`check_bus_schedule` checks every 1 ms window of this schedule with worst-case bit stuffing.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
DBC_PATH = HERE / "hyq_can.dbc"
EDS_PATH = HERE / "hyq_joint_board.eds"
PC_NODE = 0x7F
JOINTS_PER_LEG = 3
BOARD_NODES = (1, 2, 3)

COB_NMT, COB_ESTOP, COB_SYNC, COB_EMCY = 0x000, 0x001, 0x080, 0x080
COB_SP_POS, COB_SP_VEL, COB_SP_TAU, COB_SP_KP, COB_SP_KD = 0x210, 0x220, 0x230, 0x240, 0x250
COB_FB, COB_FB_HYD, COB_HEARTBEAT, COB_IMU = 0x180, 0x280, 0x700, 0x390
COB_SDO_TX, COB_SDO_RX = 0x580, 0x600
ESTOP_MAGIC = 0xE5

# The cyclic schedule (see the module docstring and check_bus_schedule).
CYCLE_PERIOD = 4e-3            # SYNC, feedback, IMU and setpoints [s] (the controller's 250 Hz)
BOARD_TICK = 1e-3              # the boards' local joint loop [s]
FEEDBACK_WINDOW = 1e-3         # the PC collects the SYNC's answers this long after it, then sends setpoints
SETPOINT_DEADLINE = 2.3e-3     # setpoints not started by then are not sent: the five frames (0.64 ms at
                               # 1 Mbit/s, worst-case stuffing) must end in window 2; window 3 is FB_HYD's
HYDRAULIC_EVERY = 5            # FB_HYD on every 5th SYNC (50 Hz) ...
HYDRAULIC_DELAY_MS = 3         # ... 3 ms after it
HEARTBEAT_MS = 20              # producer heartbeat of the boards and the PC [ms]
PC_HEARTBEAT_WINDOW = 0        # the PC sends its heartbeat with SYNC, in window 0


class NMT(IntEnum):
    START = 0x01
    STOP = 0x02
    PRE_OPERATIONAL = 0x80
    RESET = 0x81                 # reset node: every object back to its default, then boot-up
    RESET_COMMUNICATION = 0x82   # reset communication: objects 0x1000-0x1FFF back to their defaults


class NMTState(IntEnum):
    BOOT = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


class State(IntEnum):
    """Device state (status word bits 0-1)."""
    DISABLED = 0
    HOLD = 1
    ACTIVE = 2
    FAULT = 3


class Control(IntEnum):
    """Control word bits."""
    ENABLE = 0x01        # DISABLED -> HOLD
    ACTIVATE = 0x02      # HOLD -> ACTIVE
    HOLD = 0x04          # any -> HOLD
    FAULT_RESET = 0x80   # FAULT -> DISABLED


class Mode(IntEnum):
    """Joint control mode (object 0x2001; also carried in SP_VEL's mode byte)."""
    IMPEDANCE = 1
    TORQUE = 2


# status word bits 2..7
STATUS_NMT_FORCED = 0x04     # an NMT command took an enabled board out of OPERATIONAL or reset it: held
STATUS_FAULT = 0x08
STATUS_RPDO_TIMEOUT = 0x10
STATUS_MASTER_LOST = 0x20
STATUS_LIMIT = 0x40          # a setpoint was clamped to the configured joint range or torque limit
STATUS_SYNC_LOST = 0x80

# EMCY error codes (CiA 301 table 21 where one fits) and the error-register bits they set (0x1001)
EMCY_NO_ERROR = 0x0000         # error reset
EMCY_GENERIC = 0x1000          # E-STOP received
EMCY_HEARTBEAT = 0x8130        # the PC's heartbeat was lost
EMCY_COMMUNICATION = 0x8100    # SYNC lost
EMCY_PROTOCOL = 0x8200         # a setpoint frame disagrees with the configuration (mode byte)
EMCY_LENGTH = 0x8210           # a setpoint frame with the wrong length was not processed
EMCY_RPDO_TIMEOUT = 0x8250     # setpoint deadline missed
EMCY_PARAMETER = 0x6320        # ENABLE refused: joint range or hold gains not configured
EMCY_NMT_FORCED = 0xFF01       # device specific: NMT stop, pre-operational or a reset while enabled (held)
ERR_GENERIC, ERR_COMMUNICATION, ERR_MANUFACTURER = 0x01, 0x10, 0x80


@dataclass(frozen=True)
class Field:
    name: str
    fmt: str        # struct code
    scale: float    # physical = raw * scale
    unit: str = ""

    @property
    def limits(self) -> tuple[float, float]:
        lo, hi = {"h": (-32768, 32767), "H": (0, 65535), "B": (0, 255)}[self.fmt]
        return lo * self.scale, hi * self.scale


def _triple(prefix: str, fmt: str, scale: float, unit: str) -> list[Field]:
    return [Field(f"{prefix}_{k}", fmt, scale, unit) for k in ("haa", "hfe", "kfe")]


# The single source of the cyclic frames: the struct codec and the DBC are made from it.
FRAMES: dict[str, tuple[int, list[Field]]] = {
    "SP_POS": (COB_SP_POS, _triple("q_d", "h", 1e-4, "rad") + [Field("counter", "B", 1), Field("control", "B", 1)]),
    "SP_VEL": (COB_SP_VEL, _triple("qd_d", "h", 1e-3, "rad/s") + [Field("mode", "B", 1), Field("spare", "B", 1)]),
    "SP_TAU": (COB_SP_TAU, _triple("tau", "h", 1e-2, "N.m") + [Field("counter", "B", 1), Field("control", "B", 1)]),
    "SP_KP": (COB_SP_KP, _triple("kp", "H", 0.1, "N.m/rad")),
    "SP_KD": (COB_SP_KD, _triple("kd", "H", 0.01, "N.m.s/rad")),
    "FB": (COB_FB, [Field("q", "h", 1e-4, "rad"), Field("qd", "h", 1e-3, "rad/s"), Field("tau", "h", 1e-2, "N.m"),
                    Field("counter", "B", 1), Field("status", "B", 1)]),
    "FB_HYD": (COB_FB_HYD, [Field("p_A", "H", 1e3, "Pa"), Field("p_B", "H", 1e3, "Pa"), Field("xv", "h", 1e-4),
                            Field("error", "H", 1)]),
    "IMU": (COB_IMU, [Field("roll", "h", 1e-4, "rad"), Field("pitch", "h", 1e-4, "rad"),
                      Field("roll_rate", "h", 1e-3, "rad/s"), Field("pitch_rate", "h", 1e-3, "rad/s")]),
}
PER_NODE = {"FB", "FB_HYD"}
_STRUCTS = {name: struct.Struct("<" + "".join(f.fmt for f in fields)) for name, (_, fields) in FRAMES.items()}


def _raw(value: float, f: Field) -> int:
    lo, hi = {"h": (-32768, 32767), "H": (0, 65535), "B": (0, 255)}[f.fmt]
    return int(min(max(round(value / f.scale), lo), hi))


def pack(frame: str, values) -> bytes:
    """Physical values -> payload (saturating at the field's range; the safety supervisor has already
    refused anything out of range, so saturation never changes a checked value)."""
    fields = FRAMES[frame][1]
    return _STRUCTS[frame].pack(*(_raw(v, f) for v, f in zip(values, fields)))


def unpack(frame: str, data: bytes) -> list[float]:
    fields = FRAMES[frame][1]
    return [r * f.scale for r, f in zip(_STRUCTS[frame].unpack(data), fields)]


def frame_id(frame: str, node: int | None = None) -> int:
    cob = FRAMES[frame][0]
    return cob + node if frame in PER_NODE else cob


def nmt_payload(command: NMT, node: int = 0) -> bytes:
    return bytes([int(command), node])


def emcy_payload(code: int, register: int, cause: int) -> bytes:
    return struct.pack("<HBB4x", code, register, cause)


# ---- what the PC accepts from a bus ------------------------------------------------------------------
def expected_frames(leg: int, startup: bool) -> dict[int, int]:
    """COB-ID -> data length of every frame a board (or the IMU bridge) may send on this leg's bus.
    Anything else, or a listed ID with another length, is a fault (another master, a misconfigured
    node, a wrong DBC on a tool). SDO answers belong only to the start-up. The E-STOP ID is absent:
    every frame on it is an E-STOP, whatever its length."""
    frames = {}
    for n in BOARD_NODES:
        frames[COB_FB + n] = _STRUCTS["FB"].size
        frames[COB_FB_HYD + n] = _STRUCTS["FB_HYD"].size
        frames[COB_EMCY + n] = 8
        frames[COB_HEARTBEAT + n] = 1
        if startup:
            frames[COB_SDO_TX + n] = 8
            frames[COB_SDO_RX + n] = 8     # the PC's own SDO client, seen by the PC's raw bus
    if leg == 0:
        frames[COB_IMU] = _STRUCTS["IMU"].size
    return frames


# ---- bus load: average and every 1 ms window ------------------------------------------------------
def frame_bits(data_bytes: int, worst_case_stuffing: bool = True) -> int:
    """Bits of a classic CAN frame with an 11-bit identifier (incl. 3-bit interframe space); bit stuffing
    covers SOF..CRC (34 + 8n bits), worst case one stuff bit per 4 after the first."""
    bits = 47 + 8 * data_bytes
    if worst_case_stuffing:
        bits += (34 + 8 * data_bytes - 1) // 4
    return bits


@dataclass(frozen=True)
class BusLoadConfig:
    """The schedule of one leg's bus. Times in ms; a frame's window is its offset from its cycle's SYNC."""
    bitrate: float = 1e6
    cycle_ms: int = 4                  # SYNC, FB, IMU (and setpoints when setpoint_every = 1)
    setpoint_every: int = 1            # setpoints on every n-th cycle
    setpoint_windows: tuple[int, ...] = (1, 2)   # ms after SYNC: after the feedback window, before the deadline
    hydraulic_every: int = HYDRAULIC_EVERY
    hydraulic_window: int = HYDRAULIC_DELAY_MS
    heartbeat_ms: int = HEARTBEAT_MS
    pc_heartbeat_window: int = PC_HEARTBEAT_WINDOW
    imu: bool = True                   # the IMU bridge shares leg 0's bus (False for the other legs)
    imu_every: int = 1                 # IMU on every n-th cycle
    boards: int = JOINTS_PER_LEG
    torque_mode: bool = False          # SP_TAU only
    event_reserve: int = 1             # 8-byte event frames (EMCY, E-STOP) reserved in every window
    limit: float = 0.70                # average load
    window_ms: int = 1

    def scheduled(self, setpoint_window: int | None = None) -> list[tuple[str, int, int, int, int]]:
        """(frame, data bytes, count, period ms, offset ms) of every frame whose time the PC sets, with the
        setpoints in ``setpoint_window`` (default: the first allowed)."""
        if setpoint_window is None:
            setpoint_window = self.setpoint_windows[0]
        setpoints = ("SP_TAU",) if self.torque_mode else ("SP_POS", "SP_VEL", "SP_TAU", "SP_KP", "SP_KD")
        c = self.cycle_ms
        rows = [("SYNC", 0, 1, c, 0), ("FB", _STRUCTS["FB"].size, self.boards, c, 0),
                ("FB_HYD", _STRUCTS["FB_HYD"].size, self.boards, c * self.hydraulic_every, self.hydraulic_window),
                ("HEARTBEAT_PC", 1, 1, self.heartbeat_ms, self.pc_heartbeat_window)]
        rows += [(f, _STRUCTS[f].size, 1, c * self.setpoint_every, setpoint_window) for f in setpoints]
        if self.imu:
            rows.append(("IMU", _STRUCTS["IMU"].size, 1, c * self.imu_every, 0))
        return rows

    def unscheduled(self) -> list[tuple[str, int, int]]:
        """(frame, data bytes, count) of frames that may fall in any window: the boards' heartbeats run on
        their own clocks, events come when they come. Reserved in full in every window."""
        return [("HEARTBEAT_BOARD", 1, self.boards), ("EVENT", 8, self.event_reserve)]


def _hyperperiod(cfg: BusLoadConfig) -> int:
    periods = [row[3] for row in cfg.scheduled()] + [cfg.window_ms]
    return math.lcm(*periods)


def window_loads(cfg: BusLoadConfig, worst_case_stuffing: bool = True) -> np.ndarray:
    """Bits in every ``window_ms`` window of one hyperperiod of the schedule: the scheduled frames of the
    window plus the unscheduled reserve; the setpoints may go out in any of their allowed windows, so
    each window takes the worst of those placements."""
    n = _hyperperiod(cfg) // cfg.window_ms
    worst = np.zeros(n)
    for placement in cfg.setpoint_windows:
        if placement >= cfg.cycle_ms * cfg.setpoint_every:
            raise ValueError(f"setpoint window {placement} ms is beyond the {cfg.cycle_ms * cfg.setpoint_every} ms "
                             "setpoint period")
        bits = np.zeros(n)
        for name, size, count, period, offset in cfg.scheduled(placement):
            for t in range(offset % period, n * cfg.window_ms, period):
                bits[t // cfg.window_ms] += count * frame_bits(size, worst_case_stuffing)
        worst = np.maximum(worst, bits)
    return worst + sum(count * frame_bits(size, worst_case_stuffing) for _, size, count in cfg.unscheduled())


def bus_load(cfg: BusLoadConfig, worst_case_stuffing: bool = True) -> dict:
    """Average bus load of one leg's bus (fraction of the bit rate) and its parts in bit/s (the scheduled
    frames and the boards' heartbeats; the event reserve is not part of the average)."""
    parts: dict[str, float] = {}
    for name, size, count, period, _ in cfg.scheduled():
        key = "setpoints" if name.startswith("SP_") else name
        parts[key] = parts.get(key, 0.0) + count * frame_bits(size, worst_case_stuffing) * 1e3 / period
    parts["HEARTBEAT_BOARD"] = cfg.boards * frame_bits(1, worst_case_stuffing) * 1e3 / cfg.heartbeat_ms
    total = sum(parts.values())
    return {"load": total / cfg.bitrate, "bits_per_second": total, "parts": parts}


class BusLoadError(ValueError):
    """A bus schedule above the load limit or with an overfull window."""


def check_bus_schedule(cfg: BusLoadConfig) -> dict:
    """Refuse a schedule whose average load exceeds ``cfg.limit`` or in which any window holds more bits
    (worst-case stuffing, unscheduled reserve included) than the window lasts bit-times."""
    result = bus_load(cfg, True)
    if result["load"] > cfg.limit:
        raise BusLoadError(f"bus load {100 * result['load']:.1f} % (worst-case bit stuffing) exceeds the limit "
                           f"{100 * cfg.limit:.0f} %: lower the rates or use one bus per leg at 1 Mbit/s "
                           f"(parts, bit/s: { {k: round(v) for k, v in result['parts'].items()} })")
    capacity = cfg.bitrate * cfg.window_ms * 1e-3
    loads = window_loads(cfg, True)
    over = np.flatnonzero(loads > capacity)
    if over.size:
        w = int(over[0])
        raise BusLoadError(f"{over.size} of {loads.size} {cfg.window_ms} ms windows exceed {capacity:.0f} bit-times "
                           f"(worst-case stuffing); the first, window {w} ({w * cfg.window_ms} ms into the "
                           f"{_hyperperiod(cfg)} ms schedule), holds {loads[w]:.0f}: move frames to other windows")
    return {**result, "window_bits_max": float(loads.max()), "window_capacity": capacity,
            "windows": loads.size}


check_bus_load = check_bus_schedule     # the name the trial command used


# ---- DBC -------------------------------------------------------------------------------------------
DBC_NODES = {"PC": "the PC (CANopen node 0x7F): SYNC, NMT, setpoints, heartbeat, SDO client",
             "BOARD_1": "HAA joint board (node 1)", "BOARD_2": "HFE joint board (node 2)",
             "BOARD_3": "KFE joint board (node 3)", "IMU_BRIDGE": "the trunk IMU bridge (leg 0's bus only)"}
_BOARDS = [f"BOARD_{n}" for n in BOARD_NODES]


def dbc_database():
    """A cantools database of every frame on a leg bus (one DBC for all four buses; per-node frames for
    nodes 1-3) with its sender and receivers: the cyclic frames and the NMT, SYNC, E-STOP, EMCY, SDO and
    heartbeat frames."""
    from cantools.database import Database, Message, Signal
    from cantools.database.can import Node
    from cantools.database.conversion import BaseConversion

    messages = []

    def signals_of(fields, receivers):
        out, start = [], 0
        for f in fields:
            length = struct.calcsize(f.fmt) * 8
            lo, hi = f.limits
            out.append(Signal(f.name, start, length, "little_endian", f.fmt == "h",
                              conversion=BaseConversion.factory(scale=f.scale, offset=0),
                              minimum=lo, maximum=hi, unit=f.unit or None, receivers=list(receivers)))
            start += length
        return out, start // 8

    for name, (cob, fields) in FRAMES.items():
        if name in PER_NODE:                                     # FB, FB_HYD: board n -> PC
            for n in BOARD_NODES:
                sig, size = signals_of(fields, ["PC"])
                messages.append(Message(cob + n, f"{name}_N{n}", size, sig, senders=[f"BOARD_{n}"]))
        elif name == "IMU":
            sig, size = signals_of(fields, ["PC"])
            messages.append(Message(cob, name, size, sig, senders=["IMU_BRIDGE"]))
        else:                                                    # setpoints: PC -> the leg's boards
            sig, size = signals_of(fields, _BOARDS)
            messages.append(Message(cob, name, size, sig, senders=["PC"]))

    def simple(can_id, name, fields, senders, receivers):
        signals, start = [], 0
        for fname, length in fields:
            signals.append(Signal(fname, start, length, "little_endian", False, receivers=list(receivers)))
            start += length
        return Message(can_id, name, start // 8, signals, senders=list(senders))

    everyone = ["PC", *_BOARDS, "IMU_BRIDGE"]
    messages += [simple(COB_NMT, "NMT", [("command", 8), ("node", 8)], ["PC"], _BOARDS),
                 simple(COB_ESTOP, "ESTOP", [("magic", 8), ("source", 8)], everyone, everyone),
                 simple(COB_SYNC, "SYNC", [], ["PC"], [*_BOARDS, "IMU_BRIDGE"]),
                 simple(COB_HEARTBEAT + PC_NODE, "HEARTBEAT_PC", [("nmt_state", 8)], ["PC"], _BOARDS)]
    sdo = [("command", 8), ("index", 16), ("subindex", 8), ("data", 32)]
    for n in BOARD_NODES:
        board = f"BOARD_{n}"
        messages += [simple(COB_SDO_TX + n, f"SDO_TX_N{n}", sdo, [board], ["PC"]),
                     simple(COB_SDO_RX + n, f"SDO_RX_N{n}", sdo, ["PC"], [board]),
                     simple(COB_EMCY + n, f"EMCY_N{n}", [("error_code", 16), ("error_register", 8), ("cause", 8),
                                                         ("reserved", 32)], [board], ["PC"]),
                     simple(COB_HEARTBEAT + n, f"HEARTBEAT_N{n}", [("nmt_state", 8)], [board], ["PC"])]
    nodes = [Node(name, comment) for name, comment in DBC_NODES.items()]
    return Database(messages, nodes=nodes)


def write_dbc(path: Path = DBC_PATH) -> Path:
    Path(path).write_text(dbc_database().as_dbc_string())
    return Path(path)



def canopen_network(**bus_kwargs):
    """A connected canopen Network whose notifier polls every 50 ms (so it also stops within 50 ms)."""
    import canopen
    net = canopen.Network()
    net.NOTIFIER_CYCLE = 0.05
    net.connect(receive_own_messages=False, **bus_kwargs)
    return net


def close_all(networks=(), buses=()) -> None:
    """Disconnect canopen networks and shut python-can buses down (in that order)."""
    for net in networks:
        net.disconnect()
    for bus in buses:
        bus.shutdown()

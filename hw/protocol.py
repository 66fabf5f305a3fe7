"""The CAN protocol between the PC and HyQ's 12 joint boards: one classic CAN bus per leg, 1 Mbit/s.

CANopen framing where it fits (node id = 1 + joint index on its leg: HAA 1, HFE 2, KFE 3; the PC is
node 0x7F):

| frame | COB-ID | dir | rate | payload (little endian) |
|---|---|---|---|---|
| NMT | 0x000 | PC -> all | event | command, node (0 = all) |
| E-STOP | 0x001 | any -> all | event | magic 0xE5, source node |
| SYNC | 0x080 | PC -> all | cycle (1 kHz) | none |
| EMCY | 0x080 + node | board | event | error code u16, error register u8, cause u8 |
| SP_POS | 0x210 | PC -> leg | 250 Hz | q_d x3 (i16, 1e-4 rad), counter u8, control word u8 |
| SP_VEL | 0x220 | PC -> leg | 250 Hz | qd_d x3 (i16, 1e-3 rad/s), mode u8, spare |
| SP_TAU | 0x230 | PC -> leg | 250 Hz (1 kHz in torque mode) | tau_ff / tau_ref x3 (i16, 1e-2 N m), counter u8, control u8 |
| SP_KP | 0x240 | PC -> leg | 250 Hz | kp x3 (u16, 0.1 N m/rad) |
| SP_KD | 0x250 | PC -> leg | 250 Hz | kd x3 (u16, 0.01 N m s/rad) |
| FB | 0x180 + node | board | cycle (1 kHz) | q (i16, 1e-4 rad), qd (i16, 1e-3 rad/s), tau (i16, 1e-2 N m), counter echo u8, status word u8 |
| FB_HYD | 0x280 + node | board | 50 Hz | p_A, p_B (u16, 1 kPa), spool xv (i16, 1e-4), error u16 |
| IMU | 0x390 | IMU bridge -> PC (leg 0 bus) | 250 Hz | roll, pitch (i16, 1e-4 rad), roll and pitch rates (i16, 1e-3 rad/s) |
| heartbeat | 0x700 + node | all | 50 Hz | NMT state u8 |
| SDO | 0x580/0x600 + node | | configuration | CANopen expedited SDO (object dictionary: hyq_joint_board.eds) |

Setpoints are packed per leg (the three boards of a leg each read their slot), feedback per board. The
device control and status words follow CiA 408 (fluid-power valves) in spirit: states DISABLED, HOLD
(valve to null, position held), ACTIVE, FAULT. The struct codec below is the 1 kHz path; the shipped DBC
(``hyq_can.dbc``, generated from the same table) lets any CAN tool decode a log.
"""
from __future__ import annotations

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

COB_NMT, COB_ESTOP, COB_SYNC, COB_EMCY = 0x000, 0x001, 0x080, 0x080
COB_SP_POS, COB_SP_VEL, COB_SP_TAU, COB_SP_KP, COB_SP_KD = 0x210, 0x220, 0x230, 0x240, 0x250
COB_FB, COB_FB_HYD, COB_HEARTBEAT, COB_IMU = 0x180, 0x280, 0x700, 0x390
HYDRAULIC_EVERY, HEARTBEAT_EVERY, IMU_EVERY = 20, 20, 4      # in SYNC cycles (1 kHz): 50, 50, 250 Hz
ESTOP_MAGIC = 0xE5


class NMT(IntEnum):
    START = 0x01
    STOP = 0x02
    PRE_OPERATIONAL = 0x80
    RESET = 0x81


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
    IMPEDANCE = 1
    TORQUE = 2
    SPOOL = 3


# status word bits 2..7
STATUS_FAULT = 0x08
STATUS_RPDO_TIMEOUT = 0x10
STATUS_MASTER_LOST = 0x20
STATUS_LIMIT = 0x40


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


# ---- bus load --------------------------------------------------------------------------------------
def frame_bits(data_bytes: int, worst_case_stuffing: bool = True) -> int:
    """Bits of a classic CAN frame with an 11-bit identifier (incl. 3-bit interframe space); bit stuffing
    covers SOF..CRC (34 + 8n bits), worst case one stuff bit per 4 after the first."""
    bits = 47 + 8 * data_bytes
    if worst_case_stuffing:
        bits += (34 + 8 * data_bytes - 1) // 4
    return bits


@dataclass(frozen=True)
class BusLoadConfig:
    bitrate: float = 1e6
    cycle_rate: float = 1000.0         # SYNC and board feedback [Hz]
    setpoint_rate: float = 250.0       # whole-body controller [Hz]
    hydraulic_feedback_rate: float = 50.0
    heartbeat_rate: float = 50.0
    imu_rate: float = 250.0            # the IMU bridge shares leg 0's bus (0 for the other legs)
    boards: int = JOINTS_PER_LEG
    torque_mode: bool = False          # SP_TAU at the cycle rate, no POS/VEL/KP/KD frames
    limit: float = 0.70


def bus_load(cfg: BusLoadConfig, worst_case_stuffing: bool = True) -> dict:
    """Bus load of one leg's bus (fraction of the bit rate) and its parts, in bits per second."""
    def bits(frame):
        return frame_bits(_STRUCTS[frame].size, worst_case_stuffing)

    parts = {"SYNC": cfg.cycle_rate * frame_bits(0, worst_case_stuffing),
             "FB": cfg.cycle_rate * cfg.boards * bits("FB"),
             "FB_HYD": cfg.hydraulic_feedback_rate * cfg.boards * bits("FB_HYD"),
             "heartbeat": cfg.heartbeat_rate * (cfg.boards + 1) * frame_bits(1, worst_case_stuffing),
             "IMU": cfg.imu_rate * bits("IMU")}
    if cfg.torque_mode:
        parts["setpoints"] = cfg.cycle_rate * bits("SP_TAU")
    else:
        parts["setpoints"] = cfg.setpoint_rate * sum(bits(f) for f in ("SP_POS", "SP_VEL", "SP_TAU", "SP_KP", "SP_KD"))
    total = sum(parts.values())
    return {"load": total / cfg.bitrate, "bits_per_second": total, "parts": parts}


class BusLoadError(ValueError):
    """A bus configuration above the load limit."""


def check_bus_load(cfg: BusLoadConfig) -> dict:
    result = bus_load(cfg, True)
    if result["load"] > cfg.limit:
        raise BusLoadError(f"bus load {100 * result['load']:.1f} % (worst-case bit stuffing) exceeds the limit "
                           f"{100 * cfg.limit:.0f} %: lower the rates or use one bus per leg at 1 Mbit/s "
                           f"(parts, bit/s: { {k: round(v) for k, v in result['parts'].items()} })")
    return result


# ---- DBC -------------------------------------------------------------------------------------------
def dbc_database():
    """A cantools database of every frame on a leg bus (one DBC for all four buses; per-node frames for
    nodes 1-3): the cyclic frames and the NMT, SYNC, E-STOP, EMCY and heartbeat frames."""
    from cantools.database import Database, Message, Signal
    from cantools.database.conversion import BaseConversion

    messages = []
    for name, (cob, fields) in FRAMES.items():
        ids = [(f"{name}_N{n}", cob + n) for n in range(1, JOINTS_PER_LEG + 1)] if name in PER_NODE else [(name, cob)]
        for msg_name, can_id in ids:
            signals, start = [], 0
            for f in fields:
                length = struct.calcsize(f.fmt) * 8
                lo, hi = f.limits
                signals.append(Signal(f.name, start, length, "little_endian", f.fmt == "h",
                                      conversion=BaseConversion.factory(scale=f.scale, offset=0),
                                      minimum=lo, maximum=hi, unit=f.unit or None))
                start += length
            messages.append(Message(can_id, msg_name, start // 8, signals, senders=["PC" if cob >= 0x200 else "BOARD"]))

    def simple(can_id, name, fields):
        signals, start = [], 0
        for fname, length in fields:
            signals.append(Signal(fname, start, length, "little_endian", False))
            start += length
        return Message(can_id, name, start // 8, signals)

    # the CANopen service frames (NMT, E-STOP, SYNC, heartbeats, EMCY, SDO), so every frame of a log decodes
    messages += [simple(COB_NMT, "NMT", [("command", 8), ("node", 8)]),
                 simple(COB_ESTOP, "ESTOP", [("magic", 8), ("source", 8)]),
                 simple(COB_SYNC, "SYNC", []),
                 simple(COB_HEARTBEAT + PC_NODE, "HEARTBEAT_PC", [("nmt_state", 8)])]
    sdo = [("command", 8), ("index", 16), ("subindex", 8), ("data", 32)]
    for n in range(1, JOINTS_PER_LEG + 1):
        messages += [simple(0x580 + n, f"SDO_TX_N{n}", sdo), simple(0x600 + n, f"SDO_RX_N{n}", sdo)]
        messages += [simple(COB_EMCY + n, f"EMCY_N{n}", [("error_code", 16), ("error_register", 8), ("cause", 8),
                                                          ("reserved", 32)]),
                     simple(COB_HEARTBEAT + n, f"HEARTBEAT_N{n}", [("nmt_state", 8)])]
    return Database(messages)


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

"""A trial's own CAN log (``frames.blf``) read back as what the PC sent and received, one row per cycle.

Only bus data is used, never the simulator's truth: per cycle (one SYNC, 4 ms) the boards' feedback
(q, qd, tau sampled at the SYNC), the setpoints the PC sent after it (q_d, qd_d, tau_ff, kp, kd and the
control word), the IMU bridge's trunk roll, pitch and their rates (leg 0's bus, every SYNC) and, on every 5th cycle,
the chamber pressures and spool position (FB_HYD, sampled at that cycle's SYNC). Frames are assigned to cycles by their order on each bus (a rehearsal's BLF time stamps
are wall-clock, not the boards' clock)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np

from hw import protocol as P

N_JOINTS = 12
SETPOINTS = ("SP_POS", "SP_VEL", "SP_TAU", "SP_KP", "SP_KD")
_SP_BY_ID = {P.frame_id(name): slot for slot, name in enumerate(SETPOINTS)}
_FB_IDS = {P.frame_id("FB", n): n for n in P.BOARD_NODES}
_HYD_IDS = {P.frame_id("FB_HYD", n): n for n in P.BOARD_NODES}


class TrialLogError(ValueError):
    """A trial directory or its log that cannot be calibrated from; the message says what is missing."""


@dataclass
class TrialLog:
    """One trial's bus data, arrays indexed [cycle, joint] (joint = 3 leg + HAA/HFE/KFE)."""
    path: Path
    period: float
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    setpoints: np.ndarray      # [cycle, 5, joint]: q_d, qd_d, tau_ff, kp, kd sent after that cycle's SYNC
    active: np.ndarray         # [cycle, joint]: a setpoint with ACTIVATE and without HOLD was sent
    p_A: np.ndarray            # NaN on cycles without FB_HYD
    p_B: np.ndarray
    xv: np.ndarray
    imu: np.ndarray            # [cycle, 2]: trunk roll, pitch [rad] (NaN on cycles without the IMU frame)
    imu_rates: np.ndarray | None = None   # [cycle, 2]: roll and pitch rates [rad/s] (NaN likewise)

    @property
    def cycles(self) -> int:
        return len(self.q)

    def driven_range(self) -> tuple[int, int]:
        """[first, last) cycles in which every board was commanded active on every cycle."""
        ok = self.active.all(axis=1)
        idx = np.flatnonzero(ok)
        if len(idx) == 0:
            raise TrialLogError(f"{self.path}: no cycle in which all 12 boards got active setpoints (a dry run, "
                                "or a trial that never left HOLD): nothing was commanded, nothing to calibrate from")
        first = int(idx[0])
        gaps = np.flatnonzero(~ok[first:])
        last = first + int(gaps[0]) if len(gaps) else len(ok)
        return first, last


def read_trial_log(trial_dir: str | Path, period: float = P.CYCLE_PERIOD) -> TrialLog:
    """The bus data of a trial or rehearsal directory (its ``frames.blf``). A missing directory, a missing
    log or a log without the signals the calibration needs (feedback, setpoints, pressures) is a
    :class:`TrialLogError` naming what is missing."""
    path = Path(trial_dir)
    if not path.is_dir():
        raise TrialLogError(f"trial directory {path} does not exist (give the directory a `python -m "
                            "hyq_cosim.trial` run or rehearsal wrote, holding frames.blf)")
    blf = path / "frames.blf"
    if not blf.is_file():
        raise TrialLogError(f"{path} holds no frames.blf: give a trial or rehearsal directory (the CAN log "
                            "is what the calibration reads)")
    cycle = [-1] * 4                       # per bus: index of the last SYNC seen
    rows: dict[int, dict] = {}

    def row(c):
        if c not in rows:
            rows[c] = {"fb": np.full((3, N_JOINTS), np.nan), "sp": np.full((5, N_JOINTS), np.nan),
                       "ctl": np.zeros(N_JOINTS, int), "hyd": np.full((3, N_JOINTS), np.nan),
                       "imu": np.full(4, np.nan)}
        return rows[c]

    try:
        reader = can.BLFReader(str(blf))
        for msg in reader:
            leg, cid = msg.channel, msg.arbitration_id
            if not isinstance(leg, int) or not 0 <= leg < 4:
                continue
            if cid == P.COB_SYNC and not msg.is_rx:
                cycle[leg] += 1
                continue
            c = cycle[leg]
            if c < 0:
                continue
            data = bytes(msg.data)
            if cid in _FB_IDS and len(data) == P._STRUCTS["FB"].size:
                j = 3 * leg + _FB_IDS[cid] - 1
                row(c)["fb"][:, j] = P.unpack("FB", data)[:3]
            elif cid in _HYD_IDS and len(data) == P._STRUCTS["FB_HYD"].size:
                j = 3 * leg + _HYD_IDS[cid] - 1
                row(c)["hyd"][:, j] = P.unpack("FB_HYD", data)[:3]
            elif cid == P.COB_IMU and len(data) == P._STRUCTS["IMU"].size:
                row(c)["imu"][:] = P.unpack("IMU", data)[:4]
            elif cid in _SP_BY_ID and len(data) == P._STRUCTS[SETPOINTS[_SP_BY_ID[cid]]].size:
                slot = _SP_BY_ID[cid]
                values = P.unpack(SETPOINTS[slot], data)
                r = row(c)
                r["sp"][slot, 3 * leg:3 * leg + 3] = values[:3]
                if slot == 0:
                    r["ctl"][3 * leg:3 * leg + 3] = int(values[4])
    except (OSError, ValueError, can.CanError) as exc:
        raise TrialLogError(f"{blf}: not a readable BLF log ({exc})") from None
    if not rows:
        raise TrialLogError(f"{blf}: no SYNC-framed cycles (no SYNC from the PC): not a trial's log")
    n = max(rows) + 1
    empty = row(-1)
    take = [rows.get(c, empty) for c in range(n)]
    fb = np.stack([r["fb"] for r in take])
    sp = np.stack([r["sp"] for r in take])
    ctl = np.stack([r["ctl"] for r in take])
    hyd = np.stack([r["hyd"] for r in take])
    active = (ctl & int(P.Control.ACTIVATE)).astype(bool) & ~(ctl & int(P.Control.HOLD)).astype(bool)
    active &= np.isfinite(sp).all(axis=1)
    missing = [name for name, present in (("joint feedback (FB: q, qd, tau)", np.isfinite(fb).any()),
                                          ("setpoints (SP_POS ... SP_KD)", np.isfinite(sp).any()),
                                          ("chamber pressures (FB_HYD: p_A, p_B)", np.isfinite(hyd).any()))
               if not present]
    if missing:
        raise TrialLogError(f"{blf}: the log lacks {', '.join(missing)}; the actuator calibration replays the "
                            "setpoints against the measured joint motion and compares torques and pressures, so "
                            "it needs all of FB, SP_* and FB_HYD (hw/hyq_can.dbc)")
    imu = np.stack([r["imu"] for r in take])
    return TrialLog(path, period, fb[:, 0], fb[:, 1], fb[:, 2], sp, active, hyd[:, 0], hyd[:, 1], hyd[:, 2],
                    imu[:, :2], imu[:, 2:])

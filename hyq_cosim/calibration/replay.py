"""The logged setpoints replayed through an actuator set against the logged joint motion.

The boards' 1 ms joint loop (``hw.nodes``) is repeated here: the setpoints the PC sends after SYNC c
arrive after the 1 ms feedback window, so they drive ticks 2-4 of cycle c and tick 1 of cycle c + 1,
q_d extrapolated with qd_d from their arrival (up to 4 ms), clamped to the joint range and tau_ff to the
torque limit. The joint motion between two SYNCs is the cubic Hermite curve through the logged q and qd at
both ends (the bus carries only the 4 ms samples). The torque a board reports at a SYNC is the one of the
tick that ended there, computed from the joint state at the start of that tick (``RobotPlant.step``), so
the replay returns, per cycle c + 1, the torque and pressures of the fourth tick after SYNC c."""
from __future__ import annotations

import numpy as np

from hw import protocol as P

from hyq_cosim.calibration.log import TrialLog

TICKS = int(round(P.CYCLE_PERIOD / P.BOARD_TICK))
SETPOINT_DELAY_TICKS = int(round(P.FEEDBACK_WINDOW / P.BOARD_TICK))


def hermite(q0, qd0, q1, qd1, s: float, h: float):
    """Cubic Hermite position and velocity at fraction ``s`` of an interval of length ``h``."""
    h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
    d00, d10, d01, d11 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
    q = h00 * q0 + h10 * h * qd0 + h01 * q1 + h11 * h * qd1
    qd = (d00 * q0 + d10 * h * qd0 + d01 * q1 + d11 * h * qd1) / h
    return q, qd


def replay(log: TrialLog, actuator_set, first: int, last: int, lower, upper, effort,
           motion=None) -> dict[str, np.ndarray]:
    """Step ``actuator_set`` (a fresh :class:`actuators.sets.ActuatorSet`, 1 ms steps) through cycles
    [first, last) of ``log``. ``motion(c, tick)`` -> (q, qd) at the start of tick 1..4 after SYNC c
    (default: the Hermite curve through the log's samples; a test passes the simulator's true motion). Returns ``tau``, ``p_A``, ``p_B`` [cycle, joint] for cycles first+1 .. last
    (row i belongs to log cycle first + 1 + i), what the boards would have reported at those SYNCs."""
    if abs(actuator_set.step_size - P.BOARD_TICK) > 1e-12:
        raise ValueError(f"the replay steps the boards' {P.BOARD_TICK} s tick; the actuator set steps "
                         f"{actuator_set.step_size} s")
    n = last - first - 1
    out = {k: np.empty((n, log.q.shape[1])) for k in ("tau", "p_A", "p_B")}
    setpoints, q_ticks, qd_ticks = board_inputs(log, first, last, lower, upper, effort, motion)
    signals = actuator_set.signals
    for i in range(n):
        for k in range(TICKS * i, TICKS * (i + 1)):
            actuator_set.set_setpoints(*setpoints[k])
            tau = actuator_set.step(q_ticks[k], qd_ticks[k])
        out["tau"][i] = tau
        out["p_A"][i] = signals["p_A"]
        out["p_B"][i] = signals["p_B"]
    return out


def board_inputs(log: TrialLog, first: int, last: int, lower, upper, effort, motion=None):
    """What the boards apply and the joint state at the start of every tick of cycles [first, last - 1):
    setpoints [tick, 5, joint], q and qd [tick, joint]. They do not depend on the actuator parameters, so a
    fit computes them once per replay, vectorised, and the loop only steps the chain."""
    cycles = np.arange(first, last - 1)
    ticks = np.arange(1, TICKS + 1)
    c = np.repeat(cycles, TICKS)
    tick = np.tile(ticks, len(cycles))
    # the PC's setpoints of cycle c reach the boards one tick (the feedback window) after SYNC c:
    # the first tick still runs cycle c - 1's, extrapolated a whole cycle
    late = (tick <= SETPOINT_DELAY_TICKS) & (c > first)
    source = np.where(late, c - 1, c)
    ahead = np.where(late, TICKS, tick - 1)
    sp = log.setpoints[source].copy()                      # [tick, 5, joint]
    sp[:, 0] = np.clip(sp[:, 0] + sp[:, 1] * P.BOARD_TICK * ahead[:, None], lower, upper)
    sp[:, 2] = np.clip(sp[:, 2], -effort, effort)
    if motion is None:
        s = ((tick - 1) / TICKS)[:, None]
        q, qd = hermite(log.q[c], log.qd[c], log.q[c + 1], log.qd[c + 1], s, log.period)
    else:
        pairs = [motion(int(ci), int(ti)) for ci, ti in zip(c, tick)]
        q, qd = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
    return sp, np.ascontiguousarray(q), np.ascontiguousarray(qd)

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
    h = log.period
    for i, c in enumerate(range(first, last - 1)):
        for tick in range(1, TICKS + 1):
            # the PC's setpoints of cycle c reach the boards one tick (the feedback window) after SYNC c:
            # the first tick still runs cycle c - 1's, extrapolated a whole cycle
            source, ahead = (c - 1, TICKS) if tick <= SETPOINT_DELAY_TICKS and c > first else (c, tick - 1)
            q_d, qd_d, tau_ff, kp, kd = log.setpoints[source]
            q_c = np.clip(q_d + qd_d * P.BOARD_TICK * ahead, lower, upper)
            actuator_set.set_setpoints(q_c, qd_d, np.clip(tau_ff, -effort, effort), kp, kd)
            if motion is None:
                q, qd = hermite(log.q[c], log.qd[c], log.q[c + 1], log.qd[c + 1], (tick - 1) / TICKS, h)
            else:
                q, qd = motion(c, tick)
            tau = actuator_set.step(q, qd)
        out["tau"][i] = tau
        out["p_A"][i] = actuator_set.signals["p_A"]
        out["p_B"][i] = actuator_set.signals["p_B"]
    return out

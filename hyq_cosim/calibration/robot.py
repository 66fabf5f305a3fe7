"""The robot's mass and centre of mass from a trial's log: the static balance of the forces the legs carry.

Per cycle and leg, the foot force follows from the leg's measured joint torques (FB: tau) and angles
(FB: q). The leg's own mass is taken as the model's and its inertia is neglected:

    tau + Q_g(q, g_trunk) + J(q)^T f = 0        f = -J^-T (tau + Q_g)

J is the foot's Jacobian in the trunk frame, Q_g the gravity force of the leg's links on its joints,
g_trunk gravity in the trunk frame from the IMU's roll and pitch. Over the robot, the feet's forces
balance its weight and their moment about the trunk's origin balances the weight's moment:

    sum f = -M g_trunk                          sum p x f = g_trunk x (M c)

Both hold exactly when the robot stands still, and on average over a steady trot: the mean rate of
change of a periodic gait's momentum and angular momentum is zero. The equations are linear in the total
mass M and in M c. Least squares over every cycle of the steady part of the log gives them.

Gravity is within a few degrees of the trunk's z axis, so c_z is not identifiable: it changes the moment
only through the trunk's tilt. It is held at the model's value. Left free, its nonsense estimate (about
1 m) leaks through the tilt into c_x and c_y. The trunk's mass is M less the model's leg masses, and its
CoM is M c less the legs' mass moments at the logged angles, over the trunk mass. A payload and a
heavier trunk cannot be told apart: both come out as the trunk. The 95 % intervals are batch means over
blocks of ``BLOCK`` s (the cycles are correlated). A block is shorter than flat-0.5's gait cycle (0.59 s
at 1.7 Hz), so each block keeps a momentum change (P_end - P_start) / BLOCK; these telescope over
consecutive blocks, so the batch-means spread overstates their part of the error: the interval errs
wide, not narrow. It says nothing of bias (the neglected leg inertia, leg masses or lengths unlike the
model's: the 2017 plant's longer lower leg puts the mass 1.3 % high, outside its interval)."""
from __future__ import annotations

import math

import numpy as np
from scipy import stats

from hyq_cosim.calibration.log import TrialLog
from hyq_cosim.robot.description import QuadrupedDescription, axis_rotation, rpy_to_matrix

GRAVITY = 9.81
SETTLE = 1.0                    # s after the driven start not used: the stand-to-trot transient
BLOCK = 0.5                     # s per batch-means block of the intervals
IDENTIFIABLE_MASS = 0.05        # the trunk mass's 95 % half-width must be within 5 % of it ...
IDENTIFIABLE_COM = 0.005        # ... a CoM coordinate's within 5 mm
ROBOT_KEYS = ("robot.trunk_mass", "robot.trunk_com_x", "robot.trunk_com_y")
COM_Z_WHY = ("gravity stays within a few degrees of the trunk's z axis in these logs, so c_z moves the "
             "weight's moment only through the tilt; tilting the trunk by 10-20 degrees on a stand would identify it")


def leg_statics(leg, q: np.ndarray, g_trunk: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Foot position, foot Jacobian (trunk frame), gravity force on the joints (Q_g) and the links' mass
    moment sum m_i c_i (trunk frame) of one leg at angles ``q``."""
    R, p = np.eye(3), np.zeros(3)
    origins, axes, coms, masses = [], [], [], []
    for joint, link, angle in zip(leg.joints, leg.links, q):
        p = p + R @ joint.origin_xyz
        R = R @ joint.origin_rotation
        origins.append(p)
        axes.append(R @ joint.axis)
        R = R @ axis_rotation(joint.axis, angle)
        coms.append(p + R @ link.inertial.com)
        masses.append(link.inertial.mass)
    foot = p + R @ leg.foot_offset
    J = np.stack([np.cross(axes[k], foot - origins[k]) for k in range(3)], axis=1)
    Q_g = np.array([axes[k] @ sum(np.cross(coms[i] - origins[k], masses[i] * g_trunk) for i in range(k, 3))
                    for k in range(3)])
    return foot, J, Q_g, sum(m * c for m, c in zip(masses, coms))


def _cross_matrix(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def balance_rows(log: TrialLog, robot: QuadrupedDescription, first: int, last: int):
    """Per cycle in [first, last) with an IMU frame: the rows of the balance equations in the unknowns
    (M, M c_x, M c_y, M c_z) and their right-hand sides, and the legs' mass moment sum."""
    A, b, legs = [], [], []
    for c in range(first, last):
        roll, pitch = log.imu[c]
        if not (math.isfinite(roll) and math.isfinite(pitch)) or not np.isfinite(log.tau[c]).all():
            continue
        g_trunk = rpy_to_matrix(roll, pitch, 0.0).T @ np.array([0.0, 0.0, -GRAVITY])
        force, moment, leg_moment = np.zeros(3), np.zeros(3), np.zeros(3)
        for k, leg in enumerate(robot.legs):
            j = slice(3 * k, 3 * k + 3)
            foot, J, Q_g, mc = leg_statics(leg, log.q[c, j], g_trunk)
            f = -np.linalg.solve(J.T, log.tau[c, j] + Q_g)
            force += f
            moment += np.cross(foot, f)
            leg_moment += mc
        rows = np.zeros((6, 4))
        rows[:3, 0] = g_trunk                        # M g + sum f = 0
        rows[3:, 1:] = _cross_matrix(g_trunk)        # g x (M c) = sum p x f
        A.append(rows)
        b.append(np.concatenate([-force, moment]))
        legs.append(leg_moment)
    if not A:
        return np.zeros((0, 6, 4)), np.zeros((0, 6)), np.zeros((0, 3))
    return np.stack(A), np.stack(b), np.stack(legs)


def solve_balance(A: np.ndarray, b: np.ndarray, legs: np.ndarray, robot: QuadrupedDescription) -> np.ndarray:
    """Trunk mass and CoM (x, y) from balance rows, c_z held at the model's."""
    trunk = robot.trunk.inertial
    legs_mass = sum(link.inertial.mass for leg in robot.legs for link in leg.links)
    leg_moment = legs.mean(axis=0)
    mz = trunk.mass * trunk.com[2] + leg_moment[2]
    A2, b2 = A.reshape(-1, 4), b.reshape(-1)
    x, *_ = np.linalg.lstsq(A2[:, :3], b2 - A2[:, 3] * mz, rcond=None)
    mass = x[0] - legs_mass
    com = (np.array([x[1], x[2]]) - leg_moment[:2]) / mass
    return np.array([mass, com[0], com[1]])


def _steady(log: TrialLog) -> tuple[int, int]:
    first, last = log.driven_range()
    return first + int(round(SETTLE / log.period)), last


def check_logs(logs: list[TrialLog]) -> None:
    """Refuse, before any fit, a log without IMU frames or with too short a steady part."""
    for log in logs:
        if not np.isfinite(log.imu).any():
            raise ValueError(f"{log.path}: the log has no IMU frame (roll, pitch): the robot fit needs the trunk's "
                             "attitude to know where gravity points in the trunk frame")
        start, last = _steady(log)
        need = int(math.ceil(4 * BLOCK / log.period))
        if (last - start) // 2 < need:
            raise ValueError(f"{log.path}: {max(last - start, 0) * log.period:.1f} s of steady driven cycles after the "
                             f"{SETTLE:.1f} s start-up; the robot fit needs at least {2 * need * log.period + SETTLE:.1f} s "
                             f"of driven trial (a fitted and a held-out half of {4 * BLOCK:.1f} s each)")


def fit_robot(logs: list[TrialLog], robot: QuadrupedDescription) -> dict:
    """Trunk mass and CoM (x, y) from the first half of each log's steady part, their 95 % intervals
    (batch means), whether each is identifiable, and on the held-out second halves the balance residuals
    of the model's values beside the estimates."""
    fitted, held, blocks = [], [], []
    for log in logs:
        start, last = _steady(log)
        middle = start + (last - start) // 2
        A, b, legs = balance_rows(log, robot, start, middle)
        fitted.append((A, b, legs))
        held.append(balance_rows(log, robot, middle, last))
        per_block = max(1, int(round(BLOCK / log.period)))
        for k in range(0, len(A) - per_block + 1, per_block):
            s = slice(k, k + per_block)
            blocks.append(solve_balance(A[s], b[s], legs[s], robot))
    A, b, legs = (np.concatenate([f[i] for f in fitted]) for i in range(3))
    estimate = solve_balance(A, b, legs, robot)
    blocks = np.array(blocks)
    n = len(blocks)
    half = stats.t.ppf(0.975, n - 1) * blocks.std(axis=0, ddof=1) / math.sqrt(n)
    trunk = robot.trunk.inertial
    nominal = np.array([trunk.mass, trunk.com[0], trunk.com[1]])
    params = []
    for i, key in enumerate(ROBOT_KEYS):
        limit = IDENTIFIABLE_MASS * abs(estimate[0]) if i == 0 else IDENTIFIABLE_COM
        ok = bool(half[i] <= limit)
        params.append({"key": key, "nominal": float(nominal[i]), "estimate": float(estimate[i]),
                       "ci95": [float(estimate[i] - half[i]), float(estimate[i] + half[i])],
                       "identifiable": ok,
                       "why_not": "" if ok else f"95 % half-width {half[i]:.3g} above {limit:.3g}: a longer or steadier log"})
    params.append({"key": "robot.trunk_com_z", "nominal": float(trunk.com[2]), "estimate": float(trunk.com[2]),
                   "ci95": [math.nan, math.nan], "identifiable": False, "why_not": COM_Z_WHY})
    calibrated = estimate                      # the plant file's robot, as for the actuators: every estimate
    A_h, b_h, legs_h = (np.concatenate([h[i] for h in held]) for i in range(3))
    return {"parameters": params, "samples": int(len(A)), "blocks": n,
            "held_out": {"samples": int(len(A_h)), "nominal": balance_residual(A_h, b_h, legs_h, robot, nominal),
                         "calibrated": balance_residual(A_h, b_h, legs_h, robot, calibrated)}}


def balance_residual(A, b, legs, robot: QuadrupedDescription, trunk_values: np.ndarray) -> dict:
    """Mean imbalance over the cycles given: vertical force [N] and moment [N m] left over by a trunk of
    mass and CoM ``trunk_values`` (the means, since the dynamics cancel only on average)."""
    mass, cx, cy = trunk_values
    legs_mass = sum(link.inertial.mass for leg in robot.legs for link in leg.links)
    leg_moment = legs.mean(axis=0)
    M = mass + legs_mass
    m = np.array([mass * cx + leg_moment[0], mass * cy + leg_moment[1],
                  robot.trunk.inertial.mass * robot.trunk.inertial.com[2] + leg_moment[2]])
    x = np.concatenate([[M], m])
    r = (np.einsum("nij,j->ni", A, x) - b).mean(axis=0)
    return {"force_n": float(np.linalg.norm(r[:3])), "moment_nm": float(np.linalg.norm(r[3:]))}

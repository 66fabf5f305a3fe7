"""Simple joint-space test gaits for the bare multibody model (the RCF controller replaces them).

- ``stand``: joint PD hold of the home pose.
- ``sine-trot``: open-loop trot. Each foot follows a sinusoid in the trunk frame, x = x0 + (L/2) cos(phi),
  z = z0 + H max(0, -sin(phi)) (stance while the foot moves back, swing while it moves forward lifted);
  diagonal pairs (LF+RH, RF+LH) in phase, pairs half a cycle apart. Joint angles come from a numerical
  inverse kinematics solved once per gait over a phase table; a joint PD tracks them.
"""
from __future__ import annotations

import math

import numpy as np

from hyq_cosim.robot.description import HOME_POSE, QuadrupedDescription, leg_forward_kinematics

GAITS = ("stand", "sine-trot")

# Joint PD for the test gaits [N m/rad], [N m s/rad] (HAA, HFE, KFE per leg). Stiffer than the RCF's
# impedance gains because these gaits have no gravity feed-forward.
DEFAULT_KP = np.array([600.0, 1000.0, 1000.0] * 4)
DEFAULT_KD = np.array([20.0, 30.0, 30.0] * 4)


class JointPD:
    def __init__(self, kp: np.ndarray = DEFAULT_KP, kd: np.ndarray = DEFAULT_KD, effort: np.ndarray | None = None):
        self.kp, self.kd = np.asarray(kp, float), np.asarray(kd, float)
        self.effort = np.full(12, np.inf) if effort is None else np.asarray(effort, float)
        self._tau = np.zeros(12)

    def __call__(self, q_des, qd_des, q, qd) -> np.ndarray:
        np.clip(self.kp * (q_des - q) + self.kd * (qd_des - qd), -self.effort, self.effort, out=self._tau)
        return self._tau


class StandGait:
    name = "stand"

    def __init__(self, robot: QuadrupedDescription):
        self.pd = JointPD(effort=robot.joint_effort)
        self._zero = np.zeros(12)

    def torques(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        return self.pd(HOME_POSE, self._zero, q, qd)


def leg_inverse_kinematics(leg, target: np.ndarray, q0: np.ndarray, iters: int = 50) -> np.ndarray:
    """Damped Newton on the leg's forward kinematics (reference-only, used to tabulate gaits)."""
    q = np.array(q0, float)
    for _ in range(iters):
        p = leg_forward_kinematics(leg, q)
        err = target - p
        if np.linalg.norm(err) < 1e-10:
            break
        J = np.empty((3, 3))
        for k in range(3):
            dq = np.zeros(3)
            dq[k] = 1e-7
            J[:, k] = (leg_forward_kinematics(leg, q + dq) - p) / 1e-7
        q += np.linalg.solve(J.T @ J + 1e-9 * np.eye(3), J.T @ err)
    return q


class SineTrotGait:
    name = "sine-trot"

    def __init__(self, robot: QuadrupedDescription, frequency: float = 1.6, step_length: float = 0.12,
                 step_height: float = 0.06, samples: int = 128, ramp_time: float = 1.0):
        if not (0 < frequency <= 4 and 0 <= step_length <= 0.3 and 0 <= step_height <= 0.15):
            raise ValueError("sine-trot: need 0 < frequency <= 4 Hz, 0 <= step_length <= 0.3 m, "
                             "0 <= step_height <= 0.15 m")
        self.frequency, self.ramp_time = frequency, ramp_time
        self.pd = JointPD(effort=robot.joint_effort)
        phases = np.linspace(0.0, 2 * np.pi, samples, endpoint=False)
        self.table = np.empty((samples + 1, 12))
        for i, leg in enumerate(robot.legs):
            home = HOME_POSE[3 * i:3 * i + 3]
            p0 = leg_forward_kinematics(leg, home)
            q = home.copy()
            for k, phi in enumerate(phases):
                target = p0 + np.array([0.5 * step_length * math.cos(phi), 0.0,
                                        step_height * max(0.0, -math.sin(phi))])
                q = leg_inverse_kinematics(leg, target, q)
                self.table[k, 3 * i:3 * i + 3] = q
        self.table[-1] = self.table[0]
        self.home = HOME_POSE.copy()
        self.samples = samples
        # trot: LF and RH in phase, RF and LH half a cycle later
        self.offsets = np.repeat(np.array([0.0, 0.5, 0.5, 0.0]), 3)
        self._cols = np.arange(12)
        self._q_des, self._qd_des = np.zeros(12), np.zeros(12)

    def torques(self, t: float, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        # amplitude ramps in over ramp_time so the trot starts smoothly from standing
        a = min(1.0, t / self.ramp_time) if self.ramp_time > 0 else 1.0
        u = ((self.frequency * t + self.offsets) % 1.0) * self.samples
        k = u.astype(int)
        w = u - k
        q_cyc = (1 - w) * self.table[k, self._cols] + w * self.table[k + 1, self._cols]
        dq_cyc = (self.table[k + 1, self._cols] - self.table[k, self._cols]) * self.samples * self.frequency
        np.add(self.home, a * (q_cyc - self.home), out=self._q_des)
        np.multiply(a, dq_cyc, out=self._qd_des)
        return self.pd(self._q_des, self._qd_des, q, qd)


def make_gait(name: str, robot: QuadrupedDescription):
    if name == "stand":
        return StandGait(robot)
    if name == "sine-trot":
        return SineTrotGait(robot)
    raise ValueError(f"gait {name!r} is unknown; allowed: {', '.join(GAITS)}")

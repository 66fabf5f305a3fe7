"""The PC-side safety supervisor: every setpoint before it leaves, every feedback when it arrives.

A fault latches the robot into HOLD until :meth:`Supervisor.reset`; each is logged with time, cause
and detail. While latched, the only setpoints that leave are hold setpoints (the measured position,
zero velocity and feed-forward, gains clamped), and the control word commands HOLD. A hard-wired
e-stop remains mandatory on the robot: this supervisor is a second line, not the first.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Limits:
    lower: np.ndarray                    # joint ranges [rad]
    upper: np.ndarray
    torque: float = 150.0                # |tau_ff| [N m]
    kp_max: float = 3000.0               # [N m/rad]
    kd_max: float = 100.0                # [N m s/rad]
    velocity: float = 12.0               # |qd_d| and plausible |qd| [rad/s]
    soft_margin: float = 0.02            # setpoints keep this far inside the range [rad]
    slew: float = 0.05                   # largest change of q_d between two setpoints [rad]
    plausible_margin: float = 0.15       # feedback angles beyond range + margin are implausible [rad]
    pressure_max: float = 25e6           # plausible chamber pressure [Pa]
    missed_feedback: int = 5             # consecutive cycles without a fresh counter echo: trip
    heartbeat_timeout: float = 0.06      # 3x the boards' 20 ms heartbeat [s]
    imu_timeout: float = 0.02            # 5 IMU periods [s]


@dataclass
class Fault:
    time: float
    cause: str
    detail: str


@dataclass
class Supervisor:
    limits: Limits
    faults: list[Fault] = field(default_factory=list)
    latched: bool = False
    _last_q_d: np.ndarray | None = None

    def trip(self, t: float, cause: str, detail: str) -> None:
        if not self.latched:
            self.faults.append(Fault(t, cause, detail))
        self.latched = True

    def reset(self) -> None:
        self.latched = False
        self._last_q_d = None

    @property
    def cause(self) -> str | None:
        return self.faults[-1].cause if self.faults else None

    def check_setpoints(self, t, q_d, qd_d, tau, kp, kd) -> bool:
        """True if the setpoints may leave; otherwise trips (and the caller sends hold setpoints)."""
        L = self.limits
        arrays = {"q_d": q_d, "qd_d": qd_d, "tau_ff": tau, "kp": kp, "kd": kd}
        for name, a in arrays.items():
            if not np.all(np.isfinite(a)):
                self.trip(t, "nan_setpoint", f"{name} has non-finite values at joints {np.flatnonzero(~np.isfinite(a)).tolist()}")
                return False
        checks = [
            ("torque_limit", np.abs(tau) > L.torque, f"|tau_ff| > {L.torque} N m"),
            ("gain_limit", (kp < 0) | (kp > L.kp_max) | (kd < 0) | (kd > L.kd_max),
             f"kp outside [0, {L.kp_max}] or kd outside [0, {L.kd_max}]"),
            ("velocity_limit", np.abs(qd_d) > L.velocity, f"|qd_d| > {L.velocity} rad/s"),
            ("joint_limit", (q_d < L.lower + L.soft_margin) | (q_d > L.upper - L.soft_margin),
             f"q_d outside the joint range less {L.soft_margin} rad"),
        ]
        if self._last_q_d is not None:
            checks.append(("slew_limit", np.abs(q_d - self._last_q_d) > L.slew, f"|delta q_d| > {L.slew} rad"))
        for cause, bad, what in checks:
            if np.any(bad):
                self.trip(t, cause, f"{what} at joints {np.flatnonzero(bad).tolist()}")
                return False
        self._last_q_d = np.array(q_d, float)
        return not self.latched

    def check_feedback(self, t, q, qd, p_a=None, p_b=None) -> bool:
        L = self.limits
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
            self.trip(t, "implausible_feedback", "non-finite joint feedback")
            return False
        bad = (q < L.lower - L.plausible_margin) | (q > L.upper + L.plausible_margin) | (np.abs(qd) > 2 * L.velocity)
        if p_a is not None:
            bad |= (np.asarray(p_a) < 0) | (np.asarray(p_a) > L.pressure_max) | \
                   (np.asarray(p_b) < 0) | (np.asarray(p_b) > L.pressure_max)
        if np.any(bad):
            self.trip(t, "implausible_feedback", f"angle, velocity or pressure out of range at joints "
                                                 f"{np.flatnonzero(bad).tolist()}")
            return False
        return True

    def hold_setpoints(self, q_measured, kp, kd):
        """Safe setpoints while latched: hold the measured position, inside the soft range."""
        L = self.limits
        q = np.where(np.isfinite(q_measured), q_measured, 0.5 * (L.lower + L.upper))
        q_hold = np.clip(q, L.lower + L.soft_margin, L.upper - L.soft_margin)
        kp_s = np.clip(np.nan_to_num(kp, nan=0.0), 0, L.kp_max)
        kd_s = np.clip(np.nan_to_num(kd, nan=0.0), 0, L.kd_max)
        return q_hold, np.zeros_like(q_hold), np.zeros_like(q_hold), kp_s, kd_s

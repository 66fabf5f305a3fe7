"""The PC-side safety supervisor: every setpoint before it leaves, every feedback when it arrives.

A fault latches the robot into HOLD until :meth:`Supervisor.reset`; each is logged with its master
time, wall-clock time, cause and detail. While latched, the only setpoints that leave are hold setpoints:
the last *plausible* measured position (a corrupt frame never becomes a hold target), inside the soft
range, zero velocity and feed-forward, the caller's hold gains, and the HOLD control word.

The robot's numbers (joint ranges, torque limit, hold gains, names) come from the caller as
:class:`Limits` and :class:`Layout`; ``hw`` defines none of them. A hard-wired e-stop remains mandatory
on the robot: this supervisor is a second line, not the first.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Layout:
    """Names of the legs (one bus each, in bus order) and of the joints of a leg (node 1, 2, 3)."""
    legs: tuple[str, ...]
    joints: tuple[str, ...]

    def __post_init__(self):
        if len(self.joints) != 3:
            raise ValueError(f"a leg frame carries 3 joints (nodes 1-3); got joint names {self.joints}")
        if not self.legs:
            raise ValueError("Layout needs at least one leg")

    @property
    def n_joints(self) -> int:
        return 3 * len(self.legs)

    def joint_name(self, j: int) -> str:
        return f"{self.legs[j // 3]} {self.joints[j % 3]}"

    def names(self, joints) -> str:
        return ", ".join(self.joint_name(int(j)) for j in joints)


@dataclass(frozen=True)
class Limits:
    """The robot's limits, in joint order (leg-major, 3 joints per leg). ``lower``/``upper`` are the
    joint ranges [rad], ``torque`` the |tau| limit [N m] (scalar or per joint), ``hold_kp``/``hold_kd``
    the gains every HOLD uses [N m/rad, N m s/rad]. The rest are supervision thresholds."""
    lower: np.ndarray
    upper: np.ndarray
    torque: float | np.ndarray
    hold_kp: float | np.ndarray
    hold_kd: float | np.ndarray
    kp_max: float = 3000.0               # [N m/rad]
    kd_max: float = 100.0                # [N m s/rad]
    velocity: float = 12.0               # |qd_d| [rad/s]; plausible |qd| is twice this
    soft_margin: float = 0.02            # setpoints keep this far inside the range [rad]
    slew: float = 0.05                   # largest change of q_d between two setpoints [rad]
    plausible_margin: float = 0.15       # feedback angles beyond range + margin are implausible [rad]
    plausible_torque: float = 1.5        # |tau| feedback beyond this times the torque limit is implausible
    pressure_max: float = 25e6           # plausible chamber pressure [Pa]
    imu_angle_max: float = 1.2           # plausible |roll|, |pitch| [rad]
    imu_rate_max: float = 20.0           # plausible |roll rate|, |pitch rate| [rad/s]
    missed_feedback: int = 3             # consecutive cycles without the joint's feedback: trip
    heartbeat_timeout: float = 0.06      # 3x the boards' 20 ms heartbeat [s]
    imu_timeout: float = 0.02            # 5 IMU periods [s]
    hydraulic_timeout: float = 0.05      # no FB_HYD from a board for 2.5 of its 20 ms periods [s]
    frozen_cycles: int = 5               # bit-identical FB answers in a row ...
    frozen_torque: float = 2.0           # ... while the setpoints asked this much more or less torque [N m]

    def __post_init__(self):
        lo, hi = np.asarray(self.lower, float), np.asarray(self.upper, float)
        if lo.shape != hi.shape or lo.ndim != 1 or lo.size % 3:
            raise ValueError(f"Limits: lower and upper must be 1-D of 3 joints per leg; got shapes "
                             f"{lo.shape} and {hi.shape}")
        if not np.all(lo < hi):
            raise ValueError(f"Limits: lower < upper needed at joints {np.flatnonzero(~(lo < hi)).tolist()}")
        for name in ("torque", "hold_kp", "hold_kd"):
            v = np.broadcast_to(np.asarray(getattr(self, name), float), lo.shape)
            if not np.all(np.isfinite(v) & (v > 0)):
                raise ValueError(f"Limits: {name} must be finite and > 0 (got {getattr(self, name)})")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)
        for name in ("torque", "hold_kp", "hold_kd"):
            object.__setattr__(self, name, np.broadcast_to(np.asarray(getattr(self, name), float), lo.shape).copy())

    @property
    def n_joints(self) -> int:
        return self.lower.size


@dataclass
class Fault:
    time: float          # master time [s]
    wall: float          # wall clock (time.time()) [s]
    cause: str
    detail: str


@dataclass
class Supervisor:
    limits: Limits
    layout: Layout | None = None
    faults: list[Fault] = field(default_factory=list)
    latched: bool = False
    _last_q_d: np.ndarray | None = None
    q_plausible: np.ndarray | None = None       # last plausible measured position per joint (NaN: none yet)
    t_plausible: np.ndarray | None = None

    def __post_init__(self):
        n = self.limits.n_joints
        if self.layout is not None and self.layout.n_joints != n:
            raise ValueError(f"Layout has {self.layout.n_joints} joints but Limits {n}")
        self.q_plausible = np.full(n, np.nan)
        self.t_plausible = np.full(n, -np.inf)

    def _names(self, joints) -> str:
        joints = np.asarray(joints).ravel()
        if self.layout is None:
            return f"joints {joints.tolist()}"
        return self.layout.names(joints)

    def trip(self, t: float, cause: str, detail: str) -> None:
        """Latch HOLD; the first fault of a latch is the one recorded."""
        if not self.latched:
            self.faults.append(Fault(t, time.time(), cause, detail))
            log.error("HOLD latched at t = %.4f s: %s (%s)", t, cause, detail)
        self.latched = True

    def reset(self) -> None:
        """Clear the latch (an operator's decision after the cause is removed); the fault log stays."""
        self.latched = False
        self._last_q_d = None

    @property
    def cause(self) -> str | None:
        return self.faults[-1].cause if self.faults else None

    def check_setpoints(self, t, q_d, qd_d, tau, kp, kd, q_measured=None) -> bool:
        """True if the setpoints may leave; otherwise trips (and the caller sends hold setpoints).

        ``q_measured`` (the joints' last feedback): a q_d that jumps by more than the slew limit onto the
        measured angle (within the limit of it) is not a slew fault. The RCF does this at every touch-down,
        latching the stance on the foot's measured position, and it lowers the PD torque instead of
        stepping it. A jump away from the joint still trips."""
        L = self.limits
        arrays = {"q_d": q_d, "qd_d": qd_d, "tau_ff": tau, "kp": kp, "kd": kd}
        for name, a in arrays.items():
            if np.shape(a) != (L.n_joints,):
                self.trip(t, "bad_setpoint", f"{name} has shape {np.shape(a)}, expected ({L.n_joints},)")
                return False
            if not np.all(np.isfinite(a)):
                self.trip(t, "nan_setpoint", f"{name} has non-finite values at {self._names(np.flatnonzero(~np.isfinite(a)))}")
                return False
        checks = [
            ("torque_limit", np.abs(tau) > L.torque, "|tau_ff| above the torque limit"),
            ("gain_limit", (kp < 0) | (kp > L.kp_max) | (kd < 0) | (kd > L.kd_max),
             f"kp outside [0, {L.kp_max}] or kd outside [0, {L.kd_max}]"),
            ("velocity_limit", np.abs(qd_d) > L.velocity, f"|qd_d| > {L.velocity} rad/s"),
            ("joint_limit", (q_d < L.lower + L.soft_margin) | (q_d > L.upper - L.soft_margin),
             f"q_d outside the joint range less {L.soft_margin} rad"),
        ]
        if self._last_q_d is not None:
            jump = np.abs(q_d - self._last_q_d) > L.slew
            if q_measured is not None:
                with np.errstate(invalid="ignore"):         # a joint never heard from (NaN) is not exempt
                    jump &= ~(np.abs(q_d - np.asarray(q_measured, float)) <= L.slew)
            checks.append(("slew_limit", jump, f"|delta q_d| > {L.slew} rad, not onto the measured angle"))
        for cause, bad, what in checks:
            if np.any(bad):
                self.trip(t, cause, f"{what} at {self._names(np.flatnonzero(bad))}")
                return False
        self._last_q_d = np.array(q_d, float)
        return not self.latched

    def check_feedback(self, t, q, qd, tau, fresh, p_a=None, p_b=None) -> bool:
        """Plausibility of the joint feedback that arrived this cycle (``fresh``): finite, angle inside the
        range plus a margin, velocity and torque bounded, and no jump from the last plausible angle faster
        than the plausible velocity. Plausible angles become the hold targets."""
        L = self.limits
        q, qd, tau = np.asarray(q, float), np.asarray(qd, float), np.asarray(tau, float)
        fresh = np.asarray(fresh, bool)
        with np.errstate(invalid="ignore"):
            bad = ~(np.isfinite(q) & np.isfinite(qd) & np.isfinite(tau))
            bad |= (q < L.lower - L.plausible_margin) | (q > L.upper + L.plausible_margin)
            bad |= np.abs(qd) > 2 * L.velocity
            bad |= np.abs(tau) > L.plausible_torque * L.torque
            dt = t - self.t_plausible
            jump = np.abs(q - self.q_plausible) > 2 * L.velocity * dt + 0.01
            bad |= jump & np.isfinite(self.q_plausible)
            if p_a is not None:
                pa, pb = np.asarray(p_a, float), np.asarray(p_b, float)
                bad |= ~(np.isfinite(pa) & np.isfinite(pb)) | (pa < 0) | (pa > L.pressure_max) | (pb < 0) | (pb > L.pressure_max)
        bad &= fresh
        ok = fresh & ~bad
        self.q_plausible[ok] = q[ok]
        self.t_plausible[ok] = t
        if np.any(bad):
            self.trip(t, "implausible_feedback", f"angle, jump, velocity, torque or pressure out of range at "
                                                 f"{self._names(np.flatnonzero(bad))}")
            return False
        return True

    def check_imu(self, t, imu) -> bool:
        L = self.limits
        imu = np.asarray(imu, float)
        if not np.all(np.isfinite(imu)) or np.any(np.abs(imu[:2]) > L.imu_angle_max) or \
                np.any(np.abs(imu[2:4]) > L.imu_rate_max):
            self.trip(t, "implausible_imu", f"IMU roll, pitch {imu[:2].tolist()} rad, rates {imu[2:4].tolist()} rad/s "
                                            f"beyond {L.imu_angle_max} rad / {L.imu_rate_max} rad/s")
            return False
        return True

    def hold_setpoints(self):
        """Safe setpoints: the last plausible measured position (mid-range where none has arrived yet),
        inside the soft range, zero velocity and feed-forward, the hold gains."""
        L = self.limits
        q = np.where(np.isfinite(self.q_plausible), self.q_plausible, 0.5 * (L.lower + L.upper))
        q_hold = np.clip(q, L.lower + L.soft_margin, L.upper - L.soft_margin)
        z = np.zeros_like(q_hold)
        return q_hold, z, z.copy(), L.hold_kp.copy(), L.hold_kd.copy()

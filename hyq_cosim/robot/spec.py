"""HyQ's robot spec: every number about the robot that is not in the URDF, defined once.

The URDF (``hyq.urdf``, read by :mod:`hyq_cosim.robot.description`) holds geometry, masses, joint
ranges and torque limits. This module adds what a URDF cannot say and what the rest of the package
(multibody, co-simulation, trials, the hardware path) must agree on:

- the leg order and display names, which legs are front (from the hips' positions in the URDF);
- gravity, the hold gains a board uses when it holds position (start-up, faults, shutdown);
- the one failure criterion of every run (:class:`FailureCriteria`): trunk too low or tilted (a fall),
  a joint held past its range, a knee flipped to the wrong side, a foot slipping in stance.

Libraries that stand alone (``hw``, ``controllers``, ``actuators``) receive these as data.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from hyq_cosim.robot.description import JOINT_KINDS, LEGS, QuadrupedDescription

GRAVITY = 9.81                 # [m/s^2], along -z
LEG_NAMES = tuple(leg.upper() for leg in LEGS)     # LF, RF, LH, RH: the order of every per-leg array
N_LEGS, JOINTS_PER_LEG = len(LEGS), len(JOINT_KINDS)
N_JOINTS = N_LEGS * JOINTS_PER_LEG
KFE = JOINT_KINDS.index("kfe")

# A board holding position (start-up, fault, shutdown): stiff enough to carry the robot's weight at the
# home pose without sagging, soft enough not to jerk [ours; HyQ's stance gains are 150-250 N m/rad].
HOLD_KP = 300.0                # [N m/rad]
HOLD_KD = 10.0                 # [N m s/rad]


def is_front(robot: QuadrupedDescription) -> tuple[bool, ...]:
    """Front legs are those whose hip (HAA axis) sits ahead of the trunk's centre."""
    return tuple(bool(leg.joints[0].origin_xyz[0] > 0) for leg in robot.legs)


class RunStatus(str, Enum):
    """How a run ended. ``FELL`` and ``FAILED`` are the robot's failures (the cost adds phi_fail);
    ``ERROR`` is a component's failure (a broken FMU, a diverging controller), not the robot's."""
    OK = "ok"
    FELL = "fell"              # trunk too low or too tilted
    FAILED = "failed"          # damage: a joint past its range, a flipped knee, a slipping foot
    ABORTED = "aborted"        # stopped early on purpose (the seed's early abort)
    ERROR = "error"            # a component failed; the cause names it

    @property
    def is_robot_failure(self) -> bool:
        return self in (RunStatus.FELL, RunStatus.FAILED)


@dataclass(frozen=True)
class FailureCriteria:
    """The one failure criterion of every run (co-simulation, bare-model test gaits, rehearsals).

    Fall: trunk origin less than ``min_height`` above the terrain under it, or roll or pitch beyond
    ``max_tilt`` (HyQ's trunk is 0.6 m high when walking; at 0.3 m its belly is 0.21 m off the ground).
    Damage: a joint more than ``joint_range_margin`` past its URDF range (the model's stops let it
    penetrate ~0.005 rad under the robot's weight; on the robot that is a cylinder at its end stop);
    a knee on the wrong side (HyQ's front knees bend backwards, KFE < 0; hind knees forwards, KFE > 0);
    a foot in contact sliding more than ``max_slip`` over one stance.
    """
    min_height: float = 0.30               # [m]
    max_tilt: float = math.radians(40.0)   # [rad]
    joint_range_margin: float = 0.03       # [rad]
    max_slip: float = 0.05                 # [m] per stance

    def __post_init__(self):
        for name in ("min_height", "max_tilt", "joint_range_margin", "max_slip"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"FailureCriteria.{name} = {value!r} must be a finite number > 0")


class FailureMonitor:
    """Applies :class:`FailureCriteria` to a run's states; ``check`` returns (status, cause) or None."""

    def __init__(self, robot: QuadrupedDescription, criteria: FailureCriteria = FailureCriteria()):
        self.criteria = criteria
        margin = criteria.joint_range_margin
        self.lower = robot.joint_lower - margin
        self.upper = robot.joint_upper + margin
        self.names = robot.joint_names
        front = is_front(robot)
        # the sign a healthy knee keeps: front KFE < 0, hind KFE > 0
        self.knee_index = np.array([JOINTS_PER_LEG * k + KFE for k in range(N_LEGS)])
        self.knee_sign = np.array([-1.0 if f else 1.0 for f in front])
        self.reset()

    def reset(self) -> None:
        self.anchor = [None] * N_LEGS              # where each foot touched down (world x, y)

    def check(self, state, terrain_height: float) -> tuple[RunStatus, str] | None:
        # called at 250 Hz in the co-simulation: plain floats and two vector tests on the healthy path
        return self.check_pose(state, terrain_height) or self._slip(state)

    def check_pose(self, state, terrain_height: float) -> tuple[RunStatus, str] | None:
        """The criteria of this instant alone (height, tilt, joint ranges, knees); :meth:`check` adds the
        slip, which needs the stance's history."""
        c = self.criteria
        x, y, z = state.base_position.tolist()
        if z - terrain_height < c.min_height:
            return RunStatus.FELL, f"trunk {z - terrain_height:.3f} m above the terrain (< {c.min_height} m)"
        yaw, pitch, roll = state.base_euler.tolist()
        if abs(pitch) > c.max_tilt or abs(roll) > c.max_tilt:
            return RunStatus.FELL, (f"trunk tilted (roll {math.degrees(roll):.0f}°, pitch {math.degrees(pitch):.0f}°;"
                                    f" limit {math.degrees(c.max_tilt):.0f}°)")
        q = state.joint_angles
        if (q < self.lower).any() or (q > self.upper).any():
            j = int(np.flatnonzero((q < self.lower) | (q > self.upper))[0])
            return RunStatus.FAILED, (f"joint {self.names[j]} at {q[j]:.3f} rad, past its range "
                                      f"[{self.lower[j] + c.joint_range_margin:.3f}, "
                                      f"{self.upper[j] - c.joint_range_margin:.3f}] by more than "
                                      f"{c.joint_range_margin} rad")
        knees = q[self.knee_index] * self.knee_sign
        if (knees < 0).any():
            k = int(np.flatnonzero(knees < 0)[0])
            return RunStatus.FAILED, f"{LEG_NAMES[k]} knee flipped (KFE = {q[self.knee_index[k]]:.3f} rad)"
        return None

    @staticmethod
    def slip_message(leg: int, d2: float) -> str:
        return f"{LEG_NAMES[leg]} foot slipped {math.sqrt(d2):.3f} m in one stance"

    def _slip(self, state) -> tuple[RunStatus, str] | None:
        contact = state.in_contact.tolist()
        feet = state.foot_positions_world[:, :2].tolist()
        limit2 = self.criteria.max_slip ** 2
        for k in range(N_LEGS):
            if contact[k] <= 0.5:
                self.anchor[k] = None
                continue
            a = self.anchor[k]
            if a is None:
                self.anchor[k] = feet[k]
                continue
            d2 = (feet[k][0] - a[0]) ** 2 + (feet[k][1] - a[1]) ** 2
            if d2 > limit2:
                return RunStatus.FAILED, self.slip_message(k, d2)
        return None

"""Foot contact from what the joint boards measure, the way the robot does it.

Each leg's joint torques (load cells) and angles/velocities give the force the ground exerts on the
foot through the leg's own dynamics: with the hip held by the trunk,

    tau_measured = RNEA(q, qd, qdd, g) - J(q)^T f_ground      (the leg's gravity, inertia, Coriolis)

so ``f_ground = J^-T (RNEA(q, qd, qdd, g) - tau_measured)``. The joint accelerations are the difference
of the joint velocities over the controller's tick (the previous velocities are the controller's
memory); the trunk's own acceleration is not measured and is left out (the leg weighs 6.5 kg: a few N
per m/s^2). The contact decision is a hysteresis on the component along the world vertical: on above
``force_on``, off below ``force_off``.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca


@dataclass(frozen=True)
class ContactSettings:
    force_on: float = 60.0          # N along the vertical: a touch-down
    force_off: float = 25.0         # N: a lift-off (hysteresis band against noise and the leg's own motion)
    max_tick: float = 0.05          # s: a longer gap since the previous tick gives no acceleration estimate
    jacobian_damping: float = 1e-6  # m^2: bounds J^-T near a straight leg

    def __post_init__(self):
        if not 0 <= self.force_off < self.force_on:
            raise ValueError(f"contact: need 0 <= force_off ({self.force_off} N) < force_on ({self.force_on} N)")


def joint_accelerations(qd, qd_previous, t, t_previous, settings: ContactSettings = ContactSettings()):
    """Backward difference of the joint velocities; zero when there is no usable previous tick."""
    dt = t - t_previous
    valid = ca.logic_and(t_previous >= 0, ca.logic_and(dt > 0, dt <= settings.max_tick))
    return ca.if_else(valid, (qd - qd_previous) / ca.if_else(valid, dt, 1.0), ca.DM.zeros(qd.shape[0]))


def foot_force(leg, q, qd, qdd, tau, g_base, settings: ContactSettings = ContactSettings()):
    """Ground force on the foot [N, base frame] that explains the measured torques of one leg."""
    J = leg.jacobian(q)
    residual = leg.rnea(q, qd, qdd, g_base, ca.DM.zeros(3)) - tau         # = J^T f_ground
    return ca.solve(J @ J.T + settings.jacobian_damping * ca.SX.eye(3), J @ residual)


def contact_hysteresis(normal_force, previous, settings: ContactSettings = ContactSettings()):
    """1 in contact, 0 not: switches on above ``force_on``, off below ``force_off``."""
    threshold = ca.if_else(previous > 0.5, settings.force_off, settings.force_on)
    return ca.if_else(normal_force > threshold, 1.0, 0.0)

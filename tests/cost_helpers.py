"""Synthetic rollout signals for the cost tests (constant speed, a still robot unless overridden)."""
import numpy as np

from learning.cost import RolloutSignals


def signals(n=100, dt=0.004, v=0.5, v_des=0.5, **kw):
    t = np.arange(n) * dt
    base = dict(t=t, forward_velocity=np.full(n, v), joint_velocities=np.zeros((n, 12)),
                joint_torques=np.zeros((n, 12)), joint_angles=np.zeros((n, 12)),
                foot_positions=np.zeros((n, 4, 3)), foot_positions_desired=np.zeros((n, 4, 3)),
                cop=np.zeros((n, 3)), com=np.zeros((n, 3)), joint_lower=np.full(12, -1.0),
                joint_upper=np.full(12, 1.0), torque_limits=np.full(12, 150.0), mass=80.0, desired_speed=v_des)
    base.update(kw)
    return RolloutSignals(**base)

"""The bare multibody model with a joint-space test gait (stand, sine-trot): the model's own checks.

``run(gait, duration, config) -> (summary, recording)`` steps :class:`HyQModel` with a test gait from
:mod:`hyq_cosim.multibody.gaits` and measures what the physics tests and the bench need (trunk height,
force balance, foot creep, energies); it stops at the robot spec's failure criterion.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from hyq_cosim.multibody.config import ModelConfig
from hyq_cosim.multibody.gaits import make_gait
from hyq_cosim.multibody.model import HyQModel, SimulationError
from hyq_cosim.robot.description import load_hyq
from hyq_cosim.robot.spec import FailureCriteria, FailureMonitor, RunStatus

SETTLE_TIME = 1.0       # [s] start-up discarded from steady-state metrics


@dataclass
class Recording:
    """Preallocated time series sampled every communication step."""
    t: np.ndarray
    base: np.ndarray          # (n, 6) x, y, z, yaw, pitch, roll
    joint_angles: np.ndarray  # (n, 12)
    joint_torques: np.ndarray
    foot_world: np.ndarray    # (n, 4, 3)
    contact_forces: np.ndarray
    in_contact: np.ndarray    # (n, 4)
    energy: np.ndarray        # (n, 2) kinetic, potential

    @classmethod
    def allocate(cls, n: int) -> "Recording":
        z = np.zeros
        return cls(z(n), z((n, 6)), z((n, 12)), z((n, 12)), z((n, 4, 3)), z((n, 4, 3)), z((n, 4)), z((n, 2)))

    def store(self, i, state) -> None:
        self.t[i] = state.time
        self.base[i] = state.q[:6]
        self.joint_angles[i] = state.joint_angles
        self.joint_torques[i] = state.joint_torques
        self.foot_world[i] = state.foot_positions_world
        self.contact_forces[i] = state.contact_forces
        self.in_contact[i] = state.in_contact
        self.energy[i] = state.kinetic_energy, state.potential_energy

    def truncate(self, n: int) -> "Recording":
        return Recording(*(getattr(self, f)[:n] for f in self.__dataclass_fields__))


def max_foot_creep(rec: Recording, t_from: float) -> float:
    """Largest horizontal drift of a foot during one uninterrupted contact (after ``t_from``)."""
    worst = 0.0
    start = rec.t >= t_from
    for foot in range(4):
        anchor = None
        for i in np.flatnonzero(start):
            if rec.in_contact[i, foot]:
                p = rec.foot_world[i, foot, :2]
                if anchor is None:
                    anchor = p
                worst = max(worst, float(np.linalg.norm(p - anchor)))
            else:
                anchor = None
    return worst


def run(gait_name: str = "stand", duration: float = 5.0, config: ModelConfig | None = None,
        comm_step: float = 1e-3, progress=None,
        failure: FailureCriteria = FailureCriteria()) -> tuple[dict, Recording]:
    """Run the model with a test gait; returns (summary, recording). Stops early after a fall."""
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration = {duration!r} must be a positive number of seconds")
    config = config or ModelConfig()
    robot = load_hyq()
    gait = make_gait(gait_name, robot)
    model = HyQModel(config, robot, comm_step=comm_step)
    n = int(round(duration / comm_step))
    rec = Recording.allocate(n)
    state = model.state()
    monitor = FailureMonitor(robot, failure)
    status, fell, cause = RunStatus.OK, False, ""
    wall0 = time.perf_counter()
    i = 0
    try:
        for i in range(n):
            model.step(gait.torques(model.time, state.joint_angles, state.joint_velocities))
            state = model.state()
            rec.store(i, state)
            failed = monitor.check(state, model.terrain.height_at(state.base_position[0], state.base_position[1]))
            if failed is not None:
                (status, cause), fell = failed, True
                i += 1
                break
            if progress is not None and i % 1000 == 999:
                progress(model.time, duration)
        else:
            i = n
    except SimulationError as exc:
        status, cause = RunStatus.ERROR, str(exc)
    wall = time.perf_counter() - wall0
    rec = rec.truncate(i)
    steady = rec.t >= min(SETTLE_TIME, 0.5 * duration)
    sim_time = float(rec.t[-1]) if len(rec.t) else 0.0
    fz = rec.contact_forces[:, :, 2]
    summary = {
        "gait": gait_name, "terrain": config.terrain.kind, "seed": config.terrain.seed,
        "status": status.value, "cause": cause, "fell": fell,
        "mass_kg": robot.total_mass, "duration_s": sim_time, "wall_s": wall,
        "realtime_factor": sim_time / wall if wall > 0 else math.inf,
        "wall_per_sim_s": wall / sim_time if sim_time > 0 else math.inf,
        "step_size_s": config.step_size, "comm_step_s": comm_step, "integrator": config.integrator,
        "mean_trunk_height_m": float(rec.base[steady, 2].mean()) if steady.any() else math.nan,
        "distance_m": float(rec.base[-1, 0] - rec.base[0, 0]) if len(rec.t) else 0.0,
        "mean_normal_force_over_weight": float(fz[steady].sum(axis=1).mean() / (robot.total_mass * config.gravity))
        if steady.any() and config.gravity > 0 else math.nan,
        "min_normal_force_N": float(fz.min()) if fz.size else math.nan,
        "max_foot_creep_m": max_foot_creep(rec, min(SETTLE_TIME, 0.5 * duration)),
    }
    return summary, rec

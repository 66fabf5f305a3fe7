"""Metrics of a co-simulated run, from its recording (the acceleration phase discarded).

- forward speed: the base velocity along the trunk's heading, mean over the steady part;
- mechanical cost of transport: sum_j int |w_j tau_j| dt / (m g d);
- hydraulic cost of transport: int sum_j (p_s Q_s - p_t Q_r) dt / (m g d);
- speed-tracking error |1 - v/v*|, foot-tracking error (base frame), variance of the horizontal
  CoP-CoM distance (the seed's trunk-motion estimator), joint-limit and torque margins, per-cycle values;
- torque tracking: RMS of tau - tau_ref over all joints (absolute, and relative to the RMS of tau_ref);
- over the joints with a hydraulic supply: the highest and lowest chamber pressure, the share of chamber
  samples at or below 10 kPa (cavitating) and the valve saturation, the share of samples with the spool at
  its stops (|xv| >= 0.99);
- margins a robot may not give (the transfer report): the lowest swing clearance (each swing's highest
  clearance of the foot sphere's lowest point over the ground under it, the minimum over the complete
  swings), the peak applied |torque| / limit and the peak chamber pressure / its joint's supply pressure.
"""
from __future__ import annotations

import math

import numpy as np

from hyq_cosim.cosim.master import Recorder

VALVE_SATURATED = 0.99      # |xv| at or above: the spool at its stops
CAVITATING = 1e4            # Pa: a chamber at or below (the actuator models clamp pressures at 0)
# an air phase shorter than this is contact chatter at a touch-down, not a swing (HyQ's shortest swings,
# 3 Hz at duty factor 0.5, last ~0.17 s)
MIN_SWING_S = 0.05
CLEARANCE_EVERY = 4         # samples between clearance checks within a swing: the 250 Hz controller period


def forward_velocity(rec: Recorder) -> np.ndarray:
    yaw = rec["base"][:, 3]
    v = rec["base_velocity"]
    return v[:, 0] * np.cos(yaw) + v[:, 1] * np.sin(yaw)


def min_swing_clearance(t: np.ndarray, in_contact: np.ndarray, feet_world: np.ndarray, foot_radius: float,
                        ground_height) -> float:
    """The lowest of the swings' peak clearances [m], NaN without a complete swing.

    A swing is a foot's run of samples out of contact, with contact before and after it and lasting at least
    ``MIN_SWING_S``; its clearance is the height of the foot sphere's lowest point (centre z - radius) over
    ``ground_height(xs, ys)`` (arrays), the ground under the foot, checked every ``CLEARANCE_EVERY`` samples."""
    peaks = []
    for foot in range(in_contact.shape[1]):
        air = (in_contact[:, foot] < 0.5).astype(np.int8)
        edges = np.diff(air)
        starts, ends = np.flatnonzero(edges == 1) + 1, np.flatnonzero(edges == -1) + 1   # [start, end)
        for start in starts:
            later = ends[ends > start]
            if not later.size:
                break                                 # the run's last air phase is cut off: incomplete
            end = later[0]
            if t[end - 1] - t[start] < MIN_SWING_S:
                continue
            samples = feet_world[start:end:CLEARANCE_EVERY, foot]
            peaks.append(float(np.max(samples[:, 2] - foot_radius - ground_height(samples[:, 0], samples[:, 1]))))
    return float(min(peaks)) if peaks else math.nan


def run_metrics(rec: Recorder, mass: float, desired_speed: float, discard_time: float, joint_lower, joint_upper,
                torque_limit, step_frequency: float, dt: float, gravity: float, *, foot_radius: float | None = None,
                ground_height=None, supply_pressure=None) -> dict:
    """The metrics above; the swing clearance needs ``foot_radius`` and ``ground_height(xs, ys)`` (the ground
    under a foot), the pressure margin the joints' ``supply_pressure`` [Pa] (NaN where none): else NaN."""
    weight = mass * gravity
    t = rec["t"]
    keep = t >= discard_time
    out = {"samples_scored": int(keep.sum())}
    if keep.sum() < 2:
        return {**out, "mean_speed_mps": math.nan, "cot_mech": math.nan, "cot_hydraulic": math.nan}
    base = rec["base"][keep]
    d_xy = np.linalg.norm(base[-1, :2] - base[0, :2])
    v = forward_velocity(rec)[keep]
    duration = t[keep][-1] - t[keep][0] + dt
    mech = float(np.abs(rec["qd"][keep] * rec["tau"][keep]).sum() * dt)
    hyd_power = rec["hydraulic_power"][keep]
    hyd = float(np.nansum(hyd_power) * dt) if np.isfinite(hyd_power).any() else math.nan
    lo, hi = np.asarray(joint_lower), np.asarray(joint_upper)
    q = rec["q"][keep]
    margin = np.minimum(q - lo, hi - q)
    foot_err = np.linalg.norm(rec["feet_base"][keep] - rec["feet_des"][keep], axis=2)
    cop, com = rec["cop"][keep], rec["com"][keep]
    tau_ref = rec["tau_ref"][keep]
    torque_rms = float(np.sqrt(np.mean((rec["tau"][keep] - tau_ref) ** 2)))
    hydraulic = np.isfinite(hyd_power).all(axis=0)        # joints with a supply (not ideal / electric)
    if hydraulic.any():
        pressures = np.concatenate([rec["p_A"][keep][:, hydraulic], rec["p_B"][keep][:, hydraulic]], axis=1)
        p_max, p_min = float(pressures.max()), float(pressures.min())
        saturation = float(np.mean(np.abs(rec["xv"][keep][:, hydraulic]) >= VALVE_SATURATED))
        cavitation = float(np.mean(pressures <= CAVITATING))
    else:
        p_max = p_min = saturation = cavitation = math.nan
    supply = np.broadcast_to(np.asarray(np.nan if supply_pressure is None else supply_pressure, float),
                             hydraulic.shape)
    supplied = hydraulic & np.isfinite(supply)
    if supplied.any():
        chamber_peak = np.maximum(rec["p_A"][keep], rec["p_B"][keep])[:, supplied].max(axis=0)
        pressure_ratio = float((chamber_peak / supply[supplied]).max())
    else:
        pressure_ratio = math.nan
    if foot_radius is not None and ground_height is not None:
        clearance = min_swing_clearance(t[keep], rec["in_contact"][keep], rec["feet_world"][keep], foot_radius,
                                        ground_height)
    else:
        clearance = math.nan
    dist = np.linalg.norm(cop[:, :2] - com[:, :2], axis=1)
    dist = dist[np.isfinite(dist)]
    out.update({
        "distance_m": float(d_xy),
        "mean_speed_mps": float(v.mean()),
        "speed_tracking_error": float(abs(1 - v.mean() / desired_speed)),
        "mechanical_work_J": mech,
        "hydraulic_energy_J": hyd,
        "cot_mech": mech / (weight * d_xy) if d_xy > 1e-3 else math.inf,
        "cot_hydraulic": hyd / (weight * d_xy) if d_xy > 1e-3 and math.isfinite(hyd) else math.nan,
        "foot_tracking_error_m": float(foot_err.mean()),
        "torque_tracking_rms_Nm": torque_rms,
        "torque_tracking_rel": torque_rms / float(np.sqrt(np.mean(tau_ref ** 2))) if np.any(tau_ref) else math.nan,
        "max_chamber_pressure_Pa": p_max,
        "min_chamber_pressure_Pa": p_min,
        "valve_saturation_fraction": saturation,
        "cavitation_fraction": cavitation,
        "cop_com_distance_variance_m2": float(np.var(dist)) if dist.size > 1 else math.nan,
        "min_joint_limit_margin_rad": float(margin.min()),
        "max_commanded_torque_ratio": float((np.abs(rec["tau_ref"][keep]) / torque_limit).max()),
        "max_torque_Nm": float(np.abs(rec["tau"][keep]).max()),
        "peak_torque_ratio": float((np.abs(rec["tau"][keep]) / torque_limit).max()),
        "peak_pressure_ratio": pressure_ratio,
        "min_swing_clearance_m": clearance,
        "max_roll_rad": float(np.abs(base[:, 5]).max()),
        "max_pitch_rad": float(np.abs(base[:, 4]).max()),
        "heading_change_rad": float(base[-1, 3] - base[0, 3]),
    })
    # per gait cycle (complete cycles of the steady part)
    period = 1.0 / step_frequency
    n_cycles = int(duration // period)
    if n_cycles >= 1:
        cycles = []
        t_keep = t[keep]
        power = np.abs(rec["qd"][keep] * rec["tau"][keep]).sum(axis=1)
        for c in range(n_cycles):
            sel = (t_keep >= t_keep[0] + c * period) & (t_keep < t_keep[0] + (c + 1) * period)
            dx = np.linalg.norm(base[sel][-1, :2] - base[sel][0, :2])
            cycles.append({"speed_mps": float(v[sel].mean()),
                           "cot_mech": float(power[sel].sum() * dt / (weight * dx)) if dx > 1e-4 else math.inf})
        out["cycles"] = cycles
        out["cycle_speed_std_mps"] = float(np.std([c["speed_mps"] for c in cycles]))
    return out

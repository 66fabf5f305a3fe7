"""The seed paper's rollout cost, eqs. (2)-(9), as a function of recorded signals.

R = φ + Σ_i r_i, summed over the samples i after the discarded acceleration phase, with
r = r_s + r_e + r_lim + r_τ + r_ft and φ = φ_tm + φ_fail:

- r_s  = w_s |1 − v/v*|                                  (dead band: errors below 5 % count as 0)
- r_e  = w_e Σ_j |ω_j τ_j| / v*   [J/m]                  (dead band: values below 70 J/m count as 0)
- r_lim = w_lim Σ_j exp(−(u (θ_lim,j − θ_j))²), u = 14, θ_lim the nearer limit of joint j
- r_τ  = w_τ Σ_j |1 − (τ_max,j − |τ_j|)/τ_max,j|   (= w_τ Σ_j |τ_j|/τ_max,j)
- r_ft = w_ft Σ_k ‖p_k − p_k*‖ (feet in the base frame; dead band: errors below 0.04 m count as 0)
- φ_tm = w_tm Var(‖p_CoP − p_CoM‖) (horizontal distance; dead band: a standard deviation below 0.01 m
  counts as 0), φ_fail = a large penalty if the robot slipped or fell.

Dead bands follow the seed's wording "values below are ignored": a value under its band contributes 0, a
value above it contributes in full. Energy (ours): the seed writes r_e with Σ|ω τ| / (m v*) but gives its
dead band as 70 J/m; per unit mass HyQ's trot needs only ~2 J/(kg m), so every rollout would fall below
the band and r_e would vanish. We keep the band's units, Σ|ω τ| / v* in J/m (a 0.5 m/s trot: ~200 J/m);
``CostWeights.energy_per_mass = True`` restores the literal formula. ``CostWeights.energy = "hydraulic"``
(ours) scores the power drawn from the supply instead, Σ_j (p_s Q_s − p_t Q_r) / v* (the recorded
``RolloutSignals.hydraulic_power``), with the same weight and the dead band in the same units, J/m: a
valve-controlled robot pays for flow at supply pressure, not for the work the actuators deliver. The seed sums r per controller time step; we sample the signals at the
controller period (``CostWeights.sample_period``, default 4 ms = 250 Hz) so R does not depend on the
simulator's step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


ENERGY_SOURCES = ("mechanical", "hydraulic")
# r_e's metre: at the desired speed, Σ|ω τ| / v* (the seed's), or the one actually travelled, Σ|ω τ| / v̄
# with v̄ the rollout's mean forward speed over the scored part (a true cost of transport: walking slower
# than desired then saves no energy per metre, it only costs speed)
ENERGY_PER = ("desired", "travelled")


@dataclass(frozen=True)
class CostWeights:
    w_s: float = 0.0375
    w_e: float = 0.0001
    w_lim: float = 0.25
    w_tau: float = 0.0025
    w_ft: float = 0.25
    w_tm: float = 1.0
    u_lim: float = 14.0                # 10 degree threshold
    band_speed: float = 0.05           # relative speed error
    band_energy: float = 70.0          # J/m
    band_foot: float = 0.04            # m
    band_trunk: float = 0.01           # m (standard deviation of the CoP-CoM distance)
    fail_penalty: float = 1000.0       # φ_fail (ours: the seed gives no number)
    energy_per_mass: bool = False      # divide r_e by the mass as the seed's formula (see module doc)
    discard_time: float = 2.0          # s of acceleration phase dropped before scoring (ours)
    sample_period: float = 0.004       # s, the controller period the running cost is summed at
    energy: str = "mechanical"         # r_e from Σ|ω τ| ("mechanical") or from the supply's power ("hydraulic")
    energy_per: str = "desired"        # r_e per metre at the desired speed (the seed's) or "travelled"

    def __post_init__(self):
        if self.energy not in ENERGY_SOURCES:
            raise ValueError(f"energy = {self.energy!r}: use one of {', '.join(ENERGY_SOURCES)}")
        if self.energy_per not in ENERGY_PER:
            raise ValueError(f"energy_per = {self.energy_per!r}: use one of {', '.join(ENERGY_PER)}")


@dataclass
class RolloutSignals:
    """Signals of one rollout sampled at ``CostWeights.sample_period`` (n samples)."""
    t: np.ndarray                  # (n,) s
    forward_velocity: np.ndarray   # (n,) m/s
    joint_velocities: np.ndarray   # (n, 12) rad/s
    joint_torques: np.ndarray      # (n, 12) N m
    joint_angles: np.ndarray       # (n, 12) rad
    foot_positions: np.ndarray     # (n, 4, 3) base frame
    foot_positions_desired: np.ndarray
    cop: np.ndarray                # (n, 3) world
    com: np.ndarray                # (n, 3) world
    joint_lower: np.ndarray        # (12,)
    joint_upper: np.ndarray
    torque_limits: np.ndarray      # (12,)
    mass: float
    desired_speed: float
    failed: bool = False
    hydraulic_power: np.ndarray | None = None   # (n, 12) W, p_s Q_s - p_t Q_r per joint (energy = "hydraulic")


@dataclass
class CostTerms:
    r_s: float = 0.0
    r_e: float = 0.0
    r_lim: float = 0.0
    r_tau: float = 0.0
    r_ft: float = 0.0
    phi_tm: float = 0.0
    phi_fail: float = 0.0
    samples: int = 0
    extra: dict = field(default_factory=dict)

    @property
    def total(self) -> float:
        return self.r_s + self.r_e + self.r_lim + self.r_tau + self.r_ft + self.phi_tm + self.phi_fail

    def as_dict(self) -> dict:
        return {"r_s": self.r_s, "r_e": self.r_e, "r_lim": self.r_lim, "r_tau": self.r_tau, "r_ft": self.r_ft,
                "phi_tm": self.phi_tm, "phi_fail": self.phi_fail, "total": self.total, "samples": self.samples}


def libm_exp(x: np.ndarray) -> np.ndarray:
    """exp of every element by the C library (math.exp), not np.exp: numpy picks its exp per CPU, and its
    AVX-512 code differs from the C library's in the last bit of about 1 value in 20, so a rollout's cost,
    and a chaotic cobblestone learning after it, would depend on the machine (issue 27)."""
    x = np.asarray(x, dtype=float)
    return np.fromiter(map(math.exp, x.ravel().tolist()), float, x.size).reshape(x.shape)


def _band(x: np.ndarray, band: float) -> np.ndarray:
    return np.where(x < band, 0.0, x)


def running_cost_per_sample(sig: RolloutSignals, w: CostWeights = CostWeights()) -> dict[str, np.ndarray]:
    """Each running term per sample (no discarding): the pieces R sums."""
    v_des = sig.desired_speed
    if not v_des > 0:
        raise ValueError(f"desired_speed = {v_des} must be > 0 m/s")
    speed_err = np.abs(1.0 - sig.forward_velocity / v_des)
    power = energy_power(sig, w)
    energy = power / metre_speed(sig, w) / (sig.mass if w.energy_per_mass else 1.0)   # J/m (or J/(kg m))
    dist = np.minimum(sig.joint_upper - sig.joint_angles, sig.joint_angles - sig.joint_lower)
    lim = libm_exp(-(w.u_lim * dist) ** 2).sum(axis=1)
    tau = np.abs(1.0 - (sig.torque_limits - np.abs(sig.joint_torques)) / sig.torque_limits).sum(axis=1)
    foot_err = np.linalg.norm(sig.foot_positions - sig.foot_positions_desired, axis=2)   # (n, 4)
    return {
        "r_s": w.w_s * _band(speed_err, w.band_speed),
        "r_e": w.w_e * _band(energy, w.band_energy),
        "r_lim": w.w_lim * lim,
        "r_tau": w.w_tau * tau,
        "r_ft": w.w_ft * _band(foot_err, w.band_foot).sum(axis=1),
    }


def metre_speed(sig: RolloutSignals, w: CostWeights = CostWeights()) -> float:
    """The speed that turns r_e's power into energy per metre: v* (``energy_per="desired"``) or the
    rollout's mean forward speed over the scored samples (``"travelled"``; at least 0.1 v*, so a robot
    that stands still is scored as very expensive rather than infinitely so)."""
    if w.energy_per == "desired":
        return sig.desired_speed
    keep = sig.t >= w.discard_time
    v = float(np.mean(sig.forward_velocity[keep])) if keep.any() else sig.desired_speed
    return max(v, 0.1 * sig.desired_speed)


def energy_power(sig: RolloutSignals, w: CostWeights = CostWeights()) -> np.ndarray:
    """The power r_e scores, per sample [W]: Σ_j |ω_j τ_j| (mechanical) or Σ_j (p_s Q_s − p_t Q_r)_j
    (hydraulic: drawn from the supply; negative where a chamber pushes oil back into it)."""
    if w.energy == "mechanical":
        return np.abs(sig.joint_velocities * sig.joint_torques).sum(axis=1)
    p = sig.hydraulic_power
    if p is None:
        raise ValueError('energy = "hydraulic" needs RolloutSignals.hydraulic_power (n, joints) [W]')
    p = np.asarray(p, float)
    if p.shape != sig.joint_velocities.shape:
        raise ValueError(f"hydraulic_power has shape {p.shape}; need {sig.joint_velocities.shape} (samples, joints)")
    if not np.isfinite(p).all():
        bad = sorted(set(np.flatnonzero(~np.isfinite(p).all(axis=0)).tolist()))
        raise ValueError(f'energy = "hydraulic": hydraulic_power is not finite for joint(s) {bad} (no hydraulic '
                         'supply there: an ideal or electric actuator); use energy = "mechanical" for such a set')
    return p.sum(axis=1)


def terminal_trunk_motion(cop: np.ndarray, com: np.ndarray, w: CostWeights = CostWeights()) -> float:
    d = np.linalg.norm(cop[:, :2] - com[:, :2], axis=1)
    d = d[np.isfinite(d)]          # no CoP while no foot touches
    if d.size < 2:
        return 0.0
    var = float(np.var(d))
    return 0.0 if np.sqrt(var) < w.band_trunk else w.w_tm * var


def rollout_cost(sig: RolloutSignals, w: CostWeights = CostWeights()) -> CostTerms:
    """Every term of R for one rollout, the acceleration phase (t < discard_time) dropped."""
    keep = sig.t >= w.discard_time
    terms = CostTerms(samples=int(keep.sum()))
    if terms.samples:
        per = running_cost_per_sample(sig, w)
        for name, values in per.items():
            setattr(terms, name, float(values[keep].sum()))
        terms.phi_tm = terminal_trunk_motion(sig.cop[keep], sig.com[keep], w)
    if sig.failed:
        terms.phi_fail = w.fail_penalty
    return terms


@dataclass
class EarlyAbort:
    """Seed: after five gait cycles, estimate the rollout's cost; stop it if above 150 % of the policy's.

    The estimate extrapolates the running cost scored so far to the full scored duration (the terminal
    terms are added as they stand), so it is comparable with a complete rollout's cost. The check waits
    for at least one scored cycle after the discarded acceleration phase (ours: fast gaits reach five
    cycles before any data is scored).
    """
    policy_cost: float
    rollout_duration: float
    gait_period: float
    weights: CostWeights = CostWeights()
    cycles: int = 5
    ratio: float = 1.5
    min_scored_cycles: int = 1

    @property
    def check_time(self) -> float:
        return max(self.cycles * self.gait_period,
                   self.weights.discard_time + self.min_scored_cycles * self.gait_period)

    def estimate(self, running_so_far: float, terminal_so_far: float, t_now: float) -> float:
        scored = max(t_now - self.weights.discard_time, 0.0)
        total = max(self.rollout_duration - self.weights.discard_time, 0.0)
        if scored <= 0:
            return terminal_so_far
        return running_so_far * total / scored + terminal_so_far

    def should_abort(self, running_so_far: float, terminal_so_far: float, t_now: float) -> tuple[bool, float]:
        """(abort?, estimated cost); never aborts before five cycles or without a finite policy cost."""
        est = self.estimate(running_so_far, terminal_so_far, t_now)
        if t_now < self.check_time or not np.isfinite(self.policy_cost):
            return False, est
        return est > self.ratio * self.policy_cost, est

"""PI² (episodic, black-box form) as used in the seed paper, and PI²-CMA.

Ask/tell interface, free of any simulator::

    opt = PI2(mean=theta0, sigma=sigma0, lower=lo, upper=hi, seed=1)
    while not opt.converged:
        batch = opt.ask()                    # 8 samples in the first update, then 2
        opt.tell(batch, [rollout(x) for x in batch])
        opt.record_policy_cost(rollout(opt.mean))   # noise-free policy: the learning curve

Seed specifics (METHOD.md): Q = 8 rollouts per update; the first update samples 8, later updates sample 2
new ones and reuse the best 6 evaluated so far; weights P_k ∝ exp(−h (S_k − min S)/(max S − min S)) with
h = 10; samples stay in the admissible region (rejection, then reflection; never clipped onto a bound).
PI²-CMA (Stulp & Sigaud 2012) also adapts the exploration covariance from the same weights.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def pi2_weights(costs: np.ndarray, h: float = 10.0) -> np.ndarray:
    """Normalised weights exp(−h (S − min S)/(max S − min S)); uniform when all costs are equal."""
    costs = np.asarray(costs, dtype=float)
    if costs.ndim != 1 or costs.size == 0:
        raise ValueError("costs must be a non-empty 1-D array")
    if not np.all(np.isfinite(costs)):
        raise ValueError("costs must be finite (score failed rollouts with a large finite penalty)")
    span = costs.max() - costs.min()
    if span <= 0:
        return np.full(costs.size, 1.0 / costs.size)
    w = np.exp(-h * (costs - costs.min()) / span)
    return w / w.sum()


def policy_cost_converged(costs: list[float], tol: float, window: int) -> bool:
    """The mean policy cost of the last ``window`` updates differs from that of the ``window`` before by
    less than ``tol`` (relative). Means, not single updates: on rough terrain, or when the policy keeps
    moving inside a flat valley, single noise-free evaluations wander by a few per cent."""
    if len(costs) < 2 * window:
        return False
    last = float(np.mean(costs[-window:]))
    before = float(np.mean(costs[-2 * window:-window]))
    return abs(last - before) / max(abs(before), 1e-12) < tol


def sample_in_box(rng: np.random.Generator, mean: np.ndarray, cov: np.ndarray, lower: np.ndarray,
                  upper: np.ndarray, tries: int = 100) -> np.ndarray:
    """A Gaussian sample inside [lower, upper]: rejection first; reflection at the bounds as a fallback."""
    L = np.linalg.cholesky(cov)
    for _ in range(tries):
        x = mean + L @ rng.standard_normal(mean.size)
        if np.all(x >= lower) and np.all(x <= upper):
            return x
    x = mean + L @ rng.standard_normal(mean.size)
    width = upper - lower
    # reflect into the box (a triangle wave of period 2*width)
    y = np.mod(x - lower, 2 * width)
    return lower + np.where(y > width, 2 * width - y, y)


@dataclass
class Rollout:
    params: np.ndarray
    cost: float


@dataclass
class PI2:
    mean: np.ndarray
    sigma: np.ndarray                 # exploration standard deviation per variable
    lower: np.ndarray
    upper: np.ndarray
    seed: int = 0
    rollouts_per_update: int = 8
    new_per_update: int = 2
    h: float = 10.0
    adapt_covariance: bool = False    # True: PI²-CMA
    min_sigma_fraction: float = 0.05  # PI²-CMA: floor on each variable's std, relative to its initial sigma
    cov_rate: float = 0.3             # PI²-CMA: blend of the new weighted covariance into the old one
    tol: float = 1e-2                 # relative change of the policy cost for convergence
    window: int = 5                   # ... between the means of two consecutive windows of updates
    updates: int = 0
    pool: list[Rollout] = field(default_factory=list)
    policy_costs: list[float] = field(default_factory=list)

    def __post_init__(self):
        self.mean = np.array(self.mean, dtype=float)
        n = self.mean.size
        self.sigma = np.broadcast_to(np.asarray(self.sigma, dtype=float), (n,)).copy()
        self.lower = np.broadcast_to(np.asarray(self.lower, dtype=float), (n,)).copy()
        self.upper = np.broadcast_to(np.asarray(self.upper, dtype=float), (n,)).copy()
        if np.any(self.sigma <= 0):
            raise ValueError("sigma must be > 0 for every variable")
        if np.any(self.lower >= self.upper):
            bad = np.flatnonzero(self.lower >= self.upper)
            raise ValueError(f"admissible region empty for variable(s) {bad.tolist()}: need lower < upper")
        if np.any(self.mean < self.lower) or np.any(self.mean > self.upper):
            bad = np.flatnonzero((self.mean < self.lower) | (self.mean > self.upper))
            raise ValueError(f"initial mean outside the admissible region for variable(s) {bad.tolist()}")
        if not 0 < self.new_per_update <= self.rollouts_per_update:
            raise ValueError("need 0 < new_per_update <= rollouts_per_update")
        self.cov = np.diag(self.sigma ** 2)
        self._sigma0 = self.sigma.copy()
        self.rng = np.random.default_rng(self.seed)

    @property
    def reuse(self) -> int:
        return self.rollouts_per_update - self.new_per_update

    def ask(self) -> list[np.ndarray]:
        n = self.rollouts_per_update if self.updates == 0 else self.new_per_update
        return [sample_in_box(self.rng, self.mean, self.cov, self.lower, self.upper) for _ in range(n)]

    def elites(self) -> list[Rollout]:
        """The best ``reuse`` rollouts evaluated so far (reused in the next update)."""
        return sorted(self.pool, key=lambda r: r.cost)[:self.reuse]

    def tell(self, params: list[np.ndarray], costs: list[float]) -> np.ndarray:
        """Update the policy from the new rollouts plus the reused elites; returns the weights used."""
        if len(params) != len(costs):
            raise ValueError("params and costs differ in length")
        new = [Rollout(np.asarray(p, dtype=float), float(c)) for p, c in zip(params, costs)]
        batch = (self.elites() if self.updates > 0 else []) + new
        theta = np.array([r.params for r in batch])
        w = pi2_weights(np.array([r.cost for r in batch]), self.h)
        old_mean = self.mean
        self.mean = w @ theta
        if self.adapt_covariance:
            d = theta - old_mean
            # blending keeps the estimate from collapsing onto the single best sample when h is large
            cov = (1 - self.cov_rate) * self.cov + self.cov_rate * ((w[:, None] * d).T @ d)
            # The floor is a clamp on the diagonal, as dmpbbo's UpdaterCovarAdaptation (diagonal_min) does:
            # no variable explores less than min_sigma_fraction of its initial sigma. (Adding the floor every
            # update, as before, settled at floor / cov_rate, ~3.3x the documented variance.)
            idx = np.diag_indices_from(cov)
            cov[idx] = np.maximum(cov[idx], (self.min_sigma_fraction * self._sigma0) ** 2)
            self.cov = cov
        self.pool = sorted(self.pool + new, key=lambda r: r.cost)[:max(self.reuse, 1)]
        self.updates += 1
        return w

    def record_policy_cost(self, cost: float) -> None:
        self.policy_costs.append(float(cost))

    @property
    def converged(self) -> bool:
        return policy_cost_converged(self.policy_costs, self.tol, self.window)

    def state_dict(self) -> dict:
        """Everything needed to resume exactly (JSON-serialisable apart from the RNG state dict)."""
        return {"mean": self.mean.tolist(), "cov": self.cov.tolist(), "updates": self.updates,
                "pool": [(r.params.tolist(), r.cost) for r in self.pool], "policy_costs": self.policy_costs,
                "rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        self.mean = np.array(state["mean"])
        self.cov = np.array(state["cov"])
        self.updates = int(state["updates"])
        self.pool = [Rollout(np.array(p), float(c)) for p, c in state["pool"]]
        self.policy_costs = list(state["policy_costs"])
        self.rng.bit_generator.state = state["rng"]

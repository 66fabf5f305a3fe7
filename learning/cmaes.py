"""CMA-ES through the ``cma`` package, behind the same ask/tell interface as :class:`learning.pi2.PI2`.

A baseline for comparison (``--algorithm cma-es``): pycma's own sampling, step-size and covariance
adaptation, with its bound handling keeping samples in the admissible region.
"""
from __future__ import annotations

import numpy as np

import cma

from .pi2 import policy_cost_converged


class CMAES:
    def __init__(self, mean, sigma, lower, upper, seed: int = 0, popsize: int = 8, tol: float = 1e-2,
                 window: int = 5):
        mean = np.asarray(mean, dtype=float)
        n = mean.size
        sigma = np.broadcast_to(np.asarray(sigma, dtype=float), (n,))
        self.lower = np.broadcast_to(np.asarray(lower, dtype=float), (n,)).copy()
        self.upper = np.broadcast_to(np.asarray(upper, dtype=float), (n,)).copy()
        if np.any(self.lower >= self.upper):
            raise ValueError("admissible region empty: need lower < upper for every variable")
        if np.any(mean < self.lower) or np.any(mean > self.upper):
            raise ValueError("initial mean outside the admissible region")
        scale = float(sigma.max())
        opts = {"bounds": [self.lower.tolist(), self.upper.tolist()], "seed": int(seed) + 1,
                "popsize": popsize, "CMA_stds": (sigma / scale).tolist(), "verbose": -9}
        self.es = cma.CMAEvolutionStrategy(mean.tolist(), scale, opts)
        self.tol, self.window = tol, window
        self.updates = 0
        self.policy_costs: list[float] = []

    @property
    def mean(self) -> np.ndarray:
        return np.clip(np.asarray(self.es.mean, dtype=float), self.lower, self.upper)

    def ask(self) -> list[np.ndarray]:
        return [np.asarray(x, dtype=float) for x in self.es.ask()]

    def tell(self, params, costs) -> None:
        self.es.tell([list(p) for p in params], [float(c) for c in costs])
        self.updates += 1

    def record_policy_cost(self, cost: float) -> None:
        self.policy_costs.append(float(cost))

    @property
    def converged(self) -> bool:
        return policy_cost_converged(self.policy_costs, self.tol, self.window)

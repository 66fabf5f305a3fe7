"""Convergence of a learning curve: the seed's 1e-2 threshold on the relative change of a window mean.

    conv = WindowConvergence(tol=1e-2, window=5)
    for update in ...:
        conv.add(validation_cost)      # e.g. the policy's mean cost on the fixed validation terrains
        if conv.converged:
            break

Means of windows, not single updates: on rough terrain, or while the policy moves inside a flat valley,
single noise-free evaluations wander by a few per cent. Feed it a series whose noise does not change from
update to update (the same validation terrains every time); on a series evaluated on a new terrain each
update the test fires, or not, by chance.
"""
from __future__ import annotations

import math

import numpy as np

from .state import StateError, check_header, field


def policy_cost_converged(costs: list[float], tol: float, window: int) -> bool:
    """The mean of the last ``window`` costs differs from that of the ``window`` before by less than
    ``tol`` (relative to the earlier mean)."""
    if len(costs) < 2 * window:
        return False
    last = float(np.mean(costs[-window:]))
    before = float(np.mean(costs[-2 * window:-window]))
    return abs(last - before) / max(abs(before), 1e-12) < tol


class WindowConvergence:
    """The convergence test on a cost series (one value per update), with its history as plain data."""

    FORMAT, VERSION = "learning.convergence.WindowConvergence", 1

    def __init__(self, tol: float = 1e-2, window: int = 5):
        if not (isinstance(tol, (int, float)) and tol > 0):
            raise ValueError(f"tol must be a number > 0 (the seed: 1e-2), got {tol!r}")
        if not (isinstance(window, int) and window >= 1):
            raise ValueError(f"window must be an int >= 1 (updates per window), got {window!r}")
        self.tol, self.window = float(tol), window
        self.costs: list[float] = []

    def add(self, cost: float) -> bool:
        """Append one update's cost; returns :attr:`converged`."""
        cost = float(cost)
        if not math.isfinite(cost):
            raise ValueError(f"cost must be finite (score a failed evaluation with a finite penalty), got {cost}")
        self.costs.append(cost)
        return self.converged

    @property
    def relative_change(self) -> float | None:
        """|mean(last window) − mean(window before)| / |mean(window before)|; None until 2 windows exist."""
        if len(self.costs) < 2 * self.window:
            return None
        last = float(np.mean(self.costs[-self.window:]))
        before = float(np.mean(self.costs[-2 * self.window:-self.window]))
        return abs(last - before) / max(abs(before), 1e-12)

    @property
    def converged(self) -> bool:
        return policy_cost_converged(self.costs, self.tol, self.window)

    def state_dict(self) -> dict:
        return {"format": self.FORMAT, "version": self.VERSION, "tol": self.tol, "window": self.window,
                "costs": list(self.costs)}

    @classmethod
    def from_state(cls, d: dict) -> "WindowConvergence":
        check_header(d, cls.FORMAT, cls.VERSION)
        where = "convergence"
        try:
            conv = cls(field(d, "tol", float, where), field(d, "window", int, where))
        except StateError:
            raise
        except ValueError as exc:
            raise StateError(f"{where}: {exc}") from None
        costs = field(d, "costs", list, where)
        for k, c in enumerate(costs):
            if isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c):
                raise StateError(f"{where}.costs[{k}]: expected a finite number, got {c!r}")
        conv.costs = [float(c) for c in costs]
        return conv

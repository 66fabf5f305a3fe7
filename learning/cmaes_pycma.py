"""CMA-ES through ``cma.CMAEvolutionStrategy``: the implementation behind ``--algorithm cma-es`` until
:mod:`learning.cmaes` moved to pycma's CPU-independent ``purecma``. Kept so that a run begun with it (a
version-1 checkpoint) resumes where it was; :meth:`learning.cmaes.CMAES.from_state` hands such a state here.

pycma's own sampling, step-size and covariance adaptation, with its bound handling keeping samples in the
admissible region, normal numbers from a ``numpy.random.RandomState`` owned by this object. Its samples
go through numpy's exp and the BLAS, whose last bits depend on the CPU's kernels: a state replays only on
a machine that computes like the one that wrote it, and the replay checks every re-drawn sample.
"""
from __future__ import annotations

from collections.abc import Sequence

import cma
import numpy as np

from .cmaes import ReplayedStrategy
from .pi2 import Batch, checked_tell


class PycmaCMAES(ReplayedStrategy):
    VERSION = 1

    def _start(self, mean: np.ndarray, sigma: np.ndarray, seed: int, popsize: int) -> None:
        self._randn = np.random.RandomState(seed + 1)
        scale = float(sigma.max())
        opts = {"bounds": [self.lower.tolist(), self.upper.tolist()], "seed": np.nan, "randn": self._randn.randn,
                "popsize": popsize, "CMA_stds": (sigma / scale).tolist(), "verbose": -9}
        self.es = cma.CMAEvolutionStrategy(mean.tolist(), scale, opts)

    @property
    def mean(self) -> np.ndarray:
        return np.clip(np.asarray(self.es.mean, dtype=float), self.lower, self.upper)

    def ask(self) -> Batch:
        """The next generation (``popsize`` new samples); the same one again until :meth:`tell`."""
        if self.pending is None:
            self.pending = Batch(self.updates, [np.asarray(x, dtype=float) for x in self.es.ask()])
        return self.pending

    def tell(self, batch: Sequence, costs: Sequence[float]) -> None:
        pending, costs = checked_tell(self.pending, batch, costs)
        if not np.all(np.isfinite(costs)):
            raise ValueError("costs must be finite (score failed rollouts with a large finite penalty)")
        self.es.tell([x.tolist() for x in pending], costs)
        self._told(pending, costs)

    def _rng_plain(self) -> dict:
        name, key, pos, has_gauss, cached = self._randn.get_state()
        return {"bit_generator": name, "key": [int(k) for k in key], "pos": int(pos),
                "has_gauss": int(has_gauss), "cached_gaussian": float(cached)}

    @classmethod
    def _divergence(cls, d: dict) -> str:
        # with the same cma the likely cause is the machine: pycma samples through numpy's exp and the BLAS,
        # whose kernels (and last bits) numpy and OpenBLAS choose per CPU (measured, issue 27)
        return (f"the same cma {d.get('cma_version')}: was the state written on another CPU? pycma's sampling uses "
                "numpy's exp and the BLAS, whose last bits depend on the CPU's kernels, so a CMA-ES checkpoint "
                "resumes only on a machine that computes like the one that wrote it")

    @classmethod
    def from_state(cls, d: dict) -> "PycmaCMAES":
        return cls._replay(d)

"""CMA-ES through ``cma.CMAEvolutionStrategy``: the implementation behind ``--algorithm cma-es`` until
:mod:`learning.cmaes` moved to pycma's CPU-independent ``purecma``. Kept so that a run begun with it (a
version-1 checkpoint) resumes where it was; :meth:`learning.cmaes.CMAES.from_state` hands such a state here.

pycma's own sampling, step-size and covariance adaptation, with its bound handling keeping samples in the
admissible region, normal numbers from a ``numpy.random.RandomState`` owned by this object. Its samples
go through numpy's exp and the BLAS, whose last bits depend on the CPU's kernels: a state replays only on
a machine that computes like the one that wrote it, and the replay checks every re-drawn sample.
"""
from __future__ import annotations

import logging
from collections.abc import Sequence

import cma
import numpy as np

from . import state as st
from .convergence import WindowConvergence
from .pi2 import Batch, checked_tell, same_params

log = logging.getLogger(__name__)


class PycmaCMAES:
    FORMAT = "learning.cmaes.CMAES"
    VERSION = 1

    def __init__(self, mean, sigma, lower, upper, seed: int = 0, popsize: int = 8, tol: float = 1e-2,
                 window: int = 5):
        mean = np.asarray(mean, dtype=float)
        n = mean.size
        sigma = np.broadcast_to(np.asarray(sigma, dtype=float), (n,)).copy()
        self.lower = np.broadcast_to(np.asarray(lower, dtype=float), (n,)).copy()
        self.upper = np.broadcast_to(np.asarray(upper, dtype=float), (n,)).copy()
        if np.any(sigma <= 0):
            raise ValueError("sigma must be > 0 for every variable")
        if np.any(self.lower >= self.upper):
            raise ValueError("admissible region empty: need lower < upper for every variable")
        if np.any(mean < self.lower) or np.any(mean > self.upper):
            raise ValueError("initial mean outside the admissible region")
        if not (isinstance(popsize, int) and popsize >= 2):
            raise ValueError(f"popsize must be an int >= 2, got {popsize!r}")
        self._config = {"mean": mean.tolist(), "sigma": sigma.tolist(), "lower": self.lower.tolist(),
                        "upper": self.upper.tolist(), "seed": int(seed), "popsize": popsize,
                        "tol": float(tol), "window": int(window)}
        self._randn = np.random.RandomState(int(seed) + 1)
        scale = float(sigma.max())
        opts = {"bounds": [self.lower.tolist(), self.upper.tolist()], "seed": np.nan, "randn": self._randn.randn,
                "popsize": popsize, "CMA_stds": (sigma / scale).tolist(), "verbose": -9}
        self.es = cma.CMAEvolutionStrategy(mean.tolist(), scale, opts)
        self.convergence = WindowConvergence(tol, window)
        self.updates = 0
        self.pending: Batch | None = None
        self.history: list[tuple[list[list[float]], list[float]]] = []   # per told generation: samples, costs

    @property
    def mean(self) -> np.ndarray:
        return np.clip(np.asarray(self.es.mean, dtype=float), self.lower, self.upper)

    @property
    def policy_costs(self) -> list[float]:
        return self.convergence.costs

    def ask(self) -> Batch:
        """The next generation (``popsize`` new samples); the same one again until :meth:`tell`."""
        if self.pending is None:
            self.pending = Batch(self.updates, [np.asarray(x, dtype=float) for x in self.es.ask()])
        return self.pending

    def tell(self, batch: Sequence, costs: Sequence[float]) -> None:
        pending, costs = checked_tell(self.pending, batch, costs)
        if not np.all(np.isfinite(costs)):
            raise ValueError("costs must be finite (score failed rollouts with a large finite penalty)")
        params = [x.tolist() for x in pending]
        self.es.tell(params, costs)
        self.history.append((params, costs))
        self.updates += 1
        self.pending = None

    def record_policy_cost(self, cost: float) -> None:
        self.convergence.add(cost)

    @property
    def converged(self) -> bool:
        return self.convergence.converged

    # --- checkpoint as plain data (a replayable record) ---------------------------------------------

    def _rng_plain(self) -> dict:
        name, key, pos, has_gauss, cached = self._randn.get_state()
        return {"bit_generator": name, "key": [int(k) for k in key], "pos": int(pos),
                "has_gauss": int(has_gauss), "cached_gaussian": float(cached)}

    def state_dict(self) -> dict:
        return {"format": self.FORMAT, "version": self.VERSION, "cma_version": cma.__version__,
                "config": dict(self._config),
                "generations": [{"params": p, "costs": c} for p, c in self.history],
                "pending": None if self.pending is None else self.pending.to_plain(),
                "convergence": self.convergence.state_dict(), "rng": self._rng_plain()}

    @classmethod
    def from_state(cls, d: dict) -> "PycmaCMAES":
        """Rebuild by replaying the recorded generations; :class:`~learning.state.StateError` if ``d`` is
        not a valid state or does not replay exactly."""
        st.check_header(d, cls.FORMAT, cls.VERSION)
        cfg = st.field(d, "config", dict, "state")
        n = len(st.field(cfg, "mean", list, "config"))
        kwargs = {k: st.array(cfg, k, "config", (n,)) for k in ("mean", "sigma", "lower", "upper")}
        for key, kind in (("seed", int), ("popsize", int), ("tol", float), ("window", int)):
            kwargs[key] = st.field(cfg, key, kind, "config")
        try:
            opt = cls(**kwargs)
        except ValueError as exc:
            raise st.StateError(f"state.config is not a valid CMAES setup: {exc}") from None
        written_by = d.get("cma_version")
        if written_by != cma.__version__:
            log.warning("CMA-ES state written with cma %s, replayed with cma %s", written_by, cma.__version__)
        generations = st.field(d, "generations", list, "state")
        for g, gen in enumerate(generations):
            where = f"state.generations[{g}]"
            params = st.field(gen, "params", list, where)
            costs = st.array(gen, "costs", where, (len(params),))
            recorded = [st.array({"x": p}, "x", f"{where}.params[{k}]", (n,)) for k, p in enumerate(params)]
            batch = opt.ask()
            if not same_params(batch, recorded):
                # with the same cma the likely cause is the machine: pycma samples through numpy's exp and the
                # BLAS, whose kernels (and last bits) numpy and OpenBLAS choose per CPU (measured, issue 27)
                cause = (f"state written with cma {written_by}, this is cma {cma.__version__}" if written_by != cma.__version__
                         else f"the same cma {written_by}: was the state written on another CPU? pycma's sampling uses "
                              "numpy's exp and the BLAS, whose last bits depend on the CPU's kernels, so a CMA-ES "
                              "checkpoint resumes only on a machine that computes like the one that wrote it")
                raise st.StateError(f"{where}: replay diverged (the re-drawn samples differ from the recorded "
                                    f"ones; {cause})")
            opt.tell(batch, costs.tolist())
        pending = st.field(d, "pending", (dict, type(None)), "state")
        if pending is not None:
            recorded = Batch.from_plain(pending, n, "state.pending")
            if recorded.update != opt.updates or not same_params(opt.ask(), recorded):
                raise st.StateError("state.pending: replay diverged (the pending generation differs)")
        if st.field(d, "rng", dict, "state") != opt._rng_plain():
            raise st.StateError("state.rng: the replayed generator state differs from the recorded one")
        opt.convergence = WindowConvergence.from_state(st.field(d, "convergence", dict, "state"))
        return opt

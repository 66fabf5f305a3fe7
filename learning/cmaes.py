"""CMA-ES through the ``cma`` package, behind the same ask/tell protocol as :class:`learning.pi2.PI2`.

The algorithm is pycma's own reference implementation, ``cma.more_algorithms.purecma`` (Hansen's CMA-ES
with cumulative step-size adaptation, rank-one and rank-mu covariance updates), with pycma's
``BoundTransform`` keeping samples in the admissible region and each variable's exploration scale as the
initial standard deviations (pycma's ``CMA_stds``).

Why not ``cma.CMAEvolutionStrategy``: it samples through numpy's exp and the BLAS/LAPACK, whose kernels
(and last bits) numpy and OpenBLAS choose per CPU, so the same seed learned another policy on another
machine (measured, issue 27: four hashes from one run under four kernel choices on one AVX-512 machine),
a committed learning did not rerun elsewhere and a checkpoint did not resume on another machine.
purecma is plain Python floats (its eigendecomposition too): IEEE arithmetic, Python's ``sum`` and the C
library's exp/log/pow, as the cost's (``learning.cost.libm_exp``). So its bits do not depend on numpy's or
OpenBLAS's kernels; they do on the Python version (3.12 made ``sum`` of floats compensated) and on glibc's
choice of its FMA or non-FMA exp/log/pow (every x86-64 CPU since 2013 has FMA; turned off by hand, a few
in 10^4 results move). Both are recorded with every result. Normal numbers come from a ``random.Random``
owned by this object (the caller's generators are left alone).

Checkpoint: ``state_dict()`` records the configuration and every generation's samples and costs;
``from_state()`` rebuilds the strategy by replaying them from the same seed (a deterministic replay is
exact). The replay checks every re-drawn sample and the final generator state against the recorded ones,
so a state that does not replay bit for bit (corrupt, or a cma release that samples differently) is a
:class:`~learning.state.StateError`, not a silent drift. A version-1 state (a run begun with
``CMAEvolutionStrategy``) resumes with that implementation (:mod:`learning.cmaes_pycma`).

Terrain noise: CMA-ES reuses no elites (comma selection: every generation is ranked afresh), so there is
nothing to re-evaluate or age; its batches never ask for re-evaluations. What applies is common random
numbers (one terrain for all rollouts of ``batch.update``) and the convergence test on a validation
series. Its ranking is invariant to the size of a lucky draw, and a lucky draw counts for one generation.
"""
from __future__ import annotations

import logging
import platform
import random
from collections.abc import Sequence

import cma
import numpy as np
from cma.boundary_handler import BoundTransform
from cma.more_algorithms import purecma
from cma.recombination_weights import RecombinationWeights

from . import state as st
from .convergence import WindowConvergence
from .pi2 import Batch, checked_tell, same_params

log = logging.getLogger(__name__)


class ReplayedStrategy:
    """What both CMA-ES implementations share: the set-up's checks, the convergence series, and a checkpoint
    that records every generation and is restored by replaying them (the strategy's own state is not plain
    data; a deterministic replay is exact). A subclass builds its strategy in ``_start`` and provides
    ``ask``, ``tell``, ``mean``, ``_rng_plain`` and the cause ``_divergence`` gives for a replay that moved."""
    FORMAT = "learning.cmaes.CMAES"
    VERSION = 0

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
        self._start(mean, sigma, int(seed), popsize)
        self.convergence = WindowConvergence(tol, window)
        self.updates = 0
        self.pending: Batch | None = None
        self.history: list[tuple[list[list[float]], list[float]]] = []   # per told generation: samples, costs

    def _start(self, mean: np.ndarray, sigma: np.ndarray, seed: int, popsize: int) -> None:
        raise NotImplementedError

    @property
    def policy_costs(self) -> list[float]:
        return self.convergence.costs

    def record_policy_cost(self, cost: float) -> None:
        self.convergence.add(cost)

    @property
    def converged(self) -> bool:
        return self.convergence.converged

    def _told(self, pending: Batch, costs) -> None:
        self.history.append(([x.tolist() for x in pending], list(costs)))
        self.updates += 1
        self.pending = None

    # --- checkpoint as plain data (a replayable record) ---------------------------------------------

    def _state_extra(self) -> dict:
        return {}

    def state_dict(self) -> dict:
        return {"format": self.FORMAT, "version": self.VERSION, "cma_version": cma.__version__,
                **self._state_extra(), "config": dict(self._config),
                "generations": [{"params": p, "costs": c} for p, c in self.history],
                "pending": None if self.pending is None else self.pending.to_plain(),
                "convergence": self.convergence.state_dict(), "rng": self._rng_plain()}

    @classmethod
    def _divergence(cls, d: dict) -> str:
        raise NotImplementedError

    @classmethod
    def _replay(cls, d: dict):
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
                cause = (f"state written with cma {written_by}, this is cma {cma.__version__}"
                         if written_by != cma.__version__ else cls._divergence(d))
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


class CMAES(ReplayedStrategy):
    VERSION = 2

    def _start(self, mean: np.ndarray, sigma: np.ndarray, seed: int, popsize: int) -> None:
        self._rng = random.Random(seed + 1)
        # the search runs in units of each variable's initial standard deviation over the largest one
        # (pycma's CMA_stds): x = stds * y, sampled with one step size, the largest sigma
        step = float(sigma.max())
        self._stds = sigma / step
        self._bounds = BoundTransform([self.lower.tolist(), self.upper.tolist()])
        # the search starts where the transformation maps onto the start (pycma starts from its inverse too)
        start = np.asarray(self._bounds.inverse(mean), dtype=float) / self._stds
        self.es = purecma.CMAES(start.tolist(), step, popsize=popsize, randn=self._rng.normalvariate)
        # negative weights for the worst samples (active CMA, pycma's default), as purecma documents it
        self.es.params = purecma.CMAESParameters(mean.size, popsize, RecombinationWeights)
        self._pending_y: list[list[float]] | None = None        # the pending samples in the search's units

    def _feasible(self, y) -> np.ndarray:
        """A point of the search space as admissible parameters (pycma's bound transformation)."""
        x = np.asarray(self._bounds.repair(np.asarray(y, dtype=float) * self._stds), dtype=float)
        return np.clip(x, self.lower, self.upper)

    @property
    def mean(self) -> np.ndarray:
        return self._feasible(self.es.xmean)

    def ask(self) -> Batch:
        """The next generation (``popsize`` new samples); the same one again until :meth:`tell`."""
        if self.pending is None:
            self._pending_y = [list(y) for y in self.es.ask()]
            self.pending = Batch(self.updates, [self._feasible(y) for y in self._pending_y])
        return self.pending

    def tell(self, batch: Sequence, costs: Sequence[float]) -> None:
        pending, costs = checked_tell(self.pending, batch, costs)
        if not np.all(np.isfinite(costs)):
            raise ValueError("costs must be finite (score failed rollouts with a large finite penalty)")
        # the update takes the unbounded samples: the transformation is part of the cost function
        self.es.tell(self._pending_y, list(costs))
        self._pending_y = None
        self._told(pending, costs)

    def _rng_plain(self) -> dict:
        version, words, gauss_next = self._rng.getstate()
        return {"generator": "random.Random", "version": int(version), "words": [int(w) for w in words],
                "gauss_next": gauss_next}

    def _state_extra(self) -> dict:
        return {"python": platform.python_version()}

    @classmethod
    def _divergence(cls, d: dict) -> str:
        python = d.get("python")
        if python is not None and python.split(".")[:2] != platform.python_version().split(".")[:2]:
            return f"state written with Python {python}, this is {platform.python_version()}, whose sum() rounds otherwise"
        return "a corrupt or edited state, or a C library whose exp/log/pow round otherwise (glibc without FMA)"

    @classmethod
    def from_state(cls, d: dict):
        """Rebuild by replaying the recorded generations; :class:`~learning.state.StateError` if ``d`` is
        not a valid state or does not replay exactly. A version-1 state resumes with pycma's
        ``CMAEvolutionStrategy``, which wrote it."""
        if isinstance(d, dict) and d.get("format") == cls.FORMAT and d.get("version") == 1:
            from .cmaes_pycma import PycmaCMAES
            log.warning("this CMA-ES run was begun with cma.CMAEvolutionStrategy (state version 1); it "
                        "continues with it, so its samples depend on this machine's numpy/BLAS kernels")
            return PycmaCMAES.from_state(d)
        return cls._replay(d)

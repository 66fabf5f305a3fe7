"""PI² (episodic, black-box form) as used in the seed paper, and PI²-CMA.

Ask/tell interface, free of any simulator::

    opt = PI2(mean=theta0, sigma=sigma0, lower=lo, upper=hi, seed=1)
    while not opt.converged:
        batch = opt.ask()                    # a Batch: the parameter vectors to evaluate, in order
        opt.tell(batch, [rollout(x, terrain_of(batch.update)) for x in batch])
        opt.record_policy_cost(validation_cost(opt.mean))   # the learning curve, and the convergence test

Seed specifics (METHOD.md): Q = 8 rollouts per update; the first update samples 8, later updates sample 2
new ones and reuse 6 elites; weights P_k ∝ exp(−h (S_k − min S)/(max S − min S)) with h = 10; samples
stay in the admissible region (rejection, then reflection; never clipped onto a bound). PI²-CMA (Stulp &
Sigaud 2012) also adapts the exploration covariance from the same weights, low-pass filtered and with its
diagonal clamped from below, as dmpbbo's ``UpdaterCovarAdaptation`` does (``diagonal_min``).

Which elites are reused (``elite_handling=``; learning/NOISE.md has the reasons and the measurements):

- ``"best-ever"`` (default, the seed's): the best 6 rollouts ever evaluated, with the cost they got then.
  Right for a deterministic cost (flat ground); under terrain noise lucky draws stay in the pool forever.
- ``"reevaluate"``: the elites (all 6, or the best ``reevaluations``) are evaluated again in every update,
  in the same batch as the new samples (``batch.reevaluate``), and compete with their fresh costs: a lucky
  draw survives only if it is lucky again. Give all rollouts of one batch the same terrain(s) (common
  random numbers) and the update compares every rollout on the same ground. The default for stochastic
  terrain. On a deterministic cost it follows "best-ever" exactly, at 8 rollouts per update instead of 2.
- ``"ageing"``: an elite is reused for at most ``max_age`` updates after it was evaluated, then dropped
  (no extra rollouts; measured to help little, kept for comparison).
- ``"none"``: nothing is reused; every update samples ``rollouts_per_update`` new vectors, as the first
  update does (on a common terrain all of them compare on the same ground, and no robot time goes to
  re-scoring old ones; docs/learning.md § Sample efficiency).

``ask()`` returns the same batch until ``tell()`` takes its costs, and ``state_dict()`` / ``from_state()``
hold everything (the pending batch too), so a run resumed from a checkpoint continues bit for bit.
"""
from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from . import state as st
from .convergence import WindowConvergence, policy_cost_converged  # noqa: F401  (re-exported)

log = logging.getLogger(__name__)

ELITE_STRATEGIES = ("best-ever", "reevaluate", "ageing", "none")


def checked_tell(pending, batch, costs) -> tuple:
    """The pending batch and the costs as floats, if ``tell(batch, costs)`` answers the last ``ask()``."""
    if pending is None:
        raise RuntimeError("tell() without a pending batch: call ask() first")
    if batch is not pending and not same_params(batch, pending):
        raise ValueError("tell() got parameter vectors that are not the batch the last ask() returned")
    costs = [float(c) for c in costs]
    if len(costs) != len(pending):
        raise ValueError(f"tell() needs one cost per vector of the batch: {len(pending)}, got {len(costs)}")
    return pending, costs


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
    # math.exp and math.fsum, not np.exp / ndarray.sum: numpy's exp is SIMD code chosen per CPU, so the
    # last bit of a weight would depend on the machine (and a cobblestone learning diverges from it)
    w = np.array([math.exp(x) for x in -h * (costs - costs.min()) / span])
    return w / math.fsum(w)


def weighted_mean(w: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """sum_k w_k theta_k for every variable, correctly rounded (math.fsum of the products).

    Not ``w @ theta``: numpy's matmul calls the BLAS, whose kernel (picked per CPU by OpenBLAS) and version
    decide the summation order, so the update's last bit moved between machines (issue 27)."""
    return np.array([math.fsum(column) for column in (w[:, None] * theta).T])


def fixed_order_matvec(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``a @ x`` correctly rounded per row (math.fsum), the same on every BLAS and CPU."""
    return np.array([math.fsum(row) for row in a * x])


def fixed_order_outer_sum(w: np.ndarray, d: np.ndarray) -> np.ndarray:
    """sum_k w_k d_k d_k^T, each entry the correctly rounded sum of the rounded products (w_k d_ki) d_kj:
    ``(w[:, None] * d).T @ d`` without the BLAS, whose kernel (OpenBLAS picks it per CPU) decides the order."""
    return fixed_order_matmul((w[:, None] * d).T, d)


def fixed_order_cholesky(a: np.ndarray) -> np.ndarray:
    """The lower Cholesky factor of ``a`` with every dot product correctly rounded (math.fsum): the same bits
    on every CPU, where LAPACK's (OpenBLAS's kernels, chosen per CPU) moved PI²-CMA's samples. Raises
    ``np.linalg.LinAlgError``, as numpy's does, if ``a`` is not positive definite."""
    a = np.asarray(a, dtype=float)
    n = a.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        pivot = a[j, j] - math.fsum((L[j, :j] * L[j, :j]).tolist())
        if not pivot > 0:                           # also a NaN
            raise np.linalg.LinAlgError("Matrix is not positive definite")
        L[j, j] = math.sqrt(pivot)
        for i in range(j + 1, n):
            L[i, j] = (a[i, j] - math.fsum((L[i, :j] * L[j, :j]).tolist())) / L[j, j]
    return L


def _positive_definite(a: np.ndarray) -> bool:
    try:
        fixed_order_cholesky(a)
    except np.linalg.LinAlgError:
        return False
    return True


def fixed_order_eigh(a: np.ndarray, sweeps: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues and eigenvectors (columns) of the symmetric ``a`` by cyclic Jacobi rotations: elementwise
    arithmetic and libm only, so one answer on every CPU (LAPACK's eigh differs with OpenBLAS's kernel)."""
    a = np.array(a, dtype=float)
    n = a.shape[0]
    v = np.eye(n)
    for _ in range(sweeps):
        rotated = False
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = a[p, q]
                if apq == 0.0 or abs(apq) <= 1e-18 * math.sqrt(abs(a[p, p] * a[q, q])):
                    continue                        # negligible: below the diagonal's rounding
                rotated = True
                theta = (a[q, q] - a[p, p]) / (2.0 * apq)
                t = (1.0 / (2.0 * theta) if abs(theta) > 1e150 else
                     math.copysign(1.0, theta) / (abs(theta) + math.sqrt(theta * theta + 1.0)))
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for m in (a.T, a, v.T):             # columns of a, rows of a, columns of v
                    mp, mq = m[p].copy(), m[q].copy()
                    m[p], m[q] = c * mp - s * mq, s * mp + c * mq
                a[p, q] = a[q, p] = 0.0                  # the rotation's purpose (exact in exact arithmetic)
        if not rotated:
            break
    return np.diag(a).copy(), v


def fixed_order_matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` with every entry correctly rounded (math.fsum), the same on every BLAS and CPU."""
    return np.array([[math.fsum((row * col).tolist()) for col in b.T] for row in a])


def sample_in_box(rng: np.random.Generator, mean: np.ndarray, cov: np.ndarray, lower: np.ndarray,
                  upper: np.ndarray, tries: int = 100) -> np.ndarray:
    """A Gaussian sample inside [lower, upper]: rejection first; reflection at the bounds as a fallback."""
    L = fixed_order_cholesky(cov)
    for _ in range(tries):
        x = mean + fixed_order_matvec(L, rng.standard_normal(mean.size))
        if np.all(x >= lower) and np.all(x <= upper):
            return x
    x = mean + fixed_order_matvec(L, rng.standard_normal(mean.size))
    width = upper - lower
    # reflect into the box (a triangle wave of period 2*width)
    y = np.mod(x - lower, 2 * width)
    return lower + np.where(y > width, 2 * width - y, y)


def _frozen(x) -> np.ndarray:
    a = np.array(x, dtype=float)
    a.setflags(write=False)
    return a


class Batch(Sequence):
    """The parameter vectors one update wants evaluated: a sequence of ``new`` samples, then ``reevaluate``
    (elites to score again; empty unless ``elite_handling="reevaluate"``). Iterate it, evaluate every vector (in
    one parallel batch, in any order) and pass the costs, in the batch's order, to ``tell``.

    ``update`` is the update index (0 for the first): use it to choose terrain seeds, e.g. the same seed(s)
    for every rollout of the batch for common random numbers.
    """

    __slots__ = ("update", "new", "reevaluate")

    def __init__(self, update: int, new, reevaluate=()):
        self.update = int(update)
        self.new = tuple(_frozen(x) for x in new)
        self.reevaluate = tuple(_frozen(x) for x in reevaluate)

    def __len__(self) -> int:
        return len(self.new) + len(self.reevaluate)

    def __getitem__(self, k):
        return (self.new + self.reevaluate)[k]

    @property
    def kinds(self) -> tuple[str, ...]:
        """``"new"`` or ``"reevaluate"`` for each vector, in the batch's order (for logging)."""
        return ("new",) * len(self.new) + ("reevaluate",) * len(self.reevaluate)

    def __repr__(self) -> str:
        return f"Batch(update={self.update}, new={len(self.new)}, reevaluate={len(self.reevaluate)})"

    def to_plain(self) -> dict:
        return {"update": self.update, "new": [x.tolist() for x in self.new],
                "reevaluate": [x.tolist() for x in self.reevaluate]}

    @classmethod
    def from_plain(cls, d: dict, n: int, where: str) -> "Batch":
        update = st.field(d, "update", int, where)
        parts = []
        for key in ("new", "reevaluate"):
            rows = st.field(d, key, list, where)
            parts.append([st.array({"x": r}, "x", f"{where}.{key}[{k}]", (n,)) for k, r in enumerate(rows)])
        return cls(update, *parts)


def same_params(a: Sequence, b: Sequence) -> bool:
    return len(a) == len(b) and all(np.array_equal(np.asarray(x, dtype=float), y) for x, y in zip(a, b))


@dataclass
class Rollout:
    params: np.ndarray
    cost: float
    update: int = 0          # the update in which ``cost`` was measured (ageing counts from it)


@dataclass
class PI2:
    mean: np.ndarray
    sigma: np.ndarray                 # initial exploration standard deviation per variable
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
    elite_handling: str = "best-ever" # which rollouts are reused: see the module docstring
    reevaluations: int | None = None  # elite_handling="reevaluate": the best this many elites are re-scored
                                      # each update (the rest keep their earlier costs); None: all reused ones
    max_age: int = 10                 # elite_handling="ageing": an elite is reused for at most this many updates
    updates: int = field(default=0, init=False)
    pool: list[Rollout] = field(default_factory=list, init=False)

    FORMAT = "learning.pi2.PI2"
    VERSION = 1
    PD_GUARD = 1e-6   # PI²-CMA: smallest eigenvalue kept, relative to the floor's (numerical safety only)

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
        if self.elite_handling not in ELITE_STRATEGIES:
            raise ValueError(f"elite_handling must be one of {ELITE_STRATEGIES}, got {self.elite_handling!r}")
        if not (isinstance(self.max_age, int) and self.max_age >= 1):
            raise ValueError(f"max_age must be an int >= 1 (updates an elite is reused for), got {self.max_age!r}")
        if self.reevaluations is not None and not (isinstance(self.reevaluations, int)
                                                    and 0 <= self.reevaluations <= self.reuse):
            raise ValueError(f"reevaluations must be None or an int in [0, {self.reuse}] (the elites reused), "
                             f"got {self.reevaluations!r}")
        if self.elite_handling == "ageing" and self.max_age * self.new_per_update < self.reuse:
            log.warning("elite_handling='ageing' with max_age=%d keeps at most %d rollouts besides the current ones, "
                        "fewer than the %d reused", self.max_age, self.max_age * self.new_per_update, self.reuse)
        self.cov = np.diag(self.sigma ** 2)
        self._sigma0 = self.sigma.copy()
        self.rng = np.random.default_rng(self.seed)
        self.convergence = WindowConvergence(self.tol, self.window)
        self.pending: Batch | None = None

    @property
    def reuse(self) -> int:
        return self.rollouts_per_update - self.new_per_update

    @property
    def policy_costs(self) -> list[float]:
        return self.convergence.costs

    def ask(self) -> Batch:
        """The next batch to evaluate; the same one again until :meth:`tell` has taken its costs."""
        if self.pending is None:
            n = self.rollouts_per_update if self.updates == 0 or self.elite_handling == "none" else self.new_per_update
            new = [sample_in_box(self.rng, self.mean, self.cov, self.lower, self.upper) for _ in range(n)]
            again = [r.params for r in self._to_reevaluate()]
            self.pending = Batch(self.updates, new, again)
        return self.pending

    def elites(self) -> list[Rollout]:
        """The rollouts reused in the next update (their costs as last measured)."""
        if self.updates == 0 or self.elite_handling == "none":
            return []
        pool = self.pool
        if self.elite_handling == "ageing":
            pool = [r for r in pool if self.updates - r.update <= self.max_age]
        return sorted(pool, key=lambda r: r.cost)[:self.reuse]

    def _to_reevaluate(self) -> list[Rollout]:
        if self.elite_handling != "reevaluate":
            return []
        elites = self.elites()
        return elites if self.reevaluations is None else elites[:self.reevaluations]

    def tell(self, batch: Sequence, costs: Sequence[float]) -> np.ndarray:
        """Update the policy from the batch's costs (in the batch's order); returns the weights used, the
        reused elites' first, then the new samples'."""
        pending, costs = checked_tell(self.pending, batch, costs)
        u = self.updates
        new = [Rollout(p, c, u) for p, c in zip(pending.new, costs[:len(pending.new)])]
        reused = self.elites()
        if self.elite_handling == "reevaluate":     # the first len(reevaluate) elites, with their fresh costs
            k = len(pending.reevaluate)
            reused = [Rollout(p, c, u) for p, c in zip(pending.reevaluate, costs[len(pending.new):])] + reused[k:]
        batch_rollouts = reused + new
        theta = np.array([r.params for r in batch_rollouts])
        w = pi2_weights(np.array([r.cost for r in batch_rollouts]), self.h)
        old_mean = self.mean
        self.mean = weighted_mean(w, theta)
        if self.adapt_covariance:
            self._adapt_covariance(theta - old_mean, w)
        self._update_pool(new, reused)
        self.updates += 1
        self.pending = None
        return w

    def _adapt_covariance(self, d: np.ndarray, w: np.ndarray) -> None:
        # blending keeps the estimate from collapsing onto the single best sample when h is large
        cov = (1 - self.cov_rate) * self.cov + self.cov_rate * fixed_order_outer_sum(w, d)
        # The floor is a clamp on the diagonal, as dmpbbo's UpdaterCovarAdaptation (diagonal_min) does:
        # no variable explores less than min_sigma_fraction of its initial sigma. (Adding the floor every
        # update, as before, settled at floor / cov_rate, ~3.3x the documented variance.)
        idx = np.diag_indices_from(cov)
        cov[idx] = np.maximum(cov[idx], (self.min_sigma_fraction * self._sigma0) ** 2)
        # A diagonal at its floor can still hide a singular matrix: the weighted estimate has rank <= 8 and
        # the blend forgets the full-rank start (0.7^100 ~ 1e-16); measured: Cholesky failures on the
        # 18-variable benchmark. dmpbbo samples through an SVD, we factorise, so keep every eigenvalue (in
        # units of the initial sigma) above a tiny guard; it never acts on a well-conditioned matrix.
        # Every step in fixed-order arithmetic (LAPACK's and the BLAS's bits depend on the CPU, issue 27);
        # the eigenvalues only when the cheap test, a Cholesky factor of the matrix less the guard, fails.
        scale = np.outer(self._sigma0, self._sigma0)
        guard = self.PD_GUARD * self.min_sigma_fraction ** 2
        if not _positive_definite(cov / scale - guard * np.eye(len(cov))):
            lam, vec = fixed_order_eigh(cov / scale)
            raised = fixed_order_matmul(vec * np.maximum(lam, guard), vec.T)
            cov = 0.5 * (raised + raised.T) * scale
            cov[idx] = np.maximum(cov[idx], (self.min_sigma_fraction * self._sigma0) ** 2)
        self.cov = cov

    def _update_pool(self, new: list[Rollout], reused: list[Rollout]) -> None:
        if self.elite_handling == "best-ever":      # the seed's: keep the best, whenever they were evaluated
            self.pool = sorted(self.pool + new, key=lambda r: r.cost)[:max(self.reuse, 1)]
        elif self.elite_handling == "reevaluate":   # the re-scored and kept elites, and the new rollouts
            self.pool = sorted(reused + new, key=lambda r: r.cost)[:self.reuse]
        elif self.elite_handling == "none":
            self.pool = []
        else:                               # ageing: everything young enough to be reused next update
            self.pool = [r for r in self.pool + new if self.updates + 1 - r.update <= self.max_age]

    def record_policy_cost(self, cost: float) -> None:
        """One point of the learning curve (the series the convergence test looks at)."""
        self.convergence.add(cost)

    @property
    def converged(self) -> bool:
        return self.convergence.converged

    # --- checkpoint as plain data -------------------------------------------------------------------

    def _config(self) -> dict:
        return {"sigma": self._sigma0.tolist(), "lower": self.lower.tolist(), "upper": self.upper.tolist(),
                "seed": int(self.seed), "rollouts_per_update": self.rollouts_per_update,
                "new_per_update": self.new_per_update, "h": float(self.h),
                "adapt_covariance": bool(self.adapt_covariance),
                "min_sigma_fraction": float(self.min_sigma_fraction), "cov_rate": float(self.cov_rate),
                "tol": float(self.tol), "window": self.window, "elite_handling": self.elite_handling,
                "reevaluations": self.reevaluations, "max_age": self.max_age}

    def state_dict(self) -> dict:
        """Everything needed to continue exactly, as JSON-serialisable plain data."""
        return {"format": self.FORMAT, "version": self.VERSION, "config": self._config(),
                "mean": self.mean.tolist(), "cov": self.cov.tolist(), "updates": self.updates,
                "pool": [{"params": r.params.tolist(), "cost": r.cost, "update": r.update} for r in self.pool],
                "pending": None if self.pending is None else self.pending.to_plain(),
                "convergence": self.convergence.state_dict(), "rng": st.pcg64_to_plain(self.rng)}

    @classmethod
    def from_state(cls, d: dict) -> "PI2":
        """The optimiser :meth:`state_dict` described; :class:`~learning.state.StateError` if ``d`` is not
        a valid state of this version."""
        st.check_header(d, cls.FORMAT, cls.VERSION)
        cfg = st.field(d, "config", dict, "state")
        sigma = st.field(cfg, "sigma", list, "config")
        n = len(sigma)
        kwargs = {"sigma": st.array(cfg, "sigma", "config", (n,)),
                  "lower": st.array(cfg, "lower", "config", (n,)),
                  "upper": st.array(cfg, "upper", "config", (n,))}
        for key, kind in (("seed", int), ("rollouts_per_update", int), ("new_per_update", int), ("h", float),
                          ("adapt_covariance", bool), ("min_sigma_fraction", float), ("cov_rate", float),
                          ("tol", float), ("window", int), ("elite_handling", str), ("max_age", int)):
            kwargs[key] = st.field(cfg, key, kind, "config")
        kwargs["reevaluations"] = st.field(cfg, "reevaluations", (int, type(None)), "config")
        mean = st.array(d, "mean", "state", (n,))
        try:
            opt = cls(mean=mean, **kwargs)
        except ValueError as exc:
            raise st.StateError(f"state.config is not a valid PI2 setup: {exc}") from None
        cov = st.array(d, "cov", "state", (n, n))
        try:
            fixed_order_cholesky(cov)
        except np.linalg.LinAlgError:
            raise st.StateError("state.cov: not a positive-definite covariance matrix") from None
        opt.cov = cov
        opt.updates = st.field(d, "updates", int, "state")
        pool = st.field(d, "pool", list, "state")
        opt.pool = [Rollout(st.array(r, "params", f"state.pool[{k}]", (n,)),
                            st.finite_float(r, "cost", f"state.pool[{k}]"),
                            st.field(r, "update", int, f"state.pool[{k}]")) for k, r in enumerate(pool)]
        pending = st.field(d, "pending", (dict, type(None)), "state")
        opt.pending = None if pending is None else Batch.from_plain(pending, n, "state.pending")
        opt.convergence = WindowConvergence.from_state(st.field(d, "convergence", dict, "state"))
        opt.rng = st.pcg64_from_plain(st.field(d, "rng", dict, "state"), "state.rng")
        return opt

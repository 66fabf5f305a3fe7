"""Fitting the actuator parameters of each joint kind to a trial's log (see docs/calibration.md).

The unknowns are plant parameters (``actuators.KIND.NAME``, docs/plants.md), so the result is a plant
file. Residuals: replayed minus logged joint torque [N m] on every cycle, and replayed minus logged chamber
pressures on the FB_HYD cycles, the pressures divided by ``PRESSURE_SCALE`` so that 0.1 MPa weighs like
1 N m. The first half of the driven part of the log (after a warm-up that lets the replayed chambers
forget their initial pressures) is fitted; the second half is held out.

``scipy.optimize.least_squares`` (method "trf"): it takes the parameters' physical ranges as bounds (an
FMU must never see a negative friction or a bulk modulus of zero), a robust loss (``soft_l1``) so that a
few cycles the replay cannot reproduce (contact impacts between two 4 ms samples) do not drag the
estimate, a Jacobian sparsity pattern (a joint's residuals depend only on its own kind's parameters, so
one replay perturbs a parameter of all three kinds at once) and it returns the Jacobian at the optimum,
from which the covariance and the intervals follow."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hyq_cosim.calibration.log import TrialLog
from hyq_cosim.calibration.replay import replay
from hyq_cosim.plants import ACTUATOR_KINDS, NOMINAL, Plant, parameter

PRESSURE_SCALE = 1e5            # Pa per residual unit (1 N m of torque residual ~ 0.1 MPa of pressure)
WARM_UP = 0.2                   # s of replay not fitted: the replayed chambers start from the FMU's defaults
DEFAULT_PARAMETERS = ("flow_gain_scale", "viscous_friction_scale", "coulomb_friction_scale", "leakage_scale",
                      "valve_bandwidth_hz", "bulk_modulus")
IDENTIFIABLE_HALF_WIDTH = 0.10  # an estimate whose 95 % interval is within +-10 % of it is called identifiable
Z95 = 1.959963984540054
MOTION_MEMORY = 3               # cycles a chamber's error from a badly interpolated interval lasts


@dataclass
class Problem:
    """The logs, the joints and which parameters are free."""
    logs: list[TrialLog]
    set_name: str
    parameters: tuple[str, ...]
    kinds: tuple[str, ...]
    joints: list
    lower: np.ndarray
    upper: np.ndarray
    effort: np.ndarray
    base: Plant = NOMINAL

    @property
    def keys(self) -> list[str]:
        return [f"actuators.{k}.{p}" for k in self.kinds for p in self.parameters]

    def scale(self, key: str) -> float:
        nominal = parameter(key).nominal
        return nominal if nominal else 1.0

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The parameter's range, cut to [nominal / 5, 5 nominal] where it allows (the FMUs' tested span)."""
        lo, hi = [], []
        for key in self.keys:
            p, s = parameter(key), self.scale(key)
            lo.append((p.low if p.low == 0 else max(p.low, 0.2 * s)) / s)
            hi.append(min(p.high, 5.0 * s) / s)
        return np.array(lo), np.array(hi)

    def plant(self, x: np.ndarray, name: str = "calibrated") -> Plant:
        values = {key: float(v * self.scale(key)) for key, v in zip(self.keys, x)}
        return self.base.with_overrides(values, name=name)

    def x0(self) -> np.ndarray:
        return np.array([self.base.get(key) / self.scale(key) for key in self.keys])


def kind_index(joints) -> np.ndarray:
    return np.array([ACTUATOR_KINDS.index(j.kind) for j in joints])


def simulate_log(problem: Problem, plant: Plant, log: TrialLog, first: int, last: int) -> dict[str, np.ndarray]:
    """The replay of cycles [first, last) of ``log`` through the actuator set under ``plant``."""
    from actuators.sets import ActuatorSet
    from hyq_cosim.plants.apply import plant_actuator_spec
    spec, _ = plant_actuator_spec(plant, problem.set_name)
    with ActuatorSet(problem.set_name, problem.joints, step=1e-3, spec=spec) as acts:
        return replay(log, acts, first, last, problem.lower, problem.upper, problem.effort)


def split(log: TrialLog) -> tuple[int, int, int]:
    """(start of the fitted cycles, start of the held-out ones, end) of the driven part of ``log``."""
    first, last = log.driven_range()
    warm = first + int(math.ceil(WARM_UP / log.period))
    middle = (warm + last) // 2
    if middle - warm < 25 or last - middle < 25:
        raise ValueError(f"{log.path}: only {(last - first) * log.period:.2f} s of driven cycles; the calibration "
                         f"needs at least {WARM_UP + 50 * log.period:.1f} s (a warm-up, a fitted and a held-out half)")
    return warm, middle, last


def motion_weights(log: TrialLog, memory: int = MOTION_MEMORY) -> np.ndarray:
    """[cycle, joint] weights of the residuals: small where the logged motion is not smooth between samples.

    The replay knows the motion only at the 4 ms samples; where it is smooth the cubic through q and qd is
    exact to the velocity's quantisation, and the replayed torque matches the log to 0.003 N m when fed the
    true 1 ms motion (tests/test_calibrate.py). At a foot's touch-down the motion bends within a cycle and
    the interpolated one misses it. The defect of the trapezoid rule on the interval ending at cycle c,
    d = |(q_c - q_{c-1}) / h - (qd_c + qd_{c-1}) / 2|, is zero for motion of constant acceleration and
    tracks that error (correlation 0.7-0.8 with the replay's torque error on a nominal rehearsal). The
    chambers remember an error for a few cycles, so d is the largest over the last ``memory`` intervals;
    the residual's standard deviation is modelled as growing like sqrt(1 + (d / d_median)^2) per joint."""
    h = log.period
    d = np.zeros_like(log.q)
    d[1:] = np.abs((log.q[1:] - log.q[:-1]) / h - 0.5 * (log.qd[1:] + log.qd[:-1]))
    recent = d.copy()
    for lag in range(1, memory):
        recent[lag:] = np.maximum(recent[lag:], d[:-lag])
    first, last = log.driven_range()
    scale = np.maximum(np.median(recent[first:last], axis=0), 1e-3)
    return 1.0 / np.sqrt(1.0 + (recent / scale) ** 2)


def residual_blocks(problem: Problem, replayed: dict, log: TrialLog, start: int, stop: int, replay_first: int,
                    weighted: bool = True):
    """Torque and scaled pressure residuals [cycle, joint] for cycles [start, stop), replay begun at
    ``replay_first`` (row i of ``replayed`` is cycle replay_first + 1 + i); ``weighted``: times
    :func:`motion_weights` (the fit), or raw (the held-out errors reported)."""
    rows = slice(start - replay_first - 1, stop - replay_first - 1)
    w = motion_weights(log)[start:stop] if weighted else 1.0
    tau = (replayed["tau"][rows] - log.tau[start:stop]) * w
    pressure = [(replayed[k][rows] - getattr(log, k)[start:stop]) / PRESSURE_SCALE * w for k in ("p_A", "p_B")]
    has_p = np.isfinite(log.p_A[start:stop]).all(axis=1)
    return tau, [p[has_p] for p in pressure]


def fitted_residuals(problem: Problem, x: np.ndarray) -> np.ndarray:
    """The weighted torque and pressure residuals of the fitted halves of every log under parameters ``x``."""
    plant = problem.plant(x)
    parts = []
    for log in problem.logs:
        warm, middle, _ = split(log)
        first = log.driven_range()[0]
        replayed = simulate_log(problem, plant, log, first, middle + 1)
        tau, pressure = residual_blocks(problem, replayed, log, warm, middle, first)
        parts += [tau.T.ravel(), *(p.T.ravel() for p in pressure)]     # each joint's series in time order
    r = np.concatenate(parts)
    return np.nan_to_num(r, nan=1e3, posinf=1e3, neginf=-1e3)     # a diverged replay: a huge residual


def _residual_job(problem: Problem, x: np.ndarray, index: int) -> dict:
    """A worker's job (module level, so that it pickles): the residuals at ``x``, or the error."""
    try:
        return {"status": "ok", "residuals": fitted_residuals(problem, x), "seed": index}
    except Exception as exc:                     # the runner retries an error once
        return {"status": f"error: {type(exc).__name__}: {exc}", "seed": index}


class ParallelReplays:
    """The map ``least_squares(..., workers=...)`` calls for the Jacobian's replays: each perturbed
    parameter vector replayed in a worker process (:class:`hyq_cosim.tuning.runner.RolloutRunner`: spawned
    workers, Ctrl-C stops them, none outlives the fit). The workers compute exactly the residuals the
    fit's own function does, so the Jacobian is the serial one."""

    def __init__(self, problem: Problem, workers: int):
        from hyq_cosim.tuning.runner import RolloutRunner
        self.problem = problem
        self.runner = RolloutRunner(_residual_job, workers=workers)

    def __call__(self, fun, xs):
        jobs = [(self.problem, np.array(x, float), k) for k, x in enumerate(xs)]
        results = self.runner.run(jobs)
        failed = [r["status"] for r in results if "residuals" not in r]
        if failed:
            raise RuntimeError(f"a calibration replay failed in a worker: {failed[0]}")
        return [r["residuals"] for r in results]

    def close(self, terminate: bool = False) -> None:
        self.runner.close(terminate=terminate)


def fit(problem: Problem, max_nfev: int = 40, workers: int = 1) -> dict:
    """Least squares over the fitted halves of every log; returns the estimates, their intervals and
    identifiability, and the fit's diagnostics. ``workers`` > 1: the Jacobian's replays in that many
    processes (the result is the same)."""
    from scipy.optimize import least_squares
    from scipy.sparse import lil_matrix

    kinds_of_joint = kind_index(problem.joints)
    windows = [(log, *split(log)) for log in problem.logs]

    def rows_kinds():
        kinds = []
        for log, warm, middle, _ in windows:
            n_p = int(np.isfinite(log.p_A[warm:middle]).all(axis=1).sum())
            for count in (middle - warm, n_p, n_p):
                kinds.append(np.repeat(kinds_of_joint, count))
        return np.concatenate(kinds)

    def residuals(x):
        return fitted_residuals(problem, x)

    row_kind = rows_kinds()
    n_par = len(problem.parameters)
    sparsity = lil_matrix((len(row_kind), len(problem.keys)), dtype=int)
    for ki, kind in enumerate(problem.kinds):
        rows = np.flatnonzero(row_kind == ACTUATOR_KINDS.index(kind))
        for pi in range(n_par):
            sparsity[rows, ki * n_par + pi] = 1
    lo, hi = problem.bounds()
    x0 = np.clip(problem.x0(), lo, hi)
    r0 = residuals(x0)
    parallel = ParallelReplays(problem, workers) if workers > 1 else None
    try:
        # one unknown: scipy's sparse (lsmr) trust-region step fails on a 1 x 1 problem (an IndexError in
        # its 2-D subspace solver), so that case takes the dense exact solver
        structure = {"jac_sparsity": sparsity} if len(x0) > 1 else {"tr_solver": "exact"}
        res = least_squares(residuals, x0, bounds=(lo, hi), method="trf", loss="soft_l1", f_scale=3.0,
                            x_scale=1.0, diff_step=1e-3, max_nfev=max_nfev, **structure,
                            **({"workers": parallel} if parallel else {}))
    except BaseException:
        if parallel:
            parallel.close(terminate=True)
        raise
    if parallel:
        parallel.close()
    jac = res.jac.toarray() if hasattr(res.jac, "toarray") else np.asarray(res.jac)
    estimates = _intervals(problem, res.x, jac, res.fun, lo, hi)
    return {"x": res.x, "estimates": estimates, "cost_nominal": float(0.5 * np.sum(r0 ** 2)),
            "cost": float(0.5 * np.sum(res.fun ** 2)), "nfev": int(res.nfev), "status": int(res.status),
            "message": str(res.message), "residuals": len(res.fun)}


def correlation_time(fun: np.ndarray, max_lag: int = 200) -> float:
    """The residuals' integrated autocorrelation time in samples, 1 + 2 sum of rho(k) up to the first
    negative rho (Sokal's window). The replay's errors (motion interpolated between 4 ms samples) are not
    white: treating n correlated residuals as independent makes every interval too narrow by about the
    square root of this factor, so the covariance is inflated by it (the effective sample size n / tau)."""
    r = fun - fun.mean()
    var = float(r @ r)
    if var == 0.0:
        return 1.0
    tau = 1.0
    for lag in range(1, min(max_lag, len(r) // 4)):
        rho = float(r[:-lag] @ r[lag:]) / var
        if rho <= 0.0:
            break
        tau += 2.0 * rho
    return tau


def _intervals(problem: Problem, x, jac, fun, lo, hi) -> list[dict]:
    """Per parameter: estimate, 95 % interval and identifiability, from each kind's block of the Jacobian
    J at the optimum and that kind's residuals r (m of them, n parameters):

    - noise: z_95 sqrt(s^2 tau (J^T J)^-1_ii), s^2 = |r|^2 / (m - n), tau the residuals' correlation time;
    - model error: the replay is not exact (the motion between 4 ms samples is interpolated), and a
      systematic error e shifts the estimate by (J^T J)^-1 J^T e, at most |e| sqrt((J^T J)^-1_ii) in
      parameter i (Cauchy-Schwarz on the part of column i the others cannot explain). With |e| bounded by
      the residual at the optimum this is a worst-case bound; it is added to the noise half-width.

    Identifiable: the block has full column rank, the estimate is inside its bounds and the half-width is
    at most ``IDENTIFIABLE_HALF_WIDTH`` of the value."""
    n_par = len(problem.parameters)
    out = []
    for ki, kind in enumerate(problem.kinds):
        cols = slice(ki * n_par, (ki + 1) * n_par)
        block = jac[:, cols]
        rows = np.any(block != 0, axis=1)
        block, r = block[rows], fun[rows]
        norms = np.linalg.norm(block, axis=0)
        safe = np.where(norms > 0, norms, 1.0)
        singular = np.linalg.svd(block / safe, compute_uv=False)
        rank = int(np.sum(singular > 1e-6 * singular[0])) if singular.size and singular[0] > 0 else 0
        inverse = np.linalg.pinv(block.T @ block, rcond=1e-12)
        s2 = float(r @ r) / max(len(r) - n_par, 1) * correlation_time(r)
        for pi, name in enumerate(problem.parameters):
            key = f"actuators.{kind}.{name}"
            s = problem.scale(key)
            value = float(x[ki * n_par + pi] * s)
            ii = max(float(inverse[pi, pi]), 0.0)
            noise = Z95 * math.sqrt(s2 * ii) * s if norms[pi] > 0 else math.inf
            model = float(np.linalg.norm(r)) * math.sqrt(ii) * s if norms[pi] > 0 else math.inf
            half = noise + model
            at_bound = bool(np.isclose(x[ki * n_par + pi], lo[ki * n_par + pi]) or
                            np.isclose(x[ki * n_par + pi], hi[ki * n_par + pi]))
            relative = half / abs(value) if value else math.inf
            identifiable = bool(norms[pi] > 0 and rank == n_par and relative <= IDENTIFIABLE_HALF_WIDTH
                                and not at_bound)
            if norms[pi] == 0:
                why = "the logged torques and pressures do not depend on it"
            elif rank < n_par:
                why = f"its kind's Jacobian has rank {rank} < {n_par}: parameters trade off against each other"
            elif at_bound:
                why = "the estimate sits at a bound of its range"
            elif not identifiable:
                why = f"95 % interval +-{100 * relative:.0f} % of the value (limit {100 * IDENTIFIABLE_HALF_WIDTH:.0f} %)"
            else:
                why = ""
            out.append({"key": key, "kind": kind, "parameter": name, "nominal": parameter(key).nominal,
                        "start": float(problem.base.get(key)), "estimate": value,
                        "ci95": [value - half, value + half], "relative_half_width": relative,
                        "noise_half_width": noise, "model_error_bound": model,
                        "identifiable": identifiable, "why_not": why, "unit": parameter(key).unit})
    return out

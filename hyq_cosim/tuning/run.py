"""A learning run: PI² (or PI²-CMA, CMA-ES) against the co-simulation, resumable and parallel.

Each update samples rollouts around the current policy (the first update 8, later 2 new plus the best
6 so far), scores them with the seed's cost, updates the policy and evaluates it noise-free (the
learning curve). The run directory holds ``config.json``, the append-only ``rollouts.jsonl``,
``checkpoint.json`` (plain, versioned data, replaced atomically after every update), and at the end
``learned_params.toml`` (accepted by ``simulate(params=...)``), figures and ``summary.json``.

    import hyq_cosim
    result = hyq_cosim.learn("flat-0.5", max_rollouts=40, out="runs/flat")
    result.summary["cot_improvement"], result.params.step_frequency
    hyq_cosim.resume("runs/flat")          # continue an interrupted run
"""
from __future__ import annotations

import json
import logging
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from controllers.rcf import GROUPS, LEARNING_VARIABLES, bounds, params_to_dict
from learning.cost import CostWeights

from hyq_cosim.cosim.run import check_out_dir
from hyq_cosim.cosim.scenario import Scenario, load_scenario, scenario_dict, scenario_from_dict, write_params
from hyq_cosim.tuning.evaluate import evaluate_rollout
from hyq_cosim.tuning.runner import RolloutRunner

log = logging.getLogger(__name__)

ALGORITHMS = ("pi2", "pi2-cma", "cma-es")
CHECKPOINT = "checkpoint.json"
CHECKPOINT_FORMAT = "hyq-cosim learning checkpoint"
CHECKPOINT_VERSION = 1
VARIABLE_NAMES = tuple(v.name for v in LEARNING_VARIABLES)
# exploration noise (standard deviation) per variable, by name or group [documented in docs/learning.md]
DEFAULT_SIGMA = {"step_height": 0.01, "step_length": 0.01, "step_frequency": 0.08, "duty_factor": 0.02,
                 "impedance": 250.0, "kp_roll": 100.0, "kd_roll": 15.0, "kp_pitch": 100.0, "kd_pitch": 15.0}


class CheckpointError(ValueError):
    """A checkpoint that is corrupt, foreign or of another version; the message says which."""


class LearnedParams(np.ndarray):
    """The learning variables as a vector with a named view: ``p.step_frequency`` is ``p[2]``."""

    def __new__(cls, values):
        return np.asarray(values, float).reshape(len(VARIABLE_NAMES)).view(cls)

    def __getattr__(self, name):
        if name in VARIABLE_NAMES:
            return float(self[VARIABLE_NAMES.index(name)])
        raise AttributeError(f"no learning variable {name!r}; known: {', '.join(VARIABLE_NAMES)}")

    def as_dict(self) -> dict[str, float]:
        return params_to_dict(self)


@dataclass(frozen=True)
class LearnConfig:
    """What a learning run is asked to do; checked on construction (errors name the field)."""
    algorithm: str = "pi2"
    groups: tuple[str, ...] = GROUPS
    init: str = "baseline"
    seed: int = 1
    max_rollouts: int = 120
    max_time: float | None = None       # wall-time budget [s]
    tol: float = 1e-2                   # convergence: relative change of the policy cost (the seed's 1e-2)
    rollout_duration: float | None = None

    def __post_init__(self):
        if self.algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm = {self.algorithm!r}: use one of {', '.join(ALGORITHMS)}")
        groups = (self.groups,) if isinstance(self.groups, str) else tuple(self.groups)
        if not groups or any(g not in GROUPS for g in groups):
            raise ValueError(f"groups = {self.groups!r}: use a non-empty subset of {', '.join(GROUPS)}")
        object.__setattr__(self, "groups", groups)
        if self.init not in ("baseline", "random"):
            raise ValueError(f"init = {self.init!r}: use baseline or random")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise ValueError(f"seed = {self.seed!r}: must be an integer")
        if isinstance(self.max_rollouts, bool) or not isinstance(self.max_rollouts, int) or self.max_rollouts < 1:
            raise ValueError(f"max_rollouts = {self.max_rollouts!r}: need an integer of at least 1")
        if self.max_time is not None and not (self.max_time > 0):
            raise ValueError(f"max_time = {self.max_time!r}: must be > 0 s (or None for no budget)")
        if not (0 < self.tol < 1):
            raise ValueError(f"tol = {self.tol!r}: must be in (0, 1)")
        if self.rollout_duration is not None and not (math.isfinite(self.rollout_duration) and self.rollout_duration > 0):
            raise ValueError(f"rollout_duration = {self.rollout_duration!r}: must be > 0 s")


@dataclass
class LearnResult:
    """What :func:`learn` and :func:`resume` return."""
    out: Path
    summary: dict
    history: list[dict] = field(repr=False)
    params: LearnedParams = field(repr=False)

    @property
    def converged(self) -> bool:
        return bool(self.summary["converged"])


def sigma_for(var) -> float:
    return DEFAULT_SIGMA.get(var.name, DEFAULT_SIGMA.get(var.group))


def _optimiser(config: LearnConfig, x0, free):
    lo, hi = bounds()
    sigma = np.array([sigma_for(v) for v in LEARNING_VARIABLES])[free]
    if config.algorithm == "cma-es":
        from learning.cmaes import CMAES
        return CMAES(x0[free], sigma, lo[free], hi[free], seed=config.seed, tol=config.tol)
    from learning.pi2 import PI2
    return PI2(x0[free], sigma, lo[free], hi[free], seed=config.seed, tol=config.tol,
               adapt_covariance=config.algorithm == "pi2-cma")


def _finite_or_none(x: float):
    return float(x) if math.isfinite(x) else None


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


class LearningRun:
    """The state of a learning run, saved as plain data after every update."""

    def __init__(self, scenario: Scenario, config: LearnConfig, out: Path):
        self.scenario, self.config, self.out = scenario, config, out
        self.free = np.array([v.group in config.groups for v in LEARNING_VARIABLES])
        x0 = scenario.baseline.copy()
        if config.init == "random":
            lo, hi = bounds()
            rng = np.random.default_rng(config.seed)
            x0[self.free] = rng.uniform(lo[self.free], hi[self.free])
        self.fixed = x0
        self.opt = _optimiser(config, x0, self.free)
        self.rollouts = 0
        self.exploration_time = 0.0
        self.policy_cost = math.inf
        self.best_cost = math.inf
        self.history: list[dict] = []       # one entry per update: policy cost, mean, best cost
        self.wall_before = 0.0
        self.fail_penalty = CostWeights().fail_penalty

    # --- parameters and seeds
    def full(self, x_free) -> np.ndarray:
        p = self.fixed.copy()
        p[self.free] = x_free
        return p

    def seed_of(self, index: int) -> int:
        return int(self.config.seed) * 1_000_003 + index

    def _score(self, result: dict) -> float:
        c = result["cost"]
        return c if math.isfinite(c) else self.fail_penalty

    # --- the loop
    def _log(self, record: dict) -> None:
        with open(self.out / "rollouts.jsonl", "a") as fh:
            fh.write(json.dumps(record, default=float) + "\n")

    def _evaluate_policy(self, runner: RolloutRunner, update: int) -> dict:
        mean = self.full(self.opt.mean)
        res = runner.run([(self.scenario, mean, self.seed_of(self.rollouts), math.inf)])[0]
        self._log({"update": update, "rollout": self.rollouts, "kind": "policy", **res, "params": params_to_dict(mean)})
        self.rollouts += 1
        self.exploration_time += res["sim_time_s"]
        self.policy_cost = self._score(res)
        self.opt.record_policy_cost(self.policy_cost)
        self.best_cost = min(self.best_cost, self.policy_cost) if update == 0 else self.best_cost
        self.history.append({"update": update, "policy_cost": self.policy_cost, "mean": mean.tolist(),
                             "best_cost": self.best_cost, "exploration_time_s": self.exploration_time,
                             "cot_mech": res["cot_mech"], "rollouts": self.rollouts})
        return res

    def done(self, wall: float) -> bool:
        c = self.config
        return bool(self.opt.converged or self.rollouts >= c.max_rollouts or (c.max_time and wall >= c.max_time))

    def run(self, runner: RolloutRunner, progress=None) -> None:
        wall0 = time.time()
        if not self.history:                        # update 0: the initial policy, noise-free
            self._evaluate_policy(runner, 0)
            self.save()
        while not self.done(self.wall_before + time.time() - wall0):
            update = len(self.history)
            batch = self.opt.ask()
            first = self.rollouts
            jobs = [(self.scenario, self.full(x), self.seed_of(first + k), self.policy_cost)
                    for k, x in enumerate(batch)]
            results = runner.run(jobs)
            costs = [self._score(r) for r in results]
            for k, (x, r) in enumerate(zip(batch, results)):
                self._log({"update": update, "rollout": first + k, "kind": "exploration", **r,
                           "params": params_to_dict(self.full(x))})
            self.rollouts += len(batch)
            self.exploration_time += sum(r["sim_time_s"] for r in results)
            self.best_cost = min(self.best_cost, *costs)
            self.opt.tell(batch, costs)
            res = self._evaluate_policy(runner, update)
            self.wall_before += time.time() - wall0
            wall0 = time.time()
            self.save()
            log.info("update %3d | rollouts %4d | best %9.3f | policy %9.3f | CoT %.3f | wall %6.0f s | "
                     "exploration %6.0f s", update, self.rollouts, self.best_cost, self.policy_cost,
                     res["cot_mech"], self.wall_before, self.exploration_time)
            if progress is not None:
                progress(self, res)
        self.wall_before += time.time() - wall0

    # --- checkpoint as data
    def state(self) -> dict:
        return {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
                "config": asdict(self.config), "scenario": scenario_dict(self.scenario),
                "fixed": self.fixed.tolist(), "optimiser": self.opt.state_dict(),
                "rollouts": self.rollouts, "exploration_time_s": self.exploration_time,
                "policy_cost": _finite_or_none(self.policy_cost), "best_cost": _finite_or_none(self.best_cost),
                "wall_s": self.wall_before, "history": self.history}

    def save(self) -> None:
        _atomic_write(self.out / CHECKPOINT, json.dumps(self.state(), indent=1, default=float))

    @classmethod
    def load(cls, out: Path) -> "LearningRun":
        path = Path(out) / CHECKPOINT
        if not path.exists():
            raise CheckpointError(f"resume {out}: no {CHECKPOINT} there (was the run started with out={out}?)")
        try:
            data = json.loads(path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise CheckpointError(f"{path}: not valid JSON ({exc}); the file is corrupt — restore it from a "
                                  "backup or start a new run") from None
        if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
            raise CheckpointError(f"{path}: not a hyq-cosim learning checkpoint (no format "
                                  f"{CHECKPOINT_FORMAT!r})")
        if data.get("version") != CHECKPOINT_VERSION:
            raise CheckpointError(f"{path}: checkpoint version {data.get('version')!r}; this hyq-cosim reads "
                                  f"version {CHECKPOINT_VERSION}")
        try:
            run = cls(scenario_from_dict(data["scenario"]), LearnConfig(**{**data["config"],
                      "groups": tuple(data["config"]["groups"])}), Path(out))
            run.fixed = np.array(data["fixed"], float)
            run.opt = type(run.opt).from_state(data["optimiser"])
            run.rollouts = int(data["rollouts"])
            run.exploration_time = float(data["exploration_time_s"])
            run.policy_cost = math.inf if data["policy_cost"] is None else float(data["policy_cost"])
            run.best_cost = math.inf if data["best_cost"] is None else float(data["best_cost"])
            run.wall_before = float(data["wall_s"])
            run.history = list(data["history"])
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"{path}: checkpoint incomplete or malformed ({type(exc).__name__}: {exc})") from None
        run._truncate_log()
        return run

    def _truncate_log(self) -> None:
        """Drop rollouts logged after the checkpoint (an interrupted update runs again on resume)."""
        path = self.out / "rollouts.jsonl"
        if not path.exists():
            return
        lines = path.read_text().splitlines()
        keep = [line for line in lines if line.strip() and json.loads(line)["rollout"] < self.rollouts]
        if len(keep) != len(lines):
            _atomic_write(path, "".join(line + "\n" for line in keep))

    # --- the end
    def finish(self, runner: RolloutRunner) -> dict:
        """Re-evaluate baseline and learned policy noise-free (the scenario's own terrain seed) and report."""
        from hyq_cosim.figures.learning import learning_figures
        scen = self.scenario
        seed = scen.model.terrain.seed
        learned = self.full(self.opt.mean)
        base_res, learned_res = runner.run([(scen, scen.baseline, seed, math.inf), (scen, learned, seed, math.inf)])
        write_params(self.out / "learned_params.toml", learned,
                     f"learned by hyq-cosim ({self.config.algorithm}) on {scen.name}, {self.rollouts} rollouts")
        paths = learning_figures(self.history, scen.baseline, scen.name, self.out)
        improvement = (1 - learned_res["cot_mech"] / base_res["cot_mech"]) if base_res["cot_mech"] > 0 else math.nan
        c = self.config
        summary = {
            "scenario": scen.name, "algorithm": c.algorithm, "groups": list(c.groups), "init": c.init,
            "seed": c.seed, "rollouts": self.rollouts, "updates": len(self.history) - 1,
            "exploration_time_s": self.exploration_time, "wall_s": self.wall_before,
            "baseline_cot": base_res["cot_mech"], "learned_cot": learned_res["cot_mech"],
            "cot_improvement": improvement, "baseline_cost": base_res["cost"], "learned_cost": learned_res["cost"],
            "baseline_speed_mps": base_res["mean_speed_mps"], "learned_speed_mps": learned_res["mean_speed_mps"],
            "baseline_terms": base_res["terms"], "learned_terms": learned_res["terms"],
            "converged": bool(self.opt.converged), "learned_status": learned_res["status"],
            "learned_gait": {name: float(learned[VARIABLE_NAMES.index(name)])
                             for name in ("step_height", "step_length", "step_frequency", "duty_factor")},
            "learned_params": params_to_dict(learned), "figures": [p.name for p in paths],
        }
        (self.out / "summary.json").write_text(json.dumps(summary, indent=2, default=float))
        return summary


class _ProgressBar:
    """A tqdm bar over the rollout budget (stderr), updated after every policy update."""

    def __init__(self, run: LearningRun):
        from tqdm import tqdm
        self.bar = tqdm(total=run.config.max_rollouts, initial=min(run.rollouts, run.config.max_rollouts),
                        unit="rollout", desc=f"learning {run.scenario.name}", dynamic_ncols=True)

    def __call__(self, run: LearningRun, res: dict) -> None:
        self.bar.update(max(0, min(run.rollouts, self.bar.total) - self.bar.n))
        self.bar.set_postfix(update=len(run.history) - 1, policy=f"{run.policy_cost:.2f}",
                             CoT=f"{res['cot_mech']:.3f}")

    def close(self) -> None:
        self.bar.close()


def _run_to_end(run: LearningRun, workers: int | None, scheduler: str | None, progress: bool, rollout) -> LearnResult:
    bar = _ProgressBar(run) if progress else None
    try:
        with RolloutRunner(rollout, workers or os.cpu_count() or 1, scheduler) as runner:
            run.run(runner, progress=bar)
            summary = run.finish(runner)
    finally:
        if bar is not None:
            bar.close()
    return LearnResult(run.out, summary, run.history, LearnedParams(run.full(run.opt.mean)))


def learn(scenario: Scenario | str | Path = "flat-0.5", *, algorithm: str = "pi2", groups=GROUPS,
          init: str = "baseline", seed: int = 1, workers: int | None = None, scheduler: str | None = None,
          max_rollouts: int = 120, max_time: float | None = None, tol: float = 1e-2,
          rollout_duration: float | None = None, out: str | Path | None = None, progress: bool = True,
          rollout=evaluate_rollout) -> LearnResult:
    """Learn gait parameters, swing impedance and trunk gains on a scenario; see the module docstring.

    ``workers``: local processes (default: all cores); ``scheduler``: a Dask scheduler address instead.
    ``out``: the run directory (default ``runs/learn-<scenario>-<algorithm>-<seed>``); it must not hold a
    run already (use :func:`resume`). ``rollout(scenario, params, seed, policy_cost) -> dict`` replaces
    the co-simulated rollout (for analytic studies and tests; it must be picklable for a pool).
    Everything is checked before the first rollout; an interrupt leaves the last checkpoint intact.
    """
    config = LearnConfig(algorithm, groups, init, seed, max_rollouts, max_time, tol, rollout_duration)
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers = {workers!r}: need an integer of at least 1")
    scen = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if rollout_duration is not None:
        if scen.discard_time >= rollout_duration:
            raise ValueError(f"rollout_duration = {rollout_duration} s must exceed the scenario's discarded "
                             f"acceleration phase ({scen.discard_time} s)")
        scen = scen.with_overrides(duration=rollout_duration)
    from hyq_cosim.cosim.controller import hyq_rcf
    hyq_rcf().check_params(scen.baseline)
    out = Path(out or f"runs/learn-{scen.name}-{algorithm}-{seed}")
    if (out / CHECKPOINT).exists():
        raise ValueError(f"out = {out} already holds a learning run; resume it or choose another directory")
    check_out_dir(out)
    run = LearningRun(scen, config, out)
    (out / "config.json").write_text(json.dumps({"config": asdict(config), "scenario": scenario_dict(scen),
                                                 "workers": workers, "scheduler": scheduler}, indent=2, default=str))
    log.info("learning %s with %s over %s (%d variables); run directory %s", scen.name, algorithm,
             ", ".join(config.groups), int(run.free.sum()), out)
    return _run_to_end(run, workers, scheduler, progress, rollout)


def resume(run_dir: str | Path, *, workers: int | None = None, scheduler: str | None = None,
           progress: bool = True, rollout=evaluate_rollout) -> LearnResult:
    """Continue the learning run in ``run_dir`` from its checkpoint, to the result it would have had."""
    run = LearningRun.load(Path(run_dir))
    log.info("resuming %s: update %d, %d rollouts", run_dir, len(run.history) - 1, run.rollouts)
    return _run_to_end(run, workers, scheduler, progress, rollout)

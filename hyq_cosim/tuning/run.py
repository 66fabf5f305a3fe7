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

import inspect
import json
import logging
import math
import time
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from controllers.rcf import (GROUPS, LEARNING_VARIABLES, SEED_GROUPS, Params, bounds, default_params, group_slice,
                             params_to_dict)
from learning.cost import ENERGY_SOURCES, CostWeights

from hyq_cosim.cosim.scenario import Scenario, load_scenario, scenario_dict, scenario_from_dict, write_params
from hyq_cosim.processes import refuse_in_worker_bootstrap
from hyq_cosim.rundir import (RunDirError, RunLock, append_line, atomic_write, claim_run_dir, dumps, next_free_dir,
                              read_jsonl, run_kind, write_json)
from hyq_cosim.tuning.cluster import probe_scheduler
from hyq_cosim.tuning.evaluate import check_energy_source, evaluate_rollout
from hyq_cosim.tuning.provenance import environment
from hyq_cosim.tuning.runner import RolloutRunner, check_workers, local_workers

log = logging.getLogger(__name__)

ALGORITHMS = ("pi2", "pi2-cma", "cma-es")
# what learn(algorithm="auto") picks (docs/learning.md, "The default on stochastic ground"): the seed's PI² on
# deterministic ground; CMA-ES with one validation terrain on stochastic ground, where a rollout's cost
# carries its terrain's luck and PI²'s re-scored elites and three validation terrains spend 8 of every 11
# rollouts (measured over learning seeds: docs/study/regenerated/repeats-*)
AUTO_STOCHASTIC = ("cma-es", 1)
PLANT_COSTS = ("mean", "worst")
# terrain seeds: seed * 1000003 + index; the index ranges keep exploration, validation and held-out apart
EXPLORATION_UPDATE_SEEDS, VALIDATION_SEEDS, HELDOUT_SEEDS = 500_000, 900_000, 950_000
CHECKPOINT = "checkpoint.json"
CHECKPOINT_FORMAT = "hyq-cosim learning checkpoint"
CHECKPOINT_VERSION = 2     # 2: 28 learning variables (the stance group appended), convergence_window
# exploration noise (standard deviation) per variable, by name or group [documented in docs/learning.md]
DEFAULT_SIGMA = {"step_height": 0.01, "step_length": 0.01, "step_frequency": 0.08, "duty_factor": 0.02,
                 "impedance": 250.0, "stance_impedance": 250.0, "kp_roll": 100.0, "kd_roll": 15.0, "kp_pitch": 100.0, "kd_pitch": 15.0}


FALL_STATUSES = ("fell", "failed")
# the step height's floor above the highest stone on stochastic ground: the issue-27 learning fell at
# 5.5 cm over 3 cm stones (1 of 5 terrains), 5 cm fell on 1 of 3, 4 cm on 2 of 3, 6.2 cm on none of 25;
# 3.5 cm puts the floor (6.5 cm) one exploration sigma (1 cm) above the highest that fell
DEFAULT_CLEARANCE_MARGIN = 0.035


class CheckpointError(ValueError):
    """A checkpoint that is corrupt, foreign or of another version; the message says which."""


@dataclass(frozen=True)
class LearnConfig:
    """What a learning run is asked to do; checked on construction (errors name the field)."""
    algorithm: str = "pi2"
    groups: tuple[str, ...] = SEED_GROUPS   # the stance impedance constant, as the seed
    init: str = "baseline"
    seed: int = 1
    max_rollouts: int | None = None     # budget (auto: 120 on deterministic ground, 500 stochastic)
    max_time: float | None = None       # wall-time budget [s]
    tol: float = 1e-2                   # convergence: relative change of the policy cost (the seed's 1e-2)
    rollout_duration: float | None = None
    # terrain noise (stochastic scenarios; see docs/learning.md): "auto" picks per scenario
    terrain_noise: str = "auto"         # "per-rollout" (a new terrain each rollout) or "common" (one per update)
    elite_handling: str = "auto"        # "best-ever" (the seed's), "reevaluate", "ageing" or "none"
    validation_terrains: int | None = None   # fixed terrains of the learning curve (auto: 1 flat, 3 stochastic)
    heldout_terrains: int = 5           # unseen terrains of the final comparison (stochastic scenarios)
    overlap: bool = True                # policy evaluation in one batch with the next exploration (see run)
    nominal_speed_ratio: tuple[float, float] | None = (1.0, 1.2)   # Ls f / (D v*) kept in this range (ours)
    energy: str = "mechanical"          # the cost's r_e: Σ|ω τ| or the supply's power (learning.cost)
    energy_weight: float | None = None  # w_e of r_e (None: CostWeights' 1e-4, the seed's)
    energy_per: str = "desired"         # r_e per metre at v* (the seed's) or per metre travelled (learning.cost)
    # updates per window of the convergence test (the seed's 1e-2 between two window means; auto: 5 on
    # deterministic ground, 10 on stochastic, where windows of 5 end learning by chance: docs/learning.md)
    convergence_window: int | None = None
    # falls on stochastic ground (docs/learning.md, "Not learning to the edge of a fall"): a policy that
    # falls on a validation terrain is rejected (the policy in force stays the last accepted one), and the
    # step height keeps clearance_margin above the highest stone (auto: both on with stones, off on flat)
    reject_falls: bool | None = None
    clearance_margin: float | None = None   # [m]
    # robust learning (docs/transfer.md): every rollout on each of these plants (their definitions:
    # plant_rollouts.plant_definition), its cost the mean; () learns on the model itself, as before
    plants: tuple[dict, ...] = ()
    # what a candidate on a plant set scores: "mean" (the plants' mean cost) or "worst" (the highest of its
    # plants' costs, each over the baseline's cost on that plant, times the baseline's mean: docs/transfer.md)
    plant_cost: str = "mean"
    # robot-time budget [s]: simulated time of every rollout (exploration, re-evaluation, the policy's
    # validation) at real-time factor 1; an update that could overshoot it is not started (docs/learning.md)
    max_robot_time: float | None = None
    # the final comparison's rollout time [s] (None: the scenario's own, whatever rollout_duration is)
    heldout_duration: float | None = None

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
        if self.max_rollouts is not None and (isinstance(self.max_rollouts, bool) or not isinstance(self.max_rollouts, int)
                                              or self.max_rollouts < 1):
            raise ValueError(f"max_rollouts = {self.max_rollouts!r}: need an integer of at least 1")
        if self.max_time is not None and not (self.max_time > 0):
            raise ValueError(f"max_time = {self.max_time!r}: must be > 0 s (or None for no budget)")
        if self.max_robot_time is not None and not (isinstance(self.max_robot_time, (int, float))
                                                    and math.isfinite(self.max_robot_time) and self.max_robot_time > 0):
            raise ValueError(f"max_robot_time = {self.max_robot_time!r}: must be > 0 s of robot time (or None for "
                             "no budget)")
        if not (0 < self.tol < 1):
            raise ValueError(f"tol = {self.tol!r}: must be in (0, 1)")
        for name in ("rollout_duration", "heldout_duration"):
            d = getattr(self, name)
            if d is not None and not (isinstance(d, (int, float)) and math.isfinite(d) and d > 0):
                raise ValueError(f"{name} = {d!r}: must be > 0 s (or None for the scenario's)")
        if self.terrain_noise not in ("auto", "per-rollout", "common"):
            raise ValueError(f"terrain_noise = {self.terrain_noise!r}: use auto, per-rollout or common")
        if self.elite_handling not in ("auto", "best-ever", "reevaluate", "ageing", "none"):
            raise ValueError(f"elite_handling = {self.elite_handling!r}: use auto, best-ever, reevaluate, ageing or none")
        for name in ("validation_terrains", "heldout_terrains", "convergence_window"):
            n = getattr(self, name)
            if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
                raise ValueError(f"{name} = {n!r}: need an integer of at least 1")
        if self.energy not in ENERGY_SOURCES:
            raise ValueError(f"energy = {self.energy!r}: use one of {', '.join(ENERGY_SOURCES)}")
        if self.energy_weight is not None and not (isinstance(self.energy_weight, (int, float))
                                                   and math.isfinite(self.energy_weight) and self.energy_weight > 0):
            raise ValueError(f"energy_weight = {self.energy_weight!r}: must be a number > 0 (or None for the seed's)")
        if self.energy_per not in ("desired", "travelled"):
            raise ValueError(f"energy_per = {self.energy_per!r}: use desired or travelled")
        if self.nominal_speed_ratio is not None:
            r = tuple(float(x) for x in self.nominal_speed_ratio)
            if len(r) != 2 or not (0 < r[0] < r[1] < math.inf):
                raise ValueError(f"nominal_speed_ratio = {self.nominal_speed_ratio!r}: need (low, high) with "
                                 "0 < low < high, or None")
            object.__setattr__(self, "nominal_speed_ratio", r)
        if self.reject_falls is not None and not isinstance(self.reject_falls, bool):
            raise ValueError(f"reject_falls = {self.reject_falls!r}: use True, False or None (auto)")
        if self.reject_falls and self.algorithm == "cma-es":
            raise ValueError("reject_falls = True: CMA-ES's mean lives in the strategy's state and cannot revert; use pi2 or "
                             "pi2-cma, or reject_falls=None")
        if self.clearance_margin is not None and not (isinstance(self.clearance_margin, (int, float))
                                                      and not isinstance(self.clearance_margin, bool)
                                                      and 0 <= self.clearance_margin < 0.15):
            raise ValueError(f"clearance_margin = {self.clearance_margin!r}: need a height in [0, 0.15) m "
                             "(or None for the default)")
        if isinstance(self.plants, (str, dict)) or not all(isinstance(p, dict) for p in self.plants):
            raise ValueError(f"plants = {self.plants!r}: need a sequence of plant definitions (dicts; learn() "
                             "takes names and files)")
        object.__setattr__(self, "plants", tuple(self.plants))
        if self.plant_cost not in PLANT_COSTS:
            raise ValueError(f"plant_cost = {self.plant_cost!r}: use one of {', '.join(PLANT_COSTS)}")
        if self.plant_cost != "mean" and not self.plants:
            raise ValueError(f"plant_cost = {self.plant_cost!r} scores a set of plants: give plants too")
        if self.algorithm == "cma-es" and self.elite_handling not in ("auto", "best-ever"):
            raise ValueError(f"elite_handling = {self.elite_handling!r}: CMA-ES keeps no elites (every generation "
                             "is ranked afresh); use auto")

    def resolved(self, stochastic: bool) -> "LearnConfig":
        """``auto`` settings made concrete: on a stochastic terrain every rollout of an update shares its
        terrain (common random numbers), elites are re-evaluated on it, and the learning curve is the mean
        over 3 fixed validation terrains, tested for convergence on windows of 10 updates; on flat ground
        the seed's PI² as it is (bit-identical). Learning on plants also rejects a policy that falls."""
        from dataclasses import replace
        return replace(self,
                       terrain_noise=("common" if stochastic else "per-rollout") if self.terrain_noise == "auto"
                       else self.terrain_noise,
                       elite_handling=(("reevaluate" if stochastic and self.algorithm != "cma-es" else "best-ever")
                                       if self.elite_handling == "auto" else self.elite_handling),
                       validation_terrains=(3 if stochastic else 1) if self.validation_terrains is None
                       else self.validation_terrains,
                       # an update costs 11 rollouts on stochastic ground (2 new, 6 re-evaluated, 3 validation)
                       max_rollouts=(500 if stochastic else 120) if self.max_rollouts is None else self.max_rollouts,
                       convergence_window=(10 if stochastic else 5) if self.convergence_window is None
                       else self.convergence_window,
                       # a plant set is uncertainty too: a policy that falls on any plant is rejected
                       reject_falls=((stochastic or bool(self.plants)) and self.algorithm != "cma-es")
                       if self.reject_falls is None else self.reject_falls,
                       clearance_margin=(DEFAULT_CLEARANCE_MARGIN if stochastic else 0.0)
                       if self.clearance_margin is None else float(self.clearance_margin))


@dataclass
class LearnResult:
    """What :func:`learn` and :func:`resume` return."""
    out: Path
    summary: dict
    history: list[dict] = field(repr=False)
    params: Params = field(repr=False)          # the learned variables, by name: params.duty_factor

    @property
    def converged(self) -> bool:
        return bool(self.summary["converged"])

    def rerun(self) -> Path:
        """``learning.rrd`` in the run directory: the learning curve and every rollout as a Rerun recording
        (needs the ``viewer`` extra; docs/viewer.md)."""
        from hyq_cosim.figures.rrd import write_learning_recording
        return write_learning_recording(self.out)


def sigma_for(var) -> float:
    return DEFAULT_SIGMA.get(var.name, DEFAULT_SIGMA.get(var.group))


def learning_bounds(scenario: Scenario, config: LearnConfig) -> tuple[np.ndarray, np.ndarray]:
    """The admissible region of a (resolved) run: the variables' bounds, the step height's lower bound
    raised to ``clearance_margin`` above the terrain's highest stone (a foot-clearance margin)."""
    lo, hi = bounds()
    terrain = scenario.model.terrain
    if terrain.stochastic and config.clearance_margin:
        h = Params.index("step_height")
        lo[h] = max(lo[h], terrain.max_height + config.clearance_margin)
        if lo[h] >= hi[h]:
            raise ValueError(f"clearance_margin = {config.clearance_margin} m over stones of {terrain.max_height} m "
                             f"leaves no step height below its upper bound {hi[h]} m; choose a smaller margin")
    return lo, hi


def _optimiser(config: LearnConfig, x0, free, lo, hi):
    sigma = np.array([sigma_for(v) for v in LEARNING_VARIABLES])[free]
    if config.algorithm == "cma-es":
        from learning.cmaes import CMAES
        return CMAES(x0[free], sigma, lo[free], hi[free], seed=config.seed, tol=config.tol,
                     window=config.convergence_window)
    from learning.pi2 import PI2
    return PI2(x0[free], sigma, lo[free], hi[free], seed=config.seed, tol=config.tol,
               window=config.convergence_window, adapt_covariance=config.algorithm == "pi2-cma", elite_handling=config.elite_handling)


def _plant_policy_costs(results: list[dict]) -> dict:
    """The policy's cost on each plant, the mean over its validation terrains (a plant whose rollout gave
    no finite cost is left out: no early abort on it)."""
    costs: dict[str, list[float]] = {}
    for r in results:
        for p in r.get("plants", ()):
            costs.setdefault(p["plant"], []).append(p["cost"])
    return {name: float(np.mean(c)) for name, c in costs.items() if all(math.isfinite(x) for x in c)}


def _finite_or_none(x: float):
    return float(x) if math.isfinite(x) else None


_atomic_write = atomic_write      # a failed write (full disk) keeps the old file and says so


class LearningRun:
    """The state of a learning run, saved as plain data after every update."""

    def __init__(self, scenario: Scenario, config: LearnConfig, out: Path):
        self.stochastic = scenario.model.terrain.stochastic
        config = config.resolved(self.stochastic)
        # rollouts run for config.rollout_duration; the final comparison and the checkpoint keep the
        # scenario as given, so results learned with other rollout durations compare on one measure
        self.measured_scenario = scenario
        if config.rollout_duration is not None and config.rollout_duration != scenario.duration:
            scenario = scenario.with_overrides(duration=config.rollout_duration)
        self.scenario, self.config, self.out = scenario, config, out
        self.free = np.array([v.group in config.groups for v in LEARNING_VARIABLES])
        lo, hi = learning_bounds(scenario, config)
        x0 = scenario.baseline.copy()
        if config.init == "random":
            rng = np.random.default_rng(config.seed)
            x0[self.free] = rng.uniform(lo[self.free], hi[self.free])
        below = [v.name for v, x, low, f in zip(LEARNING_VARIABLES, x0, lo, self.free) if f and x < low]
        if below:
            raise ValueError(f"the initial policy's {', '.join(below)} lies below the admissible region's floor "
                             f"({', '.join(f'{lo[Params.index(n)]:g}' for n in below)}: clearance_margin "
                             f"{config.clearance_margin} m over the stones); raise it or set clearance_margin=0")
        self.fixed = x0
        self.opt = _optimiser(config, x0, self.free, lo, hi)
        self.rollouts = 0
        self.exploration_time = 0.0
        self.policy_cost = math.inf
        self.best_cost = math.inf
        self.history: list[dict] = []       # one entry per update: policy cost, mean, best cost
        self.wall_before = 0.0
        self.fail_penalty = CostWeights().fail_penalty

    # --- parameters and seeds
    def full(self, x_free) -> np.ndarray:
        """The rollout's learning variables: the learned ones set, the gait kept speed-consistent."""
        p = self.fixed.copy()
        p[self.free] = x_free
        return self.speed_consistent(p)

    def speed_consistent(self, p: np.ndarray, region: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """The admissible region's speed constraint (ours, like the seed's exclusion of infeasible values):
        the gait's nominal speed Ls f / D stays within ``nominal_speed_ratio`` x v*, enforced by projecting
        the step length. Without it the energy term walks the learned trot to the edge of the speed dead
        band and past it (measured: docs/learning.md). ``region`` (lower, upper): the box the projected
        step length and frequency stay in (default the variables' bounds; an on-robot learning's envelope)."""
        ratio = self.config.nominal_speed_ratio
        if ratio is None:
            return p
        P = Params(p)
        lo, hi = bounds() if region is None else region
        v, L, F = self.scenario.desired_speed, Params.index("step_length"), Params.index("step_frequency")
        per_ratio = v * P.duty_factor / P.step_frequency
        P.step_length = float(np.clip(P.step_length, max(ratio[0] * per_ratio, lo[L]), min(ratio[1] * per_ratio, hi[L])))
        # the step length at its own bound: the step frequency makes up the rest (f = ratio v D / Ls)
        nominal = P.step_length * P.step_frequency / (P.duty_factor * v)
        if not ratio[0] <= nominal <= ratio[1] and P.step_length > 0:
            target = ratio[0] if nominal < ratio[0] else ratio[1]
            P.step_frequency = float(np.clip(target * v * P.duty_factor / P.step_length, lo[F], hi[F]))
        return p

    def seed_of(self, index: int) -> int:
        return int(self.config.seed) * 1_000_003 + index

    def _score(self, result: dict) -> float:
        c = result["cost"]
        if self.config.plant_cost == "worst" and result.get("plants"):
            c = self._worst_plant_cost(result["plants"])
        return c if math.isfinite(c) else self.fail_penalty

    def _worst_plant_cost(self, plants: list[dict]) -> float:
        """max over the plants of cost / the baseline's cost there, times the baseline's mean cost (so the
        baseline scores its mean, and the early abort and the 1e-2 test keep their scale); NaN when a plant
        has no finite cost. The baseline's costs: the update-0 policy's per plant (its own while it runs)."""
        reference = self.history[0]["plant_policy_costs"] if self.history else {p["plant"]: p["cost"] for p in plants}
        if any(p["plant"] not in reference or not math.isfinite(p["cost"]) for p in plants):
            return math.nan
        level = float(np.mean([reference[p["plant"]] for p in plants]))
        return level * max(p["cost"] / reference[p["plant"]] for p in plants)

    # --- the loop
    def _log(self, record: dict) -> None:
        # one whole line or nothing: a failed write (full disk) leaves the log as the checkpoint knows it
        append_line(self.out / "rollouts.jsonl", dumps(record, default=float))

    def validation_seeds(self) -> list[int]:
        """The policy's terrains: fixed for the whole run on stochastic ground, so that its learning curve
        changes only with the parameters (flat ground: one run, its seed is only a label)."""
        if not self.stochastic:
            return [self.seed_of(self.rollouts)]
        return [self.seed_of(VALIDATION_SEEDS + v) for v in range(self.config.validation_terrains)]

    def exploration_seeds(self, batch, first: int) -> list[int]:
        """Terrains of an update's rollouts (``first``: the index of its first rollout in the run)."""
        if self.config.terrain_noise == "common":       # common random numbers: one terrain per update
            return [self.seed_of(EXPLORATION_UPDATE_SEEDS + batch.update)] * len(batch)
        return [self.seed_of(first + k) for k in range(len(batch))]

    def _policy_jobs(self) -> list[tuple]:
        mean = self.full(self.opt.mean)
        return [(self.scenario, mean, seed, math.inf) for seed in self.validation_seeds()]

    def _record_policy(self, update: int, results: list[dict]) -> dict:
        mean = self.full(self.opt.mean)
        for r in results:
            self._log({"update": update, "rollout": self.rollouts, "kind": "policy", **r, "params": params_to_dict(mean)})
            self.rollouts += 1
            self.exploration_time += r["sim_time_s"]
        cost = float(np.mean([self._score(r) for r in results]))
        falls = sum(r["status"] in FALL_STATUSES for r in results)
        cot = float(np.mean([r["cot_mech"] for r in results]))
        entry = {"update": update, "policy_cost": cost, "mean": mean.tolist(), "free_mean": self.opt.mean.tolist(),
                 "validation_falls": falls}
        if self.config.plants:
            entry["plant_policy_costs"] = _plant_policy_costs(results)
        if self.config.reject_falls and falls and update > 0:
            # the update is rejected: the policy in force (next exploration's centre, early-abort threshold,
            # learning curve, final policy) stays the last accepted one
            accepted = self.accepted_policy()
            self.opt.mean = np.array(accepted["free_mean"], float)
            self.policy_cost = accepted["policy_cost"]
            entry["rejected"] = True
            log.info("update %d rejected: the policy fell on %d of %d validation terrains; back to update %d's",
                     update, falls, len(results), accepted["update"])
        else:
            self.policy_cost = cost
            self.opt.record_policy_cost(cost)
        self.best_cost = min(self.best_cost, self.policy_cost) if update == 0 else self.best_cost
        self.history.append({**entry, "best_cost": self.best_cost, "exploration_time_s": self.exploration_time,
                             "cot_mech": cot, "rollouts": self.rollouts})
        return {**results[0], "cot_mech": cot}

    def accepted_policy(self) -> dict:
        """The history entry of the policy in force: the last update not rejected for a fall."""
        return next(e for e in reversed(self.history) if not e.get("rejected"))

    def abort_reference(self):
        """What an exploration rollout's early abort compares with: the policy's cost, and on a plant set
        the policy's cost on each plant (plant_rollouts.OnPlantSet; the mean would abort the dearer plants
        at a fraction of the seed's 150 %)."""
        if self.config.plants and self.history:
            per_plant = self.accepted_policy().get("plant_policy_costs")
            if per_plant:
                return dict(per_plant)
        return self.policy_cost

    def _exploration_jobs(self, batch, abort_cost, first: int) -> list[tuple]:
        return [(self.scenario, self.full(x), seed, abort_cost)
                for x, seed in zip(batch, self.exploration_seeds(batch, first))]

    def _record_exploration(self, update: int, batch, results: list[dict], kind_override: str | None = None) -> list[float]:
        kinds = getattr(batch, "kinds", ("new",) * len(batch))
        first = self.rollouts
        for k, (x, r, kind) in enumerate(zip(batch, results, kinds)):
            kind = kind_override or ("exploration" if kind == "new" else kind)
            self._log({"update": update, "rollout": first + k, "kind": kind, **r, "params": params_to_dict(self.full(x))})
        self.rollouts += len(batch)
        self.exploration_time += sum(r["sim_time_s"] for r in results)
        costs = [self._score(r) for r in results]
        if kind_override is None:
            self.best_cost = min(self.best_cost, *costs)
        return costs

    def done(self, wall: float) -> bool:
        c = self.config
        return bool(self.opt.converged or self.rollouts >= c.max_rollouts or (c.max_time and wall >= c.max_time)
                    or not self.robot_time_allows(len(self._policy_jobs())))

    def robot_time_allows(self, evaluations: int) -> bool:
        """Whether the next update fits the robot-time budget: its exploration and the ``evaluations``
        policy rollouts still to come with it, each at the rollout's full duration (an early abort only
        shortens a rollout). The first update always runs, as with ``max_rollouts``."""
        budget = self.config.max_robot_time
        if budget is None or self.opt.updates == 0:
            return True
        batch = self.opt.ask()
        worst = self.exploration_time + (len(batch) + evaluations) * self.rollout_robot_time()
        return worst <= budget

    def rollout_robot_time(self) -> float:
        """The most robot time one rollout adds: its duration, on each plant of a plant set (a rollout's
        ``sim_time_s`` is their sum: plant_rollouts.OnPlantSet)."""
        return self.scenario.duration * max(1, len(self.config.plants))

    def run(self, runner: RolloutRunner, progress=None) -> None:
        """Updates until converged or out of budget; a checkpoint after every update.

        ``overlap`` (default): the policy evaluation of update u runs in the same parallel batch as the
        exploration of update u + 1 (both need only the mean after update u), so a worker that finishes
        early starts the next rollout instead of idling. The exploration's early-abort threshold is then
        the previous policy's cost (update u - 1; none in the first update). When the policy evaluation
        shows convergence, that exploration was speculative: it is logged as such and not used.
        """
        wall0 = time.time()

        def tick(res):
            self.wall_before += time.time() - wall0
            self.save()
            log.info("update %3d | rollouts %4d | best %9.3f | policy %9.3f | CoT %.3f | wall %6.0f s | "
                     "exploration %6.0f s", len(self.history) - 1, self.rollouts, self.best_cost, self.policy_cost,
                     res["cot_mech"], self.wall_before, self.exploration_time)
            if progress is not None:
                progress(self, res)

        if not self.config.overlap:
            if not self.history:                        # update 0: the initial policy, noise-free
                self._record_policy(0, runner.run(self._policy_jobs()))
                self.save()
            while not self.done(self.wall_before + time.time() - wall0):
                update = len(self.history)
                batch = self.opt.ask()
                results = runner.run(self._exploration_jobs(batch, self.abort_reference(), self.rollouts))
                self.opt.tell(batch, self._record_exploration(update, batch, results))
                res = self._record_policy(update, runner.run(self._policy_jobs()))
                tick(res)
                wall0 = time.time()
            self.wall_before += time.time() - wall0
            return

        while self.opt.updates >= len(self.history):    # the policy after update u = len(history) is pending
            update = len(self.history)
            policy = self._policy_jobs()
            wall = self.wall_before + time.time() - wall0
            explore = not (self.opt.converged or self.rollouts + len(policy) >= self.config.max_rollouts
                           or (self.config.max_time and wall >= self.config.max_time)
                           or not self.robot_time_allows(2 * len(policy)))   # this policy's and the next
            batch = self.opt.ask() if explore else ()
            # the policy's rollouts come first in the run's numbering, then the exploration's
            explore_jobs = self._exploration_jobs(batch, self.abort_reference(), self.rollouts + len(policy)) if explore else []
            results = runner.run(policy + explore_jobs)
            res = self._record_policy(update, results[:len(policy)])
            if explore and not self.opt.converged:
                self.opt.tell(batch, self._record_exploration(update + 1, batch, results[len(policy):]))
            elif explore:
                self._record_exploration(update + 1, batch, results[len(policy):], kind_override="speculative")
            tick(res)
            wall0 = time.time()
            if not explore or self.opt.converged:
                break
        self.wall_before += time.time() - wall0

    # --- checkpoint as data
    def state(self) -> dict:
        return {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
                "config": asdict(self.config), "scenario": scenario_dict(self.measured_scenario),
                "fixed": self.fixed.tolist(), "optimiser": self.opt.state_dict(),
                "rollouts": self.rollouts, "exploration_time_s": self.exploration_time,
                "policy_cost": _finite_or_none(self.policy_cost), "best_cost": _finite_or_none(self.best_cost),
                "wall_s": self.wall_before, "history": self.history}

    def save(self) -> None:
        _atomic_write(self.out / CHECKPOINT, dumps(self.state(), indent=1, default=float))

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
        if data.get("version") not in (1, CHECKPOINT_VERSION):
            raise CheckpointError(f"{path}: checkpoint version {data.get('version')!r}; this hyq-cosim reads "
                                  f"versions 1 and {CHECKPOINT_VERSION}")
        try:
            if data["version"] == 1:
                data = _upgrade_checkpoint_v1(data)
            # a checkpoint from before the fall guard continues without it, as it began
            run = cls(scenario_from_dict(data["scenario"]), LearnConfig(**{"reject_falls": False, "clearance_margin": 0.0,
                      **data["config"], "groups": tuple(data["config"]["groups"])}), Path(out))
            run.fixed = np.array(data["fixed"], float)
            if run.fixed.shape != (len(LEARNING_VARIABLES),):
                raise ValueError(f"fixed has shape {run.fixed.shape}, expected ({len(LEARNING_VARIABLES)},)")
            run.opt = type(run.opt).from_state(data["optimiser"])
            run.rollouts = int(data["rollouts"])
            run.exploration_time = float(data["exploration_time_s"])
            run.policy_cost = math.inf if data["policy_cost"] is None else float(data["policy_cost"])
            run.best_cost = math.inf if data["best_cost"] is None else float(data["best_cost"])
            run.wall_before = float(data["wall_s"])
            # strict JSON wrote a missing number (a failed policy's CoT) as null
            run.history = [{k: math.nan if v is None else v for k, v in e.items()} for e in data["history"]]
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"{path}: checkpoint incomplete or malformed ({type(exc).__name__}: {exc})") from None
        run._check_same_run(data)
        run._truncate_log()
        return run

    def _check_same_run(self, checkpoint: dict) -> None:
        """The checkpoint belongs to the run that ``config.json`` describes (not one copied in from another
        run): same scenario and same configuration, else :class:`CheckpointError` before anything changes."""
        path = self.out / "config.json"
        if not path.exists():
            return                       # a run directory from before config.json was checked
        try:
            written = json.loads(path.read_text())
            run_scenario, run_config = written["scenario"], written["config"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise CheckpointError(f"{path}: unreadable ({exc}); cannot tell whether {CHECKPOINT} belongs to "
                                  "this run") from None
        ours = json.loads(dumps(checkpoint["scenario"]))
        if json.loads(dumps(run_scenario)) != ours:
            what = (f"scenario {ours.get('name')!r} but {path} says {run_scenario.get('name')!r}"
                    if ours.get("name") != run_scenario.get("name") else
                    f"another definition of scenario {ours.get('name')!r} than {path}")
            raise CheckpointError(f"{self.out / CHECKPOINT} is of {what}: the checkpoint was copied from another "
                                  "run; nothing was changed")
        # what makes a run this run; budgets and the like may be changed between sessions
        differ = [k for k in ("algorithm", "groups", "init", "seed") if k in run_config
                  and json.loads(dumps(run_config[k])) != json.loads(dumps(getattr(self.config, k)))]
        if differ:
            raise CheckpointError(f"{self.out / CHECKPOINT} differs from {path} in {', '.join(differ)}: the "
                                  "checkpoint was copied from another run; nothing was changed")

    def _early_abort_savings(self) -> dict:
        """How much simulated time the seed's early abort saved in this run (from rollouts.jsonl)."""
        path = self.out / "rollouts.jsonl"
        lines = read_jsonl(path) if path.exists() else []
        return _early_abort_figures(lines, self.scenario.duration)

    def _truncate_log(self) -> None:
        """Drop rollouts logged after the checkpoint (an interrupted update runs again on resume)."""
        path = self.out / "rollouts.jsonl"
        if not path.exists():
            return
        try:
            records = read_jsonl(path)       # a torn last line (a write cut short) is dropped, with a warning
            keep = [r for r in records if r["rollout"] < self.rollouts]
        except (ValueError, KeyError, TypeError) as exc:
            raise CheckpointError(f"{path}: {exc}") from None
        if len(keep) < self.rollouts:
            raise CheckpointError(f"{path} holds {len(keep)} rollouts before the checkpoint's {self.rollouts}: "
                                  f"the log and {CHECKPOINT} are not of the same run")
        if len(keep) != len(records) or not path.read_text().endswith("\n") and path.stat().st_size:
            _atomic_write(path, "".join(dumps(r, default=float) + "\n" for r in keep))

    # --- the end
    def heldout_scenario(self) -> Scenario:
        """The scenario of every comparison after the learning (summary.json's, evaluate_on_terrains'): its
        own duration, whatever the learning's rollouts were, or ``heldout_duration`` if given."""
        if self.config.heldout_duration is None:
            return self.measured_scenario
        return self.measured_scenario.with_overrides(duration=self.config.heldout_duration)

    def finish(self, runner: RolloutRunner) -> dict:
        """Baseline and learned policy compared noise-free: on the scenario's own terrain (flat), or as
        mean ± std over ``heldout_terrains`` terrains never used in the run (stochastic)."""
        from hyq_cosim.figures.learning import learning_figures
        scen = self.heldout_scenario()
        learned = self.full(self.opt.mean)
        seeds = ([self.seed_of(HELDOUT_SEEDS + n) for n in range(self.config.heldout_terrains)] if self.stochastic
                 else [scen.model.terrain.seed])
        results = runner.run([(scen, p, seed, math.inf) for p in (scen.baseline, learned) for seed in seeds])
        base, lrn = results[:len(seeds)], results[len(seeds):]
        write_params(self.out / "learned_params.toml", learned,
                     f"learned by hyq-cosim ({self.config.algorithm}) on {scen.name}, {self.rollouts} rollouts")
        paths = learning_figures(self.history, scen.baseline, scen.name, self.out)
        c = self.config
        summary = {
            "scenario": scen.name, "algorithm": c.algorithm, "groups": list(c.groups), "init": c.init,
            "seed": c.seed, "rollouts": self.rollouts, "updates": len(self.history) - 1,
            "exploration_time_s": self.exploration_time, "wall_s": self.wall_before,
            "max_robot_time": c.max_robot_time, "rollout_duration": self.scenario.duration,
            "heldout_duration": scen.duration, "terrain_noise": c.terrain_noise, "elite_handling": c.elite_handling,
            "validation_terrains": c.validation_terrains, "convergence_window": c.convergence_window,
            "evaluation_terrain_seeds": seeds, "energy": c.energy,
            "energy_weight": c.energy_weight if c.energy_weight is not None else CostWeights().w_e,
            "energy_per": c.energy_per, "nominal_speed_ratio": c.nominal_speed_ratio,
            "reject_falls": c.reject_falls, "clearance_margin": c.clearance_margin,
            "step_height_floor": float(learning_bounds(scen, c)[0][Params.index("step_height")]),
            "rejected_updates": [e["update"] for e in self.history if e.get("rejected")],
            "validation_falls": sum(e.get("validation_falls", 0) for e in self.history),
            "final_policy_update": self.accepted_policy()["update"] if c.reject_falls else len(self.history) - 1,
            **_comparison(base, lrn), "early_abort": self._early_abort_savings(),
            "baseline_terms": _mean_terms(base), "learned_terms": _mean_terms(lrn),
            "converged": bool(self.opt.converged), "learned_status": lrn[0]["status"],
            "learned_statuses": [r["status"] for r in lrn],
            "learned_gait": {name: float(learned[Params.index(name)])
                             for name in ("step_height", "step_length", "step_frequency", "duty_factor")},
            "learned_params": params_to_dict(learned), "figures": [p.name for p in paths],
            "environment": environment(),
        }
        if c.plants:
            summary["plants"] = [p.get("name") for p in c.plants]
        summary.update(self._outcome(base + lrn))
        write_json(self.out / "summary.json", summary, default=float)
        return summary

    def _outcome(self, final: list[dict]) -> dict:
        """``status`` "ok", or "failed" when no rollout of the run produced a cost (every one an error, a
        lost worker): such a run learned nothing and is never "converged"."""
        path = self.out / "rollouts.jsonl"
        records = (read_jsonl(path) if path.exists() else []) + final
        errors = [r for r in records if str(r.get("status", "")).startswith("error")]
        if records and len(errors) == len(records):
            first = errors[0]
            return {"status": "failed", "converged": False,
                    "cause": f"every one of the {len(records)} rollouts failed ({first['status']}); nothing was "
                             "learned" + (f" — first traceback: {first['traceback'].strip().splitlines()[-1]}"
                                          if first.get("traceback") else "")}
        return {"status": "ok"}


def _upgrade_checkpoint_v1(data: dict) -> dict:
    """Version 1 (18 learning variables, windows of 5): the stance variables appended at their default
    (the constant stance impedance those runs had) and the window they used; the run continues as it was."""
    seed_vars = group_slice("stance_impedance").start          # the appended group
    pad = default_params()[seed_vars:].tolist()

    def upgraded(vector):
        if len(vector) != seed_vars:
            raise ValueError(f"a version-1 vector has {len(vector)} values, expected {seed_vars}")
        return list(vector) + pad
    out = {**data, "version": CHECKPOINT_VERSION, "fixed": upgraded(data["fixed"]),
           "config": {"convergence_window": 5, **data["config"]},
           "history": [{**e, "mean": upgraded(e["mean"])} for e in data["history"]]}
    return out


def _early_abort_figures(log_lines: list[dict], duration: float) -> dict:
    aborted = [r for r in log_lines if r.get("status") == "aborted"]
    saved = sum(duration - r["sim_time_s"] for r in aborted)
    run = sum(r["sim_time_s"] for r in log_lines)
    return {"aborted_rollouts": len(aborted), "rollouts": len(log_lines), "simulated_s": run, "saved_s": saved,
            "saved_share": saved / (run + saved) if run + saved > 0 else 0.0}


def _mean_terms(results: list[dict]) -> dict:
    keys = set().union(*(r["terms"] for r in results))
    return {k: float(np.mean([r["terms"].get(k, math.nan) for r in results])) for k in sorted(keys)}


def _comparison(base: list[dict], learned: list[dict]) -> dict:
    """Baseline vs learned: means (and std and the improvement's standard error over several terrains)."""
    out = {}
    for key, name in (("cot_mech", "cot"), ("cot_hydraulic", "cot_hydraulic"), ("cost", "cost"),
                      ("mean_speed_mps", "speed_mps")):
        b = np.array([r[key] for r in base], float)
        lv = np.array([r[key] for r in learned], float)
        out[f"baseline_{name}"], out[f"learned_{name}"] = float(np.mean(b)), float(np.mean(lv))
        if len(base) > 1:
            out[f"baseline_{name}_std"], out[f"learned_{name}_std"] = float(np.std(b, ddof=1)), float(np.std(lv, ddof=1))
    b = np.array([r["cot_mech"] for r in base], float)
    lv = np.array([r["cot_mech"] for r in learned], float)
    out["cot_improvement"] = float(1 - lv.mean() / b.mean()) if b.mean() > 0 else math.nan
    if len(base) > 1:      # paired per terrain: the terrain's own difficulty cancels
        per = 1 - lv / b
        out["cot_improvement_stderr"] = float(np.std(per, ddof=1) / math.sqrt(len(per)))
    out["learned_failures"] = sum(r["status"] in FALL_STATUSES for r in learned)
    out["baseline_failures"] = sum(r["status"] in FALL_STATUSES for r in base)
    return out


class _ProgressBar:
    """A tqdm bar over the budget (stderr), updated after every policy update: robot time [s] when the run
    has a robot-time budget (the one that ends it), else rollouts. The last update may pass a rollout
    budget (updates are whole): then the total grows to the rollouts run, never sits at 100 % while work
    goes on."""

    def __init__(self, run: LearningRun):
        from tqdm import tqdm
        self.robot_time = run.config.max_robot_time is not None
        done, total = self._progress(run), (run.config.max_robot_time if self.robot_time else run.config.max_rollouts)
        self.bar = tqdm(total=max(total, done), initial=done, unit="s of robot time" if self.robot_time else "rollout",
                        desc=f"learning {run.scenario.name}", dynamic_ncols=True)

    def _progress(self, run: LearningRun):
        return round(run.exploration_time, 1) if self.robot_time else run.rollouts

    def __call__(self, run: LearningRun, res: dict) -> None:
        done = self._progress(run)
        if done > self.bar.total:
            self.bar.total = done
        self.bar.update(done - self.bar.n)
        self.bar.set_postfix(update=len(run.history) - 1, policy=f"{run.policy_cost:.2f}",
                             CoT=f"{res['cot_mech']:.3f}")

    def close(self) -> None:
        self.bar.close()


def _scored_rollout(c: LearnConfig, rollout):
    """The rollout with the run's cost weights (the default passes none, as before), on the run's plants
    if it has any (each rollout on every plant, the cost their mean: tuning/plant_rollouts.py)."""
    if c.energy != "mechanical" or c.energy_weight is not None or c.energy_per != "desired":
        from functools import partial
        rollout = partial(rollout, weights=CostWeights(energy=c.energy, energy_per=c.energy_per, **(
            {"w_e": float(c.energy_weight)} if c.energy_weight is not None else {})))
    if c.plants:
        from hyq_cosim.tuning.plant_rollouts import OnPlantSet, load_plants
        rollout = OnPlantSet(rollout, load_plants(c.plants))
    return rollout


def _run_to_end(run: LearningRun, workers: int | None, scheduler: str | None, progress: bool, rollout,
                lock: RunLock | None = None) -> LearnResult:
    environment()       # taken now, as the run (re)starts: summary.json records the code that ran
    with lock or RunLock(run.out):             # released however the run ends
        rollout = _scored_rollout(run.config, rollout)
        bar = _ProgressBar(run) if progress else None
        try:
            with RolloutRunner(rollout, local_workers(workers), scheduler) as runner:
                run.run(runner, progress=bar)
                summary = run.finish(runner)
        finally:
            if bar is not None:
                bar.close()
    return LearnResult(run.out, summary, run.history, Params(run.full(run.opt.mean)))


def default_run_dir(scenario_name: str, algorithm: str, seed: int) -> Path:
    """``runs/learn-<scenario>-<algorithm>-<seed>``, or, when a run is there already, the first free
    ``...-2``, ``...-3`` (logged: the earlier run stays as it is)."""
    base = Path(f"runs/learn-{scenario_name}-{algorithm}-{seed}")
    out = next_free_dir(base)
    if out != base:
        done = (base / "summary.json").exists()
        log.warning("%s holds %s run; this run goes to %s%s", base, "a finished" if done else "an unfinished", out,
                    "" if done else f" (continue the earlier one with --resume {base})")
    return out


# inside budget_warnings_once(): the warnings already given (per thread and task, as contextvars are)
_budget_said: ContextVar[set[str] | None] = ContextVar("budget_said", default=None)


@contextmanager
def budget_warnings_once():
    """For a caller that checks and runs many learnings with one set of options (``learn --repeat``, a
    policy library): each budget warning is said once in the call, not twice per learning."""
    token = _budget_said.set(_budget_said.get() if _budget_said.get() is not None else set())
    try:
        yield
    finally:
        _budget_said.reset(token)


def _warn_budget(message: str, *args) -> None:
    said, text = _budget_said.get(), message % args
    if said is not None:
        if text in said:
            return
        said.add(text)
    log.warning(text)


def check_budget(config: LearnConfig, stochastic: bool) -> None:
    """Updates are whole: exploration stops at the first update that reaches the budget and the last
    policy's evaluation (its validation terrains) comes on top (docs/api.md). A budget below the first
    update (2 x validation terrains + 8 samples, PI²'s or CMA-ES's generation) still runs that update, said
    before the run; a budget no larger than the validation terrains runs none (the start policy evaluated
    and kept), said too."""
    c = config.resolved(stochastic)
    first = c.validation_terrains * 2 + 8
    if c.max_rollouts <= c.validation_terrains:
        # the overlap loop explores only while the budget has room past the policy's evaluation
        _warn_budget("max_rollouts = %d holds only the initial policy's evaluation (%d validation terrain(s)): no "
                     "update runs, and the learned policy is the start; give at least %d for one update",
                     c.max_rollouts, c.validation_terrains, c.validation_terrains + 1)
    elif c.max_rollouts < first:
        _warn_budget("max_rollouts = %d is less than one update: the run does its first update whole, %d rollouts "
                     "(%d of the initial policy, 8 samples, %d of the updated policy)", c.max_rollouts, first,
                     c.validation_terrains, c.validation_terrains)


def check_robot_time_budget(config: LearnConfig, scenario: Scenario) -> None:
    """The first update runs whole whatever the robot-time budget (as with ``max_rollouts``): a budget
    below its robot time (the initial and the updated policy's validation and 8 samples, PI²'s and
    CMA-ES's first batch, at the rollout's duration on every plant) is said before the run."""
    if config.max_robot_time is None:
        return
    c = config.resolved(scenario.model.terrain.stochastic)
    rollouts = 2 * c.validation_terrains + 8
    first = rollouts * (c.rollout_duration or scenario.duration) * max(1, len(c.plants))
    if c.max_robot_time < first:
        _warn_budget("max_robot_time = %g s is less than one update: the run does its first update whole, %d "
                     "rollouts, %g s of robot time, and ends past the budget", c.max_robot_time, rollouts, first)


def auto_algorithm(scenario: Scenario, algorithm: str = "auto", *, elite_handling: str = "auto",
                   reject_falls: bool | None = None, plants=None, validation_terrains: int | None = None
                   ) -> tuple[str, int | None]:
    """``algorithm`` and ``validation_terrains`` with ``"auto"`` made concrete for ``scenario``: PI² on
    deterministic ground, and wherever an option asks for PI²'s machinery (elite handling, rejecting a
    falling policy, a plant set); CMA-ES on one validation terrain (unless given) on stochastic ground."""
    if algorithm != "auto":
        return algorithm, validation_terrains
    pi2_only = elite_handling != "auto" or reject_falls is True or bool(plants)
    if scenario.model.terrain.stochastic and not pi2_only:
        chosen, terrains = AUTO_STOCHASTIC
        return chosen, terrains if validation_terrains is None else validation_terrains
    return "pi2", validation_terrains


def learn(scenario: Scenario | str | Path = "flat-0.5", *, algorithm: str = "auto", groups=SEED_GROUPS,
          init: str = "baseline", seed: int = 1, workers: int | None = None, scheduler: str | None = None,
          max_rollouts: int | None = None, max_time: float | None = None, tol: float = 1e-2,
          rollout_duration: float | None = None, terrain_noise: str = "auto", elite_handling: str = "auto",
          validation_terrains: int | None = None, heldout_terrains: int = 5, overlap: bool = True,
          energy: str = "mechanical", energy_weight: float | None = None, energy_per: str = "desired",
          nominal_speed_ratio: tuple[float, float] | None = (1.0, 1.2), convergence_window: int | None = None,
          reject_falls: bool | None = None, clearance_margin: float | None = None, plants=None, plant_cost="mean",
          max_robot_time: float | None = None, heldout_duration: float | None = None,
          out: str | Path | None = None, progress: bool = True, rollout=evaluate_rollout) -> LearnResult:
    """Learn gait parameters, swing impedance and trunk gains on a scenario; see the module docstring.

    ``workers``: local processes (default: all cores); ``scheduler``: a Dask scheduler address instead.
    ``out``: the run directory (default ``runs/learn-<scenario>-<algorithm>-<seed>``); it must not hold a
    run already (use :func:`resume`). ``rollout(scenario, params, seed, policy_cost) -> dict`` replaces
    the co-simulated rollout (for analytic studies and tests; it must be picklable for a pool).
    Terrain noise (stochastic scenarios): ``terrain_noise``, ``elite_handling``, ``validation_terrains`` and
    ``heldout_terrains`` (see :meth:`LearnConfig.resolved`; ``auto`` keeps flat runs the seed's PI²).
    ``overlap``: evaluate each policy in one parallel batch with the next exploration (:meth:`LearningRun.run`).
    ``energy``: the cost's r_e from Σ|ω τ| (``"mechanical"``, the seed's) or from the hydraulic power drawn
    from the supply (``"hydraulic"``, needs a supply on every joint; a custom ``rollout`` then receives
    ``weights=CostWeights(energy="hydraulic")``); ``energy_weight`` replaces r_e's weight w_e (the
    supply's power is ~13x the mechanical for HyQ's trot: with the seed's w_e it dominates the cost);
    ``energy_per``: r_e per metre at the desired speed (the seed's) or per metre travelled (docs/learning.md).
    ``nominal_speed_ratio``: the gait's nominal speed Ls f / D kept within (low, high) x v* (None: off, the
    seed's literal set-up; see :meth:`LearningRun.speed_consistent`). ``convergence_window``: updates per
    window of the 1e-2 convergence test (None: 5 on deterministic ground, 10 on stochastic).
    ``reject_falls``: a policy that falls on a validation terrain is rejected, the last accepted one stays
    in force; ``clearance_margin``: the step height's floor above the highest stone [m] (None: on stochastic
    ground True and ``DEFAULT_CLEARANCE_MARGIN``, on flat ground off; docs/learning.md).
    ``plants``: robust learning (names, plant files or dicts; docs/transfer.md): every rollout runs on each
    plant, on the same terrain, and scores the mean cost; the learner and the controller keep the nominal
    model. None (default): the model itself, today's learning bit for bit. ``plant_cost``: a candidate's
    score on the plants, ``"mean"`` (default) or ``"worst"`` (its worst cost relative to the baseline's on
    the same plant; docs/transfer.md compares them).
    ``max_robot_time``: a budget of robot time [s] (every rollout's simulated time at real-time factor 1,
    the figure an on-robot learning spends): no update starts that could end past it.
    ``rollout_duration`` shortens the learning's rollouts; the final comparison keeps the scenario's own
    duration unless ``heldout_duration`` gives another (quick checks of the machinery).
    ``algorithm``: ``"auto"`` (default) is the seed's PI² on deterministic ground and CMA-ES with one
    validation terrain on stochastic ground (:func:`auto_algorithm`); the run records what it chose.
    Everything is checked before the first rollout; an interrupt leaves the last checkpoint intact.
    """
    refuse_in_worker_bootstrap("hyq_cosim.learn")
    scen, config = _checked_learning(
        scenario, algorithm=algorithm, groups=groups, init=init, seed=seed, max_rollouts=max_rollouts,
        max_time=max_time, tol=tol, rollout_duration=rollout_duration, terrain_noise=terrain_noise,
        elite_handling=elite_handling, validation_terrains=validation_terrains, heldout_terrains=heldout_terrains,
        overlap=overlap, energy=energy, energy_weight=energy_weight, energy_per=energy_per,
        nominal_speed_ratio=nominal_speed_ratio, convergence_window=convergence_window, reject_falls=reject_falls,
        clearance_margin=clearance_margin, plants=plants, plant_cost=plant_cost, max_robot_time=max_robot_time,
        heldout_duration=heldout_duration)
    algorithm = config.algorithm
    check_workers(workers)
    out = Path(out) if out is not None else default_run_dir(scen.name, algorithm, seed)
    if (out / CHECKPOINT).exists():
        with RunLock(out):      # a learning writing there now is named, not offered for resuming
            pass
        raise RunDirError(f"out = {out} already holds a learning run; resume it (python -m hyq_cosim.learn "
                          f"--resume {out}) or choose another directory")
    probe_scheduler(scheduler)         # nobody at the address: said before the run directory is made
    claim_run_dir(out, "learn")
    lock = RunLock(out).__enter__()         # held from here to the end of the run
    try:
        if (out / CHECKPOINT).exists():     # another learn got here first
            raise RunDirError(f"out = {out} already holds a learning run; resume it or choose another directory")
        _set_aside_unfinished_start(out)
        run = LearningRun(scen, config, out)
        write_json(out / "config.json", {"config": asdict(config), "scenario": scenario_dict(scen),
                                         "workers": workers, "scheduler": scheduler,
                                         "environment": environment()})
        log.info("learning %s with %s over %s (%d variables); run directory %s", scen.name, algorithm,
                 ", ".join(config.groups), int(run.free.sum()), out)
    except BaseException:
        lock.__exit__(None, None, None)
        raise
    return _run_to_end(run, workers, scheduler, progress, rollout, lock=lock)


def _checked_learning(scenario, *, algorithm, groups, init, seed, max_rollouts, max_time, tol, rollout_duration,
                      terrain_noise, elite_handling, validation_terrains, heldout_terrains, overlap, energy,
                      energy_weight, energy_per, nominal_speed_ratio, convergence_window, reject_falls,
                      clearance_margin, plants, plant_cost, max_robot_time, heldout_duration):
    """learn()'s checks of a new learning, and the scenario and config it would record: no file, no rollout."""
    if algorithm != "auto" and algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm = {algorithm!r}: use auto or one of {', '.join(ALGORITHMS)}")
    scen = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    algorithm, validation_terrains = auto_algorithm(scen, algorithm, elite_handling=elite_handling,
                                                    reject_falls=reject_falls, plants=plants,
                                                    validation_terrains=validation_terrains)
    config = LearnConfig(algorithm, groups, init, seed, max_rollouts, max_time, tol, rollout_duration,
                         terrain_noise, elite_handling, validation_terrains, heldout_terrains, overlap=overlap,
                         energy=energy, energy_weight=energy_weight, energy_per=energy_per,
                         nominal_speed_ratio=nominal_speed_ratio, convergence_window=convergence_window,
                         reject_falls=reject_falls, clearance_margin=clearance_margin,
                         plants=_plant_definitions(plants), plant_cost=plant_cost,
                         max_robot_time=max_robot_time, heldout_duration=heldout_duration)
    check_budget(config, scen.model.terrain.stochastic)
    check_robot_time_budget(config, scen)
    if rollout_duration is not None:
        if scen.discard_time >= rollout_duration:
            raise ValueError(f"rollout_duration = {rollout_duration} s must exceed the scenario's discarded "
                             f"acceleration phase ({scen.discard_time} s)")
    if heldout_duration is not None and scen.discard_time >= heldout_duration:
        raise ValueError(f"heldout_duration = {heldout_duration} s must exceed the scenario's discarded "
                         f"acceleration phase ({scen.discard_time} s)")
    from hyq_cosim.cosim.controller import hyq_rcf
    hyq_rcf().check_params(scen.baseline)
    check_energy_source(scen, energy)
    LearningRun(scen, config, Path("."))          # the admissible region's own checks (nothing is written)
    return scen, config


# learn()'s options of a learning (the rest say where and how it runs)
_RUN_ARGUMENTS = ("scenario", "workers", "scheduler", "out", "progress", "rollout")


def prepare_learning(scenario: Scenario | str | Path = "flat-0.5", **options) -> tuple[Scenario, LearnConfig]:
    """What :func:`learn` would learn with these options, every check made, nothing run or written: the
    scenario and the config its run directory would record (``config.json``'s ``config``). For callers that
    plan several learnings (a policy library, repeats) and must refuse bad input before the first one.
    An option :func:`learn` does not take is a ``ValueError`` naming the ones it does."""
    params = inspect.signature(learn).parameters
    known = [name for name in params if name not in _RUN_ARGUMENTS]
    unknown = [name for name in options if name not in known]
    if unknown:
        raise ValueError(f"learning option(s) {', '.join(unknown)} unknown; learn() takes {', '.join(known)}")
    return _checked_learning(scenario, **{name: options.get(name, params[name].default) for name in known})


def _plant_definitions(plants) -> tuple[dict, ...]:
    """The plants of a robust learning as data (checked now, before any rollout), kept in the checkpoint
    so that a resumed run meets the same plants even if a shipped file changes."""
    if plants is None:
        return ()
    from hyq_cosim.tuning.plant_rollouts import load_plants, plant_definition
    return tuple(plant_definition(p) for p in load_plants(plants))


def _set_aside_unfinished_start(out: Path) -> None:
    """A start interrupted before its first checkpoint left rollouts but nothing to resume from: keep
    them aside (never deleted) and begin afresh."""
    log_path = out / "rollouts.jsonl"
    if log_path.exists():
        aside = next_free_dir(out / "rollouts-unfinished-start.jsonl")
        log_path.rename(aside)
        log.warning("%s: a start without a checkpoint; its rollouts are kept as %s and the run begins afresh",
                    out, aside.name)


def resume(run_dir: str | Path, *, workers: int | None = None, scheduler: str | None = None,
           progress: bool = True, rollout=evaluate_rollout) -> LearnResult:
    """Continue the learning run in ``run_dir`` from its checkpoint, to the result it would have had."""
    refuse_in_worker_bootstrap("hyq_cosim.resume")
    kind = run_kind(run_dir)
    if kind not in (None, "learn"):
        raise RunDirError(f"resume {run_dir}: a {kind} run directory, not a learning run")
    check_workers(workers)
    if not (Path(run_dir) / CHECKPOINT).is_file():
        raise CheckpointError(f"resume {run_dir}: no {CHECKPOINT} there (was the run started with out={run_dir}?)")
    lock = RunLock(run_dir).__enter__()      # no second writer from here to the end of the run
    try:
        run = LearningRun.load(Path(run_dir))
    except BaseException:
        lock.__exit__(None, None, None)
        raise
    log.info("resuming %s: update %d, %d rollouts", run_dir, len(run.history) - 1, run.rollouts)
    if (Path(run_dir) / "summary.json").exists():       # finished: its result as it stands, nothing rerun
        updates = len(run.history) - 1
        log.warning("resume %s: the run had finished (%d rollouts, %d update%s); nothing is learned again, its "
                    "result follows. A larger budget is a new run: --out NEW --max-rollouts N", run_dir,
                    run.rollouts, updates, "" if updates == 1 else "s")
        try:
            summary = json.loads((Path(run_dir) / "summary.json").read_text())
        finally:
            lock.__exit__(None, None, None)
        return LearnResult(run.out, summary, run.history, Params(run.full(run.opt.mean)))
    return _run_to_end(run, workers, scheduler, progress, rollout, lock=lock)


# terrain seeds of evaluate_on_terrains: above every seed a run with learning seed <= 6 uses
# (seed * 1000003 + at most 950000 + a few); a run with another seed is checked
EXTRA_TERRAIN_SEEDS = 7_000_000


def evaluate_on_terrains(run_dir: str | Path, *, terrains: int = 20, first_seed: int = EXTRA_TERRAIN_SEEDS,
                         workers: int | None = None, scheduler: str | None = None, rollout=evaluate_rollout) -> dict:
    """A finished run's learned policy and its baseline, once more, on ``terrains`` further terrains
    (seeds ``first_seed`` ...): the comparison of ``summary.json`` (means, std, the paired improvement and
    its standard error) plus the per-terrain figures, written to ``evaluation-<first_seed>-<terrains>.json``
    in the run directory. Tightens the 5 held-out terrains' estimate on a stochastic scenario."""
    refuse_in_worker_bootstrap("hyq_cosim.evaluate_on_terrains")
    run_dir = Path(run_dir)
    if not (run_dir / "summary.json").exists():
        raise ValueError(f"evaluate {run_dir}: no summary.json there; evaluate a finished learning run "
                         "(resume an interrupted one first)")
    for name, n in (("terrains", terrains), ("first_seed", first_seed)):
        if isinstance(n, bool) or not isinstance(n, int) or n < (1 if name == "terrains" else 0):
            raise ValueError(f"{name} = {n!r}: need an integer of at least {1 if name == 'terrains' else 0}")
    check_workers(workers)
    run = LearningRun.load(run_dir)
    used = (run.seed_of(0), run.seed_of(HELDOUT_SEEDS + run.config.heldout_terrains))   # every seed the run drew
    if first_seed < used[1] and first_seed + terrains > used[0]:
        raise ValueError(f"terrain seeds {first_seed}..{first_seed + terrains - 1} overlap the run's own "
                         f"({used[0]}..{used[1] - 1}); choose first_seed >= {used[1]}")
    if not run.stochastic:
        raise ValueError(f"evaluate {run_dir}: {run.scenario.name} is deterministic ground; summary.json's "
                         "comparison is already exact (one terrain)")
    # the held-out comparison's scenario, so that these terrains tighten summary.json's estimate
    scen, learned = run.heldout_scenario(), run.full(run.opt.mean)
    seeds = list(range(first_seed, first_seed + terrains))
    with RolloutRunner(_scored_rollout(run.config, rollout), local_workers(workers), scheduler) as runner:
        results = runner.run([(scen, p, seed, math.inf) for p in (scen.baseline, learned) for seed in seeds])
    base, lrn = results[:terrains], results[terrains:]
    out = {"run": str(run_dir), "scenario": scen.name, "terrain_seeds": seeds, **_comparison(base, lrn),
           "per_terrain": [{"seed": sd, "baseline_cot": b["cot_mech"], "learned_cot": lv["cot_mech"],
                            "baseline_status": b["status"], "learned_status": lv["status"],
                            "learned_speed_mps": lv["mean_speed_mps"]} for sd, b, lv in zip(seeds, base, lrn)]}
    write_json(run_dir / f"evaluation-{first_seed}-{terrains}.json", out, default=float)
    return out

"""What the seed study computes: the studies' jobs (learnings, then evaluations of the learned policies),
their budgets (``FULL``, ``QUICK``), their names, and the :class:`StudyResult` a study returns.

Shared by :mod:`hyq_cosim.studies.seed` (running a study) and :mod:`hyq_cosim.studies.seed_report`
(reporting it), so that neither imports the other's user.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from controllers.rcf import SEED_GROUPS

from hyq_cosim.studies import paper
from hyq_cosim.studies.jobs import Job

STUDIES = ("tables", "ablation", "full-cycle", "repeats", "gsn", "table3", "transfer")
NAMES = STUDIES + ("all",)
STUDY_FILE = "study.json"
STUDY_FORMAT, STUDY_VERSION = "hyq-cosim seed study", 1
ALGORITHMS = ("pi2", "pi2-cma", "cma-es")
# the learning-variable group the full-cycle variant adds (the stance impedance as a profile of its own)
FULL_CYCLE_GROUP = "stance_impedance"
ALL_GROUPS = SEED_GROUPS    # the ablation's players and every other learning's groups


@dataclass(frozen=True)
class Budget:
    """How much each study runs: the seed's study (``FULL``) or a check of the machinery (``QUICK``)."""
    quick: bool = False
    # per learning; None: learn's default (120 on flat ground, 500 on cobblestones, where an update costs 11)
    max_rollouts: int | None = None
    minor_max_rollouts: int | None = None  # every learning but the flat-0.5 all-groups one (None: max_rollouts)
    rollout_duration: float | None = None  # None: the scenario's (7 s flat, 15 s cobblestones)
    validation_terrains: int | None = None
    heldout_terrains: int = 5
    scenarios: tuple[str, ...] = paper.SCENARIOS
    ablation_subsets: tuple[tuple[str, ...], ...] = (
        ("gait",), ("impedance",), ("trunk",), ("gait", "impedance"), ("gait", "trunk"), ("impedance", "trunk"),
        ALL_GROUPS)
    repeats: int = 10
    repeat_algorithms: tuple[str, ...] = ALGORITHMS
    repeat_max_rollouts: int = 120
    # the stochastic scenarios' outcome as a distribution (issue 27): this many learning seeds each, with
    # learn's default budget, every final policy and the baseline on the same further terrains
    stochastic_repeats: int = 10
    stochastic_repeat_terrains: int = 20
    # the full-cycle study (28 variables against 18): windows of 10 updates for both learnings, since the
    # 28-variable curve falls more slowly per update and windows of 5 stopped it at 14 % where it goes on
    # to 41 % (docs/study.md), and a budget with room for the seed's "up to double" the time and more
    full_cycle_max_rollouts: int | None = 360
    full_cycle_window: int | None = 10
    gsn_scenarios: tuple[str, ...] = paper.SCENARIOS
    gsn_terrains: int = 5                 # terrain seeds per stochastic scenario
    gsn_cycles_after: int = 8
    transfer_scenarios: tuple[str, ...] = paper.SCENARIOS
    transfer_terrains: int = 3
    eval_duration: float | None = None    # None: the scenario's
    fig9_duration: float | None = None    # the Fig. 9 runs (None: the scenario's; they need whole cycles)
    uneven_amplitude: float = 0.005       # the lab floor's unevenness [m] (±)

    def learn_kwargs(self) -> dict:
        kw = {"max_rollouts": self.max_rollouts, "heldout_terrains": self.heldout_terrains}
        if self.rollout_duration is not None:     # quick: the final comparison as short as the rollouts
            kw["rollout_duration"] = kw["heldout_duration"] = self.rollout_duration
        if self.validation_terrains is not None:
            kw["validation_terrains"] = self.validation_terrains
        return kw


FULL = Budget()
# every study once with the smallest budgets that still exercise it: rollouts of 2.5 s (0.5 s scored after
# the 2 s acceleration phase); one PI² update (8 rollouts) for the flat-0.5 learning every study shares, the
# initial policy only (no update) for the others; two of the three algorithms (PI²-CMA runs PI²'s code
# path); one terrain per stochastic scenario. Checks the machinery, says nothing about the seed.
QUICK = Budget(quick=True, max_rollouts=3, minor_max_rollouts=1, rollout_duration=2.5, validation_terrains=1,
               heldout_terrains=1, scenarios=("flat-0.5", "cobblestones-0.5"),
               ablation_subsets=(("impedance",), ("gait", "trunk"), ALL_GROUPS),
               repeats=2, repeat_algorithms=("pi2", "cma-es"), repeat_max_rollouts=1, full_cycle_max_rollouts=1,
               stochastic_repeats=2, stochastic_repeat_terrains=1,
               full_cycle_window=None,
               gsn_scenarios=("flat-0.5", "cobblestones-0.5"), gsn_terrains=1, gsn_cycles_after=2,
               transfer_scenarios=("flat-0.5", "cobblestones-0.5"), transfer_terrains=1, eval_duration=2.5,
               fig9_duration=4.0)


@dataclass(frozen=True)
class Evaluation:
    """A stage-2 job: ``function`` (a study module's) run on the parameters of ``policy`` (None: the
    scenario's baseline, else the key of the learning whose result it uses)."""
    key: str
    function: str
    kwargs: dict
    policy: str | None = None


@dataclass
class Plan:
    learnings: list[Job] = field(default_factory=list)
    evaluations: list[Evaluation] = field(default_factory=list)

    def __iadd__(self, other: "Plan") -> "Plan":
        for job in other.learnings:
            _add_unique(self.learnings, job)
        for ev in other.evaluations:
            _add_unique(self.evaluations, ev)
        return self


def _add_unique(items: list, item) -> None:
    for x in items:
        if x.key == item.key:
            if x != item:
                raise ValueError(f"two different jobs are both named {item.key!r}")
            return
    items.append(item)


# ---- the jobs ---------------------------------------------------------------------------------------
def learn_key(scenario: str, algorithm: str = "pi2", groups=ALL_GROUPS, init: str = "baseline", seed: int = 1,
              window: int | None = None) -> str:
    """``window``: a convergence window other than learn's default (its own job)."""
    return f"learn_{scenario}_{algorithm}_{'+'.join(groups)}_{init}_s{seed}" + (f"_w{window}" if window else "")


def learn_job(budget: Budget, scenario: str, algorithm: str = "pi2", groups=ALL_GROUPS, init: str = "baseline",
              seed: int = 1, max_rollouts: int | None = None, window: int | None = None) -> Job:
    kw = {"scenario": scenario, "algorithm": algorithm, "groups": list(groups), "init": init, "seed": seed,
          **budget.learn_kwargs(), **({"convergence_window": window} if window else {})}
    main = (scenario, algorithm, tuple(groups), init, seed, window) == ("flat-0.5", "pi2", ALL_GROUPS, "baseline", 1, None)
    if budget.minor_max_rollouts is not None and not main:
        kw["max_rollouts"] = budget.minor_max_rollouts
    if max_rollouts is not None:
        kw["max_rollouts"] = max_rollouts
    return Job(learn_key(scenario, algorithm, groups, init, seed, window), "learn", kw)


def _terrain_seeds(scenario: str, n: int) -> list[int | None]:
    """Evaluation terrains: the scenario's own on flat ground; ``n`` seeds no learning uses otherwise."""
    if scenario.startswith("flat"):
        return [None]
    return [990_000 + k for k in range(n)]


def _evaluation(budget: Budget, key: str, scenario: str, policy: str | None, seed=None, **extra) -> Evaluation:
    kw = {"scenario": scenario, "seed": seed, "duration": budget.eval_duration, **extra}
    return Evaluation(key, "hyq_cosim.studies.evaluation:evaluate_policy", kw, policy)


def _policy_label(policy: str | None) -> str:
    return "baseline" if policy is None else policy.split("_")[1]


def plan_tables(b: Budget) -> Plan:
    return Plan([learn_job(b, s) for s in b.scenarios])


def plan_ablation(b: Budget) -> Plan:
    return Plan([learn_job(b, "flat-0.5", groups=g) for g in b.ablation_subsets])


def full_cycle_keys(b: Budget) -> tuple[str, str]:
    """The swing-only and the full-cycle learnings the full-cycle study compares."""
    return (learn_key("flat-0.5", window=b.full_cycle_window),
            learn_key("flat-0.5", groups=ALL_GROUPS + (FULL_CYCLE_GROUP,), window=b.full_cycle_window))


def plan_full_cycle(b: Budget) -> Plan:
    # both with the same budget and convergence test, so that their learning times compare
    kw = {"max_rollouts": b.full_cycle_max_rollouts, "window": b.full_cycle_window}
    return Plan([learn_job(b, "flat-0.5", **(kw if b.full_cycle_window else {})),
                 learn_job(b, "flat-0.5", groups=ALL_GROUPS + (FULL_CYCLE_GROUP,), **kw)])


def stochastic_scenarios(b: Budget) -> list[str]:
    return [s for s in b.scenarios if not s.startswith("flat")]


def repeat_terrain_seeds(b: Budget) -> list[int]:
    """The common further terrains of the stochastic repeats: those of ``learn --repeat`` (its
    ``evaluate_on_terrains``), which no learning draws."""
    from hyq_cosim.tuning.run import EXTRA_TERRAIN_SEEDS
    return [EXTRA_TERRAIN_SEEDS + k for k in range(b.stochastic_repeat_terrains)]


def repeat_evaluation_key(scenario: str, seed: int | None, terrain_seed: int) -> str:
    """``seed`` None: the scenario's baseline; else the final policy of learning seed ``seed``."""
    return f"repeat_{'baseline' if seed is None else f's{seed}'}_on_{scenario}_t{terrain_seed}"


def plan_repeats(b: Budget) -> Plan:
    plan = Plan()
    for s in stochastic_scenarios(b):
        for seed in range(1, b.stochastic_repeats + 1):      # seed 1: the tables' run
            plan.learnings.append(learn_job(b, s, seed=seed))
        for seed in (None, *range(1, b.stochastic_repeats + 1)):
            for t in repeat_terrain_seeds(b):
                plan.evaluations.append(_evaluation(b, repeat_evaluation_key(s, seed, t), s,
                                                    None if seed is None else learn_key(s, seed=seed), seed=t))
    jobs = plan.learnings
    for algorithm in b.repeat_algorithms:
        for init in ("baseline", "random"):
            for seed in range(1, b.repeats + 1):
                shared = algorithm == "pi2" and init == "baseline" and seed == 1   # the tables' flat-0.5 run
                jobs.append(learn_job(b, "flat-0.5", algorithm, init=init, seed=seed,
                                      max_rollouts=None if shared else b.repeat_max_rollouts))
    return plan


def gsn_evaluation(b: Budget, scenario: str, policy: str | None, seed) -> Evaluation:
    key = f"gsn_{scenario}_{_policy_label(policy)}_t{seed if seed is not None else 'own'}"
    kw = {"scenario": scenario, "seed": seed, "cycles_after": b.gsn_cycles_after}
    return Evaluation(key, "hyq_cosim.studies.gsn:gsn_response", kw, policy)


def plan_gsn(b: Budget) -> Plan:
    plan = Plan([learn_job(b, s) for s in b.gsn_scenarios])
    for s in b.gsn_scenarios:
        for policy in (None, learn_key(s)):
            for seed in _terrain_seeds(s, b.gsn_terrains):
                plan.evaluations.append(gsn_evaluation(b, s, policy, seed))
    return plan


def plan_table3(b: Budget) -> Plan:
    plan = Plan([learn_job(b, "flat-0.2")])
    for policy in (None, learn_key("flat-0.2")):
        plan.evaluations.append(_evaluation(replace(b, eval_duration=b.fig9_duration), f"fig9_flat-0.2_{_policy_label(policy)}",
                                            "flat-0.2", policy, profiles=True))
    return plan


def plan_transfer(b: Budget) -> Plan:
    plan = Plan([learn_job(b, s) for s in b.transfer_scenarios])
    for source in (None, *[learn_key(s) for s in b.transfer_scenarios]):     # None: each target's baseline
        for target in b.transfer_scenarios:
            for seed in _terrain_seeds(target, b.transfer_terrains):
                tag = f"t{seed}" if seed is not None else "own"
                plan.evaluations.append(_evaluation(b, f"transfer_{_policy_label(source)}_on_{target}_{tag}",
                                                    target, source, seed=seed, clearance=True))
    # the step-height finding: the flat policies (and each flat scenario's baseline) on an uneven floor
    from hyq_cosim.studies.evaluation import uneven_floor
    floor = uneven_floor(b.uneven_amplitude)
    for s in [s for s in b.transfer_scenarios if s.startswith("flat")]:
        for policy in (None, learn_key(s)):
            for seed in range(1, b.transfer_terrains + 1):
                plan.evaluations.append(_evaluation(b, f"floor_{_policy_label(policy)}_on_{s}_t{seed}", s, policy,
                                                    seed=seed, terrain=floor, clearance=True))
    return plan


PLANS = {"tables": plan_tables, "ablation": plan_ablation, "full-cycle": plan_full_cycle, "repeats": plan_repeats,
         "gsn": plan_gsn, "table3": plan_table3, "transfer": plan_transfer}


def study_plan(name: str, budget: Budget) -> Plan:
    check_name(name)
    plan = Plan()
    for n in (STUDIES if name == "all" else (name,)):
        plan += PLANS[n](budget)
    return plan


def check_name(name: str) -> None:
    if name not in NAMES:
        raise ValueError(f"study {name!r}: use one of {', '.join(NAMES)}")


def materialise(evaluations: list[Evaluation], learned: dict[str, dict],
                plant: dict | None = None) -> tuple[list[Job], dict[str, str]]:
    """Stage-2 jobs with the learned parameters filled in; the evaluations whose learning failed are
    left out, with the reason. ``plant`` (a Plant's record): every evaluation runs on that robot."""
    jobs, skipped = [], {}
    for ev in evaluations:
        kwargs = dict(ev.kwargs)
        if plant is not None:
            kwargs["plant"] = plant
        if ev.policy is not None:
            rec = learned.get(ev.policy, {})
            if "learned_params" not in rec:
                skipped[ev.key] = f"learning {ev.policy} has no result ({rec.get('cause', 'not run')})"
                continue
            kwargs["params"] = rec["learned_params"]
        jobs.append(Job(ev.key, "call", {"function": ev.function, "kwargs": kwargs}))
    return jobs, skipped


@dataclass
class StudyResult:
    """What :func:`run_study` returns: the study's deterministic results (``results.json``), its report."""
    name: str
    out: Path
    results: dict
    report: Path
    figures: list[Path]
    timing: dict = field(repr=False, default_factory=dict)

"""Sample efficiency: ways to learn compared at a budget of robot time (issue 24's second deliverable).

    python -m hyq_cosim.study efficiency --workers 2 --out runs/efficiency

Robot time is every rollout's trot time at real-time factor 1 (exploration, re-evaluations, the policy's
validation): the figure an on-robot learning spends, and here the learning's budget
(``learn(..., max_robot_time=...)``: no update starts that could end past it). Every method starts from
the hand-tuned baseline and learns with K learning seeds (:func:`hyq_cosim.tuning.repeat.learn_repeats`:
finished runs are reused, an interrupted one resumed, so the same command continues a study); each
final policy is compared with the baseline on its seed's held-out terrains at the scenario's own
rollout duration, whatever duration the method learned with. Writes ``efficiency.json``, ``efficiency.md``
(one table per scenario: held-out gain median and quartiles, falls, robot and wall time) and
``efficiency.png`` (the learning curve over robot time of every method, one panel per scenario).

The methods (:data:`METHODS`; docs/learning.md § Sample efficiency has the measurements):

- ``pi2``: the seed's PI² (learn's default on flat ground; CMA-ES became the default on stochastic
  ground from this study's result), with the scenario's rollouts (15 s on cobblestones) and, on stochastic
  ground, 6 elites re-evaluated and 3 validation terrains per update;
- ``pi2-short``: the same with 7 s rollouts (5 s scored) and one validation terrain;
- ``pi2-fresh``: PI² without elites (``elite_handling="none"``: 8 new samples every update on one common
  terrain, nothing re-evaluated) and one validation terrain; ``pi2-fresh-short`` with 7 s rollouts;
- ``cma-es``: CMA-ES (pycma; a fresh population of 8 every generation, nothing re-evaluated) with one
  validation terrain;
- ``cma-es-short``: CMA-ES with 7 s rollouts and one validation terrain.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hyq_cosim.rundir import claim_run_dir, write_json
from hyq_cosim.tuning.cluster import probe_scheduler
from hyq_cosim.tuning.provenance import environment
from hyq_cosim.tuning.repeat import distribution, learn_repeats
from hyq_cosim.tuning.run import CHECKPOINT, LearnConfig

RESULT = "efficiency.json"
SHORT_ROLLOUT = 7.0     # [s]: the 2 s acceleration phase and 5 s scored (8.5 gait cycles at 1.7 Hz)


@dataclass(frozen=True)
class Method:
    name: str
    algorithm: str = "pi2"
    rollout_duration: float | None = None      # None: the scenario's
    validation_terrains: int | None = None     # None: learn's default (1 flat, 3 stochastic)
    elite_handling: str = "auto"
    note: str = ""

    def learn_kwargs(self) -> dict:
        kw = {"algorithm": self.algorithm, "elite_handling": self.elite_handling}
        if self.rollout_duration is not None:
            kw["rollout_duration"] = self.rollout_duration
        if self.validation_terrains is not None:
            kw["validation_terrains"] = self.validation_terrains
        return kw


METHODS = {m.name: m for m in (
    Method("pi2", note="the seed's PI² (learn's default on flat ground)"),
    Method("pi2-short", rollout_duration=SHORT_ROLLOUT, validation_terrains=1, note="7 s rollouts, 1 validation terrain"),
    Method("pi2-fresh", elite_handling="none", validation_terrains=1,
           note="8 new samples every update, nothing reused, 1 validation terrain"),
    Method("pi2-fresh-short", elite_handling="none", rollout_duration=SHORT_ROLLOUT, validation_terrains=1,
           note="8 new samples every update, 7 s rollouts, 1 validation terrain"),
    Method("cma-es", algorithm="cma-es", validation_terrains=1, note="pycma, popsize 8, 1 validation terrain"),
    Method("cma-es-short", algorithm="cma-es", rollout_duration=SHORT_ROLLOUT, validation_terrains=1,
           note="pycma, 7 s rollouts, 1 validation terrain"),
)}


@dataclass(frozen=True)
class EfficiencyPlan:
    """Which scenarios, methods, seeds and budgets [s of robot time] a study runs."""
    scenarios: dict = field(default_factory=lambda: {
        # the targets: flat-0.5 >= 12 % within 4 min, cobblestones-0.5 >= 14 % within 15 min
        "flat-0.5": {"budget": 240.0, "target": 0.12, "methods": ("pi2", "pi2-fresh", "cma-es")},
        "cobblestones-0.5": {"budget": 900.0, "target": 0.14, "methods": tuple(METHODS)}})
    seeds: int = 4
    heldout_terrains: int = 5
    max_rollouts: int = 10_000          # the robot-time budget ends every learning, not the rollout count
    heldout_duration: float | None = None
    rollout_duration: float | None = None    # quick: every method's rollouts this short


FULL = EfficiencyPlan()
# the machinery only: two methods, one seed, one update's worth of robot time on 2.5 s rollouts
QUICK = EfficiencyPlan(scenarios={"cobblestones-0.5": {"budget": 40.0, "target": 0.14, "methods": ("pi2", "cma-es")}},
                       seeds=1, heldout_terrains=1, heldout_duration=2.5, rollout_duration=2.5)


def run_efficiency(out: str | Path = "runs/efficiency", *, plan: EfficiencyPlan = FULL, workers: int | None = None,
                   scheduler: str | None = None, progress: bool = True, command: str | None = None) -> dict:
    """Every method of ``plan`` on every scenario, ``plan.seeds`` learning seeds each, within the budget;
    returns (and writes) the comparison. Rerun on the same ``out`` to continue an interrupted study."""
    out = Path(out)
    for name, spec in plan.scenarios.items():
        unknown = [m for m in spec["methods"] if m not in METHODS]
        if unknown:
            raise ValueError(f"scenario {name}: unknown method(s) {', '.join(unknown)}; use {', '.join(METHODS)}")
    learnings = {(scenario, name): _learn_kwargs(plan, spec, name)
                 for scenario, spec in plan.scenarios.items() for name in spec["methods"]}
    for (scenario, name), kw in learnings.items():     # before any learning: every one checked
        _check_reusable(out / scenario / name, plan.seeds, LearnConfig(**kw))
    probe_scheduler(scheduler)
    claim_run_dir(out, "efficiency")       # not into another command's directory (a learning's, say)
    t0 = time.perf_counter()
    result = {"plan": {"seeds": plan.seeds, "heldout_terrains": plan.heldout_terrains,
                       "scenarios": {k: {**v, "methods": list(v["methods"])} for k, v in plan.scenarios.items()}},
              "methods": {m.name: {**m.__dict__} for m in METHODS.values()}, "scenarios": {}}
    for scenario, spec in plan.scenarios.items():
        rows = {}
        for name in spec["methods"]:
            rep = learn_repeats(scenario, repeats=plan.seeds, first_seed=1, out=out / scenario / name,
                                evaluation_terrains=0, workers=workers, scheduler=scheduler, progress=progress,
                                **learnings[(scenario, name)])
            rows[name] = _method_row(rep)
        result["scenarios"][scenario] = {"budget_s": spec["budget"], "target_gain": spec["target"], "methods": rows,
                                         "best": _best(rows)}
    result["wall_s_this_call"] = time.perf_counter() - t0
    result["environment"] = environment()
    result["command"] = command or f"hyq_cosim.studies.efficiency.run_efficiency({str(out)!r})"
    write_json(out / RESULT, result, default=float)
    write_report(result, out)
    return result


def _learn_kwargs(plan: EfficiencyPlan, spec: dict, method: str) -> dict:
    kw = {**METHODS[method].learn_kwargs(), "max_rollouts": plan.max_rollouts, "max_robot_time": spec["budget"],
          "heldout_terrains": plan.heldout_terrains}
    if plan.rollout_duration is not None:
        kw["rollout_duration"] = plan.rollout_duration
    if plan.heldout_duration is not None:
        kw["heldout_duration"] = plan.heldout_duration
    return kw


# what makes a learning of this study comparable: a run directory that differs in one is not reused
COMPARED = ("algorithm", "elite_handling", "rollout_duration", "heldout_duration", "validation_terrains",
            "max_robot_time", "max_rollouts", "heldout_terrains")


def _check_reusable(where: Path, seeds: int, wanted: LearnConfig) -> None:
    """A learning already in ``where`` (from an earlier call, reused or resumed) must be the one this plan
    asks for: one learned with another budget or rollout duration (``--quick`` into the same ``--out``, a
    changed plan) would enter the comparison silently."""
    for seed in range(1, seeds + 1):
        path = where / f"seed-{seed}" / "config.json"
        if not path.exists():
            continue
        theirs = json.loads(path.read_text())["config"]
        differ = [f"{k} {theirs.get(k)!r} (this study: {getattr(wanted, k)!r})" for k in COMPARED
                  if theirs.get(k) != getattr(wanted, k)]
        if differ:
            raise ValueError(f"{path.parent} is a learning with {', '.join(differ)}: not this study's; give "
                             "another --out (or remove that directory to learn it again)")


def _method_row(rep: dict) -> dict:
    runs = rep["runs"]
    curves = []
    for r in runs:
        history = json.loads((Path(r["run_dir"]) / CHECKPOINT).read_text())["history"]
        cot0 = in_force = history[0]["cot_mech"]
        curve = []
        for e in history:       # the policy in force: a rejected update (it fell) keeps the last accepted one's
            if not e.get("rejected"):
                in_force = e["cot_mech"]
            curve.append((e["exploration_time_s"], 1.0 - in_force / cot0))
        curves.append(curve)
    summaries = [json.loads((Path(r["run_dir"]) / "summary.json").read_text()) for r in runs]
    return {"heldout_gain": rep["heldout_gain"],
            # one terrain (flat ground): no spread over terrains to estimate
            "heldout_gain_stderr": [s.get("cot_improvement_stderr") for s in summaries],
            "falls": [r["heldout_falls"] for r in runs], "robot_time_s": rep["robot_time_s"],
            "wall_s": distribution(r["wall_s"] for r in runs), "rollouts": rep["rollouts"],
            "step_height": [r["step_height"] for r in runs], "curves": curves}


def _in_force(curve: list, grid: np.ndarray) -> np.ndarray:
    """A learning curve [(robot time, gain), ...] as the value in force at each grid time."""
    t = np.array([c[0] for c in curve])
    g = np.array([c[1] for c in curve])
    idx = np.searchsorted(t, grid, side="right") - 1
    out = g[np.clip(idx, 0, len(g) - 1)].astype(float)
    out[idx < 0] = 0.0                     # before the initial policy's evaluation: the baseline itself
    out[grid > t[-1]] = g[-1]              # the last policy stays in force to the end of the budget
    return out


def _best(rows: dict) -> str:
    """The method with the highest median held-out gain among those whose final policies never fell."""
    standing = {k: v for k, v in rows.items() if not any(v["falls"]) and v["heldout_gain"].get("n")}
    if not standing:
        return ""
    return max(standing, key=lambda k: standing[k]["heldout_gain"]["median"])


def _pct(x) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{100 * x:+.1f} %"


def write_report(result: dict, out: Path) -> list[Path]:
    from hyq_cosim.figures.canvas import save_figure, subplots
    lines = ["# Sample efficiency: learning at a budget of robot time", "",
             "Every method learns from the hand-tuned baseline with learning seeds 1 … "
             f"{result['plan']['seeds']}, within the scenario's robot-time budget (every rollout's trot time at "
             "real-time factor 1; no update starts that could end past it). Gain: the final policy's CoT "
             f"reduction against the baseline on the seed's {result['plan']['heldout_terrains']} held-out "
             "terrains, at the scenario's own rollout duration (± its standard error over the terrains).", ""]
    for scenario, s in result["scenarios"].items():
        lines += [f"## {scenario}: budget {s['budget_s'] / 60:.0f} min of robot time, target gain "
                  f"{100 * s['target_gain']:.0f} %", "",
                  "| method | | held-out gain: median | q1 … q3 | worst | per seed | final policies that fell "
                  "| robot time [min] | wall per learning [s] | step height [cm] |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for name, r in s["methods"].items():
            g = r["heldout_gain"]
            per_seed = ", ".join(f"{100 * v:+.1f}" + ("" if e is None else f"±{100 * e:.1f}")
                                 for v, e in zip(g["values"], r["heldout_gain_stderr"]))
            lines.append(f"| `{name}` | {result['methods'][name]['note']} | {_pct(g['median'])} | {_pct(g['q1'])} … "
                         f"{_pct(g['q3'])} | {_pct(g['worst'])} | {per_seed} | {sum(1 for f in r['falls'] if f)} of "
                         f"{len(r['falls'])} | {r['robot_time_s']['median'] / 60:.1f} | {r['wall_s']['median']:.0f} | "
                         f"{', '.join(f'{100 * h:.1f}' for h in r['step_height'])} |")
        best = s["best"]
        if best:
            med = s["methods"][best]["heldout_gain"]["median"]
            lines += ["", f"Best: `{best}` (median {_pct(med)}; the target "
                      f"{'is met' if med >= s['target_gain'] else 'is not met'})."]
        lines.append("")
    learning_wall = sum(sum(r["wall_s"]["values"]) for s in result["scenarios"].values() for r in s["methods"].values())
    lines += [f"Made by `{result['command']}`; this call took {result['wall_s_this_call']:.0f} s of wall time, the "
              f"learnings {learning_wall:.0f} s in all (a learning finished by an earlier call is reused; its own "
              "wall time is in its summary.json).", ""]
    md = out / "efficiency.md"
    md.write_text("\n".join(lines))

    scenarios = list(result["scenarios"])
    fig, axes = subplots(1, len(scenarios), figsize=(6.4 * len(scenarios), 4.6), squeeze=False)
    for ax, scenario in zip(axes[0], scenarios):
        s = result["scenarios"][scenario]
        grid = np.linspace(0.0, s["budget_s"], 241)
        for k, (name, r) in enumerate(s["methods"].items()):
            color = f"C{list(METHODS).index(name) % 10}"       # one colour a method, in every panel
            # each seed's policy in force over robot time (a step curve), then the median over the seeds
            held = np.array([_in_force(curve, grid) for curve in r["curves"]])
            ends = max(curve[-1][0] for curve in r["curves"])
            keep = grid <= ends
            ax.plot(grid[keep] / 60, 100 * np.nanmedian(held, axis=0)[keep], color=color, lw=1.6, label=name)
            ax.fill_between(grid[keep] / 60, 100 * np.nanmin(held, axis=0)[keep], 100 * np.nanmax(held, axis=0)[keep],
                            color=color, alpha=0.07, lw=0)
            g, t = r["heldout_gain"], r["robot_time_s"]
            ax.errorbar([t["median"] / 60 + 0.04 * k * s["budget_s"] / 900], [100 * g["median"]],
                        yerr=[[100 * (g["median"] - g["q1"])], [100 * (g["q3"] - g["median"])]], fmt="D",
                        color=color, ms=6, capsize=3, mec="black", mew=0.6)
        ax.axhline(100 * s["target_gain"], ls="--", lw=1, color="gray", label="target")
        ax.axvline(s["budget_s"] / 60, ls=":", lw=1, color="gray")
        ax.set_xlabel("robot time [min]")
        ax.set_ylabel("CoT gain against the baseline [%]")
        ax.set_title(f"{scenario}: budget {s['budget_s'] / 60:.0f} min of robot time", fontsize=10)
        ax.legend(fontsize=7, loc="upper left", ncol=2)
    fig.suptitle(f"Lines: the policy in force, its CoT gain on the learning's validation terrain(s) at the learning's "
                 f"rollout duration, median of {result['plan']['seeds']} seeds (band: min to max).\nDiamonds: the final "
                 "policy on the held-out terrains at the scenario's own duration, median and quartiles.", fontsize=8)
    png = save_figure(fig, out / "efficiency.png")
    return [md, png]

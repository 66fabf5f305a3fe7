"""The outcome of a learning as a distribution: the same learning with K learning seeds (issue 27).

    import hyq_cosim.tuning.repeat as repeat
    result = repeat.learn_repeats("cobblestones-0.5", repeats=3, out="runs/c05-repeats", workers=2)
    result["heldout_gain"]["median"], result["falls_on_evaluation_terrains"]

Each seed learns into ``out/seed-N`` (a finished run there is reused, an interrupted one resumed); on a
stochastic scenario every final policy and its baseline then run on the same ``evaluation_terrains``
further terrains (:func:`~hyq_cosim.tuning.run.evaluate_on_terrains`). ``out/repeats.json`` gets the
median, quartiles and worst of the held-out CoT gain (5 terrains of each seed, and the common
evaluation terrains), the falls of every final policy, convergence, rollouts and robot (simulated) time;
``out/repeats.md`` and ``out/repeats.png`` show the same for reading (:func:`write_report`).
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from hyq_cosim.rundir import write_json
from hyq_cosim.tuning.cluster import probe_scheduler
from hyq_cosim.tuning.evaluate import evaluate_rollout
from hyq_cosim.tuning.provenance import environment
from hyq_cosim.tuning.run import (CHECKPOINT, EXTRA_TERRAIN_SEEDS, LearnConfig, budget_warnings_once,
                                  evaluate_on_terrains, learn, resume)

SUMMARY = "repeats.json"


def distribution(values) -> dict:
    """Median, quartiles (linear interpolation), worst (the smallest gain) and best, of finite values."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], float)
    if v.size == 0:
        return {"n": 0}
    q1, med, q3 = np.percentile(v, [25, 50, 75])
    return {"n": int(v.size), "median": float(med), "q1": float(q1), "q3": float(q3), "worst": float(v.min()),
            "best": float(v.max()), "values": v.tolist()}


def _check_reused(run_dir: Path, scenario, learn_kwargs: dict) -> None:
    """A run directory from an earlier call must hold the learning this call asks for: every field of the
    config :func:`learn` would record for ``learn_kwargs`` (the algorithm ``auto`` resolved, every option
    left at its default included) equal to the stored one; otherwise two learnings would be reported as
    one. The scenario must be the one recorded too (a derived scenario's rule may have changed since).
    ``ValueError`` names what differs (bad options are refused as :func:`learn` refuses them)."""
    from dataclasses import asdict

    from hyq_cosim.cosim.scenario import scenario_dict, scenario_from_dict
    from hyq_cosim.tuning.run import prepare_learning
    scen, config = prepare_learning(scenario, **learn_kwargs)
    path = run_dir / "config.json"
    if not path.exists():
        return
    record = json.loads(path.read_text())
    stored = record["config"]
    norm = lambda v: json.loads(json.dumps(v, default=str))
    asked_scenario = {k: v for k, v in scenario_dict(scen).items() if k != "source"}
    try:     # read back as a scenario: a field added since is its default, as it was for that run
        stored_scenario = scenario_dict(scenario_from_dict(record.get("scenario", {})))
    except ValueError:
        stored_scenario = {}
    stored_scenario.pop("source", None)
    other = sorted(k for k in asked_scenario if norm(asked_scenario[k]) != norm(stored_scenario.get(k)))
    if other:
        raise ValueError(f"{run_dir} holds a learning of another scenario ({', '.join(other)} differ from "
                         f"{scen.name}'s as asked now): give another --out, or remove that directory")
    shown = lambda k, v: [p.get("name") for p in v] if k == "plants" and v else v
    asked = asdict(config)
    defaults = asdict(LearnConfig())
    # a field an older run directory lacks had its default then
    differ = [f"{k} {shown(k, stored.get(k, defaults[k]))!r} there, {shown(k, v)!r} now" for k, v in asked.items()
              if norm(v) != norm(stored.get(k, defaults[k]))]
    if differ:
        raise ValueError(f"{run_dir} holds a learning with other settings ({'; '.join(differ)}): give the same "
                         "options to reuse it, or another --out")


def _check_repeats(repeats, first_seed) -> None:
    for name, n in (("repeats", repeats), ("first_seed", first_seed)):
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"{name} = {n!r}: need an integer of at least 1")


@budget_warnings_once()          # K learnings with one budget: its warning once, not 2K times
def learn_repeats(scenario: str = "cobblestones-0.5", *, repeats: int = 10, first_seed: int = 1,
                  out: str | Path | None = None, evaluation_terrains: int = 20, workers: int | None = None,
                  scheduler: str | None = None, progress: bool = True, rollout=evaluate_rollout, command: str | None = None,
                  **learn_kwargs) -> dict:
    """Learn ``repeats`` times (learning seeds ``first_seed`` ...), every other option as :func:`learn`;
    returns (and writes to ``out/repeats.json``) the distribution of the outcome. ``command``: the command
    line the report names (the CLI's own)."""
    _check_repeats(repeats, first_seed)
    if isinstance(evaluation_terrains, bool) or not isinstance(evaluation_terrains, int) or evaluation_terrains < 0:
        raise ValueError(f"evaluation_terrains = {evaluation_terrains!r}: need an integer >= 0 (0: none)")
    if "seed" in learn_kwargs:
        raise ValueError("seed: learn_repeats chooses the learning seeds (first_seed ... first_seed + repeats - 1)")
    name = scenario if isinstance(scenario, str) else getattr(scenario, "name", str(scenario))
    out = Path(out or f"runs/repeats-{Path(str(name)).stem}")
    probe_scheduler(scheduler)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    runs = []
    for seed in range(first_seed, first_seed + repeats):       # every reused seed checked before any work
        _check_reused(out / f"seed-{seed}", scenario, {**learn_kwargs, "seed": seed})
    for seed in range(first_seed, first_seed + repeats):
        run_dir = out / f"seed-{seed}"
        if (run_dir / "summary.json").exists():
            summary = json.loads((run_dir / "summary.json").read_text())
        elif (run_dir / CHECKPOINT).exists():
            summary = resume(run_dir, workers=workers, scheduler=scheduler, progress=progress, rollout=rollout).summary
        else:
            summary = learn(scenario, seed=seed, workers=workers, scheduler=scheduler, out=run_dir,
                            progress=progress, rollout=rollout, **learn_kwargs).summary
        evaluation = None
        stochastic = len(summary.get("evaluation_terrain_seeds", [])) > 1
        if stochastic and evaluation_terrains:
            path = run_dir / f"evaluation-{EXTRA_TERRAIN_SEEDS}-{evaluation_terrains}.json"
            evaluation = (json.loads(path.read_text()) if path.exists() else
                          evaluate_on_terrains(run_dir, terrains=evaluation_terrains, workers=workers,
                                               scheduler=scheduler, rollout=rollout))
        runs.append({"seed": seed, "run_dir": str(run_dir), "converged": bool(summary["converged"]),
                     "rollouts": summary["rollouts"], "updates": summary["updates"],
                     "robot_time_s": summary["exploration_time_s"], "wall_s": summary["wall_s"],
                     "heldout_gain": summary["cot_improvement"],
                     "heldout_falls": summary.get("learned_failures", 0),
                     "heldout_terrains": len(summary.get("evaluation_terrain_seeds", [])),
                     "rejected_updates": len(summary.get("rejected_updates", [])),
                     "step_height": summary["learned_gait"]["step_height"],
                     "evaluation_gain": evaluation["cot_improvement"] if evaluation else None,
                     "evaluation_falls": evaluation["learned_failures"] if evaluation else None,
                     "evaluation_baseline_falls": evaluation["baseline_failures"] if evaluation else None})
    result = {"scenario": str(name), "repeats": repeats, "seeds": [r["seed"] for r in runs],
              # each seed's held-out terrains: 5 on stochastic ground by default, flat ground's one
              "heldout_terrains": max((r["heldout_terrains"] for r in runs), default=0),
              "evaluation_terrains": evaluation_terrains if any(r["evaluation_gain"] is not None for r in runs) else 0,
              "heldout_gain": distribution(r["heldout_gain"] for r in runs),
              "evaluation_gain": distribution(r["evaluation_gain"] for r in runs),
              "falls_on_heldout_terrains": [r["heldout_falls"] for r in runs],
              "falls_on_evaluation_terrains": [r["evaluation_falls"] for r in runs],
              "converged": sum(r["converged"] for r in runs),
              "rollouts": distribution(r["rollouts"] for r in runs),
              "robot_time_s": distribution(r["robot_time_s"] for r in runs),
              "runs": runs, "environment": environment(),
              # this call's wall time: runs finished by an earlier call are reused and cost nothing here
              "wall_s_this_call": time.perf_counter() - t0,
              "command": command or f"hyq_cosim.tuning.repeat.learn_repeats({name!r}, repeats={repeats}, first_seed={first_seed}, "
                                    f"evaluation_terrains={evaluation_terrains})"}
    write_json(out / SUMMARY, result, default=float)
    write_report(result, out)
    return result


def _pct(x) -> str:
    return "–" if x is None else f"{100 * x:+.1f} %"


def write_report(result: dict, out: Path) -> list[Path]:
    """``repeats.md``: the distribution and one row per learning seed; ``repeats.png``: the held-out gain
    of every seed (its held-out terrains and the common evaluation terrains), falls marked."""
    from hyq_cosim.figures.canvas import save_figure, subplots
    runs = result["runs"]
    n_eval = result["evaluation_terrains"]
    n_held = result.get("heldout_terrains", 5)
    lines = [f"# {result['scenario']}: {result['repeats']} learnings (seeds {result['seeds'][0]}–{result['seeds'][-1]})", "",
             "Gain = the CoT reduction of the final policy against the scenario's baseline, paired on the same",
             f"terrains (positive: the policy is cheaper). Held-out: each seed's {n_held} held-out terrain(s); evaluation: "
             f"{n_eval} further terrains, the same for every seed.", ""]
    lines += ["| | median | q1 | q3 | worst | best |", "|---|---|---|---|---|---|"]
    for label, key in (("held-out gain", "heldout_gain"), ("evaluation gain", "evaluation_gain")):
        d = result[key]
        if d.get("n"):
            lines.append(f"| {label} | {_pct(d['median'])} | {_pct(d['q1'])} | {_pct(d['q3'])} | {_pct(d['worst'])} "
                         f"| {_pct(d['best'])} |")
    rt = result["robot_time_s"]
    lines += ["", f"Converged: {result['converged']} of {result['repeats']}. Robot (simulated) time per learning: "
              f"median {rt['median'] / 60:.1f} min, worst {max(rt['values']) / 60:.1f} min. Final policies that fell: "
              f"{sum(1 for r in runs if r['heldout_falls'])} on their held-out terrains, "
              f"{sum(1 for r in runs if r['evaluation_falls'])} on the evaluation terrains.", "",
              "| seed | converged | rollouts | robot time [min] | rejected updates | step height [cm] | held-out gain "
              f"| falls ({n_held}) | evaluation gain | falls ({n_eval}) | baseline falls |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        lines.append(f"| {r['seed']} | {'yes' if r['converged'] else 'no'} | {r['rollouts']} | {r['robot_time_s'] / 60:.1f} "
                     f"| {r['rejected_updates']} | {100 * r['step_height']:.1f} | {_pct(r['heldout_gain'])} "
                     f"| {r['heldout_falls']} | {_pct(r['evaluation_gain'])} | {r['evaluation_falls'] if r['evaluation_falls'] is not None else '–'} "
                     f"| {r['evaluation_baseline_falls'] if r['evaluation_baseline_falls'] is not None else '–'} |")
    lines += ["", f"Made by `{result['command']}`; this call took {result['wall_s_this_call']:.0f} s of wall time "
              f"(each learning's own wall time is in its summary.json: {sum(r['wall_s'] for r in runs):.0f} s in all).", ""]
    md = out / "repeats.md"
    md.write_text("\n".join(lines))

    fig, ax = subplots(figsize=(7, 3.6))
    seeds = [r["seed"] for r in runs]
    for key, falls, marker, label in (("heldout_gain", "heldout_falls", "o", f"{n_held} held-out terrain(s)"),
                                      ("evaluation_gain", "evaluation_falls", "s", f"{n_eval} evaluation terrains")):
        pts = [(r["seed"], 100 * r[key], bool(r[falls])) for r in runs if r[key] is not None]
        if not pts:
            continue
        ax.scatter([p[0] for p in pts], [p[1] for p in pts], marker=marker, label=label, zorder=3)
        fell = [p for p in pts if p[2]]
        if fell:
            ax.scatter([p[0] for p in fell], [p[1] for p in fell], marker="x", s=90, color="red", zorder=4,
                       label="final policy fell" if key == "heldout_gain" else None)
    med = result["heldout_gain"].get("median")
    if med is not None:
        ax.axhline(100 * med, ls="--", lw=1, color="gray", label="median (held-out)")
    ax.set_xticks(seeds)
    ax.set_xlabel("learning seed")
    ax.set_ylabel("CoT gain [%]")
    ax.set_title(f"{result['scenario']}: outcome of {len(runs)} learnings")
    ax.legend(fontsize=8)
    png = save_figure(fig, out / "repeats.png")
    return [md, png]

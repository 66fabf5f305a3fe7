"""The outcome of a learning as a distribution: the same learning with K learning seeds (issue 27).

    import hyq_cosim.tuning.repeat as repeat
    result = repeat.learn_repeats("cobblestones-0.5", repeats=3, out="runs/c05-repeats", workers=2)
    result["heldout_gain"]["median"], result["falls_on_evaluation_terrains"]

Each seed learns into ``out/seed-N`` (a finished run there is reused, an interrupted one resumed); on a
stochastic scenario every final policy and its baseline then run on the same ``evaluation_terrains``
further terrains (:func:`~hyq_cosim.tuning.run.evaluate_on_terrains`). ``out/repeats.json`` gets the
median, quartiles and worst of the held-out CoT gain (5 terrains of each seed, and the common
evaluation terrains), the falls of every final policy, convergence, rollouts and robot (simulated) time.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from hyq_cosim.rundir import write_json
from hyq_cosim.tuning.evaluate import evaluate_rollout
from hyq_cosim.tuning.provenance import environment
from hyq_cosim.tuning.run import (CHECKPOINT, EXTRA_TERRAIN_SEEDS, evaluate_on_terrains, learn, resume)

SUMMARY = "repeats.json"


def distribution(values) -> dict:
    """Median, quartiles (linear interpolation), worst (the smallest gain) and best, of finite values."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], float)
    if v.size == 0:
        return {"n": 0}
    q1, med, q3 = np.percentile(v, [25, 50, 75])
    return {"n": int(v.size), "median": float(med), "q1": float(q1), "q3": float(q3), "worst": float(v.min()),
            "best": float(v.max()), "values": v.tolist()}


def _check_repeats(repeats, first_seed) -> None:
    for name, n in (("repeats", repeats), ("first_seed", first_seed)):
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"{name} = {n!r}: need an integer of at least 1")


def learn_repeats(scenario: str = "cobblestones-0.5", *, repeats: int = 10, first_seed: int = 1,
                  out: str | Path | None = None, evaluation_terrains: int = 20, workers: int | None = None,
                  scheduler: str | None = None, progress: bool = True, rollout=evaluate_rollout, **learn_kwargs) -> dict:
    """Learn ``repeats`` times (learning seeds ``first_seed`` ...), every other option as :func:`learn`;
    returns (and writes to ``out/repeats.json``) the distribution of the outcome."""
    _check_repeats(repeats, first_seed)
    if isinstance(evaluation_terrains, bool) or not isinstance(evaluation_terrains, int) or evaluation_terrains < 0:
        raise ValueError(f"evaluation_terrains = {evaluation_terrains!r}: need an integer >= 0 (0: none)")
    if "seed" in learn_kwargs:
        raise ValueError("seed: learn_repeats chooses the learning seeds (first_seed ... first_seed + repeats - 1)")
    name = scenario if isinstance(scenario, str) else getattr(scenario, "name", str(scenario))
    out = Path(out or f"runs/repeats-{Path(str(name)).stem}")
    out.mkdir(parents=True, exist_ok=True)
    runs = []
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
                     "rejected_updates": len(summary.get("rejected_updates", [])),
                     "step_height": summary["learned_gait"]["step_height"],
                     "evaluation_gain": evaluation["cot_improvement"] if evaluation else None,
                     "evaluation_falls": evaluation["learned_failures"] if evaluation else None,
                     "evaluation_baseline_falls": evaluation["baseline_failures"] if evaluation else None})
    result = {"scenario": str(name), "repeats": repeats, "seeds": [r["seed"] for r in runs],
              "evaluation_terrains": evaluation_terrains if any(r["evaluation_gain"] is not None for r in runs) else 0,
              "heldout_gain": distribution(r["heldout_gain"] for r in runs),
              "evaluation_gain": distribution(r["evaluation_gain"] for r in runs),
              "falls_on_heldout_terrains": [r["heldout_falls"] for r in runs],
              "falls_on_evaluation_terrains": [r["evaluation_falls"] for r in runs],
              "converged": sum(r["converged"] for r in runs),
              "rollouts": distribution(r["rollouts"] for r in runs),
              "robot_time_s": distribution(r["robot_time_s"] for r in runs),
              "runs": runs, "environment": environment()}
    write_json(out / SUMMARY, result, default=float)
    return result

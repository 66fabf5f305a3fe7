"""Rollouts on plants: the robot that is not the model (issue 22).

The controller and the learner keep the nominal model; only the simulated robot is the plant. Both
wrappers are picklable (a process pool or a Dask cluster runs them) and take a plant as data: a
:class:`hyq_cosim.plants.Plant`, or None for the model itself, which runs exactly today's code path.

- :class:`OnPlant` — jobs ``(scenario, params, seed, policy_cost, plant)``: one rollout on one plant,
  its result labelled with the plant's name (the transfer report's jobs).
- :class:`OnPlantSet` — jobs ``(scenario, params, seed, policy_cost)``, as a learning submits them: the
  rollout on every plant of the set, on the same terrain seed, its cost the mean over the plants (robust
  learning with common random numbers: every candidate of every update meets the same plants and the same
  terrain, so their ranking is not the luck of a draw; docs/transfer.md compares it with a randomised
  plant per rollout).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from hyq_cosim.tuning.evaluate import evaluate_rollout

NOMINAL = "nominal"


def load_plants(plants) -> tuple:
    """``plants`` (names, paths, dicts or Plants) loaded and checked, before any rollout: an unknown name
    or a bad file is a ``ValueError`` that names it and the shipped plants."""
    from hyq_cosim.plants import SHIPPED, load_plant
    if isinstance(plants, (str, dict)) or not plants:
        raise ValueError(f"plants = {plants!r}: give a non-empty list of plants (shipped: {', '.join(SHIPPED)}, "
                         "or plant .toml files)")
    loaded = []
    for p in plants:
        try:
            loaded.append(load_plant(p))
        except (ValueError, OSError) as exc:
            if "shipped plants" in str(exc):         # load_plant's own message already lists them
                raise ValueError(str(exc)) from None
            raise ValueError(f"plant {p!r}: {exc} (shipped plants: {', '.join(SHIPPED)}, or a plant .toml "
                             "file)") from None
    names = [p.name for p in loaded]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"plants: {', '.join(twice)} given twice; each plant once")
    return tuple(loaded)


def plant_definition(plant) -> dict:
    """The plant as data that :func:`hyq_cosim.plants.load_plant` reads back to the same plant (its name,
    description, source and dotted values; ``Plant.to_dict`` is the run record, not a definition)."""
    return {"name": plant.name, "description": plant.description, "source": plant.source, **dict(plant.values)}


def plant_argument(plant):
    """What a rollout is given for ``plant``: None for the nominal plant (the model itself), else the plant."""
    return None if plant is None or plant.is_nominal else plant


def plant_name(plant) -> str:
    return NOMINAL if plant is None else plant.name


@dataclass(frozen=True)
class OnPlant:
    """``rollout`` on the job's plant, with the summary's ``metrics`` returned too."""
    rollout: Callable = evaluate_rollout
    metrics: tuple[str, ...] = ()

    def __call__(self, scenario, params, seed, policy_cost=math.inf, plant=None) -> dict:
        kwargs = {"metrics": self.metrics} if self.metrics else {}
        argument = plant_argument(plant)
        if argument is not None:
            kwargs["plant"] = argument
        return {**self.rollout(scenario, params, seed, policy_cost, **kwargs), "plant": plant_name(plant)}


# a candidate's status over its plants: the worst one (an error first: the learning retries it)
_SEVERITY = {"ok": 0, "aborted": 1, "fell": 2, "failed": 3}


def plant_abort_costs(policy_cost, plants) -> list[float]:
    """The early-abort reference of each plant: ``policy_cost`` itself (a number: every plant alike), or
    a mapping plant name -> the policy's cost on that plant (a plant it lacks: no abort on it)."""
    if isinstance(policy_cost, dict):
        return [float(policy_cost.get(plant_name(p), math.inf)) for p in plants]
    return [float(policy_cost)] * len(plants)


@dataclass(frozen=True)
class OnPlantSet:
    """``rollout`` on every plant of ``plants`` (same terrain seed): one candidate's result, its cost,
    CoT and speed the means over the plants, its status the worst, ``plants`` the per-plant records
    (with their cost terms).

    ``policy_cost`` (the seed's early abort: stop a rollout estimated above 150 % of the policy's cost)
    is best given per plant, as a mapping plant name -> the policy's cost there (the learning does): the
    plants' cost levels differ (flat-0.5's baseline: 28.6 on nominal, 41.4 on ground-soft), so one mean
    reference aborts the dearer plants early and the cheaper ones never."""
    rollout: Callable
    plants: tuple

    def __call__(self, scenario, params, seed, policy_cost=math.inf) -> dict:
        one = OnPlant(self.rollout)
        results = [one(scenario, params, seed, abort_cost, plant)
                   for plant, abort_cost in zip(self.plants, plant_abort_costs(policy_cost, self.plants))]
        errors = [r for r in results if r["status"].startswith("error")]
        if errors:
            status = f"{errors[0]['status']} (on plant {errors[0]['plant']})"
        else:
            status = max((r["status"] for r in results), key=_SEVERITY.__getitem__)
        terms = sorted(set().union(*(r["terms"] for r in results)))
        out = {"status": status, "cause": "; ".join(f"{r['plant']}: {r['cause']}" for r in results if r.get("cause")),
               "cost": float(np.mean([r["cost"] for r in results])),
               "terms": {k: float(np.mean([r["terms"].get(k, math.nan) for r in results])) for k in terms},
               "seed": int(seed), "sim_time_s": float(sum(r["sim_time_s"] for r in results)),
               "wall_s": float(sum(r.get("wall_s", 0.0) for r in results))}
        for key in ("cot_mech", "cot_hydraulic", "mean_speed_mps"):
            out[key] = float(np.mean([r[key] for r in results]))
        out["plants"] = [{"plant": r["plant"], "seed": r["seed"], "status": r["status"], "cost": r["cost"],
                          "terms": r["terms"], "cot_mech": r["cot_mech"], "mean_speed_mps": r["mean_speed_mps"],
                          "sim_time_s": r["sim_time_s"]} for r in results]
        return out

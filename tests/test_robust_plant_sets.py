"""Robust learning's use of a plant set (issue 22, item 4): each plant's rollout measured against the
policy's cost on that same plant, each plant's cost terms kept in rollouts.jsonl, and the worst-plant
score (``plant_cost="worst"``) against the mean.

The rollouts here are analytic (quadratic bowls in the step frequency, per plant, the first with the
seed's early abort at 150 % of the policy cost it is given), so the tests check the learner's logic, in
seconds, without the co-simulation."""
import math

import numpy as np
import pytest

from controllers.rcf import Params
from hyq_cosim.cosim.scenario import load_scenario
from hyq_cosim.rundir import read_jsonl
from hyq_cosim.tuning.run import learn

# the plants' cost levels differ as flat-0.5's do (baseline 28.6 on nominal, 41.4 on ground-soft)
LEVEL = {"nominal": 1.0, "payload-5kg": 2.0}
ABORT_RATIO = 1.5          # learning.cost.EarlyAbort.ratio, the seed's
CALLS = []


def bowl_rollout(scenario, params, seed, policy_cost, plant=None):
    """Cost LEVEL[plant] * 100 * (1 + 40 (f - 1.5)^2) in the step frequency f; aborted (keeping the
    cost, as an exact estimate) when it exceeds 150 % of a finite ``policy_cost``, as evaluate_rollout."""
    name = "nominal" if plant is None else plant.name
    f = Params(np.asarray(params)).step_frequency
    cost = LEVEL[name] * 100.0 * (1.0 + 40.0 * (f - 1.5) ** 2)
    aborted = math.isfinite(policy_cost) and cost > ABORT_RATIO * policy_cost
    CALLS.append({"plant": name, "policy_cost": policy_cost, "cost": cost, "aborted": aborted})
    return {"status": "aborted" if aborted else "ok", "cause": "", "cost": cost, "seed": int(seed),
            "terms": {"r_e": 0.75 * cost, "r_s": 0.25 * cost}, "sim_time_s": 1.0, "wall_s": 0.0,
            "cot_mech": cost / 300.0, "cot_hydraulic": math.nan, "mean_speed_mps": 0.5}


@pytest.fixture
def plant_run(tmp_path):
    CALLS.clear()
    run = learn("flat-0.5", groups=("gait",), workers=1, max_rollouts=40, out=tmp_path / "r", progress=False,
                rollout=bowl_rollout, plants=["nominal", "payload-5kg"])
    return run, read_jsonl(tmp_path / "r" / "rollouts.jsonl")


def test_each_plants_rollout_is_aborted_against_the_policys_cost_on_that_plant(plant_run):
    """The seed's early abort stops a rollout above 150 % of the policy's cost. On a plant set each
    plant's rollout must be compared with the policy's cost on that plant. Catches the plant set's mean
    as every plant's reference (what the learning passed before): the dearer plant (twice the cost
    level here, 1.45 x for ground-soft on flat-0.5) was aborted at 1.125 x its own policy cost, the
    cheaper one never below 2.25 x, so aborted estimates, not costs, ranked the candidates."""
    _, rows = plant_run
    policy_costs = {(c["plant"], c["cost"]) for c in CALLS if not math.isfinite(c["policy_cost"])}
    explored = [c for c in CALLS if math.isfinite(c["policy_cost"])]
    assert explored, "no exploration rollout had a finite early-abort reference"
    for c in explored:
        assert (c["plant"], c["policy_cost"]) in policy_costs, (
            f"{c['plant']} rollout aborted against {c['policy_cost']}, which is no policy's cost on {c['plant']}")
    # the bowl puts candidates between the two references, where only the right one lets them run
    mean_reference = [c for c in explored if c["plant"] == "payload-5kg"
                      and ABORT_RATIO * c["policy_cost"] * 0.75 < c["cost"] <= ABORT_RATIO * c["policy_cost"]]
    assert mean_reference, "the test needs candidates that the mean reference would abort wrongly"
    assert not any(c["aborted"] for c in mean_reference)


def test_every_plants_cost_terms_are_in_the_rollout_log(plant_run):
    """rollouts.jsonl keeps, per rollout and plant, the plant's cost terms, and the candidate's terms are
    their means. Catches per-plant records with only the total (why a plant set stalls cannot be read
    from the log then: which term of which plant moved)."""
    _, rows = plant_run
    assert rows
    for r in rows:
        assert [p["plant"] for p in r["plants"]] == ["nominal", "payload-5kg"]
        for p in r["plants"]:
            assert p["terms"]["r_e"] == pytest.approx(0.75 * p["cost"], rel=1e-12)
            assert p["terms"]["r_s"] == pytest.approx(0.25 * p["cost"], rel=1e-12)
        for term in ("r_e", "r_s"):
            assert r["terms"][term] == pytest.approx(np.mean([p["terms"][term] for p in r["plants"]]), rel=1e-12)


def tradeoff_cost(plant: str, f: float) -> float:
    """Two plants that want the step frequency f on opposite sides of the baseline's 1.7: nominal
    100 (1 + 40 (f - 1.5)^2), falling fast as f drops; payload-5kg 200 (1 + 10 (f - 1.75)^2), rising.
    Their mean is lowest at f = 1.583, where payload-5kg costs 25 % more than at the baseline; no f
    lowers both, so the worst relative cost is lowest at the baseline's f."""
    return 100.0 * (1 + 40 * (f - 1.5) ** 2) if plant == "nominal" else 200.0 * (1 + 10 * (f - 1.75) ** 2)


def tradeoff_rollout(scenario, params, seed, policy_cost, plant=None):
    cost = tradeoff_cost("nominal" if plant is None else plant.name, Params(np.asarray(params)).step_frequency)
    return {"status": "ok", "cause": "", "cost": cost, "seed": int(seed), "terms": {"r_e": cost},
            "sim_time_s": 1.0, "wall_s": 0.0, "cot_mech": cost / 300.0, "cot_hydraulic": math.nan,
            "mean_speed_mps": 0.5}


def _final_plant_costs(run):
    f_learned = run.summary["learned_params"]["step_frequency"]
    f_baseline = Params(load_scenario("flat-0.5").baseline).step_frequency
    return ({p: tradeoff_cost(p, f_learned) for p in ("nominal", "payload-5kg")},
            {p: tradeoff_cost(p, f_baseline) for p in ("nominal", "payload-5kg")})


@pytest.mark.parametrize("plant_cost", ["mean", "worst"])
def test_the_worst_plant_score_keeps_every_plant_at_least_as_good_as_the_baseline(tmp_path, plant_cost):
    """plant_cost="worst" scores a candidate by its worst cost relative to the baseline's on the same
    plant: on two plants that pull the step frequency apart it keeps both at the baseline's cost or
    below, while the mean (the default) trades one plant for the other (payload-5kg > 10 % worse).
    Catches a worst score that is not relative to each plant's baseline (then the dearer plant alone is
    optimised) and a score the learner does not use (then both variants learn the mean's trade)."""
    run = learn("flat-0.5", groups=("gait",), workers=1, max_rollouts=60, out=tmp_path / plant_cost,
                progress=False, rollout=tradeoff_rollout, plants=["nominal", "payload-5kg"], plant_cost=plant_cost)
    cost, base = _final_plant_costs(run)
    if plant_cost == "worst":
        assert cost["payload-5kg"] <= 1.02 * base["payload-5kg"] and cost["nominal"] <= 1.02 * base["nominal"]
    else:
        assert cost["payload-5kg"] > 1.10 * base["payload-5kg"] and cost["nominal"] < base["nominal"]


def test_a_worst_plant_score_without_plants_is_refused_before_any_rollout(tmp_path):
    with pytest.raises(ValueError, match=r"plant_cost = 'worst' scores a set of plants: give plants too"):
        learn("flat-0.5", workers=1, out=tmp_path / "r", progress=False, rollout=tradeoff_rollout, plant_cost="worst")
    with pytest.raises(ValueError, match=r"plant_cost = 'max': use one of mean, worst"):
        learn("flat-0.5", workers=1, out=tmp_path / "s", progress=False, rollout=tradeoff_rollout,
              plants=["nominal"], plant_cost="max")
    assert not (tmp_path / "r").exists() and not (tmp_path / "s").exists()


def test_the_learn_command_takes_plant_cost_and_refuses_it_without_plants(tmp_path, capsys):
    """``--plant-cost worst`` reaches learn(); without ``--plants`` it is refused (exit 2) naming the fix,
    before any rollout or run directory."""
    from hyq_cosim.commands.learn import main as learn_main, parse_args
    assert parse_args(["--plants", "nominal", "payload-5kg", "--plant-cost", "worst"]).plant_cost == "worst"
    assert learn_main(["--plant-cost", "worst", "--out", str(tmp_path / "x"), "--quiet"]) == 2
    assert "give plants too" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    assert learn_main(["--resume", str(tmp_path), "--plant-cost", "worst"]) == 2
    assert "--plant-cost" in capsys.readouterr().err

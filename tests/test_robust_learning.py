"""Learning on stochastic ground that does not settle on the edge of a fall (issue 27): the fall guard
(a policy that falls on a validation terrain is rejected) and the step height's clearance floor.

The rollout here is analytic (a cliff in the step height, a cost falling towards it), so the tests check
the learning logic itself, in seconds, with no co-simulation."""
import json
import math

import numpy as np
import pytest

from controllers.rcf import Params
from hyq_cosim.cosim.scenario import load_scenario
from hyq_cosim.tuning.run import DEFAULT_CLEARANCE_MARGIN, LearnConfig, learn, learning_bounds

def cliff(seed: int) -> float:
    """[m] the analytic gait falls below this step height; it varies with the terrain (6-8 cm)."""
    return 0.06 + 0.02 * float(np.random.default_rng(seed).uniform())


def cliff_rollout(scenario, params, seed, policy_cost):
    """A cost that keeps falling with the step height (the energy term's pull) until the gait falls, at a
    height that depends on the terrain: the situation of issue 27 without the simulator."""
    p = Params(np.asarray(params))
    fell = p.step_height < cliff(seed)
    cost = 1000.0 if fell else 100.0 * p.step_height / 0.1 + 10.0 * (p.duty_factor - 0.6) ** 2
    return {"cost": cost, "status": "fell" if fell else "ok", "cot_mech": cost / 300.0, "sim_time_s": 1.0,
            "mean_speed_mps": 0.5, "seed": seed, "terms": {"phi": 1000.0 if fell else 0.0}, "cot_hydraulic": 0.0}


def _learn(tmp_path, name, **kw):
    # PI²'s fall guard (CMA-ES, the default on stones, cannot revert its mean)
    return learn("cobblestones-0.5", algorithm="pi2", groups=("gait",), workers=1, out=tmp_path / name, progress=False,
                 rollout=cliff_rollout, max_rollouts=kw.pop("max_rollouts", 200), **kw)


def test_a_policy_that_falls_on_validation_is_never_the_policy_in_force(tmp_path):
    """Without the floor the analytic learning walks down to the cliff; every update whose policy falls
    on a validation terrain must be rejected (the final policy, the learning curve and the early-abort
    threshold stay on the last accepted one). Catches a guard that logs the fall but keeps the mean."""
    run = _learn(tmp_path, "guard", clearance_margin=0.0)
    hist = run.history
    rejected = [e for e in hist if e.get("rejected")]
    assert rejected, "the analytic cost must drive some policy over the cliff (else the test proves nothing)"
    assert all(e["validation_falls"] > 0 for e in rejected)
    validation = {r["seed"] for r in map(json.loads, (run.out / "rollouts.jsonl").read_text().splitlines())
                  if r["kind"] == "policy"}
    assert Params(run.params.values).step_height >= max(cliff(s) for s in validation)
    assert run.summary["rejected_updates"] == [e["update"] for e in rejected]
    accepted = [e["policy_cost"] for e in hist if not e.get("rejected")]
    assert max(accepted) < 1000.0                        # no failed policy in the learning curve


def test_without_the_guard_the_same_learning_ends_on_a_policy_that_falls_on_validation(tmp_path):
    """The comparison (issue 27's behaviour): the same run with the guard off settles below the cliff of
    some validation terrain, and nothing is rejected."""
    run = _learn(tmp_path, "off", clearance_margin=0.0, reject_falls=False)
    assert not any(e.get("rejected") for e in run.history)
    validation = {r["seed"] for r in map(json.loads, (run.out / "rollouts.jsonl").read_text().splitlines())
                  if r["kind"] == "policy"}
    assert Params(run.params.values).step_height < max(cliff(s) for s in validation)


def test_the_clearance_floor_keeps_every_rollout_above_the_stones_plus_the_margin(tmp_path):
    """Default on stochastic ground: the step height's lower bound is the highest stone plus the margin;
    no rollout (exploration or policy) may sample below it. Catches a floor applied to the policy only."""
    scen = load_scenario("cobblestones-0.5")
    floor = scen.model.terrain.max_height + DEFAULT_CLEARANCE_MARGIN
    lo, _ = learning_bounds(scen, LearnConfig().resolved(True))
    assert lo[Params.index("step_height")] == pytest.approx(floor)
    run = _learn(tmp_path, "floor", max_rollouts=120)
    rows = [json.loads(line) for line in (run.out / "rollouts.jsonl").read_text().splitlines()]
    assert min(r["params"]["step_height"] for r in rows) >= floor
    assert run.summary["step_height_floor"] == pytest.approx(floor)


def test_flat_ground_keeps_the_seeds_pi2_without_guard_or_floor():
    """Flat ground has no stones: no floor, no rejection (its runs stay the seed's PI²)."""
    flat = LearnConfig().resolved(False)
    assert flat.reject_falls is False and flat.clearance_margin == 0.0
    lo, _ = learning_bounds(load_scenario("flat-0.5"), flat)
    assert lo[Params.index("step_height")] == 0.02


@pytest.mark.parametrize("kw, message", [
    ({"reject_falls": "yes"}, "reject_falls = 'yes'"),
    ({"clearance_margin": -0.01}, "clearance_margin = -0.01"),
    ({"algorithm": "cma-es", "reject_falls": True}, "CMA-ES's mean"),
])
def test_bad_guard_settings_are_refused_with_what_is_allowed(kw, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        LearnConfig(**kw)


def test_a_baseline_below_the_floor_is_refused_before_any_rollout(tmp_path):
    """A margin that puts the floor above the initial step height (10 cm) is a clear error."""
    with pytest.raises(ValueError, match="step_height lies below"):
        _learn(tmp_path, "high", clearance_margin=0.09)


def test_repeats_report_the_distribution_of_every_seeds_outcome(tmp_path):
    """learn --repeat: K seeds, each final policy on the same further terrains; the median, quartiles and
    worst in repeats.json are those of the per-seed summaries (numpy's percentiles, computed here from the
    run directories), the falls are each final policy's. A second call reuses the finished runs."""
    from hyq_cosim.tuning.repeat import learn_repeats
    kw = dict(repeats=3, out=tmp_path / "rep", evaluation_terrains=4, workers=1, progress=False,
              rollout=cliff_rollout, groups=("gait",), max_rollouts=40)
    res = learn_repeats("cobblestones-0.5", **kw)
    summaries = [json.loads((tmp_path / "rep" / f"seed-{s}" / "summary.json").read_text()) for s in (1, 2, 3)]
    gains = [s["cot_improvement"] for s in summaries]
    assert len({s["learned_params"]["step_height"] for s in summaries}) == 3       # three different learnings
    assert res["heldout_gain"]["median"] == np.median(gains)
    assert res["heldout_gain"]["q1"] == np.percentile(gains, 25) and res["heldout_gain"]["worst"] == min(gains)
    evaluations = [json.loads((tmp_path / "rep" / f"seed-{s}" / "evaluation-7000000-4.json").read_text())
                   for s in (1, 2, 3)]
    assert res["falls_on_evaluation_terrains"] == [sum(t["learned_status"] == "fell" for t in e["per_terrain"])
                                                   for e in evaluations]
    assert res["robot_time_s"]["values"] == [s["exploration_time_s"] for s in summaries]
    # the report says what the json says: one row per seed with its gain, and the median beside them
    md = (tmp_path / "rep" / "repeats.md").read_text()
    for s, summary in zip((1, 2, 3), summaries):
        row = next(line for line in md.splitlines() if line.startswith(f"| {s} |"))
        assert f"{100 * summary['cot_improvement']:+.1f} %" in row and f"| {summary['rollouts']} |" in row
    assert f"| held-out gain | {100 * np.median(gains):+.1f} % |" in md
    assert (tmp_path / "rep" / "repeats.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    stamp = (tmp_path / "rep" / "seed-2" / "summary.json").stat().st_mtime_ns
    assert learn_repeats("cobblestones-0.5", **kw)["heldout_gain"] == res["heldout_gain"]
    assert (tmp_path / "rep" / "seed-2" / "summary.json").stat().st_mtime_ns == stamp
    assert res["heldout_terrains"] == 5 and "| falls (5) |" in md
    # on flat ground a seed's held-out comparison is its one terrain, and the report says so (it said 5)
    flat = learn_repeats("flat-0.5", **{**kw, "repeats": 1, "out": tmp_path / "rep-flat", "max_rollouts": 10})
    md = (tmp_path / "rep-flat" / "repeats.md").read_text()
    assert flat["heldout_terrains"] == 1 and "| falls (1) |" in md and "5 held-out" not in md


def test_repeats_refuse_to_reuse_a_seed_learned_with_other_settings(tmp_path):
    """--repeat reuses finished seeds in --out; one learned with another algorithm (say PI², the default on
    stones before CMA-ES) or other options must not join this call's distribution. Catches seeds of two
    learnings reported as one: the earlier call's seeds 1-2 with PI², the new call's 3-4 with CMA-ES."""
    from hyq_cosim.tuning.repeat import learn_repeats
    kw = dict(out=tmp_path / "rep", evaluation_terrains=0, workers=1, progress=False, rollout=cliff_rollout,
              groups=("gait",), max_rollouts=25)
    learn_repeats("cobblestones-0.5", repeats=1, algorithm="pi2", **kw)
    with pytest.raises(ValueError, match=r"seed-1 holds a learning with other settings \(algorithm 'pi2' there, "
                                         r"'cma-es' now; validation_terrains None there, 1 now\)"):
        learn_repeats("cobblestones-0.5", repeats=2, **kw)
    assert not (tmp_path / "rep" / "seed-2").exists()
    with pytest.raises(ValueError, match=r"max_rollouts 25 there, 30 now"):
        learn_repeats("cobblestones-0.5", repeats=1, algorithm="pi2", **{**kw, "max_rollouts": 30})
    assert learn_repeats("cobblestones-0.5", repeats=1, algorithm="pi2", **kw)["seeds"] == [1]
    # an option the new call leaves at its default is compared too: a seed learned with 25 rollouts is not
    # the default budget's (only the options given were compared before)
    default_budget = {k: v for k, v in kw.items() if k != "max_rollouts"}
    with pytest.raises(ValueError, match=r"max_rollouts 25 there, None now"):
        learn_repeats("cobblestones-0.5", repeats=1, algorithm="pi2", **default_budget)


@pytest.mark.parametrize("kw, message", [({"repeats": 0}, "repeats = 0"), ({"seed": 3}, "seed: learn_repeats"),
                                         ({"evaluation_terrains": -1}, "evaluation_terrains = -1")])
def test_bad_repeat_settings_are_refused_before_any_rollout(kw, message, tmp_path):
    from hyq_cosim.tuning.repeat import learn_repeats
    with pytest.raises(ValueError, match=message):
        learn_repeats("cobblestones-0.5", out=tmp_path / "r", rollout=cliff_rollout, **kw)
    assert not list((tmp_path / "r").glob("seed-*"))


def test_learn_repeat_through_the_command(monkeypatch, tmp_path, capsys):
    """python -m hyq_cosim.learn --repeat 2 --seed 4: seeds 4 and 5, repeats.json beside their runs."""
    import hyq_cosim.commands.learn as learn_module
    monkeypatch.setattr(learn_module, "evaluate_rollout", cliff_rollout)
    out = tmp_path / "rep"
    assert learn_module.main(["--scenario", "cobblestones-0.5", "--repeat", "2", "--seed", "4", "--groups", "gait",
                              "--max-rollouts", "25", "--terrains", "2", "--workers", "1", "--quiet",
                              "--out", str(out)]) == 0
    res = json.loads((out / "repeats.json").read_text())
    assert res["seeds"] == [4, 5] and res["evaluation_terrains"] == 2
    assert json.loads((out / "seed-5" / "summary.json").read_text())["seed"] == 5
    # the report names the command that regenerates it (docs/ commits it)
    assert "`python -m hyq_cosim.learn --scenario cobblestones-0.5 --repeat 2 --seed 4" in (out / "repeats.md").read_text()
    assert learn_module.main(["--repeat", "0", "--out", str(tmp_path / "x")]) == 2
    assert "repeats = 0" in capsys.readouterr().err


@pytest.mark.slow
def test_the_default_cobblestone_learning_converges_gains_and_does_not_fall(tmp_path):
    """Issue 27's acceptance, the real co-simulation (~200 s quiet with 2 workers, plus 40 rollouts for the
    20 further terrains): the default cobblestones-0.5 learning converges, beats the seed's 14 % on its 5
    held-out terrains and its final policy falls on none of them nor on 20 more. Catches a learning that
    settles on the edge of a fall (issue 27: 1 of 5 held-out terrains)."""
    from hyq_cosim.tuning.run import evaluate_on_terrains
    run = learn("cobblestones-0.5", workers=2, out=tmp_path / "c05", progress=False)
    assert run.converged
    assert run.summary["cot_improvement"] >= 0.14
    assert run.summary["learned_failures"] == 0
    assert evaluate_on_terrains(run.out, terrains=20, workers=2)["learned_failures"] == 0

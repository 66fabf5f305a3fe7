"""``study efficiency``: ways to learn compared at a budget of robot time (issue 24)."""
import json

import pytest

from hyq_cosim.commands.study import main as study_main
from hyq_cosim.studies import efficiency


def rollout_rows(run_dir):
    return [json.loads(line) for line in (run_dir / "rollouts.jsonl").read_text().splitlines()]


def test_quick_efficiency_study_keeps_every_learning_in_its_budget_and_resumes(tmp_path, capsys):
    """The machinery (--quick: two methods, one seed, 40 s of robot time, 2.5 s rollouts): every learning
    stays within the budget, the report, table and figure are written, and a second call reuses every
    finished learning and gives the same result."""
    out = tmp_path / "eff"
    assert study_main(["efficiency", "--quick", "--workers", "1", "--quiet", "--out", str(out)]) == 0
    data = json.loads((out / efficiency.RESULT).read_text())
    spec = efficiency.QUICK.scenarios["cobblestones-0.5"]
    rows = data["scenarios"]["cobblestones-0.5"]["methods"]
    assert set(rows) == set(spec["methods"])
    for name, row in rows.items():
        run_dir = out / "cobblestones-0.5" / name / "seed-1"
        spent = sum(r["sim_time_s"] for r in rollout_rows(run_dir))
        assert spent == pytest.approx(row["robot_time_s"]["values"][0]) and spent <= spec["budget"]
        assert row["heldout_gain"]["n"] == 1 and row["curves"][0][0][1] == 0.0    # update 0: the baseline
    assert (out / "efficiency.png").stat().st_size > 10_000
    md = (out / "efficiency.md").read_text()
    assert "| `pi2` |" in md and "| `cma-es` |" in md and "python -m hyq_cosim.study efficiency --quick" in md
    before = {p: p.stat().st_mtime_ns for p in out.rglob("rollouts.jsonl")}
    assert study_main(["efficiency", "--quick", "--workers", "1", "--quiet", "--out", str(out)]) == 0
    assert {p: p.stat().st_mtime_ns for p in out.rglob("rollouts.jsonl")} == before      # nothing re-learned
    again = json.loads((out / efficiency.RESULT).read_text())
    assert again["scenarios"] == data["scenarios"]


def test_a_study_with_an_unknown_method_is_refused_before_any_learning(tmp_path):
    plan = efficiency.EfficiencyPlan(scenarios={"flat-0.5": {"budget": 60.0, "target": 0.1, "methods": ("pi2", "bo")}})
    with pytest.raises(ValueError, match="unknown method.*bo.*use pi2"):
        efficiency.run_efficiency(tmp_path / "eff", plan=plan, workers=1, progress=False)
    assert not (tmp_path / "eff" / "flat-0.5").exists()


@pytest.mark.slow
def test_full_efficiency_study(tmp_path):
    """The committed comparison (docs/efficiency): 45 min on 2 cores (the learnings 2309 s of it)."""
    res = efficiency.run_efficiency(tmp_path / "eff", workers=2, progress=False)
    for scenario, s in res["scenarios"].items():
        for name, row in s["methods"].items():
            assert max(row["robot_time_s"]["values"]) <= s["budget_s"], (scenario, name)
        best = s["methods"][s["best"]]
        assert best["heldout_gain"]["median"] >= s["target_gain"] and not any(best["falls"]), scenario


def test_a_rejected_update_keeps_the_policy_in_forces_point_on_the_curve(tmp_path):
    """The curve is the validation CoT of the policy in force: an update rejected because its policy fell
    (its validation CoT, here 0.05, is of a policy that was thrown away) keeps the last accepted one's.
    Catches a curve that shows a fallen policy's gain."""
    run_dir = tmp_path / "seed-1"
    run_dir.mkdir()
    history = [{"update": 0, "exploration_time_s": 7.0, "cot_mech": 0.4},
               {"update": 1, "exploration_time_s": 70.0, "cot_mech": 0.3},
               {"update": 2, "exploration_time_s": 91.0, "cot_mech": 0.05, "rejected": True},
               {"update": 3, "exploration_time_s": 112.0, "cot_mech": 0.2}]
    (run_dir / "checkpoint.json").write_text(json.dumps({"history": history}))
    (run_dir / "summary.json").write_text(json.dumps({"cot_improvement_stderr": 0.01}))
    rep = {"runs": [{"run_dir": str(run_dir), "heldout_falls": 0, "wall_s": 1.0, "step_height": 0.1}],
           "heldout_gain": {"n": 1}, "robot_time_s": {}, "rollouts": {}}
    curve = efficiency._method_row(rep)["curves"][0]
    assert [t for t, _ in curve] == [7.0, 70.0, 91.0, 112.0]
    assert [g for _, g in curve] == pytest.approx([0.0, 0.25, 0.25, 0.5])


def _no_learning(*args, **kwargs):
    raise AssertionError("a learning started before the plan was checked")


def test_a_learning_from_another_plan_in_out_is_refused_before_any_learning(tmp_path, monkeypatch):
    """A rerun reuses the finished learnings in --out; one learned with another budget and rollout
    duration (the quick plan's, found where this study looks) must not enter the comparison silently,
    and is refused before any learning (of this or another scenario) starts."""
    from dataclasses import asdict

    from hyq_cosim.tuning.run import LearnConfig
    monkeypatch.setattr(efficiency, "learn_repeats", _no_learning)
    quick_run = tmp_path / "eff" / "cobblestones-0.5" / "pi2" / "seed-1"
    quick_run.mkdir(parents=True)
    quick = LearnConfig(seed=1, algorithm="pi2", max_rollouts=10_000, max_robot_time=40.0, heldout_terrains=1,
                        rollout_duration=2.5, heldout_duration=2.5)
    (quick_run / "config.json").write_text(json.dumps({"config": asdict(quick)}))
    plan = efficiency.EfficiencyPlan(scenarios={"flat-0.5": {"budget": 60.0, "target": 0.1, "methods": ("pi2",)},
                                                "cobblestones-0.5": {"budget": 900.0, "target": 0.14,
                                                                     "methods": ("pi2",)}}, seeds=1)
    with pytest.raises(ValueError, match=r"max_robot_time 40.0 \(this study: 900.0\)"):
        efficiency.run_efficiency(tmp_path / "eff", plan=plan, workers=1, progress=False)


def test_a_bad_budget_of_any_scenario_is_refused_before_any_learning(tmp_path, monkeypatch):
    """Every learning's options are checked before the first one runs (not after the first scenario's)."""
    monkeypatch.setattr(efficiency, "learn_repeats", _no_learning)
    bad = efficiency.EfficiencyPlan(scenarios={"flat-0.5": {"budget": 60.0, "target": 0.1, "methods": ("pi2",)},
                                               "cobblestones-0.5": {"budget": -1.0, "target": 0.14, "methods": ("pi2",)}})
    with pytest.raises(ValueError, match="max_robot_time = -1.0"):
        efficiency.run_efficiency(tmp_path / "eff", plan=bad, workers=1, progress=False)


def test_an_out_that_another_command_made_is_refused_before_any_learning(tmp_path, capsys):
    """--out pointing at a learning's run directory (a newcomer's slip): refused, nothing written there."""
    from hyq_cosim.rundir import claim_run_dir
    learn_dir = claim_run_dir(tmp_path / "learn-run", "learn")
    before = sorted(p.name for p in learn_dir.iterdir())
    assert study_main(["efficiency", "--quick", "--workers", "1", "--quiet", "--out", str(learn_dir)]) != 0
    assert "holds a learn run" in capsys.readouterr().err
    assert sorted(p.name for p in learn_dir.iterdir()) == before

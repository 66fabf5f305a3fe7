"""A learning's robot-time budget, and shorter learning rollouts measured on the scenario's own duration."""
import json
import math

import numpy as np
import pytest

from hyq_cosim.tuning.run import learn


def timed_rollout(scenario, params, seed, policy_cost=math.inf, weights=None):
    """An analytic stand-in: a quadratic bowl, whose rollout lasts the scenario's duration (and says so)."""
    x = np.asarray(params)[:4]
    cost = float(np.sum((x - [0.05, 0.15, 1.6, 0.55]) ** 2 / [0.01, 0.01, 0.1, 0.01]))
    return {"status": "ok", "cost": cost, "terms": {"total": cost, "duration": scenario.duration}, "seed": seed,
            "sim_time_s": scenario.duration, "wall_s": 0.0, "cot_mech": 0.2 + cost, "cot_hydraulic": 1.0,
            "mean_speed_mps": 0.5}


def rows(out):
    return [json.loads(line) for line in (out / "rollouts.jsonl").read_text().splitlines()]


@pytest.mark.parametrize("overlap", [True, False])        # two loops, each with its own budget check
@pytest.mark.parametrize("algorithm", ["pi2", "cma-es"])
def test_no_update_starts_that_could_end_past_the_robot_time_budget(algorithm, overlap, tmp_path):
    budget = 150.0
    res = learn("flat-0.5", algorithm=algorithm, groups=("gait",), workers=1, max_rollouts=500, overlap=overlap,
                max_robot_time=budget, out=tmp_path / "run", progress=False, rollout=timed_rollout)
    spent = sum(r["sim_time_s"] for r in rows(tmp_path / "run"))
    assert spent == pytest.approx(res.summary["exploration_time_s"])
    assert spent <= budget
    # the budget, not the rollout count, ended it: one more update would not have fitted
    assert res.summary["rollouts"] < 500 and not res.summary["converged"]
    update = 2 + 1 if algorithm == "pi2" else 8 + 1          # samples and the policy's evaluation, 7 s each
    assert spent + update * 7.0 > budget
    assert res.summary["updates"] >= 2


def test_a_learning_with_shorter_rollouts_is_compared_on_the_scenarios_own_duration(tmp_path):
    res = learn("flat-0.5", groups=("gait",), workers=1, max_rollouts=12, rollout_duration=3.0,
                out=tmp_path / "run", progress=False, rollout=timed_rollout)
    assert {r["sim_time_s"] for r in rows(tmp_path / "run")} == {3.0}        # the learning's rollouts
    assert res.summary["baseline_terms"]["duration"] == 7.0                  # flat-0.5's own 7 s
    assert res.summary["learned_terms"]["duration"] == 7.0
    assert (res.summary["rollout_duration"], res.summary["heldout_duration"]) == (3.0, 7.0)
    # and a resumed run keeps both (the checkpoint holds the scenario as given)
    ck = json.loads((tmp_path / "run" / "checkpoint.json").read_text())
    assert ck["scenario"]["duration"] == 7.0 and ck["config"]["rollout_duration"] == 3.0


@pytest.mark.parametrize("value", [0.0, -5.0, math.inf, math.nan])
def test_a_robot_time_budget_that_is_not_a_positive_time_is_refused(value, tmp_path):
    with pytest.raises(ValueError, match="max_robot_time"):
        learn("flat-0.5", workers=1, max_robot_time=value, out=tmp_path / "run", progress=False,
              rollout=timed_rollout)
    assert not (tmp_path / "run" / "rollouts.jsonl").exists()


def duration_rollout(scenario, params, seed, policy_cost=math.inf, weights=None):
    """timed_rollout whose CoT grows with the rollout's duration (0.01 per simulated second), as a real
    trot's does not exactly but may: a comparison at another duration shows up in the CoT."""
    r = timed_rollout(scenario, params, seed, policy_cost, weights)
    return {**r, "cot_mech": r["cot_mech"] + 0.01 * scenario.duration}


def test_further_evaluation_terrains_measure_at_the_held_out_comparisons_duration(tmp_path):
    """learn --evaluate tightens summary.json's held-out estimate, so it must run the same rollouts: the
    scenario's own duration (15 s on cobblestones-0.5), not a shortened learning's 3 s. Catches
    evaluate_on_terrains using the learning's rollout scenario. The stand-in's cost ignores the terrain,
    so the baseline's CoT on any terrain equals its held-out CoT exactly when the durations agree."""
    from hyq_cosim.tuning.run import evaluate_on_terrains
    res = learn("cobblestones-0.5", groups=("gait",), workers=1, max_rollouts=14, rollout_duration=3.0,
                heldout_terrains=2, out=tmp_path / "run", progress=False, rollout=duration_rollout)
    assert res.summary["heldout_duration"] == 15.0
    ev = evaluate_on_terrains(tmp_path / "run", terrains=2, workers=1, rollout=duration_rollout)
    assert ev["baseline_cot"] == pytest.approx(res.summary["baseline_cot"], rel=1e-12)
    assert ev["learned_cot"] == pytest.approx(res.summary["learned_cot"], rel=1e-12)


def plant_timed_rollout(scenario, params, seed, policy_cost=math.inf, weights=None, plant=None):
    """timed_rollout on a plant (the stand-in ignores which one): each plant's rollout lasts the duration."""
    return timed_rollout(scenario, params, seed, policy_cost, weights)


def test_a_robust_learnings_robot_time_budget_counts_every_plants_rollout(tmp_path):
    """On a plant set a candidate's rollout runs on every plant, and its sim_time_s (what the budget
    spends) is their sum: 2 x 7 s here. Catches a budget check that assumes one plant's 7 s per rollout
    and so starts an update that ends past the budget (it would end at 308 s of 300)."""
    budget = 300.0
    res = learn("flat-0.5", groups=("gait",), workers=1, max_rollouts=500, max_robot_time=budget,
                plants=["nominal", "robot-like"], out=tmp_path / "run", progress=False, rollout=plant_timed_rollout)
    spent = sum(r["sim_time_s"] for r in rows(tmp_path / "run"))
    assert all(r["sim_time_s"] == 14.0 for r in rows(tmp_path / "run"))
    assert spent == pytest.approx(res.summary["exploration_time_s"]) and spent <= budget
    assert spent + 3 * 14.0 > budget and not res.summary["converged"]      # the budget ended it


@pytest.mark.parametrize("budget, warned", [(60.0, True), (70.0, False)])
def test_a_robot_time_budget_below_the_first_update_is_said_before_the_run(budget, warned, tmp_path, caplog):
    """The first update runs whole (1 + 8 + 1 rollouts of 7 s on flat-0.5: 70 s), so a smaller budget ends
    past itself: said before the first rollout, not only visible afterwards in exploration_time_s.
    Catches a silent overshoot, and a warning for a budget that fits."""
    with caplog.at_level("INFO", logger="hyq_cosim.tuning.run"):
        res = learn("flat-0.5", groups=("gait",), workers=1, max_rollouts=500, max_robot_time=budget,
                    out=tmp_path / "run", progress=False, rollout=timed_rollout)
    messages = [r.getMessage() for r in caplog.records]
    said = [k for k, m in enumerate(messages) if "max_robot_time" in m]
    assert bool(said) == warned
    assert res.summary["exploration_time_s"] == 70.0           # the first update, whole, and nothing more
    if warned:                                                 # before the first update's log line
        first_update = next(k for k, m in enumerate(messages) if m.startswith("update "))
        assert "70 s of robot time" in messages[said[0]] and said[0] < first_update


def test_the_progress_bar_of_a_robot_time_budget_counts_robot_time(tmp_path, capsys):
    """With a robot-time budget the bar's total is that budget, not the rollout count that never binds
    (study efficiency's 10000 rollouts showed as 0/10000 and an ETA of hours)."""
    learn("flat-0.5", groups=("gait",), workers=1, max_rollouts=10_000, max_robot_time=100.0,
          out=tmp_path / "run", progress=True, rollout=timed_rollout)
    err = capsys.readouterr().err
    assert "/100" in err and "s of robot time" in err and "/10000" not in err


@pytest.mark.parametrize("algorithm", ["pi2", "cma-es"])
def test_a_budget_that_holds_only_the_start_policys_evaluation_says_no_update_runs(algorithm, tmp_path, caplog):
    """max_rollouts = 1 on flat ground (one validation terrain) evaluates the start policy and stops. The
    warning said "the run does its first update whole, 10 rollouts" (a new user's finding): it now says
    what happens, and the run does it (1 rollout, no update, the start kept)."""
    with caplog.at_level("WARNING", logger="hyq_cosim.tuning.run"):
        res = learn("flat-0.5", algorithm=algorithm, groups=("gait",), workers=1, max_rollouts=1,
                    out=tmp_path / "run", progress=False, rollout=timed_rollout)
    messages = " ".join(r.getMessage() for r in caplog.records)
    assert "no update runs" in messages and "first update whole" not in messages
    assert len(rows(tmp_path / "run")) == 1 and res.summary["updates"] == 0


@pytest.mark.parametrize("algorithm", ["pi2", "cma-es"])
def test_a_budget_below_the_first_update_is_said_before_the_run_for_every_algorithm(algorithm, tmp_path, caplog):
    """max_rollouts = 3 on flat ground: the first update runs whole, 1 + 8 + 1 = 10 rollouts, with PI² and with
    CMA-ES (its first generation, 8 samples). Catches the warning said for PI² only: CMA-ES ran 10 rollouts
    against a budget of 3 in silence (a new user's finding)."""
    with caplog.at_level("WARNING", logger="hyq_cosim.tuning.run"):
        res = learn("flat-0.5", algorithm=algorithm, groups=("gait",), workers=1, max_rollouts=3,
                    out=tmp_path / "run", progress=False, rollout=timed_rollout)
    messages = " ".join(r.getMessage() for r in caplog.records)
    assert "max_rollouts = 3 is less than one update: the run does its first update whole, 10 rollouts" in messages
    assert len(rows(tmp_path / "run")) == 10 and res.summary["updates"] == 1


def test_resuming_a_finished_run_says_that_nothing_is_learned_again(tmp_path, caplog, monkeypatch):
    """``learn --resume RUN`` on a finished run printed the same summary as if it had continued (a new
    user's finding: was the budget raised? did it learn on?). It says the run had finished and that a larger
    budget is a new run, and it runs no rollout."""
    from hyq_cosim.tuning.run import resume
    learn("flat-0.5", groups=("gait",), workers=1, max_rollouts=10, out=tmp_path / "run", progress=False,
          rollout=timed_rollout)
    before = len(rows(tmp_path / "run"))
    written = {f: (tmp_path / "run" / f).read_bytes() for f in ("summary.json", "learned_params.toml")}
    import hyq_cosim.tuning.run as run_module

    def no_runner(*args, **kwargs):
        pytest.fail("resuming a finished run started rollout workers (its held-out comparison ran again)")
    monkeypatch.setattr(run_module, "RolloutRunner", no_runner)
    with caplog.at_level("WARNING", logger="hyq_cosim.tuning.run"):
        res = resume(tmp_path / "run", workers=1, progress=False, rollout=timed_rollout)
    messages = " ".join(r.getMessage() for r in caplog.records)
    assert "the run had finished (10 rollouts, 1 update); nothing is learned again" in messages
    assert "--max-rollouts N" in messages
    assert len(rows(tmp_path / "run")) == before and res.summary["rollouts"] == 10
    assert {f: (tmp_path / "run" / f).read_bytes() for f in written} == written      # nothing rewritten
    assert res.summary == json.loads(written["summary.json"]) and len(res.history) == 2
    from hyq_cosim.rundir import RunLock
    with RunLock(tmp_path / "run"):                  # the lock was given back
        pass


def test_a_new_learning_into_a_directory_where_one_is_running_names_the_running_process(tmp_path):
    """``learn --out DIR`` while another learning writes into DIR said "already holds a learning run; resume
    it" — and that resume would be refused as well, the directory being in use. It names the process now;
    an idle finished or interrupted run is still offered for resuming, with the command."""
    import os

    from hyq_cosim.rundir import RunDirError, RunLock
    learn("flat-0.5", groups=("gait",), workers=1, max_rollouts=10, out=tmp_path / "run", progress=False,
          rollout=timed_rollout)
    with RunLock(tmp_path / "run"):            # as a learning under way holds it
        with pytest.raises(RunDirError, match=f"in use by pid {os.getpid()}"):
            learn("flat-0.5", groups=("gait",), workers=1, max_rollouts=10, out=tmp_path / "run", progress=False,
                  rollout=timed_rollout)
    with pytest.raises(RunDirError, match=r"resume it \(python -m hyq_cosim.learn --resume .*run\)"):
        learn("flat-0.5", groups=("gait",), workers=1, max_rollouts=10, out=tmp_path / "run", progress=False,
              rollout=timed_rollout)


@pytest.mark.parametrize("driver", ["repeats", "library"])
def test_learning_many_times_with_one_budget_says_its_warning_once(driver, tmp_path, caplog):
    """learn --repeat K and a library build check every learning's options before the first one and then
    learn each: the budget warning came 2K times for one option (a new user's finding). Once is enough."""
    from hyq_cosim.tuning.library import build_library
    from hyq_cosim.tuning.repeat import learn_repeats
    kw = dict(workers=1, progress=False, rollout=timed_rollout, groups=("gait",), max_rollouts=3)
    with caplog.at_level("WARNING", logger="hyq_cosim.tuning.run"):
        if driver == "repeats":
            learn_repeats("flat-0.5", repeats=3, out=tmp_path / "rep", evaluation_terrains=0, **kw)
        else:
            build_library({"flat": (0.3, 0.5, 0.7)}, out=tmp_path / "lib.json", **kw)
    said = [r.getMessage() for r in caplog.records if "is less than one update" in r.getMessage()]
    assert len(said) == 1, said
    # and a learning after them warns again (the once is for one call, not for the process)
    with caplog.at_level("WARNING", logger="hyq_cosim.tuning.run"):
        caplog.clear()
        learn("flat-0.5", out=tmp_path / "single", **kw)
    assert sum("is less than one update" in r.getMessage() for r in caplog.records) == 1

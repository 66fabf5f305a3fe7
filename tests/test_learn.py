"""python -m hyq_cosim.learn: artefacts, improvement, resume after a kill, failures, bad input."""
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import hyq_cosim.commands.learn as learn_module
from hyq_cosim.commands.learn import main

SMOKE = ["--rollout-duration", "3.5", "--heldout-duration", "3.5", "--max-rollouts", "14", "--groups", "gait", "--seed", "3"]
# the smoke run learns the gait only: no impedance profile figure (tests/test_learning_figures.py)
ARTEFACTS = ("config.json", "rollouts.jsonl", "checkpoint.json", "learned_params.toml", "learning_curve.png",
             "gait_parameters.png", "summary.json")
SUMMARY_KEYS = ("scenario", "algorithm", "rollouts", "updates", "exploration_time_s", "wall_s", "baseline_cot",
                "learned_cot", "cot_improvement", "baseline_cost", "learned_cost", "converged")


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("learn") / "run"
    assert main(SMOKE + ["--workers", "1", "--out", str(out)]) == 0
    return out


def test_smoke_run_improves_the_policy_and_writes_every_artefact(smoke_run):
    """Catches an update that ignores or inverts the costs (PI2's weights favour the cheap samples, so each
    new policy costs less than its update's samples on average; a random walk or a flipped sign does not),
    a summary that reports another rollout than the learned policy's, and a CoT improvement computed
    from the wrong pair of runs."""
    for name in ARTEFACTS:
        assert (smoke_run / name).exists(), name
    assert not (smoke_run / "impedance_profile.png").exists(), "a flat profile of a group not learned"
    summary = json.loads((smoke_run / "summary.json").read_text())
    for key in SUMMARY_KEYS:
        assert key in summary, key
    for name in ("step_height", "step_length", "step_frequency", "duty_factor"):
        assert name in summary["learned_gait"]
    assert summary["learned_cost"] < summary["baseline_cost"]
    assert summary["rollouts"] >= 14
    log = [json.loads(line) for line in (smoke_run / "rollouts.jsonl").read_text().splitlines()]
    assert len(log) == summary["rollouts"]
    assert {"params", "terms", "status", "seed", "cost"} <= set(log[0])
    policies = [r for r in log if r["kind"] == "policy"]
    assert policies[0] is log[0] and summary["baseline_cost"] == log[0]["cost"]
    assert summary["learned_cost"] == policies[-1]["cost"] and summary["learned_params"] == policies[-1]["params"]
    assert summary["cot_improvement"] == pytest.approx(1 - summary["learned_cot"] / summary["baseline_cot"])
    assert summary["updates"] == len(policies) - 1 >= 2
    for policy in policies[1:]:
        samples = [r["cost"] for r in log if r["kind"] == "exploration" and r["update"] == policy["update"]]
        assert samples and policy["cost"] < np.mean(samples), (policy["update"], policy["cost"], samples)
    # regression guard, not a reference: measured 12.5 % lower cost (8.59 -> 7.51) after 3 updates
    assert summary["learned_cost"] < 0.95 * summary["baseline_cost"]
    # the learned parameters are a file simulate accepts
    from hyq_cosim.cosim.scenario import load_params
    p = load_params(smoke_run / "learned_params.toml")
    assert np.allclose(list(summary["learned_params"].values()), p)


def test_killed_run_resumes_and_matches_an_uninterrupted_run(smoke_run, tmp_path):
    out = tmp_path / "killed"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}    # what this process imports
    proc = subprocess.Popen([sys.executable, "-m", "hyq_cosim.learn", *SMOKE, "--workers", "2", "--out", str(out)],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:   # kill it mid-run, after its second checkpoint
        ck = out / "checkpoint.json"
        if ck.exists():
            try:
                if len(json.loads(ck.read_text())["history"]) >= 2:
                    break
            except (ValueError, KeyError):
                pass
        time.sleep(0.2)
    workers = children_of(proc.pid)
    assert workers, "the run should have started its pool workers"
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=300) == 130                     # the exit code says: interrupted
    assert "interrupted" in proc.stderr.read()
    assert not (out / "summary.json").exists()
    gone_by = time.monotonic() + 30            # the command has exited: its workers follow within moments
    while [pid for pid in workers if alive(pid)] and time.monotonic() < gone_by:
        time.sleep(0.1)
    assert not [pid for pid in workers if alive(pid)], "pool workers outlived the killed command"
    json.loads((out / "checkpoint.json").read_text())        # the last checkpoint is intact
    assert main(["--resume", str(out)]) == 0
    a = json.loads((smoke_run / "summary.json").read_text())
    b = json.loads((out / "summary.json").read_text())
    assert b["learned_params"] == a["learned_params"]     # same seed: same rollouts, with 1 or 2 workers
    assert b["learned_cost"] == a["learned_cost"] and b["rollouts"] == a["rollouts"]


def children_of(pid: int) -> list[int]:
    kids = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        kids += [int(c) for c in (task / "children").read_text().split()]
    return kids


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except FileNotFoundError:
        return False


def test_failing_rollouts_are_retried_once_then_recorded_and_learning_goes_on(monkeypatch, tmp_path):
    calls = []

    def fake_evaluate(scenario, params, seed, policy_cost=math.inf, weights=None):
        calls.append(seed)
        if seed % 5 == 0:
            raise_like = {"status": "error: RuntimeError: solver exploded", "cost": math.nan, "terms": {},
                          "seed": seed, "sim_time_s": 0.0, "wall_s": 0.0, "cot_mech": math.nan,
                          "cot_hydraulic": math.nan, "mean_speed_mps": math.nan}
            return raise_like
        x = np.asarray(params)[:4]
        cost = float(np.sum((x - [0.05, 0.15, 1.6, 0.55]) ** 2 / [0.01, 0.01, 0.1, 0.01]))
        return {"status": "ok", "cost": cost, "terms": {"total": cost}, "seed": seed, "sim_time_s": 7.0,
                "wall_s": 0.0, "cot_mech": 0.2 + cost, "cot_hydraulic": 1.0, "mean_speed_mps": 0.5}

    monkeypatch.setattr(learn_module, "evaluate_rollout", fake_evaluate)
    out = tmp_path / "fake"
    assert main(["--groups", "gait", "--workers", "1", "--max-rollouts", "40", "--seed", "5", "--out", str(out)]) == 0
    log = [json.loads(line) for line in (out / "rollouts.jsonl").read_text().splitlines()]
    failed = [r for r in log if r["status"].startswith("error")]
    assert failed and all(r.get("retried") for r in failed)          # each retried once, then recorded
    failing_seeds = {r["seed"] for r in failed}
    assert all(calls.count(s) == 2 for s in failing_seeds)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["rollouts"] >= 40 or summary["converged"]        # learning went on past the failures


@pytest.mark.parametrize("args, message", [
    (["--algorithm", "sgd"], "pi2, pi2-cma, cma-es"),
    (["--groups", "gait,legs"], "subset of gait, impedance, trunk"),
    (["--init", "zero"], "baseline or random"),
    (["--scenario", "moon-0.1"], "shipped: cobblestones-0.3"),
    (["--workers", "0"], "at least 1"),
    (["--rollout-duration", "1.5"], "discarded acceleration phase"),
    (["--convergence-window", "0"], "convergence_window = 0"),
    (["--evaluate", "/nonexistent-run"], "no summary.json there"),
])
def test_bad_input_is_refused_before_any_rollout(args, message, capsys, tmp_path, monkeypatch):
    """Catches input checked only after the pool started or a rollout ran (minutes of work before the
    error): starting a pool or a rollout here fails the test, whatever the machine's speed."""
    import hyq_cosim.tuning.run as tuning_run
    started = []

    class NoPool:
        def __init__(self, *args, **kwargs):
            started.append("pool")
            raise AssertionError("a rollout pool was started before the input was checked")

    def no_rollout(*args, **kwargs):
        started.append("rollout")
        raise AssertionError("a rollout ran before the input was checked")

    monkeypatch.setattr(tuning_run, "RolloutRunner", NoPool)
    monkeypatch.setattr(learn_module, "evaluate_rollout", no_rollout)
    out = tmp_path / "x"
    assert main(args + ["--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert started == [] and not (out / "rollouts.jsonl").exists()


def test_resume_without_a_checkpoint_and_reuse_of_a_run_directory_are_refused(smoke_run, tmp_path, capsys):
    assert main(["--resume", str(tmp_path)]) == 2
    assert "no checkpoint.json" in capsys.readouterr().err
    assert main(SMOKE + ["--out", str(smoke_run)]) == 2
    assert "already holds a learning run" in capsys.readouterr().err


def test_rollouts_on_a_dask_cluster_match_the_local_run(smoke_run, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        out = tmp_path / "dask"
        assert main(SMOKE + ["--scheduler", cluster.scheduler_address, "--out", str(out)]) == 0
    a = json.loads((smoke_run / "summary.json").read_text())
    b = json.loads((out / "summary.json").read_text())
    assert b["learned_params"] == a["learned_params"]


def quadratic_rollout(scenario, params, seed, policy_cost=math.inf, weights=None):
    """An analytic stand-in for the co-simulation: the loop's mechanics in milliseconds."""
    x = np.asarray(params)[:4]
    cost = float(np.sum((x - [0.05, 0.15, 1.6, 0.55]) ** 2 / [0.01, 0.01, 0.1, 0.01]))
    return {"status": "ok", "cost": cost, "terms": {"total": cost}, "seed": seed, "sim_time_s": 7.0,
            "wall_s": 0.0, "cot_mech": 0.2 + cost, "cot_hydraulic": 1.0, "mean_speed_mps": 0.5}


@pytest.mark.parametrize("algorithm", ["pi2", "pi2-cma", "cma-es"])
def test_every_algorithm_runs_through_the_command(algorithm, monkeypatch, tmp_path):
    monkeypatch.setattr(learn_module, "evaluate_rollout", quadratic_rollout)
    out = tmp_path / algorithm
    assert main(["--algorithm", algorithm, "--groups", "gait", "--workers", "1", "--max-rollouts", "60",
                 "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["algorithm"] == algorithm
    assert summary["learned_cost"] < 0.5 * summary["baseline_cost"]


def test_auto_learns_flat_ground_with_the_seeds_pi2_and_stones_with_cma_es_on_one_validation_terrain():
    """The default algorithm (docs/learning.md, "The default on stochastic ground"): PI² on flat ground (the
    committed flat learnings unchanged), CMA-ES with one validation terrain on stones, PI² wherever an
    option asks for its machinery; an explicit choice wins. Catches the default left on PI² for stones,
    where it gained less than the seed's 14 % over learning seeds (docs/study/regenerated/repeats-*)."""
    from hyq_cosim.cosim.scenario import load_scenario
    from hyq_cosim.tuning.run import auto_algorithm
    flat, stones = load_scenario("flat-0.5"), load_scenario("cobblestones-0.5")
    assert auto_algorithm(flat) == ("pi2", None)
    assert auto_algorithm(stones) == ("cma-es", 1)
    assert auto_algorithm(stones, validation_terrains=3) == ("cma-es", 3)
    assert auto_algorithm(stones, elite_handling="reevaluate") == ("pi2", None)
    assert auto_algorithm(stones, reject_falls=True) == ("pi2", None)
    assert auto_algorithm(stones, plants=["robot-like"]) == ("pi2", None)
    assert auto_algorithm(stones, "pi2-cma") == ("pi2-cma", None)
    from hyq_cosim import learn as api_learn
    with pytest.raises(ValueError, match=r"algorithm = 'sgd': use auto or one of pi2, pi2-cma, cma-es"):
        api_learn("cobblestones-0.5", algorithm="sgd")

"""The public API (hyq_cosim.simulate / learn / resume) and the defects found when it was tried from outside."""
import json
import math
import re
from types import SimpleNamespace

import numpy as np
import pytest

import hyq_cosim
from hyq_cosim.cosim import master
from hyq_cosim.robot.spec import FailureCriteria, FailureMonitor, RunStatus

# docs/api.md's examples are run (as saved scripts) and checked in tests/test_docs_scripts.py


def test_the_api_names_are_functions_not_the_command_modules():
    for name in ("simulate", "learn", "resume", "load_scenario"):
        assert callable(getattr(hyq_cosim, name)) and not isinstance(getattr(hyq_cosim, name), type(hyq_cosim))


def state(q=None, z=0.6, pitch=0.0, roll=0.0, feet=None, contact=(1, 1, 1, 1)):
    from hyq_cosim.robot.description import HOME_POSE
    return SimpleNamespace(base_position=np.array([0.0, 0.0, z]), base_euler=np.array([0.0, pitch, roll]),
                           joint_angles=HOME_POSE.copy() if q is None else q,
                           foot_positions_world=np.zeros((4, 3)) if feet is None else feet,
                           in_contact=np.array(contact, float))


def test_the_failure_monitor_catches_falls_damage_and_slip(hyq):
    m = FailureMonitor(hyq)
    assert m.check(state(), 0.0) is None
    assert m.check(state(z=0.25), 0.0)[0] is RunStatus.FELL
    assert m.check(state(z=0.35), 0.1)[0] is RunStatus.FELL          # height above the terrain under it
    assert m.check(state(roll=math.radians(41)), 0.0)[0] is RunStatus.FELL
    # a hip 0.07 rad past its range (reported "ok" before): damage
    q = state().joint_angles.copy()
    q[3] = hyq.joint_lower[3] - 0.07
    status, cause = m.check(state(q=q), 0.0)
    assert status is RunStatus.FAILED and "rf_haa_joint" in cause
    q = state().joint_angles.copy()
    q[3] = hyq.joint_lower[3] - 0.01                                  # inside the stop's compliance: fine
    assert m.check(state(q=q), 0.0) is None
    # a knee on the wrong side (front KFE > 0), even if a URDF range allowed it
    loose = FailureMonitor(hyq, FailureCriteria(joint_range_margin=10.0))
    q = state().joint_angles.copy()
    q[2] = 0.3
    status, cause = loose.check(state(q=q), 0.0)
    assert status is RunStatus.FAILED and "LF knee flipped" in cause
    # a foot sliding 6 cm during one stance; lifting it resets the anchor
    m.reset()
    assert m.check(state(), 0.0) is None
    feet = np.zeros((4, 3))
    feet[1, 0] = 0.04
    assert m.check(state(feet=feet), 0.0) is None
    feet[1, 0] = 0.06
    status, cause = m.check(state(feet=feet), 0.0)
    assert status is RunStatus.FAILED and "RF foot slipped" in cause
    m.reset()
    m.check(state(contact=(1, 0, 1, 1)), 0.0)
    assert m.check(state(feet=feet), 0.0) is None                     # a new stance starts at 6 cm


def test_a_component_error_is_not_a_fall_and_a_failure_at_t0_still_gives_a_result(monkeypatch, tmp_path):
    from actuators.sets import ActuatorSet

    def broken(self, q, qd):
        raise hyq_cosim.cosim.master.ActuatorError("valve board unreachable")
    monkeypatch.setattr(ActuatorSet, "step", broken)
    monkeypatch.setattr(master, "NATIVE_LOOP", False)     # the fault goes into a Python loop method; the C loop's: test_native_loop.py
    result = hyq_cosim.simulate("flat-0.5", duration=1.0)
    assert result.status is RunStatus.ERROR and result.summary["fell"] is False
    assert "valve board unreachable" in result.cause
    assert result.recording.size == 0
    paths = result.write(tmp_path / "out")                  # was an IndexError hiding the real error
    assert [p.name for p in paths] == ["summary.json"]
    from hyq_cosim.tuning.evaluate import evaluate_rollout
    r = evaluate_rollout(hyq_cosim.load_scenario("flat-0.5").with_overrides(duration=2.5),
                         hyq_cosim.load_scenario("flat-0.5").baseline, 1)
    assert r["status"].startswith("error") and math.isnan(r["cost"])   # no phi_fail: retried, then scored


def test_the_compiled_controllers_error_code_ends_the_run_instead_of_raising(monkeypatch):
    from controllers.codegen import CompiledRCF

    def failing(self, check=True):
        raise RuntimeError("compiled RCF returned an error")
    monkeypatch.setattr(CompiledRCF, "evaluate", failing)
    monkeypatch.setattr(master, "NATIVE_LOOP", False)     # the fault goes into a Python loop method; the C loop's: test_native_loop.py
    result = hyq_cosim.simulate("flat-0.5", duration=0.5)
    assert result.status is RunStatus.ERROR and result.cause.startswith("controller:")


def test_figures_never_switch_the_callers_matplotlib_backend(tmp_path):
    import matplotlib
    matplotlib.use("pdf")
    try:
        result = hyq_cosim.simulate("flat-0.5", duration=1.0)
        assert result.figures(tmp_path)
        assert matplotlib.get_backend() == "pdf"
    finally:
        matplotlib.use("agg")


def test_a_partial_params_file_takes_the_rest_from_the_scenarios_baseline(tmp_path):
    s = hyq_cosim.load_scenario("cobblestones-0.5")
    path = tmp_path / "gait.toml"
    path.write_text("[params]\nstep_height = 0.09\n")
    p = hyq_cosim.load_params(path, base=s.baseline)
    assert p[0] == 0.09 and np.array_equal(p[1:], s.baseline[1:])
    result = hyq_cosim.simulate(s, params=path, duration=0.2)
    assert result.summary["params"]["kp_roll"] == s.baseline[hyq_cosim.Params.index("kp_roll")]
    assert result.summary["params"]["step_height"] == 0.09


@pytest.mark.parametrize("text, message", [
    ("[params]\nstep_height = 'high'\n", "step_height = 'high' must be a finite number"),
    ("[params]\nstep_heigth = 0.1\n", "unknown learning variable 'step_heigth'"),
    ("[params]\nduty_factor = true\n", "duty_factor = True must be a finite number"),
])
def test_bad_params_files_name_the_variable(tmp_path, text, message):
    path = tmp_path / "p.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=re.escape(message)):
        hyq_cosim.simulate("flat-0.5", params=path)


def test_an_out_directory_that_is_a_file_is_a_clear_error(tmp_path, capsys):
    from hyq_cosim.commands.simulate import main
    f = tmp_path / "taken"
    f.write_text("x")
    assert main(["--duration", "0.5", "--out", str(f)]) == 2
    assert "is an existing file" in capsys.readouterr().err
    with pytest.raises(ValueError, match="is an existing file"):
        hyq_cosim.learn("flat-0.5", out=f, max_rollouts=1, progress=False)


def test_the_controller_is_compiled_once_per_process_not_per_rollout(monkeypatch):
    import hyq_cosim.cosim.controller as ctl
    hyq_cosim.simulate("flat-0.5", duration=0.1)             # built (or found built) once
    calls = []
    monkeypatch.setattr(ctl, "generate_c", lambda *a, **k: calls.append(a) or (_ for _ in ()).throw(AssertionError))
    hyq_cosim.simulate("flat-0.5", duration=0.1)
    hyq_cosim.simulate("flat-0.2", duration=0.1)
    assert calls == []


QUADRATIC_OPT = np.array([0.05, 0.15, 1.6, 0.55])


def quadratic_rollout(scenario, params, seed, policy_cost=math.inf, weights=None):
    x = np.asarray(params)[:4]
    cost = float(np.sum((x - QUADRATIC_OPT) ** 2 / [0.01, 0.01, 0.1, 0.01]))
    return {"status": "ok", "cost": cost, "terms": {"total": cost}, "seed": seed, "sim_time_s": 7.0,
            "wall_s": 0.0, "cot_mech": 0.2 + cost, "cot_hydraulic": 1.0, "mean_speed_mps": 0.5}


def _learn_interrupted_at_rollout_12(out, kw):
    """The learning of ``kw`` on flat-0.5, interrupted (KeyboardInterrupt) in its 12th rollout."""
    calls = {"n": 0}

    def interrupting(*args):
        calls["n"] += 1
        if calls["n"] == 12:
            raise KeyboardInterrupt
        return quadratic_rollout(*args)
    with pytest.raises(KeyboardInterrupt):
        hyq_cosim.learn("flat-0.5", max_rollouts=30, out=out, **{**kw, "rollout": interrupting})


@pytest.mark.parametrize("algorithm, overlap", [("pi2", True), ("pi2", False), ("pi2-cma", True), ("cma-es", True)])
def test_an_interrupted_learning_resumes_to_the_identical_result(algorithm, overlap, tmp_path):
    kw = dict(algorithm=algorithm, groups=["gait"], workers=1, progress=False, rollout=quadratic_rollout,
              overlap=overlap)
    whole = hyq_cosim.learn("flat-0.5", max_rollouts=30, out=tmp_path / "whole", **kw)
    _learn_interrupted_at_rollout_12(tmp_path / "cut", kw)
    ck = json.loads((tmp_path / "cut" / "checkpoint.json").read_text())
    assert ck["format"] == "hyq-cosim learning checkpoint" and ck["version"] == 2
    again = hyq_cosim.resume(tmp_path / "cut", workers=1, progress=False, rollout=quadratic_rollout)
    assert again.summary["learned_params"] == whole.summary["learned_params"]
    assert again.summary["rollouts"] == whole.summary["rollouts"]
    log = (tmp_path / "cut" / "rollouts.jsonl").read_text().splitlines()
    assert [json.loads(x)["rollout"] for x in log] == list(range(again.summary["rollouts"]))


def test_a_checkpoint_of_18_variables_resumes_to_the_result_it_would_have_had(tmp_path):
    """Version 1 (before the stance group was appended, windows of 5): resumed with the stance variables at
    their default; the result equals the uninterrupted run's."""
    kw = dict(groups=["gait"], workers=1, progress=False, rollout=quadratic_rollout)
    whole = hyq_cosim.learn("flat-0.5", max_rollouts=30, out=tmp_path / "whole", **kw)
    _learn_interrupted_at_rollout_12(tmp_path / "cut", kw)
    path = tmp_path / "cut" / "checkpoint.json"
    ck = json.loads(path.read_text())
    ck["version"], ck["fixed"] = 1, ck["fixed"][:18]
    ck["history"] = [{**e, "mean": e["mean"][:18]} for e in ck["history"]]
    del ck["config"]["convergence_window"]
    path.write_text(json.dumps(ck))
    again = hyq_cosim.resume(tmp_path / "cut", workers=1, progress=False, rollout=quadratic_rollout)
    assert again.summary["learned_params"] == whole.summary["learned_params"]
    assert json.loads(path.read_text())["version"] == 2
    ck["fixed"] = ck["fixed"][:17]
    path.write_text(json.dumps(ck))
    with pytest.raises(hyq_cosim.CheckpointError, match="expected 18"):
        hyq_cosim.resume(tmp_path / "cut", workers=1, progress=False, rollout=quadratic_rollout)


@pytest.mark.parametrize("content, message", [
    ("{not json", "not valid JSON"),
    ('{"format": "something else"}', "not a hyq-cosim learning checkpoint"),
    ('{"format": "hyq-cosim learning checkpoint", "version": 99}', "checkpoint version 99"),
    ('{"format": "hyq-cosim learning checkpoint", "version": 1, "config": {}}', "incomplete or malformed"),
    ('{"format": "hyq-cosim learning checkpoint", "version": 2, "config": {}}', "incomplete or malformed"),
])
def test_a_corrupt_or_foreign_checkpoint_is_a_clear_error(tmp_path, content, message):
    (tmp_path / "checkpoint.json").write_text(content)
    with pytest.raises(hyq_cosim.CheckpointError, match=message):
        hyq_cosim.resume(tmp_path, progress=False)


def test_learned_params_have_a_named_view():
    p = hyq_cosim.Params(hyq_cosim.load_scenario("flat-0.5").baseline.copy())
    assert p.step_frequency == p.values[2] and p.duty_factor == p.values[3]
    p.duty_factor = 0.6
    assert p.values[3] == 0.6
    with pytest.raises(AttributeError):
        p.stride_frequency


def test_the_learned_gait_is_kept_speed_consistent(tmp_path):
    """The admissible region's speed constraint: a sampled gait whose nominal speed Ls f / D is outside
    [1.0, 1.2] v* runs with its step length projected onto the boundary (None: the seed's literal set-up)."""
    from hyq_cosim.tuning.run import LearnConfig, LearningRun
    s = hyq_cosim.load_scenario("flat-0.5")
    run = LearningRun(s, LearnConfig(groups=("gait",)), tmp_path)
    x = run.opt.mean.copy()
    names = ("step_height", "step_length", "step_frequency", "duty_factor")
    x[names.index("step_length")], x[names.index("step_frequency")], x[names.index("duty_factor")] = 0.10, 1.6, 0.6
    p = hyq_cosim.Params(run.full(x))
    assert p.step_length * p.step_frequency / p.duty_factor == pytest.approx(1.0 * 0.5)   # raised to v*
    x[names.index("step_length")] = 0.30
    p = hyq_cosim.Params(run.full(x))
    assert p.step_length * p.step_frequency / p.duty_factor == pytest.approx(1.2 * 0.5)   # lowered to 1.2 v*
    # at 0.8 m/s a slow trot needs more than the longest admissible step: the frequency makes up the rest
    fast = LearningRun(hyq_cosim.load_scenario("flat-0.8"), LearnConfig(groups=("gait",)), tmp_path)
    x[names.index("step_length")], x[names.index("step_frequency")], x[names.index("duty_factor")] = 0.30, 1.5, 0.6
    p = hyq_cosim.Params(fast.full(x))
    assert p.step_length == 0.30 and p.step_frequency == pytest.approx(0.8 * 0.6 / 0.30)
    assert p.step_length * p.step_frequency / p.duty_factor == pytest.approx(0.8)
    literal = LearningRun(s, LearnConfig(groups=("gait",), nominal_speed_ratio=None), tmp_path)
    assert hyq_cosim.Params(literal.full(x)).step_length == 0.30
    with pytest.raises(ValueError, match="nominal_speed_ratio"):
        LearnConfig(nominal_speed_ratio=(1.2, 1.0))


def noisy_quadratic_rollout(scenario, params, seed, policy_cost=math.inf, weights=None):
    """The quadratic plus a terrain's own difficulty (the same for every policy on that terrain)."""
    r = quadratic_rollout(scenario, params, seed, policy_cost, weights)
    luck = 0.05 * ((seed * 7919) % 11) / 10
    return {**r, "cot_mech": r["cot_mech"] + luck}


def test_a_finished_stochastic_run_is_evaluated_on_further_terrains(tmp_path):
    from hyq_cosim.tuning.run import evaluate_on_terrains
    kw = dict(groups=["gait"], workers=1, progress=False, rollout=noisy_quadratic_rollout)
    run = hyq_cosim.learn("cobblestones-0.5", max_rollouts=24, out=tmp_path / "c05", **kw)
    ev = evaluate_on_terrains(tmp_path / "c05", terrains=6, first_seed=123, workers=1, rollout=noisy_quadratic_rollout)
    assert ev["terrain_seeds"] == list(range(123, 129))
    per = [1 - t["learned_cot"] / t["baseline_cot"] for t in ev["per_terrain"]]
    assert ev["cot_improvement_stderr"] == pytest.approx(np.std(per, ddof=1) / math.sqrt(6))
    base = [t["baseline_cot"] for t in ev["per_terrain"]]
    assert ev["baseline_cot"] == pytest.approx(np.mean(base))
    # the learned policy is the run's: its noise-free part is the same on every terrain
    learned = [t["learned_cot"] - 0.05 * ((t["seed"] * 7919) % 11) / 10 for t in ev["per_terrain"]]
    assert np.ptp(learned) < 1e-12
    assert learned[0] == pytest.approx(quadratic_rollout(None, run.params.values, 0)["cot_mech"], abs=1e-12)
    # stochastic ground: the run tested convergence on windows of 10, and a resume keeps them
    from hyq_cosim.tuning.run import LearningRun
    assert LearningRun.load(tmp_path / "c05").opt.convergence.window == 10
    assert json.loads((tmp_path / "c05" / "evaluation-123-6.json").read_text())["cot_improvement"] == ev["cot_improvement"]
    flat = hyq_cosim.learn("flat-0.5", max_rollouts=8, out=tmp_path / "f05", **kw)
    with pytest.raises(ValueError, match="deterministic ground"):
        evaluate_on_terrains(flat.out, workers=1, rollout=noisy_quadratic_rollout)
    with pytest.raises(ValueError, match="no summary.json"):
        evaluate_on_terrains(tmp_path / "nothing")
    with pytest.raises(ValueError, match="terrains = 0"):
        evaluate_on_terrains(tmp_path / "c05", terrains=0)
    # the run's own terrains (seed 1: 1000003 + update/validation/held-out offsets) are not "further" ones
    with pytest.raises(ValueError, match="overlap the run's own"):
        evaluate_on_terrains(tmp_path / "c05", first_seed=1_000_003 + 950_000, terrains=3)

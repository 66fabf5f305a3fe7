"""A learning's params run where they were learned: simulate, trial, transfer and fidelity take the
scenario from the params' run directory when --scenario is not given.

The defect: ``learn --scenario cobblestones-0.5`` prints ``python -m hyq_cosim.simulate --params
RUN/learned_params.toml`` as its next step, and that command simulated flat-0.5 (the default), as did
``transfer --policy RUN/learned_params.toml``: the wrong ground and speed, without a word."""
import json

import numpy as np
import pytest

from hyq_cosim.cosim.run import params_scenario, scenario_for_params
from hyq_cosim.cosim.scenario import load_scenario, scenario_dict, write_params


def _learning_dir(path, scenario: str):
    """A learning's run directory as learn writes it: config.json (the scenario as it ran) and its params."""
    path.mkdir()
    sc = load_scenario(scenario)
    (path / "config.json").write_text(json.dumps({"config": {}, "scenario": scenario_dict(sc)}))
    write_params(path / "learned_params.toml", sc.baseline * np.where(np.arange(sc.baseline.size) == 0, 0.9, 1.0),
                 f"learned on {scenario}")
    return path


def _on_robot_dir(path, scenario: str):
    """An on-robot learning's directory: summary.json names the scenario (no config.json)."""
    path.mkdir()
    (path / "summary.json").write_text(json.dumps({"mode": "rehearsal", "scenario": scenario}))
    write_params(path / "learned_params.toml", load_scenario(scenario).baseline, "on-robot learning")
    return path


def test_a_learnings_params_bring_the_scenario_they_were_learned_on(tmp_path):
    run = _learning_dir(tmp_path / "learn-c03", "cobblestones-0.3")
    for given in (run, run / "learned_params.toml", str(run / "learned_params.toml")):
        sc = params_scenario(given)
        assert sc is not None and sc.name == "cobblestones-0.3" and sc.desired_speed == 0.3
    robot = _on_robot_dir(tmp_path / "online-c05", "cobblestones-0.5")
    assert params_scenario(robot / "learned_params.toml").name == "cobblestones-0.5"
    assert params_scenario(robot).name == "cobblestones-0.5"


def test_a_params_file_of_its_own_or_an_explicit_scenario_keeps_the_old_behaviour(tmp_path):
    run = _learning_dir(tmp_path / "learn-c03", "cobblestones-0.3")
    own = tmp_path / "my-gait.toml"
    write_params(own, load_scenario("flat-0.8").baseline)
    assert params_scenario(own) is None and params_scenario(None) is None
    assert params_scenario({"step_height": 0.05}) is None
    assert scenario_for_params(None, own) == "flat-0.5"
    assert scenario_for_params("flat-0.8", run / "learned_params.toml") == "flat-0.8"      # the user's choice
    assert scenario_for_params(None, run).name == "cobblestones-0.3"
    # a run directory whose records do not say (or are unreadable) is no scenario either
    (run / "config.json").write_text("{not json")
    assert params_scenario(run) is None


def test_transfer_of_a_learnings_params_file_runs_on_its_scenario(tmp_path):
    from hyq_cosim.studies.transfer import _policy
    run = _on_robot_dir(tmp_path / "online-c05", "cobblestones-0.5")
    for given in (run / "learned_params.toml", run):       # the directory of an on-robot learning too
        scen, params, source = _policy(str(given), None)
        assert scen.name == "cobblestones-0.5"
        np.testing.assert_array_equal(params, load_scenario("cobblestones-0.5").baseline)
    scen, _, _ = _policy(str(run / "learned_params.toml"), "flat-0.5")
    assert scen.name == "flat-0.5"


@pytest.mark.parametrize("command", ["simulate", "trial"])
def test_the_commands_take_the_scenario_from_the_params_run_directory(tmp_path, monkeypatch, command):
    """The CLIs resolve the scenario before running: stop them at the run and look at what they asked for."""
    run = _learning_dir(tmp_path / "learn-c03", "cobblestones-0.3")
    asked = {}

    class Stop(Exception):
        pass

    if command == "simulate":
        import hyq_cosim.cosim.run as run_module
        from hyq_cosim.commands.simulate import main

        def fake_prepare(scenario, **kw):
            asked["scenario"] = scenario
            raise Stop
        monkeypatch.setattr(run_module, "prepare", fake_prepare)
        argv = ["--params", str(run / "learned_params.toml")]
    else:
        from hyq_cosim.commands.trial import main
        from hyq_cosim.trials import trial as trials

        def fake_rehearse(scenario, **kw):
            asked["scenario"] = scenario
            raise Stop
        monkeypatch.setattr(trials, "rehearse", fake_rehearse)
        argv = ["--rehearse", "--params", str(run), "--out", str(tmp_path / "trial")]
    with pytest.raises(Stop):
        main(argv)
    assert getattr(asked["scenario"], "name", asked["scenario"]) == "cobblestones-0.3"

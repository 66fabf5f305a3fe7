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
    # today's on-robot summary records the scenario as it ran: a custom one comes back whole
    custom = {**scenario_dict(load_scenario("cobblestones-0.5")), "name": "my-stones", "desired_speed": 0.4}
    (robot / "summary.json").write_text(json.dumps({"scenario": "my-stones", "scenario_record": custom}))
    got = params_scenario(robot)
    assert got.name == "my-stones" and got.desired_speed == 0.4


def test_a_params_file_of_its_own_or_an_explicit_scenario_keeps_the_old_behaviour(tmp_path):
    run = _learning_dir(tmp_path / "learn-c03", "cobblestones-0.3")
    own = tmp_path / "my-gait.toml"
    write_params(own, load_scenario("flat-0.8").baseline)
    assert params_scenario(own) is None and params_scenario(None) is None
    assert params_scenario({"step_height": 0.05}) is None
    assert scenario_for_params(None, own) == "flat-0.5"
    assert scenario_for_params("flat-0.8", run / "learned_params.toml") == "flat-0.8"      # the user's choice
    assert scenario_for_params(None, run).name == "cobblestones-0.3"
    assert params_scenario(tmp_path) is None                # a directory with no run record


def test_a_record_that_cannot_be_read_is_an_error_not_a_silent_default(tmp_path):
    run = _learning_dir(tmp_path / "learn-c03", "cobblestones-0.3")
    (run / "config.json").write_text("{not json")
    with pytest.raises(ValueError, match="config.json.*give the scenario"):
        params_scenario(run / "learned_params.toml")
    record = json.loads(json.dumps({"scenario": {**scenario_dict(load_scenario("flat-0.5")), "baseline": [1, 2]}}))
    (run / "config.json").write_text(json.dumps(record))
    with pytest.raises(ValueError, match="config.json"):
        params_scenario(run)
    robot = _on_robot_dir(tmp_path / "online", "cobblestones-0.5")
    (robot / "summary.json").write_text(json.dumps({"scenario": "my-hill"}))     # a scenario file not recorded
    with pytest.raises(ValueError, match="my-hill.*--scenario FILE"):
        params_scenario(robot)


def test_a_copy_and_edit_of_a_shipped_scenario_comes_back_as_learned_not_as_shipped(tmp_path):
    """A scenario file copied from cobblestones-0.5 keeps its name; the learning's record is what ran."""
    run = tmp_path / "learn-custom"
    run.mkdir()
    sc = load_scenario("cobblestones-0.5").with_overrides(actuators="ideal")
    record = {**scenario_dict(sc), "desired_speed": 0.7}
    (run / "config.json").write_text(json.dumps({"config": {}, "scenario": record}))
    write_params(run / "learned_params.toml", sc.baseline)
    got = params_scenario(run)
    assert got.name == "cobblestones-0.5" and got.desired_speed == 0.7 and got.actuators == "ideal"


def test_transfer_of_a_learnings_params_file_runs_on_its_scenario(tmp_path):
    from hyq_cosim.studies.transfer import _policy
    run = _on_robot_dir(tmp_path / "online-c05", "cobblestones-0.5")
    for given in (run / "learned_params.toml", run):       # the directory of an on-robot learning too
        scen, params, source = _policy(str(given), None)
        assert scen.name == "cobblestones-0.5"
        np.testing.assert_array_equal(params, load_scenario("cobblestones-0.5").baseline)
    scen, _, _ = _policy(str(run / "learned_params.toml"), "flat-0.5")
    assert scen.name == "flat-0.5"
    # a simulation learning's own file is its run directory: the scenario, and the learning's seeds recorded
    learning = _learning_dir(tmp_path / "learn-c03", "cobblestones-0.3")
    config = json.loads((learning / "config.json").read_text())
    from dataclasses import asdict
    from hyq_cosim.tuning.run import LearnConfig
    config["config"] = {**asdict(LearnConfig()), "groups": list(LearnConfig().groups)}
    (learning / "config.json").write_text(json.dumps(config))
    scen, _, source = _policy(str(learning / "learned_params.toml"), None)
    assert scen.name == "cobblestones-0.3" and source["learning_seed"] == 1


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


def test_learning_on_the_robot_from_a_start_run_takes_its_scenario(tmp_path, monkeypatch):
    """``learn --robot rehearse --start RUN`` without --scenario learns where RUN's policy was learned."""
    import hyq_cosim.cosim.run as run_module
    from hyq_cosim.commands.learn import main
    run = _learning_dir(tmp_path / "learn-c03", "cobblestones-0.3")
    asked = []

    class Stop(Exception):
        pass

    def fake_prepare(scenario, **kw):
        asked.append(scenario)
        raise Stop
    monkeypatch.setattr(run_module, "prepare", fake_prepare)
    with pytest.raises(Stop):
        main(["--robot", "rehearse", "--start", str(run), "--out", str(tmp_path / "online"), "--quiet"])
    assert asked[0].name == "cobblestones-0.3"
    with pytest.raises(Stop):           # an explicit --scenario is the user's choice
        main(["--robot", "rehearse", "--start", str(run), "--scenario", "flat-0.5", "--out", str(tmp_path / "o2"),
              "--quiet"])
    assert asked[1] == "flat-0.5"

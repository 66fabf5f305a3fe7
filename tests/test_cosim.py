"""The co-simulation: the baseline trots every scenario, energy bookkeeping, convergence, failures."""
import dataclasses
import json

import numpy as np
import pytest

from hyq_cosim.cosim.master import CoSimulation
from hyq_cosim.cosim.metrics import run_metrics
from hyq_cosim.cosim.run import simulate
from hyq_cosim.cosim.scenario import available_scenarios, load_scenario
from hyq_cosim.commands.simulate import main

def run_scenario(scenario):
    r = simulate(scenario)
    return r.summary, r.recording, r.simulation


SCENARIOS = ["flat-0.2", "flat-0.5", "flat-0.8", "cobblestones-0.3", "cobblestones-0.5"]


def test_the_seed_scenarios_are_shipped():
    assert set(SCENARIOS) <= set(available_scenarios())
    for name in SCENARIOS:
        s = load_scenario(name)
        assert s.duration == (7.0 if name.startswith("flat") else 15.0)
        assert s.desired_speed == float(name.split("-")[1])


def check_sound_trot(summary):
    assert summary["status"] == "ok", summary["status"]
    assert summary["speed_tracking_error"] < 0.10, summary["mean_speed_mps"]
    assert summary["max_commanded_torque_ratio"] <= 1.0
    assert summary["min_joint_limit_margin_rad"] > 0
    assert summary["max_roll_rad"] < 0.25 and summary["max_pitch_rad"] < 0.25


@pytest.mark.parametrize("name", SCENARIOS)
def test_baseline_trots_every_scenario_short(name):
    summary, _, _ = run_scenario(load_scenario(name).with_overrides(duration=6.0))
    check_sound_trot(summary)


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENARIOS)
def test_baseline_trots_every_scenario_full_15_s(name):
    summary, _, _ = run_scenario(load_scenario(name).with_overrides(duration=15.0))
    check_sound_trot(summary)


@pytest.mark.parametrize("name", ["flat-0.5", "cobblestones-0.5"])
def test_ideal_actuators_trot_too(name):
    summary, _, _ = run_scenario(load_scenario(name).with_overrides(duration=6.0, actuators="ideal"))
    check_sound_trot(summary)


@pytest.fixture(scope="module")
def flat_run():
    return run_scenario(load_scenario("flat-0.5").with_overrides(duration=4.0))


def test_hydraulic_torques_track_their_references(flat_run):
    summary, rec, sim = flat_run
    keep = rec["t"] > 2.0
    ref, tau = rec["tau_ref"][keep], rec["tau"][keep]
    rms_err = np.sqrt(((tau - ref) ** 2).mean(axis=0))
    assert np.all(rms_err < 0.05 * sim.robot.joint_effort), rms_err
    # lag of the best alignment <= 2 ms: consistent with the > 100 Hz closed-loop bandwidth
    for j in range(12):
        r, y = ref[:, j] - ref[:, j].mean(), tau[:, j] - tau[:, j].mean()
        lags = [np.dot(r[:len(r) - L], y[L:]) for L in range(10)]
        assert int(np.argmax(lags)) <= 2, j


def test_energy_bookkeeping_per_cycle(flat_run):
    summary, rec, sim = flat_run
    dt = sim.actuator_step
    period = 1.0 / summary["params"]["step_frequency"]
    t = rec["t"]
    start = 2.0
    while start + period <= t[-1]:
        sel = (t >= start) & (t < start + period)
        hydraulic = np.nansum(rec["hydraulic_power"][sel]) * dt
        net_work = (rec["qd"][sel] * rec["tau"][sel]).sum() * dt
        assert hydraulic >= net_work >= 0.0, (start, hydraulic, net_work)
        start += period


def test_same_scenario_and_seed_give_an_identical_summary():
    s = load_scenario("cobblestones-0.5").with_overrides(duration=2.5, seed=4)
    a, _, _ = run_scenario(s)
    b, _, _ = run_scenario(s)
    for key in ("wall_s", "realtime_factor", "time_share"):
        a.pop(key), b.pop(key)
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def test_results_converge_in_the_communication_and_multibody_steps():
    s = load_scenario("flat-0.5").with_overrides(duration=4.0)
    out = []
    h = s.model.step_size           # halve both from the shipped defaults (actuators 1 ms)
    for act_step, mb_step in ((1e-3, h), (5e-4, h / 2)):
        sim = CoSimulation(s.params, s.desired_speed, dataclasses.replace(s.model, step_size=mb_step),
                           s.actuators, s.controller_period, actuator_step=act_step)
        with sim:
            status, rec = sim.run(s.duration)
        assert status == "ok", sim.cause
        out.append(run_metrics(rec, sim.mass, s.desired_speed, s.discard_time, sim.robot.joint_lower,
                               sim.robot.joint_upper, sim.robot.joint_effort, s.params[2], act_step,
                               s.model.gravity))
    assert out[1]["cot_mech"] == pytest.approx(out[0]["cot_mech"], rel=0.02)
    assert out[1]["mean_speed_mps"] == pytest.approx(out[0]["mean_speed_mps"], rel=0.02)


def test_a_failing_fmu_ends_the_run_with_a_clear_status(monkeypatch):
    from actuators.sets import ActuatorSet
    original = ActuatorSet.step

    def broken_sensor(self, q, qd):
        if self.time >= 0.5:
            q = q.copy()
            q[1] = np.nan           # the first FMU the NaN joint angle reaches (the board) must refuse it
        return original(self, q, qd)

    monkeypatch.setattr(ActuatorSet, "step", broken_sensor)
    summary, _, _ = run_scenario(load_scenario("flat-0.5").with_overrides(duration=2.0))
    assert summary["status"] == "error"
    assert summary["cause"].startswith("actuators: FMU joint_controller instance 'hydraulic.hfe_kfe.joint_controller'")
    assert "q[0] = nan is not a finite number" in summary["cause"]
    assert "t = 0.50" in summary["cause"]
    assert summary["fell"] is False          # a component's failure is not the robot's: no phi_fail


def test_a_nan_in_the_state_ends_the_run_with_a_clear_status(monkeypatch):
    import hyq_cosim.multibody.model as model_module
    original = model_module.HyQModel.state

    def corrupt(self):
        st = original(self)
        if self.time >= 0.5:
            st.q[7] = np.nan
        return st

    monkeypatch.setattr(model_module.HyQModel, "state", corrupt)
    summary, _, _ = run_scenario(load_scenario("flat-0.5").with_overrides(duration=2.0))
    assert summary["status"] == "error"
    assert summary["cause"] == "multibody: non-finite state at t = 0.5000 s"


def test_a_collapse_ends_the_run_as_a_robot_failure(tmp_path):
    weak = tmp_path / "weak.toml"
    weak.write_text('[[group]]\nname = "all"\njoints = ["haa", "hfe", "kfe"]\n[group.joint_controller]\n'
                    'fmu = "joint_controller"\nparameters = { tau_max = 5.0 }\n[group.ideal_actuator]\n'
                    'fmu = "actuator_ideal_torque"\nparameters = { tau_max = 5.0 }\n')
    summary, rec, _ = run_scenario(load_scenario("flat-0.5").with_overrides(duration=5.0, actuators=str(weak)))
    # 5 N m joints cannot carry the robot: the knees are driven through their range before the trunk lands
    assert summary["status"] == "failed" and summary["fell"] is True
    assert "kfe_joint" in summary["cause"] and "past its range" in summary["cause"]
    assert rec["t"][-1] < 1.0                      # stopped at the collapse, not run to the end


def test_simulate_scenario_writes_summary_figures_and_animation(tmp_path):
    rc = main(["--scenario", "flat-0.5", "--duration", "2.5", "--out", str(tmp_path)])
    assert rc == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    for key in ("scenario", "desired_speed_mps", "mean_speed_mps", "cot_mech", "cot_hydraulic", "fell",
                "realtime_factor"):
        assert key in summary
    for name in ("trunk_speed.png", "footfall.png", "joint_torques.png", "chamber_pressures.png",
                 "foot_trajectories.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "animation.gif").read_bytes()[:6] in (b"GIF89a", b"GIF87a")


def test_simulate_params_file_round_trip(tmp_path):
    from hyq_cosim.cosim.scenario import load_params, write_params
    s = load_scenario("flat-0.5")
    path = tmp_path / "p.toml"
    write_params(path, s.baseline, "baseline of flat-0.5")
    assert np.array_equal(load_params(path), s.baseline)
    bad = tmp_path / "bad.toml"
    bad.write_text("[params]\nstep_lenght = 0.1\n")
    assert main(["--params", str(bad), "--duration", "1"]) == 2
    out_of_range = tmp_path / "oor.toml"
    out_of_range.write_text("[params]\nduty_factor = 0.3\n")
    assert main(["--params", str(out_of_range), "--duration", "1"]) == 2

"""The co-simulation: the baseline trots every scenario, energy bookkeeping, convergence, failures."""
import dataclasses
import json

import numpy as np
import pytest

from hyq_cosim.cosim import master
from hyq_cosim.cosim.master import CoSimulation
from hyq_cosim.cosim.metrics import run_metrics
from hyq_cosim.cosim.run import simulate
from hyq_cosim.cosim.scenario import available_scenarios, load_scenario
from hyq_cosim.commands.simulate import main
from output_checks import check_image, figure_pixels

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


# home-pose feet at (+-0.367, +-0.323) m in the base frame [docs/robot.md]: the lever arms of a stone's height
FOOT_X, FOOT_Y = 0.367, 0.323
TILT_MARGIN = np.radians(2.0)        # a trot's own sway (measured <= 1.2 deg on flat ground)


def check_sound_trot(summary, scenario):
    """Catches a trot that stumbles or wobbles: a trunk controller with a wrong sign or a weak gain rocks the
    trunk by many degrees long before it falls (the fall criterion is 40 deg).

    Tilt bound, an independent estimate: the trunk tilts as far as the terrain under its feet, at most one
    stone of max_height under one side, atan(h / 2y) in roll and atan(h / 2x) in pitch (2.7 and 2.3 deg for
    the seed's 3 cm stones, 0 on flat ground), plus 2 deg of the trot's own sway. Measured at 6 s: roll at
    most 0.8 deg on flat ground and 1.6 deg on stones, pitch 1.2 and 1.4 deg."""
    terrain = scenario.model.terrain
    stone = terrain.max_height if terrain.kind == "cobblestones" else 0.0
    assert summary["status"] == "ok", summary["status"]
    assert summary["speed_tracking_error"] < 0.10, summary["mean_speed_mps"]
    assert summary["max_commanded_torque_ratio"] <= 1.0
    assert summary["min_joint_limit_margin_rad"] > 0
    assert summary["max_roll_rad"] < np.arctan(stone / (2 * FOOT_Y)) + TILT_MARGIN, np.degrees(summary["max_roll_rad"])
    assert summary["max_pitch_rad"] < np.arctan(stone / (2 * FOOT_X)) + TILT_MARGIN, \
        np.degrees(summary["max_pitch_rad"])


@pytest.mark.parametrize("name", SCENARIOS)
def test_baseline_trots_every_scenario_short(name):
    scenario = load_scenario(name).with_overrides(duration=6.0)
    summary, _, _ = run_scenario(scenario)
    check_sound_trot(summary, scenario)


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENARIOS)
def test_baseline_trots_every_scenario_full_15_s(name):
    scenario = load_scenario(name).with_overrides(duration=15.0)
    summary, _, _ = run_scenario(scenario)
    check_sound_trot(summary, scenario)


@pytest.mark.parametrize("name", ["flat-0.5", "cobblestones-0.5"])
def test_ideal_actuators_trot_too(name):
    scenario = load_scenario(name).with_overrides(duration=6.0, actuators="ideal")
    summary, _, _ = run_scenario(scenario)
    check_sound_trot(summary, scenario)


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


def test_results_converge_in_the_communication_and_multibody_steps(flat_run):
    """Catches a result that depends on the step sizes (an actuator or contact law that is not converged
    at the shipped steps): halving both changes CoT and speed by under 2 %. The shipped steps' run is
    ``flat_run`` (simulate runs this CoSimulation and these run_metrics with the default 1 ms actuator step)."""
    coarse, _, _ = flat_run
    assert coarse["status"] == "ok", coarse["cause"]
    s = load_scenario("flat-0.5").with_overrides(duration=4.0)
    h = s.model.step_size           # halve both from the shipped defaults (actuators 1 ms)
    act_step, mb_step = 5e-4, h / 2
    sim = CoSimulation(s.params, s.desired_speed, dataclasses.replace(s.model, step_size=mb_step),
                       s.actuators, s.controller_period, actuator_step=act_step)
    with sim:
        status, rec = sim.run(s.duration)
    assert status == "ok", sim.cause
    fine = run_metrics(rec, sim.mass, s.desired_speed, s.discard_time, sim.robot.joint_lower,
                       sim.robot.joint_upper, sim.robot.joint_effort, s.params[2], act_step, s.model.gravity)
    assert fine["cot_mech"] == pytest.approx(coarse["cot_mech"], rel=0.02)
    assert fine["mean_speed_mps"] == pytest.approx(coarse["mean_speed_mps"], rel=0.02)


def test_a_failing_fmu_ends_the_run_with_a_clear_status(monkeypatch):
    from actuators.sets import ActuatorSet
    original = ActuatorSet.step

    def broken_sensor(self, q, qd):
        if self.time >= 0.5:
            q = q.copy()
            q[1] = np.nan           # the first FMU the NaN joint angle reaches (the board) must refuse it
        return original(self, q, qd)

    monkeypatch.setattr(ActuatorSet, "step", broken_sensor)
    monkeypatch.setattr(master, "NATIVE_LOOP", False)     # the fault goes into a Python loop method; the C loop's: test_native_loop.py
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
    monkeypatch.setattr(master, "NATIVE_LOOP", False)     # the fault goes into a Python loop method; the C loop's: test_native_loop.py
    summary, _, _ = run_scenario(load_scenario("flat-0.5").with_overrides(duration=2.0))
    assert summary["status"] == "error"
    assert summary["cause"] == "multibody: non-finite state at t = 0.5000 s"


def test_a_failing_multibody_step_ends_the_run_with_a_clear_status(monkeypatch):
    """Catches an Exudyn step error (a singular mass matrix, a solver that raises) that escapes the run as
    an exception, is scored as the robot's fall, or loses the time and the solver's message."""
    import hyq_cosim.multibody.model as model_module
    original_init = model_module.HyQModel.__init__

    class FailingSolver:
        def __init__(self, solver, model):
            self._solver, self._model = solver, model

        def __getattr__(self, name):
            return getattr(self._solver, name)

        def SolveSteps(self, mbs, settings):
            if self._model.time >= 0.5:
                raise RuntimeError("injected: the mass matrix is singular")
            return self._solver.SolveSteps(mbs, settings)

    def with_failing_solver(self, *args, **kwargs):
        original_init(self, *args, **kwargs)
        self.solver = FailingSolver(self.solver, self)

    monkeypatch.setattr(model_module.HyQModel, "__init__", with_failing_solver)
    summary, rec, _ = run_scenario(load_scenario("flat-0.5").with_overrides(duration=2.0))
    assert summary["status"] == "error" and summary["fell"] is False
    assert summary["cause"].startswith("multibody: multibody step failed at t = 0.5000 s")
    assert "injected: the mass matrix is singular" in summary["cause"]
    assert rec["t"][-1] <= 0.5                     # stopped at the failing step, not run on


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
    """Catches a command that writes other numbers than the library computes (a stale or differently
    configured run, a unit converted on the way), inconsistent units in summary.json, and figures that are
    truncated, blank or of the wrong size."""
    rc = main(["--scenario", "flat-0.5", "--duration", "2.5", "--out", str(tmp_path)])
    assert rc == 0
    written = json.loads((tmp_path / "summary.json").read_text())
    library = simulate(load_scenario("flat-0.5").with_overrides(duration=2.5)).summary
    timing = ("wall_s", "realtime_factor", "time_share")
    same_run = json.loads(json.dumps({k: v for k, v in library.items() if k not in timing}, default=str))
    assert {k: v for k, v in written.items() if k not in timing + ("scenario_config",)} == same_run
    assert written["scenario"] == "flat-0.5" and written["desired_speed_mps"] == 0.5
    assert written["duration_s"] == pytest.approx(2.5) and written["scenario_config"]["duration"] == 2.5
    # units: metres, seconds, joules, m/s agree with each other
    scored_s = written["samples_scored"] * 1e-3
    assert written["distance_m"] == pytest.approx(written["mean_speed_mps"] * scored_s, rel=0.02)
    assert written["speed_tracking_error"] == pytest.approx(abs(1 - written["mean_speed_mps"] / 0.5))
    weight = 84.756 * 9.81                                    # [docs/robot.md] 84.8 kg
    assert written["cot_mech"] == pytest.approx(written["mechanical_work_J"] / (weight * written["distance_m"]),
                                                rel=1e-3)
    assert written["hydraulic_energy_J"] > written["mechanical_work_J"] > 0     # the valves throttle
    assert 0 < written["max_roll_rad"] < 0.1 and 10e6 < written["max_chamber_pressure_Pa"] < 30e6  # 16 MPa supply
    for name, figsize in (("trunk_speed.png", (7, 3.2)), ("footfall.png", (7, 2.6)),
                          ("joint_torques.png", (7, 6.5)), ("chamber_pressures.png", (7, 6.5)),
                          ("foot_trajectories.png", (7, 5))):
        check_image(tmp_path / name, figure_pixels(figsize, 110))
    # 20 frames per second over the 2.5 s run (the animation shows at most 4 s)
    check_image(tmp_path / "animation.gif", figure_pixels((6.4, 3.2), 100), kind="GIF", min_frames=50)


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


def test_the_recorded_hydraulic_power_is_p_s_q_s_minus_p_t_q_r_whenever_it_is_read():
    # the recorder fills the power from the recorded flows when it is read, not every step (issue 28): a
    # stop callback reading it mid-run and the finished run must both see p_s Q_s - p_t Q_r of every step
    seen = {}

    def stop(i, rec):
        if i == 400:
            seen["mid"] = rec["hydraulic_power"].copy()
        if i == 401:                      # rows recorded after a read are filled at the next read
            seen["next"] = rec["hydraulic_power"].copy()
        return False

    result = simulate("flat-0.5", duration=0.6, stop=stop)
    rec, acts = result.recording, result.simulation.actuators
    expected = acts.supply_pressure * rec["Q_s"] - acts.tank_pressure * rec["Q_r"]
    assert np.all(np.isfinite(expected)) and np.all(expected > 0)
    assert rec["hydraulic_power"].tobytes() == expected.tobytes()
    assert seen["mid"].shape == (401, 12) and seen["mid"].tobytes() == expected[:401].tobytes()
    assert seen["next"].tobytes() == expected[:402].tobytes()


def test_a_step_records_the_actuator_signals_and_the_controllers_feet_as_they_were_that_step():
    # one block copy each per step (issue 28): the recorded rows must be the set's and the RCF's values
    from hyq_cosim.cosim.master import ACTUATOR_SIGNALS
    rows = []

    def stop(i, rec):
        if i in (10, 333):
            sim = holder["sim"]
            rows.append((i, {k: sim.actuators.signals[k].copy() for k in ACTUATOR_SIGNALS},
                         sim.controller.feet_des.copy(), sim.controller.stance.copy()))
        return False

    holder = {}
    result = simulate("flat-0.5", duration=0.4, stop=stop, on_start=lambda s: holder.setdefault("sim", s))
    assert [i for i, *_ in rows] == [10, 333]
    rec = result.recording
    for i, signals, feet, stance in rows:
        for k, v in signals.items():
            assert np.array_equal(rec[k][i], v), k
        assert np.array_equal(rec["feet_des"][i].ravel(), feet) and np.array_equal(rec["stance"][i], stance)

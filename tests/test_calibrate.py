"""Calibration from trial logs (issue 23): hidden actuator perturbations, and the trunk's mass and CoM,
are recovered from a rehearsal's own CAN log, and bad input is refused before any replay."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from hyq_cosim.calibration import TrialLogError, calibrate, read_trial_log
from hyq_cosim.plants import ACTUATOR_KINDS, load_plant

FITTED = ("flow_gain_scale", "viscous_friction_scale")


@pytest.fixture(scope="module")
def recorded_rehearsal(tmp_path_factory):
    """A 3 s rehearsal on a plant whose flow gain and viscous friction the test draws per joint kind,
    uniform in +-30 % of nominal (a seeded generator, so a failure reproduces). The simulated robot's
    true 1 ms joint motion (what the actuators saw at the start of each board tick) is recorded beside
    the log, for the replay's own check; the calibration never sees it."""
    from hyq_cosim.trials import trial as T
    rng = np.random.default_rng(23)
    truth = {f"actuators.{kind}.{name}": float(rng.uniform(0.7, 1.3)) for kind in ACTUATOR_KINDS for name in FITTED}
    out = tmp_path_factory.mktemp("calib") / "trial"
    ticks = []
    step = T.RobotPlant.step

    def recording_step(self, *setpoints):
        ticks.append((self.state.joint_angles.copy(), self.state.joint_velocities.copy()))
        return step(self, *setpoints)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(T.RobotPlant, "step", recording_step)
        result = T.rehearse("flat-0.5", duration=3.0, out=out, plant=load_plant(truth))
    assert result.status == "ok", result.summary.get("cause")
    return out, truth, ticks


@pytest.fixture(scope="module")
def perturbed_rehearsal(recorded_rehearsal):
    return recorded_rehearsal[:2]


def test_the_replay_fed_the_true_motion_reproduces_the_logged_torques(recorded_rehearsal):
    """The replay's board model against the boards themselves: fed the simulator's true 1 ms motion and
    the true plant, the replayed torques must match the logged ones to the FB frame's 0.01 N m
    quantisation. Catches setpoints applied a tick early or late (the feedback window), a wrong
    extrapolation, a torque compared with the wrong tick, and a plant parameter sent to the wrong FMU
    variable. (With the setpoints applied from the first tick after SYNC the largest error was 11.7 N m.)"""
    from hyq_cosim.calibration import actuators as A
    from hyq_cosim.calibration.replay import TICKS
    from hyq_cosim.cosim.master import joint_infos
    from hyq_cosim.robot.description import load_hyq
    trial, truth, ticks = recorded_rehearsal
    log = read_trial_log(trial)
    first, last = log.driven_range()
    q_true = np.array([t[0] for t in ticks])
    # the board tick whose start state is the state the FB frame of cycle `first` reports
    offset = int(np.argmin(np.abs(q_true - log.q[first]).max(axis=1))) - TICKS * first
    assert np.abs(q_true[TICKS * first + offset] - log.q[first]).max() <= 1e-4     # FB's q quantum
    robot = load_hyq()
    problem = A.Problem([log], "hydraulic", FITTED, ACTUATOR_KINDS, joint_infos(robot), robot.joint_lower,
                        robot.joint_upper, robot.joint_effort)

    def true_motion(c, tick):
        return ticks[TICKS * c + offset + tick - 1]

    from actuators.sets import ActuatorSet
    from hyq_cosim.calibration.replay import replay
    from hyq_cosim.plants.apply import plant_actuator_spec
    spec, _ = plant_actuator_spec(load_plant(truth), "hydraulic")
    with ActuatorSet("hydraulic", problem.joints, step=1e-3, spec=spec) as acts:
        replayed = replay(log, acts, first, last, problem.lower, problem.upper, problem.effort, motion=true_motion)
    warm = int(np.ceil(A.WARM_UP / log.period))          # the replayed chambers start from the FMU defaults
    error = replayed["tau"][warm:] - log.tau[first + 1 + warm:last]
    assert np.abs(error).max() <= 0.02, np.abs(error).max()


def test_identifiable_parameters_are_recovered_and_the_held_out_torque_error_drops(perturbed_rehearsal, tmp_path):
    """Catches a replay out of step with the boards (setpoints a tick late, torque of the wrong tick), a
    parameter applied to the wrong kind or FMU variable, and intervals that are too narrow: every
    parameter the report calls identifiable must lie within 5 % of the hidden truth or its 95 % interval
    must hold it, and the calibrated model must predict the held-out half's torques better than the
    nominal model does on the kinds whose perturbation is largest."""
    trial, truth = perturbed_rehearsal
    result = calibrate([trial], out=tmp_path / "cal", parameters=FITTED)
    assert (tmp_path / "cal" / "plant.toml").is_file() and (tmp_path / "cal" / "calibration.md").is_file()
    reloaded = load_plant(tmp_path / "cal" / "plant.toml")
    assert dict(reloaded.values) == pytest.approx(dict(result.plant.values))
    identified = [p for p in result.report["parameters"] if p["identifiable"]]
    assert identified, "no parameter was identifiable from a 3 s trot"
    for p in identified:
        true = truth[p["key"]]
        lo, hi = p["ci95"]
        assert abs(p["estimate"] - true) <= 0.05 * true or lo <= true <= hi, (p, true)
    held = result.report["held_out"][0]
    worst = max(ACTUATOR_KINDS, key=lambda k: abs(truth[f"actuators.{k}.flow_gain_scale"] - 1.0))
    assert held["calibrated"][worst]["tau_rms_nm"] < held["nominal"][worst]["tau_rms_nm"]


def test_the_fit_is_the_same_bit_for_bit_with_one_and_two_worker_processes(perturbed_rehearsal, tmp_path,
                                                                             monkeypatch):
    """The Jacobian's replays in worker processes (scipy's ``workers`` map): the same estimates, intervals
    and optimiser path as the serial fit, and no worker left behind. The map is watched: a fit that never
    used the workers (workers ignored, or a wrong threshold) would be trivially the same."""
    import multiprocessing
    from hyq_cosim.calibration import actuators as A
    trial, _ = perturbed_rehearsal
    mapped = []                                  # (replays asked of the map, live worker processes)
    real_map = A.ParallelReplays.__call__

    def watched_map(self, fun, xs):
        xs = list(xs)
        out = real_map(self, fun, xs)
        mapped.append((len(xs), len(multiprocessing.active_children())))
        return out
    monkeypatch.setattr(A.ParallelReplays, "__call__", watched_map)
    serial = calibrate([trial], out=tmp_path / "w1", parameters=FITTED, workers=1, max_nfev=4)
    assert not mapped                            # one worker: no processes, the serial Jacobian
    parallel = calibrate([trial], out=tmp_path / "w2", parameters=FITTED, workers=2, max_nfev=4)
    assert mapped and all(n_replays > 1 and 1 <= live <= 2 for n_replays, live in mapped), mapped
    assert serial.report["parameters"] == parallel.report["parameters"]
    assert serial.report["optimiser"] == parallel.report["optimiser"]
    assert dict(serial.plant.values) == dict(parallel.plant.values)
    assert not multiprocessing.active_children()


def test_an_unguarded_script_with_parallel_workers_stops_with_the_guard_advice(perturbed_rehearsal, tmp_path):
    """Catches: the fit's spawned workers re-importing a script that calls calibrate at its top level, each
    running the whole calibration again until the batch 'died twice' (seen this session). Now the worker
    stops at once and the script gets the main-guard advice; nothing is written."""
    import subprocess
    import sys
    trial, _ = perturbed_rehearsal
    script = tmp_path / "fit.py"
    script.write_text("from hyq_cosim.calibration import calibrate\n"
                      f"calibrate([{str(trial)!r}], out={str(tmp_path / 'cal')!r}, parameters=['flow_gain_scale'], "
                      "workers=2, max_nfev=2)\n")
    import os
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}     # what this test imports, the script imports
    proc = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode != 0
    assert 'if __name__ == "__main__":' in proc.stderr, proc.stderr[-2000:]
    assert "died twice" not in proc.stderr
    assert not (tmp_path / "cal").exists()


def test_an_interrupted_calibration_leaves_its_out_as_it_was_and_the_same_command_reruns(perturbed_rehearsal,
                                                                                        tmp_path, monkeypatch):
    """Catches a Ctrl-C after the learned FMUs were written (out/learned) leaving a directory that the rerun
    refuses as "holds other files": the same command must then run. An --out that was empty stays empty."""
    from hyq_cosim.calibration import learned as L
    trial, _ = perturbed_rehearsal

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt
    empty = tmp_path / "empty"
    empty.mkdir()
    with monkeypatch.context() as m:
        m.setattr(L, "closed_loop_check", interrupted)
        for out in (tmp_path / "cal", empty):
            with pytest.raises(KeyboardInterrupt):
                calibrate([trial], fit="learned", out=out)
    assert not (tmp_path / "cal").exists() and empty.is_dir() and not any(empty.iterdir())
    result = calibrate([trial], fit="learned", out=tmp_path / "cal")
    assert (tmp_path / "cal" / "plant.toml").is_file() and result.report["learned"]["closed_loop"]["status"] == "ok"


def test_a_missing_trial_directory_is_a_clear_error(tmp_path):
    """Catches a calibration that starts (or crashes inside python-can) on a path that is not a trial."""
    with pytest.raises(TrialLogError, match="does not exist"):
        calibrate([tmp_path / "nowhere"], out=tmp_path / "cal")
    (tmp_path / "empty").mkdir()
    with pytest.raises(TrialLogError, match="no frames.blf"):
        calibrate([tmp_path / "empty"], out=tmp_path / "cal")
    assert not (tmp_path / "cal").exists()


def test_a_log_without_pressures_is_refused_naming_the_missing_signal(perturbed_rehearsal, tmp_path):
    """Catches a calibration that silently fits without the chamber pressures (or reads the simulator's
    truth instead): a BLF stripped of its FB_HYD frames must be refused, naming FB_HYD."""
    import can
    from hw import protocol as P
    trial, _ = perturbed_rehearsal
    stripped = tmp_path / "stripped"
    stripped.mkdir()
    hyd = {P.frame_id("FB_HYD", n) for n in P.BOARD_NODES}
    writer = can.BLFWriter(str(stripped / "frames.blf"))
    for msg in can.BLFReader(str(trial / "frames.blf")):
        if msg.arbitration_id not in hyd:
            writer.on_message_received(msg)
    writer.stop()
    assert read_trial_log(trial).p_A.size            # the original reads
    with pytest.raises(TrialLogError, match="FB_HYD"):
        calibrate([stripped], out=tmp_path / "cal")


def test_bad_arguments_are_refused_before_reading_any_log(tmp_path):
    """Catches an unknown parameter or fit discovered only after minutes of replays."""
    with pytest.raises(ValueError, match="flow_gain_scale"):
        calibrate([tmp_path / "nowhere"], out=tmp_path / "cal", parameters=["flow_gain"])
    with pytest.raises(ValueError, match="actuators, robot, learned, sensing"):     # a fit that does not exist
        calibrate([tmp_path / "nowhere"], out=tmp_path / "cal", fit="ground")
    with pytest.raises(ValueError, match="no trial directory"):
        calibrate([], out=tmp_path / "cal")
    shutil.rmtree(tmp_path / "cal", ignore_errors=True)


def test_the_command_exits_2_on_bad_input_and_writes_a_loadable_plant(perturbed_rehearsal, tmp_path, capsys):
    """The command line: a missing trial directory is exit 2 with the reason on stderr (no traceback, no
    output directory); a good log gives plant.toml that load_plant reads and calibration.json that is
    strict JSON. Catches a command that lets a ValueError escape or writes a plant the plant loader refuses."""
    import json
    from hyq_cosim.commands.calibrate import main
    assert main([str(tmp_path / "nowhere"), "--out", str(tmp_path / "cal")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert not (tmp_path / "cal").exists()
    trial, _ = perturbed_rehearsal
    out = tmp_path / "cal2"
    assert main([str(trial), "--parameters", "flow_gain_scale", "--out", str(out)]) == 0
    plant = load_plant(out / "plant.toml")
    assert set(plant.values) == {f"actuators.{k}.flow_gain_scale" for k in ACTUATOR_KINDS}
    report = json.loads((out / "calibration.json").read_text(), parse_constant=lambda c: pytest.fail(c))
    assert len(report["parameters"]) == 3
    assert main([str(trial), "--out", str(out)]) == 2          # a calibration is never overwritten
    assert "already holds" in capsys.readouterr().err
    assert main([str(trial), "--out", str(trial)]) == 2        # nor written into the trial's own directory
    assert "holds other files" in capsys.readouterr().err


# ---- the robot: trunk mass and CoM from the legs' static balance -----------------------------------

def test_the_leg_statics_are_the_kinematics_derivatives():
    """The foot Jacobian is the derivative of the reference forward kinematics, and the legs' gravity
    force on the joints is the derivative of the links' potential energy (both by central differences
    of independent code: leg_forward_kinematics, the links' mass-weighted CoMs). Catches a Jacobian
    column about the wrong axis or origin, and a gravity torque with the wrong sign or link set."""
    from hyq_cosim.calibration.robot import leg_statics
    from hyq_cosim.robot.description import leg_forward_kinematics, load_hyq, rpy_to_matrix
    robot = load_hyq()
    rng = np.random.default_rng(5)
    g = rpy_to_matrix(0.1, -0.15, 0.0).T @ np.array([0.0, 0.0, -9.81])
    for leg in robot.legs:
        q = rng.uniform(-0.5, 0.5, 3) + np.array([0.0, 0.6, -1.2])
        foot, J, Q_g, _ = leg_statics(leg, q, g)
        np.testing.assert_allclose(foot, leg_forward_kinematics(leg, q), atol=1e-12)
        h = 1e-6
        for k in range(3):
            dq = np.zeros(3)
            dq[k] = h
            dfoot = (leg_forward_kinematics(leg, q + dq) - leg_forward_kinematics(leg, q - dq)) / (2 * h)
            np.testing.assert_allclose(J[:, k], dfoot, atol=1e-8)
            # Q_g = -dV/dq with V = -g . sum m_i c_i
            dV = -(g @ (leg_statics(leg, q + dq, g)[3] - leg_statics(leg, q - dq, g)[3])) / (2 * h)
            assert Q_g[k] == pytest.approx(-dV, abs=1e-6)


@pytest.fixture(scope="module")
def trunk_rehearsals(tmp_path_factory):
    """5 s rehearsals on two robots whose trunk mass (+-5 kg) and CoM (x +-4 cm, y +-2 cm) the test draws
    (a seeded generator); the calibration sees only their CAN logs. (A third, on the nominal trunk, cost
    17 s of the suite and checked nothing these two do not.)"""
    from hyq_cosim.robot.description import load_hyq
    from hyq_cosim.trials import trial as T
    trunk = load_hyq().trunk.inertial
    rng = np.random.default_rng(2023)
    truths = [{"robot.trunk_mass": trunk.mass + rng.uniform(-5, 5),
               "robot.trunk_com_x": trunk.com[0] + rng.uniform(-0.04, 0.04),
               "robot.trunk_com_y": trunk.com[1] + rng.uniform(-0.02, 0.02)} for _ in range(2)]
    root = tmp_path_factory.mktemp("trunk")
    runs = []
    for k, truth in enumerate(truths):
        result = T.rehearse("flat-0.5", duration=5.0, out=root / f"trial{k}", plant=load_plant(truth))
        assert result.status == "ok", (truth, result.summary["faults"], result.summary.get("cause"))
        runs.append((root / f"trial{k}", truth))
    return runs


def test_the_trunk_mass_and_com_are_recovered_from_the_logs(trunk_rehearsals, tmp_path):
    """Issue 23's check for the robot: on each hidden trunk every parameter the report calls identifiable
    is within 5 % of the truth (the mass) or its 95 % interval holds the truth (a CoM coordinate, whose
    truth may be 0), the held-out halves' force and moment imbalance drops below the model's (by 3x on
    a perturbed trunk), and the plant file holds the three estimates. Catches a sign error in
    the moment balance (the CoM comes out mirrored), the free c_z that leaks the tilt into c_x and c_y
    (3 cm off on the 2017 CoM), leg masses counted into the trunk, and intervals too narrow to hold the
    truth."""
    for k, (trial, truth) in enumerate(trunk_rehearsals):
        r = calibrate([trial], fit="robot", out=tmp_path / f"cal{k}")
        params = {p["key"]: p for p in r.report["robot"]["parameters"]}
        assert params["robot.trunk_mass"]["identifiable"], params["robot.trunk_mass"]
        assert not params["robot.trunk_com_z"]["identifiable"]
        for key, value in truth.items():
            p = params[key]
            if not p["identifiable"]:
                continue
            lo, hi = p["ci95"]
            if key == "robot.trunk_mass":
                assert abs(p["estimate"] - value) <= 0.05 * value, (key, p, value)
            else:
                assert lo <= value <= hi, (key, p, value)
        assert set(r.plant.values) == {"robot.trunk_mass", "robot.trunk_com_x", "robot.trunk_com_y"}
        h = r.report["robot"]["held_out"]
        assert h["calibrated"]["force_n"] < 10.0 and h["calibrated"]["moment_nm"] < 3.0, h
        # a perturbed trunk: the model's values leave a clear imbalance
        assert h["nominal"]["force_n"] + h["nominal"]["moment_nm"] > \
            3 * (h["calibrated"]["force_n"] + h["calibrated"]["moment_nm"]), h


def test_the_robot_fit_refuses_a_log_without_the_imu_before_any_fit(trunk_rehearsals, tmp_path):
    """Catches a robot fit that guesses gravity's direction (level trunk) when the IMU frames are missing."""
    from log_helpers import copy_log_without
    from hw import protocol as P
    stripped = copy_log_without(trunk_rehearsals[0][0], tmp_path / "no-imu", P.COB_IMU)
    with pytest.raises(ValueError, match="no IMU frame"):
        calibrate([stripped], fit="robot", out=tmp_path / "cal")
    assert not (tmp_path / "cal").exists()


@pytest.mark.slow
def test_the_calibrated_model_predicts_a_held_out_gait_on_the_hidden_plant(tmp_path):
    """Issue 23's prediction check (slow: four rehearsals and an 18-parameter fit, about 3 min; the default
    suite covers its parts in the tests above). A plant the test draws hides every default-fitted actuator
    parameter of each joint kind (flow gain, viscous and Coulomb friction, leakage, valve bandwidth, bulk
    modulus: each +-30 %) and the trunk's mass (+-5 kg). Calibrating actuators and robot from a 6 s
    flat-0.5 rehearsal, then rehearsing a gait the fit never saw (flat-0.8) on the calibrated model, must
    give joint torques within 1/3 of the nominal model's RMS error against the hidden plant's rehearsal,
    and a CoT within 3 %; every identifiable estimate is within 5 % of the truth or its interval holds it.
    Measured (seed 11): 1.65 N m against 6.35 N m, CoT -1.3 % (nominal -9.5 %); 5 parameters identifiable."""
    import csv
    import json

    from hyq_cosim.calibration.actuators import DEFAULT_PARAMETERS
    from hyq_cosim.plants import parameter
    from hyq_cosim.robot.description import load_hyq
    from hyq_cosim.trials import trial as T
    rng = np.random.default_rng(11)
    truth = {}
    for kind in ACTUATOR_KINDS:
        for name in DEFAULT_PARAMETERS:
            key = f"actuators.{kind}.{name}"
            truth[key] = float(parameter(key).nominal * rng.uniform(0.7, 1.3))
    truth["robot.trunk_mass"] = load_hyq().trunk.inertial.mass + float(rng.uniform(-5, 5))
    assert T.rehearse("flat-0.5", duration=6.0, out=tmp_path / "fit", plant=load_plant(truth)).status == "ok"
    r = calibrate([tmp_path / "fit"], fit="actuators,robot", out=tmp_path / "cal")
    identified = [p for p in r.report["parameters"] + r.report["robot"]["parameters"] if p["identifiable"]]
    assert len(identified) >= 3, [p["key"] for p in identified]
    for p in identified:
        if p["key"] in truth:
            lo, hi = p["ci95"]
            assert abs(p["estimate"] - truth[p["key"]]) <= 0.05 * abs(truth[p["key"]]) or lo <= truth[p["key"]] <= hi, p

    def rehearse_gait(name, plant):
        out = tmp_path / f"gait-{name}"
        assert T.rehearse("flat-0.8", duration=5.0, out=out, plant=plant).status == "ok"
        rows = list(csv.reader(open(out / "telemetry.csv")))
        first = rows[0].index("tau0")
        return np.array(rows[1:], float)[:, first:first + 12], json.loads((out / "summary.json").read_text())["cot_mech"]

    tau_true, cot_true = rehearse_gait("truth", load_plant(truth))
    settled = slice(250, len(tau_true))            # after the first second
    errors = {}
    for name, plant in (("calibrated", r.plant), ("nominal", load_plant("nominal"))):
        tau, cot = rehearse_gait(name, plant)
        errors[name] = (float(np.sqrt(np.mean((tau[settled] - tau_true[settled]) ** 2))), cot / cot_true - 1)
    assert errors["calibrated"][0] <= errors["nominal"][0] / 3, errors
    assert abs(errors["calibrated"][1]) <= 0.03, errors


def baseline_bowl(scenario, params, seed, policy_cost=float("inf"), plant=None, **kwargs):
    """An analytic stand-in for the learnings of the loop's smoke test: the cost is the distance from the
    baseline, so the learned policies stay next to it and every trial of the loop walks."""
    x = np.asarray(params, float)
    cost = 100.0 + float(np.sum(((x - scenario.params) / np.maximum(np.abs(scenario.params), 1e-3)) ** 2))
    return {"status": "ok", "cost": cost, "terms": {"total": cost}, "seed": seed, "sim_time_s": 7.0, "wall_s": 0.0,
            "cot_mech": 0.2 * cost / 100, "cot_hydraulic": 1.0, "mean_speed_mps": 0.5}


def test_the_calibration_loop_runs_its_steps_once_and_learns_on_the_calibrated_plant(tmp_path):
    """The loop's smoke test (the committed docs/calibration/loop-hyq-2017 is its full run): a
    calibration trial on hyq-2017, the robot fit from its log, two learnings (an analytic rollout stands
    in for the co-simulation here), and a trial of each policy on the plant. Catches a loop that learns
    the "calibrated" policy without the calibrated plant, trials on the model instead of the plant,
    redoes finished steps on a rerun (a resumed loop would then repeat robot time), takes a trial that
    Ctrl-C cut short for a result, resumes another plant's loop or writes into a learning's directory,
    or writes a report that misses a policy; and a bad plant refused only after a trial."""
    import json

    from hyq_cosim.calibration.loop import calibration_loop
    with pytest.raises(ValueError, match="no-such-robot"):
        calibration_loop("no-such-robot", out=tmp_path / "bad")
    assert not (tmp_path / "bad").exists()
    kw = dict(out=tmp_path / "loop", workers=1, fit="robot", trial_s=2.5,
              learn_kwargs={"rollout": baseline_bowl, "max_rollouts": 11, "progress": False})
    report = calibration_loop("hyq-2017", **kw)
    mass = report["calibrated_plant"]["robot.trunk_mass"]
    assert abs(mass - 60.96) <= 0.05 * 60.96                     # hyq-2017's trunk, from the trial's log
    config = json.loads((tmp_path / "loop" / "learn-calibrated" / "config.json").read_text())
    assert json.dumps(config).count("trunk_mass") >= 1            # the calibrated plant went into that learning
    assert "trunk_mass" not in (tmp_path / "loop" / "learn-nominal" / "config.json").read_text()
    rows = {t["policy"]: t for t in report["trials"]}
    assert set(rows) == {"baseline", "nominal-learned", "calibrated-learned"}
    for name, t in rows.items():
        s = json.loads((tmp_path / "loop" / f"trial-{name}" / "summary.json").read_text())
        assert s["status"] == "ok" and s["plant"]["name"] == "hyq-2017", (name, s["status"])
    assert rows["baseline"]["gain_vs_baseline"] == 0.0
    stamps = {p: p.stat().st_mtime_ns for p in (tmp_path / "loop").glob("*/summary.json")}
    again = calibration_loop("hyq-2017", **kw)
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps    # nothing trialled or learned twice
    assert again["trials"] == report["trials"]
    # a trial a Ctrl-C ended (its summary says so) is no result: kept aside and trialled again
    cut = tmp_path / "loop" / "trial-baseline" / "summary.json"
    cut.write_text(json.dumps({**json.loads(cut.read_text()), "status": "interrupted"}))
    resumed = calibration_loop("hyq-2017", **kw)
    assert resumed["trials"][0]["status"] == "ok" and (tmp_path / "loop" / "trial-baseline.interrupted").is_dir()
    # another plant, or another command's directory, is refused before any trial
    with pytest.raises(ValueError, match="holds the loop of plant 'hyq-2017'"):
        calibration_loop("payload-5kg", **kw)
    learned = tmp_path / "loop" / "learn-nominal"
    with pytest.raises(ValueError, match="holds a learn run"):
        calibration_loop("hyq-2017", **{**kw, "out": learned})
    assert (tmp_path / "loop" / "loop.png").stat().st_size > 5000 and "calibrated-learned" in \
        (tmp_path / "loop" / "loop.md").read_text()


def test_a_learned_actuator_model_fitted_to_the_log_drives_a_held_out_gait_on_the_hidden_plant(perturbed_rehearsal,
                                                                                                tmp_path):
    """The data-driven model (``--fit learned``) from the 3 s flat-0.5 log: its FMUs pass fmpy's validation,
    their replay of the held-out half beats the ideal torque source that the model's default weights are
    (a fit that loses to its own starting point is broken), and, as the co-simulation's actuators, they walk
    a gait the log never saw (flat-0.8) on the nominal robot, whose joint torques they must predict closer to
    the hidden plant's than the nominal hydraulic model does, with the CoT within 3 %."""
    import hyq_cosim
    from fmus.registry import validate
    from hyq_cosim.calibration import LEARNED_DIR
    from hyq_cosim.calibration import learned as L
    trial, truth = perturbed_rehearsal
    out = tmp_path / "cal"
    result = calibrate([trial], fit="learned", out=out)
    learned = result.report["learned"]
    for kind in ACTUATOR_KINDS:
        assert validate(out / LEARNED_DIR / learned["kinds"][kind]["fmu"]) == []
    assert learned["closed_loop"]["status"] == "ok", learned["closed_loop"]      # calibrate's own check
    # the default weights' replay: the board firmware's torque reference itself
    log = read_trial_log(trial)
    from hyq_cosim.calibration import actuators as A
    from hyq_cosim.cosim.master import joint_infos
    from hyq_cosim.robot.description import load_hyq
    robot = load_hyq()
    joints = joint_infos(robot)
    warm, middle, last = A.split(log)
    first = log.driven_range()[0]
    tau_ref, _ = L.step_inputs(log, joints, first, last, robot.joint_lower, robot.joint_upper, robot.joint_effort)
    steps, cycles = L._rows(log, first, middle, last)
    ideal_error = tau_ref[steps] - log.tau[cycles]
    kinds = A.kind_index(joints)
    for i, kind in enumerate(ACTUATOR_KINDS):
        ideal = np.sqrt(np.mean(ideal_error[:, kinds == i] ** 2))
        assert learned["held_out"][0]["learned"][kind]["tau_rms_nm"] < ideal, kind
    runs = {"truth": hyq_cosim.simulate("flat-0.8", duration=3.0, plant=load_plant(truth)),
            "nominal": hyq_cosim.simulate("flat-0.8", duration=3.0),
            "learned": hyq_cosim.simulate("flat-0.8", duration=3.0,
                                          actuators=str(out / LEARNED_DIR / learned["actuator_set"]))}
    assert all(r.status.value == "ok" for r in runs.values()), {k: r.cause for k, r in runs.items()}
    tau_true = runs["truth"].recording["tau"]
    error = {k: float(np.sqrt(np.mean((r.recording["tau"] - tau_true) ** 2))) for k, r in runs.items()}
    cot = {k: r.summary["cot_mech"] for k, r in runs.items()}
    # measured: 2.54 N m against the nominal model's 5.55; CoT -0.3 % (the nominal model's -6.1 %)
    assert error["learned"] < error["nominal"], error
    assert abs(cot["learned"] / cot["truth"] - 1) < 0.03, cot

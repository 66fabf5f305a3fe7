"""Calibration from trial logs (issue 23, actuators): hidden actuator perturbations are recovered from a
rehearsal's own CAN log, and bad input is refused before any replay."""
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
    with pytest.raises(ValueError, match="actuators only"):
        calibrate([tmp_path / "nowhere"], out=tmp_path / "cal", fit="robot")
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

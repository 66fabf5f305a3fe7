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
def perturbed_rehearsal(tmp_path_factory):
    """A 3 s rehearsal on a plant whose flow gain and viscous friction the test draws per joint kind,
    uniform in +-30 % of nominal (a seeded generator, so a failure reproduces)."""
    from hyq_cosim.trials.trial import rehearse
    rng = np.random.default_rng(23)
    truth = {f"actuators.{kind}.{name}": float(rng.uniform(0.7, 1.3)) for kind in ACTUATOR_KINDS for name in FITTED}
    out = tmp_path_factory.mktemp("calib") / "trial"
    result = rehearse("flat-0.5", duration=3.0, out=out, plant=load_plant(truth))
    assert result.status == "ok", result.summary.get("cause")
    return out, truth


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

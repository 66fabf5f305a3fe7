"""Calibration of the sensing from a trial's log (issue 23, ``--fit sensing``): the noise levels of the
sensor-noise plant (its datasheet values) come back from its rehearsal's CAN log, a plant without sensing
errors shows none, and a log without the IMU's rates is refused before any fit."""
from __future__ import annotations

import pytest

from hyq_cosim.calibration import calibrate
from hyq_cosim.plants import load_plant


def _rehearse(tmp_path_factory, plant: str, duration: float):
    from hyq_cosim.trials import trial as T
    out = tmp_path_factory.mktemp("sensing") / plant
    result = T.rehearse("flat-0.5", duration=duration, out=out, plant=load_plant(plant))
    assert result.status == "ok", result.summary.get("cause")
    return out


@pytest.fixture(scope="module")
def noisy_rehearsal(tmp_path_factory):
    return _rehearse(tmp_path_factory, "sensor-noise", 5.0)


def test_the_sensor_noise_plants_noise_levels_come_back_from_its_log(noisy_rehearsal, tmp_path):
    """Catches a third difference normalised with the wrong variance factor (20 for white noise), a difference
    of another order, rates read from the wrong IMU field, the pooled joint
    velocities of the knees (their loop feeds the noise back: +19 %) taken for the plant's value, and a gyro
    noise called identifiable although the trunk controller inflates it. A 5 s log's 4 s of trot give about
    570 independent third differences per signal, so an estimate's standard error is about 1.17 / sqrt(570)
    = 5 %: the estimates must be within two of them (10 %) of the plant's datasheet values, and every
    parameter the report calls identifiable within 10 % or its interval must hold the truth."""
    truth = load_plant("sensor-noise")
    result = calibrate([noisy_rehearsal], fit="sensing", out=tmp_path / "cal")
    params = {p["key"]: p for p in result.report["sensing"]["parameters"]}
    for key in ("sensing.joint_velocity_noise", "sensing.imu_orientation_noise"):
        p = params[key]
        assert p["identifiable"], p
        assert abs(p["estimate"] / truth.get(key) - 1) < 0.10, (p, truth.get(key))
    for p in params.values():
        if p["identifiable"]:
            lo, hi = p["ci95"]
            true = truth.get(p["key"])
            assert abs(p["estimate"] - true) <= 0.10 * true or lo <= true <= hi, (p, true)
    gyro = params["sensing.imu_gyro_noise"]
    assert not gyro["identifiable"] and "upper bound" in gyro["why_not"]
    assert gyro["estimate"] >= 0.9 * truth.get("sensing.imu_gyro_noise")
    # the encoder (7.85e-5 rad counts) is finer than the bus's 1e-4 rad step: not identifiable, and said why
    assert not params["sensing.encoder_noise"]["identifiable"]
    assert "quantisation" in params["sensing.encoder_noise"]["why_not"]
    # the plant file takes what is identifiable, and loads
    plant = load_plant(tmp_path / "cal" / "plant.toml")
    assert plant.get("sensing.joint_velocity_noise") == pytest.approx(params["sensing.joint_velocity_noise"]["estimate"])
    assert plant.get("sensing.imu_gyro_noise") == 0.0


def test_a_plant_without_sensing_errors_shows_none(tmp_path_factory, tmp_path):
    """Catches a motion floor taken for noise: on the nominal plant (no sensing error) no noise level is called
    identifiable, each is below a tenth of the datasheet value (the encoder's: below the bus's 1e-4 rad step,
    which a log cannot resolve, and said so), and the gyro bias interval holds 0."""
    trial = _rehearse(tmp_path_factory, "nominal", 3.0)
    datasheet = load_plant("sensor-noise")
    result = calibrate([trial], fit="sensing", out=tmp_path / "cal")
    for p in result.report["sensing"]["parameters"]:
        if p["key"] == "sensing.imu_gyro_bias":
            lo, hi = p["ci95"]
            assert lo <= 0.0 <= hi, p
            continue
        assert not p["identifiable"], p
        if p["key"] == "sensing.encoder_noise":
            assert "quantisation" in p["why_not"], p
            continue
        assert p["estimate"] < 0.1 * datasheet.get(p["key"]), (p, datasheet.get(p["key"]))
    assert not load_plant(tmp_path / "cal" / "plant.toml").sets("sensing.")


def test_a_log_without_the_imu_rates_is_refused_before_any_fit(noisy_rehearsal, tmp_path):
    """Catches a sensing fit that reads NaN rates as data (or fails only after the actuator fit's minutes)."""
    from log_helpers import copy_log_without
    from hw import protocol as P
    stripped = copy_log_without(noisy_rehearsal, tmp_path / "no-imu", P.COB_IMU)
    with pytest.raises(ValueError, match="IMU frames"):
        calibrate([stripped], fit="actuators,sensing", out=tmp_path / "cal")
    assert not (tmp_path / "cal").exists()

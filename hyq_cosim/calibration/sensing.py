"""The sensing errors a trial's log shows (``calibrate --fit sensing``): noise levels and the gyro bias.

White noise of standard deviation s on a signal sampled every h adds 20 s^2 to the variance of its third
difference x_{c+1} - 3 x_c + 3 x_{c-1} - x_{c-2}, while smooth motion adds only about (w h)^6 of its own
(w: the motion's frequency; a 2 Hz trot at 4 ms: 1e-7). Each noise level is the third difference's
variance / 20, taken robustly (a median absolute deviation: a touch-down bends the motion within a cycle,
and those few samples are outliers, not noise), less the bus's own quantisation (hw/protocol.py: q 1e-4
rad, qd 1e-3 rad/s, roll and pitch 1e-4 rad, rates 1e-3 rad/s: step^2 / 12). An encoder's resolution cannot
be told from white noise, so the encoder estimate is the white noise equivalent to both. The joints are
taken per kind and the plant gets the HAA's value: the knees' and hips' fast stance dynamics leak into their
third differences (on the nominal plant, which has no sensing error at all, 7e-4 rad/s on the velocities,
and on the sensor-noise plant +9 % and +19 % over the HAA's: the controller feeds the velocity noise back
into the joints' motion through its damping, and the stiffer the joint's loop the more). The same loop
makes the gyro's estimate an upper bound, reported but never called identifiable: the trunk controller
turns the rate noise into trunk motion with the same white spectrum (its third to sixth differences agree),
6.6 % over the truth on a 20 s sensor-noise rehearsal. The gyro's bias is the mean rate less the
mean change of the attitude it integrates to (the attitude's offset cancels). Intervals: batch means over
blocks of ``BLOCK`` s. Tried and not kept: the defect between a signal's difference and its rate's mean,
which separates the two noises by its lag-1 covariance. For the IMU the attitude's noise over a 4 ms
difference (0.6 rad/s) buries the gyro's (0.006 rad/s), and for the joints the trapezoid's motion error
(0.012 rad/s with no sensing error) was larger than the third difference's. Not identifiable from a
trot's log: encoder and attitude offsets (no reference for the absolute angle), the attitude's drift
(indistinguishable from the trunk's own slow motion), torque noise (the torque's fast dynamics dominate
its third difference) and latency (no time stamps of the boards' clock)."""
from __future__ import annotations

import math

import numpy as np

from hw import protocol as P

from hyq_cosim.calibration.log import TrialLog
from hyq_cosim.calibration.robot import SETTLE

BLOCK = 0.5                 # s per batch-means block
# estimates the closed loop inflates: reported, never called identifiable
UPPER_BOUNDS = {"imu_gyro_noise": "an upper bound: the trunk controller turns the rate noise into trunk motion "
                                  "of the same spectrum, which the log cannot tell from the sensor's (+6.6 % on "
                                  "the sensor-noise plant)",
                "joint_velocity_noise_hfe": "an upper bound: the joint's loop feeds the noise back into its motion",
                "joint_velocity_noise_kfe": "an upper bound: the joint's loop feeds the noise back into its motion"}
MAD_TO_SIGMA = 1.482602218505602
IDENTIFIABLE_HALF_WIDTH = 0.10
T975 = {k: v for k, v in ((2, 12.706), (3, 4.303), (4, 3.182), (5, 2.776), (6, 2.571), (7, 2.447), (8, 2.365),
                          (9, 2.306), (10, 2.262), (12, 2.201), (15, 2.145), (20, 2.093), (30, 2.045))}


def _field_step(frame: str, name: str) -> float:
    return next(f.scale for f in P.FRAMES[frame][1] if f.name == name)


Q_STEP, QD_STEP = _field_step("FB", "q"), _field_step("FB", "qd")
ANGLE_STEP, RATE_STEP = _field_step("IMU", "roll"), _field_step("IMU", "roll_rate")


def _t975(n_blocks: int) -> float:
    """Student's t quantile for n_blocks - 1 degrees of freedom (the nearest tabulated, conservative)."""
    keys = [k for k in sorted(T975) if k <= n_blocks]
    return T975[keys[-1]] if keys else math.inf


def robust_var(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float((MAD_TO_SIGMA * np.median(np.abs(x - np.median(x)))) ** 2) if len(x) else math.nan


def third_difference_sigma(x: np.ndarray) -> float:
    """The white noise of a signal [sample, channel], pooled over its channels (the module's docstring)."""
    return math.sqrt(robust_var(np.diff(x, 3, axis=0).ravel()) / 20.0)


def _blocks(start: int, stop: int, per_block: int) -> list[tuple[int, int]]:
    return [(b, b + per_block) for b in range(start, stop - per_block + 1, per_block)]


def _interval(values: list[float], estimate: float) -> tuple[float, float]:
    """The 95 % batch-means interval of the blocks' values, centred on the whole log's estimate."""
    vals = np.array([v for v in values if math.isfinite(v)])
    if len(vals) < 2:
        return (-math.inf, math.inf)
    half = _t975(len(vals)) * float(np.std(vals, ddof=1)) / math.sqrt(len(vals))
    return (estimate - half, estimate + half)


def _sigma(sigma: float, step: float) -> float:
    """A noise level less the bus's quantisation of ``step`` (0 if below it)."""
    return math.sqrt(max(sigma * sigma - step * step / 12.0, 0.0))


def check_logs(logs: list[TrialLog]) -> None:
    """Refuse, before any fit, a log without the IMU's rates or with too short a trot after the start-up."""
    for log in logs:
        first, last = log.driven_range()
        start = first + int(round(SETTLE / log.period))
        if log.imu_rates is None or not np.isfinite(log.imu_rates[start:last]).all() \
                or not np.isfinite(log.imu[start:last]).all():
            raise ValueError(f"{log.path}: IMU frames (roll, pitch and their rates) are missing in the driven part; "
                             "the sensing fit needs one every cycle (hw/protocol.py IMU frame)")
        per_block = max(4, int(round(BLOCK / log.period)))
        if last - start < 2 * per_block:
            raise ValueError(f"{log.path}: {max(last - start, 0) * log.period:.1f} s of driven trial after the "
                             f"{SETTLE:.1f} s start-up; the sensing fit needs at least {2 * BLOCK:.1f} s (two blocks)")


def fit_sensing(logs: list[TrialLog], joints) -> dict:
    """Per parameter: estimate, 95 % interval, identifiable or why not (see the module's docstring)."""
    kinds = np.array([("haa", "hfe", "kfe").index(j.kind) for j in joints])
    per_key: dict[str, list] = {k: [] for k in ("encoder_noise", "joint_velocity_noise", "imu_orientation_noise",
                                                "imu_gyro_noise", "imu_gyro_bias", "joint_velocity_noise_hfe",
                                                "joint_velocity_noise_kfe")}
    whole: dict[str, list] = {k: [] for k in per_key}
    check_logs(logs)
    cycles = 0
    for log in logs:
        first, last = log.driven_range()
        start = first + int(round(SETTLE / log.period))
        h = log.period
        per_block = max(4, int(round(BLOCK / h)))

        def estimates(a: int, b: int) -> dict[str, float]:
            haa = kinds == 0
            rates = log.imu_rates[a:b]
            drift = (log.imu[b - 1] - log.imu[a]) / ((b - 1 - a) * h)
            # the trapezoid rule's mean rate over [a, b - 1] against the attitude's change over it
            mean_rate = (0.5 * (rates[0] + rates[-1]) + rates[1:-1].sum(axis=0)) / (b - 1 - a)
            out = {"encoder_noise": _sigma(third_difference_sigma(log.q[a:b, haa]), Q_STEP),
                   "joint_velocity_noise": _sigma(third_difference_sigma(log.qd[a:b, haa]), QD_STEP),
                   "imu_orientation_noise": _sigma(third_difference_sigma(log.imu[a:b]), ANGLE_STEP),
                   "imu_gyro_noise": _sigma(third_difference_sigma(rates), RATE_STEP),
                   "imu_gyro_bias": float(np.mean(mean_rate - drift))}
            for k, kind in enumerate(("hfe", "kfe"), start=1):     # reported, not fitted: motion leaks in
                out[f"joint_velocity_noise_{kind}"] = _sigma(third_difference_sigma(log.qd[a:b, kinds == k]), QD_STEP)
            return out

        for key, value in estimates(start, last).items():
            whole[key].append((value, last - start))
        for a, b in _blocks(start, last, per_block):
            for key, value in estimates(a, b).items():
                per_key[key].append(value)
        cycles += last - start
    floors = {"encoder_noise": Q_STEP, "joint_velocity_noise": QD_STEP, "imu_orientation_noise": ANGLE_STEP,
              "imu_gyro_noise": RATE_STEP}
    params, others = [], {}
    for key, blocks in per_key.items():
        weights = np.array([n for _, n in whole[key]], float)
        estimate = float(np.average([v for v, _ in whole[key]], weights=weights))
        lo, hi = _interval(blocks, estimate)
        half = 0.5 * (hi - lo)
        floor = floors.get(key, QD_STEP if key.startswith("joint_velocity_noise") else None)
        if key in UPPER_BOUNDS:
            why = UPPER_BOUNDS[key]
        elif floor is not None and estimate < floor / math.sqrt(12):
            why = (f"below the bus's quantisation ({floor:g} per step: {floor / math.sqrt(12):.2g} "
                   "rms), which the log cannot see under")
        elif not half <= IDENTIFIABLE_HALF_WIDTH * abs(estimate):
            why = f"the 95 % interval is wider than +-{IDENTIFIABLE_HALF_WIDTH:.0%} of the estimate"
        else:
            why = ""
        row = {"key": f"sensing.{key}", "nominal": 0.0, "estimate": estimate,
               "ci95": [lo, hi], "identifiable": not why, "why_not": why}
        if key.startswith("joint_velocity_noise_"):         # the same plant key, from the other joint kinds
            row.update(key="sensing.joint_velocity_noise", joints=key.rsplit("_", 1)[1])
            others[key] = row
        else:
            params.append(row)
    return {"parameters": params, "per_kind": others, "cycles": cycles, "blocks": len(per_key["encoder_noise"]), "block_s": BLOCK,
            "not_identified": {
                "sensing.encoder_bias": "no reference for the absolute joint angle in a trot's log",
                "sensing.imu_orientation_bias": "no reference for the absolute attitude (a standing log on level "
                                                "ground against the legs' kinematics would give one)",
                "sensing.imu_orientation_drift": "indistinguishable from the trunk's own slow motion",
                "sensing.torque_noise": "the torque has no measured rate to compare it with",
                "sensing.encoder_resolution": "indistinguishable from white noise: folded into encoder_noise",
                "sensing.latency": "the log has no time stamps of the boards' clock"}}

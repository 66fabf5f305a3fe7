"""A data-driven actuator model fitted to trial logs, exported as an FMI 3.0 FMU (``calibrate --fit learned``).

Hwangbo et al. (Science Robotics 2019) made ANYmal's sim-to-real transfer work with an "actuator net": the
joint torque as a function of the recent history of the command and the joint velocity, learned from
logs. Here the command is the board's torque reference (the firmware's impedance law is known code, the
``joint_controller`` FMU; what nobody knows are the valve, the cylinder and the linkage behind it), and
the function is linear in a fixed set of features (``fmus/actuator_learned``): a nonlinear FIR model,
12 taps of each input reaching 28 ms back (1 ms apart near the present, where the torque loop is fast,
4 ms further back), the velocity's square, a smoothed Coulomb term, the command times the speed and the
velocity, and the command's square (a loaded valve passes less flow). Without its own past output among the inputs the model is stable whatever
its weights, and linear in them, so the fit is one linear least-squares problem per joint kind
(``scipy.linalg.lstsq``: a unique, exact solution; no iterations to tune or to stop early).

The features are those the FMU computes in a replay: the torque reference of every 1 ms tick comes from
the ``joint_controller`` FMU itself, stepped through the log's setpoints and its interpolated joint motion
(:func:`hyq_cosim.calibration.replay.board_inputs`), and the target is the torque each board reported at
the next SYNC. So the FMU's replay of a log equals :func:`predict` to rounding (tests/test_learned_actuator.py).
"""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from hyq_cosim.calibration.log import TrialLog
from hyq_cosim.calibration.replay import TICKS, board_inputs
from hyq_cosim.plants import ACTUATOR_KINDS

FMU_MODEL = "actuator_learned"
LAGS = (0, 1, 2, 3, 4, 6, 8, 12, 16, 20, 24, 28)    # model.c's LAGS, in board ticks (1 ms)
TAPS = len(LAGS)
N_WEIGHTS = 2 * TAPS + 6
TAU_SCALE, QD_SCALE, EPS_V = 150.0, 5.0, 0.05     # the FMU's defaults (variables.toml)
DECAYS = (0.8, 0.9, 0.95)           # the prior's decay per ms of lag, and its weight: chosen by :func:`select`
MUS = (1e-6, 1e-5, 1e-4)
BASE_SET = "hydraulic"              # whose board firmware (joint_controller parameters) the model sits behind
SET_FILE = "actuators-learned.toml"


def ideal_weights() -> np.ndarray:
    """The FMU's default: tau = tau_ref."""
    w = np.zeros(N_WEIGHTS)
    w[1] = 1.0
    return w


def features(tau_ref: np.ndarray, qd: np.ndarray, steps: np.ndarray, spacing: int = 1,
             tau_scale: float = TAU_SCALE, qd_scale: float = QD_SCALE, eps_v: float = EPS_V) -> np.ndarray:
    """phi [row, joint, N_WEIGHTS] after the steps ``steps`` (0-based) of a run whose per-step inputs are
    ``tau_ref`` and ``qd`` [step, joint]: model.c's features, taps ``spacing`` steps apart, the first step's
    input standing in for taps before it."""
    lags = np.array(LAGS) * spacing
    idx = np.maximum(steps[:, None] - lags[None, :], 0)            # [row, tap]
    r = np.moveaxis(tau_ref[idx] / tau_scale, 1, 2)                # [row, joint, tap]
    v = np.moveaxis(qd[idx] / qd_scale, 1, 2)
    r0, v0 = r[..., 0], v[..., 0]
    extra = np.stack([v0 * np.abs(v0), np.tanh(v0 * qd_scale / eps_v), r0 * np.abs(v0), r0 * np.abs(r0), r0 * v0],
                     axis=-1)
    return np.concatenate([np.ones(r0.shape + (1,)), r, v, extra], axis=-1)


def predict(weights: np.ndarray, phi: np.ndarray, tau_scale: float = TAU_SCALE) -> np.ndarray:
    """tau [row, joint] of the features ``phi``, summed in model.c's order."""
    s = np.zeros(phi.shape[:-1])
    for k in range(N_WEIGHTS):
        s = s + weights[k] * phi[..., k]
    return tau_scale * s


def learned_set_spec(fmus: dict[str, str], description: str) -> dict:
    """An actuator-set spec: per joint kind, the base set's board firmware -> the learned FMU ``fmus[kind]``."""
    from actuators.sets import load_set_spec
    base, _ = load_set_spec(BASE_SET)
    groups = []
    for kind in ACTUATOR_KINDS:
        firmware = next(g["joint_controller"] for g in base["group"] if kind in g["joints"])
        groups.append({"name": kind, "joints": [kind], "joint_controller": dict(firmware),
                       "learned_actuator": {"fmu": fmus[kind]}})
    return {"description": description, "group": groups}


def step_inputs(log: TrialLog, joints, first: int, last: int, lower, upper, effort) -> tuple[np.ndarray, np.ndarray]:
    """The torque reference and joint velocity [step, joint] of every 1 ms tick of the replay of cycles
    [first, last): the boards' firmware (the ``joint_controller`` FMU) stepped through the logged setpoints
    and the interpolated motion. Step 4 i + 3 ends at the SYNC of cycle first + 1 + i."""
    from actuators.sets import ActuatorSet
    spec = learned_set_spec({kind: FMU_MODEL for kind in ACTUATOR_KINDS}, "the firmware alone (default weights)")
    setpoints, q, qd = board_inputs(log, first, last, lower, upper, effort)
    tau_ref = np.empty_like(q)
    with ActuatorSet("learned-default", joints, step=1e-3, spec=(spec, Path("."))) as acts:
        for k in range(len(q)):
            acts.set_setpoints(*setpoints[k])
            acts.step(q[k], qd[k])
            tau_ref[k] = acts.signals["tau_ref"]
    return tau_ref, qd


def _rows(log: TrialLog, first: int, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
    """Replay steps and log cycles of the SYNCs of cycles [start, stop), the replay begun at ``first``."""
    cycles = np.arange(start, stop)
    return TICKS * (cycles - first - 1) + TICKS - 1, cycles


def fit_learned(logs: list[TrialLog], joints, lower, upper, effort, out: Path, split) -> dict:
    """Fit the weights of each joint kind on the fitted part of every log (``split(log)`` -> (warm, middle,
    last)); build ``out/actuator_learned_KIND.fmu`` (the weights as the FMU's start values) and the set
    ``out/actuators-learned.toml``. Returns the report: per kind the weights, the fit's and the held-out
    torque RMS error of :func:`predict`, the static gain the weights imply and the prior chosen."""
    from fmus.registry import build_fmu, validate

    kinds = np.array([ACTUATOR_KINDS.index(j.kind) for j in joints])
    fit_rows = {k: ([], []) for k in range(len(ACTUATOR_KINDS))}
    held = {k: ([], []) for k in range(len(ACTUATOR_KINDS))}
    for log in logs:
        warm, middle, last = split(log)
        first = log.driven_range()[0]
        tau_ref, qd = step_inputs(log, joints, first, last, lower, upper, effort)
        for (start, stop), store in (((warm, middle), fit_rows), ((middle, last), held)):
            steps, cycles = _rows(log, first, start, stop)
            phi = features(tau_ref, qd, steps)
            for k in store:
                store[k][0].append(phi[:, kinds == k].reshape(-1, N_WEIGHTS))
                store[k][1].append(log.tau[cycles][:, kinds == k].reshape(-1))
    out.mkdir(parents=True, exist_ok=True)
    report = {"model": FMU_MODEL, "lags_ms": list(LAGS),
              "tau_scale_nm": TAU_SCALE, "qd_scale_rad_s": QD_SCALE, "eps_v_rad_s": EPS_V, "kinds": {}}
    fmu_files = {}
    for k, kind in enumerate(ACTUATOR_KINDS):
        A, y = np.concatenate(fit_rows[k][0]), np.concatenate(fit_rows[k][1]) / TAU_SCALE
        w, hyper = select(A, y)
        Ah, yh = np.concatenate(held[k][0]), np.concatenate(held[k][1])
        rms = lambda a, b: float(np.sqrt(np.mean((a - b) ** 2)))
        r_taps = w[1:1 + TAPS]
        gain = float(r_taps.sum())
        fmu = build_fmu(FMU_MODEL, 4, starts={"weights": w.tolist()})
        problems = validate(fmu)
        if problems:                          # never ship an FMU that fails fmpy's validation
            raise RuntimeError(f"the learned {kind} FMU fails fmpy's validation: {problems}")
        name = f"{FMU_MODEL}_{kind}.fmu"
        shutil.copy(fmu, out / name)
        fmu_files[kind] = name
        report["kinds"][kind] = {
            "weights": w.tolist(), "fitted_samples": int(len(y)), "held_out_samples": int(len(yh)),
            "fit_tau_rms_nm": rms(TAU_SCALE * A @ w, TAU_SCALE * y),
            "held_out_tau_rms_nm": rms(predict(w, Ah), yh),
            # steady torque per steady reference (1 for a torque loop with integral action)
            "static_gain": gain, "prior": hyper,
            "fmu": name}
    spec = learned_set_spec(fmu_files, f"learned actuators fitted by hyq_cosim.calibrate to {len(logs)} trial log(s): "
                                       "the board firmware -> a nonlinear FIR model of the hydraulics per joint kind")
    from actuators.sets import set_toml
    (out / SET_FILE).write_text(set_toml(spec))     # FMU paths relative to the set: the directory moves whole
    report["actuator_set"] = SET_FILE
    report["closed_loop"] = closed_loop_check(out / SET_FILE)
    return report


def prior(decay: float) -> np.ndarray:
    """The weights' prior covariance: each input's tap weights an impulse response with the "tuned/correlated"
    kernel decay^max(L_i, L_j) (Chen, Ohlsson and Ljung, Automatica 2012: smooth and decaying, so no
    alternating taps that amplify a signal's tick-to-tick changes; the co-simulation closes a loop
    through them), the bias and the nonlinear terms independent with unit variance."""
    lags = np.array(LAGS, float)
    tc = decay ** np.maximum.outer(lags, lags)
    K = np.eye(N_WEIGHTS)
    K[1:1 + TAPS, 1:1 + TAPS] = tc
    K[1 + TAPS:1 + 2 * TAPS, 1 + TAPS:1 + 2 * TAPS] = tc
    return K


def solve(A: np.ndarray, y: np.ndarray, decay: float, mu: float) -> np.ndarray:
    """argmin |A w - y|^2 + mu n w' K^-1 w, K = :func:`prior` (``scipy.linalg.lstsq`` on w = chol(K) u)."""
    from scipy.linalg import lstsq
    C = np.linalg.cholesky(prior(decay))
    n = A.shape[1]
    u = lstsq(np.vstack([A @ C, np.sqrt(mu * len(y)) * np.eye(n)]), np.concatenate([y, np.zeros(n)]))[0]
    return C @ u


def select(A: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, dict]:
    """The prior's decay and weight chosen on the last quarter of the fitted samples (fitted on the rest),
    then the weights refitted on all of them."""
    cut = (3 * len(y)) // 4
    best = None
    for decay in DECAYS:
        for mu in MUS:
            w = solve(A[:cut], y[:cut], decay, mu)
            err = float(np.sqrt(np.mean((A[cut:] @ w - y[cut:]) ** 2)))
            if best is None or err < best[0]:
                best = (err, decay, mu)
    _, decay, mu = best
    return solve(A, y, decay, mu), {"decay_per_ms": decay, "weight": mu}


CHECK_SCENARIO, CHECK_DURATION = "flat-0.5", 3.0


def closed_loop_check(set_path: Path, scenario: str = CHECK_SCENARIO, duration: float = CHECK_DURATION) -> dict:
    """The learned set as the co-simulation's actuators on the nominal robot, walking ``scenario``'s baseline:
    a model that replays a log well can still destabilise a closed loop (a negative damping in its velocity
    taps, an amplified tick-to-tick change), and an actuator set that blows up a co-simulation is worse
    than none. Returns the run's status, cause, mechanical CoT and peak |torque|."""
    from hyq_cosim.cosim.run import simulate
    result = simulate(scenario, duration=duration, actuators=str(set_path))
    tau = result.recording["tau"]
    return {"scenario": scenario, "duration_s": duration, "status": result.status.value, "cause": result.cause,
            "cot_mech": result.summary.get("cot_mech"),
            "peak_torque_nm": float(np.max(np.abs(tau))) if len(tau) else None}


def replay_learned(log: TrialLog, set_path: Path, joints, first: int, last: int, lower, upper, effort):
    """The FMUs' own replay of cycles [first, last) (:func:`hyq_cosim.calibration.replay.replay`)."""
    from actuators.sets import ActuatorSet
    from hyq_cosim.calibration.replay import replay
    with ActuatorSet(set_path, joints, step=1e-3) as acts:
        return replay(log, acts, first, last, lower, upper, effort)

"""The data-driven actuator model (issue 23): its FMU computes what the fit assumed, the fit recovers a
known torque loop, and a model fitted to a rehearsal's log drives a held-out gait on the hidden plant."""
from __future__ import annotations

import math

import numpy as np
import pytest

from hyq_cosim.calibration import learned as L


def _inputs(rng, steps: int, n: int):
    """Smooth random torque references and velocities with steps in them, [step, joint]."""
    t = np.arange(steps)[:, None] * 1e-3
    phase = rng.uniform(0, 2 * np.pi, (1, n))
    tau_ref = 60 * np.sin(2 * np.pi * 2.0 * t + phase) + 25 * np.sign(np.sin(2 * np.pi * 7.0 * t + phase))
    qd = 2.0 * np.cos(2 * np.pi * 1.3 * t + phase) + 0.5 * np.sin(2 * np.pi * 11.0 * t)
    return tau_ref, qd


def _step_against(inst, tau_ref, qd, expected, h: float) -> None:
    """Step the FMU instance through the inputs and compare every step's torque with ``expected``."""
    for k in range(len(tau_ref)):
        inst.set("tau_ref", tau_ref[k])
        inst.set("qd", qd[k])
        inst.do_step(k * h, h)
        assert np.allclose(inst.get("tau"), expected[k], rtol=1e-12, atol=1e-9), k


def test_the_fmu_computes_the_numpy_features_and_prediction_step_by_step():
    """The C ring buffers, the lags and the taps before the first step (the first input stands in) against
    features()/predict(), with weights on every feature; also the value in Initialization Mode."""
    from actuators.fmu import load_fmu
    from fmus.registry import build_fmu
    rng = np.random.default_rng(5)
    n, steps = 4, 90                        # past the oldest tap (28 ms), so every ring position is used
    w = rng.normal(0, 0.3, L.N_WEIGHTS)
    tau_ref, qd = _inputs(rng, steps, n)
    fmu = load_fmu(build_fmu(L.FMU_MODEL, n))
    inst = fmu.instantiate("t", {"weights": w}, {"tau_ref": tau_ref[0], "qd": qd[0]})
    try:
        expected = L.predict(w, L.features(tau_ref, qd, np.arange(steps)))
        assert np.allclose(inst.get("tau"), expected[0], rtol=1e-12, atol=1e-9)   # all taps = the first input
        _step_against(inst, tau_ref, qd, expected, 1e-3)
    finally:
        inst.close()


def test_at_half_the_tap_period_the_fmu_taps_every_second_step():
    """An actuator step of 0.5 ms (the master's ``actuator_step``) under weights fitted at the 1 ms tick:
    the taps must lie L_j tap periods back, i.e. 2 L_j steps, as features(spacing=2) has them. Catches a
    C tap that counts steps instead of tap periods (a history half as long as the fit's)."""
    from actuators.fmu import load_fmu
    from fmus.registry import build_fmu
    rng = np.random.default_rng(11)
    n, steps = 2, 140                       # past the oldest tap (56 steps) and round the 64-step ring twice
    w = rng.normal(0, 0.3, L.N_WEIGHTS)
    tau_ref, qd = _inputs(rng, steps, n)
    fmu = load_fmu(build_fmu(L.FMU_MODEL, n))
    inst = fmu.instantiate("t", {"weights": w, "tap_period": 1e-3}, {"tau_ref": tau_ref[0], "qd": qd[0]})
    try:
        _step_against(inst, tau_ref, qd, L.predict(w, L.features(tau_ref, qd, np.arange(steps), spacing=2)), 5e-4)
    finally:
        inst.close()


def test_the_fmu_refuses_steps_its_taps_cannot_count():
    """The taps count steps: a step that is not the first one's, or not a divisor of tap_period, is an error
    that says why (not a silently stretched history)."""
    from actuators.fmu import FMUError, load_fmu
    from fmus.registry import build_fmu
    fmu = load_fmu(build_fmu(L.FMU_MODEL, 1))
    inst = fmu.instantiate("t")
    try:
        inst.do_step(0.0, 1e-3)
        with pytest.raises(FMUError, match="differs from the first one"):
            inst.do_step(1e-3, 2e-3)
    finally:
        inst.close()
    inst = fmu.instantiate("t2")
    try:
        with pytest.raises(FMUError, match="integer multiple of the step"):
            inst.do_step(0.0, 3e-3)
    finally:
        inst.close()


def test_the_fit_recovers_a_first_order_torque_loop():
    """A torque loop of time constant T behind a zero-order hold, y[k+1] = a y[k] + (1 - a) u[k], minus a
    viscous term: fitted with the model's own features, the static gain is the loop's 1, the damping its
    b, and the step response follows 1 - a^(k+1) at the taps (the sparse older taps hold it in between)."""
    rng = np.random.default_rng(7)
    T, b, steps, n = 5e-3, 4.0, 6000, 2
    a = math.exp(-1e-3 / T)
    tau_ref, qd = _inputs(rng, steps, n)
    y = np.zeros((steps + 1, n))
    for k in range(steps):
        y[k + 1] = a * y[k] + (1 - a) * tau_ref[k]
    tau = y[1:] - b * qd                               # the output of step k, as the FMU gives it
    rows = np.arange(40, steps)
    phi = L.features(tau_ref, qd, rows).reshape(-1, L.N_WEIGHTS)
    w, _ = L.select(phi, tau[rows].reshape(-1) / L.TAU_SCALE)
    r, v = w[1:1 + L.TAPS], w[1 + L.TAPS:1 + 2 * L.TAPS]
    assert abs(r.sum() - 1.0) < 0.01
    assert abs(-L.TAU_SCALE / L.QD_SCALE * v.sum() - b) < 0.1 * b
    step = np.cumsum(r)                                # response to a unit step at lag 0
    truth = 1 - a ** (np.array(L.LAGS) + 1)
    assert np.abs(step[:5] - truth[:5]).max() < 0.05, (step, truth)
    rms = np.sqrt(np.mean((L.predict(w, L.features(tau_ref, qd, rows)) - tau[rows]) ** 2))
    without_lag = np.sqrt(np.mean((tau_ref[rows] - b * qd[rows] - tau[rows]) ** 2))   # an ideal source + damping
    assert rms < 0.1 * without_lag, (rms, without_lag)


def test_a_list_of_start_values_needs_a_fixed_size(tmp_path, monkeypatch):
    """variables.toml: element-by-element start values only where the size is fixed (the weights)."""
    from fmus import registry
    model = tmp_path / "m"
    model.mkdir()
    (model / "variables.toml").write_text('[model]\nname = "m"\ndescription = "d"\n\n[[variable]]\nname = "w"\n'
                                          'causality = "parameter"\narray = true\nstart = [1.0, 2.0]\n')
    monkeypatch.setattr(registry, "ROOT", tmp_path)
    with pytest.raises(ValueError, match="needs size = its length"):
        registry.load_spec("m")


def test_the_closed_loop_check_flags_a_model_with_negative_damping(tmp_path):
    """A model can replay a log well and still destabilise the co-simulation: tau = tau_ref + c qd with
    c = 60 N m s/rad, a negative damping several times the boards' kd, must not pass the closed-loop check
    that calibrate runs on every learned set (its positive case: tests/test_calibrate.py's learned model walks)."""
    import shutil
    from actuators.sets import set_toml
    from fmus.registry import build_fmu
    w = L.ideal_weights()
    w[1 + L.TAPS] = 60.0 * L.QD_SCALE / L.TAU_SCALE          # the newest velocity tap: +60 N m s/rad
    fmu = build_fmu(L.FMU_MODEL, 4, starts={"weights": w.tolist()})
    names = {}
    for kind in ("haa", "hfe", "kfe"):
        names[kind] = f"neg_{kind}.fmu"
        shutil.copy(fmu, tmp_path / names[kind])
    (tmp_path / "set.toml").write_text(set_toml(L.learned_set_spec(names, "negative damping")))
    check = L.closed_loop_check(tmp_path / "set.toml", duration=2.0)
    assert check["status"] != "ok", check

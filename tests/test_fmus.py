"""The actuator FMUs against physics (valve dynamics, orifice flow, compressibility, energy) and FMI."""
import math
import os
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import fsolve

import fmpy
from actuators.fmu import FMUError, LoadedFMU
from fmus.cbuild import BuildError, build_shared_library
from fmus.registry import build_fmu, load_spec, model_names, validate

KV = 1.25e-4 / math.sqrt(7e6)     # rated 7.5 L/min at 7 MPa (docs/robot.md § Hydraulics)
PS, PT, BETA, LEAK, LAM = 16e6, 0.2e6, 1.4e9, 1.7e-13, 5e5
AA, AB, STROKE, VA0, VB0 = 2.011e-4, 1.225e-4, 0.08, 2.9e-6, 1.7e-6


def instance(name, n=1, **params):
    return LoadedFMU(build_fmu(name, n)).instantiate(f"test_{name}", params)


def orifice(dp):
    """The orifice law of hydraulics.h, written again here from its specification."""
    a = abs(dp)
    if a >= LAM:
        return math.copysign(math.sqrt(a), dp)
    r = dp / LAM
    return dp / math.sqrt(LAM) * (1.25 - 0.25 * r * r)


@pytest.mark.parametrize("name", model_names())
def test_every_model_validates_and_simulates(name):
    for n in (1, 12):
        path = build_fmu(name, n)
        assert validate(path) == [], name
    result = fmpy.simulate_fmu(str(build_fmu(name, 1)), stop_time=0.01, output_interval=1e-3,
                               fmi_type="CoSimulation")
    assert len(result) == 11


def test_first_order_valve_is_an_exact_exponential():
    v = instance("servovalve_first_order")
    tau = v.get("tau")[0]
    v.set("u", 0.5)
    t = 0.0
    for _ in range(20):
        v.do_step(t, 1e-4)
        t += 1e-4
        assert v.get("xv")[0] == pytest.approx(0.5 * (1 - math.exp(-t / tau)), rel=1e-12)


def test_second_order_valve_overshoot_and_peak_time():
    v = instance("servovalve_second_order", dt_sub=2e-6)
    wn, zeta = v.get("omega_n")[0], v.get("zeta")[0]
    v.set("u", 0.3)                                       # small step: no position or velocity limit
    h, t, xs = 1e-5, 0.0, []
    for _ in range(1000):
        v.do_step(t, h)
        t += h
        xs.append(v.get("xv")[0])
    xs = np.array(xs)
    wd = wn * math.sqrt(1 - zeta ** 2)
    overshoot = math.exp(-zeta * math.pi / math.sqrt(1 - zeta ** 2))
    assert xs.max() / 0.3 - 1 == pytest.approx(overshoot, rel=1e-3)
    assert (np.argmax(xs) + 1) * h == pytest.approx(math.pi / wd, abs=h)
    # the whole trajectory is the analytic underdamped step response
    ts = h * np.arange(1, 1001)
    exact = 0.3 * (1 - np.exp(-zeta * wn * ts) * (np.cos(wd * ts) + zeta / math.sqrt(1 - zeta ** 2) * np.sin(wd * ts)))
    assert np.abs(xs - exact).max() < 1e-6 * 0.3


def test_ideal_valve_saturates():
    v = instance("servovalve_ideal", 3)
    v.set("u", [2.0, -0.4, -7.0])
    v.do_step(0.0, 1e-3)
    assert list(v.get("xv")) == [1.0, -0.4, -1.0]


def test_turbulent_flow_and_zero_flow_at_null():
    c = instance("cylinder_hydraulic", 2)
    pA0, pB0 = c.get("p_A_init")[0], c.get("p_B_init")[0]
    c.set("xv", [0.5, 0.0])
    h = 1e-6                                              # short step: pressures barely move
    c.do_step(0.0, h)
    qs, qr = c.get("Q_s"), c.get("Q_r")
    assert qs[0] == pytest.approx(KV * 0.5 * math.sqrt(PS - pA0), rel=1e-3)
    assert qr[0] == pytest.approx(KV * 0.5 * math.sqrt(pB0 - PT), rel=1e-3)
    assert qs[1] == 0.0 and qr[1] == 0.0


def test_leakage_equalises_blocked_chambers_exponentially():
    c = instance("cylinder_hydraulic", 1)
    x = 0.04
    c.set("x", x)
    pA0, pB0 = c.get("p_A_init")[0], c.get("p_B_init")[0]
    VA, VB = VA0 + AA * x, VB0 + AB * (STROKE - x)
    rate = BETA * LEAK * (1 / VA + 1 / VB)              # d(pA - pB)/dt = -rate (pA - pB)
    T = 0.02
    for k in range(20):
        c.do_step(k * 1e-3, 1e-3)
    d = c.get("p_A")[0] - c.get("p_B")[0]
    assert d == pytest.approx((pA0 - pB0) * math.exp(-rate * T), rel=1e-6)


def merritt_rhs(t, p, xv, x):
    pA, pB = p
    VA, VB = VA0 + AA * x, VB0 + AB * (STROKE - x)
    if xv >= 0:
        QA, QB = KV * xv * orifice(PS - pA), -KV * xv * orifice(pB - PT)
    else:
        QA, QB = KV * xv * orifice(pA - PT), -KV * xv * orifice(PS - pB)
    ql = LEAK * (pA - pB)
    return [BETA / VA * (QA - ql), BETA / VB * (QB + ql)]


@pytest.mark.parametrize("xv", [0.2, -0.05])
def test_blocked_piston_matches_a_high_accuracy_solution(xv):
    x = 0.03
    c = instance("cylinder_hydraulic", 1)
    c.set("xv", xv)
    c.set("x", x)
    p0 = [c.get("p_A_init")[0], c.get("p_B_init")[0]]
    ts = np.arange(1, 31) * 1e-3
    ref = solve_ivp(merritt_rhs, (0, ts[-1]), p0, args=(xv, x), method="Radau", t_eval=ts, rtol=1e-10, atol=1e-2)
    got = []
    for k in range(30):
        c.do_step(k * 1e-3, 1e-3)
        got.append([c.get("p_A")[0], c.get("p_B")[0]])
    err = np.abs(np.array(got) - ref.y.T).max()
    assert err < 1e-3 * PS, err
    # steady state: the open lands pass exactly the leakage flow
    ss = fsolve(lambda p: merritt_rhs(0, p, xv, x), ref.y[:, -1], xtol=1e-12)
    assert np.allclose(got[-1], ss, atol=1e-3 * PS)


def test_halving_the_substep_changes_results_below_a_tenth_of_a_percent():
    def run(dt_sub):
        c = instance("cylinder_hydraulic", 1, dt_sub=dt_sub)
        out = []
        for k in range(40):
            t = k * 1e-3
            c.set("xv", 0.4 * math.sin(2 * math.pi * 20 * t))
            c.set("x", 0.04 + 0.01 * math.sin(2 * math.pi * 5 * t))
            c.set("xdot", 0.01 * 2 * math.pi * 5 * math.cos(2 * math.pi * 5 * t))
            c.do_step(t, 1e-3)
            out.append([c.get("F")[0], c.get("p_A")[0], c.get("p_B")[0]])
        return np.array(out)
    default = load_spec("cylinder_hydraulic").variable("dt_sub").start
    a, b = run(default), run(default / 2)
    assert np.abs(a[:, 1:] - b[:, 1:]).max() < 1e-3 * PS
    assert np.abs(a[:, 0] - b[:, 0]).max() < 1e-3 * PS * AA


def test_no_energy_from_nowhere_and_friction_dissipates():
    c = instance("cylinder_hydraulic", 1)
    h, e_hyd, e_mech = 1e-3, 0.0, 0.0
    for k in range(400):
        t = k * h
        v = 0.05 * math.cos(2 * math.pi * 2 * t)
        c.set("xv", 0.3 * math.cos(2 * math.pi * 2 * t))   # valve drives the motion's direction
        c.set("x", 0.04 + 0.05 / (2 * math.pi * 2) * math.sin(2 * math.pi * 2 * t))
        c.set("xdot", v)
        c.do_step(t, h)
        e_hyd += (PS * c.get("Q_s")[0] - PT * c.get("Q_r")[0]) * h
        e_mech += c.get("F")[0] * v * h
    assert e_hyd > 0
    assert e_hyd >= e_mech          # hydraulic energy in covers the work out, friction and throttling


def test_state_save_restore_reproduces_a_trajectory_and_instances_are_independent():
    a = instance("cylinder_hydraulic", 2)
    b = instance("cylinder_hydraulic", 2)       # same library, second instance
    a.set("xv", [0.3, -0.2])
    for k in range(5):
        a.do_step(k * 1e-3, 1e-3)
    saved = a.get_state()
    first = []
    for k in range(5, 10):
        a.do_step(k * 1e-3, 1e-3)
        first.append(a.get("p_A").copy())
    a.set_state(saved)
    again = []
    for k in range(5, 10):
        a.do_step(k * 1e-3, 1e-3)
        again.append(a.get("p_A").copy())
    assert np.array_equal(np.array(first), np.array(again))
    assert np.all(b.get("p_A") == b.get("p_A_init")[0])    # b untouched by a's steps
    a.free_state(saved)


def test_a_failing_fmu_names_fmu_instance_and_time():
    jc = instance("joint_controller", 1)
    jc.do_step(0.0, 1e-3)
    jc.set("lever", 0.0)                         # impossible linkage lever
    with pytest.raises(FMUError, match=r"joint_controller.*test_joint_controller.*t = 0\.001.*lever of joint 0"):
        jc.do_step(1e-3, 1e-3)


def test_bad_parameter_fails_initialisation_with_its_name():
    with pytest.raises(FMUError, match="tau"):
        instance("servovalve_first_order", tau=-1.0)


def test_missing_compiler_is_a_clear_error(tmp_path, monkeypatch):
    src = tmp_path / "x.c"
    src.write_text("int f(void) { return 1; }\n")
    monkeypatch.setenv("CC", "/nonexistent/cc")
    with pytest.raises(BuildError, match="install"):
        build_shared_library("x", [src], out_dir=tmp_path)


def test_the_command_line_lists_builds_and_validates_every_model_folder(capsys):
    """`python -m fmus list|build|validate` cover every folder with a variables.toml, the controller whose
    C is generated (controller_rcf) included. Catches the CLI skipping models with generated sources."""
    from fmus.__main__ import main
    folders = sorted(p.parent.name for p in (Path(__file__).parents[1] / "fmus").glob("*/variables.toml"))
    assert "controller_rcf" in folders
    assert main(["list"]) == 0
    listed = [line.split(":")[0] for line in capsys.readouterr().out.splitlines() if not line.startswith(" ")]
    assert listed == folders
    assert main(["validate", "--n", "1"]) == 0
    validated = [line.split()[1] for line in capsys.readouterr().out.splitlines() if line.startswith("OK ")]
    assert validated == folders
    assert main(["build", "controller_rcf"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("built controller_rcf") and out.strip().endswith("controller_rcf.fmu"), out
    assert main(["build", "no_such_model"]) == 2
    assert "unknown model(s) ['no_such_model']; available: actuator_ideal_torque, actuator_learned, controller_rcf" in capsys.readouterr().err


def test_a_generated_model_whose_builder_cannot_be_loaded_is_a_clear_build_error(monkeypatch):
    """The builder named in variables.toml is imported on request only; a missing one names itself and
    what to install, and a model without one says what to add."""
    import fmus.registry as registry
    from fmus.registry import build_generated_fmu
    real = registry._read_toml
    spec = real(registry.ROOT / "controller_rcf" / "variables.toml")
    for builder, why in (("no_such_package.codegen:build", r"built by no_such_package\.codegen:build, which cannot "
                                                           r"be loaded .*install the package"),
                         (None, r"names no builder = \"module:function\"")):
        model = {k: v for k, v in spec["model"].items() if k != "builder"} | ({"builder": builder} if builder else {})
        monkeypatch.setattr(registry, "_read_toml", lambda path: {**spec, "model": model})
        with pytest.raises(BuildError, match=why):
            build_generated_fmu("controller_rcf")
    monkeypatch.setattr(registry, "_read_toml", real)
    with pytest.raises(KeyError, match="no FMU model 'nothing'"):
        build_generated_fmu("nothing")



def test_two_builders_of_one_fmu_on_a_fresh_cache_take_turns_and_a_failed_build_frees_the_lock(tmp_path,
                                                                                               monkeypatch):
    """Two threads (each its own open file, so flock separates them as it does processes) build the same
    FMU on an empty cache. Catches builders that write the same sources and zip at once (the second must
    wait for the first and then take its FMU, compiling nothing), and a lock still held after a failed
    compile (the next builder would hang)."""
    import threading
    from fmus import registry
    from fmus.cbuild import BuildError
    monkeypatch.setenv("HYQ_COSIM_CACHE", str(tmp_path / "cache"))
    real_compile = registry.build_shared_library
    state = {"inside": 0, "most_inside": 0, "compiles": 0}
    guard = threading.Lock()
    first_compiling, second_started, rival_entered = threading.Event(), threading.Event(), threading.Event()

    def watched_compile(*args, **kwargs):
        with guard:
            state["inside"] += 1
            state["compiles"] += 1
            state["most_inside"] = max(state["most_inside"], state["inside"])
            n = state["compiles"]
        try:
            if n == 1:
                raise BuildError("a compile that fails on purpose")
            if n == 2:                        # the first builder, holding the lock: give a rival its chance
                first_compiling.set()
                assert second_started.wait(60)
                rival_entered.wait(10)        # without the lock the rival gets in here well within this
            else:
                rival_entered.set()
            return real_compile(*args, **kwargs)
        finally:
            with guard:
                state["inside"] -= 1

    monkeypatch.setattr(registry, "build_shared_library", watched_compile)
    with pytest.raises(BuildError, match="on purpose"):
        build_fmu("actuator_ideal_torque", 3)          # fails inside the lock: the lock must be released
    results = {}

    def builder(key):
        if key == "second":
            second_started.set()
        results[key] = build_fmu("actuator_ideal_torque", 3)

    first = threading.Thread(target=builder, args=("first",))
    first.start()
    assert first_compiling.wait(120), "the builder after a failed build never got the lock"
    second = threading.Thread(target=builder, args=("second",))
    second.start()
    first.join(120)
    second.join(120)
    assert not first.is_alive() and not second.is_alive(), "a builder never got the lock"
    assert state["most_inside"] == 1, state            # never two builders of one FMU at once
    assert state["compiles"] == 2, state               # the failed one and the first's; the second took its FMU
    assert results["first"] == results["second"] and validate(results["first"]) == []

"""The developer tools around the library, called directly with small inputs (no timing is asserted):
the actuator bench's fmpy exchanges, the noisy-quadratic learning benchmark, the bandwidth command and
the ``python -m`` entry-point modules."""
import runpy
import struct
import sys

import numpy as np
import pytest

import actuators.bandwidth as bw
import actuators.bench as bench
from actuators.sets import ActuatorSet, available_sets
from hyq_cosim.cosim.master import joint_infos
from hyq_cosim.robot.description import HOME_POSE, load_hyq

HYQ_JOINTS = joint_infos(load_hyq())


def _instances(s: ActuatorSet) -> dict:
    return {i.name.split(".", 1)[1]: i for i in s.instances}


def test_the_benchs_batched_fmpy_exchange_gives_what_one_call_per_variable_gives():
    """The bench's "reasonable fmpy loop" (``_Batch``: one fmi3SetFloat64 / fmi3GetFloat64 per FMU over
    concatenated value references) must do the same exchange as one fmpy call per variable, or its timing
    compares a different computation. Catches value references concatenated in another order than the
    values, or an input block offset by one array (each input gets distinct values, so a swap shows)."""
    batched_set, reference_set = ActuatorSet("hydraulic", HYQ_JOINTS), ActuatorSet("hydraulic", HYQ_JOINTS)
    try:
        inputs, outputs = ["xv", "x", "xdot"], ["F", "p_A", "p_B", "Q_s", "Q_r"]
        batched = bench._Batch(_instances(batched_set)["hfe_kfe.cylinder"], inputs, outputs)
        reference = _instances(reference_set)["hfe_kfe.cylinder"]
        m = batched.n
        assert m == 8                      # HFE and KFE of four legs in one array FMU
        values = {"xv": np.linspace(-0.3, 0.4, m), "x": np.linspace(0.03, 0.05, m), "xdot": np.linspace(-0.02, 0.01, m)}
        for step in range(3):
            t = step * 1e-3
            for k, name in enumerate(inputs):
                batched.inp[k * m:(k + 1) * m] = values[name]
                reference.set(name, values[name])
            batched.step(t, 1e-3)
            reference.slave.doStep(t, 1e-3)
            for k, name in enumerate(outputs):
                assert np.array_equal(batched.out[k * m:(k + 1) * m], reference.get(name)), (step, name)
        assert np.any(batched.out[:m] != 0)          # the cylinders produced force: not two zero arrays
    finally:
        batched_set.close()
        reference_set.close()


def test_the_actuator_bench_report_prints_every_set_and_its_speed_ups_from_the_measured_figures(monkeypatch, capsys):
    """``report`` with short runs: a row per shipped set, and the speed-ups and cache ratio computed from
    the figures it measured. Catches a ratio printed upside down (native / fmpy), taken against another
    set than the hydraulic one, or a set left out of the table."""
    measured = {}

    def short(fn, key, **kw):
        def wrapped(*args):
            value = fn(*args, **kw)
            measured[key(*args)] = value
            return value
        return wrapped
    monkeypatch.setattr(bench, "fast_path_us", short(bench.fast_path_us, lambda name, *a: ("fast", name), n=40))
    monkeypatch.setattr(bench, "fmpy_low_level_us", short(bench.fmpy_low_level_us, lambda *a: "low", n=40))
    monkeypatch.setattr(bench, "fmpy_high_level_us", short(bench.fmpy_high_level_us, lambda *a: "high", n=5))
    setup = bench.setup_ms
    monkeypatch.setattr(bench, "setup_ms", lambda name, joints, cold=False: measured.setdefault(
        ("setup", cold), setup(name, joints, n=2, cold=cold)))
    bench.report(HYQ_JOINTS, HOME_POSE)
    out = capsys.readouterr().out
    assert all(np.isfinite(v) and v > 0 for v in measured.values()), measured
    for name in available_sets():
        assert f"{name} (native chain)" in out and ("fast", name) in measured
    fast = measured[("fast", "hydraulic")]
    assert (f"{measured['low'] / fast:.1f}x over a reasonable fmpy loop, "
            f"{measured['high'] / fast:.1f}x over naive fmpy calls") in out
    cold, warm = measured[("setup", True)], measured[("setup", False)]
    assert f"{cold:.1f} ms reading and unzipping every FMU, {warm:.1f} ms from the per-process FMU cache " \
           f"({cold / warm:.1f}x)" in out


def test_the_learning_benchmark_table_has_every_variant_and_learns_the_noise_free_quadratic(capsys):
    """``python -m learning.benchmark`` with a small budget: one table row per algorithm variant and noise
    case, no "common terrains" rows without noise (there is nothing to share), and on the noise-free
    quadratic every variant ends below the initial policy's cost of 1 (analytic: f(x0) = 1) and its row is
    what that variant's own runs (``run`` on each seed's problem) give. Catches a variant left out, the
    noise-free common case run anyway, a summary that reports the initial policy, or a variant's options
    lost on the way (its row would then be another variant's result)."""
    from learning.benchmark import VARIANTS, NoisyQuadratic, main, make, run
    main(["--noise", "0", "0.5", "--terrains", "fresh", "common", "--rollouts", "60", "--seeds", "2"])
    rows = [line.split(" | ") for line in capsys.readouterr().out.splitlines() if line.startswith("| 0")]
    assert len(rows) == 3 * len(VARIANTS)                  # noise 0 fresh, 0.5 fresh, 0.5 common
    assert not [r for r in rows if r[0] == "| 0.0" and r[1] == "common"]
    noise_free = [r for r in rows if r[0] == "| 0.0"]
    assert {(r[3], r[4]) for r in noise_free} == {(alg, label) for alg, label, _ in VARIANTS}
    for r in noise_free:
        mean_cost = float(r[6].split(" ± ")[0])
        assert 0 <= mean_cost < 1.0, r
    for algorithm, label, kw in VARIANTS:
        problems = [NoisyQuadratic(noise=0.0, seed=s) for s in range(2)]
        costs = [run(make(algorithm, p, seed=s, **kw), p, 60, "fresh", terrain_seed=s)["noise_free"]
                 for s, p in enumerate(problems)]
        (row,) = [r for r in noise_free if (r[3], r[4]) == (algorithm, label)]
        assert row[6] == f"{np.mean(costs):.3f} ± {np.std(costs, ddof=1):.3f}", (algorithm, label)


def test_the_benchmark_refuses_an_unknown_terrain_mode_and_terrain_interaction_moves_the_optimum():
    """``run(terrains=...)`` accepts only fresh or common; with ``interaction`` a terrain adds a term
    linear in the distance to the optimum (its documented form b(terrain)·(x − x*)): zero at x*, doubled
    at twice the distance, reversed on the other side, and another slope on another terrain. Catches a
    misspelt mode run as one of the two, an interaction that is not zero at x* (the optimum itself would
    move), one that is not linear, or one shared by every terrain (then it is no interaction)."""
    from learning.benchmark import NoisyQuadratic, make, run
    problem = NoisyQuadratic(noise=0.5, interaction=1.0, seed=2)
    with pytest.raises(ValueError, match="terrains must be 'fresh' or 'common', got 'shared'"):
        run(make("pi2", problem, seed=0), problem, 10, terrains="shared")

    def interaction(x, terrain):
        return problem(x, terrain) - problem.noise_free(x) - problem.noise * problem.luck(terrain)
    step = np.linspace(-0.05, 0.08, problem.dim)
    for terrain in (3, 4):
        assert interaction(problem.optimum, terrain) == pytest.approx(0.0, abs=1e-12)
        near = interaction(problem.optimum + step, terrain)
        assert abs(near) > 1e-3
        assert interaction(problem.optimum + 2 * step, terrain) == pytest.approx(2 * near, rel=1e-9)
        assert interaction(problem.optimum - step, terrain) == pytest.approx(-near, rel=1e-9)
    assert interaction(problem.optimum + step, 3) != pytest.approx(interaction(problem.optimum + step, 4), rel=1e-3)


def test_bandwidth_of_a_sampled_first_order_lag_is_its_corner_frequency():
    """``bandwidth_hz`` on |1 / (1 + j f/fc)| sampled on a log grid: the -3 dB point is fc (analytic),
    within the log interpolation's error; a gain that never drops gives inf, one already below at the
    first frequency gives that frequency. Catches interpolation on the wrong pair of samples or in f."""
    fc = 123.0
    freqs = np.geomspace(1, 1000, 40)
    gain = 1 / np.sqrt(1 + (freqs / fc) ** 2)
    assert bw.bandwidth_hz(freqs, gain) == pytest.approx(fc, rel=0.02)
    assert bw.bandwidth_hz(freqs, np.ones_like(freqs)) == float("inf")
    assert bw.bandwidth_hz(freqs, np.full_like(freqs, 0.5)) == freqs[0]


def _png_size(path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", path
    return struct.unpack(">II", head[16:24])


def test_the_bandwidth_command_prints_the_studys_figures_and_writes_both_plots(tmp_path, monkeypatch, capsys):
    """``python -m hyq_cosim.bandwidth --out DIR`` on three frequencies (10, 100, 300 Hz): the printed
    rows are the study's numbers for the HAA, HFE and KFE joints, HyQ's hydraulic torque loop is above
    100 Hz (the requirement test_actuator_sets checks), and both plots are 6.5 x 4 in at 120 dpi. Catches
    the rows of other joints than labelled, a figure not written, or a study started into a used directory."""
    from hyq_cosim.commands.bandwidth import main
    three = (10, 100, 300)
    real = bw.frequency_response
    monkeypatch.setattr(bw, "frequency_response", lambda joints, home, set_name: real(joints, home, set_name, freqs=three))
    out = tmp_path / "bw"
    assert main(["--out", str(out)]) == 0
    printed = capsys.readouterr().out
    expected = bw.study(HYQ_JOINTS, HOME_POSE, "hydraulic", {"HAA (vane)": 0, "HFE (cylinder)": 1, "KFE (cylinder)": 2})
    for name, row in expected["joints"].items():
        assert row["bandwidth_hz"] > 100, (name, row)
        assert f"{name:<16} {100 * row['overshoot']:>9.1f}% {1e3 * row['rise_time_s']:>16.1f} " \
               f"{row['bandwidth_hz']:>11.1f}" in printed
    for png in ("torque_bode.png", "torque_step.png"):
        assert _png_size(out / png) == (780, 480)
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "something").write_text("x")
    import hyq_cosim.commands.bandwidth as command
    monkeypatch.setattr(command, "study", lambda *a, **k: pytest.fail("the study ran before the --out check"))
    assert main(["--out", str(tmp_path / "used")]) == 2
    assert "already holds files that no hyq-cosim bandwidth made" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["bandwidth", "bench", "cluster", "fidelity", "gaitmap", "study", "learn", "simulate",
                                     "trial", "library"])
def test_each_python_m_module_runs_its_own_command(command, monkeypatch, capsys):
    """``python -m hyq_cosim.X --help`` through the module's ``__main__`` block: it exits 0 with the help of
    the command named X. Catches an entry module wired to another command's ``main`` or not calling it."""
    monkeypatch.setattr(sys, "argv", [f"hyq_cosim.{command}", "--help"])
    monkeypatch.delitem(sys.modules, f"hyq_cosim.{command}", raising=False)
    with pytest.raises(SystemExit) as done:
        runpy.run_module(f"hyq_cosim.{command}", run_name="__main__")
    assert done.value.code == 0
    assert capsys.readouterr().out.startswith(f"usage: python -m hyq_cosim.{command}")


@pytest.mark.parametrize("command", ["bandwidth", "bench", "calibrate", "cluster", "fidelity", "gaitmap", "study",
                                     "learn", "library", "simulate", "transfer", "trial"])
def test_each_python_m_module_exits_130_on_ctrl_c_without_a_traceback(command, monkeypatch):
    """Ctrl-C inside a command's ``main`` ends ``python -m hyq_cosim.X`` with exit code 130 (the shell's
    128 + SIGINT) and no traceback. Catches an entry module calling ``main()`` bare (bench, cluster and
    bandwidth did: a user stopping a minutes-long bench got a KeyboardInterrupt traceback)."""
    import importlib
    commands = importlib.import_module(f"hyq_cosim.commands.{command}")

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr(commands, "main", interrupted)
    monkeypatch.setattr(sys, "argv", [f"hyq_cosim.{command}"])
    monkeypatch.delitem(sys.modules, f"hyq_cosim.{command}", raising=False)
    try:
        runpy.run_module(f"hyq_cosim.{command}", run_name="__main__")
    except KeyboardInterrupt:           # caught here: escaping, it would end the whole pytest session
        pytest.fail(f"python -m hyq_cosim.{command} let Ctrl-C out as a KeyboardInterrupt traceback")
    except SystemExit as done:
        assert done.code == 130
    else:
        pytest.fail(f"python -m hyq_cosim.{command} did not exit")

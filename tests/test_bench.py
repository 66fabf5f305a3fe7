"""The bench's quick mode: the floors from one run, written as JSON (a smoke test, not a timed test)."""
import json
import math
import time

import pytest

from hyq_cosim.commands.bench import main

CASES = ("bare Exudyn tree (no forces, no callback)", "tree + trivial Python force callback",
         "model with contact (standing)", "model + hydraulic actuators (stance held)",
         "full co-simulation, hydraulic (flat-0.5)", "full co-simulation, ideal (flat-0.5)",
         "full co-simulation, hydraulic (cobblestones-0.5)",
         "full co-simulation, hydraulic (flat-0.5), Python loop")      # the master's loop without its C part


def test_bench_quick_writes_the_floors(tmp_path, capsys):
    """Catches floors in the wrong unit or scale (ns or ms for us, per step for per simulated ms), a case
    left out, and a co-simulation case that did not run. No speed is asserted: only that the floors account
    for no more CPU time than the bench's process really spent (the test's own process_time)."""
    out = tmp_path / "bench.json"
    cpu_before = time.process_time()
    assert main(["--quick", "--json", str(out)]) == 0
    cpu_spent_s = time.process_time() - cpu_before
    data = json.loads(out.read_text())
    floors = data["floors"]
    from hyq_cosim.multibody import mujoco_anchor
    anchor = ("MuJoCo tree (no contact)", "MuJoCo with contact (standing)") if mujoco_anchor.available() else ()
    assert set(floors["cases"]) == set(CASES) | set(anchor)
    for name in anchor:                   # the anchor rows, and every floor as a multiple of MuJoCo standing
        assert floors["cases"][name]["us_per_sim_ms"] > 0
    if anchor:
        ref = floors["cases"][anchor[1]]["us_per_sim_ms"]
        assert all(c["x_mujoco_standing"] == c["us_per_sim_ms"] / ref for c in floors["cases"].values())
    for name, case in floors["cases"].items():
        assert math.isfinite(case["us_per_sim_ms"]) and case["us_per_sim_ms"] > 0, name
    # every case ran sim_time_per_case_s once per round; its CPU time is part of what the process spent
    sim_ms = floors["sim_time_per_case_s"] * 1e3
    accounted_s = sum(case["us_per_sim_ms"] * 1e-6 * sim_ms for case in floors["cases"].values()) * floors["rounds"]
    assert 0 < accounted_s <= cpu_spent_s, (accounted_s, cpu_spent_s)
    assert floors["sim_time_per_case_s"] == pytest.approx(0.3) and floors["rounds"] == 1     # --quick
    for name in CASES[4:]:
        assert floors["cases"][name]["status"] == "ok"
    # the model does the tree's work and more; the co-simulation does the model's and more
    c = floors["cases"]
    assert c["model with contact (standing)"]["x_bare_tree"] > 1.0
    assert c[CASES[4]]["us_per_sim_ms"] > c["model with contact (standing)"]["us_per_sim_ms"]
    assert floors["step_size_s"] == 1e-3 and floors["contact_integration"] == "implicit"
    assert data["machine"]["load_average"] and data["peak_rss_mb"] > 0
    # issue 28's budgets: the three parts of the hydraulic co-simulation add up to its CPU time, and each
    # verdict is the comparison it names
    b = floors["budgets"]
    parts = [b[k]["us_per_sim_ms"] for k in ("multibody (with contact)", "actuator chains (12 joints)",
                                            "everything else (controller, monitor, recording, glue)")]
    assert all(p > 0 for p in parts)
    assert sum(parts) == pytest.approx(c[CASES[4]]["us_per_sim_ms"], rel=1e-9)
    assert parts[1] < c["model + hydraulic actuators (stance held)"]["us_per_sim_ms"]
    x = b["full hydraulic co-simulation, x bare tree"]
    assert x["x_bare_tree"] == c[CASES[4]]["x_bare_tree"] and x["met"] == (x["x_bare_tree"] <= 2.6)
    for name in CASES[4:7]:                   # the budgets: the C loop's cases
        row = b[f"{name}, x real time"]
        assert row["realtime_factor"] == c[name]["realtime_factor"] and row["met"] == (row["realtime_factor"] >= row["target"])
    assert [b[f"{n}, x real time"]["target"] for n in CASES[4:7]] == [30.0, 50.0, 25.0]
    assert "bare Exudyn tree" in capsys.readouterr().out


def test_the_substep_bench_measures_each_dt_sub_against_the_fine_reference(tmp_path, capsys):
    """Catches a substep that is not applied (every row equal to the reference), a reference compared
    with itself wrongly (nonzero), an error measured in the wrong unit, and the table not written. The
    errors must grow with dt_sub (RK4's error does), and the shipped 50 us must stay inside the FMUs'
    documented 0.1 % of supply pressure. No speed is asserted."""
    from hyq_cosim.commands.bench import bench_substeps
    r = bench_substeps(2.5, substeps=(5e-5, 2e-4), rounds=1)
    rows = r["cases"]
    assert list(rows) == ["5e-06", "5e-05", "0.0002"]
    for name in ("flat-0.5", "cobblestones-0.5"):
        ref, shipped, coarse = (rows[k]["scenarios"][name] for k in rows)
        assert ref["max_pressure_error_of_supply"] == 0.0 and ref["max_torque_error_nm"] == 0.0
        assert ref["cot_mech_change"] == 0.0 and math.isfinite(ref["cot_mech"])
        assert 0 < shipped["max_pressure_error_of_supply"] < coarse["max_pressure_error_of_supply"]
        assert shipped["max_pressure_error_of_supply"] < 1e-3
        assert 0 < shipped["max_torque_error_nm"] < coarse["max_torque_error_nm"] < 5.0
        assert all(row["scenarios"][name]["status"] == "ok" for row in rows.values())
    assert all(math.isfinite(row["chain_us_per_step"]) and row["chain_us_per_step"] > 0 for row in rows.values())
    out = tmp_path / "substeps.json"
    assert main(["--substeps", "--duration", "0.2", "--json", str(out)]) == 0
    assert "dt_sub" in capsys.readouterr().out
    assert set(json.loads(out.read_text())["substeps"]["cases"]) == {"5e-06", "2.5e-05", "5e-05", "0.0001", "0.0002",
                                                                  "0.00025", "0.0005"}


@pytest.mark.parametrize("where", ["missing-folder/bench.json", "."])
def test_an_unwritable_json_path_is_refused_before_any_measurement(tmp_path, monkeypatch, capsys, where):
    """Catches: `bench --json` into a folder that does not exist (or onto a folder) failing with a traceback
    after the whole measurement, instead of a usage error before it."""
    import hyq_cosim.commands.bench as bench
    monkeypatch.setattr(bench, "bench_floors", lambda *a, **k: pytest.fail("measured before the check"))
    monkeypatch.setattr(bench, "bench_substeps", lambda *a, **k: pytest.fail("measured before the check"))
    for mode in ([], ["--substeps"]):
        with pytest.raises(SystemExit) as exc:
            main(["--quick", *mode, "--json", str(tmp_path / where)])
        assert exc.value.code == 2
        assert "cannot write there" in capsys.readouterr().err

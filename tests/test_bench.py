"""The bench's quick mode: the floors from one run, written as JSON (a smoke test, not a timed test)."""
import json
import math

import pytest

from hyq_cosim.commands.bench import main

CASES = ("bare Exudyn tree (no forces, no callback)", "tree + trivial Python force callback",
         "model with contact (standing)", "model + hydraulic actuators (stance held)",
         "full co-simulation, hydraulic (flat-0.5)", "full co-simulation, ideal (flat-0.5)")


def test_bench_quick_writes_the_floors(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["--quick", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    floors = data["floors"]
    assert set(floors["cases"]) == set(CASES)
    for name, case in floors["cases"].items():
        assert math.isfinite(case["us_per_sim_ms"]) and case["us_per_sim_ms"] > 0, name
        assert case["realtime_factor"] * case["us_per_sim_ms"] == pytest.approx(1e3)
    for name in CASES[4:]:
        assert floors["cases"][name]["status"] == "ok"
    # the model does the tree's work and more; the co-simulation does the model's and more
    c = floors["cases"]
    assert c["model with contact (standing)"]["x_bare_tree"] > 1.0
    assert c[CASES[4]]["us_per_sim_ms"] > c["model with contact (standing)"]["us_per_sim_ms"]
    assert floors["step_size_s"] == 1e-3 and floors["contact_integration"] == "implicit"
    assert data["machine"]["load_average"] and data["peak_rss_mb"] > 0
    assert "bare Exudyn tree" in capsys.readouterr().out

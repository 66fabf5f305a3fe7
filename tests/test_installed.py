"""What `pip install .` users get: every command runs from a directory outside the repository.

The subprocesses get no PYTHONPATH and start in a scratch directory, so they import the installed
package, never the source tree; the data files (URDF, C sources, FMU folders, scenarios, actuator sets,
DBC, EDS) must therefore be package data. Skipped where the package is not installed (a developer
running from the source tree); CI installs it and runs this.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from output_checks import check_image, figure_pixels

REPO = Path(__file__).resolve().parent.parent


def clean_env():
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return env


def installed_location(tmp):
    out = subprocess.run([sys.executable, "-c", "import hyq_cosim, hw; print(hyq_cosim.__file__)"], cwd=tmp,
                         env=clean_env(), capture_output=True, text=True)
    return Path(out.stdout.strip()) if out.returncode == 0 else None


@pytest.fixture(scope="module")
def outside(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("outside")
    where = installed_location(tmp)
    if where is None:
        pytest.skip("hyq-cosim is not installed (pip install .): nothing to test outside the source tree")
    assert where.parent != REPO / "hyq_cosim", f"{where} is the source tree, not an installed package"
    return tmp


def run(args, cwd, timeout=600):
    return subprocess.run([sys.executable, "-m", *args], cwd=cwd, env=clean_env(), capture_output=True,
                          text=True, timeout=timeout)


def test_simulate_from_outside(outside):
    """Catches an installed package that runs but lacks its data (the cobblestone scenario, the URDF's
    numbers) or writes figures that do not decode, and a test gait that stands badly. 2.5 s: a duration
    inside the scenario's 2 s acceleration phase is refused (it would have no metrics)."""
    p = run(["hyq_cosim.simulate", "--scenario", "cobblestones-0.5", "--duration", "2.5", "--no-animation",
             "--out", "sim"], outside)
    assert p.returncode == 0, p.stderr
    summary = json.loads((outside / "sim" / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["scenario"] == "cobblestones-0.5"
    assert summary["terrain"] == "cobblestones" and summary["duration_s"] == pytest.approx(2.5)
    assert summary["scenario_config"]["model"]["terrain"]["max_height"] == 0.03     # the seed's stones
    check_image(outside / "sim" / "trunk_speed.png", figure_pixels((7, 3.2), 110))
    assert not (outside / "sim" / "animation.gif").exists()
    p = run(["hyq_cosim.simulate", "--gait", "stand", "--duration", "0.5"], outside)
    assert p.returncode == 0, p.stderr
    rows = [line.split(None, 1) for line in p.stdout.splitlines()]
    table = {row[0]: row[1] for row in rows if len(row) == 2}          # "name  value" lines; empty causes
    assert float(table["mass_kg"]) == pytest.approx(84.76, abs=0.01)           # the URDF's 84.8 kg [docs/robot.md]
    assert table["status"].strip() == "ok"


def test_learn_from_outside(outside):
    """Catches a learning command that exits 0 without learning: its summary must count the rollouts it
    logged and its learned parameters must be a file the simulator reads back."""
    p = run(["hyq_cosim.learn", "--max-rollouts", "3", "--rollout-duration", "2.5", "--heldout-duration", "2.5",
             "--groups", "gait", "--workers", "1", "--quiet", "--out", "learn"], outside)
    assert p.returncode == 0, p.stderr
    summary = json.loads((outside / "learn" / "summary.json").read_text())
    log = (outside / "learn" / "rollouts.jsonl").read_text().splitlines()
    assert summary["rollouts"] == len(log) >= 3 and summary["scenario"] == "flat-0.5"
    assert summary["learned_status"] == "ok" and summary["learned_cost"] > 0
    p = run(["hyq_cosim.simulate", "--params", "learn/learned_params.toml", "--duration", "2.5", "--out", "again",
             "--no-animation"], outside)
    assert p.returncode == 0, p.stderr
    again = json.loads((outside / "again" / "summary.json").read_text())
    assert again["params"] == pytest.approx(summary["learned_params"])


def test_trial_rehearsal_from_outside(outside):
    """Catches a rehearsal without its DBC/EDS data or one whose log does not hold what it sent."""
    import can
    p = run(["hyq_cosim.trial", "--rehearse", "--duration", "1.0", "--out", "trial"], outside)
    assert p.returncode == 0, p.stderr
    summary = json.loads((outside / "trial" / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["duration_s"] == pytest.approx(1.0)
    logged = sum(1 for _ in can.BLFReader(str(outside / "trial" / "frames.blf")))
    assert summary["frames_sent"] > 0 and logged >= summary["frames_sent"]


def test_fmus_and_bandwidth_from_outside(outside):
    """Catches an installed package missing an FMU's sources: every model the source tree ships validates."""
    from fmus.registry import model_names
    p = run(["fmus", "validate"], outside)
    assert p.returncode == 0, p.stdout + p.stderr
    ok = {line.split()[1] for line in p.stdout.splitlines() if line.startswith("OK ")}
    assert set(model_names()) <= ok, set(model_names()) - ok
    assert "FAIL" not in p.stdout

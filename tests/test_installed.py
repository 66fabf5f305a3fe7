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
    p = run(["hyq_cosim.simulate", "--scenario", "cobblestones-0.5", "--duration", "1.0", "--no-animation",
             "--out", "sim"], outside)
    assert p.returncode == 0, p.stderr
    assert json.loads((outside / "sim" / "summary.json").read_text())["status"] == "ok"
    p = run(["hyq_cosim.simulate", "--gait", "stand", "--duration", "0.5"], outside)
    assert p.returncode == 0, p.stderr


def test_learn_from_outside(outside):
    p = run(["hyq_cosim.learn", "--max-rollouts", "3", "--rollout-duration", "2.5", "--groups", "gait",
             "--workers", "1", "--quiet", "--out", "learn"], outside)
    assert p.returncode == 0, p.stderr
    assert (outside / "learn" / "learned_params.toml").exists()


def test_trial_rehearsal_from_outside(outside):
    p = run(["hyq_cosim.trial", "--rehearse", "--duration", "1.0", "--out", "trial"], outside)
    assert p.returncode == 0, p.stderr
    assert (outside / "trial" / "frames.blf").stat().st_size > 0


def test_fmus_and_bandwidth_from_outside(outside):
    p = run(["fmus", "validate"], outside)
    assert p.returncode == 0, p.stdout + p.stderr

"""The suite's own guards: slow studies stay out of a default run even without the repository's ini, and a
hung test fails on a timeout instead of eating the CI job."""
import os
import subprocess
import sys
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def _collect(*args, env_extra=None, cwd):
    env = {**os.environ, "PYTHONPATH": str(REPO), **(env_extra or {})}
    env.pop("CI", None)
    proc = subprocess.run([sys.executable, "-m", "pytest", "-c", os.devnull, "--rootdir", str(cwd),
                           "-p", "no:cacheprovider", "--collect-only", "-q", *args,
                           str(REPO / "tests" / "test_rcf_studies.py")],
                          cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return [line for line in proc.stdout.splitlines() if "::" in line]


def test_slow_studies_are_deselected_without_the_repository_ini(tmp_path):
    """Catches a slow marker that lives only in pyproject's addopts: `pytest -c /dev/null tests/...` (another
    rootdir, an IDE runner) would then start the hour-long gait-map study."""
    default = _collect(cwd=tmp_path)
    asked = _collect("-m", "slow", cwd=tmp_path)
    by_env = _collect(env_extra={"HYQ_COSIM_SLOW": "1"}, cwd=tmp_path)
    assert "test_table_i_gaits_trot_without_failure_within_15_percent_of_the_speed" in \
        {name.split("::")[-1] for name in asked}
    assert not set(default) & set(asked), set(default) & set(asked)
    assert set(by_env) == set(default) | set(asked)
    assert len(by_env) == len(default) + len(asked)


def test_every_test_has_a_generous_timeout():
    """Catches a suite without a per-test timeout (a deadlocked pool would hang CI for hours) and one so
    tight that a loaded 2-core machine fails a healthy minutes-long test."""
    config = tomllib.loads((REPO / "pyproject.toml").read_text())
    pytest_ini = config["tool"]["pytest"]["ini_options"]
    assert 600 <= int(pytest_ini["timeout"]) <= 3600
    assert any(dep.startswith("pytest-timeout") for dep in config["project"]["optional-dependencies"]["test"])

"""Ctrl-C stops the test suite (issue 21 item 10).

The suite ignored Ctrl-C because the tests call the commands' ``main()`` in-process, and every ``main()``
caught KeyboardInterrupt and returned 130: the interrupt became one failed test and the session went on
(two SIGINTs 35 s apart did nothing visible). The commands now re-raise it after their message, and only the
``python -m`` entry points turn it into exit code 130.

Each case runs a small pytest session in a subprocess of its own process group (as a terminal's Ctrl-C
reaches the foreground group): its first test calls a command's ``main()`` whose long work is replaced by a
wait, the session is sent SIGINT once that wait has begun, and it must end as interrupted, without starting
its second test.
"""
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

# command, argv, the library function its main() calls (replaced by a long wait), extra stand-ins
CASES = {
    "learn": (["--max-rollouts", "3", "--out", "{out}"], "hyq_cosim.tuning.run:learn", {}),
    "simulate": (["--scenario", "flat-0.5", "--out", "{out}"], "hyq_cosim.commands.simulate:_main_scenario", {}),
    "study": (["tables", "--quick", "--out", "{out}"], "hyq_cosim.studies.seed:run_study",
              {"hyq_cosim.studies.seed:estimate_study": "estimate"}),
    "fidelity": (["--quick", "--no-transfer", "--out", "{out}"], "hyq_cosim.studies.fidelity:run_fidelity", {}),
    "gaitmap": (["--duty", "0.6", "--freq", "1.6", "--workers", "1", "--out", "{out}"],
                "hyq_cosim.studies.gaitmap:run_gait_map", {}),
    "trial": (["--rehearse", "--out", "{out}"], "hyq_cosim.trials.trial:rehearse", {}),
    "library": (["build", "--terrains", "flat", "--speeds", "0.5", "--out", "{out}.json"],
                "hyq_cosim.tuning.library:build_library", {}),
}

SESSION = '''
import importlib
import time
from pathlib import Path

INSIDE, SECOND, OUT = {inside!r}, {second!r}, {out!r}


def _patch(monkeypatch, target, replacement):
    module, name = target.split(":")
    monkeypatch.setattr(importlib.import_module(module), name, replacement)


def long_work(*args, **kwargs):
    Path(INSIDE).write_text("inside")       # the command's try block is running
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline:
        time.sleep(0.05)
    raise AssertionError("never interrupted")


def estimate(*args, **kwargs):
    return {{"study": "tables", "quick": True, "learnings": 1, "evaluations": 0, "jobs": 1, "remaining_jobs": 1,
             "sim_seconds": 1.0, "realtime_factor": 1.0, "workers": 1, "wall_s": 1.0}}


def test_the_command_is_interrupted(monkeypatch):
    _patch(monkeypatch, {target!r}, long_work)
    for target, name in {extra!r}.items():
        _patch(monkeypatch, target, globals()[name])
    from hyq_cosim.commands import {command} as command
    command.main([a.format(out=OUT) for a in {argv!r}])


def test_after_the_interrupt():
    Path(SECOND).write_text("ran")
'''


def _wait_for(condition, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.1)
    return condition()


@pytest.mark.parametrize("command", list(CASES))
def test_ctrl_c_stops_a_test_session_that_runs_a_command_in_process(command, tmp_path):
    """Catches a main() (or anything under it) that turns KeyboardInterrupt into a return value."""
    argv, target, extra = CASES[command]
    inside, second = tmp_path / "inside", tmp_path / "second"
    session = tmp_path / f"test_session_{command}.py"
    session.write_text(textwrap.dedent(SESSION.format(inside=str(inside), second=str(second), out=str(tmp_path / "out"),
                                                      target=target, extra=extra, command=command, argv=argv)))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.Popen([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(session)],
                            cwd=tmp_path, env=env, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        started = _wait_for(lambda: inside.exists() or proc.poll() is not None, 300)
        assert started and inside.exists(), f"the session did not reach the command: {proc.communicate()[0][-2000:]}"
        os.killpg(proc.pid, signal.SIGINT)                        # Ctrl-C at the terminal
        output, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    assert proc.returncode == pytest.ExitCode.INTERRUPTED, output[-2000:]
    assert not second.exists(), "the session went on after Ctrl-C"


def test_the_ctrl_c_tests_hold_in_a_session_started_with_sigint_ignored(tmp_path):
    """A test session started in the background by a script (``pytest tests &``: SIGINT ignored from the
    start) still tests Ctrl-C: one case of the test above, run in such a session, passes. Catches the
    conftest's restoring of Python's SIGINT handler going: the whole coverage run of 2026-12-20 started
    that way failed the five cases above and hung 15 min in the Dask-interrupt test."""
    from pathlib import Path
    here = Path(__file__).resolve()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--rootdir", str(here.parents[1]),
                          f"{here}::test_ctrl_c_stops_a_test_session_that_runs_a_command_in_process[simulate]"],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert "1 passed" in out.stdout, out.stdout[-2000:]


ENTRY = '''
import importlib, runpy, sys, time
from pathlib import Path


def long_work(*args, **kwargs):
    Path({inside!r}).write_text("inside")
    time.sleep(600)
    raise AssertionError("never interrupted")


def estimate(*args, **kwargs):
    return {{"study": "tables", "quick": True, "learnings": 1, "evaluations": 0, "jobs": 1, "remaining_jobs": 1,
             "sim_seconds": 1.0, "realtime_factor": 1.0, "workers": 1, "wall_s": 1.0}}


for target, replacement in [({target!r}, long_work)] + [(t, globals()[n]) for t, n in {extra!r}.items()]:
    module, name = target.split(":")
    setattr(importlib.import_module(module), name, replacement)
sys.argv = ["hyq_cosim.{command}"] + [a.format(out={out!r}) for a in {argv!r}]
runpy.run_module("hyq_cosim.{command}", run_name="__main__")
'''


@pytest.mark.parametrize("command", ["learn", "study", "library"])
def test_kill_int_stops_a_command_that_a_script_started_in_the_background(command, tmp_path):
    """``python -m hyq_cosim.X ... &`` in a script starts X with SIGINT ignored (POSIX, for background jobs
    of a non-interactive shell), and Python then installs no handler: ``kill -INT`` did nothing (found
    stopping a 45-min study so started; only SIGTERM ended it). The entry point takes SIGINT back: the
    command ends as interrupted, exit 130."""
    argv, target, extra = CASES[command]
    inside = tmp_path / "inside"
    script = tmp_path / "entry.py"
    script.write_text(ENTRY.format(inside=str(inside), target=target, extra=extra, command=command, argv=argv,
                                   out=str(tmp_path / "out")))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.Popen([sys.executable, str(script)], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        started = _wait_for(lambda: inside.exists() or proc.poll() is not None, 300)
        assert started and inside.exists(), f"the command did not start its work: {proc.communicate()[0][-2000:]}"
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        output = proc.communicate()[0]
        pytest.fail(f"kill -INT did not stop python -m hyq_cosim.{command}: {output[-1000:]}")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, output[-2000:]

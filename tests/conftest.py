import os
import signal
from pathlib import Path

import numpy as np
import pytest

import hyq_cosim
from hyq_cosim.robot.description import load_hyq

REPO = Path(__file__).resolve().parent.parent
if os.environ.get("CI") and Path(hyq_cosim.__file__).resolve().parent == REPO / "hyq_cosim":
    # CI must test what users install: run `pytest` (not `python -m pytest`) so the source tree is not on sys.path
    pytest.exit(f"CI is testing the source tree ({hyq_cosim.__file__}), not the installed package", returncode=3)


SLOW_ENV = "HYQ_COSIM_SLOW"      # set to 1 to run the hour-long `slow` studies without -m


def pytest_configure(config):
    # registered here too, so a run with another rootdir/ini (pytest /path/to/tests) knows the marker
    config.addinivalue_line("markers", "slow: long studies, skipped by default (run with -m slow)")
    # A session started in the background by a non-interactive shell (`pytest tests &` in a script, a CI
    # runner) inherits SIGINT ignored: Python then installs no KeyboardInterrupt handler, the Ctrl-C tests
    # hang or fail, and every child they start inherits the ignore. Python's own handler is what a
    # terminal session has (and exec resets it to the default in children).
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def pytest_collection_modifyitems(config, items):
    """Deselect `slow` tests unless a -m expression or HYQ_COSIM_SLOW=1 asks for them.

    pyproject's addopts already pass -m 'not slow'; this keeps the hour-long studies out of a run that
    does not read that ini (another rootdir, -c /dev/null, an IDE runner)."""
    if config.getoption("markexpr") or os.environ.get(SLOW_ENV) == "1":
        return
    slow = [item for item in items if item.get_closest_marker("slow")]
    if slow:
        config.hook.pytest_deselected(items=slow)
        items[:] = [item for item in items if not item.get_closest_marker("slow")]


@pytest.fixture(scope="session")
def hyq():
    return load_hyq()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def _live_children() -> list[str]:
    kids = []
    for task in Path(f"/proc/{os.getpid()}/task").iterdir():
        try:
            children = (task / "children").read_text().split()
        except FileNotFoundError:        # a thread that ended while we looked
            continue
        for pid in children:
            try:
                stat = Path(f"/proc/{pid}/stat").read_text()
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()[:120]
            except FileNotFoundError:
                continue
            # multiprocessing's resource tracker belongs to this interpreter and ends with it
            if stat.split()[2] != "Z" and "resource_tracker" not in cmd:
                kids.append(f"{pid}: {cmd}")
    return kids


def pytest_sessionfinish(session, exitstatus):
    """No process may outlive the test that started it (pool workers, Dask clusters, boards)."""
    import time
    deadline = time.time() + 10
    while (left := _live_children()) and time.time() < deadline:
        time.sleep(0.5)
    if left:
        print("\nprocesses left behind by the suite:\n  " + "\n  ".join(left))
        session.exitstatus = 1

import os
from pathlib import Path

import numpy as np
import pytest

import hyq_cosim
from hyq_cosim.robot.description import load_hyq

REPO = Path(__file__).resolve().parent.parent
if os.environ.get("CI") and Path(hyq_cosim.__file__).resolve().parent == REPO / "hyq_cosim":
    # CI must test what users install: run `pytest` (not `python -m pytest`) so the source tree is not on sys.path
    pytest.exit(f"CI is testing the source tree ({hyq_cosim.__file__}), not the installed package", returncode=3)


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

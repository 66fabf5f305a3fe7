"""The cluster recipe of docs/cluster.md, on this machine: a scheduler and workers started with Dask's own
command-line tools as separate processes (as they would be on other machines, here on 127.0.0.1), a
learning run submitted with scheduler=ADDRESS, the same result as the local run, nothing left running."""
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import hyq_cosim

pytest.importorskip("distributed")


@pytest.fixture
def cluster(tmp_path):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}     # workers import what this process does
    scheduler_file = tmp_path / "scheduler.json"
    procs = []
    try:
        dask = shutil.which("dask", path=str(Path(sys.executable).parent)) or "dask"
        procs.append(subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0",
                                       "--no-dashboard", "--scheduler-file", str(scheduler_file)],
                                      env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        # generous deadlines (a loaded machine starts Python processes slowly); the file counts once it
        # parses: the scheduler may be caught half-way through writing it
        address = None
        deadline = time.monotonic() + 300
        while address is None and time.monotonic() < deadline:
            try:
                address = json.loads(scheduler_file.read_text())["address"]
            except (FileNotFoundError, ValueError, KeyError):
                time.sleep(0.2)
        assert address, "the scheduler did not start"
        for k in range(2):      # one single-threaded worker per "machine"
            procs.append(subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--no-dashboard",
                                           "--local-directory", str(tmp_path / f"w{k}")],
                                          env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from distributed import Client
        with Client(address) as client:
            client.wait_for_workers(2, timeout=300)
        yield address
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def test_learning_on_a_cluster_of_separate_worker_processes_matches_the_local_run(cluster, tmp_path):
    kw = dict(groups=["gait"], max_rollouts=6, rollout_duration=2.5, seed=3, progress=False)
    remote = hyq_cosim.learn("flat-0.5", scheduler=cluster, out=tmp_path / "remote", **kw)
    local = hyq_cosim.learn("flat-0.5", workers=1, out=tmp_path / "local", **kw)
    assert remote.summary["learned_params"] == local.summary["learned_params"]
    assert remote.summary["rollouts"] == local.summary["rollouts"]

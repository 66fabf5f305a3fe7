"""The rollout runner's recovery paths: a worker killed mid-rollout (once: a fresh pool runs the batch again;
twice: every rollout of the batch is recorded as failed, and learning goes on), and an interrupt while
rollouts run on a Dask cluster (the queued rollouts are cancelled, not left to run)."""
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from hyq_cosim.tuning.runner import RolloutRunner


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except FileNotFoundError:
        return False


def _wait_until(condition, seconds: float = 60.0) -> bool:
    deadline = time.monotonic() + seconds
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.05)
    return condition()


def killed_on_first_calls(scenario: str, params, seed: int, marker_dir: str, kills: int) -> dict:
    """A rollout whose worker is SIGKILLed on the first ``kills`` calls of the whole test (as the kernel's
    OOM killer or a segfaulting FMU would end it); later calls return their worker's pid."""
    for k in range(kills):
        try:
            os.close(os.open(Path(marker_dir, f"kill-{k}"), os.O_CREAT | os.O_EXCL))
        except FileExistsError:
            continue
        Path(marker_dir, f"pid-{k}").write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return {"status": "ok", "cost": float(seed), "seed": seed, "pid": os.getpid()}


def killed_when_asked(scenario: str, params, seed: int, marker_dir: str, die: bool) -> dict:
    if die:
        Path(marker_dir, f"pid-{os.getpid()}").touch()
        os.kill(os.getpid(), signal.SIGKILL)
    return {"status": "ok", "cost": float(seed), "seed": seed, "pid": os.getpid()}


def error_then_killed(scenario: str, params, seed: int, marker_dir: str) -> dict:
    """A rollout that fails with an error (an FMU refusing a value, say) and whose retry kills its worker."""
    try:
        os.close(os.open(Path(marker_dir, f"error-{seed}"), os.O_CREAT | os.O_EXCL))
    except FileExistsError:
        Path(marker_dir, f"pid-{os.getpid()}").touch()
        os.kill(os.getpid(), signal.SIGKILL)
    return {"status": "error: RuntimeError: solver exploded", "cost": float("nan"), "seed": seed}


def test_a_worker_killed_once_runs_the_batch_again_on_a_fresh_pool(tmp_path):
    """Catches a runner that gives up on a dead worker (BrokenProcessPool up to the learning run), loses or
    reorders the batch's results, or keeps using the broken pool."""
    jobs = [("flat-0.5", None, seed, str(tmp_path), 1) for seed in (11, 12, 13)]
    with RolloutRunner(killed_on_first_calls, workers=2) as runner:
        results = runner.run(jobs)
        fresh_workers = {r["pid"] for r in results}
    assert [r["status"] for r in results] == ["ok"] * 3
    assert [r["seed"] for r in results] == [11, 12, 13]           # in submission order, none lost
    assert not any(r.get("retried") for r in results)             # a rerun of the batch, not an error retry
    killed = int((tmp_path / "pid-0").read_text())
    assert killed not in fresh_workers and not _alive(killed)
    assert _wait_until(lambda: not any(_alive(p) for p in fresh_workers)), "the fresh pool's workers outlived it"


def test_a_worker_killed_twice_fails_the_batch_and_the_runner_goes_on(tmp_path):
    """Catches a runner that retries a dying rollout forever, raises instead of recording the failure, or
    leaves the second pool's processes behind; after it, the runner still runs rollouts."""
    jobs = [("flat-0.5", None, seed, str(tmp_path), True) for seed in (21, 22)]
    with RolloutRunner(killed_when_asked, workers=2) as runner:
        results = runner.run(jobs)
        assert [r["status"] for r in results] == ["error: the worker running this rollout died twice"] * 2
        assert [r["seed"] for r in results] == [21, 22]
        assert all(r["cost"] != r["cost"] for r in results)      # NaN: no cost to learn from
        after = runner.run([("flat-0.5", None, 23, str(tmp_path), False), ("flat-0.5", None, 24, str(tmp_path), False)])
    assert [(r["status"], r["seed"]) for r in after] == [("ok", 23), ("ok", 24)]
    dead = [int(p.name.split("-")[1]) for p in tmp_path.glob("pid-*")]
    assert len(dead) >= 2                                          # both pools lost a worker
    assert _wait_until(lambda: not any(_alive(p) for p in dead + [r["pid"] for r in after]))


def test_a_worker_killed_while_retrying_a_failed_rollout_is_recorded_not_raised(tmp_path):
    """Catches the error retry's unguarded second submission: a rollout that fails with an error and whose
    retry then kills its worker must be recorded as failed like any lost worker, not end the learning
    run with BrokenProcessPool."""
    jobs = [("flat-0.5", None, seed, str(tmp_path)) for seed in (31, 32)]
    with RolloutRunner(error_then_killed, workers=2) as runner:
        results = runner.run(jobs)
    assert [r["seed"] for r in results] == [31, 32]
    assert all(r["status"].startswith("error") and r.get("retried") for r in results), results
    dead = [int(p.name.split("-")[1]) for p in tmp_path.glob("pid-*")]
    assert dead and _wait_until(lambda: not any(_alive(p) for p in dead))


def test_an_interrupt_cancels_the_rollouts_queued_on_a_dask_cluster(tmp_path):
    """Catches an interrupted run whose queued rollouts go on on the cluster (neither cancelled nor freed
    by closing the client; fails when both are removed): with one worker thread, the first rollout blocks
    until released; the interrupt arrives while it runs; the two queued behind it must never start, and
    the scheduler must forget all three."""
    distributed = pytest.importorskip("distributed")
    started, release = tmp_path / "started", tmp_path / "release"
    started.mkdir()

    def blocking_rollout(scenario, params, seed):      # a local function: Dask ships it by value
        Path(started, str(seed)).touch()
        if seed == 0:
            deadline = time.monotonic() + 800          # released by the test; this only bounds a hang
            while not release.exists() and time.monotonic() < deadline:
                time.sleep(0.05)
        return {"status": "ok", "cost": 0.0, "seed": seed}

    main_thread = threading.main_thread().ident

    def interrupt_once_started():
        if _wait_until(lambda: (started / "0").exists(), 600):      # a loaded worker starts late
            signal.pthread_kill(main_thread, signal.SIGINT)

    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        runner = RolloutRunner(blocking_rollout, scheduler=cluster.scheduler_address)
        interrupter = threading.Thread(target=interrupt_once_started, daemon=True)
        interrupter.start()
        try:
            # the interrupt's traceback (kept here) holds the runner's futures: only a cancel or the
            # client's close, not garbage collection, can free their tasks while it lives
            with pytest.raises(KeyboardInterrupt) as interrupted:
                with runner:
                    runner.run([("flat-0.5", None, seed) for seed in (0, 1, 2)])
            interrupter.join(timeout=600)
            assert _wait_until(lambda: not cluster.scheduler.tasks), list(cluster.scheduler.tasks)
            del interrupted
            release.touch()                              # the running rollout ends; nothing follows it
            with distributed.Client(cluster.scheduler_address) as client:
                assert client.submit(lambda: 42).result(timeout=120) == 42     # the worker is free again
        finally:
            release.touch()
    assert sorted(p.name for p in started.iterdir()) == ["0"]


def sleepy(scenario: str, params, seed: int, seconds: float) -> dict:
    time.sleep(seconds)
    return {"status": "ok", "seed": seed}


def test_terminated_workers_leave_no_pool_thread_for_the_interpreters_exit(tmp_path):
    """After an interrupt (close(terminate=True)) the pool's manager thread has ended: CPython before 3.13
    wakes every live one at exit without a lock against it closing its pipe (gh-125451), and a study stopped
    by SIGTERM printed that race's "OSError: [Errno 9] Bad file descriptor" traceback after its own message."""
    runner = RolloutRunner(sleepy, workers=2)
    assert runner.run([("flat-0.5", None, k, 0.0) for k in range(2)])[0]["status"] == "ok"
    pool = runner._pool
    busy = [pool.submit(sleepy, "flat-0.5", None, k, 30.0) for k in range(2)]
    time.sleep(1.0)                                   # both workers busy, as when Ctrl-C comes
    manager = pool._executor_manager_thread
    runner.close(terminate=True)
    assert manager is not None and not manager.is_alive()
    assert all(f.done() for f in busy)

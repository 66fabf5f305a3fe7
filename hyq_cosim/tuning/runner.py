"""Rollouts in parallel: a local process pool or a Dask cluster, always shut down, never leaked.

Results come back in submission order, so a learning run does not depend on the number of workers. A
rollout whose result is an error, or whose worker died, is run once more; an interrupt
(KeyboardInterrupt, or SIGTERM turned into one by the command) stops the workers at once.
"""
from __future__ import annotations

import logging
import multiprocessing as mp
import os
import signal
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from hyq_cosim.processes import check_main_importable, raise_if_bootstrap_failed
from hyq_cosim.tuning.evaluate import failed_result

log = logging.getLogger(__name__)


def _worker_init() -> None:
    # Ctrl-C reaches the whole process group: the parent decides, the workers must not die mid-write
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def check_workers(workers) -> None:
    """``workers``: None (all cores) or a count of local processes, at least 1."""
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers = {workers!r}: need an integer of at least 1")


def local_workers(workers: int | None) -> int:
    """The local processes to start for ``workers`` (checked): all cores for None, and never more than
    the cores (more processes than cores only slow every rollout down), with a warning when capped."""
    check_workers(workers)
    cores = os.cpu_count() or 1
    if workers is None:
        return cores
    if workers > cores:
        log.warning("workers = %d: this machine has %d cores; using %d worker processes", workers, cores, cores)
        return cores
    return workers


class RolloutRunner:
    """``run(jobs)`` evaluates ``rollout(*job)`` for every job. Use as a context manager."""

    def __init__(self, rollout, workers: int = 1, scheduler: str | None = None):
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers = {workers!r}: need an integer >= 1")
        self.rollout, self.workers, self.scheduler = rollout, workers, scheduler
        self._pool: ProcessPoolExecutor | None = None
        self._client = None
        if scheduler:
            try:
                from dask.distributed import Client
            except ImportError:
                from hyq_cosim.tuning.cluster import NEEDS_DASK
                raise ValueError(NEEDS_DASK) from None
            from hyq_cosim.tuning.cluster import check_scheduler_address, no_scheduler_error
            check_scheduler_address(scheduler)      # tls:// without credentials: a clear error
            try:
                self._client = Client(scheduler)
            except OSError as exc:          # no scheduler there (distributed waits its connect timeout, 30 s)
                raise no_scheduler_error(scheduler, exc) from None
            log.info("rollouts on the Dask cluster at %s", scheduler)

    @property
    def parallelism(self) -> int:
        if self._client is not None:
            return max(1, sum(self._client.nthreads().values()))
        return self.workers

    def __enter__(self) -> "RolloutRunner":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(terminate=exc_type is not None)

    def _submit_all(self, jobs) -> list[dict]:
        if self._client is not None:
            futures = [self._client.submit(self.rollout, *job, pure=False) for job in jobs]
            try:
                return [f.result() for f in futures]
            except BaseException:
                self._client.cancel(futures)
                raise
        if self.workers <= 1:
            return [self.rollout(*job) for job in jobs]
        return list(self._local_pool().map(self.rollout, *zip(*jobs)))

    def _local_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            check_main_importable()
            self._pool = ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"),
                                             initializer=_worker_init)
        return self._pool

    def _worker_died(self) -> None:
        """A worker died: a clear error if the workers could not start at all, else a fresh pool next."""
        processes = list((getattr(self._pool, "_processes", None) or {}).values())
        self._discard_pool()
        raise_if_bootstrap_failed(processes)

    def _submit_on_a_live_pool(self, jobs) -> tuple[list[dict], bool]:
        """The jobs' results and whether their workers died twice (then every result is a failure)."""
        try:
            return self._submit_all(jobs), False
        except BrokenProcessPool:          # a worker died: a fresh pool, and every job of the batch again
            self._worker_died()
            log.warning("a rollout worker died; running the batch of %d again on a fresh pool", len(jobs))
            try:
                return self._submit_all(jobs), False
            except BrokenProcessPool:
                self._worker_died()
                return [failed_result(job[2], "error: the worker running this rollout died twice")
                        for job in jobs], True

    def run(self, jobs: list[tuple]) -> list[dict]:
        if not jobs:
            return []
        results, died_twice = self._submit_on_a_live_pool(jobs)
        if died_twice:                     # already run twice: no error retry on top
            return results
        retry = [k for k, r in enumerate(results) if r["status"].startswith("error")]
        if retry:
            log.info("retrying %d failed rollout(s) once", len(retry))
            # the retry's worker may die too (an FMU that failed, then crashed): recorded, never raised
            again, _ = self._submit_on_a_live_pool([jobs[k] for k in retry])
            for k, r in zip(retry, again):
                r["retried"] = True
                results[k] = r
        return results

    def as_completed(self, jobs: list[tuple]):
        """Yield ``(index, result)`` as each job finishes (studies record every result at once, so an
        interrupt loses at most the jobs still running)."""
        if self._client is not None:
            from dask.distributed import as_completed
            futures = {self._client.submit(self.rollout, *job, pure=False): k for k, job in enumerate(jobs)}
            try:
                for f in as_completed(futures):
                    yield futures[f], f.result()
            except BaseException:
                self._client.cancel(list(futures))
                raise
            return
        if self.workers <= 1:
            for k, job in enumerate(jobs):
                yield k, self.rollout(*job)
            return
        from concurrent.futures import as_completed
        pool = self._local_pool()
        futures = {pool.submit(self.rollout, *job): k for k, job in enumerate(jobs)}
        try:
            for f in as_completed(futures):
                yield futures[f], f.result()
        except BrokenProcessPool:
            self._worker_died()
            raise

    def _discard_pool(self) -> None:
        if self._pool is not None:
            self._terminate_pool()
            self._pool = None

    def _terminate_pool(self) -> None:
        pool = self._pool
        # before shutdown: on Python < 3.14 shutdown() drops the pool's list of processes and its thread
        processes = list((getattr(pool, "_processes", None) or {}).values())
        manager = getattr(pool, "_executor_manager_thread", None)
        if hasattr(pool, "terminate_workers"):          # Python >= 3.14
            pool.terminate_workers()
        else:
            pool.shutdown(wait=False, cancel_futures=True)
            for p in processes:
                p.terminate()
        for p in processes:
            p.join(timeout=5)
        # the manager thread closes its wakeup pipe as it ends; left running, CPython < 3.13 may write to
        # that pipe at interpreter exit as it closes (gh-125451): an "OSError: Bad file descriptor" traceback
        if manager is not None:
            manager.join(timeout=5)

    def close(self, terminate: bool = False) -> None:
        """Stop the workers (at once with ``terminate``, e.g. after an interrupt); safe to call twice."""
        if self._pool is not None:
            if terminate:
                self._terminate_pool()
            else:
                self._pool.shutdown(wait=True)
            self._pool = None
        if self._client is not None:
            self._client.close()
            self._client = None

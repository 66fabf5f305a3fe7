"""Worker processes started with ``spawn`` re-import the main program: what goes wrong, said clearly.

A spawned worker runs the main script again (as ``__mp_main__``) before it takes any work. A script
that calls ``hyq_cosim.learn`` at its top level, without ``if __name__ == "__main__":``, would then run
the whole program again in every worker; a program read from stdin cannot be re-imported at all. Both
used to end as "the worker running this rollout died twice" for every rollout. Now:

- every library entry point calls :func:`refuse_in_worker_bootstrap`: inside a worker's import of the
  main script it prints one line saying what to change and ends the worker with
  :data:`WORKER_BOOTSTRAP_EXIT`;
- the pool's owner calls :func:`check_main_importable` before it starts workers, and
  :func:`raise_if_bootstrap_failed` when a worker died, which turns that exit code into a
  :class:`WorkerStartError` with the same advice.
"""
from __future__ import annotations

import os
import sys

WORKER_BOOTSTRAP_EXIT = 86      # a worker that found the main script unguarded

GUARD_ADVICE = ('put the calls of your script under  if __name__ == "__main__":  (worker processes '
                "import the script again; see the README), or pass workers=1")


class WorkerStartError(RuntimeError):
    """The rollout workers could not start; the message says why and what to change."""


def refuse_in_worker_bootstrap(what: str) -> None:
    """Called by the library's entry points: while a spawned worker imports the main script (its
    unguarded top level calling ``what``), end that worker with a one-line explanation."""
    from multiprocessing import process
    if getattr(process.current_process(), "_inheriting", False):
        sys.stderr.write(f"hyq-cosim worker: the main script called {what}() while a worker process imported "
                         f"it; {GUARD_ADVICE}\n")
        sys.stderr.flush()
        os._exit(WORKER_BOOTSTRAP_EXIT)


def check_main_importable() -> None:
    """Before starting spawned workers: the main program must be a file they can import again."""
    main = sys.modules.get("__main__")
    if main is None or getattr(main, "__spec__", None) is not None:
        return                                  # python -m ...: re-imported by module name
    path = getattr(main, "__file__", None)
    if path is not None and not os.path.isfile(path):
        raise WorkerStartError(f"the main program ({path}) is not a file, so worker processes cannot import it; "
                               "save it as a .py file and run it with python FILE (calls under "
                               'if __name__ == "__main__":), or pass workers=1')


def raise_if_bootstrap_failed(processes) -> None:
    """After a worker died: a :class:`WorkerStartError` if one of ``processes`` found the main script
    unguarded (its exit code); otherwise nothing (the caller handles an ordinary crash)."""
    for p in processes:
        p.join(timeout=5)
        if p.exitcode == WORKER_BOOTSTRAP_EXIT:
            raise WorkerStartError(f"the rollout workers stopped at start-up: the main script calls hyq_cosim "
                                   f"at its top level; {GUARD_ADVICE}")

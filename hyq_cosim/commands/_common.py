"""What every command shares: logging to stderr, SIGTERM as an interrupt, exit codes."""
from __future__ import annotations

import contextlib
import logging
import signal
import sys

from hw.realtime import sigterm_as_exception

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


def setup_logging(verbose: bool = False) -> None:
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")


def sigterm_as_interrupt():
    """Inside the block SIGTERM raises KeyboardInterrupt, so one code path (the library's cleanup:
    workers stopped, checkpoint intact, boards on HOLD) serves Ctrl-C and a kill alike."""
    return sigterm_as_exception(KeyboardInterrupt)


@contextlib.contextmanager
def sigint_as_interrupt():
    """Inside the block SIGINT raises KeyboardInterrupt whatever the process inherited: a command started
    in the background by a non-interactive shell (``cmd &`` in a script, a CI runner) inherits SIGINT
    ignored, and Python then installs no handler, so Ctrl-C or ``kill -INT`` would be ignored. The
    previous handler is restored on exit."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def run(main) -> int:
    """The ``python -m`` entry points: ``main()``'s exit code, or 130 when it was interrupted.

    The commands print what an interrupt leaves behind and re-raise it: only the process boundary turns
    KeyboardInterrupt into an exit code, so a ``main()`` called inside another program (a test suite, a
    notebook) does not swallow that program's Ctrl-C."""
    try:
        with sigint_as_interrupt():     # kill -INT works on a command a script started with `cmd &` too
            return main()
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED


def error(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return EXIT_USAGE


def scheduler_unreachable(address: str | None) -> int | None:
    """A ``--scheduler`` where nothing listens, or a malformed one, said in one line before the command
    makes any directory: its exit code (1, or 2 for bad input); None when there is no scheduler or it answers."""
    if not address:
        return None
    from hyq_cosim.processes import WorkerStartError
    from hyq_cosim.tuning.cluster import probe_scheduler
    try:
        probe_scheduler(address)
    except ValueError as exc:
        return error(str(exc))
    except WorkerStartError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    return None


# the native parts every run needs, by their build-cache prefixes (fmus.cbuild)
NATIVE_PARTS = ("hyq_kernel-", "rcf_gen-", "actuator_chain-", "fmus")


def announce_native_build() -> None:
    """Say so before the one-time build of the native parts (C kernel, controller, FMUs), which would
    otherwise look like a run stuck at its first step."""
    from fmus.cbuild import cache_dir
    cache = cache_dir()
    missing = [p for p in NATIVE_PARTS if not any(cache.glob(p + "*"))]
    if missing:
        print(f"building native parts into {cache} (one time, ~1-2 min on 2 cores; later runs start at once)",
              file=sys.stderr, flush=True)

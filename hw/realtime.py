"""Time for the bus master: the clock it waits on, what it does to stay on time, what it measured.

- :class:`WallClock`: hardware. ``wait_until`` sleeps to an absolute monotonic time (late ticks are
  skipped, never caught up in a burst).
- :class:`LockStepClock`: rehearsals and tests. Master time is simulated; ``wait_until`` lets the
  simulated boards run until then (``hw.nodes.SimulatedRobot.run_until``), so results do not depend on
  this machine's timing. Wall-clock time is still recorded.
- :class:`RealTimeConfig` and :func:`realtime_section`: while the cyclic loop runs, the garbage collector
  is frozen and off (``gc.freeze()``: its pauses were tens of ms), and where permitted the process is
  scheduled ``SCHED_FIFO`` and its memory locked; everything is restored on the way out.
- :class:`CycleStats`: per cycle the nominal time, the wall-clock time of SYNC, the lateness and the
  work time, in arrays allocated before the loop; missed ticks and late setpoints are counted.
- :class:`Terminated` and :func:`sigterm_as_exception`: a command turns SIGTERM into an exception so the
  master's fail-safe exit runs (library code chooses no signal's behaviour by itself).
- :func:`signals_at_safe_points`: while the master talks to the buses, a signal's Python handler (the
  command's choice) runs where the master asks for it, not between any two bytecodes.
"""
from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import functools
import gc
import logging
import os
import signal
import threading
import time
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)


class WallClock:
    realtime = True

    def __init__(self):
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def wait_until(self, t: float) -> None:
        delay = t - self.now()
        if delay > 0:
            time.sleep(delay)

    def poll(self) -> None:
        pass


class LockStepClock:
    """Simulated master time; waiting hands the time to ``advance(t)`` (the simulated boards)."""
    realtime = False

    def __init__(self, advance):
        self.t = 0.0
        self.advance = advance

    def now(self) -> float:
        return self.t

    def wait_until(self, t: float) -> None:
        if t > self.t:
            self.advance(t)
            self.t = t
        else:
            self.advance(self.t)

    def poll(self) -> None:
        self.advance(self.t)


@dataclass(frozen=True)
class RealTimeConfig:
    """How the cyclic loop protects its deadlines. ``max_lateness``: a cycle that starts later than this
    after its tick trips the supervisor (``deadline_missed``); ``fifo_priority``: SCHED_FIFO priority to
    request (None: leave the policy); ``lock_memory``: mlockall where permitted."""
    max_lateness: float = 6e-3
    freeze_gc: bool = True
    fifo_priority: int | None = None
    lock_memory: bool = False


@dataclass
class CycleStats:
    """What the cyclic loop measured. Arrays hold one entry per cycle run (``cycles`` of them)."""
    capacity: int
    period: float
    t_nominal: np.ndarray = field(init=False)
    t_wall: np.ndarray = field(init=False)      # time.time() when SYNC left
    t_mono: np.ndarray = field(init=False)      # monotonic time when SYNC left
    lateness: np.ndarray = field(init=False)    # SYNC sent this long after its tick [s]
    work: np.ndarray = field(init=False)        # SYNC to the last setpoint frame [s]
    cycles: int = 0
    missed_ticks: int = 0                       # ticks skipped because the loop was more than a period late
    late_setpoints: int = 0                     # setpoints not sent because they were past their deadline
    realtime_granted: dict = field(default_factory=dict)

    def __post_init__(self):
        n = self.capacity
        self.t_nominal, self.t_wall, self.t_mono = np.zeros(n), np.zeros(n), np.zeros(n)
        self.lateness, self.work = np.zeros(n), np.zeros(n)

    def summary(self) -> dict:
        n = self.cycles
        out = {"cycles": n, "period_ms": 1e3 * self.period, "missed_ticks": self.missed_ticks,
               "late_setpoints": self.late_setpoints,
               "missed_deadlines": self.missed_ticks + self.late_setpoints,
               "realtime": dict(self.realtime_granted)}
        if n >= 2:
            periods = np.diff(self.t_mono[:n])
            span = self.t_mono[n - 1] - self.t_mono[0]
            out.update({"achieved_rate_hz": float((n - 1) / span) if span > 0 else float("nan"),
                        "period_p99_ms": 1e3 * float(np.percentile(periods, 99)),
                        "period_max_ms": 1e3 * float(periods.max()),
                        "lateness_p99_ms": 1e3 * float(np.percentile(self.lateness[:n], 99)),
                        "lateness_max_ms": 1e3 * float(self.lateness[:n].max()),
                        "work_median_ms": 1e3 * float(np.median(self.work[:n])),
                        "work_p99_ms": 1e3 * float(np.percentile(self.work[:n], 99)),
                        "missed_fraction": float((self.missed_ticks + self.late_setpoints) / (n + self.missed_ticks))})
        return out


@contextlib.contextmanager
def realtime_section(cfg: RealTimeConfig, granted: dict | None = None):
    """Freeze and disable the GC, request SCHED_FIFO and lock memory where asked and permitted; restore
    all of it on exit. ``granted`` is filled with what took effect."""
    granted = {} if granted is None else granted
    gc_was_enabled = gc.isenabled()
    old_policy = None
    locked = False
    try:
        if cfg.freeze_gc:                         # (the master collects before enable(): a full
            gc.freeze()                           # collection here could outlast the boards' watchdogs)
            gc.disable()
            granted["gc_frozen"] = True
        if cfg.fifo_priority is not None and hasattr(os, "sched_setscheduler"):
            try:
                old_policy = (os.sched_getscheduler(0), os.sched_getparam(0))
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.fifo_priority))
                granted["sched_fifo"] = cfg.fifo_priority
            except (PermissionError, OSError) as exc:
                old_policy = None
                granted["sched_fifo"] = f"refused: {exc}"
                log.warning("SCHED_FIFO refused (%s): the loop runs with the default policy", exc)
        if cfg.lock_memory:
            libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
            if libc.mlockall(3) == 0:              # MCL_CURRENT | MCL_FUTURE
                locked = True
                granted["memory_locked"] = True
            else:
                granted["memory_locked"] = f"refused: errno {ctypes.get_errno()}"
        yield granted
    finally:
        if locked:
            ctypes.CDLL(ctypes.util.find_library("c")).munlockall()
        if old_policy is not None:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, old_policy[0], old_policy[1])
        if cfg.freeze_gc:
            gc.unfreeze()
            if gc_was_enabled:
                gc.enable()


class Terminated(BaseException):
    """SIGTERM, raised in the main thread by :func:`sigterm_as_exception` (a BaseException like
    KeyboardInterrupt, so ``except Exception`` does not swallow it)."""


@contextlib.contextmanager
def sigterm_as_exception(exception: type[BaseException] = None):
    """For commands: while inside, SIGTERM raises ``exception`` (default :class:`Terminated`) in the main
    thread; the previous handler is restored on exit."""
    exception = exception or Terminated

    def handler(signum, frame):
        raise exception(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def signals_at_safe_points(signums=(signal.SIGINT, signal.SIGTERM), second_at_once: bool = True):
    """Inside, a signal whose handler is a Python function (KeyboardInterrupt's default handler, the one
    :func:`sigterm_as_exception` installs) is only recorded; the yielded ``deliver()`` runs the recorded
    handlers -- raising their exception -- where the caller puts it. On a normal exit what is still
    pending is delivered after the handlers are restored; on an exception it is dropped (already stopping).

    Why: Python runs a signal's handler between any two bytecodes of the main thread, and an exception
    raised there can leave a lock taken and never released (CPython: a ``with lock:`` whose ``__enter__``
    has acquired but whose block has not begun). In a rehearsal that lock was python-can's virtual-bus
    queue: the fail-safe's HOLD frames then waited on it for ever. The master calls ``deliver()`` at the
    start of each cycle, where it holds no lock, so a signal acts within one period.

    ``second_at_once``: the same signal again while the first still waits runs its handler at once, so
    a second Ctrl-C still stops a controller stuck inside one cycle (the fail-safe passes False: its
    HOLD train is bounded, nothing may cut it short). Handlers that are not Python functions (SIG_DFL,
    SIG_IGN) are left alone, and so is every handler outside the main thread (only the main thread can
    set them): there ``deliver()`` does nothing."""
    pending: list[tuple] = []
    deferring = True

    def deliver() -> None:
        while pending:
            handler, signum, frame = pending.pop(0)
            handler(signum, frame)

    def record(handler, signum, frame) -> None:
        if not deferring or (second_at_once and any(s == signum for _, s, _ in pending)):
            handler(signum, frame)               # the section is closing, or a second one while the first waits
            return
        pending.append((handler, signum, frame))

    if threading.current_thread() is not threading.main_thread():
        yield deliver
        return
    previous = {}
    try:
        # inside the try: a signal arriving between two installations (its handler raising) still has
        # the ones already installed restored
        for signum in signums:
            handler = signal.getsignal(signum)
            if callable(handler):
                previous[signum] = handler
                signal.signal(signum, functools.partial(record, handler))
        yield deliver
    except BaseException:
        pending.clear()
        raise
    finally:
        # from here a wrapper not yet restored runs its handler at once (no bus lock is held here), so an
        # exception raised between two restores cannot leave a signal recorded where nobody delivers it
        deferring = False
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    deliver()

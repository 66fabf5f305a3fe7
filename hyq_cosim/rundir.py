"""Run directories that nothing a user does can lose: one kind per directory, a lock, whole-line logs,
strict JSON.

- :func:`check_output_dir` — the one check every command makes of ``--out`` before any work: a
  directory (created if missing) that can be written to, else a ``ValueError`` saying what is wrong.
- :func:`claim_run_dir` — a command writes only into a new (or empty) directory or one the same kind
  of command made: the marker file ``.hyq-cosim-run`` says which kind made it.
- :class:`RunLock` — ``fcntl.flock`` on ``.lock``: a second writer gets an error naming the holder.
- :func:`append_line` / :func:`read_jsonl` — an append is one whole line or nothing (a failed write,
  e.g. a full disk, is cut back and raised as :class:`RunWriteError`); a reader drops a torn last
  line with a warning and names the file and line of anything else it cannot read.
- :func:`dumps` / :func:`write_json` — strict JSON (RFC 8259): NaN and infinities become ``null``.
"""
from __future__ import annotations

import errno
import json
import logging
import math
import os
import socket
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

MARKER = ".hyq-cosim-run"
LOCK = ".lock"
KINDS = ("learn", "simulate", "gait", "trial", "gaitmap", "bandwidth", "compare", "transfer", "calibration-loop",
         "online-learning", "efficiency", "library",
         "library-check", "study", "fidelity", "mission")


class RunWriteError(OSError):
    """A run's file could not be written (full disk, read-only file system ...); the run is left as it
    was before the write, so it can be resumed once the cause is fixed."""


class RunDirError(ValueError):
    """An output directory that this command must not write into; the message says why and what to do."""


# --- strict JSON
def _strict(obj):
    """``obj`` with every non-finite float as None and numpy scalars/arrays as plain Python."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_strict(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _strict(obj.tolist())
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return _strict(float(obj))
    return obj


def dumps(obj, *, indent: int | None = None, default=str, **kwargs) -> str:
    """``json.dumps`` that writes only strict JSON: NaN / inf as ``null``, never a bare ``NaN``.
    Finite floats are written exactly as ``json.dumps`` writes them (bit-identical round trip)."""
    return json.dumps(_strict(obj), indent=indent, default=default, allow_nan=False, **kwargs)


def write_json(path: str | Path, obj, *, indent: int | None = 2, default=str) -> Path:
    """Strict JSON into ``path``, replaced atomically (a reader never sees half a file)."""
    path = Path(path)
    atomic_write(path, dumps(obj, indent=indent, default=default) + "\n")
    return path


def atomic_write(path: Path, text: str) -> None:
    """``text`` into ``path`` through a temporary file and a rename; on failure the old file is kept."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise RunWriteError(exc.errno, f"could not write {path}: {exc.strerror or exc}; the previous "
                            "version is unchanged (free space or fix permissions, then run again)") from exc


# --- whole-line logs
def append_line(path: str | Path, line: str) -> None:
    """Append ``line`` (without its newline) to ``path`` as one whole line or not at all."""
    data = (line.rstrip("\n") + "\n").encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        size = os.fstat(fd).st_size
        try:
            written = 0
            while written < len(data):
                written += os.write(fd, data[written:])
            os.fsync(fd)
        except OSError as exc:
            os.ftruncate(fd, size)          # no torn line left behind
            raise RunWriteError(exc.errno, f"could not append to {path}: {exc.strerror or exc}; the file is "
                                "as it was before this record (free space, then resume the run)") from exc
    finally:
        os.close(fd)


def read_jsonl(path: str | Path) -> list[dict]:
    """The records of a JSON-lines file. A last line without its newline (a write cut short) is dropped
    with a warning; any other unreadable line is a ``ValueError`` naming the file and the line."""
    path = Path(path)
    text = path.read_text()
    lines = text.split("\n")
    torn = lines.pop() if lines else ""        # after the last newline: "" for a whole file
    records = []
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}, line {number}: not a JSON record ({exc}); the log is corrupt") from None
    if torn.strip():
        log.warning("%s: its last line (%d characters) was cut short by an interrupted write; it is ignored",
                    path, len(torn))
    return records


# --- the output directory
def check_output_dir(out: str | Path) -> Path:
    """``out`` as a directory that exists (created if needed) and can be written to; else ``ValueError``
    naming the path and what is wrong. Every command calls it before its work starts."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise RunDirError(f"output directory {out} is an existing file; give a directory path")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunDirError(f"output directory {out} cannot be created: {exc.strerror or exc}; give a "
                          "directory you can write to") from None
    probe = out / f".write-test-{os.getpid()}"
    try:
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise RunDirError(f"output directory {out} is not writable: {exc.strerror or exc}; give a "
                          "directory you can write to") from None
    return out


def run_kind(out: str | Path) -> str | None:
    """The kind of run that made ``out`` (its marker), or None."""
    marker = Path(out) / MARKER
    if not marker.is_file():
        return None
    try:
        return json.loads(marker.read_text()).get("kind")
    except (OSError, ValueError, AttributeError):
        return "unknown"


def _looks_like(out: Path) -> str | None:
    """The kind of an unmarked run directory written before markers existed."""
    if (out / "checkpoint.json").exists() or (out / "rollouts.jsonl").exists():
        return "learn"
    if (out / "frames.blf").exists():
        return "trial"
    if (out / "loop.json").exists() or (out / "trial-fit").is_dir():
        return "calibration-loop"
    if (out / "study.json").exists():
        return "study"
    if (out / "invocations.jsonl").exists():
        return "fidelity"
    return None


def _is_claim_leftover(path: Path) -> bool:
    """What an earlier claim of this directory leaves when it is killed before its marker lands (the
    lock, the marker's temporary file, a write probe): it makes the directory no other program's."""
    name = path.name
    return name in (LOCK, MARKER + ".tmp") or name.startswith(".write-test-")


def check_claimable(out: str | Path, kind: str) -> Path:
    """What :func:`claim_run_dir` refuses, checked without creating or marking anything (for a command
    that checks the rest of its input before it makes its directory)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise RunDirError(f"output directory {out} is an existing file; give a directory path")
    if out.is_dir():
        _refuse_foreign(out, kind)
    return out


def claim_run_dir(out: str | Path, kind: str) -> Path:
    """``out`` checked (:func:`check_output_dir`) and marked as a ``kind`` run. Refused: a directory
    another kind of run made, or one holding files no hyq-cosim run made (nothing is overwritten)."""
    out = Path(out)
    _refuse_foreign(out, kind)
    check_output_dir(out)
    if not (out / MARKER).exists():
        atomic_write(out / MARKER, dumps({"kind": kind, "format": "hyq-cosim run directory"}) + "\n")
    return out


def _refuse_foreign(out: Path, kind: str) -> None:
    if kind not in KINDS:
        raise ValueError(f"kind = {kind!r}: use one of {', '.join(KINDS)}")
    existing = run_kind(out) if out.is_dir() else None
    if existing is None and out.is_dir():
        existing = _looks_like(out)
        if existing is None and any(not _is_claim_leftover(p) for p in out.iterdir()):
            raise RunDirError(f"output directory {out} already holds files that no hyq-cosim {kind} made; "
                              "give a new directory")
    if existing is not None and existing != kind:
        a, b = _article(existing), _article(kind)
        raise RunDirError(f"output directory {out} holds {a} {existing} run; {b} {kind} writes only into a new "
                          f"directory or one {b} {kind} made — give another --out")


def _article(word: str) -> str:
    return "an" if word[:1] in "aeiou" else "a"


def next_free_dir(base: str | Path) -> Path:
    """``base`` if it does not exist yet, else the first of ``base-2``, ``base-3`` ... that does not
    (for default run directories: a second run never lands in the first one's directory)."""
    base = Path(base)
    number = 1
    candidate = base
    while candidate.exists():        # base-2 even if base ends in a number (a seed): never ambiguous
        number += 1
        candidate = base.with_name(f"{base.name}-{number}")
    return candidate


# --- one writer per run directory
class RunLock:
    """An exclusive ``fcntl.flock`` on ``out/.lock`` for as long as the block runs; the holder's pid and
    host are written into the lock file so that a second writer's error can name them."""

    def __init__(self, out: str | Path):
        self.path = Path(out) / LOCK
        self._fd: int | None = None

    def __enter__(self) -> "RunLock":
        import fcntl
        if self._fd is not None:            # already held (a learning hands its lock on to the run)
            return self
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
            os.close(fd)
            if exc.errno in (errno.EAGAIN, errno.EACCES):
                raise RunDirError(f"run directory {self.path.parent} is in use by {holder}; wait for it to "
                                  "finish (or stop it), or give another --out") from None
            raise
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on host {socket.gethostname()}\n".encode(), 0)
        self._fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            os.ftruncate(self._fd, 0)
            os.close(self._fd)              # closing the descriptor releases the lock
            self._fd = None

"""Loading FMUs once and instantiating them many times (FMI 3.0 and FMI 2.0 Co-Simulation).

fmpy reads, validates and extracts the FMU and instantiates it; after initialisation the fast path uses
the FMU's raw function pointers (``set``, ``get``, ``do_step``) from the native chain (``chain.c``).
fmpy's high-level methods are for set-up, tests and state save/restore, never for the 1 kHz loop.

:func:`load_fmu` keeps one :class:`LoadedFMU` per FMU file content (keyed by its SHA-256) for the life of
the process, so a worker that builds an actuator set for every rollout reads and unzips each FMU once.
Instances are independent, so any number of them can come from one cached FMU. Instances are created
with ``loggingOn = True``: what the FMU logs is kept in :attr:`FMUInstance.messages`, logged at debug
level, and quoted in every :class:`FMUError`.

After an instance returns Error or Fatal, :meth:`FMUInstance.close` makes only the calls the FMI standard
still allows (FMI 2.0 and 3.0 alike): after Error only ``freeInstance`` (no ``terminate``); after Fatal
none at all, for any instance of that FMU, which are left allocated until the process ends. Calling more
is not harmless: pythonfmu 0.7 releases its Python objects when it reports Fatal and releases them again
in ``terminate``/``freeInstance``, a double free that crashed the host in a later garbage collection.
"""
from __future__ import annotations

import atexit
import ctypes
import hashlib
import logging
import os
import shutil
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description

log = logging.getLogger(__name__)
STATUS = {0: "OK", 1: "Warning", 2: "Discard", 3: "Error", 4: "Fatal", 5: "Pending"}
ERROR, FATAL = 3, 4           # fmi2Status / fmi3Status values


class FMUError(RuntimeError):
    """An FMU failed (instantiation, initialisation or a step); the message names FMU, instance and time
    and quotes what the FMU logged."""


@dataclass(frozen=True)
class UnitInfo:
    """A unit as the FMU defines it: SI base-unit exponents, and value_SI = factor * value + offset."""
    name: str
    exponents: tuple[tuple[str, int], ...]     # non-zero (base unit, exponent) pairs, sorted
    factor: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class VariableInfo:
    name: str
    vr: int
    causality: str
    variability: str
    unit: str | None
    size: int              # number of elements (1 for scalars)
    type: str = "Float64"  # FMI type name: Float64 / Float32 / Int32 / ... (FMI 3), Real / Integer / ... (FMI 2)


BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


class LoadedFMU:
    """An FMU file read, validated and extracted once; ``instantiate`` makes independent instances.

    A context manager: leaving the block closes it (its extraction is deleted). FMUs from
    :func:`load_fmu` are shared: unpacked once per machine and content (:func:`unpacked_dir`), their
    ``close`` does nothing."""

    def __init__(self, path: str | Path, *, shared: bool = False, digest: str | None = None):
        self.path = Path(path)
        self.shared = shared
        self.fatal: str | None = None      # what returned Fatal: then no call to any instance is allowed
        if not self.path.exists():
            raise FMUError(f"FMU {self.path} does not exist")
        try:
            self.md = read_model_description(str(self.path), validate=True)
        except Exception as exc:
            raise FMUError(f"FMU {self.path}: invalid model description: {exc}") from None
        self.fmi_version = self.md.fmiVersion
        if self.md.coSimulation is None:
            raise FMUError(f"FMU {self.path} has no Co-Simulation interface (only Co-Simulation FMUs are supported)")
        if not (self.fmi_version.startswith("2.") or self.fmi_version.startswith("3.")):
            raise FMUError(f"FMU {self.path}: FMI {self.fmi_version} is not supported (use 2.0 or 3.0)")
        self.model_identifier = self.md.coSimulation.modelIdentifier
        if shared:
            self._unzip = unpacked_dir(self.path, digest or file_digest(self.path))
        else:
            self._unzip = tempfile.mkdtemp(prefix=f"hyq_fmu_{self.model_identifier}_")
            extract(str(self.path), self._unzip)
        self.units: dict[str, UnitInfo] = {}
        for u in self.md.unitDefinitions:
            b = u.baseUnit
            exps = tuple(sorted((k, int(getattr(b, k))) for k in BASE_UNITS if b is not None and getattr(b, k)))
            self.units[u.name] = UnitInfo(u.name, exps, float(b.factor) if b else 1.0, float(b.offset) if b else 0.0)
        self.variables: dict[str, VariableInfo] = {}
        for v in self.md.modelVariables:
            size = 1
            if getattr(v, "dimensions", None):
                size = int(np.prod([int(d.start) if d.start is not None else 1 for d in v.dimensions]))
            unit = v.declaredType.unit if (v.unit is None and v.declaredType is not None) else v.unit
            self.variables[v.name] = VariableInfo(v.name, v.valueReference, v.causality, v.variability, unit, size,
                                                  str(v.type))

    @property
    def is_fmi3(self) -> bool:
        return self.fmi_version.startswith("3.")

    @property
    def float_type(self) -> str:
        """The FMI type the native chain exchanges: Float64 (FMI 3) or Real (FMI 2)."""
        return "Float64" if self.is_fmi3 else "Real"

    def instantiate(self, instance_name: str, parameters: dict[str, float] | None = None,
                    start_values: dict[str, object] | None = None, start_time: float = 0.0) -> "FMUInstance":
        if getattr(self, "_unzip", None) is None:
            raise FMUError(f"FMU {self.path} was closed")
        if self.fatal:
            raise FMUError(f"FMU {self.path}: {self.fatal} returned Fatal, after which FMI allows no call to any "
                           "instance of this FMU in this process; run it again in a new process")
        return FMUInstance(self, instance_name, parameters or {}, start_values or {}, start_time)

    def close(self) -> None:
        """Delete the extraction (idempotent; nothing for a shared FMU of :func:`load_fmu`)."""
        if not self.shared:
            self._remove()

    def _remove(self) -> None:
        unzip, self._unzip = getattr(self, "_unzip", None), None
        if unzip and not self.shared:          # a shared FMU's unpacked copy belongs to the machine's cache
            shutil.rmtree(unzip, ignore_errors=True)

    def __enter__(self) -> "LoadedFMU":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        self._remove()


_CACHE: dict[str, LoadedFMU] = {}
_CACHE_LOCK = threading.Lock()


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file's content: the key of the FMU cache (a rebuilt FMU gets a new entry)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def unpacked_root() -> Path:
    from fmus.cbuild import cache_dir
    return cache_dir() / "unpacked"


def unpacked_dir(path: Path, digest: str) -> str:
    """The FMU unpacked under the build cache, once per content (``$HYQ_COSIM_CACHE/unpacked/<sha256>``):
    a pool worker that is terminated or crashes leaves nothing behind, where a per-process temporary
    extraction stayed in /tmp for ever (one per FMU and worker, a few hundred a day of learning). Unpacked
    into a temporary sibling and renamed into place, so concurrent processes never see a partial copy."""
    root = unpacked_root()
    final = root / digest
    if final.is_dir():
        os.utime(final)                        # in use: kept by the pruning below
        return str(final)
    root.mkdir(parents=True, exist_ok=True)
    _prune(root)
    partial = tempfile.mkdtemp(prefix=f".{digest[:16]}-", dir=root)
    try:
        extract(str(path), partial)
        try:
            os.rename(partial, final)          # atomic; fails when another process got there first
        except OSError:
            if not final.is_dir():
                raise
    finally:
        shutil.rmtree(partial, ignore_errors=True)
    return str(final)


UNPACKED_KEEP_DAYS = 14


def _prune(root: Path) -> None:
    """Delete unpacked FMUs no process has loaded for UNPACKED_KEEP_DAYS (rebuilt FMUs and the tests'
    exported ones would otherwise pile up)."""
    import time
    old = time.time() - UNPACKED_KEEP_DAYS * 86400
    for entry in root.iterdir():
        try:
            if entry.stat().st_mtime < old:
                shutil.rmtree(entry, ignore_errors=True)
        except OSError:
            pass                               # removed meanwhile by another process


def load_fmu(path: str | Path) -> LoadedFMU:
    """The FMU at ``path``, read once per process and content (thread-safe) and unpacked once per machine
    and content; instances made from it are independent. Use :class:`LoadedFMU` directly for an FMU of your own lifetime."""
    path = Path(path)
    if not path.exists():
        raise FMUError(f"FMU {path} does not exist")
    key = file_digest(path)
    with _CACHE_LOCK:
        fmu = _CACHE.get(key)
        if fmu is None:
            fmu = _CACHE[key] = LoadedFMU(path, shared=True, digest=key)
            log.debug("extracted %s (sha256 %s) to %s", path, key[:12], fmu._unzip)
        return fmu


def clear_fmu_cache() -> None:
    """Forget every FMU :func:`load_fmu` loaded (their unpacked copies stay in the cache for the next
    process). Live instances keep working: their shared libraries stay mapped."""
    with _CACHE_LOCK:
        for fmu in _CACHE.values():
            fmu._remove()
        _CACHE.clear()


atexit.register(clear_fmu_cache)


class FMUInstance:
    """One initialised instance in step mode, with raw function pointers for the native chain.

    A context manager: leaving the block terminates and frees the instance (``close`` is idempotent)."""

    def __init__(self, fmu: LoadedFMU, name: str, parameters: dict, start_values: dict, start_time: float):
        self.fmu, self.name = fmu, name
        self.messages: list[str] = []
        self.slave = None
        self.status = 0            # the worst status an FMI call of this instance returned (see close)
        kw = dict(guid=fmu.md.guid, unzipDirectory=fmu._unzip, modelIdentifier=fmu.model_identifier,
                  instanceName=name)
        try:
            if fmu.is_fmi3:
                from fmpy.fmi3 import FMU3Slave
                slave = FMU3Slave(**kw)
                slave.instantiate(loggingOn=True, logMessage=self._log3)
            else:
                from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
                from fmpy.fmi2 import defaultCallbacks
                slave = FMU2Slave(**kw)
                callbacks = fmi2CallbackFunctions()
                callbacks.logger = fmi2CallbackLoggerTYPE(self._log2)
                callbacks.allocateMemory = defaultCallbacks.allocateMemory
                callbacks.freeMemory = defaultCallbacks.freeMemory
                self._callbacks = callbacks
                slave.instantiate(callbacks=callbacks, loggingOn=True)
                slave.setupExperiment(startTime=start_time)
        except Exception as exc:
            raise FMUError(f"FMU {fmu.model_identifier} instance {name!r}: instantiation failed: {exc}"
                           f"{self.quote_messages()}") from None
        self.slave = slave
        try:
            values = {**start_values, **parameters}
            for key, value in values.items():
                self.set(key, value)
            self.slave.enterInitializationMode(startTime=start_time) if fmu.is_fmi3 else \
                self.slave.enterInitializationMode()
            self.slave.exitInitializationMode()
        except Exception as exc:
            self.record_status(getattr(exc, "status", 0), "initialisation")
            error = exc if isinstance(exc, FMUError) else FMUError(
                f"FMU {fmu.model_identifier} instance {name!r}: initialisation failed: {exc}{self.quote_messages()}")
            self.close()
            raise error from None
        dll = self.slave.dll
        prefix = "fmi3" if fmu.is_fmi3 else "fmi2"
        kind = "Float64" if fmu.is_fmi3 else "Real"
        self.ptr_set = ctypes.cast(getattr(dll, f"{prefix}Set{kind}"), ctypes.c_void_p).value
        self.ptr_get = ctypes.cast(getattr(dll, f"{prefix}Get{kind}"), ctypes.c_void_p).value
        self.ptr_do_step = ctypes.cast(getattr(dll, f"{prefix}DoStep"), ctypes.c_void_p).value
        self.ptr_instance = ctypes.cast(self.slave.component, ctypes.c_void_p).value

    def _record(self, status, category, message) -> None:
        text = message.decode(errors="replace") if isinstance(message, bytes) else str(message)
        cat = category.decode(errors="replace") if isinstance(category, bytes) else str(category)
        self.messages.append(f"[{STATUS.get(int(status), status)}] {text}")
        log.debug("FMU %s instance %r [%s %s]: %s", self.fmu.model_identifier, self.name,
                  STATUS.get(int(status), status), cat, text)

    def _log3(self, env, status, category, message):
        self._record(status, category, message)

    def _log2(self, env, instance_name, status, category, message):
        self._record(status, category, message)

    def record_status(self, status: int, function: str) -> None:
        """Note the status an FMI call returned (by fmpy or the native chain): Error and Fatal restrict
        what :meth:`close` may still call; Fatal does so for every instance of the FMU."""
        status = int(status or 0)
        self.status = max(self.status, status)
        if status == FATAL and not self.fmu.fatal:
            self.fmu.fatal = f"{function} of instance {self.name!r}"

    def quote_messages(self, last: int = 5) -> str:
        """The FMU's last messages, for an error text ("" when it logged nothing)."""
        if not self.messages:
            return "; the FMU logged no message"
        return "; the FMU logged: " + " | ".join(self.messages[-last:])

    def variable(self, name: str) -> VariableInfo:
        try:
            return self.fmu.variables[name]
        except KeyError:
            raise FMUError(f"FMU {self.fmu.model_identifier} has no variable {name!r}; it has "
                           f"{', '.join(sorted(self.fmu.variables))}") from None

    # slow path: set-up and tests
    def set(self, name: str, value) -> None:
        info = self.variable(name)
        values = np.broadcast_to(np.asarray(value, dtype=float), (info.size,)).tolist()
        try:
            if self.fmu.is_fmi3:
                self.slave.setFloat64([info.vr], values)
            else:
                self.slave.setReal([info.vr], values)
        except Exception as exc:
            self.record_status(getattr(exc, "status", 0), f"setting {name}")
            raise FMUError(f"FMU {self.fmu.model_identifier} instance {self.name!r}: setting {name} = {value!r} "
                           f"failed: {exc}{self.quote_messages()}") from None

    def get(self, name: str) -> np.ndarray:
        info = self.variable(name)
        try:
            if self.fmu.is_fmi3:
                return np.array(self.slave.getFloat64([info.vr], nValues=info.size))
            return np.array(self.slave.getReal([info.vr]))
        except Exception as exc:
            self.record_status(getattr(exc, "status", 0), f"getting {name}")
            raise FMUError(f"FMU {self.fmu.model_identifier} instance {self.name!r}: getting {name} failed: "
                           f"{exc}{self.quote_messages()}") from None

    def do_step(self, t: float, h: float) -> None:
        try:
            self.slave.doStep(t, h)
        except Exception as exc:
            self.record_status(getattr(exc, "status", 0), f"doStep at t = {t:.6f} s")
            raise FMUError(f"FMU {self.fmu.model_identifier} instance {self.name!r} failed at t = {t:.6f} s: "
                           f"{exc}{self.quote_messages()}") from None

    def get_state(self):
        return self.slave.getFMUState()

    def set_state(self, state) -> None:
        """Restore a state (FMI allows it after an Error too: the instance is then usable again)."""
        if self.fmu.fatal:
            raise FMUError(f"FMU {self.fmu.model_identifier}: {self.fmu.fatal} returned Fatal; no state can be restored")
        self.slave.setFMUState(state)
        self.status = 0

    def free_state(self, state) -> None:
        self.slave.freeFMUState(state)

    def close(self) -> None:
        """Terminate and free the instance (idempotent), as far as FMI allows: after an Error of this
        instance only free it, after a Fatal of any instance of its FMU call nothing (it stays allocated)."""
        slave, self.slave = getattr(self, "slave", None), None
        if slave is None:
            return
        if self.fmu.fatal:
            log.debug("FMU %s instance %r left allocated: %s returned Fatal", self.fmu.model_identifier,
                      self.name, self.fmu.fatal)
            return
        if self.status < ERROR:
            try:
                slave.terminate()
            except Exception as exc:
                self.record_status(getattr(exc, "status", ERROR), "terminate")
                if self.fmu.fatal:
                    return
        slave.freeInstance()

    def __enter__(self) -> "FMUInstance":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

"""Loading FMUs once and instantiating them many times (FMI 3.0 and FMI 2.0 Co-Simulation).

fmpy reads, validates and extracts the FMU and instantiates it; after initialisation the fast path uses
the FMU's raw function pointers (``set``, ``get``, ``do_step``) from the native chain (``chain.c``).
fmpy's high-level methods are for set-up, tests and state save/restore, never for the 1 kHz loop.
"""
from __future__ import annotations

import ctypes
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description


class FMUError(RuntimeError):
    """An FMU failed (instantiation, initialisation or a step); the message names FMU, instance and time."""


@dataclass(frozen=True)
class VariableInfo:
    name: str
    vr: int
    causality: str
    variability: str
    unit: str | None
    size: int              # number of elements (1 for scalars)


class LoadedFMU:
    """An FMU file read, validated and extracted once; ``instantiate`` makes independent instances."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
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
        self._unzip = tempfile.mkdtemp(prefix=f"hyq_fmu_{self.model_identifier}_")
        extract(str(self.path), self._unzip)
        self.variables: dict[str, VariableInfo] = {}
        for v in self.md.modelVariables:
            size = 1
            if getattr(v, "dimensions", None):
                size = int(np.prod([int(d.start) if d.start is not None else 1 for d in v.dimensions]))
            unit = v.declaredType.unit if (v.unit is None and v.declaredType is not None) else v.unit
            self.variables[v.name] = VariableInfo(v.name, v.valueReference, v.causality, v.variability, unit, size)

    @property
    def is_fmi3(self) -> bool:
        return self.fmi_version.startswith("3.")

    def instantiate(self, instance_name: str, parameters: dict[str, float] | None = None,
                    start_values: dict[str, object] | None = None, start_time: float = 0.0) -> "FMUInstance":
        return FMUInstance(self, instance_name, parameters or {}, start_values or {}, start_time)

    def __del__(self):
        shutil.rmtree(getattr(self, "_unzip", ""), ignore_errors=True)


class FMUInstance:
    """One initialised instance in step mode, with raw function pointers for the native chain."""

    def __init__(self, fmu: LoadedFMU, name: str, parameters: dict, start_values: dict, start_time: float):
        self.fmu, self.name = fmu, name
        self.messages: list[str] = []
        kw = dict(guid=fmu.md.guid, unzipDirectory=fmu._unzip, modelIdentifier=fmu.model_identifier,
                  instanceName=name)
        if fmu.is_fmi3:
            from fmpy.fmi3 import FMU3Slave
            self.slave = FMU3Slave(**kw)
            self.slave.instantiate(logMessage=self._log3)
        else:
            from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
            from fmpy.fmi2 import defaultCallbacks
            self.slave = FMU2Slave(**kw)
            callbacks = fmi2CallbackFunctions()
            callbacks.logger = fmi2CallbackLoggerTYPE(self._log2)
            callbacks.allocateMemory = defaultCallbacks.allocateMemory
            callbacks.freeMemory = defaultCallbacks.freeMemory
            self._callbacks = callbacks
            self.slave.instantiate(callbacks=callbacks)
            self.slave.setupExperiment(startTime=start_time)
        try:
            values = {**start_values, **parameters}
            for key, value in values.items():
                self.set(key, value)
            self.slave.enterInitializationMode(startTime=start_time) if fmu.is_fmi3 else \
                self.slave.enterInitializationMode()
            self.slave.exitInitializationMode()
        except Exception as exc:
            raise FMUError(f"FMU {fmu.model_identifier} instance {name!r}: initialisation failed: {exc}; "
                           f"messages: {self.messages}") from None
        dll = self.slave.dll
        prefix = "fmi3" if fmu.is_fmi3 else "fmi2"
        kind = "Float64" if fmu.is_fmi3 else "Real"
        self.ptr_set = ctypes.cast(getattr(dll, f"{prefix}Set{kind}"), ctypes.c_void_p).value
        self.ptr_get = ctypes.cast(getattr(dll, f"{prefix}Get{kind}"), ctypes.c_void_p).value
        self.ptr_do_step = ctypes.cast(getattr(dll, f"{prefix}DoStep"), ctypes.c_void_p).value
        self.ptr_instance = ctypes.cast(self.slave.component, ctypes.c_void_p).value

    def _log3(self, env, status, category, message):
        self.messages.append(message.decode(errors="replace") if isinstance(message, bytes) else str(message))

    def _log2(self, env, instance_name, status, category, message):
        self.messages.append(message.decode(errors="replace") if isinstance(message, bytes) else str(message))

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
        if self.fmu.is_fmi3:
            self.slave.setFloat64([info.vr], values)
        else:
            self.slave.setReal([info.vr], values)

    def get(self, name: str) -> np.ndarray:
        info = self.variable(name)
        if self.fmu.is_fmi3:
            return np.array(self.slave.getFloat64([info.vr], nValues=info.size))
        return np.array(self.slave.getReal([info.vr]))

    def do_step(self, t: float, h: float) -> None:
        try:
            self.slave.doStep(t, h)
        except Exception as exc:
            raise FMUError(f"FMU {self.fmu.model_identifier} instance {self.name!r} failed at t = {t:.6f} s: "
                           f"{exc}; messages: {self.messages}") from None

    def get_state(self):
        return self.slave.getFMUState()

    def set_state(self, state) -> None:
        self.slave.setFMUState(state)

    def free_state(self, state) -> None:
        self.slave.freeFMUState(state)

    def close(self) -> None:
        if getattr(self, "slave", None) is not None:
            try:
                self.slave.terminate()
            except Exception:
                pass
            self.slave.freeInstance()
            self.slave = None

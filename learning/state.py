"""Optimiser state as plain data, for a versioned JSON checkpoint.

Every optimiser in ``learning`` has ``state_dict() -> dict`` and ``from_state(d)``. The dict holds only
JSON types (dict, list, str, int, float, bool, None), so ``json.dumps`` / ``json.loads`` round-trip it
exactly (Python writes floats with ``repr``, which reads back bit for bit). Integers wider than 53 bits
(the PCG64 state) are written as decimal strings so that no JSON reader rounds them.

Each dict starts with ``"format"`` (which class wrote it) and ``"version"``. Anything wrong when reading it
back (a foreign or corrupt dict, a newer version, a missing field, a wrong type or shape) raises
:class:`StateError` naming the field and what was expected.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np


class StateError(ValueError):
    """An optimiser state that cannot be restored: foreign, corrupt or of another version."""


def check_header(d: Any, fmt: str, version: int) -> None:
    """``d`` is a dict written by ``fmt`` at ``version``, else :class:`StateError`."""
    if not isinstance(d, dict):
        raise StateError(f"optimiser state must be a dict (a parsed JSON object), got {type(d).__name__}")
    found = d.get("format")
    if found != fmt:
        raise StateError(f"optimiser state has format {found!r}, expected {fmt!r} "
                         f"(a state written by another optimiser, or not an optimiser state)")
    v = d.get("version")
    if v != version:
        raise StateError(f"{fmt} state has version {v!r}; this code reads version {version} only")


def field(d: dict, key: str, kind: type | tuple[type, ...], where: str) -> Any:
    """``d[key]``, checked to be of ``kind`` (bool is not accepted as an int)."""
    if not isinstance(d, dict):
        raise StateError(f"{where}: expected an object, got {type(d).__name__}")
    if key not in d:
        raise StateError(f"{where}: missing field {key!r}")
    value = d[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if isinstance(value, bool) and bool not in kinds:
        raise StateError(f"{where}.{key}: expected {_names(kinds)}, got a bool")
    if float in kinds and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)                  # JSON may write 1.0 as 1
    if not isinstance(value, kinds):
        raise StateError(f"{where}.{key}: expected {_names(kinds)}, got {type(value).__name__}")
    return value


def _names(kinds) -> str:
    return " or ".join(k.__name__ for k in kinds)


def finite_float(d: dict, key: str, where: str) -> float:
    value = field(d, key, float, where)
    if not math.isfinite(value):
        raise StateError(f"{where}.{key}: expected a finite number, got {value}")
    return value


def array(d: dict, key: str, where: str, shape: tuple[int, ...]) -> np.ndarray:
    """``d[key]`` as a float array of exactly ``shape`` with finite entries."""
    raw = field(d, key, list, where)
    try:
        a = np.array(raw, dtype=float)
    except (TypeError, ValueError):
        raise StateError(f"{where}.{key}: expected numbers of shape {shape}") from None
    if a.shape != shape:
        raise StateError(f"{where}.{key}: expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise StateError(f"{where}.{key}: entries must be finite")
    return a


def pcg64_to_plain(rng: np.random.Generator) -> dict:
    """The state of a PCG64 generator, its 128-bit integers as decimal strings."""
    s = rng.bit_generator.state
    if s["bit_generator"] != "PCG64":
        raise TypeError(f"only PCG64 generators are serialised, got {s['bit_generator']}")
    return {"bit_generator": "PCG64", "state": str(s["state"]["state"]), "inc": str(s["state"]["inc"]),
            "has_uint32": int(s["has_uint32"]), "uinteger": int(s["uinteger"])}


def pcg64_from_plain(d: Any, where: str) -> np.random.Generator:
    if not isinstance(d, dict) or d.get("bit_generator") != "PCG64":
        raise StateError(f"{where}: expected a PCG64 generator state")
    try:
        state = {"bit_generator": "PCG64",
                 "state": {"state": int(field(d, "state", str, where)), "inc": int(field(d, "inc", str, where))},
                 "has_uint32": field(d, "has_uint32", int, where), "uinteger": field(d, "uinteger", int, where)}
        gen = np.random.Generator(np.random.PCG64())
        gen.bit_generator.state = state
    except StateError:
        raise
    except (TypeError, ValueError, OverflowError) as exc:
        raise StateError(f"{where}: not a valid PCG64 state ({exc})") from None
    return gen

"""What a result was made with: the numeric stack, the machine and the source commit.

A chaotic learning (cobblestones) turns a 1-ulp difference into a different outcome, and the last bit of a
float depends on more than the code: numpy's SIMD kernels and the BLAS are chosen per CPU, the compiler
builds the native parts. ``environment()`` records all of it in a run's ``config.json`` and
``summary.json``; ``constraints.txt`` at the repository root pins the package versions
(``pip install -c constraints.txt .``).
"""
from __future__ import annotations

import copy
import functools
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path

PACKAGES = ("numpy", "scipy", "exudyn", "casadi", "fmpy", "cma", "dask", "distributed", "matplotlib")
CPU_FEATURES = ("avx512f", "avx2", "fma", "sse4_2", "asimd")   # the ones numpy and OpenBLAS dispatch on


def _version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def _cpu() -> dict:
    info = {"machine": platform.machine(), "model": None, "features": []}
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return info
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key in ("model name", "Model") and info["model"] is None:
            info["model"] = value.strip()
        elif key in ("flags", "Features") and not info["features"]:
            flags = set(value.split())
            info["features"] = [f for f in CPU_FEATURES if f in flags]
    return info


def _blas() -> str | None:
    try:
        import numpy as np
        blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
        return f"{blas.get('name')} {blas.get('version')} ({blas.get('openblas configuration', '').strip()})"
    except Exception:         # numpy's config layout is not an API; the record is best effort
        return None


def _compiler() -> str | None:
    try:
        from fmus.cbuild import find_compiler
        compiler = find_compiler()
        out = subprocess.run([compiler, "--version"], capture_output=True, text=True, timeout=30)
        return f"{compiler}: {out.stdout.splitlines()[0]}" if out.stdout else compiler
    except Exception:         # no compiler: the native parts could not have been built either
        return None


def _git_commit() -> str | None:
    """The source tree's commit (with ``-dirty`` for uncommitted changes); None outside a git checkout."""
    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=30)
        if head.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=30).stdout.strip()
    except OSError:
        return None
    return head.stdout.strip() + ("-dirty" if dirty else "")


def environment() -> dict:
    """Versions, machine and commit a result was made with (plain data for JSON). Taken once per process,
    when first asked (a run asks as it starts): the code a process runs is the code it imported, whatever
    the checkout holds by the time the run ends."""
    return copy.deepcopy(_environment())


@functools.lru_cache(maxsize=1)
def _environment() -> dict:
    return {"python": sys.version.split()[0], "implementation": platform.python_implementation(),
            "packages": {name: _version(name) for name in PACKAGES}, "blas": _blas(),
            "libc": " ".join(platform.libc_ver()).strip() or None, "cpu": _cpu(), "compiler": _compiler(),
            "platform": platform.platform(), "git_commit": _git_commit()}

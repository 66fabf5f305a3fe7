"""Compile C sources into a shared library once, cached by a hash of sources, flags and compiler.

Used for the FMU binaries and for the small native helpers of the co-simulation. The cache lives in
``$HYQ_COSIM_CACHE`` (default ``~/.cache/hyq-cosim``); a library is rebuilt only when a source file, an
include file, a flag or the compiler's version changes. Builds are written to a temporary name and
renamed into place, so parallel workers that build at the same time never see a half-written file.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from functools import lru_cache
from pathlib import Path

DEFAULT_FLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-fvisibility=hidden")
EXTRA_FLAGS_ENV = "HYQ_COSIM_EXTRA_CFLAGS"    # e.g. "--coverage -O0" for a gcov build (use its own cache)


class BuildError(RuntimeError):
    """The C compiler is missing or rejected the sources."""


def cache_dir() -> Path:
    root = os.environ.get("HYQ_COSIM_CACHE")
    path = Path(root) if root else Path.home() / ".cache" / "hyq-cosim"
    path.mkdir(parents=True, exist_ok=True)
    return path


def env_flags() -> tuple[str, ...]:
    """Flags from $HYQ_COSIM_EXTRA_CFLAGS, appended to every build and part of every cache key (unset: none,
    so default builds are unchanged). For measurements such as coverage; set HYQ_COSIM_CACHE apart too."""
    return tuple(os.environ.get(EXTRA_FLAGS_ENV, "").split())


def find_compiler() -> str:
    """The C compiler: $CC, else cc, else gcc; a clear error names what to install."""
    candidates = [os.environ["CC"]] if os.environ.get("CC") else ["cc", "gcc", "clang"]
    for cand in candidates:
        path = shutil.which(cand)
        if path:
            return path
    raise BuildError(
        f"no C compiler found (looked for {', '.join(candidates)}). hyq-cosim compiles its FMUs and "
        "native helpers on first use: install one, e.g. 'apt-get install gcc' on Debian/Ubuntu, "
        "or set CC to your compiler's path.")


@lru_cache(maxsize=None)
def _compiler_version(compiler: str) -> str:
    try:
        out = subprocess.run([compiler, "--version"], capture_output=True, text=True, timeout=30)
    except OSError as exc:
        raise BuildError(f"C compiler {compiler!r} cannot be run: {exc}") from None
    return out.stdout.strip()


def build_key(sources: list[Path], include_dirs: list[Path], flags: tuple[str, ...], compiler: str) -> str:
    h = hashlib.sha256()
    h.update(_compiler_version(compiler).encode())
    h.update("\0".join(flags).encode())
    for src in sources:
        h.update(src.name.encode())
        h.update(src.read_bytes())
    for inc in include_dirs:
        for header in sorted(Path(inc).glob("*.h")):
            h.update(header.name.encode())
            h.update(header.read_bytes())
    return h.hexdigest()[:16]


def build_shared_library(name: str, sources: list[Path | str], include_dirs: list[Path | str] = (),
                         extra_flags: tuple[str, ...] = (), libs: tuple[str, ...] = ("-lm",),
                         force: bool = False, out_dir: Path | None = None) -> Path:
    """Return the path of ``<name>.so`` built from ``sources``, compiling only if not cached."""
    sources = [Path(s).resolve() for s in sources]
    include_dirs = [Path(i).resolve() for i in include_dirs]
    for src in sources:
        if not src.is_file():
            raise BuildError(f"C source {src} does not exist")
    compiler = find_compiler()
    flags = DEFAULT_FLAGS + tuple(extra_flags) + env_flags()
    key = build_key(sources, include_dirs, flags + tuple(libs), compiler)
    target_dir = out_dir if out_dir is not None else cache_dir() / f"{name}-{key}"
    target_dir.mkdir(parents=True, exist_ok=True)
    target = target_dir / f"{name}.so"
    if target.exists() and not force:
        return target
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=target_dir)
    os.close(fd)
    cmd = [compiler, *flags, *[f"-I{i}" for i in include_dirs], *map(str, sources), "-o", tmp, *libs]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        os.unlink(tmp)
        raise BuildError(f"compiling {name} failed:\n$ {' '.join(cmd)}\n{proc.stderr.strip()}")
    os.replace(tmp, target)
    return target

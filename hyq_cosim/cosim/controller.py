"""HyQ's whole-body controller: the RCF built from the URDF, compiled, and packaged as an FMU.

This is where the standalone pieces meet: ``controllers`` builds the CasADi function from the robot
description and writes its C code; ``fmus`` compiles it (cached by a hash of the generated source) into
a shared library for the fast path and into the ``controller_rcf`` FMU.
"""
from __future__ import annotations

import functools
import tempfile
from pathlib import Path

from controllers.codegen import EXPORT_FLAG, CompiledRCF, generate_c
from controllers.rcf import RCF, RCFSettings
from fmus.cbuild import build_shared_library
from fmus.registry import build_fmu

from hyq_cosim.robot.description import load_hyq


def _compile(name, sources, include_dirs, extra_flags):
    return build_shared_library(name, sources, include_dirs, extra_flags=tuple(extra_flags))


@functools.lru_cache(maxsize=4)
def hyq_rcf(settings: RCFSettings = RCFSettings()) -> RCF:
    return RCF(load_hyq(), settings)


@functools.lru_cache(maxsize=4)
def _controller_library(settings: RCFSettings) -> Path:
    """Generate and compile once per process (the build cache makes later processes cheap too)."""
    with tempfile.TemporaryDirectory() as tmp:
        src = generate_c(hyq_rcf(settings).function, Path(tmp), "rcf_gen")
        return _compile("rcf_gen", [src], [Path(tmp)], (EXPORT_FLAG,))


def compiled_controller(settings: RCFSettings = RCFSettings()) -> CompiledRCF:
    """A compiled RCF for HyQ with its own input/output buffers (the library is built once per process)."""
    return CompiledRCF(_controller_library(settings), hyq_rcf(settings).function)


def build_controller_fmu(settings: RCFSettings = RCFSettings()) -> Path:
    """The RCF as an FMI 3.0 Co-Simulation FMU (role: whole-body controller)."""
    rcf = hyq_rcf(settings)
    f = rcf.function
    with tempfile.TemporaryDirectory() as tmp:
        src = generate_c(f, Path(tmp), "rcf_gen")
        sizes = Path(tmp) / "rcf_sizes.h"
        sizes.write_text(f"#define RCF_SZ_ARG {f.sz_arg()}\n#define RCF_SZ_RES {f.sz_res()}\n"
                         f"#define RCF_SZ_IW {f.sz_iw()}\n#define RCF_SZ_W {f.sz_w()}\n")
        return build_fmu("controller_rcf", 12, extra_sources=(src, Path(tmp) / "rcf_gen.h", sizes),
                         extra_flags=(EXPORT_FLAG,))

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
from controllers.layout import c_header
from controllers.rcf import RCF, RCFSettings, default_params
from fmus.cbuild import BuildError, build_shared_library
from fmus.registry import build_fmu, load_spec

from hyq_cosim.robot.description import load_hyq
from hyq_cosim.robot.spec import GRAVITY

# HyQ's controller settings: the library's defaults (HyQ's RCF options) with the robot spec's gravity
HYQ_RCF = RCFSettings(gravity=GRAVITY)


def _compile(name, sources, include_dirs, extra_flags):
    return build_shared_library(name, sources, include_dirs, extra_flags=tuple(extra_flags))


@functools.lru_cache(maxsize=4)
def hyq_rcf(settings: RCFSettings = HYQ_RCF) -> RCF:
    return RCF(load_hyq(), settings)


@functools.lru_cache(maxsize=4)
def _controller_library(settings: RCFSettings) -> Path:
    """Generate and compile once per process (the build cache makes later processes cheap too)."""
    with tempfile.TemporaryDirectory() as tmp:
        src = generate_c(hyq_rcf(settings).function, Path(tmp), "rcf_gen")
        return _compile("rcf_gen", [src], [Path(tmp)], (EXPORT_FLAG,))


def compiled_controller(settings: RCFSettings = HYQ_RCF) -> CompiledRCF:
    """A compiled RCF for HyQ with its own input/output buffers (the library is built once per process)."""
    return CompiledRCF(_controller_library(settings), hyq_rcf(settings).function)


def _fmu_sizes_header(rcf: RCF) -> str:
    """Work sizes, output sizes and the initial memory of the RCF for the FMU's C code."""
    f = rcf.function
    n_out = f.n_out()
    init = ", ".join(repr(float(x)) for x in rcf.initial_memory())
    return (c_header() + f"#define RCF_SZ_ARG {f.sz_arg()}\n#define RCF_SZ_RES {f.sz_res()}\n"
            f"#define RCF_SZ_IW {f.sz_iw()}\n#define RCF_SZ_W {f.sz_w()}\n"
            f"#define RCF_N_OUT {n_out - 1}   /* the outputs checked for finiteness: all but memory_next */\n"
            f"#define RCF_OUT_SIZES {{{', '.join(str(f.nnz_out(i)) for i in range(n_out - 1))}}}\n"
            f"#define RCF_MEMORY_INIT {{{init}}}\n")


def check_fmu_variables(rcf: RCF) -> None:
    """The FMU's variable sizes (variables.toml) must be the function's; a mismatch names the variable."""
    spec = load_spec("controller_rcf")
    f = rcf.function
    expected = {name: f.nnz_in(i) for i, name in enumerate(f.name_in()) if name not in ("t",)}
    expected.update({name: f.nnz_out(i) for i, name in enumerate(f.name_out()) if name != "memory_next"})
    for name, size in expected.items():
        try:
            v = spec.variable(name)
        except KeyError:
            raise BuildError(f"fmus/controller_rcf/variables.toml has no variable {name!r} "
                             f"(the RCF has an argument of that name, size {size})") from None
        if v.count(12) != size:
            raise BuildError(f"fmus/controller_rcf/variables.toml: {name} has size {v.count(12)}, the RCF's "
                             f"{name} has {size} (controllers.layout); make them equal")
    if f.name_out()[-1] != "memory_next" or f.name_in()[-1] != "memory":
        raise BuildError("the RCF must take memory last and return memory_next last (model.c relies on it)")


def build_controller_fmu(settings: RCFSettings = HYQ_RCF) -> Path:
    """The RCF as an FMI 3.0 Co-Simulation FMU (role: whole-body controller)."""
    rcf = hyq_rcf(settings)
    check_fmu_variables(rcf)
    with tempfile.TemporaryDirectory() as tmp:
        src = generate_c(rcf.function, Path(tmp), "rcf_gen")
        sizes = Path(tmp) / "rcf_sizes.h"
        sizes.write_text(_fmu_sizes_header(rcf))
        # the learning variables start at the controller's defaults: an FMU whose start values give a
        # non-finite controller (step frequency 0) could not leave Initialization Mode
        return build_fmu("controller_rcf", 12, extra_sources=(src, Path(tmp) / "rcf_gen.h", sizes),
                         extra_flags=(EXPORT_FLAG,), starts={"params": default_params().tolist()})

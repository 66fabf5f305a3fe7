"""C code of the RCF, compiled, and called through a preallocated fast path.

``generate_c`` writes the CasADi function as C (``casadi.CodeGenerator``). Compiling is the caller's:
``CompiledRCF.build(rcf, compile=...)`` takes any ``compile(name, sources, include_dirs, extra_flags)``
returning a shared library path (hyq-cosim passes ``fmus.cbuild.build_shared_library``, which caches by a
hash of the sources), so ``controllers`` needs no build machinery of its own. The compiled function is
the loop's controller; CasADi in Python is the reference.
"""
from __future__ import annotations

import ctypes
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

EXPORT_FLAG = '-DCASADI_SYMBOL_EXPORT=__attribute__((visibility("default")))'


def generate_c(function: ca.Function, directory: Path, name: str = "rcf_gen") -> Path:
    """Write ``<name>.c`` and ``<name>.h`` for ``function`` into ``directory``; returns the C file."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    cg = ca.CodeGenerator(f"{name}.c", {"with_header": True})
    cg.add(function)
    cg.generate(str(directory) + "/")
    return directory / f"{name}.c"


class CompiledRCF:
    """Calls the compiled controller with preallocated inputs and outputs (no allocation per call)."""

    def __init__(self, library: Path, function: ca.Function):
        self.lib = ctypes.CDLL(str(library))
        name = function.name()
        self._f = getattr(self.lib, name)
        P = ctypes.POINTER(ctypes.c_double)
        self._f.argtypes = [ctypes.POINTER(P), ctypes.POINTER(P), ctypes.c_void_p, P, ctypes.c_int]
        self._f.restype = ctypes.c_int
        work = getattr(self.lib, f"{name}_work")
        sz = [ctypes.c_longlong() for _ in range(4)]
        work.argtypes = [ctypes.POINTER(ctypes.c_longlong)] * 4
        work(*[ctypes.byref(s) for s in sz])
        n_arg, n_res, n_iw, n_w = (s.value for s in sz)
        self.inputs = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        sizes = [function.nnz_out(i) for i in range(function.n_out())]
        self.output_buffer = np.zeros(sum(sizes))          # one buffer: one finiteness check per call
        offsets = np.cumsum([0] + sizes)
        self.outputs = [self.output_buffer[offsets[i]:offsets[i + 1]] for i in range(len(sizes))]
        self.names_out = function.name_out()
        self._iw = np.zeros(max(n_iw, 1), dtype=np.int64)
        self._w = np.zeros(max(n_w, 1))
        self._arg = (P * max(n_arg, len(self.inputs)))(*[a.ctypes.data_as(P) for a in self.inputs])
        self._res = (P * max(n_res, len(self.outputs)))(*[a.ctypes.data_as(P) for a in self.outputs])
        self._iw_p = self._iw.ctypes.data_as(ctypes.c_void_p)
        self._w_p = self._w.ctypes.data_as(P)
        # every input and output as an attribute named like the function's (ctrl.state, ctrl.memory_next)
        self.names_in = function.name_in()
        for name, array in zip(self.names_in, self.inputs):
            setattr(self, name, array)
        for name, array in zip(self.names_out, self.outputs):
            setattr(self, name, array)
        self._initial_memory = None

    def reset(self, initial_memory) -> None:
        """Start a run: the reactive memory back to ``initial_memory`` (kept for later resets)."""
        self._initial_memory = np.array(initial_memory, float)
        self.memory[:] = self._initial_memory

    def advance(self) -> None:
        """Feed the memory the last evaluation produced back to the next one."""
        self.memory[:] = self.memory_next

    @classmethod
    def build(cls, rcf, compile, name: str = "rcf_gen") -> "CompiledRCF":
        with tempfile.TemporaryDirectory() as tmp:
            src = generate_c(rcf.function, Path(tmp), name)
            library = compile(name, [src], [Path(tmp)], (EXPORT_FLAG,))
        compiled = cls(library, rcf.function)
        compiled.reset(rcf.initial_memory())
        return compiled

    def evaluate(self, check: bool = True) -> None:
        """Compute the outputs from the current contents of the input arrays; with ``check``, refuse
        non-finite outputs (never NaN setpoints to the actuators)."""
        if self._f(self._arg, self._res, self._iw_p, self._w_p, 0) != 0:
            raise RuntimeError("compiled RCF returned an error")
        if check and not np.isfinite(self.output_buffer).all():
            raise FloatingPointError(self.nonfinite_message())

    def nonfinite_message(self) -> str:
        """What :meth:`evaluate` says of non-finite outputs (the co-simulation's C loop says the same)."""
        bad = [n for n, o in zip(self.names_out, self.outputs) if not np.isfinite(o).all()]
        return (f"RCF produced non-finite {', '.join(bad)} at t = {self.t[0]:.4f} s "
                f"(state finite: {bool(np.isfinite(self.state).all())})")

    def __call__(self, state, t, params, v_des, memory) -> dict[str, np.ndarray]:
        """One evaluation from the given inputs (``memory`` explicit: the caller owns the feedback)."""
        self.state[:] = state
        self.t[0] = t
        self.params[:] = params
        self.v_des[0] = v_des
        self.memory[:] = memory
        self.evaluate()
        return {n: o.copy() for n, o in zip(self.names_out, self.outputs)}

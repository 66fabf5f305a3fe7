"""The FMU library: model folders, their variable specs, and building ``.fmu`` files on first use.

Each model lives in ``fmus/<name>/`` as ``model.c`` (its equations) and ``variables.toml`` (name,
causality, unit, start, range and description of every variable; the single source of both the
``modelDescription.xml`` and the C variable table ``vars.h``). The FMI 3.0 functions are shared
(``fmus/common/fmi3_cs.c``). Array variables have ``n`` elements, chosen at build time, so one instance
can serve all 12 joints. Builds are cached in ``$HYQ_COSIM_CACHE`` keyed by sources, flags and compiler.
"""
from __future__ import annotations

import hashlib
import math
import shutil
import tomllib
import uuid
import zipfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

from .cbuild import BuildError, build_shared_library, cache_dir

ROOT = Path(__file__).parent
COMMON = ROOT / "common"
PLATFORM = "x86_64-linux"
CAUSALITIES = ("parameter", "tunable", "input", "output", "local")
KIND = {"parameter": 0, "tunable": 1, "input": 2, "output": 3, "local": 4}

# SI base-unit exponents (kg, m, s, rad) of every unit the models use
UNITS = {
    "m": {"m": 1}, "m/s": {"m": 1, "s": -1}, "m/s2": {"m": 1, "s": -2}, "s": {"s": 1}, "Hz": {"s": -1},
    "N": {"kg": 1, "m": 1, "s": -2}, "N.m": {"kg": 1, "m": 2, "s": -2}, "Pa": {"kg": 1, "m": -1, "s": -2},
    "m2": {"m": 2}, "m3": {"m": 3}, "m3/s": {"m": 3, "s": -1}, "m3/rad": {"m": 3, "rad": -1},
    "m3/(s.Pa)": {"kg": -1, "m": 4, "s": 1},
    "N.s/m": {"kg": 1, "s": -1}, "N/m": {"kg": 1, "s": -2}, "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "N.m/rad": {"kg": 1, "m": 2, "s": -2, "rad": -1}, "rad": {"rad": 1}, "rad/s": {"rad": 1, "s": -1},
    "1/s": {"s": -1}, "W": {"kg": 1, "m": 2, "s": -3}, "1": {},
}


@dataclass(frozen=True)
class Variable:
    name: str
    causality: str
    vr: int
    array: bool
    start: float
    unit: str
    description: str
    min: float | None
    max: float | None
    size: int | None = None      # fixed array size (overrides the build's n)
    init_depends: tuple[str, ...] | None = None   # outputs: the knowns their initial value depends on


    def count(self, n: int) -> int:
        return self.size if self.size else (n if self.array else 1)


@dataclass(frozen=True)
class ModelSpec:
    name: str
    description: str
    folder: Path
    variables: tuple[Variable, ...]

    def variable(self, name: str) -> Variable:
        for v in self.variables:
            if v.name == name:
                return v
        raise KeyError(f"{self.name} has no variable {name!r}; it has {', '.join(v.name for v in self.variables)}")


@lru_cache(maxsize=256)
def _parse_toml(path: str, mtime_ns: int, size: int) -> dict:
    return tomllib.loads(Path(path).read_text())


def _read_toml(path: Path) -> dict:
    """A parsed TOML file, re-read only when the file changes (an actuator set resolves its models for
    every rollout; parsing every variables.toml each time was most of its set-up)."""
    st = path.stat()
    return _parse_toml(str(path), st.st_mtime_ns, st.st_size)


def model_names(include_generated: bool = False) -> list[str]:
    """Models that build from their folder alone (and, with ``include_generated``, those like
    controller_rcf that need generated sources from their caller)."""
    names = []
    for p in sorted(ROOT.glob("*/variables.toml")):
        generated = "generated_sources" in _read_toml(p).get("model", {})
        if include_generated or not generated:
            names.append(p.parent.name)
    return names


def load_spec(name: str) -> ModelSpec:
    folder = ROOT / name
    path = folder / "variables.toml"
    if not path.exists():
        raise KeyError(f"no FMU model {name!r}; available: {', '.join(model_names(True))}")
    data = _read_toml(path)
    variables = []
    for i, v in enumerate(data["variable"]):
        where = f"{path}: variable {v.get('name')!r}"
        if v.get("causality") not in CAUSALITIES:
            raise ValueError(f"{where}: causality must be one of {CAUSALITIES}")
        unit = v.get("unit", "1")
        if unit not in UNITS:
            raise ValueError(f"{where}: unit {unit!r} is not in fmus.registry.UNITS")
        depends = v.get("init_depends")     # absent: depends on every known (FMI's default)
        if depends is not None and v["causality"] != "output":
            raise ValueError(f"{where}: only outputs list init_depends (the inputs and parameters their value "
                             "in Initialization Mode is computed from; [] for none)")
        variables.append(Variable(v["name"], v["causality"], i + 1, bool(v.get("array", False) or v.get("size")),
                                  float(v.get("start", 0.0)), unit, v.get("description", ""),
                                  v.get("min"), v.get("max"), v.get("size"),
                                  tuple(depends) if depends is not None else None))
    knowns = {v.name for v in variables if v.causality in ("parameter", "tunable", "input")} | {"time"}
    for v in variables:
        unknown = set(v.init_depends or ()) - knowns
        if unknown:
            raise ValueError(f"{path}: output {v.name!r}: init_depends names {sorted(unknown)}, which are not "
                             "inputs, parameters or time")
    return ModelSpec(data["model"]["name"], data["model"]["description"], folder, tuple(variables))


def _token(spec: ModelSpec, n: int) -> str:
    h = hashlib.sha256((spec.folder / "variables.toml").read_bytes() + str(n).encode()).hexdigest()
    return "{" + str(uuid.UUID(h[:32])) + "}"


def _fmt(x: float) -> str:
    return repr(float(x)) if math.isfinite(x) else ("INFINITY" if x > 0 else "-INFINITY")


def _starts(spec: ModelSpec, v: Variable, n: int, starts: dict | None) -> list[float]:
    """A variable's start values: the spec's scalar for every element, or the caller's list of them."""
    count = v.count(n)
    if starts and v.name in starts:
        values = [float(x) for x in starts[v.name]]
        if len(values) != count:
            raise ValueError(f"FMU {spec.name}: start of {v.name!r} needs {count} values, got {len(values)}")
        return values
    return [v.start] * count


def vars_header(spec: ModelSpec, n: int, starts: dict | None = None) -> str:
    lines = [f"/* generated from {spec.name}/variables.toml: do not edit */",
             "#ifndef HYQ_VARS_H", "#define HYQ_VARS_H", "#include <math.h>",
             f"#define N_ACT {n}", f'#define MODEL_TOKEN "{_token(spec, n)}"',
             "enum { VAR_PARAMETER, VAR_TUNABLE, VAR_INPUT, VAR_OUTPUT, VAR_LOCAL };",
             "typedef struct { unsigned vr, offset, count; int kind; const char *name; } VarInfo;",
             'static const char *const KIND_NAMES[] = {"a fixed parameter", "a tunable parameter", "an input", '
             '"an output", "a calculated local"};']
    offset, table, start, macros = 0, [], [], []
    for v in spec.variables:
        count = v.count(n)
        table.append(f'    {{{v.vr}, {offset}, {count}, {KIND[v.causality]}, "{v.name}"}},')
        start += [_fmt(x) for x in _starts(spec, v, n, starts)]
        macros.append(f"#define {v.name}_ (m->v + {offset})" if v.array else f"#define {v.name}_ (m->v[{offset}])")
        offset += count
    lines += [f"#define NV {offset}", f"#define NVARS {len(spec.variables)}",
              "static const VarInfo VARS[NVARS] = {", *table, "};",
              "static const double START[NV] = {" + ", ".join(start) + "};", *macros, "#endif", ""]
    return "\n".join(lines)


def model_description(spec: ModelSpec, n: int, step: float = 1e-3, starts: dict | None = None) -> str:
    used = sorted({v.unit for v in spec.variables if v.unit != "1"})
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f'<fmiModelDescription fmiVersion="3.0" modelName="{spec.name}" instantiationToken="{_token(spec, n)}"',
           f'  description="{escape(spec.description)}" generationTool="hyq-cosim fmus" variableNamingConvention="flat">',
           f'  <CoSimulation modelIdentifier="{spec.name}" canHandleVariableCommunicationStepSize="true"',
           '    canGetAndSetFMUState="true" canSerializeFMUState="true" hasEventMode="false" providesIntermediateUpdate="false"/>']
    if used:
        out.append("  <UnitDefinitions>")
        for u in used:
            exps = " ".join(f'{k}="{v:g}"' for k, v in UNITS[u].items() if v)
            out.append(f'    <Unit name="{escape(u)}"><BaseUnit {exps}/></Unit>')
        out.append("  </UnitDefinitions>")
    out += ["  <LogCategories>",
            '    <Category name="logStatusError" description="why a call returned fmi3Error"/>',
            "  </LogCategories>",
            f'  <DefaultExperiment startTime="0" stopTime="0.1" stepSize="{step:g}"/>',
            "  <ModelVariables>",
            '    <Float64 name="time" valueReference="0" causality="independent" variability="continuous" '
            'description="simulation time"/>']
    for v in spec.variables:
        attrs = [f'name="{v.name}"', f'valueReference="{v.vr}"']
        if v.causality == "parameter":
            attrs += ['causality="parameter"', 'variability="fixed"']
        elif v.causality == "tunable":
            attrs += ['causality="parameter"', 'variability="tunable"']
        elif v.causality == "local":
            # internal states, computed in Initialization Mode and never settable
            attrs += ['causality="local"', 'variability="continuous"', 'initial="calculated"']
        else:
            attrs += [f'causality="{v.causality}"', 'variability="continuous"']
        if v.description:
            attrs.append(f'description="{escape(v.description)}"')
        if v.unit != "1":
            attrs.append(f'unit="{escape(v.unit)}"')
        if v.min is not None:
            attrs.append(f'min="{v.min!r}"')
        if v.max is not None:
            attrs.append(f'max="{v.max!r}"')
        if v.causality == "output":
            attrs.append('initial="calculated"')
        elif v.causality != "local":
            attrs.append('start="' + " ".join(repr(x) for x in _starts(spec, v, n, starts)) + '"')
        body = f'<Dimension start="{v.count(n)}"/>' if v.array else ""
        out.append(f"    <Float64 {' '.join(attrs)}>{body}</Float64>" if body else f"    <Float64 {' '.join(attrs)}/>")
    out.append("  </ModelVariables>")
    out.append("  <ModelStructure>")
    outputs = [v for v in spec.variables if v.causality == "output"]
    vr_of = {v.name: v.vr for v in spec.variables} | {"time": 0}
    # At a communication point no output depends on an input: outputs change only in fmi3DoStep (the
    # inputs act over the step that follows), so an importer may close loops without iteration.
    out += [f'    <Output valueReference="{v.vr}" dependencies=""/>' for v in outputs]
    # In Initialization Mode each output is computed from the knowns it lists (variables.toml)
    # (no init_depends: the attribute is left out, which means "depends on every known")
    for v in outputs:
        deps = "" if v.init_depends is None else (
            ' dependencies="' + " ".join(str(vr) for vr in sorted(vr_of[d] for d in v.init_depends)) + '"')
        out.append(f'    <InitialUnknown valueReference="{v.vr}"{deps}/>')
    out += ["  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(out)


def build_description(name: str, c_files: list[str], flags: tuple[str, ...] = ()) -> str:
    """``sources/buildDescription.xml``: every C file the binary is compiled from and every flag it is
    compiled with (``-DNAME[=VALUE]`` as preprocessor definitions, other flags as compiler options), so
    an importer can rebuild the binary from the FMU alone. Headers are in ``sources/``; libm is linked."""
    defines, options = [], []
    for f in flags:
        if f.startswith("-D"):
            key, _, value = f[2:].partition("=")
            defines.append(f'      <PreprocessorDefinition name="{escape(key)}"'
                           + (f' value={quoteattr(value)}' if value else "") + "/>")
        else:
            options.append(f)
    opts = f" compilerOptions={quoteattr(' '.join(options))}" if options else ""
    return "\n".join([
        '<?xml version="1.0" encoding="UTF-8"?>', '<fmiBuildDescription fmiVersion="3.0">',
        f'  <BuildConfiguration modelIdentifier="{name}">', f'    <SourceFileSet language="C99"{opts}>',
        *[f'      <SourceFile name="{escape(c)}"/>' for c in c_files], *defines,
        '      <IncludeDirectory name="."/>', "    </SourceFileSet>",
        '    <Library name="m" external="true" description="the C math library (-lm)"/>',
        "  </BuildConfiguration>", "</fmiBuildDescription>", ""])


def _fmi_headers() -> Path:
    import fmpy
    return Path(fmpy.__file__).parent / "c-code"


def build_fmu(name: str, n: int = 12, force: bool = False, extra_sources: tuple[Path, ...] = (),
              extra_flags: tuple[str, ...] = (), starts: dict | None = None) -> Path:
    """Build (or take from the cache) ``<name>`` with arrays of ``n`` elements; returns the .fmu path.

    ``extra_sources`` (C files and headers, e.g. generated controller code) are compiled in and shipped
    in ``sources/``; they are part of the cache key. ``starts`` gives array variables start values element
    by element (e.g. the controller's default learning variables, which live in ``controllers``)."""
    if not (isinstance(n, int) and 1 <= n <= 64):
        raise ValueError(f"array size n = {n!r} must be an integer in 1..64")
    spec = load_spec(name)
    needed = _read_toml(spec.folder / "variables.toml")["model"].get("generated_sources", [])
    missing = set(needed) - {Path(e).name for e in extra_sources}
    if missing:
        raise BuildError(f"FMU {name} needs generated source(s) {sorted(missing)} from its caller "
                         "(for controller_rcf: hyq_cosim.controller.build_controller_fmu)")
    gen_src = vars_header(spec, n, starts)
    md = model_description(spec, n, starts=starts)
    sources = [spec.folder / "model.c", *sorted(p for p in COMMON.iterdir() if p.suffix in (".c", ".h")),
               *map(Path, extra_sources)]
    h = hashlib.sha256(gen_src.encode() + md.encode() + "\0".join(extra_flags).encode())
    for s in sources:
        h.update(s.read_bytes())
    key = h.hexdigest()[:16]
    work = cache_dir() / "fmus" / f"{name}-n{n}-{key}"
    fmu = work / f"{name}.fmu"
    if fmu.exists() and not force:
        return fmu
    gen = work / "sources"
    gen.mkdir(parents=True, exist_ok=True)
    for s in sources:
        shutil.copy(s, gen / s.name)
    (gen / "vars.h").write_text(gen_src)
    c_files = [gen / "model.c", gen / "fmi3_cs.c"] + [gen / Path(e).name for e in extra_sources
                                                        if Path(e).suffix == ".c"]
    (gen / "buildDescription.xml").write_text(build_description(name, [f.name for f in c_files], extra_flags))
    bin_dir = work / "binaries" / PLATFORM
    bin_dir.mkdir(parents=True, exist_ok=True)
    build_shared_library(name, c_files, include_dirs=[gen, _fmi_headers()], extra_flags=tuple(extra_flags),
                         force=True, out_dir=bin_dir)
    (work / "modelDescription.xml").write_text(md)
    tmp = fmu.with_suffix(".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        z.write(work / "modelDescription.xml", "modelDescription.xml")
        z.write(bin_dir / f"{name}.so", f"binaries/{PLATFORM}/{name}.so")
        for f in sorted(gen.iterdir()):
            z.write(f, f"sources/{f.name}")
    tmp.replace(fmu)
    return fmu


def validate(fmu: Path) -> list[str]:
    """fmpy's validation of the model description: a list of problems (empty when valid)."""
    from fmpy.validation import validate_fmu
    return list(validate_fmu(str(fmu)))


__all__ = ["BuildError", "ModelSpec", "Variable", "build_fmu", "load_spec", "model_names", "validate"]

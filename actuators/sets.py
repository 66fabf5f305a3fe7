"""Actuator sets: which FMU fills which role for which joints, stepped together in one native call.

A set is a TOML file (shipped: ``actuators/sets/*.toml``, from ``ideal`` to ``hydraulic``; variants with
other parameters through :func:`derive_set`) with one
``[[group]]`` per kind of joint. A group's roles decide its chain:

- ``joint_controller`` -> ``valve`` -> ``cylinder`` (with HyQ's linkage: q -> piston x, v; tau = F dc/dq)
- ``joint_controller`` -> ``valve`` -> ``vane`` (direct drive)
- ``joint_controller`` -> ``ideal_actuator``
- ``joint_controller`` -> ``learned_actuator`` (a model fitted to logs: ``hyq_cosim.calibrate --fit learned``)

Each role names ``fmu`` (a built-in model of ``fmus`` or a path to an ``.fmu``), optional ``parameters``
and, for a third-party FMU, a ``port_map`` file. Evaluation order within a communication step [t, t+h]:
linkage from the joint state at t; joint controller (pressures of the end of the previous step);
valve (command of this step); actuator (spool position at the end of the valve step); torque. Every
exchanged signal is held over the step (zero-order hold).
"""
from __future__ import annotations

import ctypes
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fmus.cbuild import build_shared_library

from .contract import PortMap, ROLES, port_scales, require_role
from .fmu import FMUInstance, load_fmu
from .linkage import hfe_linkage, kfe_linkage

SETS_DIR = Path(__file__).parent / "sets"
CHAIN_TYPES = {
    ("joint_controller", "valve", "cylinder"): "cylinder",
    ("joint_controller", "valve", "vane"): "vane",
    ("joint_controller", "ideal_actuator"): "ideal",
    ("joint_controller", "learned_actuator"): "learned",
}
# per-joint signals, rows of one block (ActuatorSet.signal_block); the first six in the co-simulation
# recorder's order, so that a step's record is one copy
SIGNALS = ("tau_ref", "p_A", "p_B", "xv", "Q_s", "Q_r", "u", "lever")
STROKE = 0.08   # Hoerbiger LB6-1610-0080 (docs/robot.md § Hydraulics)


@dataclass(frozen=True)
class JointInfo:
    """What an actuator set needs to know of a joint (the robot passes it as data)."""
    name: str
    kind: str        # haa | hfe | kfe
    front: bool
    lower: float
    upper: float
    effort: float | None = None    # torque limit [N m]; given, it sets the FMUs' tau_max (the robot's number)


class ActuatorError(RuntimeError):
    """An actuator FMU failed during a step; names the FMU, the instance and the time."""


def available_sets() -> list[str]:
    return sorted(p.stem for p in SETS_DIR.glob("*.toml"))


def _chain_lib() -> ctypes.CDLL:
    global _CHAIN
    try:
        return _CHAIN
    except NameError:
        pass
    lib = ctypes.CDLL(str(build_shared_library("actuator_chain", [Path(__file__).parent / "native" / "chain.c"])))
    vp, i, d, sz = ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_size_t
    lib.chain_create.restype = vp
    lib.chain_create.argtypes = [i]
    lib.chain_free.argtypes = [vp]
    lib.chain_set_fmu.argtypes = [vp, i, i, vp, vp, vp, vp]
    lib.chain_set_fmu.restype = i
    lib.chain_add_port.argtypes = [vp, i, i, ctypes.c_uint, vp, sz, d]
    lib.chain_add_port.restype = i
    lib.chain_limits.argtypes = [ctypes.POINTER(i), ctypes.POINTER(i)]
    lib.chain_set_linkage.argtypes = [vp, i, i] + [vp] * 10
    lib.chain_set_scale.argtypes = [vp, i, i, vp, vp, vp]
    lib.chain_set_index_copy.argtypes = [vp, i, i, i, vp, vp, vp]
    lib.chain_step.argtypes = [vp, d, d]
    lib.chain_step.restype = i
    lib.chain_failed_status.argtypes = [vp]
    _CHAIN = lib
    return lib


def _addr(a: np.ndarray, offset: int = 0) -> int:
    return a.ctypes.data + offset * a.itemsize


def _resolve_fmu(spec: str, n: int, base: Path) -> Path:
    from fmus.registry import build_fmu, model_names
    if spec in model_names():
        return build_fmu(spec, n)
    path = Path(spec)
    if not path.is_absolute():
        path = base / path
    if not path.exists():
        raise ValueError(f"fmu = {spec!r} is neither a built-in model ({', '.join(model_names())}) nor an existing file")
    return path


def load_set_spec(name_or_path: str | Path) -> tuple[dict, Path]:
    path = Path(name_or_path)
    if not path.suffix:
        path = SETS_DIR / f"{name_or_path}.toml"
    if not path.exists():
        raise ValueError(f"actuator set {name_or_path!r} not found; shipped sets: {', '.join(available_sets())}, "
                         "or give a path to a .toml file")
    try:
        return tomllib.loads(path.read_text()), path.parent
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"actuator set {path}: not valid TOML ({exc})") from None


def derive_set(base: str | Path, parameters: dict[str, dict], path: str | Path, description: str | None = None) -> Path:
    """Write a variant of the set ``base`` to ``path``: ``parameters`` maps a role to parameter values set in
    every group of the set that has that role (``{"cylinder": {"p_s": 12e6}}``), over the base's own values.

    A role no group has, or a non-finite value, is an error (a typo would otherwise leave the base as it
    is). File references of the base (third-party FMUs, port maps) are made absolute, so the variant loads
    from anywhere. Returns ``path``."""
    spec, base_dir = load_set_spec(base)
    groups = spec.get("group", [])
    present = {role for g in groups for role in g if role in ROLES}
    unknown = set(parameters) - present
    if unknown:
        raise ValueError(f"derive_set from {base}: role(s) {sorted(unknown)} are in no group of the set; "
                         f"its roles: {', '.join(sorted(present))}")
    for role, values in parameters.items():
        for key, value in values.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"derive_set from {base}: {role}.{key} = {value!r} must be a finite number")
    for g in groups:
        for role in ROLES:
            if role in g and role in parameters:
                g[role]["parameters"] = {**g[role].get("parameters", {}), **parameters[role]}
    if description is not None:
        spec["description"] = description
    return write_set(spec, base_dir, path)


def write_set(spec: dict, base_dir: Path, path: str | Path) -> Path:
    """Write an actuator-set spec (as :func:`load_set_spec` reads it, possibly modified) to ``path``;
    file references relative to ``base_dir`` (third-party FMUs, port maps) are made absolute, so the
    file loads from anywhere. Returns ``path``."""
    from fmus.registry import model_names
    builtin = set(model_names())
    spec = {**spec, "group": [dict(g) for g in spec.get("group", [])]}
    for g in spec["group"]:
        for role in ROLES:
            if role not in g:
                continue
            r = g[role] = dict(g[role])
            if r.get("fmu") not in builtin and "fmu" in r and not Path(r["fmu"]).is_absolute():
                r["fmu"] = str((base_dir / r["fmu"]).resolve())
            if "port_map" in r and not Path(r["port_map"]).is_absolute():
                r["port_map"] = str((base_dir / r["port_map"]).resolve())
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(set_toml(spec))
    return path


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        if not math.isfinite(v):
            raise ValueError(f"{v!r}: TOML sets hold finite numbers only")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)                      # a TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise ValueError(f"{v!r} ({type(v).__name__}) has no place in an actuator set")


def _toml_key(k: str) -> str:
    return k if k and all(c.isalnum() or c in "_-" for c in k) else json.dumps(k)


def set_toml(spec: dict) -> str:
    """An actuator-set spec (top-level values, ``[[group]]`` with role tables) as TOML."""
    lines = [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in spec.items() if k != "group"]
    for g in spec.get("group", []):
        lines += ["", "[[group]]"] + [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in g.items()
                                      if not isinstance(v, dict)]
        for k, v in g.items():
            if isinstance(v, dict):
                lines += ["", f"[group.{_toml_key(k)}]"] + [f"{_toml_key(kk)} = {_toml_value(vv)}"
                                                           for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


class ActuatorSet:
    """All 12 joints' actuators: in go setpoints and joint state, out joint torques and actuator signals.

    A context manager (``with ActuatorSet("hydraulic", joints) as s: ...``): leaving the block frees the
    native chain and every FMU instance; ``close`` is idempotent. The FMUs are loaded through
    :func:`actuators.fmu.load_fmu`, so building a set again in the same process unzips nothing."""

    def __init__(self, name_or_path: str | Path, joints: list[JointInfo], step: float = 1e-3,
                 spec: tuple[dict, Path] | None = None):
        # ``spec``: an already-read (and possibly modified) spec and the folder its paths are relative to;
        # ``name_or_path`` then only names the set
        spec, base = load_set_spec(name_or_path) if spec is None else spec
        self.name = str(name_or_path)
        self.description = spec.get("description", "")
        self.joints = joints
        self.step_size = step
        nj = len(joints)
        # robot-wide buffers (the interface)
        z = lambda: np.zeros(nj)
        self.q, self.qd = z(), z()
        self.q_d, self.qd_d, self.tau_ff, self.kp, self.kd = z(), z(), z(), z(), z()
        self.tau = z()
        self.signal_block = np.full((len(SIGNALS), nj), np.nan)
        self.signals = {s: self.signal_block[k] for k, s in enumerate(SIGNALS)}
        self.supply_pressure = np.full(nj, np.nan)
        self.tank_pressure = np.full(nj, np.nan)
        self._keep: list = []            # buffers and index arrays the chain points at
        self.instances: list[FMUInstance] = []
        groups = spec.get("group", [])
        if not groups:
            raise ValueError(f"actuator set {self.name}: needs at least one [[group]]")
        covered = np.zeros(nj, bool)
        stages = []
        try:
            for g in groups:
                stages += self._build_group(g, base, covered)
        except Exception:
            self.close()               # the instances of the groups built so far
            raise
        if not covered.all():
            missing = [j.name for j, c in zip(joints, covered) if not c]
            raise ValueError(f"actuator set {self.name}: no group drives joint(s) {missing}")
        lib = _chain_lib()
        self._lib = lib
        self._chain = lib.chain_create(len(stages))
        if not self._chain:
            self.close()
            raise ActuatorError(f"native chain: cannot allocate {len(stages)} stages")
        try:
            for k, stage in enumerate(stages):
                stage(lib, self._chain, k)
        except Exception:
            self.close()
            raise
        self._labels = [getattr(st, "label", "native chain stage") for st in stages]
        self._stage_instances = [getattr(st, "instance", None) for st in stages]
        self._step = lib.chain_step
        self.time = 0.0

    # ---- construction ----------------------------------------------------------------------
    def _buf(self, n: int, value: float = 0.0) -> np.ndarray:
        a = np.full(n, value, dtype=np.float64)
        self._keep.append(a)
        return a

    def _build_group(self, g: dict, base: Path, covered: np.ndarray) -> list:
        name = g.get("name", "group")
        kinds = g.get("joints")
        if not kinds:
            raise ValueError(f"actuator set {self.name}: group {name!r} needs joints = [kinds or joint names]")
        idx = np.array([i for i, j in enumerate(self.joints) if j.kind in kinds or j.name in kinds], dtype=np.int32)
        if idx.size == 0:
            raise ValueError(f"actuator set {self.name}: group {name!r} joints {kinds} match no joint")
        if covered[idx].any():
            raise ValueError(f"actuator set {self.name}: group {name!r} drives joints already driven by another group")
        covered[idx] = True
        roles = tuple(r for r in ROLES if r in g)        # in the contract's order: the chain's order
        unknown = set(g) - set(ROLES) - {"name", "joints"}
        if unknown:
            raise ValueError(f"actuator set {self.name}: group {name!r} has unknown key(s) {sorted(unknown)}")
        chain_type = CHAIN_TYPES.get(roles)
        if chain_type is None:
            raise ValueError(f"actuator set {self.name}: group {name!r} roles {list(roles)} form no chain; allowed: "
                             + "; ".join(" -> ".join(k) for k in CHAIN_TYPES))
        n = idx.size
        self._keep.append(idx)
        b = {k: self._buf(n) for k in ("q", "qd", "q_d", "qd_d", "tau_ff", "kp", "kd", "p_A", "p_B", "u",
                                         "tau_ref", "xv", "F", "Q_s", "Q_r", "tau", "x", "xdot")}
        b["lever"] = self._buf(n, 1.0)
        stages = []

        def gather(src, dst):
            return lambda lib, ch, k: lib.chain_set_index_copy(ch, k, 0, n, _addr(src), _addr(dst), _addr(idx))

        def scatter(src, dst):
            return lambda lib, ch, k: lib.chain_set_index_copy(ch, k, 1, n, _addr(src), _addr(dst), _addr(idx))

        for key in ("q", "qd", "q_d", "qd_d", "tau_ff", "kp", "kd"):
            stages.append(gather(getattr(self, key), b[key]))
        if chain_type == "cylinder":
            stages.append(self._linkage_stage(idx, b))

        def fmu_role(role: str, inputs: dict[str, np.ndarray], outputs: dict[str, np.ndarray]):
            r = g[role]
            if "fmu" not in r:
                raise ValueError(f"actuator set {self.name}: group {name!r} role {role!r} needs fmu = ...")
            pm = PortMap.load(base / r["port_map"]) if "port_map" in r else PortMap()
            fmu = load_fmu(_resolve_fmu(r["fmu"], n, base))     # read and unzipped once per process
            require_role(fmu, role, n, pm)
            scales = port_scales(fmu, role, pm)
            sizes = {fmu.variables[pm.name(p)].size for p in list(inputs) + list(outputs)}
            per_joint = sizes == {1} and n > 1
            params = {**pm.parameters, **r.get("parameters", {})}
            efforts = [self.joints[i].effort for i in idx]
            robot_limit = "tau_max" in fmu.variables and "tau_max" not in params and None not in efforts
            if robot_limit and not per_joint and fmu.variables["tau_max"].size != n and len(set(efforts)) > 1:
                raise ValueError(f"actuator set {self.name}: group {name!r} role {role!r}: the FMU has one tau_max "
                                 f"for all its joints but their torque limits differ ({sorted(set(efforts))}); "
                                 "split the group or give tau_max in the set")
            count = n if per_joint else 1
            created = []
            for c in range(count):
                if robot_limit:      # the torque limit is the robot's (its URDF), not the FMU's default
                    limit = efforts[c] if per_joint else (
                        np.array(efforts) if fmu.variables["tau_max"].size == n else efforts[0])
                    params = {**params, "tau_max": limit}
                inst = fmu.instantiate(f"{self.name}.{name}.{role}" + (f"[{c}]" if per_joint else ""), params)
                created.append(inst)
                m = 1 if per_joint else n
                stages.append(self._fmu_stage(inst, pm, scales, inputs, outputs, c if per_joint else 0, m))
            self.instances += created
            return created, pm, scales

        fmu_role("joint_controller", {k: b[k] for k in ("q_d", "qd_d", "tau_ff", "kp", "kd", "q", "qd", "p_A", "p_B",
                                                        "lever")}, {"u": b["u"], "tau_ref": b["tau_ref"]})
        if chain_type == "ideal":
            fmu_role("ideal_actuator", {"tau_ref": b["tau_ref"]}, {"tau": b["tau"]})
        elif chain_type == "learned":
            fmu_role("learned_actuator", {"tau_ref": b["tau_ref"], "qd": b["qd"]}, {"tau": b["tau"]})
        else:
            fmu_role("valve", {"u": b["u"]}, {"xv": b["xv"]})
            outs = {k: b[k] for k in ("p_A", "p_B", "Q_s", "Q_r")}
            if chain_type == "cylinder":
                actuator, pm, scales = fmu_role("cylinder", {"xv": b["xv"], "x": b["x"], "xdot": b["xdot"]},
                                        {"F": b["F"], **outs})
                stages.append(lambda lib, ch, k: lib.chain_set_scale(ch, k, n, _addr(b["F"]), _addr(b["lever"]),
                                                                     _addr(b["tau"])))
            else:
                actuator, pm, scales = fmu_role("vane", {"xv": b["xv"], "theta": b["q"], "theta_dot": b["qd"]},
                                        {"tau": b["tau"], **outs})
            # initial pressures for the first controller step (through the port map, one value per joint
            # from an array FMU or from each scalar instance), and supply/tank pressures for the power
            for key in ("p_A", "p_B"):
                b[key][:] = np.concatenate([inst.get(pm.name(key)) for inst in actuator]) * scales[key]
            for attr, var in ((self.supply_pressure, "p_s"), (self.tank_pressure, "p_t")):
                if var in actuator[0].fmu.variables:
                    attr[idx] = actuator[0].get(var)[0]
        stages.append(scatter(b["tau"], self.tau))
        for s in SIGNALS:
            stages.append(scatter(b[s], self.signals[s]))
        return stages

    def _linkage_stage(self, idx: np.ndarray, b: dict):
        a, bb, g0, sg, c0 = (self._buf(idx.size) for _ in range(5))
        for k, i in enumerate(idx):
            j = self.joints[i]
            link = (hfe_linkage if j.kind == "hfe" else kfe_linkage)(front=j.front)
            a[k], bb[k] = link.a, link.b
            g0[k] = link.base + link.angle_sign * link.offset
            sg[k] = link.angle_sign * (-1.0 if link.mirrored else 1.0)
            lengths = link.length(np.linspace(j.lower, j.upper, 1001))
            c0[k] = lengths.min() - 0.5 * (STROKE - (lengths.max() - lengths.min()))   # centre the used stroke
        n = idx.size
        return lambda lib, ch, k: lib.chain_set_linkage(ch, k, n, _addr(b["q"]), _addr(b["qd"]), _addr(b["x"]),
                                                        _addr(b["xdot"]), _addr(b["lever"]), _addr(a), _addr(bb),
                                                        _addr(g0), _addr(sg), _addr(c0))

    def _fmu_stage(self, inst: FMUInstance, pm: PortMap, scales: dict[str, float], inputs: dict, outputs: dict,
                   element: int, m: int):
        version = 3 if inst.fmu.is_fmi3 else 2
        label = f"FMU {inst.fmu.model_identifier} instance {inst.name!r}"

        def setup(lib, ch, k):
            if lib.chain_set_fmu(ch, k, version, inst.ptr_instance, inst.ptr_set, inst.ptr_get, inst.ptr_do_step):
                raise ActuatorError(f"native chain: cannot place {label} at stage {k}")
            for is_out, ports in ((0, inputs), (1, outputs)):
                for port, buf in ports.items():
                    vr = inst.fmu.variables[pm.name(port)].vr
                    scale = scales[port]
                    # inputs: FMU value = canonical / scale; outputs: canonical = scale * FMU value
                    rc = lib.chain_add_port(ch, k, is_out, vr, _addr(buf, element), m, scale if is_out else 1.0 / scale)
                    if rc:
                        max_ports, max_values = ctypes.c_int(), ctypes.c_int()
                        lib.chain_limits(ctypes.byref(max_ports), ctypes.byref(max_values))
                        why = {-1: f"more than {max_ports.value} {'output' if is_out else 'input'} ports per FMU",
                               -2: f"its {'output' if is_out else 'input'} ports together hold more than the "
                                   f"{max_values.value} values of the native chain's scratch buffer (through "
                                   "which each FMU's ports are exchanged)",
                               -3: f"stage {k} is not an FMU stage or does not exist"}.get(rc, f"error {rc}")
                        raise ActuatorError(f"native chain: port {port!r} of {label}: {why}")
        setup.label = label
        setup.instance = inst
        return setup

    # ---- stepping ----------------------------------------------------------------------------
    def set_setpoints(self, q_d, qd_d, tau_ff, kp, kd) -> None:
        """The whole-body controller's output, held until the next call."""
        self.q_d[:], self.qd_d[:], self.tau_ff[:], self.kp[:], self.kd[:] = q_d, qd_d, tau_ff, kp, kd

    def step(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """One communication step from the joint state at its start; returns the joint torques."""
        if not self._chain:
            raise ActuatorError(f"actuator set {self.name} was closed")
        self.q[:] = q
        self.qd[:] = qd
        rc = self._step(self._chain, self.time, self.step_size)
        if rc:
            raise ActuatorError(self.step_failure(rc))
        self.time += self.step_size
        return self.tau

    def step_failure(self, rc: int) -> str:
        """What failed in the chain's step that returned ``rc`` (1 + the stage), its instance's status
        recorded (so that close() makes only the calls FMI still allows)."""
        status = self._lib.chain_failed_status(self._chain)
        inst = self._stage_instances[rc - 1]
        if inst is not None:
            inst.record_status(status, f"a step at t = {self.time:.6f} s")
        return self._describe_failure(rc - 1, status)

    def _describe_failure(self, stage: int, status: int) -> str:
        inst = self._stage_instances[stage]
        said = inst.quote_messages() if inst is not None else ""
        return f"{self._labels[stage]} failed at t = {self.time:.6f} s (FMI status {status}){said}"

    def hydraulic_power(self) -> np.ndarray:
        """Per joint mean hydraulic power drawn over the last step, p_s Q_s - p_t Q_r [W] (NaN for ideal)."""
        return self.supply_pressure * self.signals["Q_s"] - self.tank_pressure * self.signals["Q_r"]

    def close(self) -> None:
        """Free the native chain and every FMU instance (idempotent)."""
        if getattr(self, "_chain", None):
            self._lib.chain_free(self._chain)
            self._chain = None
        for inst in getattr(self, "instances", []):
            inst.close()
        self.instances = []

    def __enter__(self) -> "ActuatorSet":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

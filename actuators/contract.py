"""The actuator port contract: the roles an FMU can fill and the variables each role must offer.

| role             | inputs (unit)                                                            | outputs (unit)                              |
|------------------|--------------------------------------------------------------------------|---------------------------------------------|
| joint_controller | q_d rad, qd_d rad/s, tau_ff N.m, kp N.m/rad, kd N.m.s/rad, q rad,        | u (valve command, -1..1), tau_ref N.m       |
|                  | qd rad/s, p_A Pa, p_B Pa, lever (dc/dq, m/rad; 1 for a vane)             |                                             |
| valve            | u (-1..1)                                                                | xv (spool position, -1..1)                  |
| cylinder         | xv, x m (from the retracted end), xdot m/s                               | F N, p_A Pa, p_B Pa, Q_s m3/s, Q_r m3/s     |
| vane             | xv, theta rad, theta_dot rad/s                                           | tau N.m, p_A Pa, p_B Pa, Q_s m3/s, Q_r m3/s |
| ideal_actuator   | tau_ref N.m                                                              | tau N.m                                     |
| learned_actuator | tau_ref N.m, qd rad/s                                                    | tau N.m                                     |

A third-party FMU fills a role through a port map (:class:`PortMap`, a small TOML file) naming, for
each canonical port, its own variable, and optionally a scale (canonical = scale * FMU value) and
parameters to set. :func:`check_role` lists every problem at once:

- type: every port is a Float64 (FMI 3) or Real (FMI 2) variable, the type the native chain exchanges;
- units are compared by their SI base-unit exponents and factor as the FMU's ``<UnitDefinitions>``
  define them, not by name (``Nm`` defined as kg m2 s-2 is N.m). A unit with a factor (``bar``,
  ``mm``) is converted with that factor (:func:`port_scales`); a ``[scale]`` entry must agree with it.
  A variable without a unit on a port with one is accepted only with an explicit ``[scale]`` entry
  (``1.0`` if it is already in the port's unit): nothing is taken on trust silently.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from fmus.registry import UNITS

from .fmu import LoadedFMU, UnitInfo

ROLES: dict[str, dict[str, dict[str, str | None]]] = {
    "joint_controller": {
        "inputs": {"q_d": "rad", "qd_d": "rad/s", "tau_ff": "N.m", "kp": "N.m/rad", "kd": "N.m.s/rad",
                   "q": "rad", "qd": "rad/s", "p_A": "Pa", "p_B": "Pa", "lever": None},
        "outputs": {"u": "1", "tau_ref": "N.m"},
    },
    "valve": {"inputs": {"u": "1"}, "outputs": {"xv": "1"}},
    "cylinder": {"inputs": {"xv": "1", "x": "m", "xdot": "m/s"},
                 "outputs": {"F": "N", "p_A": "Pa", "p_B": "Pa", "Q_s": "m3/s", "Q_r": "m3/s"}},
    "vane": {"inputs": {"xv": "1", "theta": "rad", "theta_dot": "rad/s"},
             "outputs": {"tau": "N.m", "p_A": "Pa", "p_B": "Pa", "Q_s": "m3/s", "Q_r": "m3/s"}},
    "ideal_actuator": {"inputs": {"tau_ref": "N.m"}, "outputs": {"tau": "N.m"}},
    # a data-driven model of the hydraulics (valve, cylinder, linkage) behind the board's torque reference
    "learned_actuator": {"inputs": {"tau_ref": "N.m", "qd": "rad/s"}, "outputs": {"tau": "N.m"}},
}


class ContractError(ValueError):
    """An FMU does not fit the role it was given."""


@dataclass
class PortMap:
    """Canonical port name -> the FMU's variable name, with optional scales and parameters."""
    ports: dict[str, str] = field(default_factory=dict)
    scale: dict[str, float] = field(default_factory=dict)
    parameters: dict[str, float] = field(default_factory=dict)

    @classmethod
    def load(cls, path: str | Path) -> "PortMap":
        try:
            data = tomllib.loads(Path(path).read_text())
        except FileNotFoundError:
            raise ContractError(f"port map {path}: file not found") from None
        except tomllib.TOMLDecodeError as exc:
            raise ContractError(f"port map {path}: not valid TOML ({exc})") from None
        unknown = set(data) - {"ports", "scale", "parameters"}
        if unknown:
            raise ContractError(f"port map {path}: unknown table(s) {sorted(unknown)}; allowed: ports, scale, parameters")
        return cls(dict(data.get("ports", {})), {k: float(v) for k, v in data.get("scale", {}).items()},
                   dict(data.get("parameters", {})))

    def name(self, canonical: str) -> str:
        return self.ports.get(canonical, canonical)


def _port_unit(unit: str | None) -> dict[str, int] | None:
    """SI base-unit exponents of a port's unit (None: not checked, the port mixes units)."""
    return None if unit is None else {k: v for k, v in UNITS[unit].items() if v}


def _fmu_unit(fmu: LoadedFMU, name: str | None) -> UnitInfo | None:
    """The FMU's definition of unit ``name``; None when the variable has no unit. A loaded FMU defines
    every unit its variables name: fmpy's validation (LoadedFMU) refuses one that it does not define."""
    return None if name is None else fmu.units[name]


def _unit_scale(fmu: LoadedFMU, role: str, port: str, var: str, pm: "PortMap", problems: list[str]) -> float:
    """Canonical = scale * FMU value for this port (the unit's factor, or the port map's [scale]);
    appends what does not fit to ``problems``."""
    wanted = ROLES[role]["inputs"].get(port, ROLES[role]["outputs"].get(port))
    exps = _port_unit(wanted)
    info = fmu.variables[var]
    have = _fmu_unit(fmu, info.unit)
    given = pm.scale.get(port)
    where = f"{role}.{port}: variable {var!r}"
    if exps is None:                       # a port of mixed units (the lever): the port map decides
        return given if given is not None else 1.0
    if have is None:
        if exps and given is None:
            problems.append(f"{where} declares no unit, expected {wanted}: give [scale] {port} = <factor to "
                            f"{wanted}> in the port map (1.0 if it is already in {wanted})")
        return given if given is not None else 1.0
    if dict(have.exponents) != exps:
        if not exps and given is not None:
            return given                   # a normalised port (valve command) fed in physical units
        problems.append(f"{where} has unit {have.name!r} = {_show(dict(have.exponents))}, which is not "
                        f"{wanted} = {_show(exps)}: the dimensions differ")
        return 1.0
    if have.offset != 0.0:
        problems.append(f"{where} has unit {have.name!r} with an offset ({have.offset:g}); only units that are "
                        f"a factor of {wanted} can be converted")
        return 1.0
    if given is not None and not math.isclose(given, have.factor, rel_tol=1e-12):
        problems.append(f"{where} is in {have.name!r} = {have.factor:g} {wanted}, but the port map gives "
                        f"[scale] {port} = {given:g}: remove the scale (the unit converts it) or correct it")
    return have.factor


def _show(exps: dict[str, int]) -> str:
    return " ".join(f"{k}{'' if v == 1 else v}" for k, v in sorted(exps.items())) or "1"


def port_scales(fmu: LoadedFMU, role: str, port_map: "PortMap | None" = None) -> dict[str, float]:
    """For every port of ``role``: canonical value = scale * FMU value, from the unit's factor or the port
    map's [scale]. Call after :func:`check_role` found no problem."""
    pm = port_map or PortMap()
    ports = list(ROLES[role]["inputs"]) + list(ROLES[role]["outputs"])
    return {p: _unit_scale(fmu, role, p, pm.name(p), pm, []) for p in ports}


def check_role(fmu: LoadedFMU, role: str, n: int, port_map: PortMap | None = None) -> list[str]:
    """Every mismatch between ``fmu`` and ``role`` for ``n`` actuators (an array FMU of size n, or a scalar
    FMU instantiated once per actuator). Empty when the FMU fits."""
    if role not in ROLES:
        return [f"unknown role {role!r}; roles: {', '.join(ROLES)}"]
    pm = port_map or PortMap()
    problems = []
    unknown_ports = set(pm.ports) - set(ROLES[role]["inputs"]) - set(ROLES[role]["outputs"])
    unknown_ports |= set(pm.scale) - set(ROLES[role]["inputs"]) - set(ROLES[role]["outputs"])
    if unknown_ports:
        problems.append(f"port map names port(s) {sorted(unknown_ports)} that role {role!r} does not have")
    sizes = set()
    for direction, wanted in (("inputs", "input"), ("outputs", "output")):
        for port in ROLES[role][direction]:
            name = pm.name(port)
            info = fmu.variables.get(name)
            if info is None:
                problems.append(f"{role}.{port}: variable {name!r} is missing")
                continue
            if info.causality != wanted:
                problems.append(f"{role}.{port}: variable {name!r} has causality {info.causality!r}, expected {wanted!r}")
            if info.type != fmu.float_type:
                problems.append(f"{role}.{port}: variable {name!r} is of type {info.type}; the chain exchanges "
                                f"{fmu.float_type} (FMI {fmu.fmi_version}) values")
                continue
            _unit_scale(fmu, role, port, name, pm, problems)
            sizes.add(info.size)
    for p in pm.parameters:
        info = fmu.variables.get(p)
        if info is None:
            problems.append(f"parameter {p!r} is not a variable of the FMU")
        elif info.causality != "parameter":
            problems.append(f"parameter {p!r} has causality {info.causality!r}, expected 'parameter'")
        elif info.type != fmu.float_type:
            problems.append(f"parameter {p!r} is of type {info.type}; only {fmu.float_type} parameters can be set")
    if sizes and sizes != {n} and sizes != {1}:
        problems.append(f"array sizes {sorted(sizes)} fit neither {n} actuators nor a scalar FMU (size 1)")
    if problems:
        problems.append(f"available variables: {', '.join(sorted(fmu.variables))}")
    return problems


def require_role(fmu: LoadedFMU, role: str, n: int, port_map: PortMap | None = None) -> None:
    problems = check_role(fmu, role, n, port_map)
    if problems:
        raise ContractError(f"FMU {fmu.path} cannot fill role {role!r}:\n  - " + "\n  - ".join(problems))

"""The actuator port contract: the roles an FMU can fill and the variables each role must offer.

| role             | inputs (unit)                                                            | outputs (unit)                              |
|------------------|--------------------------------------------------------------------------|---------------------------------------------|
| joint_controller | q_d rad, qd_d rad/s, tau_ff N.m, kp N.m/rad, kd N.m.s/rad, q rad,        | u (valve command, -1..1), tau_ref N.m       |
|                  | qd rad/s, p_A Pa, p_B Pa, lever (dc/dq, m/rad; 1 for a vane)             |                                             |
| valve            | u (-1..1)                                                                | xv (spool position, -1..1)                  |
| cylinder         | xv, x m (from the retracted end), xdot m/s                               | F N, p_A Pa, p_B Pa, Q_s m3/s, Q_r m3/s     |
| vane             | xv, theta rad, theta_dot rad/s                                           | tau N.m, p_A Pa, p_B Pa, Q_s m3/s, Q_r m3/s |
| ideal_actuator   | tau_ref N.m                                                              | tau N.m                                     |

A third-party FMU fills a role through a port map (:class:`PortMap`, a small TOML file) naming, for
each canonical port, its own variable, and optionally a scale (canonical = scale * FMU value) and
parameters to set. :func:`check_role` lists every problem at once.
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .fmu import LoadedFMU

ROLES: dict[str, dict[str, dict[str, str | None]]] = {
    "joint_controller": {
        "inputs": {"q_d": "rad", "qd_d": "rad/s", "tau_ff": "N.m", "kp": "N.m/rad", "kd": "N.m.s/rad",
                   "q": "rad", "qd": "rad/s", "p_A": "Pa", "p_B": "Pa", "lever": None},
        "outputs": {"u": None, "tau_ref": "N.m"},
    },
    "valve": {"inputs": {"u": None}, "outputs": {"xv": None}},
    "cylinder": {"inputs": {"xv": None, "x": "m", "xdot": "m/s"},
                 "outputs": {"F": "N", "p_A": "Pa", "p_B": "Pa", "Q_s": "m3/s", "Q_r": "m3/s"}},
    "vane": {"inputs": {"xv": None, "theta": "rad", "theta_dot": "rad/s"},
             "outputs": {"tau": "N.m", "p_A": "Pa", "p_B": "Pa", "Q_s": "m3/s", "Q_r": "m3/s"}},
    "ideal_actuator": {"inputs": {"tau_ref": "N.m"}, "outputs": {"tau": "N.m"}},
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


def check_role(fmu: LoadedFMU, role: str, n: int, port_map: PortMap | None = None) -> list[str]:
    """Every mismatch between ``fmu`` and ``role`` for ``n`` actuators (an array FMU of size n, or a scalar
    FMU instantiated once per actuator). Empty when the FMU fits."""
    if role not in ROLES:
        return [f"unknown role {role!r}; roles: {', '.join(ROLES)}"]
    pm = port_map or PortMap()
    problems = []
    unknown_ports = set(pm.ports) - set(ROLES[role]["inputs"]) - set(ROLES[role]["outputs"])
    if unknown_ports:
        problems.append(f"port map names port(s) {sorted(unknown_ports)} that role {role!r} does not have")
    sizes = set()
    for direction, wanted in (("inputs", "input"), ("outputs", "output")):
        for port, unit in ROLES[role][direction].items():
            name = pm.name(port)
            info = fmu.variables.get(name)
            if info is None:
                problems.append(f"{role}.{port}: variable {name!r} is missing")
                continue
            if info.causality != wanted:
                problems.append(f"{role}.{port}: variable {name!r} has causality {info.causality!r}, expected {wanted!r}")
            if unit is not None and info.unit not in (None, unit) and port not in pm.scale:
                problems.append(f"{role}.{port}: variable {name!r} has unit {info.unit!r}, expected {unit!r} "
                                f"(or give [scale] {port} = <factor> in the port map)")
            sizes.add(info.size)
    for p in pm.parameters:
        info = fmu.variables.get(p)
        if info is None:
            problems.append(f"parameter {p!r} is not a variable of the FMU")
        elif info.causality != "parameter":
            problems.append(f"parameter {p!r} has causality {info.causality!r}, expected 'parameter'")
    if sizes and sizes != {n} and sizes != {1}:
        problems.append(f"array sizes {sorted(sizes)} fit neither {n} actuators nor a scalar FMU (size 1)")
    if problems:
        problems.append(f"available variables: {', '.join(sorted(fmu.variables))}")
    return problems


def require_role(fmu: LoadedFMU, role: str, n: int, port_map: PortMap | None = None) -> None:
    problems = check_role(fmu, role, n, port_map)
    if problems:
        raise ContractError(f"FMU {fmu.path} cannot fill role {role!r}:\n  - " + "\n  - ".join(problems))

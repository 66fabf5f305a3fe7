"""A plant's values turned into what the co-simulation builds: the robot description, the model
configuration, the terrain and the actuator set's spec. Each function returns its input unchanged (the
same object) when the plant does not touch that part, so a nominal plant builds exactly today's run."""
from __future__ import annotations

import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np

from hyq_cosim.multibody.config import ModelConfig
from hyq_cosim.multibody.terrain import HeightField, make_terrain
from hyq_cosim.plants import ACTUATOR_JOINTS, ACTUATOR_KINDS, Plant, _ACTUATOR_PARAMETERS
from hyq_cosim.robot.description import Inertial, QuadrupedDescription, RobotDescription, load_hyq

LEG_LINK_SCALES = ("robot.hip_mass_scale", "robot.upper_leg_mass_scale", "robot.lower_leg_mass_scale")


# ---- robot --------------------------------------------------------------------------------------------
def combine_point_mass(body: Inertial, mass: float, position: np.ndarray) -> Inertial:
    """``body`` with a point mass rigidly added at ``position`` (same frame): the new CoM is the weighted
    mean and the inertia about it follows from the parallel-axis theorem."""
    if mass == 0.0:
        return body
    total = body.mass + mass
    com = (body.mass * body.com + mass * position) / total

    def shift(m, d):
        return m * (float(d @ d) * np.eye(3) - np.outer(d, d))
    inertia = body.inertia + shift(body.mass, body.com - com) + shift(mass, position - com)
    return Inertial(total, com, inertia)


def plant_robot(plant: Plant, robot: QuadrupedDescription | None = None) -> QuadrupedDescription:
    """The robot the plant describes (``robot`` unchanged when the plant sets no ``robot.*`` value)."""
    robot = robot or load_hyq()
    if not plant.sets("robot."):
        return robot
    g = plant.get
    t = robot.trunk.inertial
    trunk = Inertial(g("robot.trunk_mass"), np.array([g("robot.trunk_com_x"), g("robot.trunk_com_y"),
                                                        g("robot.trunk_com_z")]),
                     t.inertia * g("robot.trunk_inertia_scale"))
    payload = np.array([g("robot.payload_x"), g("robot.payload_y"), g("robot.payload_z")])
    trunk = combine_point_mass(trunk, g("robot.payload_mass"), payload)
    links = dict(robot.robot.links)
    links[robot.trunk.name] = replace(robot.trunk, inertial=trunk)
    joints = dict(robot.robot.joints)
    legs = []
    lower_leg = g("robot.lower_leg_length")
    for leg in robot.legs:
        new_links = []
        for link, key in zip(leg.links, LEG_LINK_SCALES):
            s = g(key)
            new = replace(link, inertial=Inertial(link.inertial.mass * s, link.inertial.com, link.inertial.inertia * s))
            links[link.name] = new
            new_links.append(new)
        foot = leg.foot_offset * (lower_leg / float(np.linalg.norm(leg.foot_offset)))
        for name, j in joints.items():       # the foot's fixed joint, so the description stays one robot
            if j.parent == leg.links[2].name and j.type == "fixed":
                joints[name] = replace(j, origin_xyz=foot.copy())
        legs.append(replace(leg, links=tuple(new_links), foot_offset=foot))
    description = RobotDescription(robot.robot.name, links, joints, f"{robot.robot.source} + plant {plant.name}")
    return QuadrupedDescription(description, links[robot.trunk.name], tuple(legs))


# ---- ground -------------------------------------------------------------------------------------------
def plant_model_config(plant: Plant, config: ModelConfig) -> ModelConfig:
    """The scenario's model configuration with the contact values the plant sets."""
    changes = {name: plant.values[f"ground.{key}"] for key, name in
               (("contact_stiffness", "stiffness"), ("contact_damping", "damping"), ("friction", "friction"))
               if f"ground.{key}" in plant.values and plant.values[f"ground.{key}"] != getattr(config.contact, name)}
    return replace(config, contact=replace(config.contact, **changes)) if changes else config


def plant_terrain(plant: Plant, config: ModelConfig) -> HeightField | None:
    """The scenario's terrain with the plant's uneven plates added (None: the scenario's own, unchanged).

    Plates of side ``ground.patch_size`` at independent heights uniform in [-a, +a], from a generator
    seeded with the terrain's seed (the same run seed, the same floor); on cobblestones the plates are
    added to the stones' heights at the stones' grid vertices."""
    a = plant.get("ground.unevenness")
    if a == 0.0:
        return None
    patch = plant.get("ground.patch_size")
    tc = config.terrain
    rng = np.random.default_rng([int(tc.seed), 0xF100])
    nx_p = int(math.ceil((tc.x_range[1] - tc.x_range[0]) / patch)) + 1
    ny_p = int(math.ceil((tc.y_range[1] - tc.y_range[0]) / patch)) + 1
    plates = rng.uniform(-a, a, size=(nx_p, ny_p))
    base = make_terrain(tc)
    if base.empty:                      # flat: a grid of a quarter plate, the plates' edges slope over it
        step = patch / 4
        nx = int(math.ceil((tc.x_range[1] - tc.x_range[0]) / step)) + 1
        ny = int(math.ceil((tc.y_range[1] - tc.y_range[0]) / step)) + 1
        base = HeightField(tc.x_range[0], tc.y_range[0], step, step, np.zeros((nx, ny)))
    nx, ny = base.heights.shape
    x = base.x0 + np.arange(nx) * base.dx
    y = base.y0 + np.arange(ny) * base.dy
    i = np.clip(((x - tc.x_range[0]) // patch).astype(int), 0, nx_p - 1)
    j = np.clip(((y - tc.y_range[0]) // patch).astype(int), 0, ny_p - 1)
    heights = base.heights + plates[i[:, None], j[None, :]]
    heights[0, :] = heights[-1, :] = heights[:, 0] = heights[:, -1] = 0.0     # meet the plane z = 0 outside
    return HeightField(base.x0, base.y0, base.dx, base.dy, heights)


# ---- actuators ----------------------------------------------------------------------------------------
# plant parameter -> (FMU model, its parameter, how the value is applied: "set", "scale" or a function)
_BY_MODEL = {
    "servovalve_second_order": {"valve_bandwidth_hz": [("omega_n", lambda f: 2 * math.pi * f)],
                                "valve_damping": [("zeta", None)]},
    "servovalve_first_order": {"valve_bandwidth_hz": [("tau", lambda f: 1.0 / (2 * math.pi * f))]},
}
_HYDRAULIC = {"flow_gain_scale": [("Q_rated", "scale")], "leakage_scale": [("leakage", "scale")],
              "viscous_friction_scale": [("b_visc", "scale")], "supply_pressure": [("p_s", None)],
              "tank_pressure": [("p_t", None)], "bulk_modulus": [("beta", None)],
              "dead_volume_scale": [("V_A0", "scale"), ("V_B0", "scale")]}
_BY_MODEL["cylinder_hydraulic"] = {**_HYDRAULIC, "coulomb_friction_scale": [("F_coulomb", "scale")]}
_BY_MODEL["vane_motor_hydraulic"] = {**_HYDRAULIC, "coulomb_friction_scale": [("T_coulomb", "scale")]}
ACTUATOR_NAMES = tuple(row[0] for row in _ACTUATOR_PARAMETERS)
_PHYSICAL_ROLES = ("valve", "cylinder", "vane", "ideal_actuator")   # never the joint controller (firmware)


def _kind_of(entry: str) -> str | None:
    if entry in ACTUATOR_KINDS:
        return entry
    m = re.fullmatch(r"[lr][fh]_(haa|hfe|kfe)_joint", entry)
    return m.group(1) if m else None


def _joints_of(entries: list[str]) -> list[str]:
    """The joints (``lf_haa`` ...) a group's ``joints`` entries (kinds or joint names) drive, in robot order."""
    return [j for j in ACTUATOR_JOINTS if j.split("_")[1] in entries or f"{j}_joint" in entries]


def _start(model: str, name: str) -> float:
    from fmus.registry import load_spec
    return load_spec(model).variable(name).start


def _role_values(plant: Plant, joint: str, role: dict, applied: set) -> dict[str, float]:
    """The FMU parameters of one role for ``joint`` (``lf_kfe``) under the plant (only those it changes)."""
    model = role.get("fmu")
    table = _BY_MODEL.get(model, {})
    out = {}
    for name in ACTUATOR_NAMES:
        value = plant.get(f"actuators.{joint}.{name}")
        if value == _nominal(name) and not _set_for(plant, joint, name):
            continue
        for fmu_param, how in table.get(name, []):
            current = role.get("parameters", {}).get(fmu_param, _start(model, fmu_param))
            out[fmu_param] = current * value if how == "scale" else (how(value) if callable(how) else value)
            applied.add(name)
    if model in ("cylinder_hydraulic", "vane_motor_hydraulic") and out:
        _keep_the_substeps_margin(model, role.get("parameters", {}), out)
    return out


def _pressure_stiffness(model: str, params: dict, changed: dict) -> float:
    """The chamber pressures' fastest rate [1/s]: beta / V (an open land's flow slope at null,
    1.25 Kv / sqrt(dp_lam) of hydraulics.h, plus both leakage paths) at the smaller dead volume (a chamber at
    an end of its stroke)."""
    def value(name):
        return changed.get(name, params.get(name, _start(model, name)))
    kv = value("Q_rated") / math.sqrt(value("dp_rated"))
    slope = 1.25 * kv / math.sqrt(value("dp_lam")) + 2 * value("leakage")
    return value("beta") / min(value("V_A0"), value("V_B0")) * slope


def _keep_the_substeps_margin(model: str, params: dict, out: dict) -> None:
    """Shrink the FMU's fixed RK4 substep ``dt_sub`` by the factor the plant stiffens the pressure dynamics
    (more bulk modulus or flow gain or leakage, less dead volume): RK4 diverges once rate x dt_sub passes
    about 2.8, and at the ends of the ranges (leakage x1000, flow gain x5, dead volume x0.2) the nominal
    substep gave pressures off by up to the supply pressure, or none at all. The nominal margin is kept."""
    factor = _pressure_stiffness(model, params, out) / _pressure_stiffness(model, params, {})
    if factor > 1.0:
        out["dt_sub"] = params.get("dt_sub", _start(model, "dt_sub")) / math.ceil(factor - 1e-9)


def _nominal(name: str) -> float:
    from hyq_cosim.plants import parameter
    return parameter(f"actuators.{name}").nominal


def _set_for(plant: Plant, joint: str, name: str) -> bool:
    keys = (f"actuators.{joint}.{name}", f"actuators.{joint.split('_')[1]}.{name}", f"actuators.{name}")
    return any(k in plant.values for k in keys)


def _split(g: dict, entries: list[str], per_joint: dict[str, dict]) -> list[tuple[dict, list[str], dict]]:
    """A group as (group, its joints entries, role values) parts: whole when every joint gets the same values;
    per kind when the values differ only between kinds (``hfe_kfe-hfe``); else one part per set of joints
    with equal values, named by its joints (``hfe_kfe-lf_kfe``), so the plant's value reaches exactly them."""
    values = list(per_joint.values())
    if all(v == values[0] for v in values):
        return [(g, entries, values[0])]
    name = g.get("name", "group")
    kinds = [k for k in ACTUATOR_KINDS if any(j.endswith(k) for j in per_joint)]
    by_kind = {k: [v for j, v in per_joint.items() if j.endswith(k)] for k in kinds}
    if all(all(v == vs[0] for v in vs) for vs in by_kind.values()):
        return [({**g, "name": f"{name}-{k}"}, [e for e in entries if _kind_of(e) == k], vs[0])
                for k, vs in by_kind.items()]
    buckets: list[tuple[list[str], dict]] = []
    for joint, v in per_joint.items():
        same = next((b for b in buckets if b[1] == v), None)
        if same:
            same[0].append(joint)
        else:
            buckets.append(([joint], v))
    return [({**g, "name": f"{name}-{'-'.join(js) if len(js) <= 3 else js[0] + '+' + str(len(js) - 1)}"},
             [f"{j}_joint" for j in js], v) for js, v in buckets]


def plant_actuator_spec(plant: Plant, set_name: str | Path) -> tuple[tuple[dict, Path] | None, list[str]]:
    """The actuator set's spec with the plant's physical values in its valve, cylinder and vane roles
    (a group whose joints get different values is split: per kind, or per set of joints for per-joint keys). Returns (spec and its folder, or
    None when the plant changes no actuator value; the plant's actuator parameters this set has no model
    for, e.g. the valve's damping on a first-order valve or anything on ideal torque sources)."""
    from actuators.sets import load_set_spec
    if not plant.sets("actuators."):
        return None, []
    spec, base = load_set_spec(set_name)
    groups = []
    applied: set[str] = set()
    for g in spec.get("group", []):
        entries = list(g.get("joints", []))
        joints = _joints_of(entries) or list(ACTUATOR_JOINTS)
        per_joint = {j: {r: _role_values(plant, j, g[r], applied) for r in _PHYSICAL_ROLES if r in g} for j in joints}
        parts = _split(g, entries, per_joint)
        for group, joints, values in parts:
            new = {**group, "joints": joints}
            for role, params in values.items():
                if params:
                    new[role] = {**group[role], "parameters": {**group[role].get("parameters", {}), **params}}
            groups.append(new)
    changed = {name for name in ACTUATOR_NAMES
               if any(plant.get(f"actuators.{j}.{name}") != _nominal(name) for j in ACTUATOR_JOINTS)}
    return ({**spec, "group": groups}, base), sorted(changed - applied)

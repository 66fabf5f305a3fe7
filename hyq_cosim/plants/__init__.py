"""Plant variants: what differs between the model and a robot, as data (``docs/plants.md``).

A plant perturbs the *simulated robot* only: the multibody description (masses, CoM, a payload, the lower
leg), the ground (contact law, friction, uneven plates), the hydraulic actuators' physical parameters
(valves, cylinders, vane motors), the sensing the whole-body controller gets (noise, bias, drift,
latency) and, in a rehearsal, the CAN path's latency and jitter. The whole-body controller (its CasADi
build, IK and gait generator), the boards' firmware and the learner keep the nominal robot.

    from hyq_cosim.plants import load_plant, parameters, SHIPPED
    plant = load_plant("payload-5kg")          # a shipped name, a .toml path, a dict, a Plant or None
    plant.to_dict()                            # what a run records
    plant.with_overrides({"actuators.valve_bandwidth_hz": 150.0})

A plant file is TOML: optional ``name``, ``description``, ``source`` and tables ``[robot]``, ``[ground]``,
``[actuators]`` (robot-wide), ``[actuators.haa]`` / ``[actuators.hfe]`` / ``[actuators.kfe]`` (per joint
kind, over the robot-wide value), ``[actuators.lf_kfe]`` and the like (per joint, over the kind's value),
``[sensing]`` and ``[can]``. A plant stores only the values it sets;
every other parameter keeps the scenario's (nominal) value, so ``nominal`` changes nothing at all.
"""
from __future__ import annotations

import difflib
import functools
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Mapping

PLANT_DIR = Path(__file__).parent
SHIPPED = ("nominal", "hyq-2017", "payload-5kg", "valve-100hz", "friction-x2", "supply-14mpa", "latency-4ms",
           "sensor-noise", "ground-soft", "floor-1cm", "robot-like")
ACTUATOR_KINDS = ("haa", "hfe", "kfe")
ACTUATOR_JOINTS = tuple(f"{leg}_{kind}" for leg in ("lf", "rf", "lh", "rh") for kind in ACTUATOR_KINDS)  # lf_haa ...
_META = ("name", "description", "source")
ACTUATOR_STEP = 1e-3              # [s] the co-simulation's and the boards' step: delays are whole steps of it
_DELAYS = ("sensing.latency", "can.latency", "can.jitter")
_RANDOM = ("ground.unevenness", "sensing.encoder_noise", "sensing.joint_velocity_noise", "sensing.torque_noise",
           "sensing.imu_orientation_noise", "sensing.imu_orientation_drift", "sensing.imu_gyro_noise", "can.jitter")


@dataclass(frozen=True)
class Parameter:
    """One plant parameter: its dotted key, nominal value, unit, allowed range and what it models."""
    key: str
    nominal: float
    unit: str
    low: float
    high: float
    description: str
    multiple_of: float = 0.0        # a delay the runs realise in whole steps: refused at load, not in a worker

    def check(self, value) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{self.key} = {value!r} must be a finite number [{self.unit}] in "
                             f"[{self.low:g}, {self.high:g}]")
        if not self.low <= value <= self.high:
            raise ValueError(f"{self.key} = {value!r} [{self.unit}] is out of its physical range "
                             f"[{self.low:g}, {self.high:g}] ({self.description})")
        if self.multiple_of and abs(value / self.multiple_of - round(value / self.multiple_of)) > 1e-9:
            raise ValueError(f"{self.key} = {value!r} [{self.unit}] must be a whole multiple of the "
                             f"{self.multiple_of:g} s actuator step (e.g. {round(value / self.multiple_of) * self.multiple_of:g})")
        return float(value)

    def as_dict(self) -> dict:
        return {"nominal": self.nominal, "unit": self.unit, "range": [self.low, self.high],
                "description": self.description}


# Robot-wide actuator parameters; each may also be given per joint kind (actuators.hfe.<name>), which then
# wins over the robot-wide value for that kind, and per joint (actuators.lf_kfe.<name>), which wins over both. Nominal values are the FMUs' own (fmus/*/variables.toml).
_ACTUATOR_PARAMETERS = (
    ("valve_bandwidth_hz", 250.0, "Hz", 20.0, 1000.0,
     "servovalve bandwidth: the second-order valve's natural frequency omega_n = 2 pi f, the first-order "
     "valve's time constant 1/(2 pi f) [docs/robot.md § Hydraulics: Moog E024 250 Hz; sources give 100-250 Hz]"),
    ("valve_damping", 0.7, "-", 0.1, 2.0, "servovalve spool damping ratio zeta (second-order valve)"),
    ("flow_gain_scale", 1.0, "-", 0.2, 5.0,
     "factor on the valve's rated flow Q_rated, i.e. the orifice flow gain Kv (the boards' firmware keeps "
     "the nominal one in its velocity compensation)"),
    ("leakage_scale", 1.0, "-", 0.0, 100.0,
     "factor on the internal leakage coefficient (1.7e-13 m3/(s Pa)); at 100 the leak across a 7 MPa load "
     "equals the valve's rated 7.5 L/min, a joint that can no longer hold a load"),
    ("viscous_friction_scale", 1.0, "-", 0.0, 20.0,
     "factor on the actuator's viscous friction (cylinder 700 N s/m, vane 0.5 N m s/rad)"),
    ("coulomb_friction_scale", 1.0, "-", 0.0, 20.0,
     "factor on the actuator's Coulomb friction (cylinder 20 N, vane 1 N m)"),
    ("supply_pressure", 16.0e6, "Pa", 4.0e6, 20.7e6,
     "supply pressure at the valves (the firmware keeps assuming 16 MPa) [docs/robot.md § Hydraulics: 16 MPa, 20 MPa used]"),
    ("tank_pressure", 0.2e6, "Pa", 0.0, 2.0e6, "return (tank) pressure [docs/robot.md § Hydraulics: 0.1-1 MPa]"),
    ("bulk_modulus", 1.4e9, "Pa", 1.0e8, 2.2e9,
     "effective bulk modulus of the oil (entrained air and hoses lower it) [docs/robot.md § Hydraulics: 1.4e9 Pa]"),
    ("dead_volume_scale", 1.0, "-", 0.2, 20.0,
     "factor on both chambers' dead volumes (hoses and manifolds add volume)"),
)


@functools.lru_cache(maxsize=1)
def _table() -> dict[str, Parameter]:
    from hyq_cosim.multibody.config import ContactConfig
    from hyq_cosim.robot.description import load_hyq
    robot = load_hyq()
    trunk = robot.trunk.inertial
    contact = ContactConfig()
    rows = [
        ("robot.trunk_mass", trunk.mass, "kg", 20.0, 150.0, "trunk mass [URDF HEAD 58.96 kg; 2017: 60.96 kg]"),
        ("robot.trunk_com_x", float(trunk.com[0]), "m", -0.2, 0.2, "trunk CoM x in the trunk frame"),
        ("robot.trunk_com_y", float(trunk.com[1]), "m", -0.1, 0.1, "trunk CoM y in the trunk frame"),
        ("robot.trunk_com_z", float(trunk.com[2]), "m", -0.1, 0.1, "trunk CoM z in the trunk frame"),
        ("robot.trunk_inertia_scale", 1.0, "-", 0.5, 2.0, "factor on the trunk's inertia tensor about its CoM"),
        ("robot.hip_mass_scale", 1.0, "-", 0.5, 2.0, "factor on every hip assembly's mass and inertia"),
        ("robot.upper_leg_mass_scale", 1.0, "-", 0.5, 2.0, "factor on every upper leg's mass and inertia"),
        ("robot.lower_leg_mass_scale", 1.0, "-", 0.5, 2.0, "factor on every lower leg's mass and inertia"),
        ("robot.lower_leg_length", float(robot.legs[0].foot_offset[0]), "m", 0.30, 0.40,
         "knee (KFE) to foot centre [URDF HEAD 0.341 m; 2017 with foot sensors: 0.346 m]"),
        ("robot.payload_mass", 0.0, "kg", 0.0, 40.0, "a point mass rigidly fixed to the trunk"),
        ("robot.payload_x", 0.0, "m", -0.5, 0.5, "payload position x in the trunk frame"),
        ("robot.payload_y", 0.0, "m", -0.17, 0.17, "payload position y in the trunk frame"),
        ("robot.payload_z", 0.0, "m", -0.09, 0.3, "payload position z in the trunk frame"),
        ("ground.contact_stiffness", contact.stiffness, "N/m", 1.0e3, 1.0e7, "normal contact stiffness per foot"),
        ("ground.contact_damping", contact.damping, "N s/m", 0.0, 1.0e5, "normal contact damping per foot"),
        ("ground.friction", contact.friction, "-", 0.05, 2.0, "Coulomb friction coefficient mu"),
        ("ground.unevenness", 0.0, "m", 0.0, 0.05,
         "floor unevenness: square plates at independent uniform heights in [-a, +a] around the floor"),
        ("ground.patch_size", 0.3, "m", 0.05, 2.0, "side of one plate of the uneven floor"),
    ]
    for name, nominal, unit, low, high, what in _ACTUATOR_PARAMETERS:
        rows.append((f"actuators.{name}", nominal, unit, low, high, what + ", every joint"))
        for kind in ACTUATOR_KINDS:
            rows.append((f"actuators.{kind}.{name}", nominal, unit, low, high,
                         what + f", {kind.upper()} joints (over the robot-wide value)"))
        for joint in ACTUATOR_JOINTS:
            rows.append((f"actuators.{joint}.{name}", nominal, unit, low, high,
                         what + f", the {joint.upper()} joint only (over its kind's value)"))
    rows += [
        ("sensing.encoder_resolution", 0.0, "rad", 0.0, 0.01, "joint-angle quantisation step (0: continuous)"),
        ("sensing.encoder_noise", 0.0, "rad", 0.0, 0.01, "joint-angle white noise, standard deviation"),
        ("sensing.encoder_bias", 0.0, "rad", -0.05, 0.05, "joint-angle offset (a calibration error), every joint"),
        ("sensing.joint_velocity_noise", 0.0, "rad/s", 0.0, 2.0, "joint-velocity white noise, standard deviation"),
        ("sensing.torque_noise", 0.0, "N m", 0.0, 20.0, "joint-torque (load cell) white noise, standard deviation"),
        ("sensing.imu_orientation_noise", 0.0, "rad", 0.0, 0.05, "roll and pitch white noise, standard deviation"),
        ("sensing.imu_orientation_bias", 0.0, "rad", -0.1, 0.1, "roll and pitch offset (a mounting error)"),
        ("sensing.imu_orientation_drift", 0.0, "rad/sqrt(s)", 0.0, 0.01,
         "roll and pitch random walk (the attitude estimate's drift), per sqrt(s)"),
        ("sensing.imu_gyro_noise", 0.0, "rad/s", 0.0, 0.5, "angular-rate white noise, standard deviation"),
        ("sensing.imu_gyro_bias", 0.0, "rad/s", -0.1, 0.1, "angular-rate offset, every axis"),
        ("sensing.latency", 0.0, "s", 0.0, 0.05,
         "feedback latency: the controller sees the state this long ago (a multiple of the 1 ms actuator step)"),
        ("can.latency", 0.0, "s", 0.0, 0.02,
         "rehearsal CAN path: extra delay of setpoints to the boards and of feedback to the PC (1 ms steps)"),
        ("can.jitter", 0.0, "s", 0.0, 0.01,
         "rehearsal CAN path: uniform extra delay in [0, jitter] per frame, in 1 ms steps (order kept)"),
    ]
    return {key: Parameter(key, float(nominal), unit, float(low), float(high), what,
                           ACTUATOR_STEP if key in _DELAYS else 0.0)
            for key, nominal, unit, low, high, what in rows}


def parameters() -> dict[str, dict]:
    """Every dotted key with its nominal value, unit, allowed range and description."""
    return {key: p.as_dict() for key, p in _table().items()}


def parameter(key: str) -> Parameter:
    table = _table()
    if key not in table:
        close = difflib.get_close_matches(key, table, n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise ValueError(f"unknown key {key!r}{hint}; known keys: {', '.join(table)}")
    return table[key]


@dataclass(frozen=True)
class Plant:
    """A plant variant: the parameters it sets (dotted keys), the rest nominal. Build with :func:`load_plant`."""
    name: str
    values: Mapping[str, float]
    description: str = ""
    source: str = ""

    def __post_init__(self):
        try:
            checked = {key: parameter(key).check(value) for key, value in dict(self.values).items()}
        except ValueError as exc:
            raise ValueError(f"plant {self.name!r}: {exc}") from None
        object.__setattr__(self, "values", MappingProxyType(dict(sorted(checked.items()))))

    def __hash__(self):
        return hash((self.name, tuple(self.values.items())))

    def __eq__(self, other):
        return isinstance(other, Plant) and (self.name, dict(self.values)) == (other.name, dict(other.values))

    def __reduce__(self):          # picklable for worker processes (a mappingproxy is not)
        return (Plant, (self.name, dict(self.values), self.description, self.source))

    def get(self, key: str) -> float:
        """The value of ``key``: set by this plant, else nominal. Per-joint actuator keys fall back on their
        kind's, per-kind ones on the robot-wide one (``actuators.lf_hfe.supply_pressure`` ->
        ``actuators.hfe.supply_pressure`` -> ``actuators.supply_pressure``)."""
        parameter(key)
        if key in self.values:
            return self.values[key]
        parts = key.split(".")
        if len(parts) == 3 and parts[0] == "actuators":
            if parts[1] in ACTUATOR_JOINTS:
                return self.get(f"actuators.{parts[1].split('_')[1]}.{parts[2]}")
            return self.get(f"actuators.{parts[2]}")
        return _table()[key].nominal

    def sets(self, prefix: str) -> bool:
        """Whether the plant sets any key starting with ``prefix`` to a non-nominal value."""
        table = _table()
        return any(k.startswith(prefix) and v != table[k].nominal for k, v in self.values.items())

    @property
    def is_random(self) -> bool:
        """True when the plant draws from the run's seed (uneven plates, sensor noise or drift, CAN jitter):
        then one run, even on flat ground, is one draw of it."""
        return any(self.get(key) > 0 for key in _RANDOM)

    @property
    def is_nominal(self) -> bool:
        """True when the plant changes nothing (every value it sets is the nominal one)."""
        table = _table()
        return all(v == table[k].nominal for k, v in self.values.items())

    def with_overrides(self, overrides: Mapping[str, float], name: str | None = None) -> "Plant":
        """This plant with more values (dotted keys; checked like a file's)."""
        values = {**self.values, **dict(overrides)}
        label = ", ".join(f"{k}={v!r}" for k, v in overrides.items())
        return Plant(name or f"{self.name} + {label}", values, self.description, self.source)

    def to_dict(self) -> dict:
        """JSON-able record of the plant (what a run records)."""
        return {"name": self.name, "description": self.description, "source": self.source,
                "nominal": self.is_nominal, "values": dict(self.values)}


NOMINAL = Plant("nominal", {}, "the model itself: nothing perturbed")


def _flatten(data: Mapping, where: str, prefix: str = "") -> dict[str, float]:
    out = {}
    for key, value in data.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(_flatten(value, where, dotted + "."))
        else:
            out[dotted] = value
    return out


def plant_from_dict(data: Mapping, name: str = "custom", where: str = "plant") -> Plant:
    """A plant from nested tables (``{"robot": {"payload_mass": 5}}``) or dotted keys, plus the
    optional ``name``, ``description`` and ``source``; or a run's record of one (:meth:`Plant.to_dict`)."""
    data = dict(data)
    if isinstance(data.get("values"), Mapping):         # a run's record (Plant.to_dict()) loads back
        data = {**{k: data[k] for k in _META if k in data}, **data["values"]}
    meta = {k: data.pop(k) for k in _META if k in data}
    for k, v in meta.items():
        if not isinstance(v, str):
            raise ValueError(f"{where}: {k} = {v!r} must be a string")
    try:
        return Plant(meta.get("name", name), _flatten(data, where), meta.get("description", ""),
                     meta.get("source", ""))
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


def load_plant(plant=None) -> Plant:
    """A :class:`Plant` from a shipped name, a ``.toml`` path, a dict, a Plant, or None (``nominal``)."""
    if plant is None:
        return NOMINAL
    if isinstance(plant, Plant):
        return plant
    if isinstance(plant, Mapping):
        return plant_from_dict(plant)
    if isinstance(plant, (str, Path)):
        path = Path(plant)
        if str(plant) in SHIPPED:
            path = PLANT_DIR / f"{plant}.toml"
        elif path.suffix != ".toml" or not path.is_file():
            raise ValueError(f"plant {str(plant)!r} not found; shipped plants: {', '.join(SHIPPED)}, or give a "
                             "path to a plant .toml file (docs/plants.md)")
        try:
            data = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"plant file {path}: not valid TOML ({exc})") from None
        return plant_from_dict(data, name=path.stem, where=f"plant file {path}")
    raise ValueError(f"plant = {plant!r}: give a shipped name ({', '.join(SHIPPED)}), a .toml path, a dict, "
                     "a Plant or None (nominal)")

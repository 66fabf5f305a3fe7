"""Scenarios (TOML, validated before anything runs) and learning-variable files.

A scenario names the terrain and its seed, the desired speed, the duration, the actuator set, the
controller rate, the learning-variable values (``"baseline"``, or a params file) and the multibody
settings. Shipped: the seed's five, ``flat-0.2``, ``flat-0.5``, ``flat-0.8`` (7 s) and
``cobblestones-0.3``, ``cobblestones-0.5`` (15 s), and two faster trots, ``flat-1.0`` (7.4 s) and
``flat-1.5`` (8.4 s); ``hyq_cosim/cosim/scenarios/*.toml``.

A params file is TOML with a ``[params]`` table of learning-variable names and values (unlisted ones take
the controller's defaults); ``python -m hyq_cosim.learn`` writes one, ``simulate --params`` reads it.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from actuators.sets import available_sets
from controllers.rcf import LEARNING_VARIABLES, params_from_dict, params_to_dict

from hyq_cosim.multibody.config import ModelConfig

SCENARIO_DIR = Path(__file__).parent / "scenarios"


def available_scenarios() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


@dataclass(frozen=True)
class Scenario:
    name: str
    desired_speed: float
    duration: float
    actuators: str
    controller_rate: float
    discard_time: float
    baseline: np.ndarray = field(repr=False, compare=False)
    params: np.ndarray = field(repr=False, compare=False)
    model: ModelConfig = field(default_factory=ModelConfig)
    source: str = ""
    # the simulated robot's deviations from the model (hyq_cosim.plants); None: nominal. Not part of the
    # scenario's record (scenario_dict): a run records its plant beside it
    plant: object = field(default=None, compare=False)

    @property
    def controller_period(self) -> float:
        return 1.0 / self.controller_rate

    def with_overrides(self, duration: float | None = None, actuators: str | None = None,
                       params: np.ndarray | None = None, seed: int | None = None) -> "Scenario":
        s = self
        if duration is not None:
            _check_positive("duration", duration, "s")
            s = replace(s, duration=float(duration))
        if actuators is not None:
            _check_actuators(actuators)
            s = replace(s, actuators=actuators)
        if params is not None:
            params = np.asarray(params, float)
            if params.shape != (len(LEARNING_VARIABLES),):       # a short vector would fail deep in the run
                raise ValueError(f"params: a vector of {len(LEARNING_VARIABLES)} learning variables "
                                 f"({', '.join(v.name for v in LEARNING_VARIABLES)}), got shape {params.shape}")
            s = replace(s, params=params)
        if seed is not None:
            s = replace(s, model=replace(s.model, terrain=replace(s.model.terrain, seed=int(seed))))
        return s


def _check_positive(name, value, unit):
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"scenario.{name} = {value!r} must be a number > 0 [{unit}]")


def _check_actuators(name: str) -> None:
    if name not in available_sets() and not Path(name).suffix == ".toml":
        raise ValueError(f"scenario.actuators = {name!r}: use one of {', '.join(available_sets())} "
                         "or a path to an actuator-set .toml file")
    if Path(name).suffix == ".toml" and not Path(name).exists():
        raise ValueError(f"scenario.actuators = {name!r}: file not found")


def read_toml(path: str | Path, what: str) -> dict:
    """A TOML file as a dict; a missing or malformed file is a ValueError naming ``what`` and the path."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except (FileNotFoundError, IsADirectoryError):
        raise ValueError(f"{what} {path}: not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{what} {path}: not valid TOML ({exc})") from None


def load_params(path: str | Path, base: np.ndarray | None = None) -> np.ndarray:
    """Learning variables from a params file (``[params]`` table); unknown names are an error.

    Variables the file does not set come from ``base`` (give the scenario's baseline: a file that tunes
    only the gait keeps the scenario's gains), else from the controller's defaults."""
    path = Path(path)
    data = read_toml(path, "params file")
    if "params" not in data:
        raise ValueError(f"params file {path}: needs a [params] table of learning variables")
    return params_with(data["params"], base, f"params file {path}")


def params_with(values: dict, base: np.ndarray | None, where: str) -> np.ndarray:
    """``base`` with the named learning variables replaced; names and types checked (errors say where)."""
    for name, x in values.items():
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise ValueError(f"{where}: {name} = {x!r} must be a finite number")
    try:
        return params_from_dict(values, base)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None


def write_params(path: str | Path, params, comment: str = "") -> None:
    lines = [f"# {line}" for line in comment.splitlines()] + ["[params]"]
    for v, x in zip(LEARNING_VARIABLES, params):
        lines.append(f"{v.name} = {float(x)!r}   # {v.unit}, admissible [{v.lower:g}, {v.upper:g}]")
    Path(path).write_text("\n".join(lines) + "\n")


def load_scenario(name_or_path: str | Path) -> Scenario:
    path = Path(name_or_path)
    if str(name_or_path) in available_scenarios():
        path = SCENARIO_DIR / f"{name_or_path}.toml"
    if path.suffix != ".toml" or not path.exists():
        raise ValueError(f"scenario {name_or_path!r} not found; shipped: {', '.join(available_scenarios())}, "
                         "or give a path to a .toml file")
    data = read_toml(path, "scenario")
    unknown = set(data) - {"scenario", "baseline", "model"}
    if unknown:
        raise ValueError(f"scenario {path}: unknown table(s) {sorted(unknown)}; allowed: scenario, baseline, model")
    sc = dict(data.get("scenario", {}))
    known = {"name", "desired_speed", "duration", "actuators", "controller_rate", "discard_time", "params"}
    if set(sc) - known:
        raise ValueError(f"scenario {path}: unknown key(s) {sorted(set(sc) - known)}; allowed: {sorted(known)}")
    for key in ("desired_speed", "duration"):
        if key not in sc:
            raise ValueError(f"scenario {path}: [scenario] needs {key}")
    _check_positive("desired_speed", sc["desired_speed"], "m/s")
    _check_positive("duration", sc["duration"], "s")
    rate = sc.get("controller_rate", 250.0)
    _check_positive("controller_rate", rate, "Hz")
    ratio = 1000.0 / rate
    if rate > 1000.0 or abs(ratio - round(ratio)) > 1e-9:
        raise ValueError(f"scenario.controller_rate = {rate} Hz must divide 1000 Hz (1000, 500, 250, 200, ...)")
    discard = sc.get("discard_time", 2.0)
    if not (0 <= discard < sc["duration"]):
        raise ValueError(f"scenario.discard_time = {discard} s must be in [0, duration)")
    actuators = sc.get("actuators", "hydraulic")
    _check_actuators(actuators)
    baseline = params_with(data.get("baseline", {}), None, f"scenario {path} [baseline]")
    params_spec = sc.get("params", "baseline")
    params = baseline if params_spec == "baseline" else load_params(
        (path.parent / params_spec) if not Path(params_spec).is_absolute() else params_spec, base=baseline)
    model = ModelConfig.from_dict(data.get("model", {}))
    return Scenario(sc.get("name", path.stem), float(sc["desired_speed"]), float(sc["duration"]), actuators,
                    float(rate), float(discard), baseline, params, model, str(path))


def scenario_dict(s: Scenario) -> dict:
    """The resolved scenario as plain data (for run directories)."""
    return {"name": s.name, "desired_speed": s.desired_speed, "duration": s.duration, "actuators": s.actuators,
            "controller_rate": s.controller_rate, "discard_time": s.discard_time, "source": s.source,
            "params": params_to_dict(s.params), "baseline": params_to_dict(s.baseline),
            "model": dataclasses.asdict(s.model)}


def scenario_from_dict(d: dict) -> Scenario:
    """The inverse of :func:`scenario_dict` (a run directory's scenario, without its source file)."""
    try:
        baseline = params_with(d["baseline"], None, "scenario baseline")
        params = params_with(d["params"], baseline, "scenario params")
        model = ModelConfig.from_dict(d["model"])
        return Scenario(str(d["name"]), float(d["desired_speed"]), float(d["duration"]), str(d["actuators"]),
                        float(d["controller_rate"]), float(d["discard_time"]), baseline, params, model,
                        str(d.get("source", "")))
    except (KeyError, TypeError) as exc:
        raise ValueError(f"scenario record incomplete or malformed ({type(exc).__name__}: {exc})") from None


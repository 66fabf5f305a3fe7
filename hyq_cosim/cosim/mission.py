"""Missions (issue 25): a speed command over ground that changes along the walkway, as data.

A mission file (``missions/NAME.toml`` beside this module, package data; or a path) names the scenario
whose robot, actuators and controller rate it uses, the trot's length, the speed profile, and where along
the walkway the stones lie (flat ground before and after them)::

    [mission]
    name = "mission-1"
    scenario = "cobblestones-0.5"
    duration = 44.0
    profile = [[0.0, 0.2], [12.0, 1.0], [26.0, 0.5]]   # from t [s] on, the target speed [m/s]
    stones_x = [3.0, 16.0]                             # [m]
    seed = 0

:func:`hyq_cosim.trials.mission.run_mission` trots it through a policy library.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from hyq_cosim.cosim.scenario import Scenario, load_scenario, read_toml

MISSION_DIR = Path(__file__).parent / "missions"
KEYS = {"name", "scenario", "duration", "profile", "stones_x", "seed"}
# a foot stands up to this far [m] ahead of or behind the trunk's CoM (hips at +-0.37 m, half a step):
# closer to a field's edge the feet straddle it, and the ground's class there is neither
STRADDLE = 0.5


def available_missions() -> list[str]:
    return sorted(p.stem for p in MISSION_DIR.glob("*.toml"))


@dataclass(frozen=True)
class Mission:
    name: str
    scenario: Scenario                          # its terrain: the stones across ``stones_x`` only
    profile: tuple[tuple[float, float], ...]    # (from t [s], target speed [m/s])
    duration: float                             # [s]
    stones_x: tuple[float, float]               # [m]
    source: str = ""

    def ground_truth(self, x) -> np.ndarray:
        """The terrain class under the feet with the trunk's CoM at ``x`` [m] (array): ``cobblestones``
        with every foot on the field, ``flat`` with none, ``""`` where they straddle an edge."""
        x = np.asarray(x, float)
        a, b = self.stones_x
        on = (x >= a + STRADDLE) & (x <= b - STRADDLE)
        off = (x <= a - STRADDLE) | (x >= b + STRADDLE)
        return np.where(on, "cobblestones", np.where(off, "flat", ""))


def is_mission(name_or_path) -> bool:
    """A shipped mission's name, or a .toml file with a [mission] table."""
    if str(name_or_path) in available_missions():
        return True
    path = Path(str(name_or_path))
    if path.suffix != ".toml" or not path.is_file():
        return False
    try:
        return "mission" in read_toml(path, "mission")
    except ValueError:
        return False


def load_mission(name_or_path) -> Mission:
    """A mission by name (:func:`available_missions`) or path; every key checked, with what is allowed."""
    from hyq_cosim.trials.command import check_profile, shortest_command_trot
    path = MISSION_DIR / f"{name_or_path}.toml" if str(name_or_path) in available_missions() else Path(name_or_path)
    if path.suffix != ".toml" or not path.is_file():
        raise ValueError(f"mission {name_or_path!r} not found; shipped: {', '.join(available_missions())}, or give a "
                         "path to a .toml file with a [mission] table")
    data = read_toml(path, "mission")
    if set(data) != {"mission"}:
        raise ValueError(f"mission {path}: one [mission] table expected, found {sorted(data) or 'none'}")
    m = data["mission"]
    unknown, missing = set(m) - KEYS, KEYS - {"seed"} - set(m)
    if unknown or missing:
        raise ValueError(f"mission {path}: " + "; ".join(
            ([f"unknown key(s) {sorted(unknown)}"] if unknown else []) + ([f"missing {sorted(missing)}"] if missing else []))
            + f" (keys: {', '.join(sorted(KEYS))})")
    scenario = load_scenario(m["scenario"])
    if not scenario.model.terrain.stochastic:
        raise ValueError(f"mission {path}: scenario = {m['scenario']!r} has no stones; give a cobblestones scenario "
                         "(its stones go across stones_x)")
    duration = m["duration"]
    if isinstance(duration, bool) or not isinstance(duration, (int, float)) or not (0 < duration < math.inf):
        raise ValueError(f"mission {path}: duration = {duration!r} must be a positive number of seconds")
    profile = tuple(check_profile(m["profile"]))
    shortest = shortest_command_trot(profile)
    if duration < shortest:          # else refused only once the trot's directory is made
        raise ValueError(f"mission {path}: duration = {duration:g} s: a command trot needs at least {shortest:.1f} s "
                         "(the start-up ramp, 2 s to settle, a second of steady trot)")
    if profile[-1][0] >= duration:
        raise ValueError(f"mission {path}: the profile's last target starts at {profile[-1][0]:g} s, after the "
                         f"mission's {duration:g} s")
    try:
        stones = tuple(float(v) for v in m["stones_x"])
    except (TypeError, ValueError):
        stones = ()
    if len(stones) != 2 or not stones[0] < stones[1]:
        raise ValueError(f"mission {path}: stones_x = {m['stones_x']!r}: give [from, to] in m with from < to")
    if stones[0] < STRADDLE:         # the trot starts at x = 0 on the flat policy
        raise ValueError(f"mission {path}: stones_x = {m['stones_x']!r}: a mission starts on flat ground at x = 0; "
                         f"begin the stones at {STRADDLE:g} m or later")
    name = str(m["name"])
    if not name or Path(name).name != name or name.startswith("."):
        raise ValueError(f"mission {path}: name = {name!r}: a plain name (it names the run directory), e.g. mission-2")
    seed = m.get("seed", scenario.model.terrain.seed)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"mission {path}: seed = {seed!r} must be an integer >= 0")
    terrain = replace(scenario.model.terrain, seed=seed, stones_x=stones)
    scenario = replace(scenario, name=name, model=replace(scenario.model, terrain=terrain))
    return Mission(name, scenario, profile, float(duration), stones, str(path))

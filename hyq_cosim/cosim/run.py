"""One co-simulated run of a scenario: :func:`simulate`, the library's main call, and its result.

Modelled on FMPy's ``simulate_fmu``: one call with typed keywords, a result object::

    import hyq_cosim
    result = hyq_cosim.simulate("flat-0.5", duration=3.0)
    result.status, result.summary["cot_mech"], result.recording["q"]
    result.write("runs/flat", animation=False)      # summary.json + figures
"""
from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from controllers.rcf import LEARNING_VARIABLES, Params, params_to_dict

from hyq_cosim.cosim.master import CoSimulation, Recorder
from hyq_cosim.cosim.metrics import run_metrics
from hyq_cosim.cosim.scenario import Scenario, load_params, load_scenario, params_with, scenario_dict
from hyq_cosim.processes import refuse_in_worker_bootstrap
from hyq_cosim.rundir import claim_run_dir, write_json
from hyq_cosim.robot.spec import RunStatus

log = logging.getLogger(__name__)

STEP_FREQUENCY = Params.index("step_frequency")


@dataclass
class SimulationResult:
    """What :func:`simulate` returns: the status (and why), the metrics, the recording."""
    status: RunStatus
    cause: str
    summary: dict
    recording: Recorder = field(repr=False)
    scenario: Scenario = field(repr=False)
    simulation: CoSimulation = field(repr=False)     # closed; kept for the robot, terrain and rates

    @property
    def ok(self) -> bool:
        return self.status is RunStatus.OK

    def figures(self, out: str | Path) -> list[Path]:
        """Trunk speed, footfall, joint torques, chamber pressures, foot trajectories (PNG) into ``out``."""
        from hyq_cosim.figures.cosim import run_figures
        if not self.recording.size:
            log.warning("no figures: the run ended before its first step (%s)", self.cause)
            return []
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        return run_figures(self.recording, self.simulation, self.summary, out)

    def animation(self, out: str | Path, seconds: float | None = 4.0) -> Path | None:
        """A side-view stick-figure GIF of the last ``seconds`` (rendered without a display)."""
        from hyq_cosim.figures.cosim import animation
        if not self.recording.size:
            return None
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        return animation(self.recording, self.simulation, out, seconds=seconds)

    def rerun(self, out: str | Path) -> Path | None:
        """``run.rrd`` in ``out``: the run as a Rerun recording (needs the ``viewer`` extra; docs/viewer.md)."""
        from hyq_cosim.figures.rrd import write_run_recording
        if not self.recording.size:
            log.warning("no run.rrd: the run ended before its first step (%s)", self.cause)
            return None
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        return write_run_recording(self.recording, self.simulation, self.summary, out / "run.rrd")

    def write(self, out: str | Path, figures: bool = True, animation: bool = True, rerun: bool = False) -> list[Path]:
        """``summary.json`` (strict JSON, with the resolved scenario), figures, the animation and, with
        ``rerun``, the Rerun recording ``run.rrd`` into ``out``: a new directory or one a simulation wrote
        (never a learning's or a trial's). Without the ``viewer`` extra ``rerun=True`` raises
        :class:`~hyq_cosim.figures.rrd.ViewerExtraMissing` before anything is written."""
        if rerun:
            from hyq_cosim.figures.rrd import require_rerun
            require_rerun()
        out = claim_run_dir(out, "simulate")
        summary = {**self.summary, "scenario_config": scenario_dict(self.scenario)}
        write_json(out / "summary.json", summary)
        paths = [out / "summary.json"]
        if figures:
            paths += self.figures(out)
        if animation:
            gif = self.animation(out)
            paths += [gif] if gif else []
        if rerun:
            rrd = self.rerun(out)
            paths += [rrd] if rrd else []
        return paths


def check_covers_discard(scenario: Scenario) -> None:
    """The run must last longer than the scenario's discarded acceleration phase, or every metric is
    empty (NaN): refused before the run."""
    if scenario.duration <= scenario.discard_time:
        raise ValueError(f"duration {scenario.duration:g} s: the metrics of {scenario.name} start after its "
                         f"{scenario.discard_time:g} s acceleration phase; give a duration above "
                         f"{scenario.discard_time:g} s (e.g. {scenario.discard_time + 2:g})")


def resolve_params(scenario: Scenario, params) -> np.ndarray:
    """``params`` as the full learning-variable vector: None (the scenario's), a params-file path, a dict of
    names (the rest from the scenario's baseline) or a full vector."""
    if params is None:
        return scenario.params
    if isinstance(params, (str, Path)):
        return load_params(params_file(params), base=scenario.baseline)
    if isinstance(params, dict):
        return params_with(params, scenario.baseline, "params")
    p = np.asarray(params, float)
    if p.shape != (len(LEARNING_VARIABLES),):
        raise ValueError(f"params: a vector of {len(LEARNING_VARIABLES)} learning variables "
                         f"({', '.join(v.name for v in LEARNING_VARIABLES)}), got shape {p.shape}")
    return p


def params_file(path: str | Path) -> Path:
    """A params file, or a learning run's directory (its ``learned_params.toml``). A learning that
    failed (every rollout an error: its summary says ``status: failed``) learned nothing: refused."""
    path = Path(path)
    run_dir = path if path.is_dir() else path.parent
    if path.is_dir():
        path = path / "learned_params.toml"
        if not path.is_file():
            raise ValueError(f"params = {run_dir}: a directory without learned_params.toml; give a finished "
                             "learning run's directory or a params .toml")
    summary = run_dir / "summary.json"
    if path.name == "learned_params.toml" and summary.is_file():
        try:
            failed = json.loads(summary.read_text()).get("status") == "failed"
        except (OSError, ValueError, AttributeError):
            failed = False
        if failed:
            raise ValueError(f"params = {path}: the learning in {run_dir} failed (summary.json: status failed), "
                             "so these are not learned values; fix the cause and learn again")
    return path


def params_scenario(params) -> Scenario | None:
    """The scenario a learning's ``learned_params.toml`` (or its run directory) was learned on, from the
    run directory's record: a learning's ``config.json`` holds the scenario as it ran (a copy-and-edit
    of a shipped scenario, an actuator set, a library's derived context included); an on-robot
    learning's ``summary.json`` holds it too (``scenario_record``; before that, only a shipped
    scenario's name). None for a params file that is not a run's own, or a directory with neither
    record. A record that exists but cannot be read, or names a scenario it does not hold, is a
    ``ValueError`` (give the scenario), never a silent default."""
    if not isinstance(params, (str, Path)):
        return None
    path = Path(params)
    run_dir = path if path.is_dir() else path.parent
    if not path.is_dir() and path.name != "learned_params.toml":
        return None
    from hyq_cosim.cosim.scenario import available_scenarios, scenario_from_dict
    config, summary = run_dir / "config.json", run_dir / "summary.json"
    if config.is_file():
        try:
            return scenario_from_dict(json.loads(config.read_text())["scenario"])
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            raise ValueError(f"{config}: the learning's record of its scenario cannot be read ({exc}); give "
                             "the scenario (--scenario NAME|FILE)") from None
    if summary.is_file():
        try:
            data = json.loads(summary.read_text())
            name, record = data.get("scenario"), data.get("scenario_record")
            if record is not None:                  # an on-robot learning's scenario as it ran
                return scenario_from_dict(record)
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            raise ValueError(f"{summary}: its record of the scenario cannot be read ({exc}); give the scenario "
                             "(--scenario NAME|FILE)") from None
        if name is None:
            return None
        if isinstance(name, str) and name in available_scenarios():
            return load_scenario(name)
        raise ValueError(f"{summary}: learned on scenario {name!r}, which is not a shipped one, and the run does "
                         "not record it; give its file (--scenario FILE)")
    return None


def scenario_for_params(scenario, params, default: str = "flat-0.5"):
    """``scenario`` when given; else the one ``params`` were learned on (:func:`params_scenario`), so that a
    learning's params run where they were learned; else ``default``."""
    if scenario is not None:
        return scenario
    learned_on = params_scenario(params)
    return learned_on if learned_on is not None else default


def prepare(scenario: Scenario | str | Path, *, params=None, actuators: str | None = None,
            duration: float | None = None, seed: int | None = None, plant=None) -> Scenario:
    """The scenario with the overrides applied and checked (nothing is simulated yet). ``plant``: a
    shipped plant name, a plant .toml, a dict or a :class:`~hyq_cosim.plants.Plant` (None: the scenario's,
    which is nominal unless an earlier ``prepare`` set one)."""
    from hyq_cosim.cosim.controller import hyq_rcf
    from hyq_cosim.plants import load_plant
    s = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if plant is not None:
        s = dataclasses.replace(s, plant=load_plant(plant))
    if duration is not None and not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration = {duration!r} must be a number of seconds > 0")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
        raise ValueError(f"seed = {seed!r} must be an integer")
    s = s.with_overrides(duration=duration, actuators=actuators, params=resolve_params(s, params), seed=seed)
    hyq_rcf().check_params(s.params)
    return s


def simulate(scenario: Scenario | str | Path, *, params=None, actuators: str | None = None,
             duration: float | None = None, seed: int | None = None, plant=None, record: bool = True,
             stop=None, on_start=None) -> SimulationResult:
    """Co-simulate a scenario (a shipped name, a .toml path or a :class:`Scenario`).

    ``params``: learning variables (see :func:`resolve_params`); ``actuators``: ``hydraulic``, ``ideal`` or
    an actuator-set .toml; ``duration`` [s] and terrain ``seed`` override the scenario's; ``plant``: the
    simulated robot's deviations from the model (a shipped name such as ``"payload-5kg"``, a plant .toml, a
    dict or a Plant; docs/plants.md), which the controller never sees. Bad input raises
    ``ValueError`` before anything runs; what happens during the run is in ``result.status``.
    ``stop(i, rec)`` may end the run early (the learning's early abort); ``on_start(sim)`` sees the
    simulation before it runs.
    """
    refuse_in_worker_bootstrap("hyq_cosim.simulate")
    s = prepare(scenario, params=params, actuators=actuators, duration=duration, seed=seed, plant=plant)
    log.info("simulating %s: %g s, actuators %s, v* = %g m/s", s.name, s.duration, s.actuators, s.desired_speed)
    with CoSimulation(s.params, s.desired_speed, s.model, s.actuators, s.controller_period, plant=s.plant) as sim:
        if on_start is not None:
            on_start(sim)
        t0 = time.perf_counter()
        status, rec = sim.run(s.duration, stop=stop, record=record)
        wall = time.perf_counter() - t0
    sim_time = float(rec["t"][-1]) if rec.size else 0.0
    m = run_metrics(rec, sim.mass, s.desired_speed, s.discard_time, sim.robot.joint_lower, sim.robot.joint_upper,
                    sim.robot.joint_effort, float(s.params[STEP_FREQUENCY]), sim.actuator_step,
                    s.model.gravity, foot_radius=sim.robot.legs[0].foot_radius,
                    ground_height=lambda x, y: sim.model.terrain_max_heights_under(x, y, sim.robot.legs[0].foot_radius),
                    supply_pressure=sim.actuators.supply_pressure)
    total = sum(sim.timing.values()) or 1.0
    summary = {
        "scenario": s.name, "desired_speed_mps": s.desired_speed, "actuators": s.actuators,
        "terrain": s.model.terrain.kind, "terrain_seed": s.model.terrain.seed, "status": status.value,
        "cause": sim.cause, "fell": status.is_robot_failure, "duration_s": sim_time, "wall_s": wall,
        "realtime_factor": sim_time / wall if wall > 0 else math.inf, **m,
        "time_share": {k: v / total for k, v in sim.timing.items()},
        "params": params_to_dict(s.params),
        "plant": sim.plant.to_dict(),
    }
    if sim.plant_unapplied:
        summary["plant_unapplied"] = sim.plant_unapplied
        log.warning("plant %s: actuator set %s has no model for %s; those values were not applied",
                    sim.plant.name, s.actuators, ", ".join(sim.plant_unapplied))
    if status is not RunStatus.OK:
        log.info("%s ended %s: %s", s.name, status.value, sim.cause)
    return SimulationResult(status, sim.cause, summary, rec, s, sim)

"""A policy library: learned policies stored by context, joined by interpolation (issue 25).

The seed's conclusion: "one could benefit from a predefined policy library, where terrain characteristics
are coupled with stored values of the learning variables". A context is a terrain class (``flat``,
``cobblestones``) and a desired speed; the library holds one learning per built context and gives the
policy at any speed between its built ones::

    from hyq_cosim.tuning.library import build_library, PolicyLibrary
    lib = build_library({"flat": [0.2, 0.5, 0.8]}, out="runs/library.json", workers=2)
    params = PolicyLibrary.load("runs/library.json").policy(0.35, "flat")

How the learnings are joined, per terrain class, over speed (:meth:`PolicyLibrary.policy`):

- every learning variable but the step length by a monotone cubic (scipy's PCHIP; linear between two
  speeds): it never overshoots the values at the built speeds, so an interpolated policy stays inside
  the admissible region and between gaits that were learned;
- the step length through the gait's nominal speed ratio r = Ls f / (D v*), which the learner keeps in
  its band (``LearningRun.speed_consistent``): r is interpolated and Ls = r v* D / f at the asked speed,
  so the interpolated trot is commanded at that speed, not at a blend of its neighbours'.

A speed outside the built range is refused (a gait is not extrapolated). The library file is JSON: each
entry's learned variables by name and its provenance (scenario, learning seed, algorithm, run directory,
commit, rollouts, robot time, the learning's own held-out comparison).
"""
from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from controllers.rcf import LEARNING_VARIABLES, Params, RCFSettings
from hyq_cosim.cosim.scenario import Scenario, available_scenarios, load_scenario, params_to_dict, params_with
from hyq_cosim.rundir import write_json
from hyq_cosim.tuning.cluster import probe_scheduler
from hyq_cosim.tuning.run import budget_warnings_once

LIBRARY_FORMAT = "hyq-cosim policy library"
LIBRARY_VERSION = 1
# the scenario a context's is derived from, per terrain class: the seed's scenarios at 0.5 m/s
TERRAIN_BASES = {"flat": "flat-0.5", "cobblestones": "cobblestones-0.5"}
# the default build set: the seed's five scenarios (Heijmink et al. 2017, Table II), two faster trots of
# its future work up to where the hand-tuned trot's rule ends (1.5 m/s), and stones at 1.0 m/s, the speed
# mission-1 walks them at
DEFAULT_CONTEXTS = {"flat": (0.2, 0.5, 0.8, 1.0, 1.5), "cobblestones": (0.3, 0.5, 1.0)}
# [m/s] a context's desired speed: from a slow trot up to what the hand-tuned trot's rule reaches inside the
# admissible region (context_scenario: step length at its 0.30 m bound, frequency at its 3 Hz bound, D 0.6)
SPEED_RANGE = (0.05, 1.5)
DISCARD_AFTER_RAMP = 0.4            # [s] see derived_scenario
STEP_LENGTH = Params.index("step_length")
STEP_FREQUENCY = Params.index("step_frequency")
DUTY_FACTOR = Params.index("duty_factor")


def _check_terrain(terrain: str) -> None:
    if terrain not in TERRAIN_BASES:
        raise ValueError(f"terrain {terrain!r}: a library's terrain class is one of {', '.join(TERRAIN_BASES)}")


def _check_speed(speed, where: str = "speed", grid: bool = True) -> float:
    """A desired speed in range; a context's (``grid``) on a 1 mm/s grid: two contexts closer than that
    would share a name (a run directory). A policy may be asked at any speed in range."""
    if isinstance(speed, bool) or not isinstance(speed, (int, float)) or not math.isfinite(speed) \
            or not SPEED_RANGE[0] <= speed <= SPEED_RANGE[1]:
        raise ValueError(f"{where} = {speed!r}: a desired speed in [{SPEED_RANGE[0]}, {SPEED_RANGE[1]}] m/s")
    if not grid:
        return float(speed)
    if abs(speed - round(speed, 3)) > 1e-9:
        raise ValueError(f"{where} = {speed!r}: give a context's speed to the mm/s (e.g. {round(speed, 3):g})")
    return round(float(speed), 3)


def context_name(terrain: str, speed: float) -> str:
    """``flat-0.35``, ``flat-1.0`` (the shipped scenarios' style: at least one decimal)."""
    text = f"{speed:g}"
    return f"{terrain}-{text if '.' in text else text + '.0'}"


def context_scenario(terrain: str, speed: float) -> Scenario:
    """The scenario of a context: the shipped one where it exists (``flat-0.5``: the same learning as
    ``learn --scenario flat-0.5``), else :func:`derived_scenario`."""
    _check_terrain(terrain)
    speed = _check_speed(speed)
    name = context_name(terrain, speed)
    if name in available_scenarios():
        return load_scenario(name)
    return derived_scenario(terrain, speed)


def derived_scenario(terrain: str, speed: float) -> Scenario:
    """The terrain class's base scenario at desired speed ``speed``, its hand-tuned trot's step length
    v* D / f (the rule every shipped baseline follows: the stance speed Ls f / D equals the desired speed);
    past the step length's bound the step frequency rises instead (f = v* D / Ls). Above 0.8 m/s the
    discarded phase keeps 0.4 s after the RCF's start-up ramp (v* / 0.5 m/s^2, at least 1 s), and on stones
    the field is lengthened where a rollout would walk past it (from 0.8 m/s)."""
    _check_terrain(terrain)
    speed = _check_speed(speed)
    base = load_scenario(TERRAIN_BASES[terrain])
    baseline = base.baseline.copy()
    length_max = LEARNING_VARIABLES[STEP_LENGTH].upper
    length = round(speed * baseline[DUTY_FACTOR] / baseline[STEP_FREQUENCY], 4)
    if length > length_max:
        length = length_max
        baseline[STEP_FREQUENCY] = round(speed * baseline[DUTY_FACTOR] / length, 4)
    baseline[STEP_LENGTH] = length
    name = context_name(terrain, speed)
    # the cost discards the start-up: past the RCF's ramp by at least the shipped scenarios' smallest
    # margin (flat-0.8: 2.0 s after a 1.6 s ramp); the scored time stays the base scenario's
    settings = RCFSettings()
    ramp = max(settings.ramp_min, speed / settings.ramp_accel)
    discard = round(max(base.discard_time, ramp + DISCARD_AFTER_RAMP), 3)
    duration = round(base.duration + (discard - base.discard_time), 3)
    model = base.model
    terrain_cfg = model.terrain
    if terrain_cfg.stochastic:          # the stones as far as a rollout walks (30 % above v*), and 1 m more
        reach = terrain_cfg.x_range[0] + 1.3 * speed * duration + 1.0
        if reach > terrain_cfg.x_range[1]:
            model = replace(model, terrain=replace(terrain_cfg, x_range=(terrain_cfg.x_range[0], round(reach, 1))))
    return replace(base, name=name, desired_speed=speed, baseline=baseline, params=baseline.copy(),
                   discard_time=discard, duration=duration, model=model,
                   source=f"{base.source} at v* = {speed:g} m/s (hyq_cosim.tuning.library.context_scenario)")


@dataclass(frozen=True)
class LibraryEntry:
    """One built context: the learned variables and where they came from."""
    terrain: str
    speed: float
    params: np.ndarray = field(repr=False, compare=False)
    provenance: dict = field(default_factory=dict, repr=False, compare=False)

    def to_dict(self) -> dict:
        return {"terrain": self.terrain, "speed": self.speed, "params": params_to_dict(self.params),
                "provenance": self.provenance}

    @classmethod
    def from_dict(cls, d: dict, where: str) -> "LibraryEntry":
        try:
            terrain, speed = str(d["terrain"]), d["speed"]
            _check_terrain(terrain)
            _check_speed(speed, f"{where} speed")
            params = params_with(d["params"], None, f"{where} params")
        except KeyError as exc:
            raise ValueError(f"{where}: no {exc.args[0]!r}; an entry holds terrain, speed, params, provenance") from None
        except (TypeError, AttributeError):
            raise ValueError(f"{where}: an entry is a table of terrain, speed, params (by name) and provenance") from None
        return cls(terrain, float(speed), params, dict(d.get("provenance", {})))


def nominal_speed_ratio(params: np.ndarray, speed: float) -> float:
    """r = Ls f / (D v*): 1 when the trot's stance speed is the desired speed."""
    p = np.asarray(params, float)
    return float(p[STEP_LENGTH] * p[STEP_FREQUENCY] / (p[DUTY_FACTOR] * speed))


class PolicyLibrary:
    """Learned policies by (terrain class, desired speed); :meth:`policy` interpolates between them."""

    def __init__(self, entries, provenance: dict | None = None):
        self.entries: list[LibraryEntry] = sorted(entries, key=lambda e: (e.terrain, e.speed))
        seen = set()
        for e in self.entries:
            if (e.terrain, e.speed) in seen:
                raise ValueError(f"the library holds {context_name(e.terrain, e.speed)} twice")
            seen.add((e.terrain, e.speed))
        self.provenance = dict(provenance or {})
        self._curves: dict[str, object] = {}

    # ---- file
    @classmethod
    def load(cls, path: str | Path) -> "PolicyLibrary":
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise ValueError(f"policy library {path}: no such file (build one: python -m hyq_cosim.library "
                             "build --out FILE)") from None
        except IsADirectoryError:
            raise ValueError(f"policy library {path}: a directory; give the library's .json file") from None
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"policy library {path}: not valid JSON ({exc})") from None
        if not isinstance(data, dict) or data.get("format") != LIBRARY_FORMAT:
            raise ValueError(f"{path}: not a hyq-cosim policy library (no format {LIBRARY_FORMAT!r})")
        if data.get("version") != LIBRARY_VERSION:
            raise ValueError(f"{path}: policy library version {data.get('version')!r}; this hyq-cosim reads "
                             f"version {LIBRARY_VERSION}")
        if not isinstance(data.get("entries", []), list):
            raise ValueError(f"{path}: entries must be a list of policies")
        entries = [LibraryEntry.from_dict(e, f"{path} entry {i}") for i, e in enumerate(data.get("entries", []))]
        if not entries:
            raise ValueError(f"{path}: the library holds no policy")
        return cls(entries, data.get("provenance"))

    def save(self, path: str | Path) -> Path:
        return write_json(path, {"format": LIBRARY_FORMAT, "version": LIBRARY_VERSION,
                                 "provenance": self.provenance,
                                 "entries": [e.to_dict() for e in self.entries]}, default=float)

    # ---- contexts
    @property
    def terrains(self) -> list[str]:
        return sorted({e.terrain for e in self.entries})

    def speeds(self, terrain: str) -> list[float]:
        return [e.speed for e in self.entries if e.terrain == terrain]

    def entry(self, terrain: str, speed: float) -> LibraryEntry | None:
        return next((e for e in self.entries if e.terrain == terrain and e.speed == speed), None)

    def _curve(self, terrain: str):
        """The terrain class's variables over speed: (speeds, f(speed) -> variables with r for Ls)."""
        if terrain not in self._curves:
            from scipy.interpolate import PchipInterpolator
            rows = [e for e in self.entries if e.terrain == terrain]
            v = np.array([e.speed for e in rows])
            y = np.array([e.params for e in rows], float)
            y[:, STEP_LENGTH] = [nominal_speed_ratio(e.params, e.speed) for e in rows]
            self._curves[terrain] = (v, PchipInterpolator(v, y, axis=0) if len(rows) > 1 else None, y)
        return self._curves[terrain]

    def policy(self, speed: float, terrain: str = "flat") -> np.ndarray:
        """The learning variables at ``speed`` [m/s] on ``terrain``: a built context's own, or joined
        between the two built speeds around it (module docstring). ``ValueError`` outside the built range."""
        _check_terrain(terrain)
        speed = _check_speed(speed, grid=False)
        if terrain not in self.terrains:
            raise ValueError(f"the library holds no policy for {terrain}; it holds {', '.join(self.terrains)}")
        v, curve, y = self._curve(terrain)
        if not v[0] - 1e-9 <= speed <= v[-1] + 1e-9:
            raise ValueError(f"speed {speed:g} m/s on {terrain}: the library covers {v[0]:g} … {v[-1]:g} m/s "
                             f"there (built: {', '.join(f'{s:g}' for s in v)}); build that context "
                             "(python -m hyq_cosim.library build) rather than extrapolate a gait")
        exact = self.entry(terrain, float(speed))
        if exact is not None:
            return exact.params.copy()
        p = np.array(curve(speed) if curve is not None else y[0], float)
        p[STEP_LENGTH] = p[STEP_LENGTH] * speed * p[DUTY_FACTOR] / p[STEP_FREQUENCY]
        lo = np.array([var.lower for var in LEARNING_VARIABLES])
        hi = np.array([var.upper for var in LEARNING_VARIABLES])
        return np.clip(p, lo, hi)

    def __repr__(self) -> str:
        built = "; ".join(f"{t}: {', '.join(context_name(t, s).split('-', 1)[1] for s in self.speeds(t))} m/s"
                          for t in self.terrains)
        return f"PolicyLibrary({built})"


# ---- building ------------------------------------------------------------------------------------

def check_contexts(contexts) -> dict[str, tuple[float, ...]]:
    """``{terrain: speeds}`` checked: known terrain classes, speeds in range, none twice."""
    if not isinstance(contexts, dict) or not contexts:
        raise ValueError(f"contexts = {contexts!r}: give {{terrain: [speeds]}}, e.g. {DEFAULT_CONTEXTS}")
    out = {}
    for terrain, speeds in contexts.items():
        _check_terrain(terrain)
        speeds = [_check_speed(s, f"{terrain} speed") for s in speeds]
        if not speeds:
            raise ValueError(f"terrain {terrain}: no speed given")
        twice = sorted({s for s in speeds if speeds.count(s) > 1})
        if twice:
            raise ValueError(f"terrain {terrain}: speed {', '.join(f'{s:g}' for s in twice)} given twice")
        out[terrain] = tuple(sorted(speeds))
    return out


def runs_dir_for(library_file: str | Path) -> Path:
    """Where a library's learnings go: beside the file, ``<file stem>-runs/<terrain>-<speed>``."""
    path = Path(library_file)
    return path.with_name(f"{path.stem}-runs")


def recorded_options(learn_kwargs: dict) -> dict:
    """The learning options as the library file records them (JSON: paths as text); an option JSON cannot
    hold (a Plant object) is refused before any work, since the file could not say what was learned."""
    out = {}
    for k, v in learn_kwargs.items():
        v = [str(x) if isinstance(x, Path) else x for x in v] if isinstance(v, (list, tuple)) else v
        try:
            json.dumps(v)
        except TypeError:
            raise ValueError(f"{k} = {v!r}: a library records its learning options; give them as data "
                             "(plants as names or plant files, not objects)") from None
        out[k] = v
    return out


def learn_context(terrain: str, speed: float, runs: Path, *, seed: int = 1, workers=None, scheduler=None,
                  progress: bool = True, rollout=None, **learn_kwargs) -> dict:
    """The learning of one context into ``runs/<terrain>-<speed>``: a finished one reused, an interrupted
    one resumed, else started (defaults of :func:`~hyq_cosim.tuning.run.learn` otherwise); its summary.
    A directory there holding a learning with other options is a ``ValueError`` naming them."""
    from hyq_cosim.tuning.evaluate import evaluate_rollout
    from hyq_cosim.tuning.repeat import _check_reused
    from hyq_cosim.tuning.run import CHECKPOINT, learn, resume
    rollout = rollout or evaluate_rollout
    scenario = context_scenario(terrain, speed)
    run_dir = Path(runs) / context_name(terrain, speed)
    _check_reused(run_dir, scenario, {"seed": seed, **learn_kwargs})
    if (run_dir / "summary.json").exists():
        return json.loads((run_dir / "summary.json").read_text())
    if (run_dir / CHECKPOINT).exists():
        return resume(run_dir, workers=workers, scheduler=scheduler, progress=progress, rollout=rollout).summary
    return learn(scenario, seed=seed, workers=workers, scheduler=scheduler, out=run_dir, progress=progress,
                 rollout=rollout, **learn_kwargs).summary


def _entry_from_run(terrain: str, speed: float, run_dir: Path, summary: dict) -> LibraryEntry:
    from hyq_cosim.cosim.run import resolve_params
    params = resolve_params(context_scenario(terrain, speed), run_dir)
    env = summary.get("environment", {})
    keep = ("scenario", "algorithm", "seed", "rollouts", "updates", "converged", "exploration_time_s", "wall_s",
            "baseline_cot", "learned_cot", "baseline_speed_mps", "learned_speed_mps", "cot_improvement",
            "cot_improvement_stderr", "learned_failures", "evaluation_terrain_seeds")
    prov = {k: summary[k] for k in keep if k in summary}
    prov.update(run=str(run_dir), git_commit=env.get("git_commit"))
    return LibraryEntry(terrain, float(speed), params, prov)


@budget_warnings_once()          # every context with one budget: its warning once
def build_library(contexts=None, *, out: str | Path, runs: str | Path | None = None, seed: int = 1,
                  workers: int | None = None, scheduler: str | None = None, progress: bool = True,
                  command: str | None = None, rollout=None, **learn_kwargs) -> PolicyLibrary:
    """Learn every context of ``contexts`` (``{terrain: speeds}``, default :data:`DEFAULT_CONTEXTS`) one
    after another, each on ``workers`` local processes or a Dask ``scheduler``, into ``runs`` (default
    :func:`runs_dir_for`), and write the library to ``out``. Resumable: a context learned by an earlier
    call is reused (with the same options, else a ``ValueError`` before any work), an interrupted one
    resumed. A context whose learned policy falls on one of its held-out terrains is left out (listed in
    the file's ``provenance.excluded``): its neighbours are joined across it. Every other option is
    :func:`~hyq_cosim.tuning.run.learn`'s, the same for every context (``rollout`` replaces the
    co-simulated rollout, for tests)."""
    from hyq_cosim.rundir import RunDirError, check_output_dir, claim_run_dir
    from hyq_cosim.tuning.provenance import environment
    from hyq_cosim.tuning.repeat import _check_reused
    from hyq_cosim.tuning.runner import check_workers
    contexts = check_contexts(DEFAULT_CONTEXTS if contexts is None else contexts)
    check_workers(workers)
    probe_scheduler(scheduler)         # nobody at the address: said before any directory is made
    if "out" in learn_kwargs or "scenario" in learn_kwargs:
        raise ValueError("build_library chooses each context's scenario and run directory (runs=...)")
    options = recorded_options(learn_kwargs)
    out = Path(out)
    if out.suffix != ".json":
        raise ValueError(f"out = {str(out)!r}: the library is a .json file (e.g. runs/library.json)")
    check_output_dir(out.parent)
    if out.exists():                    # only a library is rebuilt in place; any other file is someone's
        try:
            previous = PolicyLibrary.load(out)
        except (OSError, ValueError) as exc:
            raise RunDirError(f"out = {out} exists and is not a policy library ({exc}); give a new .json path") from None
        kept = {(e.terrain, round(e.speed, 6)) for e in previous.entries}
        dropped = sorted(kept - {(t, round(float(v), 6)) for t, speeds in contexts.items() for v in speeds})
        if dropped and progress:
            print(f"library: rebuilding {out} without {', '.join(f'{t} {v:g} m/s' for t, v in dropped)} (not in "
                  "this build's contexts; their learnings stay in the runs directory)", file=sys.stderr)
    runs = Path(runs or runs_dir_for(out))
    todo = [(t, s) for t, speeds in contexts.items() for s in speeds]
    for t, s in todo:         # every context's options (and a reused one's settings) checked before any work
        _check_reused(runs / context_name(t, s), context_scenario(t, s), {"seed": seed, **options})
    runs = claim_run_dir(runs, "library")
    t0 = time.perf_counter()
    entries, excluded, walls = [], [], []
    for k, (terrain, speed) in enumerate(todo, 1):
        if progress:
            print(f"library [{k}/{len(todo)}] {context_name(terrain, speed)}: learning into "
                  f"{runs / context_name(terrain, speed)}", file=sys.stderr, flush=True)
        summary = learn_context(terrain, speed, runs, seed=seed, workers=workers, scheduler=scheduler,
                                progress=progress, rollout=rollout, **options)
        if summary.get("status", "ok") != "ok":
            raise RuntimeError(f"{context_name(terrain, speed)}: the learning failed ({summary.get('cause')}); "
                               f"see {runs / context_name(terrain, speed)}, and delete that directory to "
                               "learn the context again")
        falls = summary.get("learned_failures", 0)
        if falls:           # a policy known to fall is no policy to store: the neighbours are joined instead
            excluded.append({"terrain": terrain, "speed": speed, "run": str(runs / context_name(terrain, speed)),
                             "falls": falls, "terrains": len(summary.get("evaluation_terrain_seeds", []))})
            print(f"library: {context_name(terrain, speed)} left out: its learned policy falls on {falls} of its "
                  f"held-out terrains (learn it with another --seed, or build without it)", file=sys.stderr)
            walls.append(summary.get("wall_s", 0.0))
            continue
        entries.append(_entry_from_run(terrain, speed, runs / context_name(terrain, speed), summary))
        walls.append(summary.get("wall_s", 0.0))
    if not entries:
        raise RuntimeError(f"every learned policy falls on its held-out terrains ({excluded}); nothing to store")
    library = PolicyLibrary(entries, {
        "contexts": {t: list(s) for t, s in contexts.items()}, "seed": seed, "runs": str(runs),
        "learn_options": options, "excluded": excluded,
        "learning_wall_s": sum(walls),
        "wall_s_this_call": time.perf_counter() - t0, "environment": environment(),
        "command": command or f"hyq_cosim.tuning.library.build_library({ {t: list(s) for t, s in contexts.items()} })"})
    library.save(out)
    return library


# ---- checking: the library against a learning at a context it was not built at ---------------------

CHECK_TOLERANCE = 0.05       # issue 25: within 5 % of a learning's CoT at that context, speed within 5 %


@budget_warnings_once()
def check_library(library: PolicyLibrary | str | Path, contexts, *, out: str | Path, seed: int | None = None,
                  evaluation_terrains: int = 0, workers: int | None = None, scheduler: str | None = None,
                  progress: bool = True, command: str | None = None, rollout=None, **learn_kwargs) -> dict:
    """The library's policy at each of ``contexts`` (``{terrain: speeds}``, not built ones) against a
    learning at exactly that context (learned into ``out/<terrain>-<speed>``, resumable, with the library's
    own learning seed and options unless given): both co-simulated on that learning's held-out terrains,
    paired. On stochastic ground ``evaluation_terrains`` > 0 compares them instead on that many further
    terrains (:func:`~hyq_cosim.tuning.run.evaluate_on_terrains`' seeds, the learning's own kept apart),
    with the paired difference's standard error: 5 held-out terrains carry ~8 points of noise on stones.
    A context the library was built at, or cannot give, is refused before any work.
    Writes ``out/check.json``, ``check.md`` and ``check.png`` (CoT over speed: baseline, learnings,
    library) and returns the figures."""
    from hyq_cosim.rundir import claim_run_dir
    from hyq_cosim.tuning.evaluate import evaluate_rollout
    from hyq_cosim.tuning.provenance import environment
    from hyq_cosim.tuning.repeat import _check_reused
    from hyq_cosim.tuning.run import EXTRA_TERRAIN_SEEDS, LearningRun, _scored_rollout, evaluate_on_terrains
    from hyq_cosim.tuning.runner import RolloutRunner, check_workers, local_workers
    rollout = rollout or evaluate_rollout
    lib = library if isinstance(library, PolicyLibrary) else PolicyLibrary.load(library)
    contexts = check_contexts(contexts)
    check_workers(workers)
    options = recorded_options({**lib.provenance.get("learn_options", {}), **learn_kwargs})
    seed = lib.provenance.get("seed", 1) if seed is None else seed
    if isinstance(evaluation_terrains, bool) or not isinstance(evaluation_terrains, int) or evaluation_terrains < 0:
        raise ValueError(f"evaluation_terrains = {evaluation_terrains!r}: need an integer >= 0 (0: the learning's "
                         "own held-out terrains)")
    out = Path(out)
    for terrain, speeds in contexts.items():           # every context checked before any work
        for s in speeds:
            lib.policy(s, terrain)
            if lib.entry(terrain, s) is not None:
                raise ValueError(f"{context_name(terrain, s)} is one of the library's built contexts: check it "
                                 "at a speed it was not built at")
            _check_reused(out / context_name(terrain, s), context_scenario(terrain, s), {"seed": seed, **options})
    probe_scheduler(scheduler)
    out = claim_run_dir(out, "library-check")
    t0 = time.perf_counter()
    rows = []
    for terrain, speeds in contexts.items():
        for speed in speeds:
            name = context_name(terrain, speed)
            if progress:
                print(f"check {name}: the learning at exactly this context, into {out / name}", file=sys.stderr,
                      flush=True)
            summary = learn_context(terrain, speed, out, seed=seed, workers=workers, scheduler=scheduler,
                                    progress=progress, rollout=rollout, **options)
            run = LearningRun.load(out / name)
            scen, seeds = run.heldout_scenario(), list(summary["evaluation_terrain_seeds"])
            # the learning's figures on those terrains: its held-out comparison, or the further terrains'
            learned = {k: summary.get(k) for k in ("learned_cot", "learned_speed_mps", "baseline_cot")}
            learned_per_terrain = None
            if evaluation_terrains and run.stochastic:
                path = out / name / f"evaluation-{EXTRA_TERRAIN_SEEDS}-{evaluation_terrains}.json"
                ev = json.loads(path.read_text()) if path.exists() else evaluate_on_terrains(
                    out / name, terrains=evaluation_terrains, workers=workers, scheduler=scheduler, rollout=rollout)
                seeds = list(ev["terrain_seeds"])
                learned = {k: ev.get(k) for k in learned}
                learned_per_terrain = np.array([t["learned_cot"] for t in ev["per_terrain"]], float)
            policy = lib.policy(speed, terrain)
            with RolloutRunner(_scored_rollout(run.config, rollout), local_workers(workers), scheduler) as runner:
                results = runner.run([(scen, policy, sd, math.inf) for sd in seeds])
            cot = np.array([r["cot_mech"] for r in results], float)
            speed_measured = float(np.mean([r["mean_speed_mps"] for r in results]))
            falls = sum(r["status"] != "ok" for r in results)
            learned_cot = _number(learned["learned_cot"])
            stderr = math.nan
            if learned_per_terrain is not None and len(seeds) > 1:       # paired per terrain
                per = cot / learned_per_terrain - 1
                stderr = float(np.std(per, ddof=1) / math.sqrt(len(per)))
            rows.append({
                "terrain": terrain, "speed": speed, "terrain_seeds": seeds, "run": str(out / name),
                "library_params": params_to_dict(policy), "library_cot": float(cot.mean()),
                "library_cot_per_terrain": cot.tolist(), "library_speed_mps": speed_measured,
                "library_statuses": [r["status"] for r in results], "library_falls": falls,
                "learned_cot": learned_cot, "learned_speed_mps": _number(learned["learned_speed_mps"]),
                "baseline_cot": _number(learned["baseline_cot"]), "learned_converged": bool(summary["converged"]),
                "learned_rollouts": summary["rollouts"],
                "terrains": "evaluation" if learned_per_terrain is not None else "held-out",
                "cot_vs_learned": float(cot.mean() / learned_cot - 1), "cot_vs_learned_stderr": stderr,
                "speed_error": float(speed_measured / speed - 1),
            })
            r = rows[-1]
            r["within_tolerance"] = bool(falls == 0 and r["cot_vs_learned"] <= CHECK_TOLERANCE
                                         and abs(r["speed_error"]) <= CHECK_TOLERANCE)
    result = {"library": lib.provenance.get("command"), "seed": seed, "learn_options": options,
              "evaluation_terrains": evaluation_terrains, "built": {t: lib.speeds(t) for t in lib.terrains},
              "built_entries": [{"terrain": e.terrain, "speed": e.speed, **{k: e.provenance.get(k) for k in
                                 ("baseline_cot", "learned_cot", "learned_speed_mps")}} for e in lib.entries],
              "tolerance": CHECK_TOLERANCE, "checks": rows, "all_within_tolerance": all(r["within_tolerance"] for r in rows),
              "wall_s_this_call": time.perf_counter() - t0, "environment": environment(),
              "command": command or "hyq_cosim.tuning.library.check_library(...)"}
    write_json(out / "check.json", result, default=float)
    write_check_report(result, out)
    return result


def _number(x) -> float:
    """A summary's figure; NaN where it holds none (strict JSON writes NaN as null)."""
    return math.nan if x is None else float(x)


def _pct(x: float) -> str:
    return f"{100 * x:+.1f} %"


def write_check_report(result: dict, out: Path) -> list[Path]:
    """``check.md`` (a row per checked context) and ``check.png`` (CoT over speed, per terrain class)."""
    from hyq_cosim.figures.canvas import save_figure, subplots
    lines = ["# The policy library between its built contexts", "",
             "Each row: the library's policy at a speed it was not built at, against a learning at exactly that "
             "context; both co-simulated on that learning's held-out terrains (CoT mechanical, mean over them)"
             + (f", on stones on {result['evaluation_terrains']} further terrains instead, with the paired "
                "difference's standard error. " if result.get("evaluation_terrains") else ". ") +
             f"Within tolerance: no fall, CoT at most {100 * result['tolerance']:.0f} % above the learning's (a "
             f"library cheaper than the learning passes), speed within {100 * result['tolerance']:.0f} % of "
             f"the desired. Learning seed {result['seed']}; learning options "
             f"{result['learn_options'] or 'the defaults of learn'}.", "",
             "Built: " + "; ".join(f"{t} at {', '.join(f'{s:g}' for s in v)} m/s" for t, v in result["built"].items())
             + ".", "",
             "| context | library CoT | learned CoT | library vs learned | library speed [m/s] | speed error "
             "| falls | baseline CoT | within tolerance |", "|---|---|---|---|---|---|---|---|---|"]
    for r in result["checks"]:
        se = r.get("cot_vs_learned_stderr", math.nan)
        versus = _pct(r["cot_vs_learned"]) + (f" ± {100 * se:.1f}" if math.isfinite(se) else "")
        lines.append(f"| {r['terrain']} {r['speed']:g} m/s | {r['library_cot']:.4f} | {r['learned_cot']:.4f} | "
                     f"{versus} | {r['library_speed_mps']:.3f} | {_pct(r['speed_error'])} | "
                     f"{r['library_falls']} of {len(r['terrain_seeds'])} | {r['baseline_cot']:.4f} | "
                     f"{'yes' if r['within_tolerance'] else 'no'} |")
    lines += ["", f"Made by `{result['command']}`; this call took {result['wall_s_this_call']:.0f} s of wall time "
              "(a learning finished by an earlier call is reused; its own wall time is in its summary.json)."]
    (out / "check.md").write_text("\n".join(lines) + "\n")
    terrains = sorted({r["terrain"] for r in result["checks"]} | set(result["built"]))
    fig, axes = subplots(1, len(terrains), figsize=(5.5 * len(terrains), 4), squeeze=False)
    for ax, terrain in zip(axes[0], terrains):
        built = sorted((e for e in result["built_entries"] if e["terrain"] == terrain), key=lambda e: e["speed"])
        checks = sorted((r for r in result["checks"] if r["terrain"] == terrain), key=lambda r: r["speed"])
        base = sorted([(e["speed"], e["baseline_cot"]) for e in built if e["baseline_cot"] is not None]
                      + [(r["speed"], r["baseline_cot"]) for r in checks])
        if base:
            ax.plot(*zip(*base), "s--", color="0.5", label="hand-tuned baseline")
        ax.plot([e["speed"] for e in built], [e["learned_cot"] for e in built], "o-", color="C0",
                label="learned: the library's built contexts")
        ax.plot([r["speed"] for r in checks], [r["learned_cot"] for r in checks], "D", color="C2", mfc="none",
                ms=9, label="learned at the checked context")
        ax.plot([r["speed"] for r in checks], [r["library_cot"] for r in checks], "x", color="C3", ms=9, mew=2,
                label="library, interpolated")
        ax.set(title=terrain, xlabel="desired speed [m/s]", ylabel="CoT (mechanical)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    save_figure(fig, out / "check.png", dpi=120)
    return [out / "check.md", out / "check.png"]

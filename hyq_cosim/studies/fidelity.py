"""Actuator fidelity: how much does the actuator model matter for a gait, its cost and its learning?

One study of three parts, all run as study jobs (:mod:`hyq_cosim.studies.jobs`: in parallel, each
recorded in ``out/jobs.jsonl`` as it finishes; run again on the same ``out``, only what is missing runs):

1. **Ladder**: one gait (the scenario's, a params file, or learned on the spot on the scenario's set)
   on every rung of ``fidelity_ladder.toml``, from ideal torque sources to HyQ's full hydraulic chain and
   variants of the full chain (supply pressure, leakage, friction). Per rung: speed, CoT mechanical and
   hydraulic, torque- and foot-tracking error, chamber pressures, valve saturation, status.
2. **Transfer**: learn on set A, evaluate the learned gait on set B, for A, B in ``transfer_sets``: how
   much of the CoT gain learned with cheap actuators survives the full chain, and the wall time of
   learning on each set.
3. **Energy**: learn on the full chain with the cost's r_e from the hydraulic power (supply pressure x
   supply flow) instead of the mechanical Σ|ω τ|; both learned gaits on both CoTs.

The output directory gets ``report.md``, ``results.json`` and the figures; ``learn/`` the learning runs,
``sets/`` the derived actuator sets, ``recordings/`` the torque traces.

    from hyq_cosim.studies.fidelity import run_fidelity
    result = run_fidelity("flat-0.5", duration=5.0, learn_rollouts=40, out="runs/fidelity")
    result.ladder["hydraulic"]["cot_hydraulic"], result.transfer["matrix"]["ideal"]["hydraulic"]
"""
from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from actuators.sets import available_sets, derive_set, load_set_spec
from controllers.rcf import SEED_GROUPS, params_to_dict
from learning.cost import CostWeights

from hyq_cosim.rundir import check_output_dir, claim_run_dir
from hyq_cosim.rundir import dumps as strict_dumps     # results.json: strict JSON, null for NaN
from hyq_cosim.cosim.scenario import Scenario, load_scenario, read_toml
from hyq_cosim.studies.jobs import Job, run_jobs
from hyq_cosim.tuning.cluster import probe_scheduler

log = logging.getLogger(__name__)

LADDER_FILE = Path(__file__).with_name("fidelity_ladder.toml")
RUNG_KINDS = ("ladder", "variant")
TRANSFER_SETS = ("ideal", "hydraulic-first-order-valve", "hydraulic")
FULL_SET = "hydraulic"
BANDWIDTH_FREQS = tuple(range(10, 301, 10))     # Hz: the grid the shipped lags were measured on
TRACE_SIGNALS = ("t", "tau", "tau_ref")
ENERGY_VARIANTS = (("mechanical", f"learn-{FULL_SET}"), ("hydraulic", f"learn-{FULL_SET}-hydraulic-energy"),
                   ("hydraulic-rescaled", f"learn-{FULL_SET}-hydraulic-energy-rescaled"))
# (result key, label, unit, scale from the stored SI value)
METRICS = (("mean_speed_mps", "speed", "m/s", 1.0),
           ("cot_mech", "CoT mechanical", "-", 1.0),
           ("cot_hydraulic", "CoT hydraulic", "-", 1.0),
           ("torque_tracking_rms_Nm", "torque-tracking error (RMS)", "N m", 1.0),
           ("foot_tracking_error_m", "foot-tracking error", "mm", 1e3),
           ("max_chamber_pressure_Pa", "highest chamber pressure", "MPa", 1e-6),
           ("min_chamber_pressure_Pa", "lowest chamber pressure", "MPa", 1e-6),
           ("cavitation_fraction", "cavitating chamber samples", "%", 100.0),
           ("valve_saturation_fraction", "valve saturation", "%", 100.0))


@dataclass(frozen=True)
class Rung:
    """One actuator set of the ladder: a shipped set or path, with optional per-role parameter overrides."""
    name: str
    label: str
    kind: str
    set: str
    parameters: dict = field(default_factory=dict)


def load_ladder(path: str | Path = LADDER_FILE) -> list[Rung]:
    """The rungs of a ladder file (``[[rung]]`` tables: name, label, kind, set, parameters), checked."""
    path = Path(path)
    data = read_toml(path, "ladder file")
    rungs = []
    for k, r in enumerate(data.get("rung", [])):
        where = f"ladder file {path}, rung {k + 1}"
        unknown = set(r) - {"name", "label", "kind", "set", "parameters"}
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}; allowed: name, label, kind, set, parameters")
        for key in ("name", "set"):
            if not isinstance(r.get(key), str) or not r[key]:
                raise ValueError(f"{where}: needs {key} = \"...\"")
        if not all(c.isalnum() or c in "-_" for c in r["name"]):
            raise ValueError(f"{where}: name {r['name']!r} may hold letters, digits, - and _ only (a file name)")
        kind = r.get("kind", "ladder")
        if kind not in RUNG_KINDS:
            raise ValueError(f"{where}: kind = {kind!r}; use one of {', '.join(RUNG_KINDS)}")
        params = r.get("parameters", {})
        if not isinstance(params, dict) or not all(isinstance(v, dict) for v in params.values()):
            raise ValueError(f"{where}: parameters = {{ role = {{ name = value }} }} expected, got {params!r}")
        set_ref = r["set"]
        if set_ref not in available_sets():
            p = Path(set_ref) if Path(set_ref).is_absolute() else path.parent / set_ref
            if p.suffix != ".toml" or not p.exists():
                raise ValueError(f"{where}: set {set_ref!r} is neither a shipped set ({', '.join(available_sets())}) "
                                 "nor an existing .toml file")
            set_ref = str(p.resolve())
        rungs.append(Rung(r["name"], r.get("label", r["name"]), kind, set_ref, params))
    if not rungs:
        raise ValueError(f"ladder file {path}: needs at least one [[rung]]")
    names = [r.name for r in rungs]
    if len(set(names)) != len(names):
        raise ValueError(f"ladder file {path}: rung names must be unique ({names})")
    return rungs


def measure_bandwidths(set_name: str = FULL_SET, freqs=BANDWIDTH_FREQS) -> dict[str, float]:
    """-3 dB torque bandwidth [Hz] of every joint of an actuator set, blocked at HyQ's home pose
    (:func:`actuators.bandwidth.frequency_response`: a 20 N m sine at each of ``freqs``)."""
    from actuators.bandwidth import bandwidth_hz, frequency_response
    from hyq_cosim.cosim.master import joint_infos
    from hyq_cosim.robot.description import HOME_POSE, load_hyq
    joints = joint_infos(load_hyq())
    f, gains = frequency_response(joints, HOME_POSE, set_name, freqs=tuple(freqs))
    return {j.name: bandwidth_hz(f, gains[:, k]) for k, j in enumerate(joints)}


def set_lags(set_name: str | Path) -> dict[str, float]:
    """Per joint the ``lag`` [s] of the set's ideal torque actuator (joints without one are left out)."""
    from hyq_cosim.cosim.master import joint_infos
    from hyq_cosim.robot.description import load_hyq
    spec, _ = load_set_spec(set_name)
    out = {}
    for j in joint_infos(load_hyq()):
        for g in spec.get("group", []):
            if (j.kind in g["joints"] or j.name in g["joints"]) and "ideal_actuator" in g:
                # the FMU's default lag is 0 (fmus/actuator_ideal_torque/variables.toml)
                out[j.name] = float(g["ideal_actuator"].get("parameters", {}).get("lag", 0.0))
    return out


def lag_of_bandwidth(f_3db: float) -> float:
    """The time constant of the first-order lag whose -3 dB bandwidth is ``f_3db`` [Hz]: 1 / (2 π f)."""
    return 1.0 / (2.0 * math.pi * f_3db)


@dataclass
class FidelityResult:
    """What :func:`run_fidelity` returns (all of it is also in ``out/results.json``)."""
    out: Path
    config: dict
    ladder: dict[str, dict]                 # rung name -> rung, set and metrics
    transfer: dict | None
    energy: dict | None
    bandwidths: dict
    wall_s: float
    full_rung_check: dict | None = None     # the full rung against simulate(actuators="hydraulic") in this process
    paths: list[Path] = field(repr=False, default_factory=list)

    @property
    def report(self) -> Path:
        return self.out / "report.md"


def _set_label(set_name: str) -> str:
    return Path(set_name).stem


def _plain_result(result: dict) -> dict:
    return {k: v for k, v in result.items() if k not in ("cycles", "history", "traceback")}


def run_fidelity(scenario: Scenario | str | Path | None = None, *, gait: str | Path = "baseline",
                 ladder: str | Path | list[Rung] = LADDER_FILE, duration: float = 5.0,
                 discard_time: float | None = None, learn_rollouts: int = 40, groups=SEED_GROUPS, seed: int = 1,
                 transfer: bool = True, transfer_sets=TRANSFER_SETS, energy: bool = True, trace_leg: int = 0,
                 workers: int | None = None, scheduler: str | None = None, out: str | Path = "runs/fidelity",
                 progress: bool = True, command: str | None = None, plant=None) -> FidelityResult:
    """Run the fidelity study (see the module docstring) and write its report; returns its results.

    ``gait``: ``"baseline"`` (the scenario's parameters), ``"learn"`` (learned on the spot on the
    scenario's actuator set, with the transfer's budget), a params file or a learning's run directory
    (``scenario`` None: the one it was learned on, else flat-0.5). ``duration``: every run's
    and rollout's length [s]; ``discard_time`` overrides the scenario's discarded acceleration phase (for
    short smoke runs). ``learn_rollouts``, ``groups``, ``seed``: the learnings' budget, learned groups and
    seed (the same for every learning, so they differ only in the actuator set or the energy term).
    ``trace_leg``: the leg (0 LF, 1 RF, 2 LH, 3 RH) whose torque tracking is plotted. ``command``: the
    command line, quoted in the report. ``plant`` (hyq_cosim.plants): every simulation (ladder rungs,
    transfer evaluations) runs on it; the learnings keep the model (the learner never sees the plant).
    Bad input raises ``ValueError`` before anything runs.
    """
    from hyq_cosim.plants import load_plant
    t_start = time.perf_counter()
    plant = load_plant(plant)
    from hyq_cosim.cosim.run import params_file, scenario_for_params
    gait_kind = "file" if str(gait) not in ("baseline", "learn") else str(gait)
    if gait_kind == "file":
        gait = params_file(gait)                          # a learning's directory means its learned_params.toml
    # None: the scenario the gait file was learned on (a learning's), else flat-0.5
    scenario = scenario_for_params(scenario, gait if gait_kind == "file" else None)
    scen = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration = {duration!r} must be a number of seconds > 0")
    if discard_time is not None:
        if not (isinstance(discard_time, (int, float)) and 0 <= discard_time < duration):
            raise ValueError(f"discard_time = {discard_time!r} must be in [0, duration = {duration}) s")
        scen = replace(scen, discard_time=float(discard_time))
    if scen.discard_time >= duration:
        raise ValueError(f"duration = {duration} s must exceed the scenario's discarded acceleration phase "
                         f"({scen.discard_time} s); pass discard_time for shorter runs")
    scen = scen.with_overrides(duration=duration)
    if isinstance(learn_rollouts, bool) or not isinstance(learn_rollouts, int) or learn_rollouts < 1:
        raise ValueError(f"learn_rollouts = {learn_rollouts!r}: need an integer of at least 1")
    if trace_leg not in (0, 1, 2, 3):
        raise ValueError(f"trace_leg = {trace_leg!r}: use 0 (LF), 1 (RF), 2 (LH) or 3 (RH)")
    rungs = ladder if isinstance(ladder, list) else load_ladder(ladder)
    transfer_sets = tuple(transfer_sets)
    for s in transfer_sets:
        if s not in available_sets() and not (Path(s).suffix == ".toml" and Path(s).exists()):
            raise ValueError(f"transfer_sets: {s!r} is neither a shipped set ({', '.join(available_sets())}) "
                             "nor an existing .toml file")
    if transfer and (len(transfer_sets) < 2 or FULL_SET not in transfer_sets):
        raise ValueError(f"transfer_sets = {transfer_sets}: need at least two sets, {FULL_SET!r} among them")
    if gait_kind == "file":
        from hyq_cosim.cosim.scenario import load_params
        load_params(gait, base=scen.baseline)             # checked now: a bad file fails before any run
        gait = str(Path(gait).resolve())
    probe_scheduler(scheduler)
    out = claim_run_dir(out, "fidelity")       # not into another command's directory, nor over other files
    from hyq_cosim.studies.jobs import load_results
    previous = set(load_results(out))              # jobs an earlier invocation recorded
    config = {"scenario": scen.name, "gait": str(gait), "duration_s": duration, "discard_time_s": scen.discard_time,
              "learn_rollouts": learn_rollouts, "groups": list(groups), "seed": seed, "transfer": transfer,
              "transfer_sets": list(transfer_sets), "energy": energy, "trace_leg": trace_leg,
              "rungs": [r.name for r in rungs], "command": command, "plant": plant.to_dict()}

    # the tuned lag of the lag rung against the bandwidth measured now (a retuned hydraulic set shows here)
    bandwidths = measure_bandwidths(FULL_SET)
    lag_check = _check_lags(rungs, bandwidths)

    # -- phase 1: the learnings (transfer sets, hydraulic energy, the gait learned on the spot)
    learns: dict[str, tuple[str, str]] = {}            # key -> (set, energy)
    if transfer:
        for s in transfer_sets:
            learns[f"learn-{_set_label(s)}"] = (s, "mechanical")
    weights = {}                                       # key -> w_e other than the seed's
    if energy:
        learns[f"learn-{FULL_SET}"] = (FULL_SET, "mechanical")
        learns[f"learn-{FULL_SET}-hydraulic-energy"] = (FULL_SET, "hydraulic")
        # the supply's power is an order of magnitude above Σ|ω τ|: with the seed's w_e, r_e dominates the cost.
        # The rescaled variant gives r_e the share of the cost the mechanical r_e has at the baseline gait.
        ratio = _energy_ratio(scen, FULL_SET)
        learns[f"learn-{FULL_SET}-hydraulic-energy-rescaled"] = (FULL_SET, "hydraulic")
        weights[f"learn-{FULL_SET}-hydraulic-energy-rescaled"] = CostWeights().w_e * ratio["cot_mech_over_hydraulic"]
        config["energy_rescaling"] = {**ratio, "energy_weight": weights[f"learn-{FULL_SET}-hydraulic-energy-rescaled"]}
    if gait_kind == "learn":
        learns[f"learn-{_set_label(scen.actuators)}"] = (scen.actuators, "mechanical")
    learn_jobs = [Job(key, "learn", {"scenario": scen.with_overrides(actuators=s), "groups": list(groups),
                                     "seed": seed, "max_rollouts": learn_rollouts, "energy": e,
                                     **({"energy_weight": weights[key]} if key in weights else {})})
                  for key, (s, e) in learns.items()]
    learned = run_jobs(learn_jobs, out, workers=workers, scheduler=scheduler, progress=progress,
                       description="fidelity: learning") if learn_jobs else {}

    def learned_params(key: str):
        r = learned.get(key, {})
        return r.get("learned_params") if r.get("status") != "error" else None

    # -- phase 2: the simulations
    baseline = params_to_dict(scen.baseline)
    if gait_kind == "learn":
        gait_params = learned_params(f"learn-{_set_label(scen.actuators)}")
        if gait_params is None:
            raise RuntimeError(f"fidelity: learning the gait on {scen.actuators} failed: "
                               f"{learned[f'learn-{_set_label(scen.actuators)}'].get('cause')}")
    else:
        gait_params = None if gait_kind == "baseline" else gait
    sim_scen = replace(scen, plant=plant)             # the simulated robot; the learnings above kept the model
    sims: list[Job] = []
    rung_sets = {}
    for r in rungs:
        rung_sets[r.name] = r.set if not r.parameters else str(derive_set(
            r.set, r.parameters, out / "sets" / f"{r.name}.toml", description=f"fidelity rung {r.name}: {r.label}"))
        sims.append(Job(f"ladder-{r.name}", "simulate", {"scenario": sim_scen, "params": gait_params,
                                                         "actuators": rung_sets[r.name]}, save=TRACE_SIGNALS))
    evals: dict[tuple[str, str], str] = {}            # (learn key or "baseline", set) -> job key
    eval_sets = set(transfer_sets) if transfer else set()
    if energy:
        eval_sets.add(FULL_SET)
    for b in sorted(eval_sets):
        evals[("baseline", b)] = f"eval-baseline-on-{_set_label(b)}"
    if transfer:
        for a in transfer_sets:
            for b in transfer_sets:
                evals[(f"learn-{_set_label(a)}", b)] = f"eval-{_set_label(a)}-on-{_set_label(b)}"
    if energy:
        for key in (f"learn-{FULL_SET}", f"learn-{FULL_SET}-hydraulic-energy",
                    f"learn-{FULL_SET}-hydraulic-energy-rescaled"):
            evals[(key, FULL_SET)] = f"eval-{key.removeprefix('learn-')}-on-{FULL_SET}"
    for (source, b), key in evals.items():
        params = baseline if source == "baseline" else learned_params(source)
        if params is not None:
            sims.append(Job(key, "simulate", {"scenario": sim_scen, "params": params, "actuators": b}))
    done = run_jobs(sims, out, workers=workers, scheduler=scheduler, progress=progress,
                    description="fidelity: simulations")

    ladder_results = {r.name: {"name": r.name, "label": r.label, "kind": r.kind, "set": rung_sets[r.name],
                               "base_set": r.set, "parameters": r.parameters,
                               **_plain_result(done[f"ladder-{r.name}"])} for r in rungs}

    def evaluation(source: str, b: str) -> dict:
        key = evals[(source, b)]
        if key in done:
            return _plain_result(done[key])
        return {"status": "error", "cause": f"{source}: the learning failed ({learned[source].get('cause')})"}

    full_check = _verify_full_rung(sim_scen, gait_params, rungs, rung_sets, done)
    transfer_results = _transfer(transfer_sets, learned, evaluation) if transfer else None
    energy_results = _energy(learned, evaluation) if energy else None
    wall = time.perf_counter() - t_start
    ran = sum(1 for j in learn_jobs + sims if j.key not in previous)
    with open(out / "invocations.jsonl", "a") as fh:
        fh.write(json.dumps({"command": command, "wall_s": wall, "jobs_run": ran, "jobs": len(learn_jobs) + len(sims),
                             "finished": time.strftime("%Y-%m-%d %H:%M:%S")}) + "\n")
    config["invocations"] = [json.loads(x) for x in (out / "invocations.jsonl").read_text().splitlines() if x.strip()]
    result = FidelityResult(out, config, ladder_results, transfer_results, energy_results,
                            {"measured_hz": bandwidths, "lag_check": lag_check}, wall, full_check)
    (out / "results.json").write_text(strict_dumps(
        {"config": config, "wall_s": wall, "bandwidths": result.bandwidths, "full_rung_check": full_check,
         "ladder": ladder_results,
         "transfer": transfer_results, "energy": energy_results}, indent=1, default=_json_default))
    result.paths = write_report(result)
    return result


def _verify_full_rung(scen: Scenario, gait_params, rungs: list[Rung], rung_sets: dict, done: dict) -> dict | None:
    """Run ``simulate(actuators="hydraulic")`` here and compare it with the ladder's full rung (a job, run in a
    worker): every metric and the recorded torques must be identical, bit for bit."""
    from hyq_cosim.cosim.run import simulate
    from hyq_cosim.studies.jobs import SUMMARY_KEYS
    full = [r for r in rungs if rung_sets[r.name] == FULL_SET]
    if not full:
        return None
    rung = done[f"ladder-{full[0].name}"]
    direct = simulate(scen, params=gait_params, actuators=FULL_SET)
    metrics_equal = all(json.dumps(direct.summary.get(k), default=_json_default)
                        == json.dumps(rung.get(k), default=_json_default) for k in SUMMARY_KEYS if k not in
                        ("wall_s", "realtime_factor"))
    traces_equal = None
    if rung.get("recording") and Path(rung["recording"]).exists():
        with np.load(rung["recording"]) as rec:
            traces_equal = all(np.array_equal(rec[k], direct.recording[k]) for k in rec.files)
    check = {"rung": full[0].name, "metrics_identical": metrics_equal, "traces_identical": traces_equal,
             "compared": [k for k in SUMMARY_KEYS if k not in ("wall_s", "realtime_factor")],
             "traces": list(TRACE_SIGNALS)}
    if not (metrics_equal and traces_equal is not False):
        log.error("fidelity: the full rung differs from simulate(actuators=%r): %s", FULL_SET, check)
    return check


def _energy_ratio(scen: Scenario, set_name: str) -> dict:
    """Mechanical over hydraulic energy of the baseline gait on ``set_name`` (one run, in this process)."""
    from hyq_cosim.cosim.run import simulate
    r = simulate(scen, params=params_to_dict(scen.baseline), actuators=set_name, record=True)
    cm, ch = r.summary.get("cot_mech"), r.summary.get("cot_hydraulic")
    if not (r.ok and cm and ch and math.isfinite(cm) and math.isfinite(ch) and ch > 0):
        raise RuntimeError(f"fidelity: the baseline on {set_name} gave no energy ratio ({r.status.value}: {r.cause})")
    return {"baseline_cot_mech": cm, "baseline_cot_hydraulic": ch, "cot_mech_over_hydraulic": cm / ch}


def _json_default(x):
    """What json cannot write itself (json never hands it a float: non-finite ones are strict_dumps' job)."""
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return str(x)


def _check_lags(rungs: list[Rung], bandwidths: dict[str, float]) -> list[dict]:
    """For every rung set with lagged torque sources: its lag against 1/(2π f_3dB) measured now."""
    rows = []
    for r in rungs:
        for joint, lag in set_lags(r.set).items():
            if lag > 0 and math.isfinite(bandwidths.get(joint, math.nan)):
                expected = lag_of_bandwidth(bandwidths[joint])
                rows.append({"rung": r.name, "joint": joint, "lag_s": lag, "measured_lag_s": expected,
                             "relative_difference": lag / expected - 1})
    off = [row for row in rows if abs(row["relative_difference"]) > 0.02]
    if off:
        log.warning("fidelity: %d lagged joints differ by more than 2 %% from the hydraulic set's measured "
                    "bandwidth (retuned? re-measure with measure_bandwidths()): %s", len(off),
                    ", ".join(f"{o['rung']}/{o['joint']}" for o in off[:4]))
    return rows


def _gain(learned: dict, base: dict, key: str) -> float:
    b, lv = base.get(key), learned.get(key)
    if b is None or lv is None or not (math.isfinite(b) and math.isfinite(lv)) or b <= 0:
        return math.nan
    if "error" == learned.get("status") or "error" == base.get("status"):
        return math.nan
    return 1.0 - lv / b


def _transfer(sets, learned: dict, evaluation) -> dict:
    labels = [_set_label(s) for s in sets]
    full = _set_label(FULL_SET)
    matrix, runs = {}, {}
    baseline = {lb: evaluation("baseline", s) for s, lb in zip(sets, labels)}
    for a, la in zip(sets, labels):
        r = learned[f"learn-{la}"]
        runs[la] = {k: r.get(k) for k in ("status", "cause", "rollouts", "updates", "wall_s", "job_wall_s",
                                          "exploration_time_s", "baseline_cost", "learned_cost", "cot_improvement",
                                          "converged", "learned_params", "run_dir")}
        matrix[la] = {}
        for b, lb in zip(sets, labels):
            e = evaluation(f"learn-{la}", b)
            matrix[la][lb] = {**{k: e.get(k) for k in ("status", "cause", "mean_speed_mps", "cot_mech",
                                                        "cot_hydraulic", "torque_tracking_rms_Nm",
                                                        "foot_tracking_error_m")},
                              "gain_mech": _gain(e, baseline[lb], "cot_mech"),
                              "gain_hydraulic": _gain(e, baseline[lb], "cot_hydraulic")}
    survival = {}
    for la in labels:
        own, on_full = matrix[la][la]["gain_mech"], matrix[la][full]["gain_mech"]
        best = matrix[full][full]["gain_mech"]
        survival[la] = {"gain_on_own_set": own, "gain_on_full": on_full,
                        "retained": on_full / own if own and math.isfinite(own) and own > 0 else math.nan,
                        "relative_to_learning_on_full": on_full / best if best and math.isfinite(best) and best > 0
                        else math.nan,
                        "hydraulic_gain_on_full": matrix[la][full]["gain_hydraulic"]}
    for la in labels:                     # the simulation cost per rollout, from the run's own log
        runs[la]["mean_rollout_wall_s"] = _mean_rollout_wall(runs[la].get("run_dir"))
    ideal_wall = runs[labels[0]]["wall_s"]
    for la in labels:
        w = runs[la]["wall_s"]
        runs[la]["wall_relative_to_first"] = w / ideal_wall if w and ideal_wall else math.nan
    return {"sets": list(sets), "labels": labels, "baseline": {lb: {k: baseline[lb].get(k) for k in (
        "status", "mean_speed_mps", "cot_mech", "cot_hydraulic")} for lb in labels},
        "learnings": runs, "matrix": matrix, "survival": survival}


def _mean_rollout_wall(run_dir) -> float:
    path = Path(run_dir) / "rollouts.jsonl" if run_dir else None
    if path is None or not path.exists():
        return math.nan
    walls = [json.loads(x).get("wall_s") for x in path.read_text().splitlines() if x.strip()]
    walls = [w for w in walls if isinstance(w, (int, float)) and w > 0]
    return float(np.mean(walls)) if walls else math.nan


def _energy(learned: dict, evaluation) -> dict:
    out = {"set": FULL_SET, "baseline": evaluation("baseline", FULL_SET)}
    for name, key in ENERGY_VARIANTS:
        r = learned[key]
        out[name] = {"learning": {k: r.get(k) for k in ("status", "cause", "rollouts", "wall_s", "learned_cost",
                                                         "baseline_cost", "baseline_terms", "learned_terms",
                                                         "energy_weight", "learned_gait", "learned_params")},
                     "evaluation": evaluation(key, FULL_SET)}
        if out[name]["learning"]["energy_weight"] is None and r.get("status") != "error":
            out[name]["learning"]["energy_weight"] = CostWeights().w_e      # a run from before the option
    for name, _ in ENERGY_VARIANTS:
        e = out[name]["evaluation"]
        out[name]["gain_mech"] = _gain(e, out["baseline"], "cot_mech")
        out[name]["gain_hydraulic"] = _gain(e, out["baseline"], "cot_hydraulic")
    return out


# ---- the report -------------------------------------------------------------------------------------
def _fmt(x, scale: float = 1.0, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    return f"{x * scale:.{digits}g}" if abs(x * scale) < 1e4 else f"{x * scale:.4g}"


# a relative difference below this rounds to "±0.0 %" in the report: it is no difference
ROUNDS_TO_ZERO = 5e-4


def lower_of(a: float, b: float, names: tuple[str, str], stderr_a: float | None = None,
             stderr_b: float | None = None) -> str | None:
    """The name of the clearly lower value, or None for no difference: one that rounds to 0.0 % of the
    larger, or lies within two standard errors of the difference (where the values have them)."""
    diff = a - b
    tolerance = ROUNDS_TO_ZERO * max(abs(a), abs(b))
    errors = [x for x in (stderr_a, stderr_b) if isinstance(x, (int, float)) and math.isfinite(x)]
    if errors:
        tolerance = max(tolerance, 2 * math.sqrt(sum(x * x for x in errors)))
    if abs(diff) <= tolerance:
        return None
    return names[0] if diff < 0 else names[1]


def _pct(x) -> str:
    if x is None or not math.isfinite(x):
        return "–"
    return "±0.0 %" if abs(x) < ROUNDS_TO_ZERO else f"{100 * x:+.1f} %"


def write_report(result: FidelityResult) -> list[Path]:
    """``report.md`` with tables, and the figures (bars per metric, torque traces, transfer, energy)."""
    from hyq_cosim.figures.fidelity import energy_figure, ladder_bars, torque_traces, transfer_figure
    out, cfg = result.out, result.config
    paths = ladder_bars(result.ladder, METRICS, out)
    traces = torque_traces(result.ladder, cfg["trace_leg"], out)
    paths += traces
    if result.transfer:
        paths += transfer_figure(result.transfer, out)
    if result.energy:
        paths += energy_figure(result.energy, out)
    lines = ["# Actuator fidelity study", "",
             f"Scenario `{cfg['scenario']}`, gait `{cfg['gait']}`, every run and rollout {cfg['duration_s']:g} s "
             f"(the first {cfg['discard_time_s']:g} s discarded), learnings: PI², {cfg['learn_rollouts']} "
             f"rollouts, groups {', '.join(cfg['groups'])}, seed {cfg['seed']}.", ""]
    if cfg.get("command"):
        lines += ["Command:", "", "```", cfg["command"], "```", ""]
    inv = cfg.get("invocations") or [{"wall_s": result.wall_s, "jobs_run": None, "command": cfg.get("command")}]
    if len(inv) == 1:
        lines += [f"Wall time: {inv[0]['wall_s']:.0f} s ({inv[0]['wall_s'] / 60:.1f} min), 2-core machine shared "
                  "with other work.", ""]
    else:
        lines += [f"Wall time: {sum(i['wall_s'] for i in inv):.0f} s over {len(inv)} invocations of the study "
                  "on the same output directory (each runs only the jobs not yet recorded in `jobs.jsonl`):", ""]
        lines += [f"- {i.get('finished', '')}: {i['wall_s']:.0f} s, {i.get('jobs_run')} of {i.get('jobs')} jobs run"
                  + (f" — `{i['command']}`" if i.get("command") else "") for i in inv] + [""]
    fc = result.full_rung_check
    if fc:
        same = fc["metrics_identical"] and fc["traces_identical"]
        lines += [f"The full-hydraulic rung `{fc['rung']}` (a study job) against `simulate(actuators=\"{FULL_SET}\")` "
                  f"run again in the study's process: metrics {'identical' if fc['metrics_identical'] else 'DIFFERENT'}"
                  f", recorded {', '.join(fc['traces'])} {'identical bit for bit' if fc['traces_identical'] else 'DIFFERENT'}"
                  + ("." if same else " — a defect."), ""]
    lines += ["## Ladder", "",
              "| rung | actuators | status | " + " | ".join(f"{lab} [{u}]" for _, lab, u, _ in METRICS) + " |",
              "|---|---|---|" + "---|" * len(METRICS)]
    for r in result.ladder.values():
        status = r.get("status", "?") + ("" if r.get("status") == "ok" else f" ({r.get('cause', '')})")
        lines.append(f"| `{r['name']}` | {r['label']} | {status} | "
                     + " | ".join(_fmt(r.get(k), s) for k, _, _, s in METRICS) + " |")
    lines += ["", "Definitions: speed, the mean forward speed; CoT mechanical Σ∫|ω τ| dt / (m g d); CoT "
              "hydraulic ∫Σ(p_s Q_s − p_t Q_r) dt / (m g d) over the joints with a supply (a rung with a "
              "lagged-torque HAA counts only HFE and KFE); torque-tracking error the RMS of τ − τ_ref over all "
              "joints (τ_ref: the board's impedance law); foot-tracking error the mean distance of the feet "
              "from their references (base frame); pressures over both chambers of the hydraulic joints, "
              "cavitating the share of chamber samples at or below 10 kPa (the models clamp pressures at 0); "
              "valve saturation the share of samples with the spool at its stops (|x_v| ≥ 0.99). All over "
              "the scored part of the run; one run per rung (flat ground is deterministic).", ""]
    lc = result.bandwidths["lag_check"]
    if lc:
        worst = max(abs(r["relative_difference"]) for r in lc)
        bw = result.bandwidths["measured_hz"]
        lines += [f"The lag rung's time constants are 1/(2π f_3dB) of the hydraulic set's blocked-joint torque "
                  f"bandwidth, measured at the start of this run (`measure_bandwidths`): "
                  + ", ".join(f"{j.split('_')[0].upper()} {j.split('_')[1].upper()} {f:.0f} Hz"
                              for j, f in bw.items() if j.startswith(("lf", "lh")))
                  + f"; the shipped lags differ from it by at most {100 * worst:.2f} %.", ""]
    lines += [f"![{lab}](ladder_{k}.png)" for k, lab, _, _ in METRICS] + [""]
    if traces:
        lines += [f"Torque tracking of one leg ({['LF', 'RF', 'LH', 'RH'][cfg['trace_leg']]}) on each ladder "
                  "rung, the last gait cycles:", "", f"![torque tracking]({traces[0].name})", ""]
    if result.transfer:
        lines += _transfer_section(result.transfer)
    if result.energy:
        lines += _energy_section(result.energy)
    (out / "report.md").write_text("\n".join(lines) + "\n")
    return [out / "report.md", out / "results.json"] + paths


def _transfer_section(t: dict) -> list[str]:
    labels = t["labels"]
    lines = ["## Transfer: learn on A, evaluate on B", "",
             "Mechanical CoT of the gait learned on A (rows) run on B (columns), and its change against the "
             "baseline gait on B (negative: cheaper):", "",
             "| learned on \\ run on | " + " | ".join(f"`{b}`" for b in labels) + " |",
             "|---|" + "---|" * len(labels),
             "| baseline | " + " | ".join(_fmt(t["baseline"][b]["cot_mech"]) for b in labels) + " |"]
    for a in labels:
        cells = []
        for b in labels:
            m = t["matrix"][a][b]
            cells.append(f"{_fmt(m['cot_mech'])} ({_pct(-m['gain_mech'] if m['gain_mech'] is not None else None)})"
                         + ("" if m["status"] == "ok" else f" **{m['status']}**"))
        lines.append(f"| `{a}` | " + " | ".join(cells) + " |")
    full = labels[labels.index(_set_label(FULL_SET))]
    lines += ["", f"Hydraulic CoT on `{full}`: baseline {_fmt(t['baseline'][full]['cot_hydraulic'])}; "
              + "; ".join(f"learned on `{a}` {_fmt(t['matrix'][a][full]['cot_hydraulic'])} "
                          f"({_pct(-t['matrix'][a][full]['gain_hydraulic'])})" for a in labels) + ".", "",
              "What survives the full chain (mechanical CoT gains against the baseline):", "",
              "| learned on | gain on its own set | gain on the full chain | retained | vs learning on the full chain "
              "| learning wall [s] | wall / first | wall per rollout [s] | rollouts |", "|---|---|---|---|---|---|---|---|---|"]
    for a in labels:
        s, lr = t["survival"][a], t["learnings"][a]
        lines.append(f"| `{a}` | {_pct(s['gain_on_own_set'])} | {_pct(s['gain_on_full'])} | "
                     f"{_fmt(s['retained'], 100, 3)} % | {_fmt(s['relative_to_learning_on_full'], 100, 3)} % | "
                     f"{_fmt(lr.get('wall_s'), 1, 4)} | {_fmt(lr.get('wall_relative_to_first'))} | "
                     f"{_fmt(lr.get('mean_rollout_wall_s'))} | {lr.get('rollouts')} |")
    lines += ["", "Retained: the gain on the full chain over the gain on the set it was learned on; vs learning on "
              "the full chain: over the gain of the gait learned on the full chain. Learning wall times: the "
              "learnings shared the machine's cores with each other and with other work (two at a time on two "
              "workers), so compare them as ratios within one invocation; wall per rollout is the co-simulation's "
              "own time per rollout from the learning's log (early-aborted rollouts are shorter).", "",
              "![transfer](transfer.png)", ""]
    return lines


def _energy_section(e: dict) -> list[str]:
    names = {"mechanical": "mechanical r_e (the seed's)", "hydraulic": "hydraulic r_e, the seed's w_e",
             "hydraulic-rescaled": "hydraulic r_e, w_e rescaled"}
    lines = ["## Learning against hydraulic energy", "",
             "All learned on the full hydraulic chain with the same seed and budget; only r_e differs: the "
             "mechanical Σ|ω τ| / v*, or the supply's power Σ(p_s Q_s − p_t Q_r) / v*, both with the 70 J/m dead "
             "band. The supply's power is an order of magnitude above the mechanical, so with the seed's weight "
             "w_e the hydraulic r_e dominates the cost; the rescaled variant multiplies w_e by the baseline's "
             "CoT_mech / CoT_hydraulic, so that r_e has the share of the cost at the baseline gait that the "
             "mechanical r_e has. Evaluated on the full chain. (Learning wall times depend on what ran alongside: "
             "a learning of a later invocation may have run alone.)", "",
             "| gait | w_e | status | speed [m/s] | step f [Hz] | duty | CoT mechanical | CoT hydraulic | cost terms at the learned gait | learning wall [s] |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    b = e["baseline"]
    lines.append(f"| baseline | – | {b.get('status')} | {_fmt(b.get('mean_speed_mps'))} | – | – | "
                 f"{_fmt(b.get('cot_mech'))} | {_fmt(b.get('cot_hydraulic'))} | – | – |")
    for name, _ in ENERGY_VARIANTS:
        v, lr = e[name]["evaluation"], e[name]["learning"]
        gait = lr.get("learned_gait") or {}
        terms = lr.get("learned_terms") or {}
        shown = ", ".join(f"{k} {terms[k]:.1f}" for k in ("r_e", "r_s", "r_tau", "r_ft") if k in terms)
        lines.append(f"| learned, {names[name]} | {_fmt(lr.get('energy_weight'))} | {v.get('status')} | "
                     f"{_fmt(v.get('mean_speed_mps'))} | {_fmt(gait.get('step_frequency'))} | "
                     f"{_fmt(gait.get('duty_factor'))} | {_fmt(v.get('cot_mech'))} ({_pct(-e[name]['gain_mech'])}) | "
                     f"{_fmt(v.get('cot_hydraulic'))} ({_pct(-e[name]['gain_hydraulic'])}) | {shown} | "
                     f"{_fmt(lr.get('wall_s'), 1, 4)} |")
    m, h = e["mechanical"]["evaluation"], e["hydraulic-rescaled"]["evaluation"]
    if all(isinstance(x.get(k), (int, float)) for x in (m, h) for k in ("cot_mech", "cot_hydraulic")):
        names = ("mechanical", "hydraulic (rescaled)")
        better_mech = lower_of(m["cot_mech"], h["cot_mech"], names, m.get("cot_mech_stderr"), h.get("cot_mech_stderr"))
        better_hyd = lower_of(m["cot_hydraulic"], h["cot_hydraulic"], names, m.get("cot_hydraulic_stderr"),
                              h.get("cot_hydraulic_stderr"))

        def phrase(quantity, better, a, b):
            if better is None:
                return f"no difference in {quantity} CoT ({_fmt(a)} and {_fmt(b)})"
            return f"lower {quantity} CoT with the gait learned on {better} energy ({_fmt(a)} against {_fmt(b)})"
        lines += ["", "Of the two comparable learnings (mechanical, and hydraulic with w_e rescaled): "
                  + phrase("mechanical", better_mech, m["cot_mech"], h["cot_mech"]) + "; "
                  + phrase("hydraulic", better_hyd, m["cot_hydraulic"], h["cot_hydraulic"]) + "."
                  + (" The mechanically efficient gait is not the hydraulically efficient one here."
                     if better_mech and better_hyd and better_mech != better_hyd else
                     " Within this budget the two costs lead to gaits of the same CoTs." if not (better_mech or better_hyd)
                     else " One gait is at least as good on both here: within this budget the two costs do not "
                     "pull the gait apart.")]
    lines += ["", "![energy](energy.png)", ""]
    return lines

"""Transfer: does a policy keep its gain on a robot that is not the model? (issue 22)

The baseline (the scenario's initial parameters) and the policy run on every plant; on stochastic ground
on ``terrains`` terrains, the same seeds for baseline and policy and for every plant (paired: a terrain's
own difficulty cancels in the gain). Per plant: the mean CoT of both, ``gain`` = 1 - CoT_policy /
CoT_baseline, ``gain_kept`` = gain / the gain on ``nominal`` (1 exactly there), the policy's speed and
falls, and its margins (lowest swing clearance, peak torque / limit, peak chamber pressure / supply:
:mod:`hyq_cosim.cosim.metrics`). ``sensitivity``: one plant parameter at a time at each end of its range
(the rest nominal), ranked by the gain it costs.

    import hyq_cosim
    result = hyq_cosim.transfer("runs/learn-flat-0.5-pi2-1", plants=["payload-5kg", "valve-100hz"], out="runs/t")
    result.data["plants"]["payload-5kg"]["gain_kept"]

``out`` gets ``transfer.json``, ``transfer.md`` (a table, the command line, the wall time), ``transfer.png``
(and ``sensitivity.png``); every finished rollout is a whole line of ``results.jsonl`` at once, so the same
call after an interrupt runs only what is missing.
"""
from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hyq_cosim.cosim.scenario import Scenario, load_params, load_scenario, scenario_dict
from hyq_cosim.processes import refuse_in_worker_bootstrap
from hyq_cosim.rundir import RunDirError, RunLock, append_line, claim_run_dir, dumps, read_jsonl, write_json
from hyq_cosim.tuning.cluster import probe_scheduler
from hyq_cosim.tuning.evaluate import evaluate_rollout
from hyq_cosim.tuning.plant_rollouts import NOMINAL, OnPlant, load_plants, plant_argument, plant_definition
from hyq_cosim.tuning.run import HELDOUT_SEEDS, _comparison
from hyq_cosim.tuning.runner import RolloutRunner, check_workers, local_workers

log = logging.getLogger(__name__)

# terrain seeds of a transfer: above every seed a learning with seed <= 6 draws and evaluate_on_terrains'
# default 7_000_000 ...; a run directory's own seeds are checked
TRANSFER_TERRAIN_SEEDS = 8_000_000
MARGINS = ("min_swing_clearance_m", "peak_torque_ratio", "peak_pressure_ratio")
RECORDED = MARGINS + ("max_chamber_pressure_Pa", "max_torque_Nm")     # each rollout's line keeps these too
DEFINITION, RESULTS, SESSIONS = "transfer-config.json", "results.jsonl", "sessions.jsonl"
POLICIES = ("baseline", "policy")


@dataclass
class TransferResult:
    """What :func:`transfer` returns: the run directory, ``transfer.json``'s data and the report's path."""
    out: Path
    data: dict
    report: Path
    wall_s: float


def _policy(policy, scenario) -> tuple[Scenario, np.ndarray, dict]:
    """The scenario, the policy's learning variables and where they came from. A learning's run directory
    brings its scenario (at the duration its summary.json compared at: the scenario's own, whatever its
    learning's rollout duration; a run from before that change, its rollout duration); a params file is
    run on ``scenario``, by default on the one it was learned on if it is a learning's (``learned_params.toml``
    beside its run's record), else on flat-0.5."""
    from hyq_cosim.cosim.run import params_file
    path = Path(policy)
    if not path.exists():
        raise ValueError(f"policy {policy}: no such run directory or params file; give a finished learning's "
                         "run directory or a params .toml")
    source = {"policy": str(path)}
    if path.is_dir() and not (path / "config.json").is_file() and (path / "learned_params.toml").is_file():
        path = path / "learned_params.toml"       # an on-robot learning's directory: its params, its scenario
    elif path.name == "learned_params.toml" and (path.parent / "config.json").is_file():
        path = path.parent                        # a learning's own file: its run directory, seeds and all
    if path.is_dir():
        from hyq_cosim.tuning.reproduce import run_config
        if not (path / "config.json").is_file():
            raise ValueError(f"policy {path}: a directory without config.json; give a learning's run directory "
                             "or a params .toml")
        run_scenario, config = run_config(path)
        asked = scenario.name if isinstance(scenario, Scenario) else scenario and load_scenario(scenario).name
        if asked is not None and asked != run_scenario.name:
            raise ValueError(f"scenario {scenario!r}: the policy {path} was learned on {run_scenario.name!r}; drop "
                             "--scenario (a run directory brings its own)")
        scen = run_scenario
        first, last = config.seed * 1_000_003, config.seed * 1_000_003 + HELDOUT_SEEDS + config.heldout_terrains
        source.update(learning_seed=config.seed, learning_terrain_seeds=[first, last - 1],
                      plants_learned_on=[p.get("name") for p in getattr(config, "plants", ())] or [NOMINAL])
    else:
        from hyq_cosim.cosim.run import scenario_for_params
        scen = scenario_for_params(scenario, path)
        scen = scen if isinstance(scen, Scenario) else load_scenario(scen)
    params = load_params(params_file(path), base=scen.baseline)
    from hyq_cosim.cosim.controller import hyq_rcf
    hyq_rcf().check_params(params)
    return scen, params, source


def _terrain_seeds(scen: Scenario, plants, terrains: int, first_seed: int, source: dict) -> list[int]:
    if not scen.model.terrain.stochastic and not any(p.is_random for p in plants):
        return [scen.model.terrain.seed]          # flat ground, nothing drawn: one run is exact
    seeds = list(range(first_seed, first_seed + terrains))
    used = source.get("learning_terrain_seeds")
    if used and seeds[0] <= used[1] and seeds[-1] >= used[0]:
        raise ValueError(f"terrain seeds {seeds[0]}..{seeds[-1]} overlap the learning's own ({used[0]}..{used[1]}); "
                         f"choose first_seed > {used[1]}")
    return seeds


def _plant_seeds(scen: Scenario, plant, seeds: list[int]) -> list[int]:
    """The seeds ``plant`` runs on: every seed on stochastic ground or when the plant draws from the seed
    (floor plates, sensor noise: on flat ground too), else the terrain's own seed once (exact)."""
    return seeds if scen.model.terrain.stochastic or plant.is_random else [scen.model.terrain.seed]


# keys that change nothing while the rest is nominal: a payload's position without its mass, the plates'
# size on an even floor (they would fill the sweep with rows of zero cost, read as "does not matter")
_INERT_ALONE = ("robot.payload_x", "robot.payload_y", "robot.payload_z", "ground.patch_size")


def is_per_joint(key: str) -> bool:
    """``actuators.lf_kfe.supply_pressure`` and the like."""
    from hyq_cosim.plants import ACTUATOR_JOINTS
    parts = key.split(".")
    return len(parts) == 3 and parts[1] in ACTUATOR_JOINTS


def _parameter_ends() -> list[tuple[str, float]]:
    """(dotted key, value) of the one-at-a-time sweep: every plant parameter at each end of its range
    that differs from its nominal value, but for those that change nothing alone (``_INERT_ALONE``) and the
    per-joint actuator keys (the per-kind ones already sweep each kind; one joint of four would add 240
    rollouts per terrain for a quarter of the effect)."""
    from hyq_cosim.plants import parameters
    ends = []
    for key, spec in parameters().items():
        if key in _INERT_ALONE or is_per_joint(key):
            continue
        low, high = spec["range"]
        ends += [(key, float(v)) for v in (low, high) if v != spec["nominal"] and math.isfinite(v)]
    return ends


def _sweep_plants() -> list:
    from hyq_cosim.plants import load_plant
    nominal = load_plant(NOMINAL)
    return [(f"{key}={value:g}", key, value, nominal.with_overrides({key: value})) for key, value in _parameter_ends()]


def _jobs(scen, baseline, params, plants, seeds_of: dict) -> dict:
    """key -> (label, policy kind, seed, job) for every rollout of the transfer."""
    jobs = {}
    for label, plant in plants:
        for kind, p in zip(POLICIES, (baseline, params)):
            for seed in seeds_of[label]:
                jobs[f"{label}|{kind}|{seed}"] = (label, kind, seed, (scen, p, seed, math.inf, plant_argument(plant)))
    return jobs


def _earlier_results(out: Path, definition: dict) -> list[dict]:
    """The results an interrupted session of the same transfer left in ``out`` (claimed and locked); a
    directory holding another transfer is refused. Where the policy file lies (``source``) may differ: the
    parameters, scenario, plants and seeds may not."""
    path = out / DEFINITION
    if path.exists():
        try:
            written = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise RunDirError(f"{path}: unreadable ({exc}); give another --out") from None
        ours = json.loads(dumps(definition))
        differ = sorted(k for k in set(written) | set(ours) if k != "source" and written.get(k) != ours.get(k))
        if differ:
            raise RunDirError(f"output directory {out} holds a transfer of another definition (differs in "
                              f"{', '.join(differ)}); give another --out, or the same options to resume it")
    else:
        write_json(path, definition)
    return read_jsonl(out / RESULTS) if (out / RESULTS).exists() else []


def _summarise(label: str, runs: dict, seeds: list[int], nominal_gain: float | None) -> dict:
    base = [runs[(label, "baseline", s)] for s in seeds]
    pol = [runs[(label, "policy", s)] for s in seeds]
    c = _comparison(base, pol)
    gain = c["cot_improvement"]
    kept = gain / nominal_gain if nominal_gain is not None and math.isfinite(gain) else math.nan
    out = {"cot_baseline": c["baseline_cot"], "cot_policy": c["learned_cot"], "gain": gain,
           "gain_stderr": c.get("cot_improvement_stderr", math.nan), "gain_kept": kept,
           "speed": c["learned_speed_mps"], "failures": c["learned_failures"],
           "baseline_failures": c["baseline_failures"],
           "errors": sum(r["status"].startswith("error") for r in base + pol)}
    for who, rs in (("margins", pol), ("baseline_margins", base)):
        clear, torque, pressure = (np.array([r.get(k, math.nan) for r in rs], float) for k in MARGINS)
        out[who] = {"min_swing_clearance_m": float(np.nanmin(clear)) if np.isfinite(clear).any() else math.nan,
                    "peak_torque_ratio": float(np.nanmax(torque)) if np.isfinite(torque).any() else math.nan,
                    "peak_pressure_ratio": float(np.nanmax(pressure)) if np.isfinite(pressure).any() else math.nan}
    out["per_terrain"] = [{"seed": s, "baseline_status": b["status"], "policy_status": p["status"],
                           "cot_baseline": b["cot_mech"], "cot_policy": p["cot_mech"]}
                          for s, b, p in zip(seeds, base, pol)]
    return out


def transfer(policy, *, scenario=None, plants=None, terrains: int = 3, first_seed: int = TRANSFER_TERRAIN_SEEDS,
             duration: float | None = None, sensitivity: bool = False, workers: int | None = None,
             scheduler: str | None = None, out: str | Path = "runs/transfer", progress: bool = True,
             command: str | None = None, rollout=evaluate_rollout) -> TransferResult:
    """The baseline and ``policy`` (a learning's run directory or a params file, then on ``scenario``,
    default the one a learning's params file was learned on, else flat-0.5) on each of ``plants``
    (names, files, dicts; default every shipped plant; ``nominal`` is always run: it is the gain's
    reference), on ``terrains`` paired terrains (stochastic ground or a plant
    that draws from the seed, seeds ``first_seed`` ...). ``duration`` overrides the rollouts' length [s]; ``sensitivity`` adds the
    one-at-a-time sweep. Everything is checked before the first rollout; see the module docstring."""
    refuse_in_worker_bootstrap("hyq_cosim.transfer")
    t0 = time.time()
    for name, n, low in (("terrains", terrains, 1), ("first_seed", first_seed, 0)):
        if isinstance(n, bool) or not isinstance(n, int) or n < low:
            raise ValueError(f"{name} = {n!r}: need an integer of at least {low}")
    check_workers(workers)
    from hyq_cosim.plants import SHIPPED
    chosen = list(SHIPPED) if plants is None else ([plants] if isinstance(plants, str) else list(plants))
    loaded = load_plants(chosen) if chosen else ()
    for p in loaded:
        if p.name == NOMINAL and not p.is_nominal:
            raise ValueError(f"plant {p.name!r} sets {', '.join(p.values)}: the name {NOMINAL!r} is the gain's "
                             "reference, the model itself; give this plant another name (its file's name or `name =`)")
    if not any(p.is_nominal and p.name == NOMINAL for p in loaded):
        loaded = load_plants([NOMINAL]) + tuple(loaded)
    scen, params, source = _policy(policy, scenario)
    if duration is not None:
        if not (isinstance(duration, (int, float)) and duration > scen.discard_time):
            raise ValueError(f"duration = {duration!r}: must exceed the scenario's discarded acceleration phase "
                             f"({scen.discard_time} s)")
        scen = scen.with_overrides(duration=float(duration))
    labelled = [(p.name, p) for p in loaded]
    sweep = _sweep_plants() if sensitivity else []
    labelled += [(label, plant) for label, _, _, plant in sweep]
    seeds = _terrain_seeds(scen, [plant for _, plant in labelled], terrains, first_seed, source)
    seeds_of = {label: _plant_seeds(scen, plant, seeds) for label, plant in labelled}
    definition = {"scenario": scenario_dict(scen), "baseline": scen.baseline, "policy": params,
                  "plants": [[label, plant_definition(plant)] for label, plant in labelled], "terrain_seeds": seeds,
                  "sensitivity": sensitivity, "source": source}
    out = Path(out)
    probe_scheduler(scheduler)
    with RunLock(claim_run_dir(out, "transfer")):
        done = {r["key"]: r for r in _earlier_results(out, definition)}
        jobs = _jobs(scen, scen.baseline, params, labelled, seeds_of)
        missing = [k for k in jobs if k not in done]
        if done:
            log.info("%s: %d of %d rollouts already done; running the other %d", out, len(jobs) - len(missing),
                     len(jobs), len(missing))
        try:
            _run(jobs, missing, done, out, OnPlant(rollout, RECORDED), workers, scheduler, progress)
        finally:        # every session's wall time, an interrupted one's too: the report's total is their sum
            ran_before = len(jobs) - len(missing)
            append_line(out / SESSIONS, dumps({"wall_s": time.time() - t0, "rollouts_run": len(done) - ran_before,
                                               "command": command}))
    wall = sum(r["wall_s"] for r in read_jsonl(out / SESSIONS))
    data = _report_data(scen, labelled, sweep, seeds, seeds_of, done, source, wall, command, len(jobs) - len(missing))
    write_json(out / "transfer.json", data)
    from hyq_cosim.figures.transfer import sensitivity_figure, transfer_figure
    figures = [transfer_figure(data, out)] + ([sensitivity_figure(data, out)] if sweep else [])
    report = _write_markdown(data, out, [f.name for f in figures])
    return TransferResult(out, data, report, data["wall_s"])


def _run(jobs, missing, done, out, rollout, workers, scheduler, progress) -> None:
    if not missing:
        return
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(jobs), initial=len(jobs) - len(missing), unit="rollout", desc="transfer",
                   dynamic_ncols=True)
    try:
        with RolloutRunner(rollout, local_workers(workers), scheduler) as runner:
            for k, result in runner.as_completed([jobs[key][3] for key in missing]):
                key = missing[k]
                label, kind, seed, _ = jobs[key]
                record = {"key": key, "label": label, "policy": kind, **result}
                append_line(out / RESULTS, dumps(record, default=float))     # whole line at once: resumable
                done[key] = record
                if bar is not None:
                    bar.update(1)
    finally:
        if bar is not None:
            bar.close()


def _report_data(scen, labelled, sweep, seeds, seeds_of, done, source, wall, command, resumed) -> dict:
    runs = {(r["label"], r["policy"], r["seed"]): r for r in done.values()}
    nominal = _summarise(NOMINAL, runs, seeds_of[NOMINAL], None)
    g0 = nominal["gain"]
    reference = g0 if math.isfinite(g0) and g0 > 0 else None    # a policy that gains nothing keeps nothing
    sweep_labels = {label for label, *_ in sweep}
    plants = {label: _summarise(label, runs, seeds_of[label], reference) for label, _ in labelled
              if label not in sweep_labels}
    data = {"scenario": scen.name, "duration_s": scen.duration, "terrain_seeds": seeds,
            "terrains": len(seeds), "stochastic_ground": bool(scen.model.terrain.stochastic), **source, "plants": plants,
            "gain_reference": "nominal" if reference is not None else None,
            # a plant the policy fell on, else the lowest gain (a plant without one counts as the worst): the
            # lowest gain kept when nominal has a positive gain, still defined when it has none; a fall first,
            # since a run cut short by a fall can still show a CoT, and a good one
            "worst_plant": min(plants, key=lambda k: (plants[k]["failures"] == 0, _or(plants[k]["gain"], -math.inf))),
            "total_failures": sum(p["failures"] for p in plants.values()),
            "command": command, "wall_s": wall, "rollouts": len(done), "rollouts_resumed": resumed}
    if sweep:
        rows = []
        for label, key, value, _ in sweep:
            s = _summarise(label, runs, seeds_of[label], reference)
            rows.append({"parameter": key, "value": value, "gain": s["gain"], "gain_kept": s["gain_kept"],
                         "gain_cost": g0 - s["gain"], "failures": s["failures"]})
        data["sensitivity"] = sorted(rows, key=lambda r: -_or(r["gain_cost"], math.inf))
    return data


def _or(x, default):
    return x if x is not None and math.isfinite(x) else default


def _cell(x, fmt: str) -> str:
    return "–" if x is None or not math.isfinite(x) else format(x, fmt)


def _write_markdown(data: dict, out: Path, figures: list[str]) -> Path:
    n = len(data["plants"])
    lines = [f"# Transfer: {data['policy']} on {n} plant{'s' if n > 1 else ''}", "",
             f"Scenario {data['scenario']} ({data['duration_s']:g} s rollouts), {data['terrains']} terrain(s) "
             f"(seeds {', '.join(map(str, data['terrain_seeds']))}), the same for baseline, policy and every plant"
             + ("." if data["stochastic_ground"] or data["terrains"] == 1 else
                " that draws from the seed (floor plates, sensor noise, CAN jitter); on this flat ground every "
                "other plant runs once, exactly."),
             "", f"Command: `{data['command'] or 'hyq_cosim.transfer(...)'}`  ", f"Wall time: {data['wall_s']:.0f} s"
             + (f" (over its sessions: {data['rollouts_resumed']} of {data['rollouts']} rollouts ran before the last "
                "one)" if data["rollouts_resumed"] else ""), "",
             "| plant | CoT baseline | CoT policy | gain | gain kept | speed [m/s] | falls (baseline's) | "
             "clearance [cm] | torque / limit | pressure / supply |", "|---|---|---|---|---|---|---|---|---|---|"]
    for name, p in data["plants"].items():
        m = p["margins"]
        clearance = m["min_swing_clearance_m"]
        lines.append(f"| {name} | {_cell(p['cot_baseline'], '.3f')} | {_cell(p['cot_policy'], '.3f')} | "
                     f"{_cell(100 * p['gain'], '+.1f')} % | {_cell(p['gain_kept'], '.2f')} | "
                     f"{_cell(p['speed'], '.3f')} | "
                     f"{p['failures']} ({p['baseline_failures']}) | "
                     f"{_cell(None if clearance is None else 100 * clearance, '.1f')} | "
                     f"{_cell(m['peak_torque_ratio'], '.2f')} | {_cell(m['peak_pressure_ratio'], '.2f')} |")
    lines += ["", "gain = 1 - CoT policy / CoT baseline on that plant; gain kept = gain / gain on nominal; falls: "
              "the policy's falls and damage over the terrains (the baseline's in brackets; a run that fell in its "
              "acceleration phase has no CoT: –); margins: the policy's lowest swing clearance, peak applied "
              "torque / limit, peak chamber pressure / supply (cosim/metrics.py).", ""]
    if "sensitivity" in data:
        lines += ["## Sensitivity (one parameter at a time at an end of its range, the rest nominal)", "",
                  "| parameter | value | gain | gain cost | falls |", "|---|---|---|---|---|"]
        for r in data["sensitivity"]:
            lines.append(f"| {r['parameter']} | {r['value']:g} | {_cell(100 * r['gain'], '+.1f')} % | "
                         f"{_cell(100 * r['gain_cost'], '+.1f')} pts | {r['failures']} |")
        lines.append("")
    lines += [f"![{f}]({f})" for f in figures]
    path = out / "transfer.md"
    path.write_text("\n".join(lines) + "\n")
    return path

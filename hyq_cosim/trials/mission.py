"""A mission trotted through a policy library, and the same mission with one policy (issue 25).

:func:`run_mission` rehearses a :class:`~hyq_cosim.cosim.mission.Mission` with
:func:`~hyq_cosim.trials.command.follow_command` (simulated CAN boards, the supervisor's checks live) and
measures what the mission asks of it:
- **speed**: each target's steady part (``segments``: from 2 s after the command first held it);
- **terrain read**: the class the robot read from its own signals against the ground under its feet
  (every 0.1 s of the steady parts; where the feet straddle the stone field's edge nothing is scored);
- **mission CoT**: the joints' mechanical work over the distance walked, from the end of the start-up
  ramp to the end, ``sum |tau qd| dt / (m g d)``: one number for the whole mission, whatever the gait.

:func:`compare_mission` runs the mission through the library and, for comparison, with single policies:
the scenario's hand-tuned baseline and each of the library's learned policies alone (:class:`SinglePolicy`:
one gait for the whole mission, its step length scaled with the commanded speed), on the same stones.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from controllers.rcf import Params
from controllers.terrain import TERRAIN_CLASSES

STEP_LENGTH = Params.index("step_length")
SPEED_TOLERANCE = 0.05          # the "speed within 5 % in each steady segment"


class SinglePolicy:
    """One policy at every speed and on every terrain, as a library would serve it: its learning variables
    unchanged but for the step length, scaled with the commanded speed (so its nominal speed Ls f / D keeps
    its ratio to the desired one, as the hand-tuned baselines are made: step length v D / f)."""

    def __init__(self, params, speed: float, label: str, speeds: tuple[float, float] = (0.05, 1.5)):
        if not speed > 0:
            raise ValueError(f"speed = {speed!r}: the desired speed [m/s] the policy was made for, > 0")
        self.params, self.speed, self.label = np.asarray(params, float).copy(), float(speed), label
        self.terrains = TERRAIN_CLASSES
        self._speeds = [float(speeds[0]), float(speeds[1])]

    def speeds(self, terrain: str) -> list[float]:
        return list(self._speeds)

    def policy(self, speed: float, terrain: str) -> np.ndarray:
        p = self.params.copy()
        p[STEP_LENGTH] *= speed / self.speed
        return p


def mission_measures(mission, summary: dict, session, rows, total_mass: float, gravity: float) -> dict:
    """What :func:`run_mission` reports from a finished trot's telemetry ``rows`` and ``session``."""
    t = rows["t"]
    period = session.period
    forward = rows["vx"] * np.cos(rows["yaw"]) + rows["vy"] * np.sin(rows["yaw"])
    qd = np.column_stack([rows[f"qd{j}"] for j in range(12)])
    tau = np.column_stack([rows[f"tau{j}"] for j in range(12)])
    keep = t >= session.ramp
    distance = float(np.sum(forward[keep]) * period)
    work = float(np.abs(qd[keep] * tau[keep]).sum() * period)
    cot = work / (total_mass * gravity * distance) if distance > 1e-3 else math.inf
    # the terrain read, every 0.1 s of each steady part, against the ground under the feet there
    com_x = rows["com_x"]
    samples = []
    for seg in summary["segments"]:
        if seg["from_s"] is None:
            continue
        for c in session.changes:
            if seg["from_s"] <= c["t"] < seg["to_s"]:
                k = min(int(np.searchsorted(t, c["t"] - 0.5 * period)), len(t) - 1)    # the row of that tick
                truth = str(mission.ground_truth(com_x[k])) if np.isfinite(com_x[k]) else ""
                if truth:
                    samples.append((c["t"], truth, c["label"]))
    right = sum(label == truth for _, truth, label in samples)
    speeds = [s["speed_error"] for s in summary["segments"]]
    return {"mission_cot": cot, "distance_m": distance, "mechanical_work_J": work,
            "speed_within_tolerance": all(math.isfinite(e) and abs(e) <= SPEED_TOLERANCE for e in speeds),
            "terrain_read": {"samples": len(samples), "right": right,
                             "share_right": right / len(samples) if samples else math.nan,
                             "wrong_at_s": [t for t, truth, label in samples if label != truth]}}


def run_mission(source, mission, out, *, label: str = "library") -> dict:
    """``mission`` (a Mission, or a name / path for :func:`~hyq_cosim.cosim.mission.load_mission`) trotted
    through ``source`` (a :class:`~hyq_cosim.tuning.library.PolicyLibrary` or a :class:`SinglePolicy`) into
    the trial directory ``out``; ``mission.json`` there holds the trial's summary and the measures above."""
    from hyq_cosim.cosim.mission import Mission, load_mission
    from hyq_cosim.robot.description import load_hyq
    from hyq_cosim.rundir import write_json
    from hyq_cosim.trials.command import follow_command
    from hyq_cosim.trials.trial import trial_dir
    mission = mission if isinstance(mission, Mission) else load_mission(mission)
    out = trial_dir(out, f"runs/{mission.name}")        # never over an earlier trial's CAN log
    s = follow_command(source, list(mission.profile), duration=mission.duration, out=out, scenario=mission.scenario,
                       start_terrain="flat", keep_session=True, stones_x=mission.stones_x)
    session = s.pop("session")
    rows = np.genfromtxt(out / "telemetry.csv", delimiter=",", names=True)
    result = {"mission": mission.name, "policy": label, "trial_dir": str(out), "status": s["status"],
              "faults": s.get("faults", []), "segments": s["segments"], "stones_x": list(mission.stones_x)}
    if rows.size > 1:
        result.update(mission_measures(mission, s, session, rows, load_hyq().total_mass,
                                       mission.scenario.model.gravity))
    write_json(out / "mission.json", result, default=float)
    return result


def single_policies(library, mission) -> list[SinglePolicy]:
    """The mission's comparison policies: the scenario's hand-tuned baseline and each of the library's
    learned policies alone."""
    from hyq_cosim.tuning.library import context_name
    out = [SinglePolicy(mission.scenario.baseline, mission.scenario.desired_speed, "baseline")]
    out += [SinglePolicy(e.params, e.speed, context_name(e.terrain, e.speed)) for e in library.entries]
    return out


def compare_mission(library, mission, out, *, progress=print) -> dict:
    """``mission`` through ``library`` and with each of :func:`single_policies`, each trot in its own
    trial directory under ``out`` (the same call resumes: a finished trot's ``mission.json`` is reused);
    writes ``comparison.json``, ``comparison.md`` and ``comparison.png`` there. The best single policy is
    the one with the lowest mission CoT among those that finished without a fall or a trip."""
    import json
    import time

    from hyq_cosim.cosim.mission import Mission, load_mission
    from hyq_cosim.rundir import claim_run_dir, next_free_dir, write_json
    mission = mission if isinstance(mission, Mission) else load_mission(mission)
    inputs = comparison_inputs(library, mission)
    recorded = Path(out) / "comparison-inputs.json"
    if recorded.exists() and json.loads(recorded.read_text()) != inputs:      # before any trot
        raise ValueError(f"{out} holds a comparison of another library or mission (comparison-inputs.json); "
                         "give another --out, or the same library and mission to resume it")
    out = claim_run_dir(out, "mission")
    write_json(recorded, inputs)
    t0 = time.perf_counter()
    runs = [("library", library)] + [(p.label, p) for p in single_policies(library, mission)]
    results = {}
    for k, (label, source) in enumerate(runs, 1):
        done = out / label / "mission.json"
        if done.exists():
            results[label] = json.loads(done.read_text())
            continue
        where = out / label if not (out / label / "frames.blf").exists() else next_free_dir(out / label)
        if progress:
            progress(f"{mission.name} [{k}/{len(runs)}] {label}: trotting {mission.duration:g} s into {where}")
        results[label] = {**run_mission(source, mission, where, label=label), "trial_dir": str(where)}
        if where != out / label:          # an interrupted trot's directory is kept; the finished one is named
            write_json(out / label / "mission.json", results[label], default=float)
    cot = {k: _finite(r.get("mission_cot")) for k, r in results.items()}      # a walk of no distance: inf
    walked = {k: cot[k] for k, r in results.items() if k != "library" and r["status"] == "ok"}
    best = min(walked, key=walked.get) if walked else None
    lib = results["library"]
    ok = lib["status"] == "ok"                     # a trot that fell or tripped beats nothing
    share = (lib.get("terrain_read") or {}).get("share_right")
    verdict = {
        "no_fall": ok,
        "speed_within_5_percent": ok and bool(lib.get("speed_within_tolerance")),
        "terrain_right_share": share,
        "terrain_right_95_percent": ok and share is not None and share >= 0.95,
        "best_single_policy": best,
        "cot_below_best_single_policy": ok and best is not None and cot["library"] < walked[best],
        "cot_below_baseline": ok and (results["baseline"]["status"] != "ok" or cot["library"] < cot["baseline"])}
    report = {"mission": mission.name, "source": mission.source, "profile": [list(p) for p in mission.profile],
              "duration_s": mission.duration, "stones_x": list(mission.stones_x),
              "seed": mission.scenario.model.terrain.seed, "verdict": verdict,
              "runs": {k: {x: r.get(x) for x in ("status", "mission_cot", "distance_m", "speed_within_tolerance",
                                                  "terrain_read", "segments", "faults")} for k, r in results.items()},
              "wall_s": time.perf_counter() - t0}
    write_json(out / "comparison.json", report, default=float)
    (out / "comparison.md").write_text(comparison_markdown(report))
    comparison_figure(report, out / "comparison.png")
    return report


def _finite(x) -> float:
    """A recorded CoT (None where JSON held inf or NaN) as a number to compare: inf unless finite."""
    return float(x) if isinstance(x, (int, float)) and math.isfinite(x) else math.inf


def comparison_inputs(library, mission) -> dict:
    """What a comparison's trots depend on, to refuse resuming one with another library or mission: the
    library's policies (not their provenance) and the mission's definition, each as a SHA-256."""
    import hashlib
    import json
    policies = [{"terrain": e.terrain, "speed": e.speed, "params": [float(x) for x in e.params]} for e in library.entries]
    definition = {"name": mission.name, "profile": [list(p) for p in mission.profile], "duration": mission.duration,
                  "stones_x": list(mission.stones_x), "scenario": Path(mission.scenario.source).name,
                  "seed": mission.scenario.model.terrain.seed}
    digest = lambda d: hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()
    return {"library_policies_sha256": digest(policies), "mission_sha256": digest(definition)}


def _cell(x, fmt="{:.3f}") -> str:
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else fmt.format(x)


def comparison_markdown(report: dict) -> str:
    v = report["verdict"]
    lines = [f"# {report['mission']}: the library against single policies", "",
             f"Profile {', '.join(f'{v:g} m/s from {t:g} s' for t, v in report['profile'])}; {report['duration_s']:g} s; "
             f"stones over x = {report['stones_x'][0]:g} … {report['stones_x'][1]:g} m (seed {report['seed']}), flat "
             "before and after. Mission CoT: the joints' mechanical work over the distance walked after the start-up "
             "ramp. Single policies: one gait for the whole mission, its step length scaled with the command.", "",
             "| policy | status | mission CoT | distance [m] | speed per steady part (error) | terrain read right |",
             "|---|---|---|---|---|---|"]
    for label, r in report["runs"].items():
        segs = ", ".join(f"{s['target']:g}: {_cell(s['speed_error'], '{:+.1%}')}" for s in r["segments"] or [])
        tr = r.get("terrain_read") or {}
        lines.append(f"| {label} | {r['status']} | {_cell(r.get('mission_cot'))} | {_cell(r.get('distance_m'), '{:.1f}')} "
                     f"| {segs} | {tr.get('right', '–')} of {tr.get('samples', '–')} |")
    lines += ["", "**The library's mission:** " + "; ".join([
        "no fall" if v["no_fall"] else "FELL or tripped",
        "speed within 5 % in every steady part" if v["speed_within_5_percent"] else "a steady part's speed off by more than 5 %",
        f"terrain read right in {_cell(v['terrain_right_share'], '{:.1%}')} of the steady samples",
        f"mission CoT {'below' if v['cot_below_best_single_policy'] else 'NOT below'} the best single policy's "
        f"({v['best_single_policy']})",
        f"{'below' if v['cot_below_baseline'] else 'NOT below'} the baseline's"]) + ".", ""]
    return "\n".join(lines)


def comparison_figure(report: dict, path: Path) -> Path:
    """``comparison.png``: each policy's mission CoT (hatched: it fell or tripped)."""
    from hyq_cosim.figures.canvas import save_figure, subplots
    labels = list(report["runs"])
    cots = [report["runs"][k].get("mission_cot") or math.nan for k in labels]
    ok = [report["runs"][k]["status"] == "ok" for k in labels]
    fig, ax = subplots(figsize=(7.5, 3.6))
    bars = ax.bar(range(len(labels)), [c if math.isfinite(c) else 0.0 for c in cots],
                  color=["C2" if k == "library" else "C0" for k in labels])
    for bar, walked in zip(bars, ok):
        if not walked:
            bar.set_hatch("//")
            bar.set_alpha(0.4)
    ax.set_xticks(range(len(labels)), labels, rotation=30, ha="right", fontsize=8)
    ax.set(ylabel="mission CoT [-]", title=f"{report['mission']}: the library and single policies (hatched: fell or tripped)")
    ax.grid(alpha=0.3, axis="y")
    return save_figure(fig, path)

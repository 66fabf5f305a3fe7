"""The model learns from the robot, in one command: trial on a plant -> calibrate -> learn on the calibrated
model -> trial again, beside the policy learned on the nominal model.

    python -m hyq_cosim.calibrate --loop hyq-2017 --scenario flat-0.5 --out runs/loop

A plant variant stands in for the robot nobody knows the parameters of (docs/plants.md). Every trial is a
rehearsal: the hardware trial's code path against simulated boards driving that plant (``trial
--rehearse``). The calibration reads only the trial's CAN log. Learning on the calibrated model means
that the co-simulation's plant is the calibrated one (``learn --plants``); the controller and the
learner keep the nominal model, as on the robot. Each step is skipped when its output is already there
and a learning is resumed from its checkpoint, so an interrupted loop goes on where it stopped (a
trial that the interrupt cut short is kept aside as ``trial-NAME.interrupted`` and run again).

Writes ``loop.json``, ``loop.md`` and ``loop.png`` (the CoT and speed of each policy on the plant)."""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

FIT_TRIAL_S = 6.0               # the calibration trial: the robot fit needs 5 s of driven trot
TRIAL_S = 10.0                  # each policy's trial on the plant
POLICIES = ("baseline", "nominal-learned", "calibrated-learned")


def _learn(scenario, run_dir: Path, workers, learn_kwargs: dict, plants=None) -> dict:
    from hyq_cosim.tuning.run import CHECKPOINT, learn, resume
    if (run_dir / "summary.json").exists():
        return json.loads((run_dir / "summary.json").read_text())
    if (run_dir / CHECKPOINT).exists():
        return resume(run_dir, workers=workers).summary
    return learn(scenario, plants=plants, out=run_dir, workers=workers, **learn_kwargs).summary


INTERRUPTED = ("interrupted", "terminated")


def _rehearse(scenario, out: Path, duration: float, plant, params=None) -> dict:
    from hyq_cosim.rundir import next_free_dir
    from hyq_cosim.trials.trial import rehearse
    if (out / "summary.json").exists():
        summary = json.loads((out / "summary.json").read_text())
        if summary["status"] not in INTERRUPTED:
            return summary
        # a trial Ctrl-C ended is no result: kept aside (a CAN log is never replaced), then trialled anew
        out.rename(next_free_dir(out.with_name(out.name + ".interrupted")))
    return rehearse(scenario, params=params, duration=duration, out=out, plant=plant).summary


def _check_same_loop(out: Path, truth, scenario: str) -> None:
    """A loop directory resumes only the loop it holds: the same plant (its values) and scenario."""
    from hyq_cosim.rundir import RunDirError
    fit = out / "trial-fit" / "summary.json"
    if not fit.exists():
        return
    summary = json.loads(fit.read_text())
    if summary.get("scenario") != scenario or summary.get("plant", {}).get("values") != dict(truth.values):
        raise RunDirError(f"{out} holds the loop of plant {summary.get('plant', {}).get('name')!r} on "
                          f"{summary.get('scenario')!r}; this is {truth.name!r} on {scenario!r}: give a new --out")


def calibration_loop(plant, *, scenario: str = "flat-0.5", out, workers: int | None = None,
                     fit: str = "actuators,robot", fit_trial_s: float = FIT_TRIAL_S, trial_s: float = TRIAL_S,
                     learn_kwargs: dict | None = None, command: str | None = None) -> dict:
    """The loop on ``plant`` (a shipped name or a plant file), into ``out``. ``learn_kwargs`` go to both
    learnings (e.g. ``max_rollouts`` for a smoke run); ``command`` is recorded in the report. Returns the
    report (also ``out/loop.json``)."""
    from hyq_cosim.calibration import calibrate
    from hyq_cosim.cosim.scenario import load_scenario
    from hyq_cosim.plants import load_plant

    started = time.perf_counter()
    out = Path(out)
    truth = load_plant(plant)                       # a bad name or file is an error before any trial
    load_scenario(scenario)
    if fit_trial_s < FIT_TRIAL_S and "robot" in fit:
        raise ValueError(f"fit_trial_s = {fit_trial_s}: the robot fit needs a calibration trial of at least "
                         f"{FIT_TRIAL_S} s (1 s of start-up, then a fitted and a held-out half)")
    if not trial_s > 2.0:
        raise ValueError(f"trial_s = {trial_s}: each policy's trial must be longer than the 2 s the cost discards")
    from hyq_cosim.rundir import claim_run_dir
    claim_run_dir(out, "calibration-loop")          # never into another command's directory
    _check_same_loop(out, truth, scenario)
    learn_kwargs = dict(learn_kwargs or {})
    steps = {}
    fit_trial = _rehearse(scenario, out / "trial-fit", fit_trial_s, truth)
    if fit_trial["status"] != "ok":
        raise RuntimeError(f"the calibration trial on {truth.name} ended '{fit_trial['status']}' "
                           f"({out / 'trial-fit'}): nothing to calibrate from")
    steps["calibration trial"] = str(out / "trial-fit")
    if not (out / "calibration" / "plant.toml").exists():
        calibrate([out / "trial-fit"], fit=fit, out=out / "calibration", workers=workers)
    calibrated = load_plant(out / "calibration" / "plant.toml")
    report_cal = json.loads((out / "calibration" / "calibration.json").read_text())
    learnings = {"nominal-learned": _learn(scenario, out / "learn-nominal", workers, learn_kwargs),
                 "calibrated-learned": _learn(scenario, out / "learn-calibrated", workers, learn_kwargs,
                                              plants=[str(out / "calibration" / "plant.toml")])}
    policies = {"baseline": None, "nominal-learned": out / "learn-nominal",
                "calibrated-learned": out / "learn-calibrated"}
    trials = {name: _rehearse(scenario, out / f"trial-{name}", trial_s, truth, params=params)
              for name, params in policies.items()}
    base_cot = trials["baseline"].get("cot_mech")
    rows = []
    for name in POLICIES:
        s = trials[name]
        cot = s.get("cot_mech")
        gain = (1 - cot / base_cot) if (s["status"] == "ok" and cot and base_cot) else None
        rows.append({"policy": name, "status": s["status"], "duration_s": s.get("duration_s"), "cot_mech": cot,
                     "mean_speed_mps": s.get("mean_speed_mps"),
                     "gain_vs_baseline": gain, "tau_ff_saturated_cycles": s.get("tau_ff_saturated", {}).get("cycles"),
                     "faults": [f["cause"] for f in s.get("faults", [])], "trial": str(out / f"trial-{name}")})
    previous = out / "loop.json"                 # a rerun adds its wall time to the loop's
    earlier = json.loads(previous.read_text()).get("wall_s", 0.0) if previous.exists() else 0.0
    report = {"plant": truth.to_dict(), "scenario": scenario, "fit": fit, "fit_trial_s": fit_trial_s, "trial_s": trial_s,
              "calibrated_plant": dict(calibrated.values),
              # the truth of each fitted key as the plant resolves it (a robot-wide actuators.NAME applies to
              # every kind's actuators.KIND.NAME; a key the plant does not set is the model's)
              "truth": {p["key"]: truth.get(p["key"]) for p in report_cal.get("robot", {}).get("parameters", [])
                        + report_cal.get("parameters", [])},
              "calibration": {"robot": report_cal.get("robot", {}).get("parameters", []),
                              "actuators": report_cal.get("parameters", [])},
              "learnings": {k: {key: v.get(key) for key in ("rollouts", "updates", "converged", "cot_improvement",
                                                            "learned_cot", "baseline_cot", "wall_s")}
                            for k, v in learnings.items()},
              "trials": rows, "command": command,
              "wall_s": earlier + time.perf_counter() - started}
    (out / "loop.json").write_text(json.dumps(report, indent=2, default=_json_default) + "\n")
    (out / "loop.md").write_text(_markdown(report))
    _figure(report, out / "loop.png")
    return report


def _json_default(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return float(value)


def _fmt(value, spec: str, empty: str = "-") -> str:
    return empty if value is None or (isinstance(value, float) and not math.isfinite(value)) else format(value, spec)


def _markdown(r: dict) -> str:
    plant = r["plant"]["name"]
    lines = [f"# Calibration loop on `{plant}` ({r['scenario']})", "",
             f"Command: `{r['command'] or 'hyq_cosim.calibration.loop.calibration_loop(...)'}`; wall time "
             f"{r['wall_s'] / 60:.1f} min (summed over the invocations that built it; a rerun skips finished "
             "steps).", "",
             f"1. A {r['fit_trial_s']:.0f} s rehearsal of the baseline gait on `{plant}` (the stand-in robot).",
             f"2. `calibrate --fit {r['fit']}` from its CAN log only:", ""]
    lines += ["| parameter | model | truth (the plant's) | estimate | 95 % interval | identifiable |",
              "|---|---|---|---|---|---|"]
    for p in r["calibration"]["robot"] + r["calibration"]["actuators"]:
        lo, hi = p["ci95"]
        t = r["truth"][p["key"]]
        lines.append(f"| `{p['key']}` | {p['nominal']:.4g} | {t:.4g} | "
                     f"{p['estimate']:.4g} | {_fmt(lo, '.4g')}, {_fmt(hi, '.4g')} | {'yes' if p['identifiable'] else 'no'} |")
    lines += ["", "3. Learning (PI², the scenario's defaults) on the nominal model and on the calibrated one "
              "(`learn --plants calibration/plant.toml`; the controller and the learner keep the nominal model):", "",
              "| learning | rollouts | converged | CoT in its own model: baseline → learned | wall |", "|---|---|---|---|---|"]
    for k, v in r["learnings"].items():
        lines.append(f"| {k} | {v['rollouts']} | {v['converged']} | {_fmt(v['baseline_cot'], '.4f')} → "
                     f"{_fmt(v['learned_cot'], '.4f')} | {_fmt(v['wall_s'], '.0f')} s |")
    lines += ["", f"4. A {r['trial_s']:.0f} s rehearsal of each policy on `{plant}`:", "",
              "| policy | status | duration [s] | CoT (mechanical) | gain vs baseline | speed [m/s] | saturated τ_ff cycles |",
              "|---|---|---|---|---|---|---|"]
    for t in r["trials"]:
        gain = _fmt(None if t["gain_vs_baseline"] is None else 100 * t["gain_vs_baseline"], "+.1f")
        lines.append(f"| {t['policy']} | {t['status']} | {_fmt(t['duration_s'], '.2f')} | {_fmt(t['cot_mech'], '.4f')} | "
                     f"{gain}{' %' if gain != '-' else ''} | "
                     f"{_fmt(t['mean_speed_mps'], '.3f')} | {t['tau_ff_saturated_cycles']} |")
    lines += ["", "A trial that did not end `ok` was cut short: its CoT and speed are those of its first seconds, "
              "and it has no gain.", "", "![CoT and speed of each policy on the plant](loop.png)", ""]
    return "\n".join(lines)


def _figure(r: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = [t["policy"] for t in r["trials"]]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for ax, key, label in zip(axes, ("cot_mech", "mean_speed_mps"), ("CoT (mechanical)", "mean forward speed [m/s]")):
        # a trial cut short has no bar, only its status
        values = [t[key] if t["status"] == "ok" and t[key] is not None else 0.0 for t in r["trials"]]
        bars = ax.bar(names, values, color=["0.6", "tab:orange", "tab:blue"])
        for bar, t in zip(bars, r["trials"]):
            if t["status"] != "ok":
                ax.annotate(t["status"], (bar.get_x() + bar.get_width() / 2, 0.0), ha="center", va="bottom",
                            rotation=90, fontsize=8, color="tab:red")
        ax.set_ylabel(label)
        ax.tick_params(axis="x", labelrotation=15)
    axes[0].set_title(f"on {r['plant']['name']}, {r['scenario']}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

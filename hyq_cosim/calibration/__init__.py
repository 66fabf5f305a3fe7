"""Calibration from trial logs: the actuator parameters of each joint kind fitted to what the bus carried.

    import hyq_cosim
    result = hyq_cosim.calibrate(["runs/rehearsal"], out="runs/calibration")
    result.plant                        # a Plant: simulate/transfer/trial --rehearse take out/plant.toml
    result.report["parameters"]         # estimate, 95 % interval, identifiable or why not, per parameter
    hyq_cosim.calibrate(["runs/rehearsal"], fit="robot", out="runs/mass")   # trunk mass and CoM: report["robot"]
    hyq_cosim.calibrate(["runs/rehearsal"], fit="actuators,learned", out="runs/net")
    # + a data-driven actuator model: out/learned/actuators-learned.toml, an actuator set of FMUs

See docs/calibration.md: what is fitted, from which signals, and what these logs cannot identify."""
from __future__ import annotations

import json
import math
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hyq_cosim.calibration.log import TrialLog, TrialLogError, read_trial_log
from hyq_cosim.plants import ACTUATOR_KINDS, Plant

FITS = ("actuators", "robot", "learned", "sensing")
LEARNED_DIR = "learned"           # out/learned: the learned actuator FMUs and their set
__all__ = ["calibrate", "CalibrationResult", "TrialLogError", "read_trial_log", "TrialLog", "FITS"]


@dataclass
class CalibrationResult:
    plant: Plant
    report: dict
    out: Path


def _check_parameters(parameters) -> tuple[str, ...]:
    from hyq_cosim.calibration.actuators import DEFAULT_PARAMETERS
    from hyq_cosim.plants.apply import ACTUATOR_NAMES
    names = tuple(DEFAULT_PARAMETERS if parameters is None else parameters)
    bad = [n for n in names if n not in ACTUATOR_NAMES]
    if bad or not names:
        raise ValueError(f"parameters {bad or list(names)}: give actuator parameter names among "
                         f"{', '.join(ACTUATOR_NAMES)} (docs/plants.md)")
    return names


def _check_out(out) -> Path:
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file: give a directory (created if missing)")
    if out.is_dir() and (out / "plant.toml").exists():
        raise ValueError(f"--out {out} already holds a calibration's plant.toml; give a new directory")
    if out.is_dir() and any(out.iterdir()):
        raise ValueError(f"--out {out} holds other files (a trial's or another run's): give a new or empty "
                         "directory, nothing is overwritten")
    return out


def calibrate(trials, *, fit=("actuators",), out, parameters=None, kinds=ACTUATOR_KINDS,
              actuators: str = "hydraulic", max_nfev: int = 40, workers: int | None = 1) -> CalibrationResult:
    """Fit the actuator parameters (``parameters``: names of docs/plants.md's actuator table, per joint kind
    in ``kinds``) to the logs of the trial or rehearsal directories ``trials``; write ``out/plant.toml``,
    ``out/calibration.json`` and ``out/calibration.md``. Every argument and every log is checked before
    the fit starts: a missing directory, a log without feedback, setpoints or pressures, an unknown
    parameter or fit is a ``ValueError`` (:class:`TrialLogError`) that says what would be right.
    ``workers``: processes for the actuator fit's replays (None: all cores; the result is the same). More
    than 1 starts worker processes, which import the main script again: put a script's calls under
    ``if __name__ == "__main__":`` (the command line's default is all cores)."""
    from hyq_cosim.calibration import actuators as A
    from hyq_cosim.calibration import robot as R
    from hyq_cosim.cosim.master import joint_infos
    from hyq_cosim.processes import refuse_in_worker_bootstrap
    from hyq_cosim.robot.description import load_hyq

    refuse_in_worker_bootstrap("hyq_cosim.calibrate")     # a script without its main guard, re-imported by a worker
    if isinstance(trials, (str, Path)):
        trials = [trials]
    trials = list(trials)
    if not trials:
        raise ValueError("no trial directory given: name at least one directory a trial or rehearsal wrote")
    fit = tuple(fit.split(",")) if isinstance(fit, str) else tuple(fit)
    unknown = [f for f in fit if f not in FITS]
    if unknown or not fit:
        raise ValueError(f"--fit {','.join(fit)}: this calibration fits {', '.join(FITS)} (comma-separated; "
                         "docs/calibration.md)")
    names = _check_parameters(parameters)
    kinds = tuple(kinds)
    if not kinds or any(k not in ACTUATOR_KINDS for k in kinds):
        raise ValueError(f"kinds {list(kinds)}: give joint kinds among {', '.join(ACTUATOR_KINDS)}")
    from hyq_cosim.tuning.runner import local_workers
    workers = local_workers(workers)
    out = _check_out(out)
    logs = [read_trial_log(t) for t in trials]
    if "learned" in fit and logs and any(abs(log.period - logs[0].period) > 1e-12 for log in logs):
        raise TrialLogError("the learned actuator model is fitted to logs of one cycle period; got "
                            f"{sorted({log.period for log in logs})} s")
    robot = load_hyq()
    if "actuators" in fit or "learned" in fit:
        for log in logs:
            A.split(log)                    # enough driven cycles, before any replay
    if "robot" in fit:
        R.check_logs(logs)                  # IMU frames and a long enough steady part, before any fit
    if "sensing" in fit:
        from hyq_cosim.calibration.sensing import check_logs
        check_logs(logs)
    existed = out.is_dir()                  # empty if so (_check_out): an interrupted fit leaves it as it was
    try:
        started = time.perf_counter()
        report = {"trials": [str(t) for t in trials], "fit": list(fit), "actuator_set": actuators, "parameters": [],
                  "held_out": [],
                  "signals": "FB (q, qd, tau at every SYNC), SP_POS/VEL/TAU/KP/KD (setpoints), FB_HYD (p_A, p_B), "
                             "IMU (roll, pitch and their rates)"}
        values = {}
        if "actuators" in fit:
            problem = A.Problem(logs, actuators, names, kinds, joint_infos(robot), robot.joint_lower, robot.joint_upper,
                                robot.joint_effort)
            result = A.fit(problem, max_nfev=max_nfev, workers=workers)
            actuator_plant = problem.plant(result["x"], name="calibrated")
            values.update(actuator_plant.values)
            report.update({"parameters": result["estimates"],
                           "held_out": [_held_out(problem, actuator_plant, log) for log in logs],
                           "optimiser": {k: result[k] for k in ("cost_nominal", "cost", "nfev", "status", "message",
                                                                "residuals")},
                           "pressure_scale_pa": A.PRESSURE_SCALE, "warm_up_s": A.WARM_UP})
        if "learned" in fit:
            from hyq_cosim.calibration import learned as L
            report["learned"] = L.fit_learned(logs, joint_infos(robot), robot.joint_lower, robot.joint_upper,
                                              robot.joint_effort, out / LEARNED_DIR, A.split)
            report["learned"]["held_out"] = [
                _held_out_learned(log, out / LEARNED_DIR / L.SET_FILE, joint_infos(robot), robot) for log in logs]
        if "sensing" in fit:
            from hyq_cosim.calibration.sensing import fit_sensing
            report["sensing"] = fit_sensing(logs, joint_infos(robot))
            # the plant takes the identifiable noise levels (and the gyro's bias when identifiable); the rest stay
            # the model's (no error), as the report says
            values.update({p["key"]: p["estimate"] for p in report["sensing"]["parameters"] if p["identifiable"]})
        if "robot" in fit:
            report["robot"] = R.fit_robot(logs, robot)
            # every estimate goes into the plant, as for the actuators (c_z is not estimated); the report says
            # which are identifiable
            values.update({p["key"]: p["estimate"] for p in report["robot"]["parameters"] if p["key"] in R.ROBOT_KEYS})
        plant = Plant("calibrated", values)
        report["seconds"] = time.perf_counter() - started
        out.mkdir(parents=True, exist_ok=True)
        _write_plant(out / "plant.toml", plant, report)
        (out / "calibration.json").write_text(json.dumps(_strict(report), indent=2) + "\n")
        (out / "calibration.md").write_text(_markdown(report))
        return CalibrationResult(plant, report, out)
    except BaseException:                   # Ctrl-C or an error: nothing half-written that blocks a rerun
        if existed:
            for child in out.iterdir():
                shutil.rmtree(child) if child.is_dir() else child.unlink()
        else:
            shutil.rmtree(out, ignore_errors=True)
        raise


def _held_out(problem, plant, log: TrialLog) -> dict:
    """Torque RMS error per joint kind on the held-out half, nominal model beside the calibrated one."""
    from hyq_cosim.calibration import actuators as A
    from hyq_cosim.plants import NOMINAL
    warm, middle, last = A.split(log)
    first = log.driven_range()[0]
    kinds = A.kind_index(problem.joints)
    row = {"trial": str(log.path), "cycles": last - middle}
    for label, p in (("nominal", NOMINAL), ("calibrated", plant)):
        replayed = A.simulate_log(problem, p, log, first, last)
        tau, pressure = A.residual_blocks(problem, replayed, log, middle, last, first, weighted=False)
        row[label] = {kind: {"tau_rms_nm": float(np.sqrt(np.mean(tau[:, kinds == i] ** 2))),
                             "pressure_rms_pa": float(A.PRESSURE_SCALE * np.sqrt(np.mean(
                                 np.concatenate([p_[:, kinds == i].ravel() for p_ in pressure]) ** 2)))}
                      for i, kind in enumerate(ACTUATOR_KINDS)}
    return row


def _held_out_learned(log: TrialLog, set_path: Path, joints, robot) -> dict:
    """Torque RMS error per joint kind on the held-out half of the learned FMUs' own replay."""
    from hyq_cosim.calibration import actuators as A
    from hyq_cosim.calibration import learned as L
    warm, middle, last = A.split(log)
    first = log.driven_range()[0]
    replayed = L.replay_learned(log, set_path, joints, first, last, robot.joint_lower, robot.joint_upper,
                                robot.joint_effort)
    error = replayed["tau"][middle - first - 1:last - first - 1] - log.tau[middle:last]
    kinds = A.kind_index(joints)
    return {"trial": str(log.path), "cycles": last - middle,
            "learned": {kind: {"tau_rms_nm": float(np.sqrt(np.mean(error[:, kinds == i] ** 2)))}
                        for i, kind in enumerate(ACTUATOR_KINDS)}}


def _strict(value):
    """JSON without NaN or infinity (null instead)."""
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _write_plant(path: Path, plant: Plant, report: dict) -> None:
    by_table: dict[str, list[str]] = {}
    for key, value in plant.values.items():
        table, name = key.rsplit(".", 1)            # robot.trunk_mass, actuators.haa.flow_gain_scale
        by_table.setdefault(table, []).append(f"{name} = {value!r}")
    lines = ['name = "calibrated"',
             f'description = "{" and ".join(report["fit"])} parameters fitted to {len(report["trials"])} trial '
             f'log(s) by hyq_cosim.calibrate; calibration.md says which are identifiable"',
             f'source = "{", ".join(report["trials"])}"', ""]
    for table in ["robot", "sensing"] + [f"actuators.{kind}" for kind in ACTUATOR_KINDS]:
        if table in by_table:
            lines += [f"[{table}]", *by_table[table], ""]
    path.write_text("\n".join(lines))


def _markdown(report: dict) -> str:
    lines = ["# Calibration", "", f"Trials: {', '.join(report['trials'])}; fitted: {', '.join(report['fit'])} "
             f"on the `{report['actuator_set']}` set; signals: {report['signals']}.", ""]
    if report["parameters"]:
        lines += _parameter_table(report["parameters"])
        lines += ["", "Held-out half of each log: joint-torque RMS error [N m] (chamber pressure RMS error [MPa]).", "",
                  "| trial | kind | nominal model | calibrated |", "|---|---|---|---|"]
        for h in report["held_out"]:
            for kind in ACTUATOR_KINDS:
                n, c = h["nominal"][kind], h["calibrated"][kind]
                lines.append(f"| {h['trial']} | {kind} | {n['tau_rms_nm']:.3f} ({n['pressure_rms_pa'] / 1e6:.3f}) | "
                             f"{c['tau_rms_nm']:.3f} ({c['pressure_rms_pa'] / 1e6:.3f}) |")
        o = report["optimiser"]
        lines += ["", f"least_squares: {o['nfev']} evaluations, cost {o['cost_nominal']:.4g} -> {o['cost']:.4g} "
                  f"({o['message']}).", ""]
    if "learned" in report:
        lr = report["learned"]
        by_trial = {h["trial"]: h for h in report["held_out"]}
        lines += ["## A data-driven actuator model (`--fit learned`)", "",
                  f"Per joint kind, a nonlinear FIR model of the board's torque reference and the joint velocity "
                  f"(taps {', '.join(map(str, lr['lags_ms']))} ms back; `fmus/actuator_learned`), fitted by linear "
                  f"least squares to the fitted halves. FMUs and their actuator set: `{LEARNED_DIR}/"
                  f"{lr['actuator_set']}` (`simulate --actuators`, a fidelity ladder's rung).", "",
                  "| kind | samples | static gain | fit RMS [N m] |", "|---|---|---|---|"]
        lines += [f"| {kind} | {k['fitted_samples']} | {k['static_gain']:.3f} | {k['fit_tau_rms_nm']:.3f} |"
                  for kind, k in lr["kinds"].items()]
        c = lr["closed_loop"]
        verdict = ("walks" if c["status"] == "ok" else
                   f"**{c['status']}** ({c['cause']}): do not use this set in a co-simulation")
        lines += ["", f"Closed-loop check: the learned set as the actuators of the nominal robot, the {c['scenario']} "
                  f"baseline for {c['duration_s']:g} s: {verdict}"
                  + (f", mechanical CoT {c['cot_mech']:.4f}, peak |torque| {c['peak_torque_nm']:.1f} N m."
                     if c["status"] == "ok" else "."), ""]
        lines += ["Held-out halves, joint-torque RMS error [N m] of the FMUs' own replay:", "",
                  "| trial | kind | nominal model | calibrated | learned |", "|---|---|---|---|---|"]
        for h in lr["held_out"]:
            physical = by_trial.get(h["trial"])
            for kind in ACTUATOR_KINDS:
                n = f"{physical['nominal'][kind]['tau_rms_nm']:.3f}" if physical else "-"
                c = f"{physical['calibrated'][kind]['tau_rms_nm']:.3f}" if physical else "-"
                lines.append(f"| {h['trial']} | {kind} | {n} | {c} | {h['learned'][kind]['tau_rms_nm']:.3f} |")
        lines.append("")
    if "sensing" in report:
        sn = report["sensing"]
        lines += ["## Sensing: noise levels and the gyro's bias (`--fit sensing`)", "",
                  f"{sn['cycles']} cycles ({sn['blocks']} blocks of {sn['block_s']} s for the intervals); the plant "
                  "file takes the identifiable values.", "", *_parameter_table(sn["parameters"])]
        lines += [_parameter_row(p).replace(f"`{p['key']}`", f"`{p['key']}` ({p['joints'].upper()} joints)", 1)
                  for p in sn["per_kind"].values()]
        lines += ["", "Not identified from these logs: " + "; ".join(f"`{k}` ({why})" for k, why in
                                                                   sn["not_identified"].items()) + ".", ""]
    if "robot" in report:
        r = report["robot"]
        lines += ["## Robot: trunk mass and CoM from the legs' static balance", "",
                  f"{r['samples']} cycles fitted ({r['blocks']} blocks for the intervals); the plant file takes the "
                  "estimates (c_z stays the model's).", "", *_parameter_table(r["parameters"])]
        h = r["held_out"]
        lines += ["", f"Held-out halves ({h['samples']} cycles): mean imbalance of the feet's forces against the weight "
                  f"{h['nominal']['force_n']:.2f} N and of their moment {h['nominal']['moment_nm']:.2f} N m with the "
                  f"model's trunk, {h['calibrated']['force_n']:.2f} N and {h['calibrated']['moment_nm']:.2f} N m "
                  "with the fitted one.", ""]
    lines += [f"{report['seconds']:.1f} s.", ""]
    return "\n".join(lines)


def _parameter_table(params: list[dict]) -> list[str]:
    return ["| parameter | nominal | estimate | 95 % interval | identifiable |", "|---|---|---|---|---|",
            *(_parameter_row(p) for p in params)]


def _parameter_row(p: dict) -> str:
    lo, hi = p["ci95"]
    ok = "yes" if p["identifiable"] else f"no: {p['why_not']}"
    interval = f"[{lo:.4g}, {hi:.4g}]" if math.isfinite(lo) else "-"
    return f"| `{p['key']}` | {p['nominal']:.4g} | {p['estimate']:.4g} | {interval} | {ok} |"

"""Jobs of a study: each a simulation or a learning, recorded as it finishes, resumable, in parallel.

A :class:`Job` is plain data (a key unique in the study, a kind, keyword arguments), so it pickles to a
process pool or a Dask worker and its result is a JSON line in ``jobs.jsonl``. A resumed study skips the
keys already recorded; an interrupted learning job continues from its own checkpoint (learnings are
resumable rollout by rollout). Learnings run with one process each, so a study with more workers than
one learning can use runs several learnings at once: PI²'s parallelism is bounded by its rollouts per
update (2 new + the re-evaluations), a study's by its number of jobs.

Kinds: ``simulate`` (:func:`hyq_cosim.simulate`, its summary), ``learn`` (:func:`hyq_cosim.learn`, its summary
and history) and ``call``: ``kwargs = {"function": "hyq_cosim.studies.MODULE:NAME", "kwargs": {...}}``, a
study's own analysis of a run (it must return plain data); only functions of ``hyq_cosim.studies`` modules.
"""
from __future__ import annotations

import importlib
import json
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hyq_cosim.tuning.runner import RolloutRunner

log = logging.getLogger(__name__)

KINDS = ("simulate", "learn", "call")
CALLABLE_PACKAGE = "hyq_cosim.studies."
SUMMARY_KEYS = ("status", "cause", "mean_speed_mps", "speed_tracking_error", "cot_mech", "cot_hydraulic",
                "foot_tracking_error_m", "cop_com_distance_variance_m2", "max_torque_Nm", "duration_s", "wall_s",
                "realtime_factor", "torque_tracking_rms_Nm", "torque_tracking_rel", "max_chamber_pressure_Pa",
                "min_chamber_pressure_Pa", "cavitation_fraction", "valve_saturation_fraction")


@dataclass(frozen=True)
class Job:
    """``save``: signals of a simulation's recording (``"t"``, ``"tau"``, ... see ``Recorder.SHAPES``) to
    keep as ``out/recordings/<key>.npz``; its path is the result's ``recording``."""
    key: str
    kind: str
    kwargs: dict = field(default_factory=dict)
    save: tuple[str, ...] = ()

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"job {self.key!r}: kind {self.kind!r}; use one of {', '.join(KINDS)}")
        if self.kind == "call":
            _study_function(self.kwargs.get("function"), self.key)


def _study_function(name, key: str):
    """The function a ``call`` job names (``"hyq_cosim.studies.MODULE:NAME"``); a clear error otherwise."""
    module, _, attr = str(name).partition(":")
    if not (module.startswith(CALLABLE_PACKAGE) and attr):
        raise ValueError(f"job {key!r}: function {name!r}; a call job names 'hyq_cosim.studies.MODULE:NAME'")
    return module, attr


def run_job(job: Job, out: str) -> dict:
    """Run one job in this process; returns plain data (never raises: an exception is a result)."""
    import traceback
    t0 = time.perf_counter()
    try:
        if job.kind == "simulate":
            from hyq_cosim.cosim.run import simulate
            result = simulate(**job.kwargs, record=True)
            data = {k: result.summary.get(k) for k in SUMMARY_KEYS}
            data["cycles"] = result.summary.get("cycles", [])
            if job.save:
                path = Path(out) / "recordings" / f"{job.key}.npz"
                path.parent.mkdir(parents=True, exist_ok=True)
                np.savez(path, **{name: result.recording[name] for name in job.save})
                data["recording"] = str(path)
        elif job.kind == "call":
            module, attr = _study_function(job.kwargs["function"], job.key)
            data = getattr(importlib.import_module(module), attr)(**job.kwargs.get("kwargs", {}))
        else:
            from hyq_cosim.tuning.run import CHECKPOINT, learn, resume
            run_dir = Path(out) / "learn" / job.key
            if (run_dir / CHECKPOINT).exists():
                res = resume(run_dir, workers=1, progress=False)
            else:           # a start interrupted before its first checkpoint: begin afresh
                (run_dir / "rollouts.jsonl").unlink(missing_ok=True)
                res = learn(**job.kwargs, workers=1, progress=False, out=run_dir)
            data = {**res.summary, "history": res.history, "run_dir": str(run_dir)}
        data["job_wall_s"] = time.perf_counter() - t0
        return data
    except Exception as exc:
        return {"status": "error", "cause": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(limit=5),
                "job_wall_s": time.perf_counter() - t0}


def load_results(out: Path) -> dict[str, dict]:
    path = out / "jobs.jsonl"
    done = {}
    if path.exists():
        lines = [line for line in path.read_text().splitlines() if line.strip()]
        for n, line in enumerate(lines):
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                if n == len(lines) - 1:      # the line being written when the study was killed: run it again
                    log.warning("%s: ignoring an incomplete last line", path)
                    break
                raise ValueError(f"{path}: line {n + 1} is not valid JSON; the record is corrupt") from None
            done[rec["key"]] = rec["result"]
    return done


def _end_on_a_complete_line(path: Path) -> None:
    """A study killed while writing leaves a last line without its newline: cut it if it is torn (the job
    runs again), end it if it is whole, so the next record starts a line of its own."""
    if not path.exists():
        return
    data = path.read_bytes()
    if not data or data.endswith(b"\n"):
        return
    start = data.rfind(b"\n") + 1
    try:
        json.loads(data[start:])
    except json.JSONDecodeError:
        with open(path, "r+b") as fh:
            fh.truncate(start)
    else:
        with open(path, "ab") as fh:
            fh.write(b"\n")


def run_jobs(jobs: list[Job], out: str | Path, *, workers: int | None = None, scheduler: str | None = None,
             progress=True, description: str = "study") -> dict[str, dict]:
    """Run the jobs not yet recorded in ``out/jobs.jsonl``; returns every job's result by key.

    ``progress``: True (a tqdm bar over the jobs), False, or ``progress(job, result)``, called after each
    job is recorded (a caller's own bar; an exception it raises, e.g. KeyboardInterrupt, stops the study
    with the workers stopped and every finished job kept)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    keys = [j.key for j in jobs]
    if len(set(keys)) != len(keys):
        raise ValueError(f"{description}: job keys must be unique")
    done = load_results(out)
    _end_on_a_complete_line(out / "jobs.jsonl")
    todo = [j for j in jobs if j.key not in done]
    log.info("%s: %d jobs, %d done, %d to run", description, len(jobs), len(jobs) - len(todo), len(todo))
    bar = None
    callback = progress if callable(progress) else None
    if progress is True and todo:
        from tqdm import tqdm
        bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), unit="job", desc=description, dynamic_ncols=True)
    try:
        with RolloutRunner(run_job, workers or os.cpu_count() or 1, scheduler) as runner:
            for k, result in runner.as_completed([(job, str(out)) for job in todo]):
                line = json.dumps({"key": todo[k].key, "result": result}, default=_plain)
                with open(out / "jobs.jsonl", "a") as fh:
                    fh.write(line + "\n")
                done[todo[k].key] = json.loads(line)["result"]     # as a resumed study will read it
                if bar is not None:
                    bar.update(1)
                if callback is not None:
                    callback(todo[k], done[todo[k].key])
    finally:
        if bar is not None:
            bar.close()
    return {k: done[k] for k in keys}


def _plain(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    try:
        return float(x)
    except (TypeError, ValueError):
        return str(x)

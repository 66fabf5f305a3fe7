"""The seed paper's whole study, side by side with its numbers, in one resumable call.

    from hyq_cosim.studies.seed import run_study, resume_study
    result = run_study("tables", out="runs/tables", workers=2)      # -> StudyResult
    result.results["table_ii"], result.report                       # results.json's data, report.md
    resume_study("runs/tables")                                     # after an interrupt

Studies (docs/study.md): ``tables`` (Tables I-II, Figs. 2-5), ``ablation`` (Fig. 6), ``full-cycle``,
``repeats`` (Figs. 7-8), ``gsn`` (Gait Sensitivity Norm), ``table3`` (Table III and Fig. 9 in simulation),
``transfer`` (every learned policy on every scenario, the uneven floor), and ``all``.

A study is two stages of :class:`~hyq_cosim.studies.jobs.Job` s run by
:func:`~hyq_cosim.studies.jobs.run_jobs` into one directory: the learnings, then the evaluations of the
learned policies (which need the learned parameters). Jobs are named by what they compute, so studies
share them (the flat-0.5 learning of ``tables``, the seed's three groups, is the "all groups" run of
``ablation`` and the swing-only run of ``full-cycle``), and ``all`` runs
each once. Every job is recorded as it finishes and a learning is resumable rollout by rollout, so an
interrupted study continues where it stopped; the report is rebuilt from the records, and
``results.json`` holds only what the records determine (no wall times: those are in ``timing.json``),
so a resumed study writes the same ``results.json`` as an uninterrupted one.
"""
from __future__ import annotations

import json
import logging
import math
import time
from pathlib import Path

from hyq_cosim.rundir import claim_run_dir
from hyq_cosim.studies.jobs import Job, load_results, run_jobs
# what a study computes lives in seed_plan (shared with seed_report); its names are this module's API too
from hyq_cosim.studies.seed_plan import (ALGORITHMS, ALL_GROUPS, FULL, FULL_CYCLE_GROUP, NAMES, PLANS, QUICK,  # noqa: F401
                                         STUDIES, STUDY_FILE, STUDY_FORMAT, STUDY_VERSION, Budget, Evaluation,
                                         Plan, StudyResult, check_name, full_cycle_keys, gsn_evaluation, learn_job,
                                         learn_key, materialise, study_plan)
from hyq_cosim.studies.seed_report import write_reports
from hyq_cosim.tuning.cluster import probe_scheduler
from hyq_cosim.tuning.runner import check_workers

log = logging.getLogger(__name__)


# ---- how long -----------------------------------------------------------------------------------
def _scenario_facts(name: str) -> tuple[float, bool, float]:
    from hyq_cosim.cosim.scenario import load_scenario
    s = load_scenario(name)
    return s.duration, s.model.terrain.stochastic, s.discard_time


def job_sim_seconds(job: Job | Evaluation, budget: Budget) -> float:
    """An upper bound of the simulated seconds a job runs (a learning that converges early runs fewer)."""
    kw = job.kwargs
    duration, stochastic, discard = _scenario_facts(kw["scenario"])
    if isinstance(job, Job) and job.kind == "learn":
        d = kw.get("rollout_duration") or duration
        per_update = 8 + (kw.get("validation_terrains") or (3 if stochastic else 1))
        finish = 2 * (kw["heldout_terrains"] if stochastic else 1)
        budget_rollouts = kw["max_rollouts"] or (500 if stochastic else 120)     # None: learn's default
        return (budget_rollouts + per_update + finish) * d
    if job.function.endswith("gsn_response"):
        return 2 * (discard + (2 + 1.5 + kw["cycles_after"]) / 1.4)       # two runs; f >= 1.4 Hz
    return kw.get("duration") or duration


def measure_realtime_factor(seconds: float = 1.0) -> float:
    """Simulated seconds per wall second of one co-simulation on this machine now (flat-0.5)."""
    from hyq_cosim.cosim.run import simulate
    simulate("flat-0.5", duration=0.1)               # set-up and compilation caches out of the measurement
    t0 = time.perf_counter()
    simulate("flat-0.5", duration=seconds)
    return seconds / (time.perf_counter() - t0)


def study_dir(name: str, quick: bool = False, out: str | Path | None = None) -> Path:
    """Where :func:`run_study` puts (or continues) the study: ``out``, or runs/study-NAME[-quick]."""
    return Path(out or f"runs/study-{name}{'-quick' if quick else ''}")


def estimate_study(name: str, *, quick: bool = False, workers: int | None = None,
                   realtime_factor: float | None = None, out: str | Path | None = None) -> dict:
    """Jobs, simulated seconds (an upper bound) and the wall time they take at the measured real-time
    factor on ``workers`` processes (default: all cores). With ``out``, the jobs already recorded there
    are not counted (``remaining_jobs``); with none left, nothing is measured and ``wall_s`` is 0."""
    import os
    budget = QUICK if quick else FULL
    plan = study_plan(name, budget)
    recorded = load_results(Path(out)) if out is not None and Path(out).is_dir() else {}
    learnings = [j for j in plan.learnings if j.key not in recorded]
    remaining = learnings + [j for j in plan.evaluations if j.key not in recorded]
    sim = sum(job_sim_seconds(j, budget) for j in remaining)
    rtf = realtime_factor or (measure_realtime_factor(0.5 if quick else 2.0) if remaining else None)
    workers = workers or os.cpu_count() or 1
    jobs = len(plan.learnings) + len(plan.evaluations)
    return {"study": name, "quick": quick, "learnings": len(plan.learnings), "evaluations": len(plan.evaluations),
            "jobs": jobs, "remaining_jobs": len(remaining), "sim_seconds": sim, "realtime_factor": rtf,
            "workers": workers, "wall_s": sim / rtf / min(workers, max(1, len(learnings))) if remaining else 0.0}


# ---- running ------------------------------------------------------------------------------------
class _Progress:
    """One bar (or callback) over both stages, in simulated seconds, so the ETA weighs a learning as the
    many rollouts it is."""

    def __init__(self, progress, total: float, done: float, jobs: int, jobs_done: int):
        self.callback = progress if callable(progress) else None
        self.total, self.done, self.jobs, self.jobs_done = total, done, jobs, jobs_done
        self.bar = None
        if progress is True:
            from tqdm import tqdm
            self.bar = tqdm(total=round(total), initial=round(done), unit="sim-s", desc="study", dynamic_ncols=True)
            self.bar.set_postfix(jobs=f"{jobs_done}/{jobs}")

    def __call__(self, weight: float) -> None:
        self.done += weight
        self.jobs_done += 1
        if self.bar is not None:
            self.bar.update(round(self.done) - self.bar.n)
            self.bar.set_postfix(jobs=f"{self.jobs_done}/{self.jobs}")
        if self.callback is not None:
            self.callback(self.jobs_done, self.jobs)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _check_study_dir(out: Path, name: str, quick: bool, plant: dict | None = None) -> None:
    path = out / STUDY_FILE
    want = {"format": STUDY_FORMAT, "version": STUDY_VERSION, "name": name, "quick": quick}
    if plant is not None:               # recorded only for a study on a plant: older directories still match
        want["plant"] = plant
    # a study's own directory or a new one: never another command's, nor one holding other files
    claim_run_dir(out, "study")
    if path.exists():
        try:
            have = json.loads(path.read_text())
        except json.JSONDecodeError:
            raise ValueError(f"{path}: not valid JSON; not a study directory") from None
        if {k: have.get(k) for k in (*want, "plant")} != {"plant": None, **want}:
            raise ValueError(f"out = {out} holds the study {have.get('name')!r} (quick={have.get('quick')}, plant "
                             f"{(have.get('plant') or {}).get('name', 'nominal')}); resume that one or choose "
                             f"another directory for {name!r} (quick={quick}, plant "
                             f"{(plant or {}).get('name', 'nominal')})")
    else:
        path.write_text(json.dumps(want, indent=2))


def run_study(name: str, *, out: str | Path | None = None, workers: int | None = None, scheduler: str | None = None,
              quick: bool = False, progress=True, plant=None) -> StudyResult:
    """Run (or continue) the study ``name`` in ``out``; see the module docstring.

    ``workers``: local processes (default: all cores); ``scheduler``: a Dask scheduler address instead.
    ``progress``: True (a bar over simulated seconds with the ETA), False, or ``progress(jobs_done,
    jobs_total)`` called after each job (an exception it raises stops the study; ``resume_study``
    continues it). An existing ``out`` of the same study continues it; of another study is an error.
    ``plant`` (hyq_cosim.plants): every evaluation runs on that simulated robot; the learnings keep the
    model (the learner never sees the plant). Recorded in ``study.json``, so ``resume_study`` keeps it.
    """
    from hyq_cosim.plants import load_plant
    check_name(name)
    plant_record = None if plant is None or load_plant(plant).is_nominal else load_plant(plant).to_dict()
    check_workers(workers)
    budget = QUICK if quick else FULL
    out = study_dir(name, quick, out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"out = {out} is an existing file; give a directory")
    probe_scheduler(scheduler)
    _check_study_dir(out, name, quick, plant_record)
    plan = study_plan(name, budget)
    weight = {j.key: job_sim_seconds(j, budget) for j in plan.learnings + plan.evaluations}
    recorded = load_results(out)
    done_w = sum(w for k, w in weight.items() if k in recorded)
    bar = _Progress(progress, sum(weight.values()), done_w, len(weight), sum(k in recorded for k in weight))
    log.info("study %s%s: %d learnings, %d evaluations, %d recorded; directory %s", name, " (quick)" if quick else "",
             len(plan.learnings), len(plan.evaluations), bar.jobs_done, out)
    step = (lambda job, result: bar(weight[job.key])) if progress is not False else False
    try:
        learned = run_jobs(plan.learnings, out, workers=workers, scheduler=scheduler, progress=step,
                           description=f"{name}: learnings")
        eval_jobs, skipped = materialise(plan.evaluations, learned, plant_record)
        for key in skipped:
            bar(weight[key])
        evaluated = run_jobs(eval_jobs, out, workers=workers, scheduler=scheduler, progress=step,
                             description=f"{name}: evaluations")
    finally:
        bar.close()
    records = {**learned, **evaluated}
    return write_reports(name, out, budget, records, skipped)


def resume_study(out: str | Path, *, workers: int | None = None, scheduler: str | None = None,
                 progress=True) -> StudyResult:
    """Continue the study in ``out`` (its ``study.json`` says which) to the result it would have had."""
    path = Path(out) / STUDY_FILE
    if not path.exists():
        raise ValueError(f"resume {out}: no {STUDY_FILE} there; not a study directory")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError:
        raise ValueError(f"{path}: not valid JSON; not a study directory") from None
    if data.get("format") != STUDY_FORMAT or data.get("version") != STUDY_VERSION:
        raise ValueError(f"{path}: not a {STUDY_FORMAT!r} version {STUDY_VERSION} record")
    return run_study(data["name"], out=out, workers=workers, scheduler=scheduler, quick=bool(data["quick"]),
                     progress=progress, plant=data.get("plant"))


def finite(x):
    """JSON-safe: NaN and infinities as None."""
    return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else x

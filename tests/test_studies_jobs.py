"""Study jobs: recorded as they finish, skipped when resumed, errors are results."""
import json

import hyq_cosim.studies.jobs as jobs
from hyq_cosim.studies.jobs import Job, run_jobs


def test_jobs_are_recorded_and_a_resumed_study_runs_only_what_is_missing(tmp_path, monkeypatch):
    todo = [Job("a", "simulate", {"scenario": "flat-0.5", "duration": 0.3}),
            Job("b", "simulate", {"scenario": "flat-0.2", "duration": 0.3}),
            Job("bad", "simulate", {"scenario": "moon-0.1"})]
    first = run_jobs(todo[:2], tmp_path, workers=1, progress=False)
    assert first["a"]["status"] == "ok" and first["b"]["status"] == "ok"
    ran = []
    real = jobs.run_job
    monkeypatch.setattr(jobs, "run_job", lambda job, out: ran.append(job.key) or real(job, out))
    again = run_jobs(todo, tmp_path, workers=1, progress=False)
    assert ran == ["bad"]                                   # a and b were recorded: not run again
    assert again["a"] == first["a"]
    assert again["bad"]["status"] == "error" and "moon-0.1" in again["bad"]["cause"]
    lines = [json.loads(x) for x in (tmp_path / "jobs.jsonl").read_text().splitlines()]
    assert [x["key"] for x in lines] == ["a", "b", "bad"]


def test_a_study_killed_mid_line_resumes_and_its_record_stays_readable(tmp_path, monkeypatch):
    """Catches a resume that chokes on the line the kill tore, skips that job, or appends the rerun's
    record onto the torn line (no newline ends it): the next resume would then find a corrupt line in the
    middle of jobs.jsonl and refuse the whole study."""
    todo = [Job(key, "simulate", {"scenario": "flat-0.5", "duration": 0.3}) for key in ("a", "b", "c")]
    first = run_jobs(todo[:2], tmp_path, workers=1, progress=False)
    record = tmp_path / "jobs.jsonl"
    text = record.read_text()
    last_start = text.rstrip("\n").rfind("\n") + 1
    record.write_text(text[:last_start + (len(text) - last_start) // 2])      # killed while writing "b"
    ran = []
    real = jobs.run_job
    monkeypatch.setattr(jobs, "run_job", lambda job, out: ran.append(job.key) or real(job, out))
    resumed = run_jobs(todo, tmp_path, workers=1, progress=False)
    assert ran == ["b", "c"]                                # the torn job runs again, the recorded one not
    assert resumed["a"] == first["a"] and resumed["b"]["status"] == "ok" and resumed["c"]["status"] == "ok"
    ran.clear()
    again = run_jobs(todo, tmp_path, workers=1, progress=False)     # a second resume reads every record
    assert ran == [] and again == resumed
    assert [json.loads(x)["key"] for x in record.read_text().splitlines()] == ["a", "b", "c"]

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

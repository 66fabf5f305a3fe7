"""What the study, gaitmap and fidelity commands tell the user (issue 21 item 14): true estimates, progress
lines that say which cell, its status and why, and a smoke run that does not share the full study's
directory."""
import math

from hyq_cosim.commands import fidelity as fidelity_command
from hyq_cosim.commands import gaitmap as gaitmap_command
from hyq_cosim.commands import study as study_command
from hyq_cosim.studies import gaitmap as gm
from hyq_cosim.studies import seed


def _estimate(wall_s, remaining=5, jobs=5):
    return {"study": "tables", "quick": True, "learnings": 2, "evaluations": 3, "jobs": jobs,
            "remaining_jobs": remaining, "sim_seconds": 40.0, "realtime_factor": 3.0, "workers": 2, "wall_s": wall_s}


def test_a_short_study_is_estimated_as_under_a_minute_not_about_zero_minutes(monkeypatch, capsys):
    """The estimate printed "about 0 min or less" for a 12 s study."""
    monkeypatch.setattr(seed, "estimate_study", lambda *a, **k: _estimate(12.0))
    study_command._print_estimate("tables", True, 2)
    err = capsys.readouterr().err
    assert "0 min" not in err and "under a minute" in err, err


def test_a_study_with_every_job_recorded_has_nothing_left_to_run(monkeypatch, capsys):
    monkeypatch.setattr(seed, "estimate_study", lambda *a, **k: _estimate(0.0, remaining=0))
    study_command._print_estimate("tables", True, 2)
    err = capsys.readouterr().err
    assert "nothing left to run" in err and "min" not in err, err


def test_wall_time_words_are_an_upper_bound_rounded_up():
    """Rounded up, never down to zero: an upper bound stays one."""
    assert study_command.wall_time_words(0.0) == "under a minute"
    assert study_command.wall_time_words(59.9) == "under a minute"
    assert study_command.wall_time_words(61.0) == "at most 2 min"
    assert study_command.wall_time_words(3 * 3600 + 1) == "at most 3.1 h"


def test_estimate_leaves_out_the_jobs_already_recorded(tmp_path, monkeypatch):
    """A resumed or finished study's estimate counts only what is left (and measures nothing then)."""
    plan = seed.study_plan("tables", seed.QUICK)
    keys = [j.key for j in plan.learnings + plan.evaluations]
    monkeypatch.setattr(seed, "load_results", lambda out: {k: {"status": "ok"} for k in keys})
    monkeypatch.setattr(seed, "measure_realtime_factor", lambda *a: (_ for _ in ()).throw(AssertionError("measured")))
    e = seed.estimate_study("tables", quick=True, workers=2, out=tmp_path)
    assert e["remaining_jobs"] == 0 and e["wall_s"] == 0.0 and e["jobs"] == len(keys)


def _cell(**kw):
    base = dict(duty_factor=0.55, step_frequency=1.4, step_height=0.08, step_length=0.2, status="ok",
                mean_speed_mps=0.49, speed_error=0.02, cot_mech=0.312)
    return gm.Cell(**{**base, **kw})


def test_gaitmap_progress_lines_name_the_cell_its_status_and_the_cause(monkeypatch, tmp_path, capsys):
    """The lines read "D 0.55 f 1.40 Hz: ok ok CoT ..." (status and an empty failure list, both "ok")."""
    cells = [_cell(), _cell(duty_factor=0.8, status="fell", failures=("fall", "speed"), speed_error=0.4,
                            note="trunk 0.29 m above the terrain (< 0.3 m) at t = 3.1 s")]

    def fake_run(spec, workers, progress):
        for k, c in enumerate(cells, 1):
            progress(k, len(cells), c)
        return cells
    monkeypatch.setattr(gm, "run_gait_map", fake_run)
    assert gaitmap_command.main(["--duty", "0.55,0.8", "--freq", "1.4", "--workers", "1", "--out", str(tmp_path)]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("[")]
    assert len(lines) == 2
    ok, fell = lines
    assert "ok ok" not in ok and "duty 0.55" in ok and "1.40 Hz" in ok and "run ok, no failure" in ok, ok
    assert "duty 0.80" in fell and "run fell" in fell and "speed error over 15 % (40 %)" in fell, fell
    assert "cause: trunk 0.29 m above the terrain" in fell, fell


def test_quick_fidelity_has_its_own_default_directory():
    """--quick wrote into runs/fidelity, the full study's directory, mixing smoke jobs into it."""
    full, quick = fidelity_command.parse_args([]), fidelity_command.parse_args(["--quick"])
    assert full.out == "runs/fidelity" and quick.out != full.out and "quick" in quick.out
    assert fidelity_command.parse_args(["--quick", "--out", "x"]).out == "x"
    assert math.isfinite(fidelity_command.QUICK["duration"])


def test_every_failure_cause_has_words():
    """A new cause without words would print as its code name."""
    assert set(gm.FAILURE_WORDS) == set(gm.FAILURES)

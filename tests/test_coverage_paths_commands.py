"""The study and trial commands' own logic (argument checks, interrupts, exit codes, what they print),
with the long library calls they wrap replaced by stand-ins that record how they were called."""
import json
from pathlib import Path
from types import SimpleNamespace

import pytest

from hyq_cosim.commands import study as study_command
from hyq_cosim.commands import trial as trial_command
from hyq_cosim.studies import seed


@pytest.mark.parametrize("argv, message", [
    ([], "give a study (tables, "),
    (["tables", "--resume", "runs/x"], "--resume DIR continues the study recorded there; give no name"),
    (["--resume", "runs/x", "--quick"], "--resume DIR continues the study recorded there"),
    (["tables", "--workers", "0"], "--workers 0: need at least 1"),
    (["tablez"], "study 'tablez': use one of tables, "),
])
def test_the_study_command_refuses_bad_arguments_before_any_job(argv, message, monkeypatch, capsys):
    """Catches a study started without a name, a resume that silently ignores a new name or --quick
    (the record decides them), zero workers, or a typo in the study's name reaching the runner."""
    monkeypatch.setattr(seed, "run_study", lambda *a, **k: pytest.fail("a study ran"))
    assert study_command.main(argv) == 2
    assert message in capsys.readouterr().err


def test_the_study_command_runs_resumes_and_says_how_to_continue_after_an_interrupt(tmp_path, monkeypatch, capsys):
    """A run passes its options to run_study and prints where the report is; ``--resume`` reads the
    study's record and continues it with the recorded name and budget; an interrupt is re-raised (the
    entry point turns it into exit 130) after printing the command that continues. Catches --quick lost
    on resume, or an interrupt swallowed as a normal exit."""
    calls = []

    def fake_run_study(name, **kw):
        calls.append((name, kw))
        out = Path(kw["out"] or tmp_path / "default")
        return SimpleNamespace(report=out / "report.md", out=out)
    monkeypatch.setattr(seed, "run_study", fake_run_study)
    monkeypatch.setattr(study_command, "_print_estimate", lambda *a: None)
    out = tmp_path / "tables"
    assert study_command.main(["tables", "--quick", "--workers", "2", "--quiet", "--out", str(out)]) == 0
    assert calls[-1] == ("tables", {"out": str(out), "workers": 2, "scheduler": None, "quick": True, "progress": False,
                                    "plant": None})
    assert f"report: {out / 'report.md'}" in capsys.readouterr().out
    out.mkdir(exist_ok=True)
    (out / seed.STUDY_FILE).write_text(json.dumps({"format": seed.STUDY_FORMAT, "version": seed.STUDY_VERSION,
                                                   "name": "ablation", "quick": True}))
    assert study_command.main(["--resume", str(out)]) == 0
    assert calls[-1] == ("ablation", {"out": str(out), "workers": None, "scheduler": None, "quick": True, "progress": True,
                                      "plant": None})
    # a study on a plant resumes on the plant it recorded (not on the model)
    from hyq_cosim.plants import load_plant
    plant = load_plant("payload-5kg").to_dict()
    (out / seed.STUDY_FILE).write_text(json.dumps({"format": seed.STUDY_FORMAT, "version": seed.STUDY_VERSION,
                                                   "name": "ablation", "quick": True, "plant": plant}))
    assert study_command.main(["--resume", str(out)]) == 0
    assert calls[-1][1]["plant"] == plant

    def interrupted(name, **kw):
        raise KeyboardInterrupt
    monkeypatch.setattr(seed, "run_study", interrupted)
    with pytest.raises(KeyboardInterrupt):
        study_command.main(["--resume", str(out)])
    assert f"continue with python -m hyq_cosim.study --resume {out}" in capsys.readouterr().err


def test_resuming_a_directory_that_holds_no_study_record_is_refused(tmp_path, capsys):
    """Catches a resume that starts a new study in a directory that is not one (or not this format)."""
    assert study_command.main(["--resume", str(tmp_path)]) == 2
    assert f"resume {tmp_path}: no {seed.STUDY_FILE} there; not a study directory" in capsys.readouterr().err
    (tmp_path / seed.STUDY_FILE).write_text("{not json")
    assert study_command.main(["--resume", str(tmp_path)]) == 2
    assert "not valid JSON; not a study directory" in capsys.readouterr().err
    (tmp_path / seed.STUDY_FILE).write_text(json.dumps({"format": "something else", "version": 1}))
    assert study_command.main(["--resume", str(tmp_path)]) == 2
    assert f"not a {seed.STUDY_FORMAT!r} version {seed.STUDY_VERSION} record" in capsys.readouterr().err


# -- the trial command

@pytest.mark.parametrize("argv, message", [
    (["--duration", "2"], "give exactly one of --rehearse or --bus-config FILE"),
    (["--rehearse", "--bus-config", "buses.toml"], "give exactly one of --rehearse or --bus-config FILE"),
    (["--rehearse", "--duration", "0"], "--duration 0.0 must be > 0 s"),
    (["--rehearse", "--duration", "inf"], "--duration inf must be > 0 s"),
])
def test_the_trial_command_refuses_bad_arguments_before_touching_a_board(argv, message, monkeypatch, capsys):
    """Catches a trial that runs the real boards when --rehearse was also given (or neither), or an
    endless trial."""
    for name in ("rehearse", "trial"):
        monkeypatch.setattr(trial_command.trials, name, lambda *a, **k: pytest.fail("a trial started"))
    assert trial_command.main(argv) == 2
    assert message in capsys.readouterr().err


def _result(ok: bool, tmp_path):
    summary = {"mode": "rehearsal", "scenario": "flat-0.5", "status": "ok" if ok else "fault", "cause": None,
               "faults": [] if ok else [{"board": 1}], "realtime": {"achieved_rate_hz": 250.0, "clock": "simulated"}}
    return SimpleNamespace(summary=summary, out=tmp_path, ok=ok)


def _table(printed: str) -> dict[str, str]:
    """format_table's rows (``key  value``) as a dict; other lines (the note, the files written) left out."""
    rows = (line.split(None, 1) for line in printed.splitlines())
    return {r[0]: r[1] for r in rows if len(r) == 2 and not r[0].endswith(":") and r[0] != "wrote"}


def test_the_trial_command_prints_the_summary_and_exits_by_the_trials_outcome(tmp_path, monkeypatch, capsys):
    """A rehearsal's summary table (None as null, the real-time figures, the number of faults, the clock
    as a note, not a row) and exit 0; a trial that ended in a fault exits 1 and counts its fault. Catches
    a faulted trial reported as success to a script, the fault list printed instead of its count, a
    None printed as 'None', or the options lost on the way to the library."""
    calls = []
    monkeypatch.setattr(trial_command.trials, "rehearse",
                        lambda scenario, **kw: calls.append((scenario, kw)) or _result(True, tmp_path))
    assert trial_command.main(["--rehearse", "--scenario", "flat-0.2", "--duration", "3", "--out", str(tmp_path)]) == 0
    assert calls == [("flat-0.2", {"params": None, "duration": 3.0, "out": str(tmp_path), "plant": None,
                                   "excite": False})]
    out = capsys.readouterr().out
    assert _table(out) == {"mode": "rehearsal", "scenario": "flat-0.5", "status": "ok", "cause": "null",
                           "realtime.achieved_rate_hz": "250", "faults": "0"}
    assert "note: simulated" in out.splitlines()
    # --excite reaches the library, the default duration with it (the sweep sets its own)
    assert trial_command.main(["--rehearse", "--excite", "--out", str(tmp_path)]) == 0
    assert calls[-1][1]["excite"] is True
    capsys.readouterr()
    trial_calls = []
    monkeypatch.setattr(trial_command.trials, "trial",
                        lambda scenario, **kw: trial_calls.append(kw) or _result(False, tmp_path))
    assert trial_command.main(["--bus-config", "buses.toml", "--excite", "--out", str(tmp_path)]) == 1
    assert trial_calls[-1]["excite"] is True and trial_calls[-1]["bus_config"] == "buses.toml"
    table = _table(capsys.readouterr().out)
    assert (table["status"], table["faults"]) == ("fault", "1")


def test_the_compare_mode_writes_the_figure_or_names_what_is_missing(tmp_path, monkeypatch, capsys):
    """``--compare DIR...`` hands every directory to trials.compare and reports both files; a directory
    without a trial is exit 2 with the reason. Catches the labels and directories mixed up."""
    seen = {}

    def fake_compare(runs, out):
        seen.update(runs=runs, out=out)
        return Path(out) / "fig9.png"
    monkeypatch.setattr(trial_command.trials, "compare", fake_compare)
    assert trial_command.main(["--compare", "runs/a", "runs/b", "--out", str(tmp_path)]) == 0
    assert seen == {"runs": {"runs/a": "runs/a", "runs/b": "runs/b"}, "out": str(tmp_path)}
    assert f"wrote {tmp_path / 'fig9.png'} and {tmp_path / 'table3.md'}" in capsys.readouterr().out
    monkeypatch.setattr(trial_command.trials, "compare", lambda runs, out: (_ for _ in ()).throw(KeyError("summary.json")))
    assert trial_command.main(["--compare", "runs/a"]) == 2
    assert "--compare: 'summary.json'" in capsys.readouterr().err


# -- the learn command

from hyq_cosim.commands import learn as learn_command    # noqa: E402
from hyq_cosim.rundir import RunWriteError                # noqa: E402


def _no_learning(monkeypatch):
    for name in ("learn", "resume", "evaluate_on_terrains"):
        monkeypatch.setattr(learn_command.tuning, name, lambda *a, **k: pytest.fail("a learning started"))


@pytest.mark.parametrize("argv, message", [
    (["--nominal-speed-ratio", "fast"], "--nominal-speed-ratio 'fast': give LOW,HIGH (e.g. 1.0,1.2) or none"),
    (["--evaluate", "runs/a", "--resume", "runs/a"], "--evaluate and --resume: give one"),
    (["--repeat", "3", "--resume", "runs/a"], "--repeat and --resume: give one"),
])
def test_the_learn_command_refuses_contradictory_options(argv, message, monkeypatch, capsys):
    """Catches a typo in the speed band read as no band, and two modes given at once of which one is
    silently ignored."""
    _no_learning(monkeypatch)
    assert learn_command.main(argv) == 2
    assert message in capsys.readouterr().err


def test_the_learn_command_reports_a_failed_write_and_a_failed_learning_with_exit_1(tmp_path, monkeypatch, capsys):
    """A full disk mid-run (RunWriteError) says the checkpoint is intact and how to continue; a learning
    whose status is failed prints its cause. Both exit 1. Catches either reported as success, and the
    'none' speed band passed on as a band."""
    seen = {}

    def disk_full(scenario, **kw):
        seen.update(kw)
        raise RunWriteError("no space left on device")
    monkeypatch.setattr(learn_command.tuning, "learn", disk_full)
    out = tmp_path / "run"
    assert learn_command.main(["--nominal-speed-ratio", "none", "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "error: no space left on device" in err
    assert f"the last checkpoint is intact; continue with python -m hyq_cosim.learn --resume {out}" in err
    assert seen["nominal_speed_ratio"] is None and seen["progress"] is False
    monkeypatch.setattr(learn_command.tuning, "learn", lambda scenario, **kw: SimpleNamespace(
        summary={"status": "failed", "cause": "every rollout fell"}, out=out))
    assert learn_command.main(["--out", str(out)]) == 1
    assert f"error: every rollout fell; run directory: {out}" in capsys.readouterr().err


def test_the_learn_commands_evaluate_and_repeat_modes_print_their_results(tmp_path, monkeypatch, capsys):
    """``--evaluate`` prints the evaluation without its per-terrain lists and names the file written; an
    interrupt there says nothing was written. ``--repeat K`` passes the seeds and terrains on and prints
    the summary. Catches the first terrain seed or the count dropped on the way to the library."""
    # imported before evaluate_on_terrains is patched: a first import under the patch would bind the
    # interrupting stand-in into repeat's namespace for the rest of the session (it did, and a later
    # learn --repeat test raised its KeyboardInterrupt and ended the whole CI run)
    import hyq_cosim.tuning.repeat as repeat
    calls = {}

    def evaluate(run, **kw):
        calls["evaluate"] = (run, kw)
        return {"gain": -0.12, "per_terrain": [1, 2], "terrain_seeds": [7, 8]}
    monkeypatch.setattr(learn_command.tuning, "evaluate_on_terrains", evaluate)
    assert learn_command.main(["--evaluate", str(tmp_path), "--terrains", "4", "--first-seed", "77"]) == 0
    assert calls["evaluate"][0] == str(tmp_path)
    assert calls["evaluate"][1]["terrains"] == 4 and calls["evaluate"][1]["first_seed"] == 77
    captured = capsys.readouterr()
    assert json.loads(captured.out) == {"gain": -0.12}
    assert f"written: {tmp_path / 'evaluation-77-4.json'}" in captured.err

    def interrupted(run, **kw):
        raise KeyboardInterrupt
    monkeypatch.setattr(learn_command.tuning, "evaluate_on_terrains", interrupted)
    with pytest.raises(KeyboardInterrupt):
        learn_command.main(["--evaluate", str(tmp_path)])
    assert "nothing written; the run directory is unchanged" in capsys.readouterr().err
    assert repeat.evaluate_on_terrains is not interrupted

    keys = ("scenario", "seeds", "heldout_gain", "evaluation_gain", "falls_on_heldout_terrains",
            "falls_on_evaluation_terrains", "converged", "rollouts", "robot_time_s")

    def learn_repeats(scenario, **kw):
        calls["repeat"] = (scenario, kw)
        return {k: 0 for k in keys} | {"extra": "not printed"}
    monkeypatch.setattr(repeat, "learn_repeats", learn_repeats)
    assert learn_command.main(["--repeat", "3", "--seed", "5", "--terrains", "6", "--out", str(tmp_path / "r")]) == 0
    scenario, kw = calls["repeat"]
    assert (kw["repeats"], kw["first_seed"], kw["evaluation_terrains"], kw["out"]) == (3, 5, 6, str(tmp_path / "r"))
    captured = capsys.readouterr()
    assert set(json.loads(captured.out)) == set(keys)
    assert f"written: {tmp_path / 'r' / 'repeats.json'}" in captured.err


# -- the gaitmap command's grid and argument checks

from hyq_cosim.commands import gaitmap as gaitmap_command    # noqa: E402


def test_a_grid_is_an_inclusive_range_or_a_list():
    """``a:b:step`` includes b (0.5:0.8:0.1 is four duty factors, not three: arange's float end) and is
    rounded to 6 digits; ``x,y`` is a list. Catches the last value lost to float rounding."""
    assert gaitmap_command._grid("0.5:0.8:0.1", "duty") == (0.5, 0.6, 0.7, 0.8)
    assert gaitmap_command._grid("1.2:2.4:0.4", "freq") == (1.2, 1.6, 2.0, 2.4)
    assert gaitmap_command._grid("0.06,0.1", "step-height") == (0.06, 0.1)
    for bad in ("0.8:0.5:0.1", "0.5:0.8:0", "0.5:0.8", "a,b"):
        with pytest.raises(ValueError, match=rf"--duty {bad!r}: give start:stop:step \(stop >= start, step > 0\) or a comma list"):
            gaitmap_command._grid(bad, "duty")


@pytest.mark.parametrize("argv, message", [
    (["--duty", "0.8:0.5:0.1"], "--duty '0.8:0.5:0.1': give start:stop:step"),
    (["--workers", "0"], "--workers 0 must be >= 1"),
    (["--scenario", "moon-0.1"], "scenario 'moon-0.1' not found"),
    (["--duration", "0"], "gait map: duration = 0.0 must be > 0 s"),
])
def test_the_gaitmap_command_refuses_bad_arguments_before_any_cell_runs(argv, message, monkeypatch, tmp_path, capsys):
    """Catches a bad grid, worker count or scenario found only after the pool started (or never)."""
    import hyq_cosim.studies.gaitmap as gm
    monkeypatch.setattr(gm, "run_gait_map", lambda *a, **k: pytest.fail("cells ran"))
    assert gaitmap_command.main(argv + ["--out", str(tmp_path / "map")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "map").exists()


def test_an_interrupted_gait_map_says_the_pool_is_down_and_re_raises(monkeypatch, tmp_path, capsys):
    """Catches Ctrl-C swallowed as a normal exit, or the map ended without saying its workers are gone."""
    import hyq_cosim.studies.gaitmap as gm

    def interrupted(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(gm, "run_gait_map", interrupted)
    with pytest.raises(KeyboardInterrupt):
        gaitmap_command.main(["--duty", "0.6", "--freq", "1.6", "--out", str(tmp_path / "map")])
    assert "interrupted: the pool is shut down" in capsys.readouterr().err


# -- the simulate command's model options

from hyq_cosim.commands import simulate as simulate_command    # noqa: E402


def test_terrain_seed_and_step_size_options_override_the_config_file(tmp_path):
    """``--config`` gives the model, ``--terrain``/``--seed``/``--step-size`` override only their field.
    Catches an override that resets the rest of the config file (its contact settings) to defaults."""
    config = tmp_path / "model.toml"
    config.write_text("[model]\nstep_size = 0.002\n[model.terrain]\nkind = \"flat\"\nseed = 1\n")
    cfg = simulate_command.load_model_config(str(config), "cobblestones", 7, None)
    assert (cfg.terrain.kind, cfg.terrain.seed, cfg.step_size) == ("cobblestones", 7, 0.002)
    cfg = simulate_command.load_model_config(str(config), None, None, 0.0005)
    assert (cfg.terrain.kind, cfg.terrain.seed, cfg.step_size) == ("flat", 1, 0.0005)


def test_an_interrupted_simulation_says_so_and_re_raises(monkeypatch, capsys):
    """Catches Ctrl-C swallowed as a normal exit (the entry point could not exit 130) or a traceback instead."""
    def interrupted(args):
        raise KeyboardInterrupt
    monkeypatch.setattr(simulate_command, "_main_scenario", interrupted)
    with pytest.raises(KeyboardInterrupt):
        simulate_command.main([])
    assert capsys.readouterr().err == "interrupted\n"          # the whole message: nothing else was said


# -- worker start-up problems said clearly (hyq_cosim.processes)

import sys as _sys                                            # noqa: E402
import types                                                 # noqa: E402

from hyq_cosim import processes                              # noqa: E402


def _main_module(file, spec=None):
    module = types.ModuleType("__main__")
    module.__spec__ = spec
    if file is not None:
        module.__file__ = file
    return module


def test_a_main_program_that_workers_cannot_import_again_is_refused_before_they_start(monkeypatch, tmp_path):
    """A program read from stdin (``__file__`` = '<stdin>') cannot be re-imported by a spawned worker: a
    clear WorkerStartError before any worker starts. A script file, ``python -m`` (a spec) and an
    interactive session (no file) are fine. Catches every rollout failing as "died twice" instead."""
    monkeypatch.setitem(_sys.modules, "__main__", _main_module("<stdin>"))
    with pytest.raises(processes.WorkerStartError, match=r"the main program \(<stdin>\) is not a file"):
        processes.check_main_importable()
    script = tmp_path / "run.py"
    script.write_text("")
    for ok in (_main_module(str(script)), _main_module("<stdin>", spec=object()), _main_module(None)):
        monkeypatch.setitem(_sys.modules, "__main__", ok)
        processes.check_main_importable()


def test_a_worker_that_found_the_main_script_unguarded_is_named_as_the_cause():
    """A dead worker whose exit code is the bootstrap refusal's turns into the advice to guard the script;
    an ordinary crash (another code) is left to the caller's retry. Catches the advice given for every
    crash, or a bootstrap failure retried forever."""
    class Dead:
        def __init__(self, code):
            self.exitcode = code

        def join(self, timeout=None):
            pass
    processes.raise_if_bootstrap_failed([Dead(-9), Dead(1)])
    with pytest.raises(processes.WorkerStartError, match=r'calls hyq_cosim at its top level; put the calls'):
        processes.raise_if_bootstrap_failed([Dead(-9), Dead(processes.WORKER_BOOTSTRAP_EXIT)])


# -- the fidelity command's errors and interrupt

from hyq_cosim.commands import fidelity as fidelity_command    # noqa: E402


def test_the_fidelity_command_reports_a_bad_argument_and_says_how_to_continue_after_an_interrupt(tmp_path, monkeypatch, capsys):
    """A bad argument (the study's own check, here the trace leg) is exit 2 with the study's message
    before any job; an interrupt says the finished jobs are kept and is re-raised. Catches an interrupt
    swallowed as success, or a ValueError traceback instead of the message."""
    out = tmp_path / "fid"
    assert fidelity_command.main(["--trace-leg", "7", "--out", str(out)]) == 2
    assert "trace_leg = 7: use 0 (LF), 1 (RF), 2 (LH) or 3 (RH)" in capsys.readouterr().err
    import hyq_cosim.studies.fidelity as fid

    def interrupted(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(fid, "run_fidelity", interrupted)
    with pytest.raises(KeyboardInterrupt):
        fidelity_command.main(["--out", str(out)])
    assert f"interrupted: finished jobs are recorded in {out}/jobs.jsonl; the same command runs only what is missing" \
        in capsys.readouterr().err

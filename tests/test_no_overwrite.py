"""Nothing a user points a command at is overwritten (outside findings of a new user's first hour):
``study`` and ``fidelity`` wrote into any ``--out`` (a directory of someone's files, another command's run,
each other's reports), ``library follow`` replaced an earlier trial's CAN log, and a too-short command
trot crashed after writing its files. Each is refused before any work now, with a clear message."""
import json

import pytest

from hyq_cosim.rundir import MARKER, RunDirError


def _marked(path, kind):
    path.mkdir()
    (path / MARKER).write_text(json.dumps({"kind": kind, "format": "hyq-cosim run directory"}))
    return path


def test_a_study_refuses_a_directory_of_other_files_or_another_commands_run(tmp_path, monkeypatch):
    from hyq_cosim.studies import seed
    monkeypatch.setattr(seed, "run_jobs", lambda *a, **k: pytest.fail("a job ran before the directory was checked"))
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "a.txt").write_text("my notes")
    with pytest.raises(RunDirError, match="already holds files that no hyq-cosim study made"):
        seed.run_study("tables", out=mine, quick=True, workers=1, progress=False)
    assert sorted(p.name for p in mine.iterdir()) == ["a.txt"]
    for kind in ("simulate", "learn", "fidelity"):
        other = _marked(tmp_path / kind, kind)
        with pytest.raises(RunDirError, match=f"holds a {kind} run"):
            seed.run_study("tables", out=other, quick=True, workers=1, progress=False)
        assert not (other / "study.json").exists()
    fidelity = tmp_path / "fidelity-unmarked"          # a fidelity study's directory from before markers
    fidelity.mkdir()
    (fidelity / "invocations.jsonl").write_text("{}\n")
    with pytest.raises(RunDirError, match="holds a fidelity run"):
        seed.run_study("tables", out=fidelity, quick=True, workers=1, progress=False)


def test_a_fidelity_study_refuses_a_seed_studys_directory(tmp_path):
    from hyq_cosim.studies.fidelity import run_fidelity
    study = tmp_path / "study"
    study.mkdir()
    (study / "study.json").write_text(json.dumps({"name": "tables"}))
    (study / "report.md").write_text("# The seed study\n")
    with pytest.raises(RunDirError, match="holds a study run"):
        run_fidelity("flat-0.5", out=study, duration=2.5, discard_time=0.5, learn_rollouts=1, transfer=False,
                     energy=False, progress=False)
    assert (study / "report.md").read_text() == "# The seed study\n"


def _library(tmp_path):
    from hyq_cosim.tuning.library import LibraryEntry, PolicyLibrary, context_scenario
    entries = []
    for v in (0.2, 0.8):
        p = context_scenario("flat", v).baseline.copy()
        entries.append(LibraryEntry("flat", v, p, {"scenario": f"flat-{v:g}"}))
    path = tmp_path / "lib.json"
    PolicyLibrary(entries).save(path)
    return path


def test_a_command_trot_never_replaces_an_earlier_trials_can_log(tmp_path, monkeypatch, capsys):
    import hyq_cosim.trials.trial as trial
    from hyq_cosim.commands.library import main
    monkeypatch.setattr(trial, "run_trial", lambda *a, **k: pytest.fail("trotted into an earlier trial's directory"))
    lib = _library(tmp_path)
    earlier = _marked(tmp_path / "trial", "trial")
    (earlier / "frames.blf").write_bytes(b"LOGG earlier trial")
    assert main(["follow", str(lib), "--profile", "0:0.5", "--duration", "6", "--out", str(earlier)]) == 2
    assert "frames.blf" in capsys.readouterr().err
    assert (earlier / "frames.blf").read_bytes() == b"LOGG earlier trial"


def test_a_command_trot_too_short_to_settle_is_refused_before_it_runs(tmp_path, monkeypatch, capsys):
    import hyq_cosim.trials.trial as trial
    from hyq_cosim.commands.library import main
    monkeypatch.setattr(trial, "run_trial", lambda *a, **k: pytest.fail("trotted before the duration was checked"))
    lib = _library(tmp_path)
    assert main(["follow", str(lib), "--profile", "0:0.5", "--duration", "0.5", "--out", str(tmp_path / "c")]) == 2
    assert "needs at least" in capsys.readouterr().err


def test_the_efficiency_study_names_an_output_that_is_a_file_in_one_line(tmp_path, capsys):
    from hyq_cosim.commands.study import main
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert main(["efficiency", "--quick", "--out", str(afile)]) == 2
    assert "is an existing file" in capsys.readouterr().err


def test_a_refused_simulate_leaves_no_directory_that_blocks_the_next_command(tmp_path):
    """A bad scenario name used to leave a marked, empty directory that a following learn refused."""
    from hyq_cosim.commands.simulate import main
    out = tmp_path / "myrun"
    assert main(["--scenario", "flat-05", "--out", str(out)]) == 2
    assert not out.exists()
    assert main(["--params", str(tmp_path / "missing.toml"), "--out", str(out)]) == 2
    assert not out.exists()


def test_a_library_build_never_writes_over_a_file_that_is_not_a_library(tmp_path, capsys):
    from hyq_cosim.tuning.library import build_library
    victim = tmp_path / "results.json"
    victim.write_text('{"my": "precious results"}')
    with pytest.raises(RunDirError, match="not a policy library"):
        build_library({"flat": [0.5]}, out=victim, workers=1, progress=False)
    assert victim.read_text() == '{"my": "precious results"}'
    assert not (tmp_path / "results-runs").exists()


def test_options_a_command_would_ignore_are_refused_with_one_line(tmp_path, capsys):
    """A new user's findings: simulate --gait dropped --scenario/--params/--actuators silently, trial
    --rehearse --dry-run ran a full rehearsal, library show DIR and bandwidth --set nosuch gave tracebacks."""
    from hyq_cosim.commands.bandwidth import main as bandwidth
    from hyq_cosim.commands.library import main as library
    from hyq_cosim.commands.simulate import main as simulate
    from hyq_cosim.commands.trial import main as trial
    for extra in (["--scenario", "cobblestones-0.5"], ["--actuators", "ideal"]):
        assert simulate(["--gait", "stand", *extra, "--out", str(tmp_path / "g")]) == 2
        assert "not to the bare-model test gaits" in capsys.readouterr().err
    assert not (tmp_path / "g").exists()
    assert trial(["--rehearse", "--dry-run", "--out", str(tmp_path / "t")]) == 2
    assert "--dry-run applies to --bus-config" in capsys.readouterr().err
    assert library(["show", str(tmp_path)]) == 2
    assert "a directory" in capsys.readouterr().err
    assert bandwidth(["--set", "nosuch", "--out", str(tmp_path / "bw")]) == 2
    assert "actuator set 'nosuch' not found" in capsys.readouterr().err
    assert not (tmp_path / "bw").exists()


def test_a_trial_that_ends_inside_the_acceleration_phase_is_warned_before_it_runs(tmp_path, monkeypatch, capsys):
    from hyq_cosim.commands.trial import main
    from hyq_cosim.trials import trial as trials

    class Stop(Exception):
        pass

    def fake_rehearse(scenario, **kw):
        raise Stop
    monkeypatch.setattr(trials, "rehearse", fake_rehearse)
    with pytest.raises(Stop):
        main(["--rehearse", "--duration", "1", "--out", str(tmp_path / "t")])
    assert "ends inside flat-0.5's 2 s acceleration phase" in capsys.readouterr().err
    with pytest.raises(Stop):
        main(["--rehearse", "--duration", "5", "--out", str(tmp_path / "t2")])
    assert "acceleration phase" not in capsys.readouterr().err


def test_an_unknown_plant_in_a_plant_set_names_the_shipped_plants_once(tmp_path):
    from hyq_cosim.tuning.plant_rollouts import load_plants
    with pytest.raises(ValueError) as info:
        load_plants(["nominal", "nosuch"])
    assert str(info.value).count("shipped plants") == 1 and "'nosuch' not found" in str(info.value)


def test_learn_refuses_further_terrain_options_that_a_single_learning_would_ignore(tmp_path, capsys):
    from hyq_cosim.commands.learn import main
    for extra in (["--terrains", "5"], ["--first-seed", "5"]):
        assert main([*extra, "--max-rollouts", "3", "--out", str(tmp_path / "run")]) == 2
        assert "apply to --evaluate RUN_DIR and --repeat K" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_comparing_a_trial_without_a_measured_gait_cycle_is_a_clear_error(tmp_path):
    """trial --compare on an interrupted or very short trial crashed in the figure (a null in the cycle's
    statistics) after claiming its output directory; it is refused first now, naming the trial."""
    from hyq_cosim.trials.trial import compare
    phase = [0.02 * (2 * k + 1) for k in range(25)]
    whole = {"phase": phase, **{k: {"mean": [0.3] * 25, "variance": [0.01] * 25}
                                for k in ("cot", "foot_tracking_error_m", "speed_error")}}
    cut = {**whole, "cot": {"mean": [0.3] * 24 + [None], "variance": [0.01] * 24 + [None]}}
    for name, cycle in (("whole", whole), ("cut", cut)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_text(json.dumps({"cycle": cycle, "cost_terms": {}}))
    with pytest.raises(ValueError, match="cut: its gait cycle is not measured"):
        compare({"standard": tmp_path / "whole", "cut short": tmp_path / "cut"}, tmp_path / "cmp")
    assert not (tmp_path / "cmp").exists()
    path = compare({"standard": tmp_path / "whole", "again": tmp_path / "whole"}, tmp_path / "cmp2")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_learn_refuses_heldout_terrains_on_deterministic_ground_before_any_file(tmp_path, capsys):
    """--heldout-terrains 10 on flat ground: its final comparison is one run of each policy, so the option did
    nothing, silently (a new user's finding). Refused, naming why, before the run directory is made; on
    stochastic ground it is the option it says."""
    from hyq_cosim.commands.learn import main
    for n in ("10", "5"):                  # 5, the default's value, given is refused too
        assert main(["--heldout-terrains", n, "--out", str(tmp_path / "run")]) == 2
        err = capsys.readouterr().err
        assert f"--heldout-terrains {n}: flat-0.5's ground is deterministic" in err and "cobblestones-0.5" in err
        assert not (tmp_path / "run").exists()
    assert main(["--scenario", "cobblestones-0.5", "--heldout-terrains", "0", "--out", str(tmp_path / "c")]) == 2
    assert "heldout_terrains" in capsys.readouterr().err and not (tmp_path / "c").exists()   # its own range check

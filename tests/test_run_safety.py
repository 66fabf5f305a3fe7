"""Nothing a user does loses a run (issue 21) and run output is strict JSON (issue 20 item 10).

Most tests drive the commands with an analytic stand-in for the co-simulated rollout (milliseconds per
rollout), so they exercise the run directory's handling, not the physics.
"""
import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import hyq_cosim
import hyq_cosim.commands.learn as learn_module
from hyq_cosim.commands.learn import main as learn_main

REPO = Path(__file__).resolve().parent.parent
FAST = ["--groups", "gait", "--workers", "1", "--quiet"]


def quadratic_rollout(scenario, params, seed, policy_cost=math.inf, weights=None):
    """An analytic stand-in for the co-simulation: a quadratic bowl in the four gait variables."""
    x = np.asarray(params)[:4]
    cost = float(np.sum((x - [0.05, 0.15, 1.6, 0.55]) ** 2 / [0.01, 0.01, 0.1, 0.01]))
    return {"status": "ok", "cost": cost, "terms": {"total": cost}, "seed": seed, "sim_time_s": 7.0,
            "wall_s": 0.0, "cot_mech": 0.2 + cost, "cot_hydraulic": 1.0, "mean_speed_mps": 0.5}


def failing_rollout(scenario, params, seed, policy_cost=math.inf, weights=None):
    """Every rollout an error, as when every worker dies."""
    return {"status": "error: the worker running this rollout died twice", "cost": math.nan, "terms": {},
            "seed": seed, "sim_time_s": 0.0, "wall_s": 0.0, "cot_mech": math.nan, "cot_hydraulic": math.nan,
            "mean_speed_mps": math.nan}


@pytest.fixture
def fast_rollouts(monkeypatch):
    monkeypatch.setattr(learn_module, "evaluate_rollout", quadratic_rollout)


def strict_json(path: Path):
    """The file parsed by a strict reader: NaN / Infinity are not JSON (RFC 8259)."""
    def refuse(token):
        raise ValueError(f"{path}: {token} is not JSON")
    return json.loads(path.read_text(), parse_constant=refuse)


def env_with_sources():
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), *sys.path])}


# --- 1. an unguarded script, a learning in which every rollout failed
SCRIPT = """
import math, numpy as np
import hyq_cosim

def rollout(scenario, params, seed, policy_cost=math.inf, weights=None):
    x = np.asarray(params)[:4]
    cost = float(np.sum((x - [0.05, 0.15, 1.6, 0.55]) ** 2 / [0.01, 0.01, 0.1, 0.01]))
    return {"status": "ok", "cost": cost, "terms": {"total": cost}, "seed": seed, "sim_time_s": 7.0,
            "wall_s": 0.0, "cot_mech": 0.2 + cost, "cot_hydraulic": 1.0, "mean_speed_mps": 0.5}

"""
CALL = 'run = hyq_cosim.learn("flat-0.5", groups=["gait"], max_rollouts=12, workers=2, out="run", progress=False, rollout=rollout)\nprint("STATUS", run.summary["status"], run.converged)\n'


@pytest.mark.timeout(600)
def test_an_unguarded_script_stops_with_the_guard_advice_and_a_guarded_one_learns(tmp_path):
    """Catches: spawn workers re-importing an unguarded script, every rollout 'died twice', exit 0 and
    'converged' (issue 21.1). The same script guarded must learn normally."""
    unguarded = tmp_path / "unguarded"
    unguarded.mkdir()
    (unguarded / "five.py").write_text(SCRIPT + CALL)
    proc = subprocess.run([sys.executable, "five.py"], cwd=unguarded, env=env_with_sources(),
                          capture_output=True, text=True, timeout=500)
    assert proc.returncode != 0
    assert 'if __name__ == "__main__":' in proc.stderr
    assert "STATUS" not in proc.stdout
    summary = unguarded / "run" / "summary.json"
    assert not summary.exists() or not json.loads(summary.read_text())["converged"]

    guarded = tmp_path / "guarded"
    guarded.mkdir()
    (guarded / "five.py").write_text(SCRIPT + 'if __name__ == "__main__":\n' + textwrap.indent(CALL, "    "))
    proc = subprocess.run([sys.executable, "five.py"], cwd=guarded, env=env_with_sources(),
                          capture_output=True, text=True, timeout=500)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "STATUS ok" in proc.stdout


@pytest.mark.timeout(300)
def test_a_script_fed_on_stdin_gets_a_clear_error_before_any_rollout(tmp_path):
    """Catches: a program read from stdin cannot be imported by spawned workers (every rollout failed)."""
    proc = subprocess.run([sys.executable, "-"], input=SCRIPT + CALL, cwd=tmp_path, env=env_with_sources(),
                          capture_output=True, text=True, timeout=250)
    assert proc.returncode != 0
    assert "not a file" in proc.stderr and "workers=1" in proc.stderr
    assert not (tmp_path / "run" / "rollouts.jsonl").exists()


def test_a_learning_in_which_every_rollout_failed_ends_failed_and_exits_non_zero(monkeypatch, tmp_path, capsys):
    """Catches: summary.json 'converged: true' and exit 0 after a run that learned nothing (issue 21.1)."""
    monkeypatch.setattr(learn_module, "evaluate_rollout", failing_rollout)
    out = tmp_path / "run"
    assert learn_main(FAST + ["--max-rollouts", "20", "--out", str(out)]) == 1
    summary = strict_json(out / "summary.json")
    assert summary["status"] == "failed" and summary["converged"] is False
    assert "every one of the" in summary["cause"]
    assert "every one of the" in capsys.readouterr().err


# --- 2. run directories of one kind
def test_a_command_refuses_a_run_directory_of_another_kind(fast_rollouts, tmp_path, capsys):
    """Catches: simulate / trial --out <a learning> overwriting its summary.json, learn --out <a
    simulation> mixing the two (issue 21.2). Nothing in the learning changes."""
    from hyq_cosim.commands.simulate import main as simulate_main
    from hyq_cosim.commands.trial import main as trial_main
    run = tmp_path / "learned"
    assert learn_main(FAST + ["--max-rollouts", "12", "--out", str(run)]) == 0
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    capsys.readouterr()
    assert simulate_main(["--gait", "stand", "--duration", "0.05", "--out", str(run)]) == 2
    assert "holds a learn run" in capsys.readouterr().err
    assert trial_main(["--rehearse", "--duration", "0.05", "--out", str(run)]) == 2
    assert "holds a learn run" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == before

    sim = tmp_path / "sim"
    assert simulate_main(["--gait", "stand", "--duration", "0.05", "--out", str(sim)]) == 0
    capsys.readouterr()
    assert learn_main(FAST + ["--max-rollouts", "12", "--out", str(sim)]) == 2
    assert "holds a simulate run" in capsys.readouterr().err
    assert not (sim / "rollouts.jsonl").exists()


def test_a_directory_of_foreign_files_is_refused(tmp_path, capsys):
    """Catches: a command writing its files among a user's own (nothing marks them as a run)."""
    from hyq_cosim.commands.simulate import main as simulate_main
    (tmp_path / "notes.txt").write_text("mine")
    assert simulate_main(["--gait", "stand", "--duration", "0.05", "--out", str(tmp_path)]) == 2
    assert "no hyq-cosim" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


@pytest.mark.parametrize("leftover", [".hyq-cosim-run.tmp", ".write-test-4242", ".lock"])
def test_a_claim_killed_before_its_marker_landed_leaves_a_directory_the_run_can_claim(leftover, tmp_path):
    """A run killed between writing its marker's temporary file and renaming it (or between the write
    probe and its removal) leaves only that file: the resumed study's learning must take the directory,
    not call it foreign. Found by test_study's quick-all under load: the interrupted impedance learning
    came back as "already holds files that no hyq-cosim learn made". A user's own file is still refused."""
    from hyq_cosim.rundir import RunDirError, claim_run_dir, run_kind
    claimed = tmp_path / "killed"
    claimed.mkdir()
    (claimed / leftover).write_text('{"kind": "learn"')            # a torn write: not even valid JSON
    assert claim_run_dir(claimed, "learn") == claimed and run_kind(claimed) == "learn"
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / leftover).write_text("")
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(RunDirError, match="no hyq-cosim learn made"):
        claim_run_dir(foreign, "learn")


@pytest.mark.timeout(900)
def test_a_trial_never_replaces_a_hardware_log(tmp_path, capsys):
    """Catches: a second trial into the same --out silently overwriting frames.blf (issue 21.2)."""
    from hyq_cosim.commands.trial import main as trial_main
    out = tmp_path / "trial"
    assert trial_main(["--rehearse", "--duration", "0.2", "--out", str(out)]) == 0
    log = (out / "frames.blf").read_bytes()
    capsys.readouterr()
    assert trial_main(["--rehearse", "--duration", "0.2", "--out", str(out)]) == 2
    assert "frames.blf" in capsys.readouterr().err
    assert (out / "frames.blf").read_bytes() == log


@pytest.mark.timeout(900)
def test_every_trial_without_out_gets_a_new_directory_and_says_where(tmp_path, monkeypatch, capsys):
    """Catches: every trial without --out going to runs/trial (issue 21.2), and `trial --rehearse`
    printing raw JSON, not where it wrote, nor that a rehearsal's clock is lock-step (21.8)."""
    from hyq_cosim.commands.trial import main as trial_main
    monkeypatch.chdir(tmp_path)
    assert trial_main(["--rehearse", "--duration", "0.2"]) == 0
    first = capsys.readouterr().out
    assert "to runs/trial\n" in first and "lock-step" in first
    assert trial_main(["--rehearse", "--duration", "0.2"]) == 0
    assert "to runs/trial-2\n" in capsys.readouterr().out
    assert (tmp_path / "runs" / "trial" / "frames.blf").exists() and (tmp_path / "runs" / "trial-2" / "frames.blf").exists()


# --- 3. a full disk
LEARN_WITH_FAKE_ROLLOUTS = SCRIPT + """
import sys
import hyq_cosim.commands.learn as learn_module
learn_module.evaluate_rollout = rollout
sys.exit(learn_module.main(sys.argv[1:]))
"""


@pytest.mark.timeout(600)
def test_a_full_disk_is_a_clear_error_and_the_run_resumes_to_the_uninterrupted_result(tmp_path):
    """Catches: a torn last line of rollouts.jsonl after a failed write, and --resume then failing with
    'Unterminated string' (issue 21.3). The disk fills up for real, as far as the process can tell: a
    file-size limit (RLIMIT_FSIZE) makes the kernel write the part of the line that fits, then fail the
    write. The command must say so and exit 1, leave no torn line, and the resumed run must end exactly
    where an uninterrupted one does."""
    import resource
    script = tmp_path / "learn_fake.py"
    script.write_text(LEARN_WITH_FAKE_ROLLOUTS)
    args = ["--groups", "gait", "--workers", "1", "--quiet", "--max-rollouts", "30", "--out"]
    run = lambda out, limit=None: subprocess.run(
        [sys.executable, str(script), *args, str(out)], env=env_with_sources(), capture_output=True, text=True,
        timeout=300, preexec_fn=(lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))) if limit else None)
    reference, out = tmp_path / "reference", tmp_path / "full"
    assert run(reference).returncode == 0
    assert (reference / "rollouts.jsonl").stat().st_size > 30_000       # 31 rollouts: the limit is reached mid-run
    full = run(out, limit=20_000)
    assert full.returncode == 1, full.stderr[-2000:]
    assert "File too large" in full.stderr and "rollouts.jsonl" in full.stderr and "--resume" in full.stderr
    assert "Traceback" not in full.stderr
    assert (out / "rollouts.jsonl").read_text().endswith("\n")          # no torn line
    proc = subprocess.run([sys.executable, str(script), "--resume", str(out), "--workers", "1", "--quiet"],
                          env=env_with_sources(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    a, b = strict_json(reference / "summary.json"), strict_json(out / "summary.json")
    assert b["learned_params"] == a["learned_params"] and b["rollouts"] == a["rollouts"]
    rows = lambda d: [{k: v for k, v in r.items() if k != "wall_s"}
                      for r in map(json.loads, (d / "rollouts.jsonl").read_text().splitlines())]
    assert rows(out) == rows(reference)


def test_a_torn_last_line_is_dropped_with_a_warning_and_the_run_resumes(monkeypatch, tmp_path, caplog):
    """Catches: --resume failing with "Unterminated string" on a log whose last append was cut by a
    crash (issue 21.3): the torn line is dropped with a warning and the run ends as an uninterrupted one."""
    reference = tmp_path / "reference"
    monkeypatch.setattr(learn_module, "evaluate_rollout", quadratic_rollout)
    assert learn_main(FAST + ["--max-rollouts", "25", "--out", str(reference)]) == 0
    calls = {"n": 0}

    def interrupted_rollout(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 17:                     # Ctrl-C in the middle of the third update
            raise KeyboardInterrupt
        return quadratic_rollout(*args, **kwargs)
    monkeypatch.setattr(learn_module, "evaluate_rollout", interrupted_rollout)
    out = tmp_path / "crashed"
    with pytest.raises(KeyboardInterrupt):           # main() re-raises; the entry point exits with 130
        learn_main(FAST + ["--max-rollouts", "25", "--out", str(out)])
    with open(out / "rollouts.jsonl", "a") as fh:
        fh.write('{"update": 3, "rollout": 16, "kind": "explo')          # the crash cut this append
    with caplog.at_level("WARNING"):
        assert learn_main(["--resume", str(out), "--workers", "1", "--quiet"]) == 0
    assert "cut short" in caplog.text and "rollouts.jsonl" in caplog.text
    assert strict_json(out / "summary.json")["learned_params"] == strict_json(reference / "summary.json")["learned_params"]
    assert (out / "rollouts.jsonl").read_text().count("\n") == strict_json(out / "summary.json")["rollouts"]


# --- 4. a checkpoint of another run
def test_a_checkpoint_copied_from_another_scenario_is_refused_and_nothing_changes(fast_rollouts, tmp_path, capsys):
    """Catches: a flat-0.2 checkpoint in a flat-0.5 run directory resuming and cutting its rollouts.jsonl
    to the foreign checkpoint's count (issue 21.4); docs/api.md promises a CheckpointError."""
    a, b = tmp_path / "flat-0.5", tmp_path / "flat-0.2"
    assert learn_main(FAST + ["--max-rollouts", "30", "--out", str(a)]) == 0
    assert learn_main(FAST + ["--max-rollouts", "10", "--scenario", "flat-0.2", "--out", str(b)]) == 0
    (a / "checkpoint.json").write_bytes((b / "checkpoint.json").read_bytes())
    log_before = (a / "rollouts.jsonl").read_bytes()
    with pytest.raises(hyq_cosim.CheckpointError, match="flat-0.2.*flat-0.5"):
        hyq_cosim.resume(a, workers=1, progress=False, rollout=quadratic_rollout)
    assert (a / "rollouts.jsonl").read_bytes() == log_before
    capsys.readouterr()
    assert learn_main(["--resume", str(a), "--workers", "1"]) == 2
    assert "copied from another run" in capsys.readouterr().err


# --- 5. one writer per run directory
def test_a_second_learn_into_a_locked_run_directory_names_the_holder(fast_rollouts, tmp_path, capsys):
    """Catches: two learns into one --out interleaving rollouts.jsonl (issue 21.5): the run directory is
    locked with fcntl.flock; the second gets an error naming the holder's pid and host."""
    import socket
    out = tmp_path / "run"
    assert learn_main(FAST + ["--max-rollouts", "10", "--out", str(out)]) == 0
    (out / "checkpoint.json").unlink()           # as at the very start of a run
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import fcntl, os, socket, sys
        fd = os.open({str(out / '.lock')!r}, os.O_RDWR | os.O_CREAT)
        fcntl.flock(fd, fcntl.LOCK_EX)
        os.ftruncate(fd, 0); os.write(fd, f"pid {{os.getpid()}} on host {{socket.gethostname()}}".encode())
        print("locked", flush=True)
        sys.stdin.read()
        """)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        capsys.readouterr()
        assert learn_main(FAST + ["--max-rollouts", "10", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert f"pid {holder.pid}" in err and socket.gethostname() in err and "in use" in err
    finally:
        holder.stdin.close()
        holder.wait(timeout=60)
    # the holder is gone, and its lock with it: the run goes on
    assert learn_main(FAST + ["--max-rollouts", "10", "--out", str(out)]) == 0


# --- 6. the output checked before the work, by every command
@pytest.mark.parametrize("command", ["learn", "simulate", "simulate-gait", "trial", "gaitmap", "bandwidth"])
def test_every_command_checks_its_output_before_the_work(command, tmp_path, capsys):
    """Catches: a FileExistsError / OSError traceback, or the error only after a whole simulation, for an
    --out that is a file or cannot be created (issue 21.6). Each returns 2 naming the path, and fast."""
    import importlib
    import time
    a_file = tmp_path / "a-file"
    a_file.write_text("x")
    argv = {"learn": ["--groups", "gait"], "simulate": ["--duration", "3"],
            "simulate-gait": ["--gait", "stand"], "trial": ["--rehearse"], "gaitmap": ["--duty", "0.6", "--freq", "1.6"],
            "bandwidth": []}[command]
    main = importlib.import_module(f"hyq_cosim.commands.{command.split('-')[0]}").main
    for out, says in ((a_file, "is an existing file"), (a_file / "sub", "cannot be created"),
                      (Path("/proc/self/hyq-out"), "cannot be created")):
        t0 = time.time()
        assert main(argv + ["--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert str(out) in err and says in err, err
        assert time.time() - t0 < 60                # refused before any simulation


# --- 7. the budget
def test_a_budget_below_one_update_is_said_before_the_run(fast_rollouts, tmp_path, capsys):
    """Catches: max_rollouts=3 silently running 10 rollouts (issue 21.7): a warning before the first
    rollout says that the first update runs whole, and how many rollouts that is."""
    events = []

    def logging_rollout(*args, **kwargs):
        events.append("rollout")
        return quadratic_rollout(*args, **kwargs)
    import logging

    class Recorder(logging.Handler):
        def emit(self, record):
            events.append(record.getMessage())
    handler = Recorder(logging.WARNING)
    logging.getLogger("hyq_cosim").addHandler(handler)
    try:
        hyq_cosim.learn("flat-0.5", groups=["gait"], max_rollouts=3, workers=1, progress=False,
                        out=tmp_path / "r", rollout=logging_rollout)
    finally:
        logging.getLogger("hyq_cosim").removeHandler(handler)
    warning = next(k for k, e in enumerate(events) if "max_rollouts = 3" in e)
    assert "10 rollouts" in events[warning] and warning < events.index("rollout")
    assert strict_json(tmp_path / "r" / "summary.json")["rollouts"] == 10


def test_the_progress_bar_total_grows_with_the_rollouts_run(fast_rollouts, tmp_path, capsys):
    """Catches: the bar sitting at 100 % while updates go on past the budget (issue 21.14): at the end
    its total is the number of rollouts actually run, never less."""
    assert learn_main(["--groups", "gait", "--workers", "1", "--max-rollouts", "15", "--out", str(tmp_path / "r")]) == 0
    rollouts = strict_json(tmp_path / "r" / "summary.json")["rollouts"]
    assert rollouts == 16                          # whole updates: 10, 13, 16 (documented)
    last = capsys.readouterr().err.split("\r")[-1]
    assert f"{rollouts}/{rollouts}" in last


# --- 8. what a trial ran
@pytest.mark.timeout(900)
def test_a_rehearsal_records_its_params_file_and_digest_and_the_lock_step_clock(tmp_path):
    """Catches: a trial's summary.json not saying which params it ran, nor their file and digest, and
    a rehearsal's rate reported without saying its clock is lock-step (issue 21.8)."""
    import hashlib
    params = tmp_path / "learned_params.toml"
    params.write_text("[params]\nstep_height = 0.07\n")
    hyq_cosim.rehearse("flat-0.5", params=params, duration=0.2, out=tmp_path / "rehearsal")
    summary = json.loads((tmp_path / "rehearsal" / "summary.json").read_text())
    assert summary["params_source"] == str(params)
    assert summary["params_sha256"] == hashlib.sha256(params.read_bytes()).hexdigest()
    assert summary["params"]["step_height"] == 0.07
    assert "lock-step" in summary["realtime"]["clock"]


def test_params_may_be_a_learning_run_directory(tmp_path):
    """Catches: `--params RUNDIR` refused as "not found" (issue 21.12): a learning's directory means its
    learned_params.toml; a directory without one is a clear error."""
    from controllers.rcf import Params
    from hyq_cosim.cosim.run import prepare
    (tmp_path / "learned_params.toml").write_text("[params]\nstep_height = 0.07\n")
    assert Params(prepare("flat-0.5", params=tmp_path).params).step_height == 0.07
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="without learned_params.toml"):
        prepare("flat-0.5", params=tmp_path / "empty")


# --- 9. workers
def test_more_workers_than_cores_are_capped_with_a_warning(caplog):
    """Catches: --workers 1000 starting 1000 processes on 2 cores (issue 21.9)."""
    from hyq_cosim.tuning.runner import local_workers
    cores = os.cpu_count() or 1
    with caplog.at_level("WARNING"):
        assert local_workers(1000) == cores
    assert f"has {cores} cores" in caplog.text
    assert local_workers(1) == 1 and local_workers(None) == cores
    with pytest.raises(ValueError, match="at least 1"):
        local_workers(0)


# --- 12, 13: next steps, --resume with run options, --compare of a non-trial directory
def test_learn_prints_the_next_commands_and_a_rerun_goes_to_a_new_directory(fast_rollouts, tmp_path, monkeypatch,
                                                                           capsys, caplog):
    """Catches: 'run directory: ...' and no next step (21.12); the main command run twice landing in
    the first run's directory (issue 21, must show)."""
    monkeypatch.chdir(tmp_path)
    assert learn_main(FAST + ["--max-rollouts", "10"]) == 0
    err = capsys.readouterr().err
    first = Path("runs/learn-flat-0.5-pi2-1")
    assert f"--params {first / 'learned_params.toml'}" in err and "trial --rehearse" in err
    with caplog.at_level("WARNING"):
        assert learn_main(FAST + ["--max-rollouts", "10"]) == 0
    second = Path("runs/learn-flat-0.5-pi2-1-2")
    assert str(second) in capsys.readouterr().err and f"this run goes to {second}" in caplog.text
    assert (first / "summary.json").exists() and (second / "summary.json").exists()


def test_resume_refuses_options_of_a_new_run(tmp_path, capsys):
    """Catches: --resume DIR --scenario other silently ignoring --scenario (issue 21.13)."""
    assert learn_main(["--resume", str(tmp_path), "--scenario", "flat-0.2"]) == 2
    err = capsys.readouterr().err
    assert "--scenario" in err and "its own settings" in err


def test_compare_of_a_non_trial_directory_says_so(tmp_path, capsys):
    """Catches: "error: --compare: 'cycle'" for a directory that holds no trial (issue 21.13)."""
    from hyq_cosim.commands.trial import main as trial_main
    (tmp_path / "sim").mkdir()
    (tmp_path / "sim" / "summary.json").write_text('{"status": "ok"}')
    assert trial_main(["--compare", str(tmp_path / "sim"), "--out", str(tmp_path / "cmp")]) == 2
    assert "is not a trial directory" in capsys.readouterr().err


# --- issue 20 item 10: strict JSON
def test_simulate_refuses_a_duration_inside_the_discard_time_before_the_run(tmp_path, capsys):
    """Catches: --duration below the scenario's discarded 2 s: status ok, NaN metrics and a bare NaN in
    summary.json (issue 20.10)."""
    from hyq_cosim.commands.simulate import main as simulate_main
    assert simulate_main(["--scenario", "flat-0.5", "--duration", "1.5", "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err
    assert "1.5 s" in err and "above 2 s" in err
    assert not (tmp_path / "s" / "summary.json").exists()


def test_run_files_are_strict_json_with_null_for_a_missing_number(tmp_path):
    """Catches: json.dumps writing NaN / Infinity (not JSON) into summary.json (issue 20.10): a short
    library simulation (metrics NaN) writes null, read back by a strict parser."""
    result = hyq_cosim.simulate("flat-0.5", duration=0.1)
    assert any(isinstance(v, float) and not math.isfinite(v) for v in result.summary.values())
    result.write(tmp_path / "short", figures=False, animation=False)
    summary = strict_json(tmp_path / "short" / "summary.json")
    assert any(v is None for v in summary.values())
    assert summary["duration_s"] == result.summary["duration_s"]     # finite numbers written exactly


def test_a_negative_vertical_contact_force_is_explained_in_the_output(tmp_path, capsys, monkeypatch):
    """Catches: `simulate` of the bare model reporting min_normal_force_N < 0 unexplained (issue 21.13).
    The contact law never pulls along its normal; what goes negative is the world-z component of a foot
    pressing sideways on a stone with friction acting down along it. The output must say so."""
    import hyq_cosim.commands.simulate as simulate_module
    real_run = __import__("hyq_cosim.multibody.testrun", fromlist=["run"]).run

    def run_with_a_sideways_push(*args, **kwargs):
        summary, rec = real_run(*args, **kwargs)
        return {**summary, "min_normal_force_N": -70.9}, rec       # the measured cobblestone figure
    monkeypatch.setattr("hyq_cosim.multibody.testrun.run", run_with_a_sideways_push)
    assert simulate_module.main(["--gait", "stand", "--duration", "0.05", "--out", str(tmp_path / "s")]) == 0
    out = capsys.readouterr().out
    assert "note: min_normal_force_N is the smallest world-vertical component" in out
    assert "never pulls" in strict_json(tmp_path / "s" / "summary.json")["min_normal_force_note"]


@pytest.mark.timeout(2400)
def test_the_bad_inputs_script_loses_nothing():
    """tests/bad_inputs.sh: every bad input of issue 21 through the real commands, from a scratch
    directory outside the repository; each refused (or capped and warned), no run's file changed."""
    proc = subprocess.run(["bash", str(REPO / "tests" / "bad_inputs.sh")], env={**env_with_sources(), "PYTHON": sys.executable},
                          capture_output=True, text=True, timeout=2300)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    assert "0 failure(s)" in proc.stdout


def test_the_one_time_native_build_is_announced_before_the_run(fast_rollouts, tmp_path, monkeypatch, capsys):
    """Catches: the first run sitting at 0/120 for 94 s with no word that something builds (issue 21.11):
    with an empty build cache, learn says 'building native parts' before its first rollout; with the
    parts built it says nothing."""
    events = []

    def recording_rollout(*args, **kwargs):
        events.append("rollout")
        return quadratic_rollout(*args, **kwargs)
    monkeypatch.setattr(learn_module, "evaluate_rollout", recording_rollout)
    real_print = print

    def recording_print(*args, **kwargs):
        if args and "building native parts" in str(args[0]):
            events.append("announced")
        real_print(*args, **kwargs)
    monkeypatch.setattr("builtins.print", recording_print)
    monkeypatch.setenv("HYQ_COSIM_CACHE", str(tmp_path / "empty-cache"))
    assert learn_main(FAST + ["--max-rollouts", "10", "--out", str(tmp_path / "r")]) == 0
    assert events[0] == "announced" and events.count("announced") == 1 and "rollout" in events
    events.clear()
    # a cache that holds every native part: nothing announced (before, this half used the user's default
    # cache and skipped wherever that was empty, as on every CI run; these rollouts build nothing, so the
    # parts are stand-ins with the build cache's names)
    from hyq_cosim.commands._common import NATIVE_PARTS
    built = tmp_path / "built-cache"
    for prefix in NATIVE_PARTS:
        (built / (prefix + "0123456789abcdef")).mkdir(parents=True)
    monkeypatch.setenv("HYQ_COSIM_CACHE", str(built))
    assert learn_main(FAST + ["--max-rollouts", "10", "--out", str(tmp_path / "r2")]) == 0
    assert "announced" not in events and "rollout" in events


def test_the_native_parts_prefixes_are_what_a_run_builds():
    """The announcement's stand-in cache above is made from NATIVE_PARTS itself, so it cannot notice a
    prefix that no build writes (a renamed library: every run would then announce a build). Here a real
    run's build cache: each prefix names something in it."""
    from fmus.cbuild import cache_dir
    from hyq_cosim.commands._common import NATIVE_PARTS
    from hyq_cosim.cosim.run import simulate
    assert simulate("flat-0.5", duration=0.01).status.value == "ok"      # builds (or finds) every part
    entries = [p.name for p in cache_dir().iterdir() if p.name != "unpacked" and not p.name.startswith(".")]
    assert all(any(e.startswith(prefix) for e in entries) for prefix in NATIVE_PARTS), (NATIVE_PARTS, entries)


def test_the_params_of_a_failed_learning_are_refused(monkeypatch, tmp_path):
    """Catches: `rehearse` running the params of a learning in which every rollout failed through CAN
    (issue 21.1): its run directory or its learned_params.toml is refused, naming the failure."""
    from hyq_cosim.cosim.run import prepare
    monkeypatch.setattr(learn_module, "evaluate_rollout", failing_rollout)
    out = tmp_path / "run"
    assert learn_main(FAST + ["--max-rollouts", "10", "--out", str(out)]) == 1
    for given in (out, out / "learned_params.toml"):
        with pytest.raises(ValueError, match="failed"):
            prepare("flat-0.5", params=given)
        with pytest.raises(ValueError, match="failed"):
            hyq_cosim.rehearse("flat-0.5", params=given, duration=0.2, out=tmp_path / "never")
    assert not (tmp_path / "never").exists()

"""Learning on the robot, rehearsed: a power loss at any point resumes with one log line per rollout and
the right safe policy, the committed report's first rollouts rerun bit for bit, and the held-out
comparison."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from hyq_cosim.rundir import read_jsonl
from hyq_cosim.trials.online import CHECKPOINT, OnlineConfig, learn_on_robot
from online_helpers import learn_short as _learn


def test_a_killed_learner_resumes_from_its_checkpoint(tmp_path):
    """Power loss: the command killed with SIGKILL mid-trot; the same command continues from the last
    rollout's checkpoint (the rollouts before it kept bit for bit)."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "hyq_cosim.learn", "--robot", "rehearse", "--start", "baseline", "--out", str(out),
           "--robot-time", "14", "--discard-cycles", "1", "--scored-cycles", "2", "--heldout-terrains", "0",
           "--envelope-plants", "none", "--quiet"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline and proc.poll() is None:
            ck = out / CHECKPOINT
            if ck.exists() and json.loads(ck.read_text())["learner"]["rollouts"] >= 2:
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    before = read_jsonl(out / "rollouts.jsonl")
    done = json.loads((out / CHECKPOINT).read_text())["learner"]["rollouts"]
    assert done >= 2
    again = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    assert "resuming" in again.stderr
    after = read_jsonl(out / "rollouts.jsonl")
    assert after[:done] == before[:done] and [r["rollout"] for r in after] == list(range(len(after)))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["robot_time_s"] <= 14.0 and "the next rollout needs" in summary["stop_reason"]
    assert summary["rollouts"] == len(after) > done


class _PowerLoss(BaseException):
    """The process dies here (nothing after it runs: no handler of the learning's catches it)."""


def test_a_learner_killed_between_a_rollouts_log_line_and_its_checkpoint_resumes_with_one_line_per_rollout(
        tmp_path, monkeypatch):
    """Catches the checkpoint written before the rollout's line in rollouts.jsonl: a power loss between
    the two leaves a checkpoint counting a rollout the log never got, and the resumed log skips its index
    for good. The loss is simulated at the second of rollout 2's two writes, whichever comes second."""
    import hyq_cosim.trials.online as online
    out = tmp_path / "run"
    real_append, real_write, written = online.append_line, online.atomic_write, set()

    def lost_at_the_second(write):
        written.add(write)
        if written == {"log", "checkpoint"}:
            raise _PowerLoss("between rollout 2's log line and its checkpoint")

    def append(path, line):
        if path.name == "rollouts.jsonl" and json.loads(line)["rollout"] == 2:
            lost_at_the_second("log")
        return real_append(path, line)

    def write(path, text, *args, **kwargs):
        if path.name == CHECKPOINT and json.loads(text)["learner"]["rollouts"] == 3:
            lost_at_the_second("checkpoint")
        return real_write(path, text, *args, **kwargs)
    monkeypatch.setattr(online, "append_line", append)
    monkeypatch.setattr(online, "atomic_write", write)
    with pytest.raises(_PowerLoss):
        _learn(out, 30.0)
    monkeypatch.undo()
    assert written == {"log", "checkpoint"}
    resumed = _learn(out, 16.0)
    rows = read_jsonl(out / "rollouts.jsonl")
    assert [r["rollout"] for r in rows] == list(range(len(rows)))
    assert resumed.status == "ok" and len(rows) > 3
    assert json.loads((out / CHECKPOINT).read_text())["learner"]["rollouts"] == len(rows) == resumed.summary["rollouts"]


class _PowerLossAfter:
    """An operator whose poll after the given number of finished rollouts is a power loss."""

    def __init__(self, rollouts: int):
        self.rollouts, self.rollout = rollouts, 0

    def poll(self):
        if self.rollout >= self.rollouts:
            raise _PowerLoss("after a rollout")
        return None


def test_the_checkpoint_after_a_rollout_holds_that_rollout_as_the_last_safe_policy(tmp_path):
    """Catches the checkpoint written before the finished rollout became the safe policy: a learning
    resumed after a power loss would warm up on the policy before it (not the last one that finished)."""
    from controllers.rcf import params_to_dict
    out = tmp_path / "run"
    with pytest.raises(_PowerLoss):
        _learn(out, 30.0, operator=_PowerLossAfter(2))
    rows = read_jsonl(out / "rollouts.jsonl")
    checkpoint = json.loads((out / CHECKPOINT).read_text())
    assert len(rows) == checkpoint["learner"]["rollouts"] == 2 and rows[0]["params"] != rows[1]["params"]
    assert params_to_dict(np.array(checkpoint["safe"])) == pytest.approx(rows[1]["params"], rel=1e-12)


def test_the_committed_on_robot_learning_reproduces_its_first_rollouts_bit_for_bit(tmp_path):
    """docs/online/flat-0.5-robot-like is the command's output: its first two rollouts (through the CAN
    rehearsal, with robot-like's sensor noise and CAN jitter) must come out the same to the last bit. A
    change that moves them must regenerate the report (docs/online/README.md). The committed envelope
    sweep is reused, as a restarted learning reuses its own (its 36 simulated rollouts would take 40 s;
    test_online.py checks the sweep itself)."""
    import shutil
    from pathlib import Path
    from hyq_cosim.rundir import claim_run_dir
    repo = Path(__file__).resolve().parent.parent
    committed = repo / "docs" / "online" / "flat-0.5-robot-like"
    if not committed.is_dir():
        pytest.skip("the repository's docs are not next to the tests")
    claim_run_dir(tmp_path / "run", "online-learning")
    shutil.copy(committed / "envelope.json", tmp_path / "run" / "envelope.json")
    result = learn_on_robot("flat-0.5", robot="rehearse", plant="robot-like", out=tmp_path / "run", progress=False,
                            start=str(repo / "docs" / "study" / "regenerated" / "learn-flat-0.5-pi2-1"),
                            config=OnlineConfig(max_robot_time=15.0, heldout_terrains=0), workers=2)
    mine, theirs = read_jsonl(tmp_path / "run" / "rollouts.jsonl"), read_jsonl(committed / "rollouts.jsonl")
    assert result.summary["step_height_floor"] == json.loads((committed / "summary.json").read_text())["step_height_floor"]
    assert len(mine) >= 2
    for a, b in zip(mine[:2], theirs[:2]):
        assert (a["cost"], a["params"], a["terms"]) == (b["cost"], b["params"], b["terms"])


def test_the_heldout_comparison_counts_falls_apart_and_pairs_the_terrains_it_walked():
    """A policy that falls on the plant has no CoT there: it must show as falls, not as a CoT averaged
    with NaN or a silent zero. The paired change is over the terrains both walked."""
    from controllers.rcf import Params
    from hyq_cosim.cosim.run import prepare
    from hyq_cosim.trials.online import heldout_comparison
    s = prepare("flat-0.5")
    low = s.baseline.copy()
    low[Params.index("step_height")] = 0.02                   # scuffs and falls on robot-like (the sweep above)
    out = heldout_comparison(s, {"policy": s.baseline, "start": s.baseline, "low": low}, "robot-like",
                             OnlineConfig(heldout_terrains=2), workers=1)
    assert out["heldout_falls_low"] == 2 and out["heldout_cot_low"] is None
    assert out["heldout_falls_policy"] == 0 and 0.1 < out["heldout_cot_policy"] < 0.5
    assert out["heldout_cot_change"] == pytest.approx(0.0, abs=1e-12)        # the same policy, paired terrains
    assert len(set(out["heldout_seeds"])) == 2

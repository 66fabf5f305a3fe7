"""Learning on the robot, rehearsed: supervisor trips and falls scored and recovered from, the trip
budget, a lost or non-finite odometry input, the operator's commands, interrupts, resumes with other
settings."""
from __future__ import annotations

import json
import math

import pytest

from hyq_cosim.rundir import read_jsonl
from hyq_cosim.trials.online import CHECKPOINT, OdometryLost, PlantOdometry, ScriptedOperator
from online_helpers import learn_short as _learn


def test_a_supervisor_trip_mid_rollout_is_a_failure_and_the_next_trot_starts_from_the_last_safe_policy(tmp_path):
    tripped = []

    def trip(k, master, sim):
        if k == 1500 and not tripped:                                        # 6 s in: inside a rollout
            tripped.append(k)
            master.supervisor.trip(master.t, "injected", "a test trips the supervisor mid-rollout")
    result = _learn(tmp_path / "run", 14.0, inject=trip)            # room for a second trot's rollout
    rows = read_jsonl(tmp_path / "run" / "rollouts.jsonl")
    s = result.summary
    assert tripped and s["trips"] == 1 and s["falls"] == 0 and s["trots"] == 2 and result.status == "ok"
    failed = [i for i, r in enumerate(rows) if r["status"] != "ok"]
    assert len(failed) == 1 and rows[failed[0]]["status"] == "hold"
    assert rows[failed[0]]["cost"] == pytest.approx(1000.0)                  # phi_fail, the learner's penalty
    assert s["trip_log"][0]["rollout"] == failed[0] and "injected" in s["trip_log"][0]["status"]
    safe = rows[failed[0] - 1]["params"]                                      # the last rollout that finished
    second = read_jsonl(tmp_path / "run" / "trot-02" / "policies.jsonl")
    from hyq_cosim.cosim.scenario import load_scenario
    from controllers.rcf import params_to_dict
    assert second[0]["mode"] == "startup" and second[0]["params"] == pytest.approx(
        params_to_dict(load_scenario("flat-0.5").baseline))                     # the hand-tuned gait ramps it in
    assert second[1]["mode"] == "warmup" and second[1]["params"] == pytest.approx(safe)
    assert second[2]["mode"] == "rollout"
    assert rows[-1]["trot"] == 2 and rows[-1]["status"] == "ok"               # the learning went on


def test_the_trip_budget_ends_the_learning_in_hold(tmp_path):
    def trip(k, master, sim):
        if k == 1200:
            master.supervisor.trip(master.t, "injected", "every trot trips")
    result = _learn(tmp_path / "run", 60.0, inject=trip, config={"max_trips": 2})
    assert result.status == "tripped" and result.summary["trips"] == 2
    assert "2 trips" in result.summary["stop_reason"] and result.summary["robot_time_s"] < 15.0


class _FlakyOdometry(PlantOdometry):
    def __init__(self, lose_after: int):
        self.calls, self.lose_after = 0, lose_after

    def __call__(self, t, row, plant_state):
        self.calls += 1
        if self.calls > self.lose_after:
            raise OdometryLost("motion capture: no frame for 100 ms")
        return super().__call__(t, row, plant_state)


class _BlindOdometry(PlantOdometry):
    """A state estimator that, from its n-th reading on, answers NaN instead of raising."""

    def __init__(self, blind_after: int):
        self.calls, self.blind_after = 0, blind_after

    def __call__(self, t, row, plant_state):
        self.calls += 1
        speed, cop, com = super().__call__(t, row, plant_state)
        return (math.nan, cop, com) if self.calls > self.blind_after else (speed, cop, com)


def test_a_non_finite_odometry_reading_is_a_lost_input_not_a_score(tmp_path):
    """Catches a NaN reading scored: the rollout's cost became NaN, logged as an ok rollout with cost
    null, PI² silently got the fail penalty for it, and the learning went on as if measured."""
    out = tmp_path / "run"
    result = _learn(out, 12.0, odometry=_BlindOdometry(blind_after=600))
    rows = read_jsonl(out / "rollouts.jsonl")
    assert result.status == "odometry lost" and "non-finite" in result.summary["stop_reason"]
    assert rows and all(r["status"] == "ok" and r["cost"] is not None and math.isfinite(r["cost"]) for r in rows)


def test_a_lost_odometry_ends_the_trot_unscored_and_the_same_call_resumes(tmp_path):
    out = tmp_path / "run"
    lost = _learn(out, 12.0, odometry=_FlakyOdometry(lose_after=600))
    assert lost.status == "odometry lost" and "motion capture" in lost.summary["stop_reason"]
    rows = read_jsonl(out / "rollouts.jsonl")
    assert rows and all(r["status"] == "ok" for r in rows)                   # nothing scored from missing data
    before = lost.summary["robot_time_s"]
    resumed = _learn(out, 12.0)
    rows2 = read_jsonl(out / "rollouts.jsonl")
    assert resumed.status == "ok" and rows2[:len(rows)] == rows and len(rows2) > len(rows)
    assert before < resumed.summary["robot_time_s"] <= 12.0 and resumed.summary["trots"] == 2
    assert "the next rollout needs" in resumed.summary["stop_reason"]        # it learned to the budget


def test_the_operator_pauses_resumes_and_stops_and_a_stopped_learning_resumes(tmp_path):
    out = tmp_path / "run"
    op = ScriptedOperator([(1, "pause"), (1, "resume"), (3, "stop")])
    stopped = _learn(out, 40.0, operator=op)
    rows = read_jsonl(out / "rollouts.jsonl")
    assert stopped.status == "stopped" and len(rows) == 4 and not op.commands
    # the pause trotted the safe policy for a gait cycle between rollouts 1 and 2, unscored
    gap = rows[2]["robot_time_s"] - rows[2]["scored_s"] - rows[1]["robot_time_s"]
    gap_01 = rows[1]["robot_time_s"] - rows[1]["scored_s"] - rows[0]["robot_time_s"]
    assert gap > gap_01 + 0.3
    resumed = _learn(out, 10.0)
    assert resumed.status == "ok" and read_jsonl(out / "rollouts.jsonl")[:4] == rows


def test_a_pause_left_on_ends_the_learning_within_its_robot_time(tmp_path):
    """A paused robot trots the safe policy, on robot time. Catches the budget checked only when a rollout
    ends: an operator who paused and walked away had the trot run on to its backstop, ramp + 30 s past
    the budget."""
    out = tmp_path / "run"
    paused = _learn(out, 10.0, operator=ScriptedOperator([(1, "pause")]))
    s = paused.summary
    assert paused.status == "ok" and s["rollouts"] == 2 and s["robot_time_s"] <= 10.0
    assert "the next rollout needs" in s["stop_reason"]


def test_a_learning_that_used_its_trip_budget_starts_no_trot_when_the_same_command_runs_again(tmp_path):
    """Catches the trip budget checked only after a trip: the same command on the directory (the way to
    resume after a power loss) started another trot, and every retry one more, past the budget that
    ended the learning in HOLD. A larger --max-trips continues it."""
    def trip(k, master, sim):
        if k == 1200:
            master.supervisor.trip(master.t, "injected", "the trot trips")
    out = tmp_path / "run"
    first = _learn(out, 30.0, inject=trip, config={"max_trips": 1})
    assert first.status == "tripped" and first.summary["trips"] == 1 and first.summary["trots"] == 1
    again = _learn(out, 30.0, config={"max_trips": 1})
    assert again.status == "tripped" and again.summary["trots"] == 1 and not (out / "trot-02").exists()
    assert "trips (the budget)" in again.summary["stop_reason"]


def test_an_interrupted_learning_keeps_the_robot_time_trotted_since_its_last_rollout(tmp_path):
    """Catches Ctrl-C (or SIGTERM) leaving the checkpoint as the last rollout wrote it: the robot time
    since then (the rollout under way, a new trot's ramp and warm-up) vanished from robot_time_s, the
    figure the learning minimises, at every interruption. Interrupted before cycle 2700: 10.8 s trotted."""
    def interrupt(k, master, sim):
        if k == 2700:
            raise KeyboardInterrupt
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        _learn(out, 30.0, inject=interrupt)
    checkpoint = json.loads((out / CHECKPOINT).read_text())
    rows = read_jsonl(out / "rollouts.jsonl")
    assert checkpoint["learner"]["rollouts"] == len(rows) and rows[-1]["robot_time_s"] < 2700 * 0.004 - 0.5
    assert checkpoint["robot_time_s"] == pytest.approx(2700 * 0.004, abs=1e-9)


def test_a_resume_with_other_settings_is_refused_naming_each_setting_and_both_values(tmp_path):
    """Catches a refusal that dumps the whole stored configuration: the operator must see which setting
    differs and what the learning had. Refused before any trot (no trot directory is added)."""
    from hyq_cosim.rundir import RunDirError
    out = tmp_path / "run"
    _learn(out, 4.0, config={"warmup_cycles": 0})
    trots = sorted(p.name for p in out.glob("trot-*"))
    with pytest.raises(RunDirError) as refused:
        _learn(out, 8.0, plant="robot-like", config={"warmup_cycles": 0, "discard_cycles": 2})
    message = str(refused.value)
    assert "plant 'nominal' there, 'robot-like' now" in message and "discard_cycles 1 there, 2 now" in message
    assert "scored_cycles" not in message and sorted(p.name for p in out.glob("trot-*")) == trots

"""Learning on the robot (issue 24), rehearsed: PI² rollouts as one continuous trot through the CAN path,
policy changes at gait-cycle boundaries without a jump, failures scored and recovered from, a checkpoint
after every rollout, the operator's commands, and an odometry input that must be there."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from hyq_cosim.rundir import read_jsonl
from hyq_cosim.trials.online import (CHECKPOINT, OdometryLost, OnlineConfig, PlantOdometry, ScriptedOperator,
                                     learn_on_robot)

# short rollouts (1 discarded and 2 scored gait cycles, ~1.8 s) so a test sees several policy changes
SHORT = dict(discard_cycles=1, scored_cycles=2, warmup_cycles=2, heldout_terrains=0, envelope_plants=())


def _telemetry(path):
    a = np.genfromtxt(path, delimiter=",", names=True)
    return a["t"], np.stack([a[f"foot_des{k}"] for k in range(12)], 1)


def _learn(out, budget, **kw):
    options = {**SHORT, **kw.pop("config", {})}
    return learn_on_robot("flat-0.5", robot="rehearse", start="baseline", out=out, progress=False,
                          config=OnlineConfig(max_robot_time=budget, **options), **kw)


@pytest.fixture(scope="module")
def online(tmp_path_factory):
    out = tmp_path_factory.mktemp("online") / "run"
    return _learn(out, 16.0, config={"warmup_cycles": 3}), out


def test_rollouts_are_one_continuous_trot_whose_policy_changes_without_a_jump(online):
    """Catches a policy switched mid-cycle or with the RCF's clock left running: its phase f t jumps when
    f changes (a few Hz x several s), and the desired feet jump by centimetres in one 4 ms tick. The
    largest per-tick change of the desired feet over the rollouts must stay within what the warm-up's
    fixed policy shows (the samples differ from it by one exploration sigma)."""
    result, out = online
    rows = read_jsonl(out / "rollouts.jsonl")
    assert result.status == "ok" and len(rows) >= 6 and result.summary["trots"] == 1
    assert len({json.dumps(r["params"], sort_keys=True) for r in rows}) == len(rows)   # every rollout its own policy
    t, feet = _telemetry(out / "trot-01" / "telemetry.csv")
    step = np.abs(np.diff(feet, axis=0)).max(axis=1)
    changes = read_jsonl(out / "trot-01" / "policies.jsonl")
    assert [c["mode"] for c in changes[:3]] == ["startup", "warmup", "rollout"] and len(changes) == len(rows) + 2
    first_rollout = changes[2]["t"]
    warm = step[(t[1:] > 1.2) & (t[1:] < first_rollout)]                    # past the ramp, before any sample
    later = step[t[1:] > first_rollout]
    assert warm.size > 200 and later.size > 1000
    assert later.max() <= 1.3 * warm.max(), (later.max(), warm.max())


def test_the_learning_stops_at_its_robot_time_and_reports_it(online):
    result, out = online
    s = result.summary
    rows = read_jsonl(out / "rollouts.jsonl")
    assert 16.0 <= s["robot_time_s"] <= 16.0 + 3.0                         # the last rollout finishes
    assert s["falls"] == s["trips"] == 0 and s["rollouts"] == len(rows)
    assert s["exploration_time_s"] == pytest.approx(sum(r["scored_s"] for r in rows), rel=1e-9)
    assert all(r["status"] == "ok" and 0.45 < r["speed_mps"] < 0.56 for r in rows)
    # the learner's region: every sample inside the envelope around the start policy
    lo, hi = (np.array(s["envelope"][k]) for k in ("lower", "upper"))
    from controllers.rcf import LEARNING_VARIABLES
    for r in rows:
        x = np.array([r["params"][v.name] for v in LEARNING_VARIABLES])
        free = lo < hi
        assert np.all(x[free] >= lo[free] - 1e-12) and np.all(x[free] <= hi[free] + 1e-12)
    assert (out / "learned_params.toml").is_file() and (out / "learning_curve.png").stat().st_size > 1000
    assert json.loads((out / CHECKPOINT).read_text())["learner"]["rollouts"] == len(rows)
    # the budget ended the trot like a last cycle: HOLD and the shutdown, no fault on record
    trot = json.loads((out / "trot-01" / "summary.json").read_text())
    assert trot["status"] == "ok" and trot["faults"] == []


def test_a_supervisor_trip_mid_rollout_is_a_failure_and_the_next_trot_starts_from_the_last_safe_policy(tmp_path):
    tripped = []

    def trip(k, master, sim):
        if k == 1500 and not tripped:                                        # 6 s in: inside a rollout
            tripped.append(k)
            master.supervisor.trip(master.t, "injected", "a test trips the supervisor mid-rollout")
    result = _learn(tmp_path / "run", 12.0, inject=trip)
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
    assert resumed.summary["robot_time_s"] >= 12.0 > before and resumed.summary["trots"] == 2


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
    resumed = _learn(out, 12.0)
    assert resumed.status == "ok" and read_jsonl(out / "rollouts.jsonl")[:4] == rows


def test_a_hardware_learning_without_an_odometry_source_is_refused_before_any_bus_opens(tmp_path):
    config = tmp_path / "buses.toml"
    config.write_text("".join(f'[[bus]]\ninterface = "virtual"\nchannel = "never-opened-{k}"\n' for k in range(4)))
    with pytest.raises(ValueError, match=r"\[odometry\] source"):
        learn_on_robot("flat-0.5", robot=str(config), start="baseline", out=tmp_path / "run")
    assert not (tmp_path / "run").exists()
    with pytest.raises(ValueError, match="params"):
        learn_on_robot("flat-0.5", robot="rehearse", start=str(tmp_path / "no-such-run"), out=tmp_path / "run")
    assert not (tmp_path / "run").exists()
    with pytest.raises(ValueError, match="only a rehearsal drives a plant"):
        learn_on_robot("flat-0.5", robot=str(config), plant="robot-like", start="baseline", out=tmp_path / "run")


def test_a_killed_learner_resumes_from_its_checkpoint(tmp_path):
    """Power loss: the command killed with SIGKILL mid-trot; the same command continues from the last
    rollout's checkpoint (the rollouts before it kept bit for bit)."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "hyq_cosim.learn", "--robot", "rehearse", "--start", "baseline", "--out", str(out),
           "--robot-time", "14", "--discard-cycles", "1", "--scored-cycles", "2", "--heldout-terrains", "0", "--quiet"]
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
    assert summary["robot_time_s"] >= 14.0 and summary["rollouts"] == len(after)


def test_a_rehearsed_trot_walks_a_walkway_long_enough_for_its_robot_time():
    """A scenario's field ends after 16.5 m and the plane z = 0 follows: a 10-minute learning on
    cobblestones would walk most of it on a flat floor."""
    from hyq_cosim.cosim.run import prepare
    from hyq_cosim.trials.online import walkway
    s = prepare("cobblestones-0.5", plant="robot-like")
    w = walkway(s, 600.0)
    tc = w.model.terrain
    assert tc.x_range[1] - tc.x_range[0] >= 0.5 * 600 * 1.2 and tc.y_range[0] <= -3.0 and tc.y_range[1] >= 3.0
    assert (tc.kind, tc.seed, tc.max_height) == (s.model.terrain.kind, s.model.terrain.seed, s.model.terrain.max_height)
    from hyq_cosim.multibody.terrain import make_terrain
    field = make_terrain(tc)
    assert field.x0 + (field.heights.shape[0] - 1) * field.dx >= 300.0
    assert field.heights[-200:-1, 1:-1].max() > 0.025                    # stones at the far end, not the plane


@pytest.mark.parametrize("args, message", [
    (["--robot", "rehearse"], "--out DIR"),
    (["--robot", "rehearse", "--out", "x", "--plants", "nominal"], "--plants"),
    (["--robot", "rehearse", "--out", "x", "--algorithm", "cma-es"], "--algorithm"),
    (["--plant", "robot-like"], "--robot rehearse"),
    # simulation options that would be ignored (--clearance-margin would not raise the envelope's floor)
    (["--robot", "rehearse", "--out", "x", "--start", "baseline", "--robot-time", "2", "--heldout-terrains", "0",
      "--clearance-margin", "0.05", "--max-rollouts", "10"], "--max-rollouts, --clearance-margin: not an option"),
])
def test_the_command_refuses_options_that_do_not_fit_a_learning_on_the_robot(args, message, tmp_path, capsys,
                                                                                 monkeypatch):
    from hyq_cosim.commands.learn import main
    monkeypatch.chdir(tmp_path)
    assert main(args) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_the_envelope_floor_is_the_lowest_step_height_that_walks_on_the_plants_plus_a_margin():
    """The exploration envelope from simulation: the hand-tuned gait with its step height lowered scuffs
    and falls on robot-like's uneven, softer floor before it does on the model. Catches a sweep that
    ignores the plant (the floors would be equal), a floor without its margin, or one taken from a
    height that failed."""
    from hyq_cosim.cosim.run import prepare
    from hyq_cosim.trials.online import step_height_floor
    s = prepare("flat-0.5")
    floors = {}
    for plant in ("nominal", "robot-like"):
        r = step_height_floor(s, s.baseline, OnlineConfig(envelope_plants=(plant,), envelope_seeds=1,
                                                          envelope_duration=6.0, clearance_margin=0.01),
                              workers=1, progress=False)
        *failing, last = r["sweep"]
        assert last["statuses"] == {plant: ["ok"]} and last["step_height"] == r["lowest_walking"]
        assert all(e["statuses"][plant] != ["ok"] for e in failing)
        assert r["floor"] == pytest.approx(r["lowest_walking"] + 0.01)
        floors[plant] = r["lowest_walking"]
    assert floors["robot-like"] > floors["nominal"], floors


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


def test_resuming_with_other_settings_is_refused_naming_them_and_budgets_may_change(online, tmp_path):
    """Catches a resume check that compares the checkpoint's JSON lists with the config's tuples (every
    resume of a learning with envelope plants was refused), or one that lets a changed rollout
    definition continue a learning scored with another."""
    import shutil
    from hyq_cosim.rundir import RunDirError
    _, out = online
    copy = tmp_path / "copy"
    shutil.copytree(out, copy, ignore=shutil.ignore_patterns(".lock", "trot-*"))
    with pytest.raises(RunDirError, match=r"scored_cycles 2 there, 3 now"):
        _learn(copy, 16.0, config={"warmup_cycles": 3, "scored_cycles": 3})
    data = json.loads((copy / CHECKPOINT).read_text())
    data["config"]["envelope_plants"] = ["robot-like"]        # a learning whose envelope came from a plant
    (copy / CHECKPOINT).write_text(json.dumps(data))
    envelope = (copy / "envelope.json").read_text()
    resumed = _learn(copy, 16.0, config={"warmup_cycles": 3, "envelope_plants": ("robot-like",)})
    assert resumed.status == "ok" and resumed.summary["rollouts"] == data["learner"]["rollouts"]   # budget used
    # the envelope is the one the learning started with: a resume neither sweeps again nor moves the floor
    assert (copy / "envelope.json").read_text() == envelope
    assert resumed.summary["step_height_floor"] == data["floor"]
@pytest.mark.parametrize("scenario", ["flat-0.5", "cobblestones-0.5"])
def test_every_sample_lies_inside_the_exploration_envelope_and_keeps_the_gait_speed_consistent(scenario, tmp_path):
    """Catches the simulation's speed-consistency projection (the step length set from Ls f / D) moving a
    sample past the envelope: it knows only the variables' bounds (measured before the fix: step length up
    to 1.3 cm, 1.3 sigma, outside on cobblestones-0.5). 400 PI² samples with random costs, no robot. The
    speed constraint Ls f / (D v*) in [1, 1.2] must still hold wherever the envelope allows it."""
    from hyq_cosim.cosim.run import prepare
    from hyq_cosim.trials.online import OnlineLearner
    from controllers.rcf import Params
    s = prepare(scenario)
    learner = OnlineLearner(s, OnlineConfig(), s.baseline.copy(), tmp_path)
    lo, hi = learner.lower, learner.upper
    L, F = Params.index("step_length"), Params.index("step_frequency")
    rng = np.random.default_rng(3)
    for i in range(400):
        x = learner.next_params()
        assert np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12), (i, np.flatnonzero((x < lo) | (x > hi)))
        P = Params(x)
        ratio = P.step_length * P.step_frequency / (P.duty_factor * s.desired_speed)
        at_envelope = any(np.isclose(x[j], b, rtol=0, atol=1e-12) for j in (L, F) for b in (lo[j], hi[j]))
        assert 1.0 - 1e-9 <= ratio <= 1.2 + 1e-9 or at_envelope, (i, ratio)
        learner.tell(rng.uniform(5.0, 10.0))
    assert np.all(learner.policy >= lo - 1e-12) and np.all(learner.policy <= hi + 1e-12)


def _steady_rows(samples: int, model, period: float):
    """A stationary trot's telemetry as a rollout's scored rows: every sample alike, each running term of
    the seed's cost above its dead band (speed 20 % low, 720 J/m, feet 5 cm off their targets)."""
    from hyq_cosim.robot.description import leg_forward_kinematics
    q = 0.5 * (model.joint_lower + model.joint_upper)
    feet = np.array([leg_forward_kinematics(leg, q[3 * k:3 * k + 3]) for k, leg in enumerate(model.legs)])
    feet_des = (feet + [0.05, 0.0, 0.0]).ravel()
    qd, tau = np.full(12, 1.0), np.full(12, 30.0)
    return [(i * period, 0.4, qd, tau, q, feet_des, np.zeros(3), np.zeros(3)) for i in range(samples)]


def test_a_rollouts_cost_does_not_depend_on_how_many_samples_its_gait_cycles_hold(tmp_path):
    """Catches the running cost summed over a fixed number of gait cycles: 6 cycles at 2 Hz are 750
    samples, at 1.5 Hz 1000, so the same steady gait would cost a third less at the higher frequency and
    PI² would learn the step frequency from the window's length. Reference: learning.cost over the
    simulation learner's scored part (duration - discard_time) of the same stationary signal."""
    import types
    from hyq_cosim.cosim.run import prepare
    from hyq_cosim.trials.online import OnlineLearning
    from learning.cost import CostWeights, RolloutSignals, rollout_cost
    s = prepare("flat-0.5")
    period = s.controller_period
    learning = OnlineLearning(s, s, OnlineConfig(), s.baseline.copy(), tmp_path, "rehearse", None, PlantOdometry(),
                              ScriptedOperator([]))
    learning.progress = False
    for frequency in (1.5, 2.0):
        samples = int(round(6 / frequency / period))
        session = types.SimpleNamespace(rollout_params=learning.learner.next_params(), period=period, rollout_t0=0.0,
                                        rows=_steady_rows(samples, learning.model, period))
        learning.finish_rollout(session, samples, failed=False)
    costs = [r["cost"] for r in read_jsonl(tmp_path / "rollouts.jsonl")]
    reference_samples = int(round((s.duration - s.discard_time) / period))
    t, v, qd, tau, q, fdes, cop, com = (np.array(c, float) for c in zip(*_steady_rows(reference_samples,
                                                                                      learning.model, period)))
    from hyq_cosim.trials.online import _feet
    m = learning.model
    sig = RolloutSignals(t, v, qd, tau, q, np.stack([_feet(m, qi) for qi in q]), fdes.reshape(-1, 4, 3), cop, com,
                         m.joint_lower, m.joint_upper, m.joint_effort, m.total_mass, s.desired_speed)
    reference = rollout_cost(sig, CostWeights(discard_time=0.0))
    assert reference.r_s > 0 and reference.r_e > 0 and reference.r_ft > 0 and reference.r_tau > 0
    assert costs == pytest.approx([reference.total] * 2, rel=1e-9)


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


def test_the_gait_clock_switch_keeps_every_legs_phase_the_tick_interval_and_the_finished_ramp(tmp_path):
    """The RCF's clock over 200 policy changes (PI²'s own samples), without a robot: at each switch every
    leg's phase fmod(f t + offset, 1) advances by what one tick at the old frequency gives (within the
    frequency change times a tick: the time past the boundary), the memory's previous tick stays one
    period back (the joint accelerations' backward difference), and the clock stays past the start-up ramp
    (RCF._ramp = 1 from then on). Catches the clock left running, the time past the boundary dropped, the
    memory not moved with the clock and a whole number of cycles that ends inside the ramp."""
    import types
    from controllers.layout import MEMORY
    from controllers.rcf import TROT_OFFSETS, Params
    from hyq_cosim.cosim.controller import hyq_rcf
    from hyq_cosim.cosim.run import prepare
    from hyq_cosim.trials.online import OnlineLearning, TrotSession
    s = prepare("flat-0.5")
    learning = OnlineLearning(s, s, OnlineConfig(**SHORT), s.baseline.copy(), tmp_path, "rehearse", None,
                              PlantOdometry(), ScriptedOperator([]))
    learning.progress = False
    settings, period = hyq_rcf().settings, s.controller_period
    ramp = max(settings.ramp_min, s.desired_speed / settings.ramp_accel)     # RCF._ramp's length
    session = TrotSession(learning, period, ramp)
    ctrl = types.SimpleNamespace(params=np.zeros_like(s.baseline), memory=np.zeros(MEMORY.size))
    F = Params.index("step_frequency")
    switches, k = 0, 0
    while switches < 200:
        f_before = float(ctrl.params[F])
        t = session.gait_time(k, ctrl)
        f = float(ctrl.params[F])
        phases = np.array([np.fmod(f * t + o, 1.0) for o in TROT_OFFSETS])
        if k > 0:
            assert t - ctrl.memory[MEMORY.previous_time][0] == pytest.approx(period, abs=1e-12)
            advance = np.mod(phases - previous + 0.5, 1.0) - 0.5
            assert np.abs(advance - f_before * period).max() <= abs(f - f_before) * period + 1e-9, (k, advance)
            if f != f_before:
                switches += 1
                assert t >= ramp, (k, t)
        ctrl.memory[MEMORY.previous_time] = t                   # what the controller's memory_next holds
        previous, k = phases, k + 1
    assert learning.learner.rollouts > 150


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


def test_on_the_robot_the_enter_that_confirms_a_new_trot_comes_through_the_key_reader(tmp_path):
    """Catches a second reader of the operator's terminal: with the key thread reading stdin, input()
    raced it for every line, so the Enter confirming that the robot is back on its feet could go to the
    thread and the prompt wait for another. A line typed before the prompt (here "p") must not confirm.
    The keys come through a pipe (stdin is never read); the reader thread ends with its input."""
    import threading
    from hyq_cosim.cosim.run import prepare
    from hyq_cosim.trials.online import KeyboardOperator, OnlineLearning
    s = prepare("flat-0.5")
    r, w = os.pipe()
    keys_in, keys_out = os.fdopen(r), os.fdopen(w, "w")
    try:
        operator = KeyboardOperator(stream=keys_in)
        learning = OnlineLearning(s, s, OnlineConfig(), s.baseline.copy(), tmp_path, "hardware", None,
                                  PlantOdometry(), operator)
        learning.segments = 2
        keys_out.write("p\n")
        keys_out.flush()
        deadline = time.monotonic() + 60
        command = None
        while command is None and time.monotonic() < deadline:
            command = operator.poll()
            time.sleep(0.01)
        assert command == "pause"
        confirmed = threading.Event()
        confirming = threading.Thread(target=lambda: (learning._confirm_on_robot(), confirmed.set()), daemon=True)
        confirming.start()
        assert operator.awaiting.wait(60) and not confirmed.is_set()        # the earlier "p" did not confirm
        keys_out.write("\n")
        keys_out.flush()
        assert confirmed.wait(60)
        confirming.join(60)
    finally:
        keys_out.close()
    operator.thread.join(60)
    assert not operator.thread.is_alive()
    keys_in.close()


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


def test_learn_on_the_robot_refuses_the_simulation_learnings_options_it_would_ignore(tmp_path):
    """Catches hyq_cosim.learn(..., robot=...) dropping its other arguments: heldout_terrains=0 (or
    seed= beside online=) would be silently replaced by OnlineConfig's, and the learning run anyway."""
    from hyq_cosim import learn
    online = OnlineConfig(max_robot_time=2.0, heldout_terrains=0)
    with pytest.raises(ValueError, match="max_rollouts, heldout_terrains do not apply"):
        learn("flat-0.5", robot="rehearse", start="baseline", heldout_terrains=0, max_rollouts=10, online=online,
              out=tmp_path / "a", progress=False)
    with pytest.raises(ValueError, match="seed do not apply"):
        learn("flat-0.5", robot="rehearse", start="baseline", seed=7, online=online, out=tmp_path / "b",
              progress=False)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_the_heldout_comparison_does_not_count_a_fallen_run_as_a_gain(monkeypatch):
    """Catches the paired change taken over every terrain, a run that fell included: its partial CoT
    (low: it stopped early) reported as part of a gain, while heldout_cot_policy itself was NaN. Here the
    learned policy falls on one of 5 terrains; the comparison must say so and claim no change."""
    import hyq_cosim.tuning.evaluate as evaluate
    from hyq_cosim.trials.online import heldout_comparison
    calls = []

    def rollout(scenario, params, seed, policy_cost=math.inf, weights=None, plant=None):
        calls.append(seed)
        policy = len(calls) <= 5
        fell = policy and len(calls) == 3
        return {"status": "fell" if fell else "ok", "cot_mech": 0.10 if fell else (0.20 if policy else 0.25)}
    monkeypatch.setattr(evaluate, "evaluate_rollout", rollout)
    out = heldout_comparison(None, {"policy": None, "start": None}, None, OnlineConfig(heldout_terrains=5), workers=1)
    assert out["heldout_falls_policy"] == 1 and out["heldout_falls_start"] == 0
    assert out["heldout_cot_start"] == pytest.approx(0.25) and out["heldout_cot_policy"] == pytest.approx(0.20)
    assert out["heldout_cot_change"] == pytest.approx(-0.2)            # over the 4 terrains both walked


def test_the_command_exits_with_failure_when_the_trip_budget_ended_the_learning_in_hold(tmp_path, capsys,
                                                                                       monkeypatch):
    """Catches exit status 0 for a learning the trip budget ended in HOLD: a script running the command
    would take the learned policy as finished. (The learning itself is replaced: its trip path has its
    own tests above.)"""
    import hyq_cosim.trials.online as online
    from hyq_cosim.commands._common import EXIT_FAILED
    from hyq_cosim.commands.learn import main
    summary = {"status": "tripped", "stop_reason": "3 trips (the budget): the learning ends in HOLD"}
    monkeypatch.setattr(online, "learn_on_robot", lambda *a, **kw: online.OnlineResult("tripped", summary, tmp_path))
    assert main(["--robot", "rehearse", "--out", str(tmp_path / "run"), "--quiet"]) == EXIT_FAILED
    assert "3 trips (the budget)" in capsys.readouterr().err


def test_the_committed_on_robot_learning_reproduces_its_first_rollouts_bit_for_bit(tmp_path):
    """docs/online/flat-0.5-robot-like is the command's output: its envelope sweep and its first two
    rollouts (through the CAN rehearsal, with robot-like's sensor noise and CAN jitter) must come out the
    same to the last bit. A change that moves them must regenerate the report (docs/online/README.md)."""
    from pathlib import Path
    repo = Path(__file__).resolve().parent.parent
    committed = repo / "docs" / "online" / "flat-0.5-robot-like"
    if not committed.is_dir():
        pytest.skip("the repository's docs are not next to the tests")
    result = learn_on_robot("flat-0.5", robot="rehearse", plant="robot-like", out=tmp_path / "run", progress=False,
                            start=str(repo / "docs" / "study" / "regenerated" / "learn-flat-0.5-pi2-1"),
                            config=OnlineConfig(max_robot_time=12.0, heldout_terrains=0), workers=2)
    mine, theirs = read_jsonl(tmp_path / "run" / "rollouts.jsonl"), read_jsonl(committed / "rollouts.jsonl")
    assert result.summary["step_height_floor"] == json.loads((committed / "summary.json").read_text())["step_height_floor"]
    assert len(mine) >= 2
    for a, b in zip(mine[:2], theirs[:2]):
        assert (a["cost"], a["params"], a["terms"]) == (b["cost"], b["params"], b["terms"])

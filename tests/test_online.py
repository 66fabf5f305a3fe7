"""Learning on the robot (issue 24), rehearsed: PI² rollouts as one continuous trot through the CAN path,
policy changes at gait-cycle boundaries without a jump, the exploration envelope, the cost, the command's
and the API's refusals. Faults and recovery: test_online_faults.py; power loss and the committed report:
test_online_resume.py."""
from __future__ import annotations

import json
import math
import os
import time

import numpy as np
import pytest

from hyq_cosim.rundir import read_jsonl
from hyq_cosim.trials.online import CHECKPOINT, OnlineConfig, PlantOdometry, ScriptedOperator, learn_on_robot
from online_helpers import SHORT, learn_short as _learn, telemetry as _telemetry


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
    # no rollout starts that would end past the budget (issue 24: "within 5 min" was 303 s of a 300 s
    # budget): the learning stops within it, with less left than one more rollout of the next sample takes
    assert s["robot_time_s"] <= 16.0 and "the next rollout needs" in s["stop_reason"], s["stop_reason"]
    from controllers.rcf import Params
    f_low = s["envelope"]["lower"][Params.index("step_frequency")]          # the slowest sample's cycles
    assert 16.0 - s["robot_time_s"] < (SHORT["discard_cycles"] + SHORT["scored_cycles"]) / f_low + 0.004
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
    (["--robot", "rehearse", "--out", "x", "--algorithm", "bo"], "algorithm = 'bo': use auto or one of pi2"),
    (["--plant", "robot-like"], "--robot rehearse"),
    (["--envelope-plants", "robot-like"], "give it with --robot"),
    (["--robot", "rehearse", "--out", "x", "--envelope-plants", "no-such-plant"], "no-such-plant"),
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


@pytest.mark.parametrize("scenario, algorithm", [("flat-0.5", "pi2"), ("cobblestones-0.5", "pi2"),
                                                 ("cobblestones-0.5", "cma-es")])
def test_every_sample_lies_inside_the_exploration_envelope_and_keeps_the_gait_speed_consistent(scenario, algorithm,
                                                                                                tmp_path):
    """Catches the simulation's speed-consistency projection (the step length set from Ls f / D) moving a
    sample past the envelope: it knows only the variables' bounds (measured before the fix: step length up
    to 1.3 cm, 1.3 sigma, outside on cobblestones-0.5). 400 PI² samples with random costs, no robot. The
    speed constraint Ls f / (D v*) in [1, 1.2] must still hold wherever the envelope allows it."""
    from hyq_cosim.cosim.run import prepare
    from hyq_cosim.trials.online import OnlineLearner
    from controllers.rcf import Params
    s = prepare(scenario)
    learner = OnlineLearner(s, OnlineConfig(algorithm=algorithm), s.baseline.copy(), tmp_path)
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


def test_auto_learns_with_pi2_on_flat_ground_and_cma_es_on_stones_and_an_explicit_choice_wins(tmp_path):
    """What study efficiency measured best per ground (docs/learning.md § Sample efficiency); a given
    --algorithm or --elite-handling is taken as given."""
    from learning.cmaes import CMAES
    from learning.pi2 import PI2
    from hyq_cosim.cosim.run import prepare
    from hyq_cosim.trials.online import OnlineLearner, online_method
    flat, stones = prepare("flat-0.5"), prepare("cobblestones-0.5")
    assert online_method(OnlineConfig(), False) == ("pi2", "auto")
    assert online_method(OnlineConfig(), True) == ("cma-es", "auto")
    assert online_method(OnlineConfig(algorithm="pi2"), True) == ("pi2", "auto")
    assert online_method(OnlineConfig(elite_handling="none"), False) == ("pi2", "none")
    assert type(OnlineLearner(flat, OnlineConfig(), flat.baseline.copy(), tmp_path).opt) is PI2
    assert type(OnlineLearner(stones, OnlineConfig(), stones.baseline.copy(), tmp_path).opt) is CMAES
    fresh = OnlineLearner(stones, OnlineConfig(algorithm="pi2", elite_handling="none"), stones.baseline.copy(), tmp_path)
    assert fresh.opt.elite_handling == "none"
    with pytest.raises(ValueError, match="elite_handling = 'ageing'"):
        OnlineConfig(elite_handling="ageing")


def test_cma_es_on_the_robot_samples_inside_the_envelope_and_resumes_mid_generation(tmp_path):
    """--algorithm cma-es with --robot (study efficiency: it gains most per minute of robot time on
    cobblestones): every sample inside the envelope, and a learner restored from its state between two
    rollouts of a generation asks for exactly what the uninterrupted one asks for."""
    from hyq_cosim.cosim.run import prepare
    from hyq_cosim.trials.online import OnlineLearner
    s = prepare("cobblestones-0.5")
    config = OnlineConfig(algorithm="cma-es")
    a = OnlineLearner(s, config, s.baseline.copy(), tmp_path)
    rng = np.random.default_rng(5)
    costs = rng.uniform(5.0, 10.0, 29)            # three generations of 8 and five rollouts of the fourth
    for c in costs:
        x = a.next_params()
        assert np.all(x >= a.lower - 1e-12) and np.all(x <= a.upper + 1e-12)
        a.tell(c)
    assert a.opt.updates == 3 and len(a.batch_costs) == 5
    b = OnlineLearner(s, config, s.baseline.copy(), tmp_path)
    b.restore(json.loads(json.dumps(a.state())))
    for c in rng.uniform(5.0, 10.0, 12):
        assert np.array_equal(a.next_params(), b.next_params())
        a.tell(c), b.tell(c)
    assert np.array_equal(a.policy, b.policy)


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
    from hyq_cosim.trials.trial import foot_positions_base
    m = learning.model
    sig = RolloutSignals(t, v, qd, tau, q, np.stack([foot_positions_base(m, qi) for qi in q]), fdes.reshape(-1, 4, 3),
                         cop, com, m.joint_lower, m.joint_upper, m.joint_effort, m.total_mass, s.desired_speed)
    reference = rollout_cost(sig, CostWeights(discard_time=0.0))
    assert reference.r_s > 0 and reference.r_e > 0 and reference.r_ft > 0 and reference.r_tau > 0
    assert costs == pytest.approx([reference.total] * 2, rel=1e-9)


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
    switches, k, previous = 0, 0, None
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


def test_a_robot_time_budget_that_holds_no_rollout_is_refused_before_any_trot(tmp_path):
    """A budget below a trot's start-up and one rollout would start a trot only to stop it unscored.
    Catches the learning starting the robot for nothing (or, before the budget became a hard limit,
    running one rollout past it)."""
    with pytest.raises(ValueError, match=r"max_robot_time = 1 s holds no rollout: .* need \d+\.\d s; give a larger"):
        _learn(tmp_path / "run", 1.0)
    assert not list((tmp_path / "run").glob("trot-*")) and (tmp_path / "run" / "envelope.json").is_file()

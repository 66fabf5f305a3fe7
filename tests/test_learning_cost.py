"""Each cost term of the seed (eqs. 3-9) on synthetic signals with hand-computed values."""
import numpy as np
import pytest

from cost_helpers import signals
from learning.cost import CostWeights, EarlyAbort, rollout_cost, terminal_trunk_motion

W = CostWeights()


NO_DISCARD = CostWeights(discard_time=0.0)


def test_speed_term_with_dead_band():
    # 4 % error: inside the 5 % dead band
    assert rollout_cost(signals(v=0.48), NO_DISCARD).r_s == 0.0
    # 20 % error, 100 samples: 100 * 0.0375 * 0.2
    assert rollout_cost(signals(v=0.4), NO_DISCARD).r_s == pytest.approx(100 * 0.0375 * 0.2)


def test_energy_term_with_dead_band():
    n = 50
    om, tq = np.zeros((n, 12)), np.zeros((n, 12))
    om[:, 0], tq[:, 0] = 2.0, -10.0          # |w tau| = 20 W -> 20 / 0.5 = 40 J/m: below 70
    assert rollout_cost(signals(n, joint_velocities=om, joint_torques=tq), NO_DISCARD).r_e == 0.0
    om[:, 1], tq[:, 1] = 3.0, 10.0           # + 30 W -> 50 / 0.5 = 100 J/m
    assert rollout_cost(signals(n, joint_velocities=om, joint_torques=tq), NO_DISCARD).r_e == \
        pytest.approx(n * 1e-4 * 100.0)
    # the seed's literal per-mass form: 100 / 80 = 1.25 J/(kg m), below the band
    literal = CostWeights(discard_time=0.0, energy_per_mass=True)
    assert rollout_cost(signals(n, joint_velocities=om, joint_torques=tq), literal).r_e == 0.0


def test_energy_per_metre_travelled_does_not_reward_walking_slower():
    n = 50
    om, tq = np.zeros((n, 12)), np.zeros((n, 12))
    om[:, 0], tq[:, 0] = 4.0, 20.0           # 80 W
    per_desired = CostWeights(discard_time=0.0)
    per_travelled = CostWeights(discard_time=0.0, energy_per="travelled")
    at_speed = signals(n, v=0.5, joint_velocities=om, joint_torques=tq)
    slower = signals(n, v=0.4, joint_velocities=om, joint_torques=tq)
    # at the desired speed the two metres agree: 80 / 0.5 = 160 J/m
    assert rollout_cost(at_speed, per_travelled).r_e == pytest.approx(rollout_cost(at_speed, per_desired).r_e)
    assert rollout_cost(at_speed, per_travelled).r_e == pytest.approx(n * 1e-4 * 160.0)
    # 20 % slower with the same power: the seed's metre sees no change, the travelled one 80 / 0.4 = 200 J/m
    assert rollout_cost(slower, per_desired).r_e == pytest.approx(n * 1e-4 * 160.0)
    assert rollout_cost(slower, per_travelled).r_e == pytest.approx(n * 1e-4 * 200.0)
    # standing still is expensive, not infinite: the metre is at least 0.1 v*
    still = signals(n, v=0.0, joint_velocities=om, joint_torques=tq)
    assert rollout_cost(still, per_travelled).r_e == pytest.approx(n * 1e-4 * 80.0 / 0.05)
    with pytest.raises(ValueError, match="energy_per"):
        CostWeights(energy_per="actual")


def test_joint_limit_term():
    n = 10
    q = np.zeros((n, 12))
    q[:, 3] = 1.0 - np.radians(10)           # 10 deg from the upper limit: exp(-(14*0.1745)^2)
    c = rollout_cost(signals(n, joint_angles=q), NO_DISCARD).r_lim
    per_joint_far = np.exp(-(14 * 1.0) ** 2)
    expected = n * 0.25 * (np.exp(-(14 * np.radians(10)) ** 2) + 11 * per_joint_far)
    assert c == pytest.approx(expected)


def test_torque_term():
    n = 20
    tq = np.zeros((n, 12))
    tq[:, :2] = [75.0, -150.0]               # |tau|/tau_max = 0.5 and 1.0
    assert rollout_cost(signals(n, joint_torques=tq), NO_DISCARD).r_tau == pytest.approx(n * 0.0025 * 1.5)


def test_foot_tracking_term_with_dead_band():
    n = 10
    p, pd = np.zeros((n, 4, 3)), np.zeros((n, 4, 3))
    p[:, 0, 0] = 0.03                        # below 0.04 m: ignored
    p[:, 1, 2] = 0.10                        # counted: 0.1 m
    assert rollout_cost(signals(n, foot_positions=p, foot_positions_desired=pd), NO_DISCARD).r_ft == \
        pytest.approx(n * 0.25 * 0.10)


def test_trunk_motion_terminal_term():
    n = 200
    com = np.zeros((n, 3))
    cop = np.zeros((n, 3))
    cop[:, 0] = np.where(np.arange(n) % 2, 0.05, 0.01)    # distance alternates 1 cm / 5 cm: std 2 cm
    assert terminal_trunk_motion(cop, com) == pytest.approx(0.02 ** 2)
    cop[:, 0] = np.where(np.arange(n) % 2, 0.012, 0.004)  # std 4 mm: inside the 1 cm dead band
    assert terminal_trunk_motion(cop, com) == 0.0


def test_acceleration_phase_is_discarded_and_failure_penalised():
    n = 1000                                  # 4 s at 250 Hz
    v = np.where(np.arange(n) * 0.004 < 2.0, 0.0, 0.5)   # standing still during the first 2 s
    terms = rollout_cost(signals(n, forward_velocity=v))
    assert terms.r_s == 0.0 and terms.samples == 500
    failed = rollout_cost(signals(n, forward_velocity=v, failed=True))
    assert failed.phi_fail == W.fail_penalty and failed.total == pytest.approx(W.fail_penalty)


def test_early_abort_triggers_only_above_150_percent_after_five_cycles():
    ea = EarlyAbort(policy_cost=10.0, rollout_duration=7.0, gait_period=0.6)
    assert ea.check_time == pytest.approx(3.0)
    # at t = 3 s, 1 s of 5 scored seconds: running 3.2 -> estimate 16 > 15: abort
    assert ea.should_abort(3.2, 0.0, 3.0) == (True, pytest.approx(16.0))
    # 2.8 -> 14 < 15: keep going
    assert ea.should_abort(2.8, 0.0, 3.0)[0] is False
    # before five cycles never
    assert ea.should_abort(100.0, 0.0, 2.5)[0] is False


def test_early_abort_waits_for_scored_data_on_fast_gaits():
    ea = EarlyAbort(policy_cost=10.0, rollout_duration=7.0, gait_period=1 / 2.8)   # five cycles: 1.79 s
    assert ea.check_time == pytest.approx(2.0 + 1 / 2.8)


def test_the_joint_limit_term_takes_the_c_librarys_exp_so_a_cost_is_the_same_on_every_cpu():
    # numpy's exp is chosen per CPU: on AVX-512 machines its last bit differs from the C library's in about
    # 1 value in 20, and the committed flat-0.5-robust learning stopped reproducing on such a machine
    # (r_lim 0.37242054787383366 vs ...336). On a machine without AVX-512 both exps agree and this passes
    # either way; on one with it, it failed before the cost used math.exp.
    import math

    from learning.cost import running_cost_per_sample
    rng = np.random.default_rng(27)
    n = 2000
    q = rng.uniform(-1.0, 1.0, (n, 12))          # 0..2 rad from the nearer limit: exp(-(14 d)^2) over its range
    per = running_cost_per_sample(signals(n, joint_angles=q), NO_DISCARD)["r_lim"]
    d = np.minimum(1.0 - q, q + 1.0)
    exps = np.array([[math.exp(x) for x in row] for row in (-(14.0 * d) ** 2).tolist()])
    assert per.tobytes() == (0.25 * exps.sum(axis=1)).tobytes()

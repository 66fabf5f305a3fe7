"""PI² and PI²-CMA on analytic costs, and the seed's specifics (weights, elite reuse, admissible region)."""
import math
from fractions import Fraction

import numpy as np
import pytest

from learning.pi2 import PI2, pi2_weights, sample_in_box


def test_weights_sum_to_one_and_order_like_costs():
    costs = np.array([3.0, 1.0, 2.0, 10.0])
    w = pi2_weights(costs)
    assert w.sum() == pytest.approx(1.0)
    assert list(np.argsort(-w)) == list(np.argsort(costs))
    # h = 10: best vs worst weight ratio exp(10)
    assert w[1] / w[3] == pytest.approx(np.exp(10.0))
    assert np.allclose(pi2_weights(np.ones(5)), 0.2)


def test_non_finite_costs_are_rejected():
    with pytest.raises(ValueError, match="finite"):
        pi2_weights(np.array([1.0, np.nan]))


def test_first_update_samples_eight_then_two_and_reuses_best_six():
    opt = PI2(mean=np.zeros(3), sigma=1.0, lower=-5, upper=5, seed=0)
    batch = opt.ask()
    assert len(batch) == 8
    costs = [float(np.sum(x ** 2)) for x in batch]
    opt.tell(batch, costs)
    best6 = sorted(costs)[:6]
    assert [r.cost for r in opt.elites()] == best6
    batch2 = opt.ask()
    assert len(batch2) == 2
    costs2 = [float(np.sum(x ** 2)) for x in batch2]
    w = opt.tell(batch2, costs2)
    assert len(w) == 8                              # 6 reused + 2 new
    assert [r.cost for r in opt.elites()] == sorted(costs + costs2)[:6]


def test_samples_never_leave_the_admissible_region(rng):
    lower, upper = np.array([0.0, 0.1]), np.array([1.0, 0.9])
    mean = np.array([0.0, 0.9])                     # on the bounds: half the Gaussian is outside
    cov = np.diag([0.5, 0.5]) ** 2
    xs = np.array([sample_in_box(rng, mean, cov, lower, upper, tries=3) for _ in range(2000)])
    assert np.all(xs >= lower) and np.all(xs <= upper)
    # reflection, not clipping: no mass piles up exactly on a bound
    assert np.mean(xs[:, 0] == 0.0) < 0.01 and np.mean(xs[:, 1] == 0.9) < 0.01


def test_bad_setup_is_a_clear_error():
    with pytest.raises(ValueError, match="outside the admissible region"):
        PI2(mean=np.array([2.0]), sigma=0.1, lower=0, upper=1)
    with pytest.raises(ValueError, match="lower < upper"):
        PI2(mean=np.array([0.0]), sigma=0.1, lower=1, upper=0)


def run(opt, f, max_updates):
    opt.record_policy_cost(f(opt.mean))
    for _ in range(max_updates):
        batch = opt.ask()
        opt.tell(batch, [f(x) for x in batch])
        opt.record_policy_cost(f(opt.mean))
        if opt.converged:
            break
    return opt


def test_pi2_converges_on_a_shifted_quadratic():
    target = np.array([0.3, -0.2, 0.5, 0.1])
    f = lambda x: float(np.sum((x - target) ** 2))
    opt = run(PI2(mean=np.zeros(4), sigma=0.1, lower=-1, upper=1, seed=3, tol=1e-3), f, 300)
    # budget: 8 + 2 per update
    assert np.linalg.norm(opt.mean - target) < 0.05, opt.mean
    assert opt.policy_costs[-1] < 0.01 * opt.policy_costs[0]


def test_pi2_cma_follows_a_rosenbrock_valley():
    f = lambda x: float((1 - x[0]) ** 2 + 10 * (x[1] - x[0] ** 2) ** 2)
    opt = run(PI2(mean=np.array([-0.5, 0.5]), sigma=0.2, lower=-2, upper=2, seed=5, adapt_covariance=True,
                  tol=1e-4, window=5), f, 400)
    # budget: 400 updates = 808 rollouts; the valley's minimum is (1, 1)
    assert np.linalg.norm(opt.mean - 1.0) < 0.02, opt.mean
    assert f(opt.mean) < 1e-3


def test_state_dict_resumes_exactly():
    f = lambda x: float(np.sum((x - 0.4) ** 2))
    a = PI2(mean=np.zeros(2), sigma=0.2, lower=-1, upper=1, seed=9)
    for _ in range(3):
        b = a.ask(); a.tell(b, [f(x) for x in b])
    saved = a.state_dict()
    ref = a.ask()
    c = PI2.from_state(saved)
    assert np.array_equal(np.array(c.ask()), np.array(ref))


def reference_pi2_means(f, mean, sigma, lower, upper, seed, updates):
    """The seed's PI² written out independently of learning.pi2 (8 first, then 2 new + best 6 ever)."""
    rng = np.random.default_rng(seed)
    L = np.linalg.cholesky(np.diag(np.broadcast_to(sigma, mean.shape) ** 2))
    pool, means = [], []
    for u in range(updates):
        xs = []
        for _ in range(8 if u == 0 else 2):
            while True:                                  # rejection into the box (the mean stays well inside)
                x = mean + L @ rng.standard_normal(mean.size)
                if np.all(x >= lower) and np.all(x <= upper):
                    break
            xs.append(x)
        new = [(x, f(x)) for x in xs]
        used = (pool if u else []) + new
        costs = np.array([c for _, c in used])
        # every sum correctly rounded (exact rational arithmetic, then one rounding): the arithmetic PI2
        # promises on every machine, whatever the BLAS's summation order
        e = [math.exp(v) for v in -10 * (costs - costs.min()) / (costs.max() - costs.min())]
        w = np.array(e) / float(sum(Fraction(v) for v in e))
        theta = np.array([x for x, _ in used])
        mean = np.array([float(sum(Fraction(p) for p in w * theta[:, j])) for j in range(mean.size)])
        pool = sorted(pool + new, key=lambda r: r[1])[:6]
        means.append(mean)
    return means


def test_best_ever_is_the_seeds_pi2_bit_for_bit():
    """Flat scenarios must not change: the default elite handling is the seed's, to the last bit."""
    target = np.linspace(-0.3, 0.4, 5)
    f = lambda x: float(np.sum((x - target) ** 2))
    expected = reference_pi2_means(f, np.zeros(5), 0.1, -1.0, 1.0, seed=4, updates=40)
    opt = PI2(mean=np.zeros(5), sigma=0.1, lower=-1, upper=1, seed=4)
    for want in expected:
        batch = opt.ask()
        opt.tell(batch, [f(x) for x in batch])
        assert np.array_equal(opt.mean, want)


def test_reevaluation_on_a_deterministic_cost_follows_best_ever_exactly():
    """Re-scoring elites whose cost cannot change changes nothing but the number of rollouts."""
    f = lambda x: float(np.sum((x - 0.25) ** 2 * np.arange(1, 5)))
    a = PI2(mean=np.zeros(4), sigma=0.1, lower=-1, upper=1, seed=2)
    b = PI2(mean=np.zeros(4), sigma=0.1, lower=-1, upper=1, seed=2, elite_handling="reevaluate")
    spent = 0
    for _ in range(30):
        ba, bb = a.ask(), b.ask()
        assert np.array_equal(np.array(ba), np.array(bb.new))
        assert len(bb.reevaluate) == (6 if bb.update else 0)
        a.tell(ba, [f(x) for x in ba])
        b.tell(bb, [f(x) for x in bb])
        spent += len(bb)
        assert np.array_equal(a.mean, b.mean)
    assert spent == 8 + 29 * 8


def test_batch_protocol():
    f = lambda x: float(np.sum(x ** 2))
    opt = PI2(mean=np.zeros(3), sigma=0.1, lower=-1, upper=1, seed=0, elite_handling="reevaluate",
              reevaluations=2)
    b0 = opt.ask()
    assert opt.ask() is b0                                   # same batch until told
    assert b0.kinds == ("new",) * 8 and b0.update == 0
    with pytest.raises(ValueError, match="one cost per vector"):
        opt.tell(b0, [1.0])
    with pytest.raises(ValueError, match="not the batch"):
        opt.tell([x + 1 for x in b0], [f(x) for x in b0])
    opt.tell(list(b0), [f(x) for x in b0])                   # a plain list of the same vectors is fine
    with pytest.raises(RuntimeError, match="ask"):
        opt.tell(b0, [f(x) for x in b0])
    b1 = opt.ask()
    assert b1.kinds == ("new", "new", "reevaluate", "reevaluate") and b1.update == 1
    best2 = [r.params for r in opt.elites()[:2]]
    assert all(np.array_equal(x, y) for x, y in zip(b1.reevaluate, best2))
    with pytest.raises(ValueError):                          # read-only: the caller cannot alter a pending batch
        b1[0][0] = 5.0
    with pytest.raises(ValueError, match="elite_handling"):
        PI2(mean=np.zeros(1), sigma=0.1, lower=-1, upper=1, elite_handling="lucky")
    with pytest.raises(ValueError, match="reevaluations"):
        PI2(mean=np.zeros(1), sigma=0.1, lower=-1, upper=1, elite_handling="reevaluate", reevaluations=7)


def test_ageing_drops_elites_after_max_age_updates():
    opt = PI2(mean=np.zeros(2), sigma=0.1, lower=-1, upper=1, seed=1, elite_handling="ageing", max_age=4)
    b = opt.ask()
    opt.tell(b, [-100.0] + [1.0] * 7)                        # one absurdly lucky draw in update 0
    lucky = b[0]
    for u in range(1, 8):
        in_use = any(np.array_equal(r.params, lucky) for r in opt.elites())
        assert in_use == (u <= 4), u                        # reused in updates 1..4, gone from update 5
        b = opt.ask()
        opt.tell(b, [1.0 + 0.01 * k for k in range(len(b))])


def test_no_elite_reuse_samples_eight_new_every_update_and_weighs_only_them():
    """elite_handling="none": every update is a fresh batch of 8 (nothing reused or re-scored), its new
    mean the PI² average of exactly those 8, and the state resumes to the same next batch."""
    from learning.pi2 import weighted_mean
    opt = PI2(mean=np.zeros(3), sigma=1.0, lower=-5, upper=5, seed=2, elite_handling="none")
    for u in range(4):
        batch = opt.ask()
        assert len(batch) == 8 and not batch.reevaluate and opt.elites() == []
        costs = [float(np.sum(x ** 2)) for x in batch]
        w = opt.tell(batch, costs)
        assert len(w) == 8
        assert np.array_equal(opt.mean, weighted_mean(pi2_weights(np.array(costs)), np.array(list(batch))))
    again = PI2.from_state(opt.state_dict())
    assert all(np.array_equal(a, b) for a, b in zip(again.ask(), opt.ask()))


def test_pi2_cma_floor_is_a_clamp_not_an_increment():
    """Issue 10: the floor was added every update, so the exploration settled at ~3.3x the documented
    variance (1/cov_rate). dmp_bbo bounds the covariance from below; one update whose blended covariance
    is above the floor everywhere must leave it exactly as blended."""
    sigma0 = np.array([0.1, 0.2, 0.05])
    opt = PI2(mean=np.zeros(3), sigma=sigma0, lower=-1, upper=1, seed=7, adapt_covariance=True)
    cov0, mean0 = opt.cov.copy(), opt.mean.copy()
    batch = opt.ask()
    w = opt.tell(batch, [float(np.sum((x - 0.1) ** 2)) for x in batch])
    d = np.array(batch) - mean0
    blended = 0.7 * cov0 + 0.3 * (w[:, None] * d).T @ d
    assert np.allclose(opt.cov, blended, rtol=1e-12, atol=0)


def test_pi2_cma_exploration_settles_on_the_documented_floor():
    """Issue 10: each variable's exploration floor is 5 % of its initial sigma, not ~9 % (0.05/sqrt(0.3))."""
    sigma0 = np.array([0.1, 0.2, 0.05, 0.1])
    opt = PI2(mean=np.full(4, 0.3), sigma=sigma0, lower=-1, upper=1, seed=3, adapt_covariance=True)
    f = lambda x: float(np.sum(((x - 0.3) / sigma0) ** 2))   # started on the optimum: exploration shrinks
    for _ in range(150):
        batch = opt.ask()
        opt.tell(batch, [f(x) for x in batch])
        ratio = np.sqrt(np.diag(opt.cov)) / sigma0
        assert np.all(ratio >= 0.05 * (1 - 1e-12))
        np.linalg.cholesky(opt.cov)                          # stays positive definite
    assert np.allclose(ratio, 0.05, rtol=1e-9)              # every variable sits on the floor, exactly


def test_pi2_cma_covariance_stays_positive_definite_in_18_dimensions():
    """The diagonal clamp alone let a rank-deficient matrix through (Cholesky failed) on this benchmark."""
    from learning.benchmark import NoisyQuadratic, make, run as run_benchmark
    for s in (4, 5):
        p = NoisyQuadratic(noise=0.5, seed=s)
        opt = make("pi2-cma", p, seed=s)
        run_benchmark(opt, p, 600, "fresh", terrain_seed=s)
        assert np.all(np.linalg.eigvalsh(opt.cov / np.outer(opt.sigma, opt.sigma)) > 0)


def test_cma_es_baseline_converges_and_stays_in_bounds():
    from learning.cmaes import CMAES

    target = np.array([0.3, -0.2, 0.5, 0.1])
    f = lambda x: float(np.sum((x - target) ** 2))
    opt = CMAES(mean=np.zeros(4), sigma=0.1, lower=-1, upper=1, seed=3, tol=1e-4)
    seen = []
    opt.record_policy_cost(f(opt.mean))
    for _ in range(100):
        batch = opt.ask()
        seen += batch
        opt.tell(batch, [f(x) for x in batch])
        opt.record_policy_cost(f(opt.mean))
    assert np.all(np.array(seen) >= -1) and np.all(np.array(seen) <= 1)
    assert np.linalg.norm(opt.mean - target) < 0.01


def test_convergence_compares_window_means():
    from learning.pi2 import policy_cost_converged
    wandering = [10.0, 9.0, 8.0, 7.0, 6.0] + [5.0, 5.1, 4.9, 5.05, 4.95] + [5.0, 4.9, 5.1, 5.0, 5.0]
    assert not policy_cost_converged(wandering[:10], 1e-2, 5)       # still falling: 8.0 -> 5.0
    assert policy_cost_converged(wandering, 1e-2, 5)                # 5.0 -> 5.0 within 1 %
    assert not policy_cost_converged(wandering[:9], 1e-2, 5)        # too few updates


def test_cma_es_leaves_the_global_random_states_alone():
    """The wrapper owns its generator (a random.Random for purecma): drawing and updating leave numpy's and
    Python's global generators as they were. Catches a library seeding or consuming its caller's state."""
    import random

    from learning.cmaes import CMAES

    f = lambda x: float(np.sum((np.asarray(x) - 0.2) ** 2))
    before_np, before_py = np.random.get_state(), random.getstate()
    opt = CMAES(mean=np.zeros(4), sigma=[0.1, 0.2, 0.1, 0.05], lower=-1, upper=1, seed=3)
    for _ in range(10):
        batch = opt.ask()
        opt.tell(batch, [f(x) for x in batch])
    after = np.random.get_state()
    assert before_np[0] == after[0] and np.array_equal(before_np[1], after[1]) and before_np[2:] == after[2:]
    assert random.getstate() == before_py


def test_the_pycma_cma_es_samples_as_pycma_seeded_as_before():
    """The version-1 implementation (runs begun before purecma resume with it) draws what the earlier
    wrapper's construction drew, which seeded numpy's global generator with seed + 1."""
    import cma

    from learning.cmaes_pycma import PycmaCMAES

    f = lambda x: float(np.sum((np.asarray(x) - 0.2) ** 2))
    before = np.random.get_state()
    opt = PycmaCMAES(mean=np.zeros(4), sigma=[0.1, 0.2, 0.1, 0.05], lower=-1, upper=1, seed=3)
    ours = []
    for _ in range(10):
        batch = opt.ask()
        ours.append(np.array(batch))
        opt.tell(batch, [f(x) for x in batch])
    try:                                  # the previous wrapper's construction, seeding the global generator
        sigma = np.array([0.1, 0.2, 0.1, 0.05])
        es = cma.CMAEvolutionStrategy([0.0] * 4, 0.2, {"bounds": [[-1] * 4, [1] * 4], "seed": 4, "popsize": 8,
                                                       "CMA_stds": (sigma / 0.2).tolist(), "verbose": -9})
        for want in ours:
            xs = es.ask()
            assert np.array_equal(np.array(xs), want)
            es.tell(xs, [f(x) for x in xs])
    finally:
        np.random.set_state(before)


def test_cma_es_starts_at_the_start_policy_and_explores_each_variable_at_its_own_scale():
    """The first generation is centred on the start, also near a bound, where the bound transformation
    is not the identity (a start raised to the step-height floor, on the robot), and spreads each variable
    by its own sigma (pycma's CMA_stds). Catches a search started at the untransformed point (step height
    0.1003 for a start of 0.1 with the cobblestones bounds; a floor start moved by +0.4 sigma) and a
    per-variable scale dropped."""
    from learning.cmaes import CMAES
    lower, upper = np.array([0.065, 0.8, 0.0, -1.0]), np.array([0.15, 3.0, 1.0, 1.0])
    sigma = np.array([0.01, 0.05, 0.2, 0.1])
    for start in ([0.1, 1.7, 0.5, 0.0], [0.065, 0.8, 1.0, 0.3], [0.07, 2.9, 0.02, -0.95]):
        opt = CMAES(np.array(start), sigma, lower, upper, seed=5, popsize=400)
        assert np.all(np.abs(opt.mean - start) <= 64 * np.spacing(np.abs(start) + 1e-300)), (opt.mean, start)
    opt = CMAES(np.array([0.1, 1.9, 0.5, 0.0]), sigma, lower, upper, seed=5, popsize=4000)
    spread = np.array(opt.ask()).std(axis=0)
    # the middle variables sit far from their bounds (the transformation is the identity there)
    assert spread[1:] == pytest.approx(sigma[1:], rel=0.05), spread

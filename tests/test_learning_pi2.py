"""PI² and PI²-CMA on analytic costs, and the seed's specifics (weights, elite reuse, admissible region)."""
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


def test_state_dict_resumes_exactly():
    f = lambda x: float(np.sum((x - 0.4) ** 2))
    a = PI2(mean=np.zeros(2), sigma=0.2, lower=-1, upper=1, seed=9)
    for _ in range(3):
        b = a.ask(); a.tell(b, [f(x) for x in b])
    saved = a.state_dict()
    ref = [a.ask() for _ in range(1)][0]
    c = PI2(mean=np.zeros(2), sigma=0.2, lower=-1, upper=1, seed=0)
    c.load_state_dict(saved)
    assert np.array_equal(np.array(c.ask()), np.array(ref))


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

"""Learning under terrain noise (issue 16): on a cheap noisy analytic cost, re-evaluating the reused elites
learns where the seed's best-ever reuse stalls; with common random numbers it is blind to terrain luck.

NoisyQuadratic: 18 variables, noise-free cost 1 at the start and 0 at the optimum, plus a terrain offset
of standard deviation 0.5 with a heavy lower tail (a few terrains are much cheaper than the rest).
"""
import numpy as np
import pytest

from learning.benchmark import NoisyQuadratic, make, run

SEEDS = range(10)
BUDGET = 400        # rollouts, re-evaluations included: the variants are compared at equal cost


def final_costs(algorithm, terrains, noise=0.5, **kw):
    out = []
    for s in SEEDS:
        problem = NoisyQuadratic(noise=noise, seed=s)
        out.append(run(make(algorithm, problem, seed=s, **kw), problem, BUDGET, terrains, terrain_seed=s))
    return np.array([r["noise_free"] for r in out]), np.array([r["distance"] for r in out])


def test_reevaluation_learns_where_best_ever_stalls_with_a_new_terrain_every_rollout():
    """Today's run loop: every rollout on its own terrain, so each cost carries its own luck."""
    stalled, stalled_dist = final_costs("pi2", "fresh")
    # best-ever: the pool fills with lucky draws and the mean is pulled towards them, not the optimum.
    # Reference (the problem's definition): noise-free cost 1 at the start, 0 at the optimum; a learner
    # that stalls closes less than a fifth of that gap.
    assert stalled.mean() > 0.8
    # regression guard, not a reference: this code's measured 1.17 +- 0.34 (it ends above the start)
    assert stalled.mean() > 1.0
    for kw in ({}, {"reevaluations": 2}):
        learned, dist = final_costs("pi2", "fresh", elite_handling="reevaluate", **kw)
        # reference: at least 40 % of the start's gap of 1 closed, and less than half the stalled cost
        assert learned.mean() < 0.6, kw
        assert learned.mean() < 0.5 * stalled.mean(), kw
        # regression guard, not a reference: measured 0.41 (one evaluation), 0.39 (two)
        assert learned.mean() < 0.5, kw
        assert dist.mean() < stalled_dist.mean(), kw


@pytest.mark.parametrize("algorithm", ["pi2", "pi2-cma", "cma-es"])
def test_with_common_terrain_per_batch_the_update_is_blind_to_terrain_luck(algorithm):
    """All rollouts of a batch on the same terrain: PI²'s weights depend on cost differences only and
    CMA-ES on ranks only, so a terrain offset common to the batch cannot change the update. With
    re-evaluated elites (and CMA-ES, which reuses none) every cost of an update is from that update's
    terrain: the run equals the noise-free one, up to rounding for PI². Best-ever compares elites scored
    on older terrains with new samples and drifts away from it."""
    kw = {} if algorithm == "cma-es" else {"elite_handling": "reevaluate"}
    for s in SEEDS[:4]:
        quiet, noisy = NoisyQuadratic(noise=0.0, seed=s), NoisyQuadratic(noise=0.5, seed=s)
        a, b = make(algorithm, quiet, seed=s, **kw), make(algorithm, noisy, seed=s, **kw)
        run(a, quiet, BUDGET, "common", terrain_seed=s)
        run(b, noisy, BUDGET, "common", terrain_seed=s)
        if algorithm == "cma-es":
            assert np.array_equal(a.mean, b.mean)
        else:
            assert np.max(np.abs(a.mean - b.mean)) < 1e-9
            c, d = make(algorithm, quiet, seed=s), make(algorithm, noisy, seed=s)       # best-ever
            run(c, quiet, BUDGET, "common", terrain_seed=s)
            run(d, noisy, BUDGET, "common", terrain_seed=s)
            assert np.max(np.abs(c.mean - d.mean)) > 0.1


def _stopping_gaps(window, sigma, runs=300, c0=114.0, c_inf=84.0, tau=10.0, max_updates=45, seed=0):
    """Where the seed's 1e-2 window test stops a learning curve that still falls: c(u) = c_inf +
    (c0 - c_inf) exp(-u / tau) plus, per update, independent noise of std ``sigma`` (the policy evaluated
    on fixed terrains still scatters: its gait changes, and cobblestone runs are chaotic). Returns the
    cost still to gain at the stop, relative to c_inf, per run."""
    from learning.convergence import WindowConvergence
    rng = np.random.default_rng(seed)
    gaps = []
    for _ in range(runs):
        conv = WindowConvergence(1e-2, window)
        for u in range(max_updates):
            true = c_inf + (c0 - c_inf) * np.exp(-u / tau)
            if conv.add(true + sigma * rng.standard_normal()):
                break
        gaps.append((true - c_inf) / c_inf)
    return np.array(gaps)


def test_a_window_of_10_updates_does_not_stop_a_noisy_curve_that_still_falls():
    """Why stochastic scenarios test convergence on windows of 10 updates, not 5: the learning curve on
    cobblestones-0.3 (mean of 3 fixed validation terrains, ~90 ± 4.3 per update, measured on the
    default run's curve, docs/learning.md) falls from 114 to about 84 over ~10 updates. With windows of 5
    the two means differ by less than 1 % by chance while several per cent are still to gain; with 10 the
    window means' noise is √2 smaller and the test waits for the plateau. Without noise both wait."""
    for window in (5, 10):
        assert (_stopping_gaps(window, sigma=0.0) > 0.05).mean() == 0.0
    early5 = (_stopping_gaps(5, sigma=4.3) > 0.05).mean()
    early10 = (_stopping_gaps(10, sigma=4.3) > 0.05).mean()
    # reference: the difference of two window means scatters by sigma * sqrt(2 / w), 2.7 for w = 5 and 1.9
    # for w = 10, against a 1 % threshold of about 0.9: the shorter window stops by chance more often
    assert early5 > early10
    # regression guards, not references: measured 0.34 (a third stop with > 5 % to gain) and 0.00
    assert early5 > 0.25
    assert early10 < 0.02


def test_the_learning_run_takes_the_noise_handling_on_stochastic_ground_and_the_seeds_pi2_on_flat():
    from hyq_cosim.tuning.run import LearnConfig
    rough, flat = LearnConfig().resolved(stochastic=True), LearnConfig().resolved(stochastic=False)
    assert (rough.terrain_noise, rough.elite_handling, rough.validation_terrains, rough.convergence_window,
            rough.max_rollouts) == ("common", "reevaluate", 3, 10, 500)
    assert (flat.terrain_noise, flat.elite_handling, flat.validation_terrains, flat.convergence_window,
            flat.max_rollouts) == ("per-rollout", "best-ever", 1, 5, 120)
    assert LearnConfig(convergence_window=7).resolved(stochastic=True).convergence_window == 7
    with pytest.raises(ValueError, match="convergence_window"):
        LearnConfig(convergence_window=0)

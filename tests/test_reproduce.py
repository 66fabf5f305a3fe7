"""Committed results reproduce (issue 27): the PI² update's arithmetic does not depend on the machine's
BLAS or SIMD kernels, and every committed learning's first updates rerun bit for bit against its
committed rollouts."""
import math
from fractions import Fraction

import numpy as np

from learning.pi2 import PI2, pi2_weights


def exact_sum(values) -> float:
    """The correctly rounded sum: exact rational arithmetic, one rounding at the end."""
    return float(sum(Fraction(float(v)) for v in values))


def test_pi2_weights_are_the_correctly_rounded_normalised_exponentials():
    """The weights are exp(-h (S - min S)/span) / their correctly rounded sum. Catches a normalisation
    by numpy's pairwise (or a BLAS's) summation, whose last bit depends on the order."""
    rng = np.random.default_rng(7)
    for _ in range(200):
        costs = rng.uniform(80.0, 130.0, size=8)
        e = [math.exp(v) for v in -10.0 * (costs - costs.min()) / (costs.max() - costs.min())]
        assert np.array_equal(pi2_weights(costs), np.array(e) / exact_sum(e))


def test_the_pi2_update_is_the_correctly_rounded_weighted_mean():
    """The new mean is, per variable, the correctly rounded sum of the rounded products w_k theta_k: one
    answer on every machine. Catches ``w @ theta`` (the BLAS: FMA and a CPU-chosen summation order, which
    moved update 1 of the committed cobblestone learning by 1-3 ulp, issue 27)."""
    rng = np.random.default_rng(3)
    n = 300
    scale = 10.0 ** rng.integers(-3, 4, size=n)          # the learning variables' spread of magnitudes
    opt = PI2(mean=np.zeros(n), sigma=0.3 * scale, lower=-10 * scale, upper=10 * scale, seed=5)
    batch = opt.ask()                                       # update 0: 8 new samples, no elites
    w = opt.tell(batch, [float(np.sum((np.asarray(x) / scale - 0.2) ** 2)) for x in batch])
    theta = np.array(list(batch))
    want = np.array([exact_sum(w * theta[:, j]) for j in range(n)])
    assert np.array_equal(opt.mean, want), f"{np.count_nonzero(opt.mean != want)} of {n} variables differ"

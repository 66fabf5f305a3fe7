"""A cheap noisy analytic cost that behaves like learning on stochastic terrain, and a runner for it.

``NoisyQuadratic``: an 18-variable quadratic (the number of variables the seed learns), scaled so that the
initial policy costs 1 and the optimum 0, plus terrain luck: every terrain seed adds an offset with zero
mean, standard deviation ``noise`` and a heavy lower tail (a negated log-normal: most terrains cost a
little more than average, a few are much cheaper), like a cobblestone field that happens to be flat.
``interaction`` adds a terrain-dependent linear term (each terrain moves the optimum a little), the part
of terrain noise that common random numbers cannot cancel.

``run(opt, problem, rollouts, terrains=...)`` drives any ``learning`` optimiser through its ask/tell
protocol with a rollout budget, ``terrains="fresh"`` (a new terrain for every rollout, as the run loop
does today) or ``"common"`` (all rollouts of one batch share a terrain: common random numbers).

``python -m learning.benchmark`` prints the comparison of learning/NOISE.md.
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np

# a negated log-normal exp(Z), Z ~ N(0, 1), shifted to zero mean and scaled to unit variance
_LN_MEAN = math.exp(0.5)
_LN_STD = math.sqrt((math.e - 1.0) * math.e)


class NoisyQuadratic:
    """cost(x, terrain) = f(x) + noise·luck(terrain) + interaction·b(terrain)·(x − x*) / √dim.

    f(x) = Σ a_i (x_i − x*_i)² / Σ a_i (x0_i − x*_i)²: 1 at the initial policy x0 = 0, 0 at x*; curvatures
    a_i log-spaced over a decade. Variables live in [-1, 1]; x* is drawn in [-0.4, 0.4] (about 10 initial
    standard deviations of 0.1 from x0).
    """

    lower, upper, sigma0 = -1.0, 1.0, 0.1

    def __init__(self, dim: int = 18, noise: float = 0.5, interaction: float = 0.0, seed: int = 0):
        rng = np.random.default_rng([seed, 7])
        self.dim, self.noise, self.interaction, self.seed = dim, float(noise), float(interaction), seed
        self.x0 = np.zeros(dim)
        self.optimum = rng.uniform(-0.4, 0.4, dim)
        a = np.logspace(-1.0, 0.0, dim)
        self.curvature = a / float(np.sum(a * (self.x0 - self.optimum) ** 2))

    def noise_free(self, x) -> float:
        d = np.asarray(x, dtype=float) - self.optimum
        return float(np.sum(self.curvature * d * d))

    def luck(self, terrain: int) -> float:
        """The terrain's offset in units of ``noise``: mean 0, std 1, heavy lower tail."""
        z = np.random.default_rng([self.seed, 11, terrain]).standard_normal()
        return -(math.exp(z) - _LN_MEAN) / _LN_STD

    def __call__(self, x, terrain: int) -> float:
        c = self.noise_free(x) + self.noise * self.luck(terrain)
        if self.interaction:
            b = np.random.default_rng([self.seed, 13, terrain]).standard_normal(self.dim)
            c += self.interaction * float(b @ (np.asarray(x, dtype=float) - self.optimum)) / math.sqrt(self.dim)
        return c


def run(opt, problem: NoisyQuadratic, rollouts: int, terrains: str = "fresh", terrain_seed: int = 0) -> dict:
    """Learn until ``rollouts`` rollouts are spent (re-evaluations count); the noise-free cost and the
    distance to the optimum of the final policy."""
    if terrains not in ("fresh", "common"):
        raise ValueError(f"terrains must be 'fresh' or 'common', got {terrains!r}")
    spent = 0
    base = 1_000_003 * (terrain_seed + 1)
    while spent < rollouts:
        batch = opt.ask()
        if terrains == "fresh":
            costs = [problem(x, base + spent + k) for k, x in enumerate(batch)]
        else:
            costs = [problem(x, base + batch.update) for x in batch]
        spent += len(batch)
        opt.tell(batch, costs)
    return {"noise_free": problem.noise_free(opt.mean), "distance": float(np.linalg.norm(opt.mean - problem.optimum)),
            "rollouts": spent, "updates": opt.updates}


def make(algorithm: str, problem: NoisyQuadratic, seed: int, **kw):
    """A PI², PI²-CMA or CMA-ES optimiser for ``problem`` (``kw``: e.g. ``elite_handling=``)."""
    from .cmaes import CMAES
    from .pi2 import PI2

    if algorithm == "cma-es":
        return CMAES(problem.x0, problem.sigma0, problem.lower, problem.upper, seed=seed, **kw)
    return PI2(mean=problem.x0, sigma=problem.sigma0, lower=problem.lower, upper=problem.upper, seed=seed,
               adapt_covariance=algorithm == "pi2-cma", **kw)


# (algorithm, label, keywords)
VARIANTS = tuple((alg, label, kw) for alg in ("pi2", "pi2-cma") for label, kw in (
    ("best-ever", {}), ("ageing, max_age 10", {"elite_handling": "ageing"}),
    ("reevaluate all 6", {"elite_handling": "reevaluate"}),
    ("reevaluate best 2", {"elite_handling": "reevaluate", "reevaluations": 2}))) + (("cma-es", "-", {}),)


def compare(noise: float, interaction: float, terrains: str, rollouts: int, seeds: int) -> list[dict]:
    rows = []
    for algorithm, label, kw in VARIANTS:
        res = []
        for s in range(seeds):
            problem = NoisyQuadratic(noise=noise, interaction=interaction, seed=s)
            res.append(run(make(algorithm, problem, seed=s, **kw), problem, rollouts, terrains, terrain_seed=s))
        f = np.array([r["noise_free"] for r in res])
        d = np.array([r["distance"] for r in res])
        rows.append({"algorithm": algorithm, "elites": label, "noise_free_mean": float(f.mean()),
                     "noise_free_std": float(f.std(ddof=1)), "distance_mean": float(d.mean()),
                     "distance_std": float(d.std(ddof=1)), "updates": res[0]["updates"]})
    return rows


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m learning.benchmark", description=__doc__.split("\n\n")[0])
    ap.add_argument("--noise", type=float, nargs="+", default=[0.0, 0.5])
    ap.add_argument("--interaction", type=float, default=0.0)
    ap.add_argument("--terrains", nargs="+", default=["fresh", "common"], choices=["fresh", "common"])
    ap.add_argument("--rollouts", type=int, nargs="+", default=[200, 600])
    ap.add_argument("--seeds", type=int, default=10)
    args = ap.parse_args(argv)
    t0 = time.time()
    print(f"NoisyQuadratic, 18 variables, f(x0) = 1, {args.seeds} seeds, interaction {args.interaction}: "
          f"noise-free cost of the final policy, mean ± std over seeds")
    print("| noise | terrains | rollouts | algorithm | elites | updates | noise-free cost | distance to optimum |")
    print("|---|---|---|---|---|---|---|---|")
    for noise in args.noise:
        for terrains in args.terrains:
            if noise == 0 and terrains == "common":
                continue
            for budget in args.rollouts:
                for r in compare(noise, args.interaction, terrains, budget, args.seeds):
                    print(f"| {noise} | {terrains} | {budget} | {r['algorithm']} | {r['elites']} | {r['updates']} | "
                          f"{r['noise_free_mean']:.3f} ± {r['noise_free_std']:.3f} | "
                          f"{r['distance_mean']:.3f} ± {r['distance_std']:.3f} |")
    print(f"({time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()

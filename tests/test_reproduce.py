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



# the switches that make numpy and OpenBLAS take other kernels on this CPU: numpy without its AVX-512 code,
# OpenBLAS with its AVX2 (Haswell) or AVX (Sandybridge) kernels instead of the one it picks
OTHER_KERNELS = ({}, {"NPY_DISABLE_CPU_FEATURES": "AVX512F AVX512CD AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL "
                                                  "AVX512_SPR X86_V4"},
                 {"OPENBLAS_CORETYPE": "Haswell"}, {"OPENBLAS_CORETYPE": "Sandybridge"})

_PI2_CMA_RUN = """
import hashlib, math, numpy as np
from learning.pi2 import PI2
n = 18
opt = PI2(mean=np.full(n, 0.5), sigma=np.full(n, 0.1), lower=np.zeros(n), upper=np.ones(n),
          adapt_covariance=True, seed=1)
noise = np.random.default_rng(0)
h = hashlib.sha256()
for _ in range(12):
    batch = opt.ask()
    opt.tell(batch, [float(np.sum((x - 0.3) ** 2) * 1e3 + noise.random()) for x in batch])
    h.update(np.array(list(batch)).tobytes() + opt.cov.tobytes())
d = noise.standard_normal((8, n))                        # a blend of rank 16 < 18: the eigenvalue guard acts
opt.cov = np.array([[math.fsum(d[:, i] * d[:, j] / 8) for j in range(n)] for i in range(n)])   # no BLAS
opt._adapt_covariance(noise.standard_normal((8, n)), np.full(8, 1 / 8))
h.update(opt.cov.tobytes())
print(h.hexdigest())
"""


def test_pi2_cma_samples_and_covariance_are_the_same_with_every_numpy_and_blas_kernel():
    """PI²-CMA's samples (Cholesky factor) and covariance (the weighted outer products, the eigenvalue
    guard) in fixed-order arithmetic: the same bits whichever kernels numpy and OpenBLAS take. Catches
    LAPACK's cholesky/eigh and the BLAS's matmul, which moved every sample and covariance with
    OPENBLAS_CORETYPE=Haswell on an AVX-512 machine. (Where the switches select what the CPU takes anyway,
    e.g. off x86, the runs agree trivially.)"""
    runs = _hashes_under_other_kernels(_PI2_CMA_RUN)
    assert len(set(runs.values())) == 1, runs


_CMA_ES_RUN = """
import hashlib, numpy as np
from learning.cmaes import CMAES
n = 18
opt = CMAES(mean=np.full(n, 0.5), sigma=np.linspace(0.05, 0.15, n), lower=np.zeros(n), upper=np.ones(n), seed=1)
noise = np.random.default_rng(0)
h = hashlib.sha256()
for _ in range(30):
    batch = opt.ask()
    opt.tell(batch, [float(np.sum((x - 0.3) ** 2) * 1e3 + noise.random()) for x in batch])
    h.update(np.array(list(batch)).tobytes() + opt.mean.tobytes())
print(h.hexdigest())
"""


def test_cma_es_samples_and_updates_are_the_same_with_every_numpy_and_blas_kernel():
    """CMA-ES (purecma: Python floats, its own eigendecomposition) over 30 generations, with bounds and
    per-variable scales: the same bits whichever kernels numpy and OpenBLAS take. Catches
    cma.CMAEvolutionStrategy, whose samples moved with each of the four choices on an AVX-512 machine
    (four hashes), so a committed CMA-ES learning did not rerun and a checkpoint did not resume elsewhere."""
    runs = _hashes_under_other_kernels(_CMA_ES_RUN)
    assert len(set(runs.values())) == 1, runs


def _hashes_under_other_kernels(script: str) -> dict:
    """The hash ``script`` prints, run once under each of OTHER_KERNELS."""
    import os
    import subprocess
    import sys
    root = Path(__file__).resolve().parents[1]
    runs = {}
    for extra in OTHER_KERNELS:
        env = {**os.environ, "PYTHONPATH": str(root), **extra}
        out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                             timeout=300, check=True)
        runs[" ".join(f"{k}={v}" for k, v in extra.items()) or "default"] = out.stdout.split()[-1]
    return runs


def test_the_fixed_order_cholesky_and_eigh_are_the_factorisations():
    """The fixed-order replacements against numpy's on an ill-conditioned PI²-CMA-like covariance (a
    rank-8 estimate blended with a faded full-rank start): L L^T and V diag(lam) V^T give the matrix back,
    V is orthonormal, the eigenvalues are numpy's; a matrix that is not positive definite is refused."""
    from learning.pi2 import fixed_order_cholesky, fixed_order_eigh, fixed_order_outer_sum
    rng = np.random.default_rng(4)
    n = 18
    d = rng.standard_normal((8, n)) * 10.0 ** rng.uniform(-2, 1, n)
    w = rng.dirichlet(np.ones(8))
    a = 0.7 ** 40 * np.diag(rng.uniform(0.5, 2.0, n)) * np.abs(d).max() ** 2 + fixed_order_outer_sum(w, d)
    a = 0.5 * (a + a.T)
    size = np.abs(a).max()
    L = fixed_order_cholesky(a)
    assert np.array_equal(L, np.tril(L)) and np.abs(L @ L.T - a).max() < 1e-14 * size
    lam, V = fixed_order_eigh(a)
    assert np.abs(V @ np.diag(lam) @ V.T - a).max() < 1e-14 * size
    assert np.abs(V.T @ V - np.eye(n)).max() < 1e-14
    assert np.abs(np.sort(lam) - np.linalg.eigvalsh(a)).max() < 1e-14 * size
    for bad in (np.array([[1.0, 2.0], [2.0, 1.0]]), np.array([[np.nan, 0.0], [0.0, 1.0]])):
        with pytest.raises(np.linalg.LinAlgError, match="not positive definite"):
            fixed_order_cholesky(bad)

# ---- committed learnings rerun ------------------------------------------------------------------------
import json                                                           # noqa: E402
from pathlib import Path                                              # noqa: E402

import pytest                                                         # noqa: E402

from hyq_cosim.tuning.reproduce import (PREFIX_FILE, committed_rollouts, differences, first_updates,  # noqa: E402
                                        rerun_prefix)

DOCS = Path(__file__).resolve().parents[1] / "docs"


def committed_learnings() -> list[Path]:
    """Every learning run directory committed under docs/ (a config.json beside a rollout log)."""
    return sorted(p.parent for p in DOCS.glob("**/config.json")
                  if (p.parent / PREFIX_FILE).exists() or (p.parent / "rollouts.jsonl").exists())


def _recorded(run_dir: Path) -> bool:
    """Made by code that records its environment (issue 27 on); older results are marked slow: they were
    made before the PI² update's fixed-order arithmetic (the study's CMA-ES ones with cma.CMAEvolutionStrategy,
    before purecma) and fail until the study is regenerated."""
    return "environment" in json.loads((run_dir / "config.json").read_text())


# plant-set learnings rerun 3 or 4 plants per rollout (25-37 s each on a quiet machine): the default suite reruns
# one of them, the suite's 15-minute budget the rest with -m slow (their score, plant set and seeds aside,
# the same code path; the worst-plant score has its own tests in test_robust_plant_sets.py)
SLOW_TO_RERUN = ("transfer/learnings/flat-0.5-robust-worst", "transfer/learnings/flat-0.5-robust-3plants",
                 "online/prior-cobblestones-0.5-robust",
                 # the library's learnings: flat-0.5 and cobblestones-0.5 are the regenerated flagship ones to the bit
                 # (rerun in the default suite under study/regenerated/); the default suite reruns one derived
                 # context per terrain (check/flat-0.35, library-runs/cobblestones-1.0), the shipped and derived rest
                 # (the same code paths at other speeds) with -m slow: 3-4 min of the suite's 15 on 2 cores
                 "library/library-runs/flat-0.5", "library/library-runs/cobblestones-0.5",
                 "library/library-runs/flat-0.2", "library/library-runs/flat-0.8", "library/library-runs/flat-1.0",
                 "library/library-runs/flat-1.5", "library/library-runs/cobblestones-0.3",
                 "library/check/flat-0.65", "library/check/flat-1.2", "library/check/cobblestones-0.4")


def _marks(run_dir: Path):
    return () if _recorded(run_dir) and str(run_dir.relative_to(DOCS)) not in SLOW_TO_RERUN else pytest.mark.slow


@pytest.mark.parametrize("run_dir", [pytest.param(d, id=str(d.relative_to(DOCS)), marks=_marks(d))
                                     for d in committed_learnings()])
def test_a_committed_learning_reruns_bit_for_bit(run_dir):
    """The run's first updates again, from its config.json, against its committed rollouts: parameters,
    costs, terms, statuses, seeds identical to the bit (wall time aside). Catches any commit (or package
    version, see constraints.txt) that changes a learning's numbers without regenerating its docs."""
    committed = committed_rollouts(run_dir)
    n = first_updates(committed)
    assert len(committed) >= n, f"{run_dir}: the committed prefix has {len(committed)} rollouts, need {n}"
    found = differences(committed[:n], rerun_prefix(run_dir, n, workers=2))
    assert not found, (f"{run_dir.relative_to(DOCS)} no longer reproduces (regenerate it with the command in "
                       f"its config.json; constraints.txt pins the versions):\n" + "\n".join(found))


# the learnings docs/learning.md quotes from runs of the current code (docs/study/regenerated/)
FLAGSHIP = ("learn-flat-0.5-pi2-1", "learn-cobblestones-0.5-pi2-1", "learn-cobblestones-0.5-cma-es-1")


@pytest.mark.parametrize("name", FLAGSHIP)
def test_the_quoted_learnings_are_committed_with_their_prefix_and_environment(name):
    """A learning the docs quote must be reproducible: committed with its rollout prefix and the record of
    what it was made with (else the rerun test above would move it to the slow set unnoticed)."""
    run_dir = DOCS / "study" / "regenerated" / name
    assert (run_dir / PREFIX_FILE).exists() and _recorded(run_dir)
    env = json.loads((run_dir / "summary.json").read_text())["environment"]
    assert {"numpy", "scipy", "exudyn", "casadi", "fmpy"} <= set(env["packages"])
    assert env["git_commit"] and not env["git_commit"].endswith("-dirty") and env["compiler"] and env["python"]


# ---- the same rollouts with 1 or 2 workers and through Dask (cobblestones) --------------------------
def _rows(out: Path) -> list[dict]:
    return [{k: v for k, v in json.loads(line).items() if k != "wall_s"}
            for line in (out / "rollouts.jsonl").read_text().splitlines()]


def test_cobblestone_rollouts_are_identical_with_one_two_four_workers_and_a_dask_cluster(tmp_path):
    """A short default cobblestones-0.5 learning (CMA-ES; 3 s rollouts; the initial policy, generation 1
    and its policy: 10 rollouts) with 1, 2 and 4 workers (4 on 2 cores: rollouts finish out of order) and a local Dask cluster
    of 2: every rollout identical to the bit,
    and the learned policy. Catches results that depend on completion order or on the executor (a
    terrain seed drawn per worker, results gathered as completed)."""
    from hyq_cosim.tuning.run import learn
    distributed = pytest.importorskip("distributed")
    kw = dict(rollout_duration=3.0, heldout_duration=3.0, max_rollouts=10, heldout_terrains=1, progress=False)
    one = learn("cobblestones-0.5", workers=1, out=tmp_path / "one", **kw)
    two = learn("cobblestones-0.5", workers=2, out=tmp_path / "two", **kw)
    four = learn("cobblestones-0.5", workers=4, out=tmp_path / "four", **kw)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        dask = learn("cobblestones-0.5", scheduler=cluster.scheduler_address, out=tmp_path / "dask", **kw)
    rows = _rows(tmp_path / "one")
    assert len(rows) == 10 and {r["seed"] for r in rows if r["kind"] == "exploration"} == {rows[1]["seed"]}
    assert one.summary["algorithm"] == "cma-es"
    assert _rows(tmp_path / "two") == rows and _rows(tmp_path / "four") == rows and _rows(tmp_path / "dask") == rows
    assert (one.summary["learned_params"] == two.summary["learned_params"] == four.summary["learned_params"]
            == dask.summary["learned_params"])

"""Optimiser states and set-ups (learning.state, learning.cmaes): each corruption or bad argument is a
clear error naming the field; a state whose numbers JSON wrote as integers still reads."""
import json
import logging
import math

import numpy as np
import pytest

from learning.cmaes import CMAES
from learning.pi2 import PI2
from learning.state import StateError, pcg64_to_plain

DIM = 6


def _run(opt, updates=2, ask_after=False):
    for u in range(updates):
        batch = opt.ask()
        opt.tell(batch, [float((x ** 2).sum()) + 0.01 * k + u for k, x in enumerate(batch)])
    if ask_after:
        opt.ask()
    return opt


def _pi2_state():
    opt = PI2(mean=np.zeros(DIM), sigma=0.1, lower=-1, upper=1, seed=3)
    return json.loads(json.dumps(_run(opt).state_dict()))


def _cma():
    return CMAES(np.zeros(DIM), 0.1, -1, 1, seed=3)


def _set_pool_entry(d, value):
    d["pool"][0] = value


def _nan_mean(d):
    d["mean"][0] = float("nan")


@pytest.mark.parametrize("mutate, message", [
    (lambda d: _set_pool_entry(d, 5), r"state.pool\[0\]: expected an object, got int"),
    (lambda d: d["config"].update(window=True), r"config.window: expected int, got a bool"),
    (lambda d: d.update(mean=["a"] * DIM), r"state.mean: expected numbers of shape \(6,\)"),
    (_nan_mean, r"state.mean: entries must be finite"),
    (lambda d: d.update(rng={"bit_generator": "MT19937"}), r"state.rng: expected a PCG64 generator state"),
])
def test_a_corrupt_pi2_state_names_the_field(mutate, message):
    """Catches a checkpoint whose corruption is read as numbers (a bool as a window of 1, NaN in the mean)
    and continues a learning from garbage instead of refusing it."""
    d = _pi2_state()
    mutate(d)
    with pytest.raises(StateError, match=message):
        PI2.from_state(d)


def test_a_cost_written_as_an_integer_reads_as_the_same_float():
    """JSON writes 3.0 as 3 when another tool rewrote the file: the state must still read, with the same
    numbers. Catches an integer refused where a float is expected (a valid checkpoint rejected)."""
    d = _pi2_state()
    d["pool"][0]["cost"] = 3
    back = PI2.from_state(d)
    assert back.state_dict()["pool"][0]["cost"] == 3.0


def test_only_pcg64_generators_are_serialised():
    """Catches another bit generator written as if PCG64 (its resume would draw other samples)."""
    with pytest.raises(TypeError, match="only PCG64 generators are serialised, got MT19937"):
        pcg64_to_plain(np.random.Generator(np.random.MT19937(1)))


@pytest.mark.parametrize("kwargs, message", [
    ({"sigma": 0.0}, "sigma must be > 0 for every variable"),
    ({"lower": 1.0}, r"admissible region empty: need lower < upper"),
    ({"mean": np.full(DIM, 2.0), "upper": 1.5}, "initial mean outside the admissible region"),
    ({"popsize": 1}, "popsize must be an int >= 2, got 1"),
    ({"popsize": 4.0}, "popsize must be an int >= 2, got 4.0"),
])
def test_a_bad_cma_es_setup_is_refused(kwargs, message):
    """Catches a set-up that cma would accept and learn nothing from (zero step size, an empty box)."""
    args = {"mean": np.zeros(DIM), "sigma": 0.1, "lower": -1.0, "upper": 1.0, **kwargs}
    with pytest.raises(ValueError, match=message):
        CMAES(**args)


def test_cma_es_refuses_non_finite_costs():
    """A failed rollout scored inf would make cma's ranking meaningless: refused with what to do instead."""
    opt = _cma()
    batch = opt.ask()
    with pytest.raises(ValueError, match=r"costs must be finite \(score failed rollouts with a large finite penalty\)"):
        opt.tell(batch, [float("inf")] + [1.0] * (len(batch) - 1))


def test_a_cma_es_state_with_a_bad_setup_or_a_changed_pending_batch_is_refused():
    """Catches a state whose config no longer makes a valid optimiser, and a pending generation (saved
    between ask and tell) that the replay does not draw again: the rollouts already run for it would be
    credited to other samples."""
    d = json.loads(json.dumps(_run(_cma(), ask_after=True).state_dict()))
    bad = json.loads(json.dumps(d))
    bad["config"]["sigma"] = [-1.0] * DIM
    with pytest.raises(StateError, match=r"state.config is not a valid CMAES setup: sigma must be > 0"):
        CMAES.from_state(bad)
    moved = json.loads(json.dumps(d))
    moved["pending"]["new"][0][0] += 1e-3
    with pytest.raises(StateError, match=r"state.pending: replay diverged"):
        CMAES.from_state(moved)
    later = json.loads(json.dumps(d))
    later["pending"]["update"] += 1
    with pytest.raises(StateError, match=r"state.pending: replay diverged"):
        CMAES.from_state(later)
    assert np.array_equal(CMAES.from_state(d).ask(), _run(_cma(), ask_after=True).ask())



def test_a_cma_es_state_that_does_not_replay_under_the_same_cma_is_refused_as_corrupt():
    """A recorded generation one ulp off its replay. With purecma the replay is the same on every CPU, so
    under the same cma the cause is the file. Catches a replay that drifts silently (or blames a cma
    version that did not change)."""
    import cma
    d = json.loads(json.dumps(_run(_cma()).state_dict()))
    d["generations"][1]["params"][0][0] = float(np.nextafter(d["generations"][1]["params"][0][0], np.inf))
    with pytest.raises(StateError, match=rf"state.generations\[1\]: replay diverged .*a corrupt or edited state"):
        CMAES.from_state(d)
    assert cma.__version__ == d["cma_version"]
    d["python"] = "3.99.0"                               # Python's sum() of floats changed in 3.12
    with pytest.raises(StateError, match=r"replay diverged .*state written with Python 3.99.0, this is 3\."):
        CMAES.from_state(d)


def test_a_pycma_cma_es_state_that_does_not_replay_names_the_machine():
    """The version-1 implementation (cma.CMAEvolutionStrategy) samples through numpy's exp and the BLAS
    (measured: its samples differ with NPY_DISABLE_CPU_FEATURES or OPENBLAS_CORETYPE=Haswell on an
    AVX-512 machine). Catches its message blaming a cma version that did not change."""
    import cma

    from learning.cmaes_pycma import PycmaCMAES
    d = json.loads(json.dumps(_run(PycmaCMAES(np.zeros(DIM), 0.1, -1, 1, seed=3)).state_dict()))
    d["generations"][1]["params"][0][0] = float(np.nextafter(d["generations"][1]["params"][0][0], np.inf))
    with pytest.raises(StateError, match=rf"state.generations\[1\]: replay diverged .*the same cma "
                                         rf"{cma.__version__}: was the state written on another CPU\?"):
        CMAES.from_state(d)


def test_a_run_begun_with_pycma_resumes_with_it_where_it_was(caplog):
    """A checkpoint of version 1 (written before CMA-ES moved to purecma) resumes with the implementation
    that wrote it, with a warning, and goes on drawing what that one draws. Catches the move losing every
    interrupted CMA-ES run ("this code reads version 2 only")."""
    from learning.cmaes_pycma import PycmaCMAES
    d = json.loads(json.dumps(_run(PycmaCMAES(np.zeros(DIM), 0.1, -1, 1, seed=3), ask_after=True).state_dict()))
    assert d["version"] == 1
    with caplog.at_level(logging.WARNING, logger="learning.cmaes"):
        back = CMAES.from_state(d)
    assert type(back) is PycmaCMAES and "begun with cma.CMAEvolutionStrategy" in caplog.text
    straight = _run(PycmaCMAES(np.zeros(DIM), 0.1, -1, 1, seed=3), updates=3)
    batch = back.ask()
    back.tell(batch, [float((x ** 2).sum()) + 0.01 * k + 2 for k, x in enumerate(batch)])
    assert np.array_equal(back.mean, straight.mean)


def test_a_cma_es_state_from_another_cma_version_replays_with_a_warning(caplog):
    """The replay may still match under another cma version; it is tried, and the log says which versions
    were involved. Catches a version difference passed over in silence (or refused although it replays)."""
    d = json.loads(json.dumps(_run(_cma()).state_dict()))
    d["cma_version"] = "0.0.1"
    with caplog.at_level(logging.WARNING, logger="learning.cmaes"):
        back = CMAES.from_state(d)
    assert "CMA-ES state written with cma 0.0.1, replayed with cma" in caplog.text
    assert np.array_equal(back.mean, _run(_cma()).mean)


# -- a learning run's configuration (hyq_cosim.tuning.run.LearnConfig): checked when made

from hyq_cosim.tuning.run import LearnConfig    # noqa: E402


@pytest.mark.parametrize("kwargs, message", [
    ({"algorithm": "sgd"}, r"algorithm = 'sgd': use one of pi2"),
    ({"groups": ()}, r"groups = \(\): use a non-empty subset of "),
    ({"groups": ("gait", "wings")}, r"groups = \('gait', 'wings'\): use a non-empty subset of "),
    ({"init": "zeros"}, r"init = 'zeros': use baseline or random"),
    ({"seed": True}, r"seed = True: must be an integer"),
    ({"seed": 1.5}, r"seed = 1.5: must be an integer"),
    ({"max_rollouts": 0}, r"max_rollouts = 0: need an integer of at least 1"),
    ({"max_time": 0}, r"max_time = 0: must be > 0 s"),
    ({"tol": 1.0}, r"tol = 1.0: must be in \(0, 1\)"),
    ({"rollout_duration": float("inf")}, r"rollout_duration = inf: must be > 0 s"),
    ({"terrain_noise": "shared"}, r"terrain_noise = 'shared': use auto, per-rollout or common"),
    ({"elite_handling": "keep"}, r"elite_handling = 'keep': use auto, best-ever, reevaluate, ageing or none"),
    ({"validation_terrains": 0}, r"validation_terrains = 0: need an integer of at least 1"),
    ({"heldout_terrains": True}, r"heldout_terrains = True: need an integer of at least 1"),
    ({"energy": "electric"}, r"energy = 'electric': use one of mechanical"),
    ({"energy_weight": -1e-4}, r"energy_weight = -0.0001: must be a number > 0"),
    ({"energy_per": "second"}, r"energy_per = 'second': use desired or travelled"),
    ({"reject_falls": "yes"}, r"reject_falls = 'yes': use True, False or None \(auto\)"),
    ({"algorithm": "cma-es", "reject_falls": True}, r"CMA-ES's mean lives in the strategy's state and cannot revert"),
    ({"clearance_margin": 0.2}, r"clearance_margin = 0.2: need a height in \[0, 0.15\) m"),
    ({"clearance_margin": True}, r"clearance_margin = True: need a height in \[0, 0.15\) m"),
    ({"algorithm": "cma-es", "elite_handling": "ageing"}, r"elite_handling = 'ageing': CMA-ES keeps no elites"),
])
def test_a_bad_learning_configuration_is_refused_naming_the_field(kwargs, message):
    """Every field of a learning run is checked before its first rollout. Catches a typo in a mode
    (terrain noise, elites, energy) falling back to a default, a bool taken as a count or a seed, a
    tolerance at which the run never or always converges, and options CMA-ES cannot honour."""
    with pytest.raises(ValueError, match=message):
        LearnConfig(**kwargs)


def test_a_learning_configuration_normalises_what_it_accepts():
    """One group given as a string is a one-group tuple (not its letters), and the speed band is floats.
    Catches ``groups="gait"`` iterated as the groups 'g', 'a', 'i', 't'."""
    config = LearnConfig(groups="gait", nominal_speed_ratio=[1, 2])
    assert config.groups == ("gait",) and config.nominal_speed_ratio == (1.0, 2.0)


# -- PI², its weights, the convergence test and the terrain: refusals of a set-up that cannot learn

from learning.convergence import WindowConvergence    # noqa: E402
from learning.pi2 import pi2_weights                  # noqa: E402


@pytest.mark.parametrize("kwargs, message", [
    ({"sigma": -0.1}, "sigma must be > 0 for every variable"),
    ({"lower": 1.0}, r"admissible region empty for variable\(s\) \[0, 1, 2, 3, 4, 5\]"),
    ({"mean": [0, 0, 0, 0, 0, 2.0]}, r"initial mean outside the admissible region for variable\(s\) \[5\]"),
    ({"new_per_update": 0}, "need 0 < new_per_update <= rollouts_per_update"),
    ({"new_per_update": 9, "rollouts_per_update": 8}, "need 0 < new_per_update <= rollouts_per_update"),
    ({"elite_handling": "ageing", "max_age": 0}, r"max_age must be an int >= 1 .*got 0"),
])
def test_a_pi2_set_up_that_cannot_learn_is_refused(kwargs, message):
    """Catches exploration without noise, an empty box, a start outside it, and a batch with no new
    rollout (the policy would never move)."""
    args = {"mean": np.zeros(DIM), "sigma": 0.1, "lower": -1.0, "upper": 1.0, **kwargs}
    with pytest.raises(ValueError, match=message):
        PI2(**args)


def test_ageing_elites_that_expire_before_they_are_reused_are_warned_about(caplog):
    """max_age 1 with 2 new rollouts per update keeps 2 old rollouts, fewer than the 6 the update reuses:
    legal, but not what the user asked for. Catches the mismatch passed over in silence."""
    with caplog.at_level(logging.WARNING, logger="learning.pi2"):
        PI2(mean=np.zeros(DIM), sigma=0.1, lower=-1, upper=1, elite_handling="ageing", max_age=1)
    assert "max_age=1 keeps at most 2 rollouts besides the current ones, fewer than the 6 reused" in caplog.text


def test_pi2_weights_of_a_batch_and_their_refusals():
    """exp(-h (S - min S) / (max S - min S)), normalised: the best rollout weighs exp(h) times the worst
    (analytic, h = 10); no cost or a cost matrix is refused. Catches weights that favour the worst."""
    w = pi2_weights(np.array([1.0, 2.0, 3.0]), h=10.0)
    assert w.sum() == pytest.approx(1.0) and w[0] / w[2] == pytest.approx(math.exp(10.0))
    assert w[0] / w[1] == pytest.approx(math.exp(5.0))
    for bad in (np.array([]), np.ones((2, 2))):
        with pytest.raises(ValueError, match="costs must be a non-empty 1-D array"):
            pi2_weights(bad)


def test_a_convergence_tolerance_that_cannot_be_met_is_refused():
    """Catches a zero, negative or text tolerance accepted: the run would never converge, or fail mid-run."""
    for tol in (0, -1e-2, "1e-2", None):
        with pytest.raises(ValueError, match=r"tol must be a number > 0 \(the seed: 1e-2\)"):
            WindowConvergence(tol=tol)


@pytest.mark.parametrize("kwargs, message", [
    ({"max_height": 0.3}, r"terrain.max_height = 0.3 must be in \[0, 0.2\] m"),
    ({"subdivisions": 1}, r"terrain.subdivisions = 1 must be an integer >= 2"),
    ({"subdivisions": 4.0}, r"terrain.subdivisions = 4.0 must be an integer >= 2"),
    ({"x_range": (15.0, -1.5)}, r"terrain.x_range = \(15.0, -1.5\) must be \(low, high\) with low < high"),
    ({"y_range": (1.0, 1.0)}, r"terrain.y_range = \(1.0, 1.0\) must be \(low, high\) with low < high"),
])
def test_a_terrain_that_cannot_be_built_is_refused_naming_the_field(kwargs, message):
    """Catches stones higher than the robot's step, a grid of one cell per stone (flat stones), and an
    empty terrain patch."""
    from hyq_cosim.multibody.terrain import TerrainConfig
    with pytest.raises(ValueError, match=message):
        TerrainConfig(kind="cobblestones", **kwargs)


def test_the_terminal_trunk_motion_term_is_the_variance_of_the_cop_to_com_distance():
    """phi_tm = w_tm var(|CoP - CoM|_xy) over the samples with a CoP (no foot down: no CoP, left out),
    zero when that distance's spread is inside the band or fewer than two samples have it. Checked against
    numpy on distances of 0.1 and 0.3 m (five samples with a CoP: variance 0.0096 m²). Catches the vertical
    coordinate counted, or the samples without contact taken as zero distance."""
    from learning.cost import CostWeights, terminal_trunk_motion
    w = CostWeights()
    com = np.zeros((6, 3))
    cop = np.zeros((6, 3))
    cop[:, 0] = [0.1, 0.3, 0.1, 0.3, np.nan, 0.1]
    cop[:, 2] = 5.0                                          # height: not part of the distance
    d = np.array([0.1, 0.3, 0.1, 0.3, 0.1])
    assert np.sqrt(np.var(d)) > w.band_trunk
    assert terminal_trunk_motion(cop, com, w) == pytest.approx(w.w_tm * np.var(d))
    assert terminal_trunk_motion(cop[:1], com[:1], w) == 0.0
    still = np.zeros((6, 3))
    still[:, 0] = 0.2
    assert terminal_trunk_motion(still, com, w) == 0.0


# -- the rollout runner's own checks (hyq_cosim.tuning.runner)

import sys as _sys                                         # noqa: E402

from hyq_cosim.tuning.runner import RolloutRunner         # noqa: E402


def _square(x):
    return {"status": "ok", "x": x * x}


def test_a_runner_refuses_bad_worker_counts_and_a_cluster_without_dask(monkeypatch):
    """Catches ``workers=True`` taken as one worker, zero workers (nothing would run), and a scheduler
    given on a machine without dask.distributed failing with an ImportError instead of what to install."""
    for workers in (0, True, 1.5):
        with pytest.raises(ValueError, match=rf"workers = {workers!r}: need an integer >= 1"):
            RolloutRunner(_square, workers)
    monkeypatch.setitem(_sys.modules, "dask.distributed", None)       # import fails as if not installed
    with pytest.raises(ValueError, match=r"need dask.distributed: pip install 'hyq-cosim\[cluster\]'"):
        RolloutRunner(_square, 1, scheduler="tcp://127.0.0.1:8786")


def test_one_local_worker_runs_the_jobs_in_order_in_this_process():
    """With one worker no pool starts: results in submission order, an empty batch is empty, and the
    parallelism is the worker count. Catches results reordered or a pool started for nothing."""
    with RolloutRunner(_square, 1) as runner:
        assert runner.parallelism == 1
        assert runner.run([]) == []
        assert [r["x"] for r in runner.run([(3,), (1,), (2,)])] == [9, 1, 4]
        assert runner._pool is None


def test_a_rollout_that_raises_is_an_error_result_with_its_traceback_not_the_end_of_the_learning():
    """``evaluate_rollout`` never raises: params of the wrong length (the scenario refuses them, naming the
    learning variables) give an error record with NaN cost and metrics, the exception's type and message,
    and its traceback, for the run's retry. Catches a broken rollout ending the learning run, a NaN cost
    scored as 0, and a short vector that reaches the controller (an IndexError deep in the rollout
    instead of the scenario's refusal)."""
    from controllers.rcf import LEARNING_VARIABLES
    from hyq_cosim.cosim.scenario import load_scenario
    from hyq_cosim.tuning.evaluate import evaluate_rollout
    r = evaluate_rollout(load_scenario("flat-0.5"), [0.1, 0.2], seed=7)
    assert r["status"] == (f"error: ValueError: params: a vector of {len(LEARNING_VARIABLES)} learning variables "
                           f"({', '.join(v.name for v in LEARNING_VARIABLES)}), got shape (2,)")
    assert r["seed"] == 7 and r["terms"] == {}
    assert math.isnan(r["cost"]) and math.isnan(r["cot_mech"]) and math.isnan(r["mean_speed_mps"])
    assert r["traceback"].startswith("Traceback") and "ValueError: params: a vector of" in r["traceback"]

"""Optimiser state as plain data (issue 10): JSON round trip, bit-identical continuation, clear errors."""
import json

import numpy as np
import pytest

from learning.benchmark import NoisyQuadratic
from learning.cmaes import CMAES
from learning.convergence import WindowConvergence
from learning.pi2 import PI2
from learning.state import StateError

PROBLEM = NoisyQuadratic(dim=6, noise=0.3, seed=1)


def pi2(**kw):
    return PI2(mean=PROBLEM.x0, sigma=np.linspace(0.05, 0.15, 6), lower=-1, upper=1, seed=3, **kw)


CASES = {
    "pi2": lambda: pi2(),
    "pi2-cma": lambda: pi2(adapt_covariance=True),
    "pi2 reevaluate": lambda: pi2(elite_handling="reevaluate"),
    "pi2-cma reevaluate best 2": lambda: pi2(adapt_covariance=True, elite_handling="reevaluate", reevaluations=2),
    "pi2 ageing": lambda: pi2(elite_handling="ageing", max_age=3),
    "cma-es": lambda: CMAES(PROBLEM.x0, np.linspace(0.05, 0.15, 6), -1, 1, seed=3),
}


def step(opt, log):
    batch = opt.ask()
    costs = [PROBLEM(x, 1000 * batch.update + k) for k, x in enumerate(batch)]   # noisy: terrain per rollout
    opt.tell(batch, costs)
    opt.record_policy_cost(PROBLEM.noise_free(opt.mean))
    log.append((np.array(batch), opt.mean.copy()))


def through_json(opt):
    return type(opt).from_state(json.loads(json.dumps(opt.state_dict(), allow_nan=False)))


@pytest.mark.parametrize("case", CASES)
def test_save_restore_continue_is_bit_identical(case):
    ref, ref_log = CASES[case](), []
    for _ in range(14):
        step(ref, ref_log)
    opt, log = CASES[case](), []
    for _ in range(6):
        step(opt, log)
    opt = through_json(opt)
    for _ in range(8):
        step(opt, log)
    for (xa, ma), (xb, mb) in zip(ref_log, log):
        assert np.array_equal(xa, xb) and np.array_equal(ma, mb)
    assert json.dumps(opt.state_dict()) == json.dumps(ref.state_dict())      # every field, to the last bit
    assert opt.converged == ref.converged and opt.policy_costs == ref.policy_costs


@pytest.mark.parametrize("case", CASES)
def test_a_state_saved_between_ask_and_tell_gives_the_same_batch_again(case):
    opt, log = CASES[case](), []
    for _ in range(4):
        step(opt, log)
    pending = opt.ask()
    restored = through_json(opt)
    again = restored.ask()
    assert np.array_equal(np.array(again), np.array(pending)) and again.kinds == pending.kinds
    step(opt, log), step(restored, [])
    assert np.array_equal(opt.mean, restored.mean)


def saved(case="pi2-cma"):
    opt = CASES[case]()
    for _ in range(3):
        step(opt, [])
    return json.loads(json.dumps(opt.state_dict()))


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.update(format="learning.cmaes.CMAES"), "format 'learning.cmaes.CMAES', expected 'learning.pi2.PI2'"),
    (lambda d: d.update(version=2), "version 2; this code reads version 1"),
    (lambda d: d.pop("mean"), "missing field 'mean'"),
    (lambda d: d.update(cov=d["cov"][:-1]), r"state.cov: expected shape \(6, 6\)"),
    (lambda d: d["pool"][0].update(cost=float("nan")), r"state.pool\[0\].cost: expected a finite number"),
    (lambda d: d["pool"][0].update(params="abc"), r"state.pool\[0\].params: expected list"),
    (lambda d: d["rng"].update(state="not a number"), "state.rng: not a valid PCG64 state"),
    (lambda d: d.update(cov=(-np.eye(6)).tolist()), "positive-definite"),
    (lambda d: d["config"].update(elite_handling="lucky"), "elite_handling must be one of"),
    (lambda d: d["config"].update(window="5"), "config.window: expected int, got str"),
    (lambda d: d["convergence"].update(costs=[1.0, None]), r"convergence.costs\[1\]: expected a finite number"),
])
def test_a_corrupt_or_foreign_pi2_state_names_what_is_wrong(mutate, message):
    d = saved()
    mutate(d)
    with pytest.raises(StateError, match=message):
        PI2.from_state(d)


def test_not_a_state_at_all():
    for junk in ("checkpoint", [1, 2], None):
        with pytest.raises(StateError, match="must be a dict"):
            PI2.from_state(junk)
    with pytest.raises(StateError, match="format None"):
        CMAES.from_state({"mean": [0.0]})
    assert issubclass(StateError, ValueError)


def test_cma_es_state_that_does_not_replay_is_refused():
    d = saved("cma-es")
    costs = d["generations"][0]["costs"]             # the worst sample made the best: another ranking, so
    costs[int(np.argmax(costs))] = min(costs) - 1.0  # generation 1 is drawn from another distribution
    with pytest.raises(StateError, match=r"state.generations\[1\]: replay diverged"):
        CMAES.from_state(d)
    d = saved("cma-es")
    d["rng"]["words"][-1] = (d["rng"]["words"][-1] + 1) % 624       # Mersenne Twister's position
    with pytest.raises(StateError, match="state.rng"):
        CMAES.from_state(d)
    d = saved("cma-es")
    d["config"]["popsize"] = 6
    with pytest.raises(StateError, match="replay diverged|expected shape"):
        CMAES.from_state(d)


def test_window_convergence_state_and_errors():
    conv = WindowConvergence(tol=1e-2, window=2)
    for c in (10.0, 8.0, 7.0, 7.05):
        conv.add(c)
    assert conv.relative_change == pytest.approx(abs(7.025 - 9.0) / 9.0)
    back = WindowConvergence.from_state(json.loads(json.dumps(conv.state_dict())))
    assert back.costs == conv.costs and back.converged == conv.converged
    with pytest.raises(ValueError, match="finite"):
        conv.add(float("inf"))
    d = conv.state_dict()
    d["window"] = 0
    with pytest.raises(StateError, match="window must be an int >= 1"):
        WindowConvergence.from_state(d)

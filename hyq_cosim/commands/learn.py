"""``python -m hyq_cosim.learn``: learn gait parameters, swing impedance and trunk gains with PI².

Example::

    python -m hyq_cosim.learn                                   # flat-0.5, PI², all groups, all cores
    python -m hyq_cosim.learn --scenario cobblestones-0.3 --algorithm pi2-cma --groups gait,trunk --out runs/c03
    python -m hyq_cosim.learn --resume runs/c03                 # continue an interrupted run

Each update samples rollouts around the current policy (the first update 8, later 2 new plus the best
6 so far), scores them with the seed's cost on the co-simulation, updates the policy and evaluates it
noise-free (the learning curve). Rollouts run in parallel (a local process pool, or a Dask cluster with
``--scheduler``); results do not depend on the number of workers. The run directory holds
``config.json``, the append-only ``rollouts.jsonl``, ``checkpoint.pkl`` (replaced atomically after every
update), ``learned_params.toml`` (accepted by ``simulate --params``), figures and ``summary.json``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import pickle
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np

from controllers.rcf import GROUPS, LEARNING_VARIABLES, bounds, group_slice, params_to_dict
from learning.cost import CostWeights
from learning.pi2 import PI2

from hyq_cosim.tuning.evaluate import evaluate_rollout
from hyq_cosim.cosim.scenario import load_scenario, scenario_dict, write_params

ALGORITHMS = ("pi2", "pi2-cma", "cma-es")
# exploration noise (standard deviation) per variable, by group [documented in docs/learning.md]
DEFAULT_SIGMA = {"step_height": 0.01, "step_length": 0.01, "step_frequency": 0.08, "duty_factor": 0.02,
                 "impedance": 250.0, "kp_roll": 100.0, "kd_roll": 15.0, "kp_pitch": 100.0, "kd_pitch": 15.0}


def sigma_for(var) -> float:
    return DEFAULT_SIGMA.get(var.name, DEFAULT_SIGMA.get(var.group))


class RolloutRunner:
    """Runs rollouts in order-independent batches; retries a failed rollout or a lost worker once."""

    def __init__(self, workers: int, scheduler: str | None = None):
        self.workers, self.scheduler = workers, scheduler
        self._pool = None
        self._client = None
        if scheduler:
            try:
                from dask.distributed import Client
            except ImportError:
                raise SystemExit("error: --scheduler needs dask.distributed: pip install 'hyq-cosim[cluster]'")
            self._client = Client(scheduler)

    def _submit_all(self, jobs):
        if self._client is not None:
            futures = [self._client.submit(evaluate_rollout, *job, pure=False) for job in jobs]
            return [f.result() for f in futures]
        if self.workers <= 1:
            return [evaluate_rollout(*job) for job in jobs]
        if self._pool is None:
            import multiprocessing as mp
            self._pool = ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"))
        return list(self._pool.map(evaluate_rollout, *zip(*jobs)))

    def run(self, jobs) -> list[dict]:
        try:
            results = self._submit_all(jobs)
        except BrokenProcessPool:          # a worker died: a fresh pool, and every job of the batch again
            self._pool = None
            results = self._submit_all(jobs)
        retry = [k for k, r in enumerate(results) if r["status"].startswith("error")]
        if retry:
            again = self._submit_all([jobs[k] for k in retry])
            for k, r in zip(retry, again):
                r["retried"] = True
                results[k] = r
        return results

    def close(self):
        if self._pool is not None:
            self._pool.shutdown()
        if self._client is not None:
            self._client.close()


class Learner:
    """The learning state: everything in it is pickled into the checkpoint."""

    def __init__(self, args, scenario):
        self.args = vars(args).copy()
        self.scenario = scenario
        self.groups = tuple(args.groups)
        self.free = np.array([v.group in self.groups for v in LEARNING_VARIABLES])
        lo, hi = bounds()
        rng = np.random.default_rng(args.seed)
        x0 = scenario.baseline.copy()
        if args.init == "random":
            x0[self.free] = rng.uniform(lo[self.free], hi[self.free])
        self.fixed = x0.copy()
        sigma = np.array([sigma_for(v) for v in LEARNING_VARIABLES])[self.free]
        if args.algorithm == "cma-es":
            from learning.cmaes import CMAES
            self.opt = CMAES(x0[self.free], sigma, lo[self.free], hi[self.free], seed=args.seed, tol=args.tol)
        else:
            self.opt = PI2(x0[self.free], sigma, lo[self.free], hi[self.free], seed=args.seed, tol=args.tol,
                           adapt_covariance=args.algorithm == "pi2-cma")
        self.rollouts = 0
        self.exploration_time = 0.0
        self.policy_cost = math.inf
        self.history: list[dict] = []       # one entry per update: policy cost, mean, best cost
        self.best_cost = math.inf
        self.fail_penalty = CostWeights().fail_penalty
        self.wall_before = 0.0

    def full(self, x_free) -> np.ndarray:
        p = self.fixed.copy()
        p[self.free] = x_free
        return p

    def seed_of(self, index: int) -> int:
        return int(self.args["seed"]) * 1_000_003 + index


def _atomic_pickle(obj, path: Path) -> None:
    tmp = path.with_suffix(".tmp")
    with open(tmp, "wb") as fh:
        pickle.dump(obj, fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _log(out: Path, record: dict) -> None:
    with open(out / "rollouts.jsonl", "a") as fh:
        fh.write(json.dumps(record, default=float) + "\n")


def _score(result: dict, penalty: float) -> float:
    c = result["cost"]
    return c if math.isfinite(c) else penalty


def learn(L: Learner, out: Path, runner: RolloutRunner, progress=print) -> Learner:
    scen, args = L.scenario, L.args
    wall0 = time.time()
    if not math.isfinite(L.policy_cost):           # update 0: the initial policy, noise-free
        res = runner.run([(scen, L.full(L.opt.mean), L.seed_of(L.rollouts), math.inf)])[0]
        _log(out, {"update": 0, "rollout": L.rollouts, "kind": "policy", **res,
                   "params": params_to_dict(L.full(L.opt.mean))})
        L.rollouts += 1
        L.exploration_time += res["sim_time_s"]
        L.policy_cost = _score(res, L.fail_penalty)
        L.opt.record_policy_cost(L.policy_cost)
        L.history.append({"update": 0, "policy_cost": L.policy_cost, "mean": L.full(L.opt.mean).tolist(),
                          "best_cost": L.policy_cost, "exploration_time_s": L.exploration_time,
                          "cot_mech": res["cot_mech"], "rollouts": L.rollouts})
        _atomic_pickle(L, out / "checkpoint.pkl")
    while True:
        wall = L.wall_before + (time.time() - wall0)
        if L.opt.converged:
            break
        if L.rollouts >= args["max_rollouts"] or (args["max_time"] and wall >= args["max_time"]):
            break
        update = len(L.history)
        batch = L.opt.ask()
        first = L.rollouts
        jobs = [(scen, L.full(x), L.seed_of(first + k), L.policy_cost) for k, x in enumerate(batch)]
        results = runner.run(jobs)
        costs = [_score(r, L.fail_penalty) for r in results]
        for k, (x, r) in enumerate(zip(batch, results)):
            _log(out, {"update": update, "rollout": first + k, "kind": "exploration", **r,
                       "params": params_to_dict(L.full(x))})
        L.rollouts += len(batch)
        L.exploration_time += sum(r["sim_time_s"] for r in results)
        L.best_cost = min(L.best_cost, *costs)
        L.opt.tell(batch, costs)
        res = runner.run([(scen, L.full(L.opt.mean), L.seed_of(L.rollouts), math.inf)])[0]
        _log(out, {"update": update, "rollout": L.rollouts, "kind": "policy", **res,
                   "params": params_to_dict(L.full(L.opt.mean))})
        L.rollouts += 1
        L.exploration_time += res["sim_time_s"]
        L.policy_cost = _score(res, L.fail_penalty)
        L.opt.record_policy_cost(L.policy_cost)
        L.history.append({"update": update, "policy_cost": L.policy_cost, "mean": L.full(L.opt.mean).tolist(),
                          "best_cost": L.best_cost, "exploration_time_s": L.exploration_time,
                          "cot_mech": res["cot_mech"], "rollouts": L.rollouts})
        L.wall_before += time.time() - wall0
        wall0 = time.time()
        _atomic_pickle(L, out / "checkpoint.pkl")
        progress(f"update {update:3d} | rollouts {L.rollouts:4d} | best {L.best_cost:9.3f} | "
                 f"policy {L.policy_cost:9.3f} | CoT {res['cot_mech']:.3f} | wall {L.wall_before:6.0f} s | "
                 f"exploration {L.exploration_time:6.0f} s")
    return L


def figures(L: Learner, out: Path) -> list[Path]:
    import casadi as ca
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from controllers.rcf import von_mises_basis

    h = L.history
    paths = []
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    axes[0].plot([e["update"] for e in h], [e["policy_cost"] for e in h], "o-", ms=3)
    axes[0].set(xlabel="update", ylabel="policy cost R", title="learning curve")
    axes[1].plot([e["exploration_time_s"] / 60 for e in h], [e["policy_cost"] for e in h], "o-", ms=3)
    axes[1].set(xlabel="exploration time [min] (simulated)", ylabel="policy cost R", title=L.scenario.name)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout(); fig.savefig(out / "learning_curve.png", dpi=110); plt.close(fig)
    paths.append(out / "learning_curve.png")

    phi = ca.SX.sym("phi")
    imp = group_slice("impedance")
    fig, ax = plt.subplots(figsize=(6, 3.6))
    marks = [(0, "start", "k", 2.0, "-"), (5, "after 5 updates", "C0", 1.0, ":"), (10, "after 10 updates", "C0", 0.8, "-"),
             (len(h) - 1, "final", "C1", 2.5, "-")]
    for idx, label, color, lw, ls in marks:
        if idx >= len(h):
            continue
        mean = np.array(h[idx]["mean"])
        duty = mean[3]
        basis = ca.Function("b", [phi], [ca.vertcat(*von_mises_basis(phi, duty))])
        s = np.linspace(0, 1, 100)
        k = [float(np.array(basis(duty + x * (1 - duty))).ravel() @ mean[imp]) for x in s]
        ax.plot(s, k, color=color, lw=lw, ls=ls, label=label)
    ax.set(xlabel="normalised swing phase (LO = 0, TD = 1)", ylabel="foot stiffness [N/m]",
           title="swing impedance profile")
    ax.legend(fontsize=8); ax.grid(alpha=0.3)
    fig.tight_layout(); fig.savefig(out / "impedance_profile.png", dpi=110); plt.close(fig)
    paths.append(out / "impedance_profile.png")

    fig, axes = plt.subplots(1, 4, figsize=(10, 3))
    base, final = L.scenario.baseline, np.array(h[-1]["mean"])
    for ax, v, i in zip(axes, LEARNING_VARIABLES[:4], range(4)):
        ax.bar(["baseline", "learned"], [base[i], final[i]], color=["0.6", "C1"])
        ax.set_title(f"{v.name} [{v.unit}]", fontsize=9)
    fig.tight_layout(); fig.savefig(out / "gait_parameters.png", dpi=110); plt.close(fig)
    paths.append(out / "gait_parameters.png")
    return paths


def finish(L: Learner, out: Path, runner: RolloutRunner) -> dict:
    """Re-evaluate baseline and learned policy noise-free (the scenario's own terrain seed) and report."""
    scen = L.scenario
    seed = scen.model.terrain.seed
    learned = L.full(L.opt.mean)
    base_res, learned_res = runner.run([(scen, scen.baseline, seed, math.inf), (scen, learned, seed, math.inf)])
    write_params(out / "learned_params.toml", learned,
                 f"learned by python -m hyq_cosim.learn ({L.args['algorithm']}) on {scen.name}, "
                 f"{L.rollouts} rollouts")
    paths = figures(L, out)
    improvement = (1 - learned_res["cot_mech"] / base_res["cot_mech"]) if base_res["cot_mech"] > 0 else math.nan
    summary = {
        "scenario": scen.name, "algorithm": L.args["algorithm"], "groups": list(L.groups), "init": L.args["init"],
        "seed": L.args["seed"], "rollouts": L.rollouts, "updates": len(L.history) - 1,
        "exploration_time_s": L.exploration_time, "wall_s": L.wall_before,
        "baseline_cot": base_res["cot_mech"], "learned_cot": learned_res["cot_mech"],
        "cot_improvement": improvement, "baseline_cost": base_res["cost"], "learned_cost": learned_res["cost"],
        "baseline_speed_mps": base_res["mean_speed_mps"], "learned_speed_mps": learned_res["mean_speed_mps"],
        "baseline_terms": base_res["terms"], "learned_terms": learned_res["terms"],
        "converged": bool(L.opt.converged), "learned_status": learned_res["status"],
        "learned_gait": {v.name: float(learned[i]) for i, v in enumerate(LEARNING_VARIABLES[:4])},
        "learned_params": params_to_dict(learned), "figures": [p.name for p in paths],
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float))
    return summary


def parse_args(argv):
    ap = argparse.ArgumentParser(prog="python -m hyq_cosim.learn", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="flat-0.5", help="scenario name or .toml (default flat-0.5)")
    ap.add_argument("--algorithm", default="pi2", help=f"one of {', '.join(ALGORITHMS)} (default pi2)")
    ap.add_argument("--groups", default=",".join(GROUPS), help="comma-separated subset of gait, impedance, trunk")
    ap.add_argument("--init", default="baseline", help="baseline or random (default baseline)")
    ap.add_argument("--seed", type=int, default=1, help="seed of exploration and terrains (default 1)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="local processes (default: all cores)")
    ap.add_argument("--scheduler", default=None, help="address of a Dask distributed scheduler (instead of --workers)")
    ap.add_argument("--max-rollouts", type=int, default=120, help="rollout budget (default 120)")
    ap.add_argument("--max-time", type=float, default=0.0, help="wall-time budget [s] (default: none)")
    ap.add_argument("--tol", type=float, default=1e-2, help="convergence: relative policy-cost change (default 1e-2)")
    ap.add_argument("--rollout-duration", type=float, default=None, help="override the scenario's rollout time [s]")
    ap.add_argument("--out", default=None, help="run directory (default runs/learn-<scenario>-<algorithm>-<seed>)")
    ap.add_argument("--resume", default=None, help="continue the run in this directory from its checkpoint")
    args = ap.parse_args(argv)
    return args


def validate(args) -> None:
    if args.algorithm not in ALGORITHMS:
        raise ValueError(f"--algorithm {args.algorithm!r}: use one of {', '.join(ALGORITHMS)}")
    groups = [g.strip() for g in str(args.groups).split(",") if g.strip()] if isinstance(args.groups, str) else args.groups
    bad = [g for g in groups if g not in GROUPS]
    if bad or not groups:
        raise ValueError(f"--groups {args.groups!r}: use a comma-separated subset of {', '.join(GROUPS)}")
    args.groups = groups
    if args.init not in ("baseline", "random"):
        raise ValueError(f"--init {args.init!r}: use baseline or random")
    if args.workers < 1:
        raise ValueError(f"--workers {args.workers}: need at least 1")
    if args.max_rollouts < 1:
        raise ValueError(f"--max-rollouts {args.max_rollouts}: need at least 1")
    if not (0 < args.tol < 1):
        raise ValueError(f"--tol {args.tol}: must be in (0, 1)")
    if args.rollout_duration is not None and not args.rollout_duration > 0:
        raise ValueError(f"--rollout-duration {args.rollout_duration}: must be > 0 s")


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        if args.resume:
            out = Path(args.resume)
            ckpt = out / "checkpoint.pkl"
            if not ckpt.exists():
                raise ValueError(f"--resume {out}: no checkpoint.pkl there (was the run started with --out {out}?)")
            with open(ckpt, "rb") as fh:
                L = pickle.load(fh)
            print(f"resuming {out}: update {len(L.history) - 1}, {L.rollouts} rollouts", file=sys.stderr)
        else:
            validate(args)
            scen = load_scenario(args.scenario)
            if args.rollout_duration is not None:
                scen = scen.with_overrides(duration=args.rollout_duration)
                if scen.discard_time >= scen.duration:
                    raise ValueError(f"--rollout-duration {args.rollout_duration} s must exceed the scenario's "
                                     f"discarded acceleration phase ({scen.discard_time} s)")
            from hyq_cosim.cosim.controller import hyq_rcf
            hyq_rcf().check_params(scen.baseline)
            out = Path(args.out or f"runs/learn-{scen.name}-{args.algorithm}-{args.seed}")
            if (out / "checkpoint.pkl").exists():
                raise ValueError(f"--out {out} already holds a learning run; use --resume {out} or another --out")
            out.mkdir(parents=True, exist_ok=True)
            L = Learner(args, scen)
            (out / "config.json").write_text(json.dumps({"args": L.args, "scenario": scenario_dict(scen)},
                                                        indent=2, default=str))
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    runner = RolloutRunner(int(L.args["workers"]), L.args.get("scheduler"))
    try:
        print(f"learning {L.scenario.name} with {L.args['algorithm']} over {', '.join(L.groups)} "
              f"({int(L.free.sum())} variables), {L.args['workers']} worker(s); run directory {out}", file=sys.stderr)
        learn(L, out, runner, progress=lambda s: print(s, file=sys.stderr, flush=True))
        summary = finish(L, out, runner)
    finally:
        runner.close()
    print(json.dumps({k: summary[k] for k in ("scenario", "algorithm", "rollouts", "updates", "exploration_time_s",
                                              "wall_s", "baseline_cot", "learned_cot", "cot_improvement",
                                              "converged")}, indent=2, default=float))
    return 0


if __name__ == "__main__":
    # run through the imported module so the checkpoint pickles hyq_cosim.commands.learn.Learner
    from hyq_cosim.commands.learn import main as _main
    sys.exit(_main())

"""Does a committed learning still come out of the code? Rerun its first updates and compare every
rollout, bit for bit, with the committed log (issue 27).

A committed run directory keeps ``rollouts.prefix.jsonl`` (its first rollouts, :func:`first_updates`) in place
of the full ``rollouts.jsonl``, which ``python -m hyq_cosim.learn`` / ``study`` regenerate::

    from hyq_cosim.tuning.reproduce import rerun_prefix, differences
    rows = rerun_prefix("docs/study/learn/learn_cobblestones-0.5_...", rollouts=14, workers=2)
    differences(committed_rollouts(run_dir), rows)       # [] when the run reproduces
"""
from __future__ import annotations

import json
import math
import tempfile
from dataclasses import replace
from pathlib import Path

from hyq_cosim.cosim.scenario import scenario_from_dict
from hyq_cosim.tuning.evaluate import evaluate_rollout
from hyq_cosim.tuning.run import LearnConfig, LearningRun, _scored_rollout
from hyq_cosim.tuning.runner import RolloutRunner

PREFIX_FILE = "rollouts.prefix.jsonl"
VOLATILE = ("wall_s",)      # measured wall time: the only field of a rollout that may differ


def committed_rollouts(run_dir: str | Path) -> list[dict]:
    """The committed log of a run directory: the full ``rollouts.jsonl`` if present, else the prefix."""
    run_dir = Path(run_dir)
    for name in ("rollouts.jsonl", PREFIX_FILE):
        if (run_dir / name).exists():
            return [json.loads(line) for line in (run_dir / name).read_text().splitlines() if line.strip()]
    raise ValueError(f"{run_dir}: neither rollouts.jsonl nor {PREFIX_FILE}; not a learning run directory")


def first_updates(rows: list[dict]) -> int:
    """Rollouts up to update 1's policy evaluation (where issue 27's 1-ulp change appeared): the initial
    policy's evaluation, update 1's 8 explorations, its policy evaluation (3 + 8 + 3 on stochastic
    ground, 1 + 8 + 1 on flat)."""
    policy = sum(r["kind"] == "policy" and r["update"] == 0 for r in rows)
    return 2 * policy + 8


def write_prefix(run_dir: str | Path, rollouts: int | None = None) -> Path:
    """``rollouts.prefix.jsonl``: the first ``rollouts`` (default :func:`first_updates`) lines of the
    run's ``rollouts.jsonl``."""
    run_dir = Path(run_dir)
    lines = (run_dir / "rollouts.jsonl").read_text().splitlines(keepends=True)
    lines = lines[:rollouts or first_updates([json.loads(line) for line in lines if line.strip()])]
    path = run_dir / PREFIX_FILE
    path.write_text("".join(lines))
    return path


def run_config(run_dir: str | Path) -> tuple:
    """The scenario and :class:`LearnConfig` a run directory's ``config.json`` holds. A run from before the
    fall guard (its config has no ``reject_falls``) ran without guard and floor."""
    data = json.loads((Path(run_dir) / "config.json").read_text())
    cfg = {"reject_falls": False, "clearance_margin": 0.0, **data["config"]}
    cfg["groups"] = tuple(cfg["groups"])
    if cfg.get("nominal_speed_ratio") is not None:
        cfg["nominal_speed_ratio"] = tuple(cfg["nominal_speed_ratio"])
    return scenario_from_dict(data["scenario"]), LearnConfig(**cfg)


def rerun_prefix(run_dir: str | Path, rollouts: int, *, workers: int = 1, scheduler: str | None = None,
                 rollout=evaluate_rollout) -> list[dict]:
    """The run of ``run_dir``'s config.json again, stopped once ``rollouts`` rollouts are logged (an
    update's batch is never cut); its log, in a temporary directory that is removed."""
    if isinstance(rollouts, bool) or not isinstance(rollouts, int) or rollouts < 1:
        raise ValueError(f"rollouts = {rollouts!r}: need an integer of at least 1")
    scenario, config = run_config(run_dir)
    config = replace(config, max_rollouts=rollouts, max_time=None)
    with tempfile.TemporaryDirectory(prefix="hyq-rerun-") as tmp:
        run = LearningRun(scenario, config, Path(tmp))
        with RolloutRunner(_scored_rollout(run.config, rollout), workers, scheduler) as runner:
            run.run(runner)
        return [json.loads(line) for line in (Path(tmp) / "rollouts.jsonl").read_text().splitlines()]


def _same(a, b) -> bool:
    """Equal to the bit (floats by value; NaN equals NaN)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def differences(committed: list[dict], rerun: list[dict], limit: int = 5) -> list[str]:
    """Where the rerun's first ``len(committed)`` rollouts differ from the committed ones (field by field,
    floats compared exactly; wall time ignored); empty when they agree bit for bit."""
    out = []
    if len(rerun) < len(committed):
        out.append(f"the rerun logged {len(rerun)} rollouts, the committed prefix has {len(committed)}")
    for k, (a, b) in enumerate(zip(committed, rerun)):
        for key in sorted(set(a) | set(b)):
            if key in VOLATILE:
                continue
            va, vb = a.get(key), b.get(key)
            if isinstance(va, dict) and isinstance(vb, dict):
                bad = [f for f in sorted(set(va) | set(vb)) if not _same(va.get(f), vb.get(f))]
                if bad:
                    out.append(f"rollout {k} ({a.get('kind')}, update {a.get('update')}): {key}." + ", ".join(
                        f"{f} {va.get(f)!r} != {vb.get(f)!r}" for f in bad[:3]))
            elif not _same(va, vb):
                out.append(f"rollout {k} ({a.get('kind')}, update {a.get('update')}): {key} {va!r} != {vb!r}")
        if len(out) >= limit:
            break
    return out

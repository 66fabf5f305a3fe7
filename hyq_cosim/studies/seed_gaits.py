"""The seed's learned gaits (Table I of docs' METHOD: Heijmink et al. 2017) on their scenarios.

Each gait takes Table I's step frequency, height, length and duty factor; everything else (impedance,
trunk gains) is the scenario's baseline. Cobblestone scenarios run on several terrain seeds. Every run
is compared with the scenario's own baseline on the same terrain.
"""
from __future__ import annotations

from hyq_cosim.tuning.runner import RolloutRunner


# scenario: (step_frequency Hz, step_height m, step_length m, duty_factor)
TABLE_I = {
    "flat-0.2": (1.429, 0.073, 0.083, 0.55),
    "flat-0.5": (1.72, 0.066, 0.1752, 0.55),
    "flat-0.8": (1.783, 0.067, 0.268, 0.55),
    "cobblestones-0.3": (1.50, 0.077, 0.127, 0.55),
    "cobblestones-0.5": (1.63, 0.079, 0.181, 0.55),
}
KEYS = ("status", "mean_speed_mps", "speed_tracking_error", "cot_mech", "cot_hydraulic",
        "min_joint_limit_margin_rad", "max_roll_rad", "max_pitch_rad", "duration_s")


def table_i_params(scenario):
    from controllers.rcf import params_from_dict
    f, h, ls, d = TABLE_I[scenario.name]
    return params_from_dict({"step_frequency": f, "step_height": h, "step_length": ls, "duty_factor": d},
                            base=scenario.baseline)


def _one(name: str, which: str, seed: int | None) -> dict:
    from hyq_cosim.cosim.run import simulate
    from hyq_cosim.cosim.scenario import load_scenario
    s = load_scenario(name)
    params = table_i_params(s) if which == "table_i" else s.baseline
    summary = simulate(s, params=params, seed=seed).summary
    return {"scenario": name, "gait": which, "seed": s.model.terrain.seed if seed is None else seed,
            **{k: summary.get(k) for k in KEYS}}


def run_seed_gaits(seeds=(0, 1, 2, 3, 4), workers: int = 2, scenarios=tuple(TABLE_I)) -> list[dict]:
    """Table I's gait and the baseline on every scenario (cobblestones: every seed); one row per run."""
    jobs = []
    for name in scenarios:
        for seed in (seeds if name.startswith("cobblestones") else (None,)):
            for which in ("table_i", "baseline"):
                jobs.append((name, which, seed))
    with RolloutRunner(_one, workers) as runner:           # workers stopped on any exit
        return runner.run(jobs)

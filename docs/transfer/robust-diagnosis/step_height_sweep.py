"""Why robust flat-0.5 learning on nominal + robot-like + payload-5kg + ground-soft stalls (issue 22).

The flat-0.5 baseline with only its step height changed (8 cm down to 2.2 cm, the nominal-learned
policy's), run on each of the four plants on the learning's first terrain seed, every cost term kept.
Nominal learning's gain is almost all step height; this shows what each plant's cost does with it.

    python docs/transfer/robust-diagnosis/step_height_sweep.py OUT.jsonl     # about 1 min on 2 workers
"""
import json
import math
import sys

from controllers.rcf import Params
from hyq_cosim.cosim.scenario import load_scenario
from hyq_cosim.plants import load_plant
from hyq_cosim.tuning.evaluate import evaluate_rollout
from hyq_cosim.tuning.plant_rollouts import OnPlant
from hyq_cosim.tuning.runner import RolloutRunner

PLANTS = ("nominal", "robot-like", "payload-5kg", "ground-soft")
STEP_HEIGHTS = (0.08, 0.07, 0.06, 0.05, 0.04, 0.03, 0.022)
SEED = 1 * 1_000_003          # the learning's (seed 1) first rollout's terrain seed

if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python step_height_sweep.py OUT.jsonl")
    scenario = load_scenario("flat-0.5")
    plants = [load_plant(name) for name in PLANTS]
    jobs = []
    for height in STEP_HEIGHTS:
        params = scenario.baseline.copy()
        params[Params.index("step_height")] = height
        jobs += [(scenario, params, SEED, math.inf, plant) for plant in plants]
    with RolloutRunner(OnPlant(evaluate_rollout), workers=2) as runner:
        results = runner.run(jobs)
    with open(sys.argv[1], "w") as out:
        for (_, params, _, _, _), r in zip(jobs, results):
            out.write(json.dumps({"step_height": float(params[Params.index("step_height")]), "plant": r["plant"],
                                  **{k: r[k] for k in ("status", "cost", "terms", "cot_mech", "mean_speed_mps")}})
                      + "\n")

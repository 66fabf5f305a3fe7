"""The seed paper's numbers (Heijmink et al., Humanoids 2017), as the study reports put them beside ours.

Source: the paper's text (../shared/seed/) and its summary in ../shared/design/METHOD.md. Every value
here is the seed's; none is ours. Where the paper states a finding in words only, the entry is that
sentence (``claim``) and the study measures the quantity the sentence is about.
"""
from __future__ import annotations

# Table I, learned gait parameters (simulation)
TABLE_I = {
    "flat-0.2": {"step_frequency": 1.429, "step_height": 0.073, "step_length": 0.083, "duty_factor": 0.55},
    "flat-0.5": {"step_frequency": 1.72, "step_height": 0.066, "step_length": 0.1752, "duty_factor": 0.55},
    "flat-0.8": {"step_frequency": 1.783, "step_height": 0.067, "step_length": 0.268, "duty_factor": 0.55},
    "cobblestones-0.3": {"step_frequency": 1.50, "step_height": 0.077, "step_length": 0.127, "duty_factor": 0.55},
    "cobblestones-0.5": {"step_frequency": 1.63, "step_height": 0.079, "step_length": 0.181, "duty_factor": 0.55},
}

# Table II, CoT improvement over the hand-tuned baseline and learning time (exploration time at
# real-time factor 1) [fraction, minutes]
TABLE_II = {
    "flat-0.2": {"cot_improvement": 0.26, "learning_time_min": 6.0},
    "flat-0.5": {"cot_improvement": 0.12, "learning_time_min": 6.0},
    "flat-0.8": {"cot_improvement": 0.10, "learning_time_min": 9.0},
    "cobblestones-0.3": {"cot_improvement": 0.21, "learning_time_min": 10.0},
    "cobblestones-0.5": {"cot_improvement": 0.14, "learning_time_min": 8.0},
}

SCENARIOS = tuple(TABLE_I)

# Sec. IV-C, Fig. 6 (flat, 0.5 m/s): share of the CoT improvement by group
ABLATION = {"gait+trunk_share": (0.68, 0.75), "impedance_share": (0.24, 0.31),
            "claim": "68 % to 75 % of the energy efficiency improvement comes from learning the gait parameters "
                     "and the controller gains, with 24 % to 31 % coming from the variable impedance strategy"}

# Sec. IV-C: full-cycle impedance vs swing (with TD and LO) only
# swing_share_max: the sentence's "over 80 % of the overall improvement" is of the full cycle's, which
# learns the swing too, so swing alone reaches at most all of it
FULL_CYCLE = {"time_ratio": 2.0, "swing_share_min": 0.80, "swing_share_max": 1.0,
              "claim": "learning the full cycle leads up to a doubling of the computation time; over 80 % of the "
                       "overall energy efficiency improvement can be achieved just by learning the impedance "
                       "during the swing phase including TD and LO"}

# Sec. IV-C, Figs. 7-8 (flat, 0.5 m/s, 10 learnings each)
REPEATS = {"n": 10,
           "claim_baseline": "the cost converges on average slower than in Fig. 2, but those results fall within "
                             "the observed variance",
           "claim_random": "the evolution of the cost is much slower (than from the hand-tuned start)"}

# Sec. IV-C: Gait Sensitivity Norm (lower is better disturbance rejection). "Performance" read as 1/GSN.
GSN = {"rough_vs_flat_gain": 0.15, "learned_vs_baseline_gain_rough_0.3": 0.12,
       "claim_terrain": "a 15 % higher performance in the rough terrain, independent of the forward velocity",
       "claim_speed": "the hand-tuned parameters show an optimum at 0.5 m/s on rough terrain (where they slightly "
                      "outperform the learned values); at 0.3 m/s the learned values outperform them by 12 %; "
                      "the learned parameters show a similar performance in each terrain, independent of speed"}

# Table III (flat, 0.2 m/s), simulation columns. The text extraction of the paper merges the labels of
# the "Std RCF (Hw)" and "Learned (Sim)" rows and keeps one row of numbers for the two, so which row
# those numbers belong to cannot be told: only the unambiguous "Std RCF (Sim)" row is used here.
TABLE_III = {
    "baseline_sim": {"r_s": 0.013, "r_e": 0.09, "r_tau": 0.017, "r_lim": 0.0, "r_ft": 0.0, "phi_tm": 0.00},
    "learned_sim": None,
    "cot_improvement_sim": 0.26, "cot_improvement_hw": 0.38,
    "note": "the Learned (Sim) row is not legible in the text of the paper available here",
}
TERMS = ("r_s", "r_e", "r_tau", "r_lim", "r_ft", "phi_tm")

# Fig. 9 (hardware): after learning "a similar mean tracking performance, but with a reduced variance
# (particularly in the velocity tracking behaviour)"
FIG_9 = {"claim": "similar mean tracking, reduced variance (particularly of the velocity tracking), lower CoT"}

# A difference larger than this fraction of the seed's value needs a physical explanation in the report
EXPLAIN_ABOVE = 0.30

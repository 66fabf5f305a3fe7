"""Learning (not yet implemented): PI2 and relatives (PI2-CMA, CMA-ES), the policy parametrisation and the
seed paper's cost function. Free of Exudyn and FMI: a rollout is a function params -> result."""

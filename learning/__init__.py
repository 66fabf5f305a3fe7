"""Learning: PI² and PI²-CMA (``pi2``), the seed paper's rollout cost with early abort (``cost``), and
CMA-ES through the ``cma`` package (``cmaes``) as a baseline.

Free of Exudyn and FMI: the optimiser sees a rollout only as parameters -> cost, so it is tested on
analytic costs in milliseconds. Still to come (issue 6): the policy parametrisation of the RCF's learning
variables and ``python -m hyq_cosim.learn``.
"""

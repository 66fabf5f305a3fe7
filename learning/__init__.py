"""Learning: PI² and PI²-CMA (``pi2``), CMA-ES through the ``cma`` package (``cmaes``), the seed paper's
rollout cost with early abort (``cost``), the convergence test (``convergence``), optimiser state as
plain data (``state``) and a cheap noisy analytic benchmark (``benchmark``).

Free of Exudyn and FMI: the optimiser sees a rollout only as parameters -> cost, so it is tested on
analytic costs in milliseconds. Every optimiser speaks the same protocol: ``ask()`` returns a
:class:`~learning.pi2.Batch` of parameter vectors (new samples, then elites to re-evaluate), ``tell(batch,
costs)`` takes their costs in the batch's order, ``record_policy_cost`` / ``converged`` follow the
learning curve, and ``state_dict()`` / ``from_state()`` checkpoint it as JSON-ready plain data.
Learning under terrain noise: learning/NOISE.md.
"""

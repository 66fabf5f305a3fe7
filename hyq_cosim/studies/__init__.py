"""Studies: many runs and learnings with one report (gait maps, the contact estimator against the
simulator, the seed's study, actuator fidelity).

A study is a list of :class:`~hyq_cosim.studies.jobs.Job` s; :func:`~hyq_cosim.studies.jobs.run_jobs`
runs them in parallel (process pool or Dask), records each result as it arrives and, resumed, runs only
what is missing. Library code: no printing, no global state; the commands in :mod:`hyq_cosim.commands`
wrap them.
"""

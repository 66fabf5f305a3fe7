"""Studies: many runs and learnings with one report (the seed's study, actuator fidelity, gait maps).

A study is a list of :class:`~hyq_cosim.studies.jobs.Job` s; :func:`~hyq_cosim.studies.jobs.run_jobs`
runs them in parallel (process pool or Dask), records each result as it arrives and, resumed, runs only
what is missing.
"""

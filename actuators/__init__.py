"""Actuators: the port contract, FMU loading, actuator sets and their native fast path.

- ``contract``: the roles (joint_controller, valve, cylinder, vane, ideal_actuator) and their ports;
  port maps for third-party FMUs.
- ``fmu``: read, validate and extract an FMU once (fmpy), instantiate many; raw function pointers.
- ``linkage``: HyQ's HFE/KFE cylinder linkage.
- ``sets``: actuator sets from TOML (shipped: hydraulic, ideal), all 12 joints stepped by one call of
  ``native/chain.c``.
- ``bandwidth`` and ``bench``: torque-tracking study and cost benchmark of an actuator set for joints
  given as data (run for HyQ by ``python -m hyq_cosim.bandwidth`` and ``python -m hyq_cosim.bench``).
"""

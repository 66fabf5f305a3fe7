"""hyq-cosim: the HyQ quadruped co-simulated in Exudyn with FMU actuators and a CasADi controller.

This package is the integration layer: the robot description (``description``, the URDF), terrains
(``terrain``), the Exudyn multibody model (``model``), configuration (``config``) and the command-line
entry points ``python -m hyq_cosim.simulate`` and ``python -m hyq_cosim.bench``.
"""
__version__ = "0.1.0"

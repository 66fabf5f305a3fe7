"""A first-order servovalve written with pythonfmu (an independent FMI 2.0 Co-Simulation exporter).

Export it with ``python -m pythonfmu build -f lagvalve_py.py`` (or ``actuators.third_party.export_example``).
Its variables have their own names (cmd, spool, T) and no units: ``portmap.toml`` maps them onto the
valve role. The law is the built-in ``servovalve_first_order``'s: T dxv/dt = sat(cmd) - xv, solved
exactly for a command held over the step.
"""
import math

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class lagvalve_py(Fmi2Slave):
    author = "hyq-cosim example"
    description = "First-order servovalve (pythonfmu): spool position lags the saturated command"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.T = 6.366e-4          # spool time constant [s], 1/(2 pi 250 Hz)
        self.cmd = 0.0             # valve command, normalised -1..1
        self.spool = 0.0           # spool position, normalised -1..1
        self.register_variable(Real("T", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                                    description="spool time constant [s]"))
        self.register_variable(Real("cmd", causality=Fmi2Causality.input, description="valve command -1..1"))
        self.register_variable(Real("spool", causality=Fmi2Causality.output, description="spool position -1..1"))

    def do_step(self, current_time, step_size):
        if not self.T > 0:
            raise ValueError(f"T = {self.T} s: the spool time constant must be > 0")
        target = max(-1.0, min(1.0, self.cmd))
        self.spool += (1.0 - math.exp(-step_size / self.T)) * (target - self.spool)
        return True

"""hyq-cosim: the HyQ quadruped co-simulated in Exudyn with FMU actuators and a CasADi controller.

The library API (the commands ``python -m hyq_cosim.NAME`` are thin wrappers over it)::

    import hyq_cosim
    scenario = hyq_cosim.load_scenario("flat-0.5")
    result = hyq_cosim.simulate(scenario, duration=3.0)           # -> SimulationResult
    run = hyq_cosim.learn(scenario, max_rollouts=40, out="runs/x")  # -> LearnResult
    run = hyq_cosim.resume("runs/x")
    trial = hyq_cosim.rehearse(scenario, params=run.params, duration=4.0)   # through CAN, simulated boards
    report = hyq_cosim.transfer("runs/x", plants=["payload-5kg"], out="runs/t")   # on robots that are not the model
    lib = hyq_cosim.PolicyLibrary.load("runs/library.json")      # python -m hyq_cosim.library build
    params = lib.policy(0.35, "flat")                             # joined between its learned speeds

Sub-packages: ``robot`` (URDF, description, the robot spec), ``multibody`` (the Exudyn model, contact
kernel, terrain), ``cosim`` (master, scenarios, runs, metrics), ``tuning`` (learning runs), ``trials``
(CAN trials and rehearsals), ``figures``, ``commands``. See docs/api.md.
"""
import sys as _sys
import types as _types

from controllers.rcf import Params

from hyq_cosim.calibration import CalibrationResult, calibrate
from hyq_cosim.cosim.master import CoSimulation
from hyq_cosim.cosim.run import SimulationResult, simulate
from hyq_cosim.cosim.scenario import Scenario, available_scenarios, load_params, load_scenario, write_params
from hyq_cosim.robot.description import load_hyq
from hyq_cosim.robot.spec import FailureCriteria, RunStatus
from hyq_cosim.studies.transfer import TransferResult, transfer
from hyq_cosim.trials.online import OnlineConfig, OnlineResult, learn_on_robot
from hyq_cosim.trials.trial import TrialResult, rehearse, trial
from hyq_cosim.tuning.entry import learn
from hyq_cosim.tuning.library import PolicyLibrary, build_library
from hyq_cosim.tuning.run import CheckpointError, LearnResult, evaluate_on_terrains, resume

__version__ = "0.2.0"
__all__ = ["CoSimulation", "SimulationResult", "simulate", "Scenario", "available_scenarios", "load_params",
           "load_scenario", "write_params", "load_hyq", "FailureCriteria", "RunStatus", "CheckpointError",
           "Params", "LearnResult", "learn", "resume", "evaluate_on_terrains", "TrialResult", "rehearse", "trial",
           "TransferResult", "transfer", "CalibrationResult", "calibrate", "OnlineConfig", "OnlineResult",
           "learn_on_robot", "PolicyLibrary", "build_library"]


class _Package(_types.ModuleType):
    """The package, guarding its API functions against their commands' modules of the same name.

    ``import hyq_cosim.transfer`` (the command's module: by a script, a test, a documentation tool) makes the
    import system set the module as the package's attribute ``transfer``, which would replace the library
    function ``hyq_cosim.transfer`` for the rest of the process; the same for ``simulate``, ``learn`` and
    ``trial``. The module stays reachable as ``sys.modules["hyq_cosim.transfer"]``."""

    def __setattr__(self, name, value):
        if isinstance(value, _types.ModuleType) and isinstance(self.__dict__.get(name), _types.FunctionType):
            return
        super().__setattr__(name, value)


_sys.modules[__name__].__class__ = _Package

"""``hyq_cosim.learn``: a learning in simulation (:func:`hyq_cosim.tuning.run.learn`) or, with ``robot=``, on
the robot or its rehearsal (:func:`hyq_cosim.trials.online.learn_on_robot`). Kept apart from both so that
neither imports the other through it."""
from __future__ import annotations

import functools
import inspect

from hyq_cosim.tuning import run as _run

# what an on-robot learning takes from learn()'s arguments; every other one it would ignore is refused
_PASSED_ON = ("workers", "out", "progress")


@functools.wraps(_run.learn)
def learn(scenario="flat-0.5", *, robot=None, plant=None, start="simulation", online=None, **options):
    if robot is None:
        if plant is not None:
            raise ValueError("plant: a learning in simulation takes plants=[...] (robust learning); plant= is the "
                             "rehearsed robot of an on-robot learning (robot=\"rehearse\")")
        return _run.learn(scenario, **options)
    from hyq_cosim.trials.online import OnlineConfig, learn_on_robot
    defaults = {name: p.default for name, p in inspect.signature(_run.learn).parameters.items()}
    unknown = [name for name in options if name not in defaults]
    if unknown:
        raise TypeError(f"learn() got unexpected keyword arguments {', '.join(unknown)}")
    taken = _PASSED_ON + (("seed", "groups") if online is None else ())
    ignored = [name for name in defaults if name in options and name not in taken          # in signature order
               and not (options[name] is defaults[name] or options[name] == defaults[name])]
    if ignored:
        raise ValueError(f"robot={robot!r}: {', '.join(ignored)} do not apply to a learning on the robot; give "
                         "its settings as online=OnlineConfig(...) (docs/online.md)")
    config = online or OnlineConfig(seed=options.get("seed", 1),
                                    groups=tuple(options.get("groups", defaults["groups"])))
    return learn_on_robot(scenario, robot=robot, plant=plant, start=start, out=options.get("out"),
                          workers=options.get("workers"), config=config, progress=options.get("progress", True))


# help() and inspect show the simulation learning's parameters and these four (functools.wraps alone
# would show only the former)
_ROBOT_PARAMETERS = [inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=default)
                     for name, default in (("robot", None), ("plant", None), ("start", "simulation"), ("online", None))]
_signature = inspect.signature(_run.learn)
learn.__signature__ = _signature.replace(parameters=[*_signature.parameters.values(), *_ROBOT_PARAMETERS],
                                         return_annotation=inspect.Signature.empty)
learn.__doc__ = (_run.learn.__doc__ or "") + """
    ``robot``: learn on the robot instead (a bus config TOML) or in its rehearsal (``"rehearse"``, on
    ``plant``), from ``start`` (``"simulation"``, ``"baseline"``, a run directory or params file), with
    ``online`` an :class:`~hyq_cosim.trials.online.OnlineConfig`; returns an
    :class:`~hyq_cosim.trials.online.OnlineResult` (:func:`hyq_cosim.trials.online.learn_on_robot`).
"""

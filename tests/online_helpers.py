"""Shared by the on-robot learning tests (tests/test_online*.py): short rehearsed learnings."""
from __future__ import annotations

import numpy as np

from hyq_cosim.trials.online import OnlineConfig, learn_on_robot

# short rollouts (1 discarded and 2 scored gait cycles, ~1.8 s) so a test sees several policy changes
SHORT = dict(discard_cycles=1, scored_cycles=2, warmup_cycles=2, heldout_terrains=0, envelope_plants=())


def telemetry(path):
    a = np.genfromtxt(path, delimiter=",", names=True)
    return a["t"], np.stack([a[f"foot_des{k}"] for k in range(12)], 1)


def learn_short(out, budget, **kw):
    options = {**SHORT, **kw.pop("config", {})}
    return learn_on_robot("flat-0.5", robot="rehearse", start="baseline", out=out, progress=False,
                          config=OnlineConfig(max_robot_time=budget, **options), **kw)

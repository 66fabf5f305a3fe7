"""The terrain class of a co-simulated run, cycle by cycle, from the kind of signals the robot measures,
not from the terrain's geometry (:class:`controllers.terrain.TerrainClassifier`).

From the recording it takes the signals the controller measures: the feet in the trunk frame (the joint
angles through the legs' kinematics), roll and pitch, and the controller's stance flags. The recording
holds the simulated robot's true state, not what its sensors report: under a plant with sensing errors
(docs/plants.md) the angles here are the true ones. The rehearsed command trot
(:mod:`hyq_cosim.trials.command`) classifies from the bus data instead: the boards' joint angles and the
IMU's roll and pitch, errors included.
"""
from __future__ import annotations

import math

import numpy as np

from controllers.terrain import TerrainClassifier


def terrain_labels(rec, step_frequency: float, *, classifier: TerrainClassifier | None = None,
                   start: float = 0.0) -> list[dict]:
    """The classifier's label at the end of every gait cycle from ``start`` [s] on (cycles of
    1 / ``step_frequency``): per cycle ``t``, ``label`` (None until its window is full) and ``spread`` [m]."""
    if not (isinstance(step_frequency, (int, float)) and step_frequency > 0):
        raise ValueError(f"step_frequency = {step_frequency!r} Hz must be positive")
    clf = classifier or TerrainClassifier()
    t, stance, feet, base = rec["t"], rec["stance"] > 0.5, rec["feet_base"], rec["base"]
    period = 1.0 / step_frequency
    next_end = start + period
    out = []
    for k in range(len(t)):
        # base: x, y, z, yaw, pitch, roll (ZYX): the trunk's true attitude
        clf.update(float(t[k]), stance[k], feet[k], float(base[k, 5]), float(base[k, 4]))
        if t[k] >= next_end - 1e-9:
            out.append({"t": float(t[k]), "label": clf.label, "spread": clf.spread})
            next_end += period
    return out


def share_labelled(labels: list[dict], terrain: str) -> float:
    """The share of the labelled cycles (window full) that say ``terrain``; NaN when none is labelled."""
    given = [c["label"] for c in labels if c["label"] is not None]
    return sum(x == terrain for x in given) / len(given) if given else math.nan

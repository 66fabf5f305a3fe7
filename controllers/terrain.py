"""The terrain class from what the robot measures (issue 25): the spread of its footholds' heights.

In a trot the two feet of a diagonal pair (LF/RH, RF/LH) land within about 0.1 s of each other. Once
the later one has landed, both stand on the ground, and their height difference in the gravity-aligned
trunk frame is the ground's height difference between the two footholds: the trunk's height and tilt
cancel. The inputs are the robot's own:
- the feet in the trunk frame, from the joint encoders through the legs' kinematics;
- the IMU's roll and pitch;
- the controller's stance flags.
Nothing comes from the simulator's terrain.

Measured in the co-simulation (baseline trots, 8 s, RMS over the whole run; ``tests/test_terrain_class.py``):
- flat ground: 0.1–0.4 mm (flat-0.5, flat-0.8);
- the seed's cobblestones (stones uniform in 0–3 cm; two footholds' difference 12 mm RMS expected): 9–15 mm.

The class is the RMS over the last ``window`` touchdowns against ``threshold``. Over a window of 8 the
stones read 4.4–16 mm, so the 4 mm threshold is nearer the stones' low end than flat ground's 0.4 mm: it
leaves room for the IMU's noise, which enters as tilt times the pairs' 0.9 m spacing. A slope reads as
rough ground (5 degrees: about 6 cm per pair): the classes are flat and cobblestones, not inclines.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

DIAGONAL_PAIRS = ((0, 3), (1, 2))        # LF-RH, RF-LH: the legs of a trot that land together
TERRAIN_CLASSES = ("flat", "cobblestones")


def gravity_aligned(feet_base: np.ndarray, roll: float, pitch: float) -> np.ndarray:
    """Foot positions (4 x 3, trunk frame) in the trunk's gravity-aligned frame: R_y(pitch) R_x(roll) p
    (the ZYX Euler angles without the yaw, which does not change heights)."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    R = np.array([[cp, sp * sr, sp * cr], [0.0, cr, -sr], [-sp, cp * sr, cp * cr]])
    return np.asarray(feet_base, float) @ R.T


class TerrainClassifier:
    """Streams the robot's signals tick by tick; :attr:`label` is the terrain class once ``window``
    touchdowns have been measured (None before)."""

    def __init__(self, threshold: float = 0.004, window: int = 8, settle: float = 0.04):
        if not threshold > 0:
            raise ValueError(f"threshold = {threshold!r} m must be positive")
        if isinstance(window, bool) or not isinstance(window, int) or window < 1:
            raise ValueError(f"window = {window!r}: need an integer number of touchdowns >= 1")
        if not settle >= 0:
            raise ValueError(f"settle = {settle!r} s must be >= 0")
        self.threshold, self.window, self.settle = float(threshold), window, float(settle)
        self.differences: deque[float] = deque(maxlen=window)
        self._was_stance = np.zeros(4, bool)
        self._pending: list[tuple[float, int]] = []       # (time due, pair index)

    def update(self, t: float, stance, feet_base, roll: float, pitch: float) -> str | None:
        """One tick: the stance flags (4), the feet in the trunk frame (4 x 3, or a callable giving them:
        asked only on the ticks a measurement is due), the IMU's roll and pitch."""
        stance = np.asarray(stance, bool)
        for i, (a, b) in enumerate(DIAGONAL_PAIRS):
            landed = (stance[a] and not self._was_stance[a]) or (stance[b] and not self._was_stance[b])
            if landed:       # the pair's later foot (36-100 ms after the first, measured) sets the time
                self._pending = [(td, p) for td, p in self._pending if p != i] + [(t + self.settle, i)]
        self._was_stance = stance.copy()
        due = [(td, i) for td, i in self._pending if t >= td - 1e-12]
        if due:
            z = gravity_aligned(feet_base() if callable(feet_base) else feet_base, roll, pitch)[:, 2]
            for td, i in due:
                a, b = DIAGONAL_PAIRS[i]
                if stance[a] and stance[b]:               # both on the ground: their heights are the ground's
                    self.differences.append(float(z[a] - z[b]))
            self._pending = [p for p in self._pending if p not in due]
        return self.label

    @property
    def spread(self) -> float:
        """RMS of the last ``window`` foothold height differences [m] (NaN before the first)."""
        if not self.differences:
            return math.nan
        d = np.array(self.differences)
        return float(np.sqrt(np.mean(d * d)))

    @property
    def label(self) -> str | None:
        if len(self.differences) < self.window:
            return None
        return TERRAIN_CLASSES[1] if self.spread > self.threshold else TERRAIN_CLASSES[0]

"""The controller's input and memory layouts, defined once.

Everything that fills or reads the RCF's vectors (the co-simulation master, the trial over CAN, the
controller FMU's variables and its C code, the tests) takes the sizes and slices from here:

- :data:`STATE`: what the robot's sensors give the controller on every tick (the IMU's roll, pitch and
  angular velocity; the joint boards' angles, velocities and load-cell torques);
- :data:`MEMORY`: what the reactive logic remembers from one tick to the next. The RCF stays a pure
  function: ``memory`` is an input, ``memory_next`` an output the caller feeds back on the next tick
  (the FMU keeps it as internal state). :func:`initial_memory` is the robot standing on four feet.

``STATE.joint_angles`` is a ``slice``; ``STATE.size`` the vector's length; ``STATE.fields`` the names.
"""
from __future__ import annotations

import numpy as np

N_LEGS = 4
N_JOINTS = 12


class Layout:
    """Named, contiguous blocks of one flat vector."""

    def __init__(self, name: str, blocks: tuple[tuple[str, int, str], ...]):
        self.name = name
        self.blocks = blocks
        self._slices, start = {}, 0
        for field, size, _ in blocks:
            if field in self._slices or not size >= 1:
                raise ValueError(f"layout {name}: block {field!r} repeated or of size {size}")
            self._slices[field] = slice(start, start + size)
            start += size
        self.size = start

    @property
    def fields(self) -> tuple[str, ...]:
        return tuple(self._slices)

    def __getattr__(self, field: str) -> slice:
        slices = self.__dict__.get("_slices", {})
        if field in slices:
            return slices[field]
        raise AttributeError(f"layout {self.__dict__.get('name')!r} has no block {field!r}; "
                             f"it has {', '.join(slices)}")

    def describe(self) -> str:
        """One line per block: name[size] (unit), for docs and FMU variable descriptions."""
        return ", ".join(f"{f}[{s}] ({u})" if s > 1 else f"{f} ({u})" for f, s, u in self.blocks)


STATE = Layout("state", (
    ("roll", 1, "rad"),
    ("pitch", 1, "rad"),
    ("angular_velocity", 3, "rad/s, base frame"),
    ("joint_angles", N_JOINTS, "rad"),
    ("joint_velocities", N_JOINTS, "rad/s"),
    ("joint_torques", N_JOINTS, "N m, measured by the boards' load cells"),
))

MEMORY = Layout("memory", (
    ("stance_mode", N_LEGS, "1 stance, 0 swing"),
    ("contact", N_LEGS, "1 contact detected (the hysteresis' state)"),
    ("touchdown_phase", N_LEGS, "gait phase of the last touch-down"),
    ("offset_x", N_LEGS, "m, stance foot x minus the nominal stance path, latched at touch-down"),
    ("offset_z", N_LEGS, "m, stance foot height above the nominal foot, latched at touch-down"),
    ("previous_joint_velocities", N_JOINTS, "rad/s, for the joint accelerations"),
    ("previous_time", 1, "s, of the previous tick (< 0: none yet)"),
))


def initial_memory(phase_offsets) -> np.ndarray:
    """Standing on four feet: every foot in stance and in contact, loaded (its touch-down half a cycle
    ago), no offsets, no previous tick."""
    m = np.zeros(MEMORY.size)
    m[MEMORY.stance_mode] = 1.0
    m[MEMORY.contact] = 1.0
    m[MEMORY.touchdown_phase] = np.mod(np.asarray(phase_offsets, float) - 0.5, 1.0)
    m[MEMORY.previous_time] = -1.0
    return m


def c_header(prefix: str = "RCF") -> str:
    """``#define``s of every block's offset and size (the FMU's C code takes its sizes from here)."""
    lines = ["/* generated from controllers/layout.py: do not edit */"]
    for layout in (STATE, MEMORY):
        up = layout.name.upper()
        lines.append(f"#define {prefix}_{up}_SIZE {layout.size}")
        for field in layout.fields:
            s = getattr(layout, field)
            lines.append(f"#define {prefix}_{up}_{field.upper()} {s.start}")
    return "\n".join(lines) + "\n"

"""FMU sources (C, modelDescription.xml), one folder per model, and their build.

So far this package holds ``cbuild``: compilation of C sources into a shared library cached by a hash of
sources, flags and compiler (used by the native helpers). The hydraulic FMUs (servovalves, cylinder,
vane motor, joint controller, ideal actuator) will live here, one folder each.
"""

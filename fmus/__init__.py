"""The FMU library: hydraulic actuator models as FMI 3.0 Co-Simulation FMUs, built on first use.

One folder per model (``model.c`` with its equations, ``variables.toml`` with its variables); the FMI
functions are written once in ``common/fmi3_cs.c`` and the shared hydraulics in ``common/hydraulics.h``.
``registry`` generates each model description and builds cached ``.fmu`` files for any array size;
``cbuild`` compiles C into a cache keyed by sources, flags and compiler. ``python -m fmus build|list|validate``.
"""

"""Third-party FMUs: the shipped example of an actuator set whose valve comes from another tool.

``actuators/examples/pythonfmu_valve/`` holds a valve written for pythonfmu (an independent FMI 2.0
Co-Simulation exporter), its port map and an actuator set that uses it. :func:`export_example` copies
the folder to a directory of yours and exports the FMU there, so the set can be loaded from it::

    from actuators.third_party import export_example
    set_file = export_example("my_valve_study")          # my_valve_study/set.toml, lagvalve_py.fmu, ...
    with ActuatorSet(set_file, joints) as actuators: ...

docs/actuators.md walks through bringing your own FMU the same way.
"""
from __future__ import annotations

import logging
import shutil
import subprocess
import sys
from pathlib import Path

log = logging.getLogger(__name__)
EXAMPLE = Path(__file__).parent / "examples" / "pythonfmu_valve"


class ExportError(RuntimeError):
    """The exporter is missing or failed; the message says what to install or what it printed."""


def export_pythonfmu(script: str | Path, out_dir: str | Path) -> Path:
    """Export a pythonfmu slave script as an FMU into ``out_dir``; returns the ``.fmu`` path."""
    script, out_dir = Path(script), Path(out_dir)
    try:
        import pythonfmu  # noqa: F401
    except ImportError:
        raise ExportError("pythonfmu is not installed: pip install pythonfmu "
                          "(or pip install 'hyq-cosim[test]')") from None
    out_dir.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "pythonfmu", "build", "-f", str(script), "-d", str(out_dir)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    fmu = out_dir / f"{script.stem}.fmu"
    if proc.returncode != 0 or not fmu.exists():
        raise ExportError(f"pythonfmu could not export {script}:\n$ {' '.join(cmd)}\n{proc.stdout}{proc.stderr}")
    log.info("exported %s with pythonfmu to %s", script.name, fmu)
    return fmu


def export_example(dest: str | Path) -> Path:
    """Copy the pythonfmu valve example into ``dest`` (created), export its FMU there and return the
    path of its actuator set (``dest/set.toml``)."""
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("lagvalve_py.py", "portmap.toml", "set.toml"):
        shutil.copy(EXAMPLE / name, dest / name)
    export_pythonfmu(dest / "lagvalve_py.py", dest)
    return dest / "set.toml"

"""The gait map: a grid of short runs over duty factor x step frequency (and optionally step height).

Every cell runs the scenario with its baseline, only the gait changed: duty factor D, step frequency f
(and step height), and the step length that keeps the scenario's nominal speed,
``Ls = k v D / f`` with ``k`` the baseline's own ratio ``Ls_b f_b / (D_b v)`` (1 for the shipped
baselines). A cell whose step the legs cannot reach within their joint ranges, or whose step length
is outside the admissible region, is ``unreachable`` and not run.

Failures of a run cell (any of them makes the cell fail):
- ``fall``: the run did not end "ok" (fell, or a component error);
- ``joint_limit``: a joint went past its range by more than the robot spec's margin
  (:class:`~hyq_cosim.robot.spec.FailureCriteria`, the one failure criterion of every run);
- ``damage``: another failure of that criterion (a flipped knee, a slipping foot); ``error``: a component failed;
- ``speed``: the mean speed misses the desired one by more than :data:`SPEED_TOLERANCE`.

Cells run in parallel in a process pool that is always shut down (also on an exception or Ctrl-C:
workers ignore SIGINT, the parent cancels what has not started and waits for the running cells).
"""
from __future__ import annotations

import csv
import logging
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from controllers.rcf import ParameterError, params_from_dict, params_to_dict

from hyq_cosim.robot.spec import FailureCriteria
from hyq_cosim.tuning.runner import RolloutRunner

log = logging.getLogger(__name__)

SPEED_TOLERANCE = 0.15            # |1 - v / v*| above this: the cell fails on speed
FAILURES = ("fall", "joint_limit", "damage", "error", "speed")


@dataclass(frozen=True)
class GaitMapSpec:
    scenario: str
    duty_factors: tuple[float, ...] = tuple(np.round(np.arange(0.50, 0.801, 0.05), 3))
    step_frequencies: tuple[float, ...] = tuple(np.round(np.arange(1.2, 2.401, 0.2), 3))
    step_heights: tuple[float | None, ...] = (None,)      # None: the baseline's
    duration: float = 5.0
    discard_time: float | None = None                    # None: the scenario's, capped at duration / 2
    terrain_seed: int | None = None

    def __post_init__(self):
        for name in ("duty_factors", "step_frequencies", "step_heights"):
            if len(getattr(self, name)) == 0:
                raise ValueError(f"gait map: {name} is empty; give at least one value")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"gait map: duration = {self.duration} must be > 0 s")


@dataclass
class Cell:
    duty_factor: float
    step_frequency: float
    step_height: float
    step_length: float
    status: str = "not run"           # "unreachable", or the run's status
    failures: tuple[str, ...] = ()
    mean_speed_mps: float = math.nan
    speed_error: float = math.nan
    cot_mech: float = math.nan
    cot_hydraulic: float = math.nan
    min_joint_limit_margin_rad: float = math.nan
    max_roll_rad: float = math.nan
    max_pitch_rad: float = math.nan
    duration_s: float = math.nan
    wall_s: float = math.nan
    note: str = ""

    @property
    def reachable(self) -> bool:
        return self.status != "unreachable"

    @property
    def failed(self) -> bool:
        return bool(self.failures)


def cell_params(scenario, duty: float, freq: float, height: float | None) -> np.ndarray:
    """The baseline with only the gait changed (step length keeping the nominal speed)."""
    base = params_to_dict(scenario.baseline)
    ratio = base["step_length"] * base["step_frequency"] / (base["duty_factor"] * scenario.desired_speed)
    gait = {"duty_factor": duty, "step_frequency": freq, "step_length": ratio * scenario.desired_speed * duty / freq}
    if height is not None:
        gait["step_height"] = height
    return params_from_dict(gait, base=scenario.baseline)


def classify(summary: dict) -> tuple[str, ...]:
    failures = []
    status = summary["status"]
    if status == "fell":
        failures.append("fall")
    elif status == "failed":
        failures.append("joint_limit" if "past its range" in summary.get("cause", "") else "damage")
    elif status != "ok":
        failures.append("error")
    # the run checks at 250 Hz; the recording's 1 kHz minimum also catches a shorter excursion
    margin = FailureCriteria().joint_range_margin
    if "joint_limit" not in failures and not summary.get("min_joint_limit_margin_rad", math.nan) >= -margin:
        failures.append("joint_limit")
    if not summary.get("speed_tracking_error", math.nan) <= SPEED_TOLERANCE:
        failures.append("speed")
    return tuple(failures)


def _run_cell(scenario_name: str, params, duration: float, discard: float | None, seed: int | None) -> dict:
    from dataclasses import replace

    from hyq_cosim.cosim.run import simulate
    from hyq_cosim.cosim.scenario import load_scenario

    try:
        s = load_scenario(scenario_name).with_overrides(duration=duration, params=params, seed=seed)
        s = replace(s, discard_time=min(s.discard_time, duration / 2) if discard is None else discard)
        return simulate(s).summary
    except Exception as exc:          # a cell that cannot run is a failed cell, not a lost map
        return {"status": "error", "cause": f"{type(exc).__name__}: {exc}"}


def plan(spec: GaitMapSpec) -> list[Cell]:
    """All cells of the grid, the unreachable ones marked (nothing is run)."""
    from hyq_cosim.cosim.controller import hyq_rcf
    from hyq_cosim.cosim.scenario import load_scenario

    scenario = load_scenario(spec.scenario)
    rcf = hyq_rcf()
    cells = []
    for h in spec.step_heights:
        for d in spec.duty_factors:
            for f in spec.step_frequencies:
                p = cell_params(scenario, float(d), float(f), h)
                named = params_to_dict(p)
                cell = Cell(float(d), float(f), named["step_height"], named["step_length"])
                try:
                    rcf.check_params(p)
                except ParameterError as exc:
                    cell.status, cell.note = "unreachable", str(exc)
                cells.append(cell)
    return cells


def run_gait_map(spec: GaitMapSpec, workers: int = 2, progress=None) -> list[Cell]:
    """Run every reachable cell (``workers`` processes); ``progress(done, total, cell)`` after each."""
    from hyq_cosim.cosim.scenario import load_scenario

    scenario = load_scenario(spec.scenario)
    cells = plan(spec)
    todo = [c for c in cells if c.reachable]
    if not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"workers = {workers!r} must be an integer >= 1")
    jobs = [(spec.scenario, cell_params(scenario, c.duty_factor, c.step_frequency, c.step_height), spec.duration,
             spec.discard_time, spec.terrain_seed) for c in todo]
    with RolloutRunner(_run_cell, workers) as runner:      # workers stopped on any exit
        for done_count, (k, s) in enumerate(runner.as_completed(jobs), 1):
            c = todo[k]
            _fill(c, s)
            if s["status"] == "error":
                log.warning("cell D=%g f=%g failed to run: %s", c.duty_factor, c.step_frequency, s["cause"])
                c.note = s["cause"]
            if progress is not None:
                progress(done_count, len(todo), c)
    return cells


FAILURE_WORDS = {"fall": "fell", "joint_limit": "a joint past its range", "damage": "damage", "error": "did not run",
                 "speed": f"speed error over {100 * SPEED_TOLERANCE:.0f} %"}


def describe_cell(c: Cell) -> str:
    """One line for a finished cell: which cell, its run's status, its failures with their cause, its CoT."""
    where = (f"cell duty {c.duty_factor:.2f} x {c.step_frequency:.2f} Hz (step height {c.step_height:.3f} m, "
             f"length {c.step_length:.3f} m)")
    if not c.reachable:
        return f"{where}: not run, unreachable ({c.note})"
    failures = [FAILURE_WORDS.get(f, f) + (f" ({100 * c.speed_error:.0f} %)" if f == "speed" else "") for f in c.failures]
    verdict = "no failure" if not failures else "failed: " + ", ".join(failures)
    cause = f"; cause: {c.note}" if c.note else ""
    return (f"{where}: run {c.status}, {verdict}{cause}; CoT {c.cot_mech:.3f}, speed {c.mean_speed_mps:.3f} m/s")


def _fill(c: Cell, s: dict) -> None:
    c.status = s["status"]
    c.failures = classify(s)
    c.note = s.get("cause", "") or ""
    c.mean_speed_mps = s.get("mean_speed_mps", math.nan)
    c.speed_error = s.get("speed_tracking_error", math.nan)
    c.cot_mech = s.get("cot_mech", math.nan)
    c.cot_hydraulic = s.get("cot_hydraulic", math.nan)
    c.min_joint_limit_margin_rad = s.get("min_joint_limit_margin_rad", math.nan)
    c.max_roll_rad = s.get("max_roll_rad", math.nan)
    c.max_pitch_rad = s.get("max_pitch_rad", math.nan)
    c.duration_s = s.get("duration_s", math.nan)
    c.wall_s = s.get("wall_s", math.nan)


CSV_FIELDS = ("duty_factor", "step_frequency", "step_height", "step_length", "status", "failures",
              "mean_speed_mps", "speed_error", "cot_mech", "cot_hydraulic", "min_joint_limit_margin_rad",
              "max_roll_rad", "max_pitch_rad", "duration_s", "wall_s", "note")


def write_csv(cells: list[Cell], path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, CSV_FIELDS)
        w.writeheader()
        for c in cells:
            row = {k: getattr(c, k) for k in CSV_FIELDS}
            row["failures"] = "+".join(c.failures)
            w.writerow(row)
    return path


def read_csv(path: Path) -> list[Cell]:
    cells = []
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            kw = {k: (row[k] if k in ("status", "note") else float(row[k])) for k in CSV_FIELDS if k != "failures"}
            cells.append(Cell(**kw, failures=tuple(x for x in row["failures"].split("+") if x)))
    return cells


def heat_map(cells: list[Cell], path: Path, title: str = "") -> Path:
    """Two panels per step height: mechanical CoT (failed cells hatched) and the failure causes."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import ListedColormap
    from matplotlib.figure import Figure

    heights = sorted({c.step_height for c in cells})
    duties = sorted({c.duty_factor for c in cells})
    freqs = sorted({c.step_frequency for c in cells})
    fig = Figure(figsize=(10, 3.8 * len(heights)))
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(heights), 2, squeeze=False)
    # every cause classify() can report (FAILURES), ordered from mildest to worst; the letter is its initial
    codes = {"ok": 0, "unreachable": 1, "speed": 2, "joint_limit": 3, "damage": 4, "error": 5, "fall": 6}
    labels = ["ok", "unreachable", "S speed error > 15 %", "J joint past limit", "D damage (knee, slip)",
              "E component error", "F fall"]
    cmap = ListedColormap(["#4caf50", "#dddddd", "#ffb300", "#8e24aa", "#6d4c41", "#212121", "#d32f2f"])
    for row, h in zip(axes, heights):
        cot = np.full((len(duties), len(freqs)), np.nan)
        code = np.zeros((len(duties), len(freqs)))
        text = [["" for _ in freqs] for _ in duties]
        for c in cells:
            if c.step_height != h:
                continue
            i, j = duties.index(c.duty_factor), freqs.index(c.step_frequency)
            if not c.reachable:
                code[i, j] = codes["unreachable"]
                continue
            cot[i, j] = c.cot_mech
            worst = max((codes[f] for f in c.failures), default=0)
            code[i, j] = worst
            text[i][j] = "+".join(f[0].upper() for f in c.failures)
        extent = (freqs[0] - _half(freqs), freqs[-1] + _half(freqs), duties[0] - _half(duties), duties[-1] + _half(duties))
        ax = row[0]
        finite = np.isfinite(cot)
        vmax = np.nanpercentile(cot[finite], 95) if finite.any() else 1.0
        im = ax.imshow(np.where(finite, cot, np.nan), origin="lower", aspect="auto", extent=extent, cmap="viridis",
                       vmin=0, vmax=vmax)
        fig.colorbar(im, ax=ax, label="mechanical CoT")
        for c in cells:
            if c.step_height == h and c.reachable and np.isfinite(c.cot_mech):
                ax.text(c.step_frequency, c.duty_factor, f"{c.cot_mech:.2f}" + ("\n" + "+".join(f[0].upper() for f in c.failures) if c.failures else ""),
                        ha="center", va="center", fontsize=6.5, color="w" if c.cot_mech < 0.6 * vmax else "k")
        ax.set(xlabel="step frequency [Hz]", ylabel="duty factor", title=f"CoT (letters: failures, see legend), Hs {h:.3f} m")
        ax = row[1]
        ax.imshow(code, origin="lower", aspect="auto", extent=extent, cmap=cmap, vmin=-0.5, vmax=len(codes) - 0.5)
        for i, d in enumerate(duties):
            for j, f in enumerate(freqs):
                if text[i][j]:
                    ax.text(f, d, text[i][j], ha="center", va="center", fontsize=7)
        ax.set(xlabel="step frequency [Hz]", ylabel="duty factor", title="failures (worst cause)")
        from matplotlib.patches import Patch
        ax.legend(handles=[Patch(color=cmap(k), label=l) for k, l in enumerate(labels)], fontsize=7,
                  loc="upper left", bbox_to_anchor=(1.01, 1.0))
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    return path


def _half(values) -> float:
    return 0.5 * (values[1] - values[0]) if len(values) > 1 else 0.05


def summary_counts(cells: list[Cell]) -> dict:
    run = [c for c in cells if c.reachable]
    return {"cells": len(cells), "reachable": len(run), "ok": sum(not c.failed for c in run),
            **{f: sum(f in c.failures for c in run) for f in FAILURES}}

"""Figures of the actuator-fidelity study: a bar chart per metric over the rungs, torque traces of one leg,
the transfer matrix and the energy comparison."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hyq_cosim.robot.spec import LEG_NAMES
from hyq_cosim.figures.canvas import save_figure, subplots

JOINTS = ("HAA", "HFE", "KFE")
TRACE_WINDOW = 0.6          # s at the end of the run: about one gait cycle at 1.7 Hz


def _value(r: dict, key: str, scale: float) -> float:
    v = r.get(key)
    return v * scale if isinstance(v, (int, float)) and math.isfinite(v) else math.nan


def ladder_bars(ladder: dict[str, dict], metrics, out: Path) -> list[Path]:
    """``ladder_<metric>.png``: one horizontal bar per rung (ladder rungs blue, variants grey; a rung that
    did not end ``ok`` hatched red, one without the quantity marked "n/a")."""
    paths = []
    rungs = list(ladder.values())
    y = np.arange(len(rungs))[::-1]
    for key, label, unit, scale in metrics:
        fig, ax = subplots(figsize=(7.5, 0.36 * len(rungs) + 1.2))
        values = np.array([_value(r, key, scale) for r in rungs])
        colors = ["C0" if r["kind"] == "ladder" else "0.6" for r in rungs]
        finite = np.where(np.isfinite(values), values, 0.0)
        bars = ax.barh(y, finite, color=colors)
        for bar, r, v in zip(bars, rungs, values):
            if r.get("status") != "ok":
                bar.set_hatch("//")
                bar.set_edgecolor("C3")
            text = "n/a" if not math.isfinite(v) else f"{v:.3g}" + ("" if r.get("status") == "ok" else f" ({r.get('status')})")
            ax.text(bar.get_width(), bar.get_y() + bar.get_height() / 2, " " + text, va="center", fontsize=7)
        ax.set_yticks(y, [r["name"] for r in rungs], fontsize=8)
        ax.set(xlabel=f"{label} [{unit}]", title=label)
        ax.grid(alpha=0.3, axis="x")
        if np.isfinite(values).any():
            ax.set_xlim(0, np.nanmax(np.abs(values)) * 1.25 or 1.0)
        paths.append(save_figure(fig, out / f"ladder_{key}.png"))
    return paths


def torque_traces(ladder: dict[str, dict], leg: int, out: Path) -> list[Path]:
    """``torque_tracking.png``: τ_ref and τ of the leg's three joints over the last ``TRACE_WINDOW`` s, one
    row per ladder rung (kind ``ladder``) with a recording."""
    rows = [r for r in ladder.values() if r["kind"] == "ladder" and r.get("recording")
            and Path(r["recording"]).exists()]
    if not rows:
        return []
    fig, axes = subplots(len(rows), 3, figsize=(10, 1.7 * len(rows) + 0.8), sharex=True, squeeze=False)
    for i, r in enumerate(rows):
        with np.load(r["recording"]) as rec:
            t, tau, ref = rec["t"], rec["tau"], rec["tau_ref"]
        if t.size == 0:
            continue
        sel = t >= t[-1] - TRACE_WINDOW
        for k in range(3):
            j = 3 * leg + k
            ax = axes[i, k]
            ax.plot(t[sel], ref[sel, j], "k--", lw=0.9, label="τ_ref")
            ax.plot(t[sel], tau[sel, j], "C0", lw=1.0, label="τ")
            err = np.sqrt(np.mean((tau[sel, j] - ref[sel, j]) ** 2))
            ax.set_title(f"{r['name']}: {LEG_NAMES[leg]} {JOINTS[k]}, RMS error {err:.2f} N m", fontsize=8)
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=7)
            if k == 0:
                ax.set_ylabel("N m", fontsize=8)
    for k in range(3):
        axes[-1, k].set_xlabel("time [s]", fontsize=8)
    axes[0, 0].legend(fontsize=7, loc="upper right")
    return [save_figure(fig, out / "torque_tracking.png")]


def transfer_figure(t: dict, out: Path) -> list[Path]:
    """``transfer.png``: the mechanical-CoT change of each learned gait on each set (against the baseline
    on that set), and the learning wall time per set."""
    labels = t["labels"]
    gains = np.array([[t["matrix"][a][b]["gain_mech"] if t["matrix"][a][b]["gain_mech"] is not None else math.nan
                       for b in labels] for a in labels], float)
    fig, axes = subplots(1, 2, figsize=(10, 3.8), gridspec_kw={"width_ratios": [1.3, 1]})
    ax = axes[0]
    change = -100 * gains
    lim = np.nanmax(np.abs(change)) if np.isfinite(change).any() else 1.0
    im = ax.imshow(change, cmap="RdBu_r", vmin=-lim, vmax=lim)
    for i in range(len(labels)):
        for j in range(len(labels)):
            txt = "–" if not np.isfinite(change[i, j]) else f"{change[i, j]:+.1f} %"
            ax.text(j, i, txt, ha="center", va="center", fontsize=9)
    ax.set_xticks(range(len(labels)), labels, fontsize=8, rotation=15)
    ax.set_yticks(range(len(labels)), labels, fontsize=8)
    ax.set(xlabel="evaluated on", ylabel="learned on", title="mechanical CoT vs baseline")
    fig.colorbar(im, ax=ax, label="CoT change [%]")
    ax = axes[1]
    walls = [t["learnings"][a].get("wall_s") or math.nan for a in labels]
    ax.bar(range(len(labels)), walls, color="C0")
    for k, w in enumerate(walls):
        if math.isfinite(w):
            ax.text(k, w, f"{w:.0f} s", ha="center", va="bottom", fontsize=8)
    ax.set_xticks(range(len(labels)), labels, fontsize=8, rotation=15)
    ax.set(ylabel="wall time [s]", title="learning wall time per set")
    ax.grid(alpha=0.3, axis="y")
    return [save_figure(fig, out / "transfer.png")]


def energy_figure(e: dict, out: Path) -> list[Path]:
    """``energy.png``: the baseline and the learned gaits on the mechanical and the hydraulic CoT."""
    names = {"mechanical": "mechanical r_e", "hydraulic": "hydraulic r_e", "hydraulic-rescaled": "hydraulic r_e,\nw_e rescaled"}
    variants = [k for k in names if k in e]
    labels = ["baseline"] + [names[k] for k in variants]
    evals = [e["baseline"]] + [e[k]["evaluation"] for k in variants]
    fig, axes = subplots(1, 2, figsize=(10, 3.6))
    for ax, key, title in ((axes[0], "cot_mech", "CoT mechanical"), (axes[1], "cot_hydraulic", "CoT hydraulic")):
        vals = [_value(v, key, 1.0) for v in evals]
        ax.bar(range(len(vals)), np.nan_to_num(vals), color=["0.6", "C0", "C1", "C2"][:len(vals)])
        for k, v in enumerate(vals):
            ax.text(k, 0 if not math.isfinite(v) else v, "n/a" if not math.isfinite(v) else f"{v:.3f}",
                    ha="center", va="bottom", fontsize=8)
        ax.set_xticks(range(len(vals)), labels, fontsize=7)
        ax.set(title=f"{title} on the full hydraulic chain")
        ax.grid(alpha=0.3, axis="y")
    return [save_figure(fig, out / "energy.png")]

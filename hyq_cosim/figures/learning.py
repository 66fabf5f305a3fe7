"""Figures of a learning run: the learning curve, the impedance profile (swing; stance too when it is
learned, the full-cycle variant), the gait parameters."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from controllers.rcf import LEARNING_VARIABLES, STANCE_STIFFNESS, group_slice, stance_basis, von_mises_basis

from hyq_cosim.figures.canvas import save_figure, subplots

NAMES = [v.name for v in LEARNING_VARIABLES]
GAIT = ("step_height", "step_length", "step_frequency", "duty_factor")


def impedance_profile(mean: np.ndarray, samples: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """The swing stiffness [N/m] over the normalised swing phase (lift-off 0, touch-down 1)."""
    duty = float(mean[NAMES.index("duty_factor")])
    return _profile(mean, "impedance", von_mises_basis, lambda x: duty + x * (1 - duty), 0.0, samples)


def stance_profile(mean: np.ndarray, samples: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """The stance stiffness [N/m] over the normalised stance phase (touch-down 0, lift-off 1)."""
    duty = float(mean[NAMES.index("duty_factor")])
    # about the default, as the controller computes it
    return _profile(mean, "stance_impedance", stance_basis, lambda x: x * duty, STANCE_STIFFNESS, samples)


def _profile(mean, group: str, basis_of, phase_of, centre: float, samples: int):
    import casadi as ca
    duty = float(mean[NAMES.index("duty_factor")])
    phi = ca.SX.sym("phi")
    basis = ca.Function("b", [phi], [ca.vertcat(*basis_of(phi, duty))])
    s = np.linspace(0, 1, samples)
    weights = np.asarray(mean)[group_slice(group)] - centre
    return s, np.array([centre + float(np.array(basis(phase_of(x))).ravel() @ weights) for x in s])


def impedance_learned(history: list[dict]) -> tuple[bool, bool]:
    """Whether the swing and the stance impedance profiles moved during the learning (a group that is not
    learned keeps its weights exactly)."""
    means = np.array([e["mean"] for e in history], float)
    swing, stance = group_slice("impedance"), group_slice("stance_impedance")
    return bool(np.any(means[:, swing] != means[0, swing])), bool(np.any(means[:, stance] != STANCE_STIFFNESS))


def learning_figures(history: list[dict], baseline: np.ndarray, title: str, out: Path) -> list[Path]:
    """``learning_curve.png`` (policy cost over updates and exploration time, and the mechanical CoT of
    the policy evaluations), ``impedance_profile.png`` (only if an impedance profile was learned) and
    ``gait_parameters.png``."""
    paths = []
    fig, axes = subplots(1, 3, figsize=(12, 3.4))
    updates = [e["update"] for e in history]
    axes[0].plot(updates, [e["policy_cost"] for e in history], "o-", ms=3)
    axes[0].set(xlabel="update", ylabel="policy cost R", title="learning curve")
    axes[1].plot([e["exploration_time_s"] / 60 for e in history], [e["policy_cost"] for e in history], "o-", ms=3)
    axes[1].set(xlabel="exploration time [min] (simulated)", ylabel="policy cost R", title=title)
    # what the user is after: the CoT of each policy evaluation (histories of older runs may lack it)
    cot = [e.get("cot_mech", np.nan) for e in history]
    axes[2].plot(updates, cot, "o-", ms=3, color="C1")
    axes[2].set(xlabel="update", ylabel="CoT mechanical [-]", title="cost of transport of the policy")
    for ax in axes:
        ax.grid(alpha=0.3)
    paths.append(save_figure(fig, out / "learning_curve.png"))

    swing_learned, full_cycle = impedance_learned(history)
    if swing_learned or full_cycle:
        paths.append(_impedance_figure(history, full_cycle, out / "impedance_profile.png"))

    fig, axes = subplots(1, 4, figsize=(10, 3))
    final = np.array(history[-1]["mean"])
    for ax, name in zip(axes, GAIT):
        i = NAMES.index(name)
        ax.bar(["baseline", "learned"], [baseline[i], final[i]], color=["0.6", "C1"])
        ax.set_title(f"{name} [{LEARNING_VARIABLES[i].unit}]", fontsize=9)
    paths.append(save_figure(fig, out / "gait_parameters.png"))
    return paths


def _impedance_figure(history: list[dict], full_cycle: bool, path: Path) -> Path:
    fig, axes = subplots(1, 2 if full_cycle else 1, figsize=(11 if full_cycle else 6, 3.6), squeeze=False)
    marks = [(0, "start", "k", 2.0, "-"), (5, "after 5 updates", "C0", 1.0, ":"),
             (10, "after 10 updates", "C0", 0.8, "-"), (len(history) - 1, "final", "C1", 2.5, "-")]
    panels = [(impedance_profile, "normalised swing phase (LO = 0, TD = 1)", "swing impedance profile")]
    if full_cycle:
        panels.append((stance_profile, "normalised stance phase (TD = 0, LO = 1)", "stance impedance profile"))
    for ax, (profile, xlabel, panel_title) in zip(axes[0], panels):
        for idx, label, color, lw, ls in marks:
            if idx < len(history):
                s, k = profile(np.array(history[idx]["mean"]))
                ax.plot(s, k, color=color, lw=lw, ls=ls, label=label)
        ax.set(xlabel=xlabel, ylabel="foot stiffness [N/m]", title=panel_title)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    return save_figure(fig, path)

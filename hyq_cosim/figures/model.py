"""Figures of a bare-model run: trunk height, foot normal forces, joint angles."""
from __future__ import annotations

from pathlib import Path

from hyq_cosim.figures.canvas import save_figure, subplots
from hyq_cosim.multibody.testrun import Recording
from hyq_cosim.robot.spec import LEG_NAMES


def model_figures(rec: Recording, out: Path, title: str) -> list[Path]:
    paths = []
    names = LEG_NAMES
    fig, ax = subplots(figsize=(7, 3.2))
    ax.plot(rec.t, rec.base[:, 2])
    ax.set(xlabel="time [s]", ylabel="trunk height [m]", title=f"{title}: trunk height")
    ax.grid(alpha=0.3)
    paths.append(save_figure(fig, out / "trunk_height.png", dpi=120))

    fig, axes = subplots(4, 1, figsize=(7, 6.5), sharex=True)
    for k, ax in enumerate(axes):
        ax.plot(rec.t, rec.contact_forces[:, k, 2])
        ax.set_ylabel(f"{names[k]} Fz [N]")
        ax.grid(alpha=0.3)
    axes[0].set_title(f"{title}: foot normal forces")
    axes[-1].set_xlabel("time [s]")
    paths.append(save_figure(fig, out / "normal_forces.png", dpi=120))

    fig, axes = subplots(3, 1, figsize=(7, 6.5), sharex=True)
    for k, (ax, kind) in enumerate(zip(axes, ("HAA", "HFE", "KFE"))):
        for leg in range(4):
            ax.plot(rec.t, rec.joint_angles[:, 3 * leg + k], label=names[leg])
        ax.set_ylabel(f"{kind} [rad]")
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=4, fontsize=8)
    axes[0].set_title(f"{title}: joint angles")
    axes[-1].set_xlabel("time [s]")
    paths.append(save_figure(fig, out / "joint_angles.png", dpi=120))
    return paths

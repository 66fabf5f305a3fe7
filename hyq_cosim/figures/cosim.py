"""Figures of a co-simulated run (trunk speed, footfall, torques, pressures, foot paths) and its animation.

Figures are drawn on explicit Agg canvases (:func:`subplots`), so calling them never switches the
caller's matplotlib backend or opens a window.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hyq_cosim.cosim.master import CoSimulation, Recorder
from hyq_cosim.figures.canvas import save_figure, subplots
from hyq_cosim.robot.description import axis_rotation
from hyq_cosim.robot.spec import LEG_NAMES


def run_figures(rec: Recorder, sim: CoSimulation, summary: dict, out: Path) -> list[Path]:
    from hyq_cosim.cosim.metrics import forward_velocity

    out.mkdir(parents=True, exist_ok=True)
    t = rec["t"]
    paths = []
    title = f"{summary['scenario']} ({summary['actuators']})"

    def save(fig, name):
        save_figure(fig, out / name)
        paths.append(out / name)

    fig, ax = subplots(figsize=(7, 3.2))
    ax.plot(t, forward_velocity(rec), lw=0.8, label="forward speed")
    ax.axhline(summary["desired_speed_mps"], color="k", ls="--", lw=0.8, label="desired")
    ax.set(xlabel="time [s]", ylabel="speed [m/s]", title=f"{title}: trunk speed")
    ax.legend(); ax.grid(alpha=0.3)
    save(fig, "trunk_speed.png")

    fig, ax = subplots(figsize=(7, 2.6))
    for k in range(4):
        on = rec["in_contact"][:, k] > 0.5
        edges = np.flatnonzero(np.diff(np.r_[0, on.astype(int), 0]))
        for a, b in zip(edges[::2], edges[1::2]):
            ax.broken_barh([(t[a], t[b - 1] - t[a])], (3 - k - 0.4, 0.8), color="0.25")
    ax.set_yticks([3, 2, 1, 0], LEG_NAMES)
    ax.set(xlabel="time [s]", title=f"{title}: footfall (contact)")
    ax.set_xlim(max(0, t[-1] - 3), t[-1])
    save(fig, "footfall.png")

    fig, axes = subplots(3, 1, figsize=(7, 6.5), sharex=True)
    for j, (ax, kind) in enumerate(zip(axes, ("HAA", "HFE", "KFE"))):
        for leg in range(4):
            ax.plot(t, rec["tau"][:, 3 * leg + j], lw=0.7, label=LEG_NAMES[leg])
        ax.set_ylabel(f"{kind} [N m]"); ax.grid(alpha=0.3)
    axes[0].legend(ncol=4, fontsize=8); axes[0].set_title(f"{title}: joint torques"); axes[-1].set_xlabel("time [s]")
    save(fig, "joint_torques.png")

    if np.isfinite(rec["p_A"]).any():
        fig, axes = subplots(3, 1, figsize=(7, 6.5), sharex=True)
        for j, (ax, kind) in enumerate(zip(axes, ("HAA", "HFE", "KFE"))):
            ax.plot(t, rec["p_A"][:, j] / 1e6, lw=0.7, label="chamber A")
            ax.plot(t, rec["p_B"][:, j] / 1e6, lw=0.7, label="chamber B")
            ax.set_ylabel(f"LF {kind} [MPa]"); ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8); axes[0].set_title(f"{title}: LF chamber pressures"); axes[-1].set_xlabel("time [s]")
        save(fig, "chamber_pressures.png")

    fig, axes = subplots(2, 2, figsize=(7, 5), sharex=True, sharey=True)
    sel = t > max(0, t[-1] - 1.5)
    for k, ax in enumerate(axes.ravel()):
        ax.plot(rec["feet_des"][sel, k, 0], rec["feet_des"][sel, k, 2], "k--", lw=0.8, label="desired")
        ax.plot(rec["feet_base"][sel, k, 0], rec["feet_base"][sel, k, 2], lw=0.9, label="actual")
        ax.set_title(LEG_NAMES[k], fontsize=9); ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"{title}: foot trajectories in the base frame (x-z) [m]")
    save(fig, "foot_trajectories.png")
    return paths


def animation(rec: Recorder, sim: CoSimulation, out: Path, fps: int = 20, seconds: float | None = 4.0) -> Path:
    """Side view (x-z) stick figure of the last ``seconds``, as a GIF (rendered without a display)."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    t = rec["t"]
    step = max(1, int(round(1.0 / (fps * sim.actuator_step))))
    start = 0 if seconds is None else max(0, len(t) - int(seconds / sim.actuator_step))
    frames = list(range(start, len(t), step))
    legs = sim.robot.legs

    def points(i):
        q = rec["base"][i]
        cy, sy, cp, sp, cr, sr = (math.cos(q[3]), math.sin(q[3]), math.cos(q[4]), math.sin(q[4]),
                                  math.cos(q[5]), math.sin(q[5]))
        R = np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                      [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], [-sp, cp * sr, cp * cr]])
        chains = []
        for k, leg in enumerate(legs):
            Rl, p = np.eye(3), np.zeros(3)
            pts = []
            for joint, angle in zip(leg.joints, rec["q"][i, 3 * k:3 * k + 3]):
                p = p + Rl @ joint.origin_xyz
                Rl = Rl @ joint.origin_rotation @ axis_rotation(joint.axis, angle)
                pts.append(p.copy())
            pts.append(p + Rl @ leg.foot_offset)
            chains.append(np.array([q[:3] + R @ x for x in pts]))
        corners = np.array([q[:3] + R @ np.array(c) for c in ((0.5, 0, 0.09), (0.5, 0, -0.09), (-0.5, 0, -0.09),
                                                              (-0.5, 0, 0.09), (0.5, 0, 0.09))])
        return corners, chains

    fig, ax = subplots(figsize=(6.4, 3.2))
    trunk, = ax.plot([], [], "k-", lw=2)
    lines = [ax.plot([], [], "-o", lw=1.5, ms=3)[0] for _ in range(4)]
    ground, = ax.plot([], [], color="0.5", lw=1)
    ax.set_aspect("equal")
    ax.set_ylim(-0.1, 0.9)
    ax.set_xlabel("x [m]")

    def update(i):
        corners, chains = points(i)
        x0 = rec["base"][i, 0]
        ax.set_xlim(x0 - 1.0, x0 + 1.0)
        trunk.set_data(corners[:, 0], corners[:, 2])
        for line, ch in zip(lines, chains):
            line.set_data(ch[:, 0], ch[:, 2])
        xs = np.linspace(x0 - 1.0, x0 + 1.0, 200)
        ground.set_data(xs, [sim.model.terrain.height_at(x, rec["base"][i, 1]) for x in xs])
        ax.set_title(f"t = {t[i]:.2f} s")
        return [trunk, ground, *lines]

    anim = FuncAnimation(fig, update, frames=frames, blit=False)
    path = out / "animation.gif"
    anim.save(path, writer=PillowWriter(fps=fps))
    return path

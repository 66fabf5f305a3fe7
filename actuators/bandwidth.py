"""Torque tracking of an actuator set on blocked joints: step response and Bode magnitude.

The robot comes as data (``joints``: JointInfo per joint, ``home``: the angles the joints are held at);
``python -m hyq_cosim.bandwidth`` runs this study for HyQ from its URDF, prints the step overshoot,
10-90 % rise time and -3 dB bandwidth, and plots ``torque_bode.png`` and ``torque_step.png``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .sets import ActuatorSet

def _blocked(set_name, joints, home, settle: int = 100) -> ActuatorSet:
    s = ActuatorSet(set_name, joints)
    z = np.zeros(len(joints))
    s.set_setpoints(home, z, z, z, z)
    for _ in range(settle):
        s.step(home, z)
    return s


def step_response(joints, home, set_name="hydraulic", amplitude: float = 30.0, duration: float = 0.05,
                  bias: float = 20.0):
    """Torques of all joints after a feed-forward step bias -> bias + amplitude (1 kHz samples)."""
    s = _blocked(set_name, joints, home)
    n = len(joints)
    z = np.zeros(n)
    s.set_setpoints(home, z, np.full(n, bias), z, z)
    for _ in range(100):
        s.step(home, z)
    s.set_setpoints(home, z, np.full(n, bias + amplitude), z, z)
    out = np.array([s.step(home, z).copy() for _ in range(int(round(duration / s.step_size)))])
    s.close()
    return (out - bias) / amplitude   # normalised: 0 before, 1 at the reference


def step_metrics(y: np.ndarray, dt: float = 1e-3) -> dict:
    final = y[-10:].mean()
    above10 = np.argmax(y >= 0.1 * final)
    above90 = np.argmax(y >= 0.9 * final)
    return {"overshoot": float(max(y.max() / final - 1.0, 0.0)), "rise_time_s": float((above90 - above10) * dt),
            "steady_state_error": float(1.0 - final)}


def frequency_response(joints, home, set_name="hydraulic",
                       freqs=(1, 5, 10, 20, 40, 60, 80, 100, 150, 200, 250, 300, 400), amplitude=20.0,
                       bias: float = 20.0, cycles: int = 6):
    """|tau / tau_ref| per joint at each frequency, from the fundamental of the last cycles (1 kHz)."""
    gains = []
    nj = len(joints)
    for f in freqs:
        s = _blocked(set_name, joints, home)
        z = np.zeros(nj)
        n_period = max(int(round(1.0 / (f * s.step_size))), 4)
        n = n_period * cycles
        t = np.arange(n) * s.step_size
        ref = bias + amplitude * np.sin(2 * np.pi * f * t)
        taus = np.empty((n, nj))
        for k in range(n):
            s.set_setpoints(home, z, np.full(nj, ref[k]), z, z)
            taus[k] = s.step(home, z)
        s.close()
        keep = slice(n - 3 * n_period, n)   # last three cycles, after the transient
        basis = np.exp(-2j * np.pi * f * t[keep])
        r1 = (ref[keep] * basis).sum()
        y1 = (taus[keep] * basis[:, None]).sum(axis=0)
        gains.append(np.abs(y1 / r1))
    return np.array(freqs, float), np.array(gains)


def bandwidth_hz(freqs: np.ndarray, gain: np.ndarray) -> float:
    """First frequency where the gain falls below 1/sqrt(2) (log-interpolated); inf if never."""
    thr = 1.0 / np.sqrt(2.0)
    below = np.flatnonzero(gain < thr)
    if below.size == 0:
        return float("inf")
    k = below[0]
    if k == 0:
        return float(freqs[0])
    f0, f1, g0, g1 = freqs[k - 1], freqs[k], gain[k - 1], gain[k]
    w = (g0 - thr) / (g0 - g1)
    return float(np.exp(np.log(f0) + w * (np.log(f1) - np.log(f0))))


def study(joints, home, set_name: str = "hydraulic", shown: dict[str, int] | None = None) -> dict:
    """Step and bandwidth figures of the ``shown`` joints (label -> index): overshoot, 10-90 % rise time,
    -3 dB bandwidth, with the raw step and frequency responses (for :func:`write_figures`)."""
    shown = shown or {j.name: k for k, j in enumerate(joints[:3])}
    y = step_response(joints, home, set_name)
    freqs, gains = frequency_response(joints, home, set_name)
    rows = {}
    for name, j in shown.items():
        m = step_metrics(y[:, j])
        rows[name] = {"joint": j, "overshoot": m["overshoot"], "rise_time_s": m["rise_time_s"],
                      "bandwidth_hz": bandwidth_hz(freqs, gains[:, j])}
    return {"set": set_name, "joints": rows, "step": y, "freqs": freqs, "gains": gains}


def write_figures(result: dict, out: Path) -> list[Path]:
    """``torque_bode.png`` and ``torque_step.png`` (explicit Agg canvases: no pyplot, no backend switch)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    out.mkdir(parents=True, exist_ok=True)
    freqs, gains, y = result["freqs"], result["gains"], result["step"]
    paths = []
    for name, draw in (("torque_bode.png", "bode"), ("torque_step.png", "step")):
        fig = Figure(figsize=(6.5, 4))
        FigureCanvasAgg(fig)
        ax = fig.subplots()
        for label, row in result["joints"].items():
            j = row["joint"]
            if draw == "bode":
                ax.semilogx(freqs, 20 * np.log10(gains[:, j]), "o-", label=label)
            else:
                ax.plot(np.arange(len(y)) * 1.0, y[:, j], label=label)
        if draw == "bode":
            ax.axhline(-3, color="k", lw=0.8, ls="--")
            ax.set(xlabel="frequency [Hz]", ylabel="|tau / tau_ref| [dB]", title="Blocked-joint torque tracking")
            ax.grid(alpha=0.3, which="both")
        else:
            ax.set(xlabel="time [ms]", ylabel="tau / step", title="Torque step response (blocked joint)")
            ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / name, dpi=120)
        paths.append(out / name)
    return paths

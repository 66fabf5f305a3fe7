"""Torque tracking of the hydraulic chain on a blocked joint: step response and Bode magnitude.

``python -m actuators.bandwidth [--set hydraulic] [--out DIR]`` prints, for one HAA (vane) and one HFE
and KFE (cylinder) joint, the step overshoot, 10-90 % rise time and the -3 dB bandwidth of torque
tracking (reference: the feed-forward torque; the joint held at its home angle), and writes
``torque_bode.png`` and ``torque_step.png``.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from .sets import ActuatorSet, JointInfo

# HyQ's joints as data (the robot's description lives in hyq_cosim; these are its limits [HYQ_FACTS])
_RAD = np.radians
HYQ_JOINTS = [JointInfo(f"{leg}_{kind}_joint", kind, leg.endswith("f"), *rng)
              for leg in ("lf", "rf", "lh", "rh")
              for kind, rng in (("haa", (_RAD(-70), _RAD(25))),
                                ("hfe", (_RAD(-50), _RAD(70)) if leg.endswith("f") else (_RAD(-70), _RAD(50))),
                                ("kfe", (_RAD(-140), _RAD(-20)) if leg.endswith("f") else (_RAD(20), _RAD(140))))]
HOME = np.array([-0.2, 0.75, -1.5] * 2 + [-0.2, -0.75, 1.5] * 2)


def _blocked(set_name, settle: int = 100) -> ActuatorSet:
    s = ActuatorSet(set_name, HYQ_JOINTS)
    z = np.zeros(12)
    s.set_setpoints(HOME, z, z, z, z)
    for _ in range(settle):
        s.step(HOME, z)
    return s


def step_response(set_name="hydraulic", amplitude: float = 30.0, duration: float = 0.05, bias: float = 20.0):
    """Torques of all joints after a feed-forward step bias -> bias + amplitude (1 kHz samples)."""
    s = _blocked(set_name)
    z = np.zeros(12)
    s.set_setpoints(HOME, z, np.full(12, bias), z, z)
    for _ in range(100):
        s.step(HOME, z)
    s.set_setpoints(HOME, z, np.full(12, bias + amplitude), z, z)
    out = np.array([s.step(HOME, z).copy() for _ in range(int(round(duration / s.step_size)))])
    s.close()
    return (out - bias) / amplitude   # normalised: 0 before, 1 at the reference


def step_metrics(y: np.ndarray, dt: float = 1e-3) -> dict:
    final = y[-10:].mean()
    above10 = np.argmax(y >= 0.1 * final)
    above90 = np.argmax(y >= 0.9 * final)
    return {"overshoot": float(max(y.max() / final - 1.0, 0.0)), "rise_time_s": float((above90 - above10) * dt),
            "steady_state_error": float(1.0 - final)}


def frequency_response(set_name="hydraulic", freqs=(1, 5, 10, 20, 40, 60, 80, 100, 150, 200, 250, 300, 400), amplitude=20.0,
                       bias: float = 20.0, cycles: int = 6):
    """|tau / tau_ref| per joint at each frequency, from the fundamental of the last cycles (1 kHz)."""
    gains = []
    for f in freqs:
        s = _blocked(set_name)
        z = np.zeros(12)
        n_period = max(int(round(1.0 / (f * s.step_size))), 4)
        n = n_period * cycles
        t = np.arange(n) * s.step_size
        ref = bias + amplitude * np.sin(2 * np.pi * f * t)
        taus = np.empty((n, 12))
        for k in range(n):
            s.set_setpoints(HOME, z, np.full(12, ref[k]), z, z)
            taus[k] = s.step(HOME, z)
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m actuators.bandwidth", description=__doc__.splitlines()[0])
    ap.add_argument("--set", default="hydraulic", help="actuator set (name or TOML path)")
    ap.add_argument("--out", default=None, help="directory for torque_bode.png and torque_step.png")
    args = ap.parse_args(argv)
    y = step_response(args.set)
    freqs, gains = frequency_response(args.set)
    joints = {"HAA (vane)": 0, "HFE (cylinder)": 1, "KFE (cylinder)": 2}
    print(f"{'joint':<16} {'overshoot':>10} {'rise 10-90 [ms]':>16} {'-3 dB [Hz]':>11}")
    for name, j in joints.items():
        m = step_metrics(y[:, j])
        print(f"{name:<16} {100 * m['overshoot']:>9.1f}% {1e3 * m['rise_time_s']:>16.1f} "
              f"{bandwidth_hz(freqs, gains[:, j]):>11.1f}")
    if args.out:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        fig, ax = plt.subplots(figsize=(6.5, 4))
        for name, j in joints.items():
            ax.semilogx(freqs, 20 * np.log10(gains[:, j]), "o-", label=name)
        ax.axhline(-3, color="k", lw=0.8, ls="--")
        ax.set(xlabel="frequency [Hz]", ylabel="|tau / tau_ref| [dB]", title="Blocked-joint torque tracking")
        ax.grid(alpha=0.3, which="both")
        ax.legend()
        fig.tight_layout(); fig.savefig(out / "torque_bode.png", dpi=120); plt.close(fig)
        fig, ax = plt.subplots(figsize=(6.5, 4))
        t = np.arange(len(y)) * 1e3 * 1e-3
        for name, j in joints.items():
            ax.plot(t, y[:, j], label=name)
        ax.set(xlabel="time [ms]", ylabel="tau / step", title="Torque step response (blocked joint)")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout(); fig.savefig(out / "torque_step.png", dpi=120); plt.close(fig)
        print(f"wrote {out / 'torque_bode.png'} and {out / 'torque_step.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

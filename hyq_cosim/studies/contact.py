"""The controller's contact estimate against the simulator's contacts.

The RCF detects contact from the joint torques the boards measure (``controllers.contact``); the
simulator knows the true contact of every foot. A co-simulated run records both, one sample per
actuator step (the estimate is the one of the latest controller tick, with its evaluation time), and
:func:`detection_stats` compares them:

- sample precision and recall of the detected contact (after ``discard`` s);
- touch-downs: every true contact that lasts at least ``min_contact`` s (a step, not a graze). Its
  detection delay is the time from the true touch-down to the first controller tick that reports the
  foot in contact (0 when the estimate already did: a foot that bounced and came back);
- false touch-downs: a detected contact with no true contact within ``tolerance`` s.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace

import numpy as np

log = logging.getLogger(__name__)


@dataclass
class ContactTrace:
    t: np.ndarray            # time of each sample [s]
    true: np.ndarray         # (n, 4) simulator contact
    detected: np.ndarray     # (n, 4) the RCF's contact (latest tick)
    evaluated: np.ndarray    # (n,) time of the tick that produced `detected` [s]


def record_contacts(scenario, duration: float | None = None, seed: int | None = None,
                    params=None) -> tuple[dict, ContactTrace]:
    """Run ``scenario`` (optionally shorter, another terrain seed, other params); summary and trace."""
    from hyq_cosim.cosim.run import simulate

    s = scenario.with_overrides(duration=duration, seed=seed, params=params)
    if duration is not None:
        s = replace(s, discard_time=min(s.discard_time, duration / 2))
    n = int(round(s.duration / 1e-3)) + 1
    det, ev = np.zeros((n, 4)), np.zeros(n)
    holder = {}

    def on_start(sim):
        holder["ctrl"] = sim.controller

    def stop(i, rec):
        c = holder["ctrl"]
        det[i] = c.contact
        ev[i] = c.t[0]
        return False

    result = simulate(s, stop=stop, on_start=on_start)
    summary, rec = result.summary, result.recording
    m = rec.size
    return summary, ContactTrace(rec["t"].copy(), rec["in_contact"].copy(), det[:m].copy(), ev[:m].copy())


def _runs(x: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) index pairs of the runs of True in x."""
    edges = np.flatnonzero(np.diff(np.r_[0, x.astype(int), 0]))
    return list(zip(edges[::2], edges[1::2]))


def detection_stats(trace: ContactTrace, discard: float = 1.0, min_contact: float = 0.01,
                    tolerance: float = 0.01, within: float = 0.01) -> dict:
    keep = trace.t >= discard
    true, det = trace.true > 0.5, trace.detected > 0.5
    tp = (true & det)[keep].sum()
    precision = tp / max(det[keep].sum(), 1)
    recall = tp / max(true[keep].sum(), 1)
    dt = float(np.median(np.diff(trace.t))) if len(trace.t) > 1 else 1e-3
    delays, false_td = [], 0
    pad = int(round(tolerance / dt))
    for k in range(true.shape[1]):
        for a, b in _runs(true[:, k]):
            if trace.t[a] < discard or (trace.t[b - 1] - trace.t[a]) < min_contact:
                continue
            on = np.flatnonzero(det[a:, k])
            if not on.size:
                delays.append(math.inf)
                continue
            r = a + on[0]
            delays.append(max(0.0, trace.evaluated[r] - trace.t[a]) if r > a else 0.0)
        for a, _ in _runs(det[:, k]):
            if trace.t[a] < discard:
                continue
            if not true[max(0, a - pad):a + pad + 1, k].any():
                false_td += 1
    delays = np.array(delays)
    finite = delays[np.isfinite(delays)]
    # where the missed contact samples are: after touch-down (the detection delay), before lift-off (the
    # RCF unloads a leg before it leaves, so the estimate drops below its 25 N off-threshold while the foot
    # still grazes the ground: by design), or inside a stance (a real dropout)
    missed = {"touchdown": 0, "liftoff": 0, "inside": 0}
    for k in range(true.shape[1]):
        for a, b in _runs(true[:, k] & keep):
            seg = det[a:b, k]
            on = np.flatnonzero(seg)
            if not on.size:
                missed["inside"] += b - a
                continue
            missed["touchdown"] += int(on[0])
            missed["liftoff"] += int(b - a - 1 - on[-1])
            missed["inside"] += int((~seg[on[0]:on[-1] + 1]).sum())
    n_true = max(int(true[keep].sum()), 1)
    return {"samples_precision": float(precision), "samples_recall": float(recall),
            **{f"missed_share_{where}": n / n_true for where, n in missed.items()},
            "touchdowns": int(delays.size), "missed_touchdowns": int((~np.isfinite(delays)).sum()),
            "false_touchdowns": int(false_td),
            "share_within_10ms" if within == 0.01 else f"share_within_{within * 1e3:g}ms":
                float((delays <= within + 1e-9).mean()) if delays.size else math.nan,
            "delay_median_ms": float(np.median(finite) * 1e3) if finite.size else math.nan,
            "delay_p95_ms": float(np.percentile(finite, 95) * 1e3) if finite.size else math.nan,
            "delay_max_ms": float(finite.max() * 1e3) if finite.size else math.nan}

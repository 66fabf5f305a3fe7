"""``python -m hyq_cosim.gaitmap``: a map of the gait over duty factor x step frequency.

Example::

    python -m hyq_cosim.gaitmap --scenario flat-0.5 --duration 5 --workers 2 --out runs/gaitmap-flat
    python -m hyq_cosim.gaitmap --scenario cobblestones-0.5 --duty 0.5:0.8:0.1 --freq 1.2:2.4:0.4 --step-height 0.06,0.1

Each cell is a short run of the scenario's baseline with only the gait changed (the step length keeps
the nominal speed); the cells run in parallel. Writes ``gaitmap.csv`` and ``gaitmap.png`` (mechanical
CoT and the failure causes: fall, joint past its limit, speed error > 15 %) and ``summary.json``.
"""
from __future__ import annotations

import argparse
import logging
import os
import sys
import time


import numpy as np

from hyq_cosim.rundir import claim_run_dir, dumps, write_json


def _grid(text: str, name: str) -> tuple[float, ...]:
    """``a:b:step`` (inclusive) or ``x,y,z``."""
    try:
        if ":" in text:
            a, b, step = (float(x) for x in text.split(":"))
            if not step > 0 or b < a:
                raise ValueError
            return tuple(float(x) for x in np.round(np.arange(a, b + step / 2, step), 6))
        return tuple(float(x) for x in text.split(","))
    except ValueError:
        raise ValueError(f"--{name} {text!r}: give start:stop:step (stop >= start, step > 0) or a comma list") from None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hyq_cosim.gaitmap", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="flat-0.5", help="scenario name or .toml (default flat-0.5)")
    ap.add_argument("--duty", default="0.5:0.8:0.05", help="duty factors, start:stop:step or a list (default 0.5:0.8:0.05)")
    ap.add_argument("--freq", default="1.2:2.4:0.2", help="step frequencies [Hz], start:stop:step or a list "
                    "(default 1.2:2.4:0.2)")
    ap.add_argument("--step-height", default=None, help="step heights [m] (default: the baseline's)")
    ap.add_argument("--duration", type=float, default=5.0, help="seconds per cell (default 5)")
    ap.add_argument("--seed", type=int, default=None, help="terrain seed (default: the scenario's)")
    ap.add_argument("--workers", type=int, default=max(1, min(4, os.cpu_count() or 1)),
                    help="local processes (default: the cores, at most 4)")
    ap.add_argument("--out", default="runs/gaitmap", help="output directory (default runs/gaitmap)")
    ap.add_argument("--title", default=None, help="the figure's title (default: the scenario and the seconds per cell)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    from hyq_cosim.studies import gaitmap as gm
    try:
        spec = gm.GaitMapSpec(args.scenario, _grid(args.duty, "duty"), _grid(args.freq, "freq"),
                              _grid(args.step_height, "step-height") if args.step_height else (None,),
                              args.duration, terrain_seed=args.seed)
        if args.workers < 1:
            raise ValueError(f"--workers {args.workers} must be >= 1")
        from hyq_cosim.cosim.scenario import load_scenario
        load_scenario(args.scenario)
        out = claim_run_dir(args.out, "gaitmap")
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2

    def progress(done, total, c):
        print(f"[{done}/{total}] {gm.describe_cell(c)}", flush=True)

    t0 = time.perf_counter()
    try:
        cells = gm.run_gait_map(spec, args.workers, progress)
    except KeyboardInterrupt:
        print("interrupted: the pool is shut down", file=sys.stderr)
        raise                       # the entry point exits with 130 (commands._common.run)
    wall = time.perf_counter() - t0
    gm.write_csv(cells, out / "gaitmap.csv")
    gm.heat_map(cells, out / "gaitmap.png", args.title or f"{args.scenario}: {args.duration:g} s per cell")
    summary = {"scenario": args.scenario, "duration_s": args.duration, "workers": args.workers,
               "wall_s": wall, **gm.summary_counts(cells)}
    write_json(out / "summary.json", summary)
    print(dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

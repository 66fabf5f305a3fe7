"""``python -m fmus.coverage CACHE [SOURCE]``: line and function coverage of one C source of the FMUs
(default ``fmi3_cs.c``), merged over every FMU binary in a build cache made with ``--coverage``.

Each model compiles the shared source on its own (its own ``vars.h``), so gcov writes one ``.gcda`` per
binary; a line counts as covered when any binary ran it. Build and run with, for example::

    rm -rf /tmp/fmi-cov
    HYQ_COSIM_CACHE=/tmp/fmi-cov HYQ_COSIM_EXTRA_CFLAGS="--coverage -O0" python -m pytest -q tests/test_fmi_conformance.py
    python -m fmus.coverage /tmp/fmi-cov

``--missed`` also lists the line numbers no binary ran.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path


def merged_coverage(cache: Path, source: str = "fmi3_cs.c") -> tuple[dict[int, int], dict[str, int], int]:
    """(execution count per line, per function, number of binaries) of ``source`` over the cache."""
    if shutil.which("gcov") is None:
        raise SystemExit("error: gcov is not installed (it comes with gcc: apt-get install gcc)")
    stem = Path(source).stem
    gcdas = sorted(Path(cache).rglob(f"*-{stem}.gcda"))
    if not gcdas:
        raise SystemExit(f"error: no {stem}.gcda under {cache}: build with HYQ_COSIM_CACHE={cache} "
                         "HYQ_COSIM_EXTRA_CFLAGS='--coverage -O0' and run the tests first")
    lines: dict[int, int] = {}
    functions: dict[str, int] = {}
    for gcda in gcdas:
        out = subprocess.run(["gcov", "--json-format", "--stdout", gcda.name], cwd=gcda.parent,
                             capture_output=True, text=True, check=True)
        for f in json.loads(out.stdout)["files"]:
            if Path(f["file"]).name != source:
                continue
            for line in f["lines"]:
                lines[line["line_number"]] = lines.get(line["line_number"], 0) + line["count"]
            for fn in f["functions"]:
                functions[fn["name"]] = functions.get(fn["name"], 0) + fn["execution_count"]
    return lines, functions, len(gcdas)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fmus.coverage", description=__doc__.split("\n")[0])
    ap.add_argument("cache", type=Path, help="the HYQ_COSIM_CACHE of the --coverage build")
    ap.add_argument("source", nargs="?", default="fmi3_cs.c")
    ap.add_argument("--missed", action="store_true", help="list the lines no binary ran")
    args = ap.parse_args(argv)
    lines, functions, binaries = merged_coverage(args.cache, args.source)
    hit = sorted(n for n, c in lines.items() if c > 0)
    fn_hit = sum(1 for c in functions.values() if c > 0)
    print(f"{args.source}: {len(hit)} of {len(lines)} lines ({100 * len(hit) / len(lines):.1f} %), "
          f"{fn_hit} of {len(functions)} functions, merged over {binaries} FMU binaries")
    if args.missed:
        print("missed lines:", " ".join(str(n) for n in sorted(set(lines) - set(hit))))
        print("functions never called:", " ".join(sorted(n for n, c in functions.items() if c == 0)))
    return 0


if __name__ == "__main__":
    sys.exit(main())

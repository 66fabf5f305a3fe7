"""``python -m fmus build [--force] [--n N ...] | list | validate``: the FMU library from the command line."""
from __future__ import annotations

import argparse
import sys

from .cbuild import BuildError
from .registry import build_fmu, build_generated_fmu, load_spec, model_names, validate


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fmus", description=__doc__.split(":")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build", help="build every model (cached unless --force)")
    b.add_argument("--force", action="store_true", help="rebuild even if cached")
    b.add_argument("--n", type=int, nargs="+", default=[1, 12],
                   help="array sizes to build (default 1 12; a model with generated sources has its own sizes)")
    b.add_argument("models", nargs="*", help="models to build (default: all)")
    sub.add_parser("list", help="list the models and their variables")
    v = sub.add_parser("validate", help="build and validate every model with fmpy")
    v.add_argument("--n", type=int, nargs="+", default=[1, 12])
    args = ap.parse_args(argv)
    every = model_names(include_generated=True)
    generated = set(every) - set(model_names())
    try:
        if args.cmd == "list":
            for name in every:
                spec = load_spec(name)
                print(f"{name}: {spec.description}" + (" (generated C, sizes fixed)" if name in generated else ""))
                for var in spec.variables:
                    arr = f"[{var.size}]" if var.size else ("[n]" if var.array else "")
                    print(f"    {var.causality:<9} {var.name}{arr} [{var.unit}] {var.description}")
            return 0
        models = getattr(args, "models", None) or every
        unknown = set(models) - set(every)
        if unknown:
            print(f"error: unknown model(s) {sorted(unknown)}; available: {', '.join(every)}", file=sys.stderr)
            return 2
        bad = 0
        for name in models:
            if name in generated:          # built by its own builder, once: its array sizes are the generator's
                if getattr(args, "force", False):
                    print(f"note: {name} is rebuilt only when its generated sources change (--force is ignored)")
                builds = [("sizes of the generated code", build_generated_fmu(name))]
            else:
                builds = [(f"n={n}", build_fmu(name, n, force=getattr(args, "force", False))) for n in args.n]
            for label, path in builds:
                if args.cmd == "validate":
                    problems = validate(path)
                    bad += bool(problems)
                    print(f"{'OK ' if not problems else 'BAD'} {name} {label} {path}")
                    for p in problems:
                        print(f"      {p}")
                else:
                    print(f"built {name} {label}: {path}")
        return 1 if bad else 0
    except (BuildError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

"""``python -m hyq_cosim.cluster certs DIR``: credentials for a Dask cluster only its machines can use.

Example (docs/cluster.md)::

    python -m hyq_cosim.cluster certs ~/.hyq-cluster --host head.example.org
    export DASK_CONFIG=~/.hyq-cluster          # on every machine, after copying the directory there
    python -m hyq_cosim.cluster config DIR     # on a machine where the copy is at another path

Writes a dedicated certificate authority (its private key is not kept), one member certificate and key,
and ``hyq-cosim-tls.yaml``, the Dask configuration of mutual TLS that ``DASK_CONFIG`` makes every
``dask scheduler``, ``dask worker`` and ``--scheduler tls://...`` use.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from hyq_cosim.commands._common import EXIT_OK, error


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hyq_cosim.cluster", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    certs = sub.add_parser("certs", help="write a CA, a member certificate and key, and the Dask TLS configuration")
    certs.add_argument("directory", type=Path, help="where to write them (created; keep it private)")
    certs.add_argument("--host", action="append", default=[],
                       help="a name or IP address of the cluster's machines for the certificate (repeatable)")
    certs.add_argument("--days", type=int, default=365, help="validity in days (default 365)")
    certs.add_argument("--overwrite", action="store_true", help="replace existing credentials in DIRECTORY")
    config = sub.add_parser("config", help="rewrite DIRECTORY's Dask TLS configuration for where it is now "
                                           "(after copying it to another path)")
    config.add_argument("directory", type=Path)
    args = ap.parse_args(argv)
    from hyq_cosim.tuning.cluster import write_config, write_credentials
    try:
        if args.command == "config":
            print(f"wrote {write_config(args.directory)}; export DASK_CONFIG={args.directory.resolve()}")
            return EXIT_OK
        d = write_credentials(args.directory, hosts=tuple(args.host), days=args.days, overwrite=args.overwrite)
    except ValueError as e:
        return error(str(e))
    print(f"wrote the cluster's credentials to {d}; copy that directory to every machine of the cluster and run,\n"
          f"on each, before dask scheduler / dask worker / python -m hyq_cosim.learn --scheduler tls://HEAD:8786:\n"
          f"    export DASK_CONFIG={d.resolve()}")
    return EXIT_OK

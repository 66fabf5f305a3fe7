"""Credentials for a Dask cluster that only its own machines can use (docs/cluster.md).

A Dask scheduler runs whatever Python a connected client submits, on every worker: over plain ``tcp://``
anyone who reaches its port owns the cluster. :func:`write_credentials` writes a dedicated certificate
authority's certificate and one member certificate and key signed by it, plus a Dask configuration file
that turns on mutual TLS: with ``DASK_CONFIG`` pointing at that directory, ``dask scheduler``,
``dask worker`` and ``python -m hyq_cosim.learn --scheduler tls://HEAD:8786`` all require and present the
member certificate, and a peer without it is refused during the TLS handshake, before it can send anything.
The authority's private key is not kept, so no further member can be signed: to admit another machine,
copy the directory; to revoke, write a new one everywhere.
"""
from __future__ import annotations

import datetime
import ipaddress
import logging
import os
import socket
import time
from pathlib import Path
from urllib.parse import urlsplit

log = logging.getLogger(__name__)

CA_FILE, CERT_FILE, KEY_FILE, CONFIG_FILE = "ca.pem", "member.pem", "member-key.pem", "hyq-cosim-tls.yaml"
ROLES = ("scheduler", "worker", "client")


def tls_config(directory: str | Path) -> dict[str, object]:
    """The Dask configuration (flat keys, for ``dask.config.set``) of mutual TLS with the credentials in
    ``directory``: encryption required, every role presenting the member certificate."""
    d = Path(directory).resolve()
    config: dict[str, object] = {"distributed.comm.require-encryption": True,
                                 "distributed.comm.tls.ca-file": str(d / CA_FILE)}
    for role in ROLES:
        config[f"distributed.comm.tls.{role}.cert"] = str(d / CERT_FILE)
        config[f"distributed.comm.tls.{role}.key"] = str(d / KEY_FILE)
    return config


def security(directory: str | Path):
    """A ``distributed.security.Security`` of the credentials in ``directory`` (for ``Client(address,
    security=...)``)."""
    from distributed.security import Security
    d = Path(directory)
    _check_directory(d)
    return Security(tls_ca_file=str(d / CA_FILE), tls_client_cert=str(d / CERT_FILE),
                    tls_client_key=str(d / KEY_FILE), tls_scheduler_cert=str(d / CERT_FILE),
                    tls_scheduler_key=str(d / KEY_FILE), tls_worker_cert=str(d / CERT_FILE),
                    tls_worker_key=str(d / KEY_FILE), require_encryption=True)


def _check_directory(d: Path) -> None:
    missing = [name for name in (CA_FILE, CERT_FILE, KEY_FILE) if not (d / name).is_file()]
    if missing:
        raise ValueError(f"{d}: no cluster credentials ({', '.join(missing)} missing); "
                         f"write them with: python -m hyq_cosim.cluster certs {d}")


def _yaml(config: dict[str, object]) -> str:
    """The flat keys as Dask's nested YAML (only what :func:`tls_config` produces: strings and a bool)."""
    tree: dict = {}
    for key, value in config.items():
        node = tree
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    lines = []

    def emit(node, indent):
        for key, value in node.items():
            if isinstance(value, dict):
                lines.append(f"{' ' * indent}{key}:")
                emit(value, indent + 2)
            else:
                text = "true" if value is True else "false" if value is False else f'"{value}"'
                lines.append(f"{' ' * indent}{key}: {text}")
    emit(tree, 0)
    return "\n".join(lines) + "\n"


def write_credentials(directory: str | Path, *, hosts: tuple[str, ...] = (), days: int = 365,
                      overwrite: bool = False) -> Path:
    """Write ``ca.pem``, ``member.pem``, ``member-key.pem`` (owner-only) and ``hyq-cosim-tls.yaml`` into
    ``directory``; ``hosts`` (names or IP addresses) go into the certificate's subject alternative names
    (informational: Dask checks the authority, not host names). Returns the directory."""
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError:
        raise ValueError("cluster credentials need the cryptography package: pip install 'hyq-cosim[cluster]'") from None
    if isinstance(days, bool) or not isinstance(days, int) or days < 1:
        raise ValueError(f"days = {days!r}: need a whole number of days, at least 1")
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise ValueError(f"{d} is an existing file; give a directory for the credentials")
    existing = [name for name in (CA_FILE, CERT_FILE, KEY_FILE, CONFIG_FILE) if (d / name).exists()]
    if existing and not overwrite:
        raise ValueError(f"{d} already holds {', '.join(existing)}; a new authority would lock out every machine "
                         f"holding the old one: pass overwrite=True (--overwrite) to replace them")
    names = []
    for host in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    now = datetime.datetime.now(datetime.timezone.utc)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)  # small clock skews

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "hyq-cosim cluster authority")])
    ca_cert = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
               .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
               .not_valid_before(start).not_valid_after(end)
               .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
               .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                            data_encipherment=False, key_agreement=False, key_cert_sign=True,
                                            crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
               .sign(ca_key, hashes.SHA256()))

    key = ec.generate_private_key(ec.SECP256R1())
    builder = (x509.CertificateBuilder()
               .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "hyq-cosim cluster member")]))
               .issuer_name(ca_name).public_key(key.public_key()).serial_number(x509.random_serial_number())
               .not_valid_before(start).not_valid_after(end)
               .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
               .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                              critical=False))
    if names:
        builder = builder.add_extension(x509.SubjectAlternativeName(names), critical=False)
    cert = builder.sign(ca_key, hashes.SHA256())

    d.mkdir(parents=True, exist_ok=True)
    (d / CA_FILE).write_bytes(ca_cert.public_bytes(serialization.Encoding.PEM))
    (d / CERT_FILE).write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_path = d / KEY_FILE
    key_path.unlink(missing_ok=True)
    # created owner-only, never world-readable even for a moment
    fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                  serialization.NoEncryption()))
    write_config(d)
    return d


def write_config(directory: str | Path) -> Path:
    """(Re)write ``hyq-cosim-tls.yaml`` for the credentials where they are now (the file holds absolute
    paths: run this after copying the directory to another path on another machine)."""
    d = Path(directory)
    _check_directory(d)
    path = d / CONFIG_FILE
    path.write_text(f"# mutual TLS for the hyq-cosim Dask cluster: export DASK_CONFIG={d.resolve()}\n"
                    + _yaml(tls_config(d)))
    return path


def check_scheduler_address(address: str) -> None:
    """A ``tls://`` address needs the cluster's credentials in the Dask configuration: say so before
    connecting (Dask's own message is a TLS error deep in the stack). Plain ``tcp://`` beyond this
    machine is allowed but warned about: anyone reaching that port runs code on the workers."""
    if address.startswith("tcp://"):
        host = urlsplit(address).hostname or ""
        try:
            loopback = ipaddress.ip_address(host).is_loopback
        except ValueError:
            loopback = host == "localhost"
        if not loopback:
            log.warning("scheduler %s: plain tcp:// lets anyone who reaches it run code on the workers; "
                        "use tls:// with python -m hyq_cosim.cluster certs (docs/cluster.md)", address)
        return
    if not address.startswith("tls://"):
        return
    import dask.config
    if not (dask.config.get("distributed.comm.tls.ca-file", None)
            and dask.config.get("distributed.comm.tls.client.cert", None)):
        raise ValueError(f"scheduler = {address!r}: a TLS cluster needs its credentials; write them once with "
                         f"`python -m hyq_cosim.cluster certs DIR`, copy DIR to every machine and export "
                         f"DASK_CONFIG=DIR (docs/cluster.md)")


NEEDS_DASK = "scheduler: rollouts on a Dask cluster need dask.distributed: pip install 'hyq-cosim[cluster]'"


def no_scheduler_error(address: str, exc: OSError):
    """The one error of a scheduler address where nothing answers (what to start, or to run locally)."""
    from hyq_cosim.processes import WorkerStartError
    return WorkerStartError(f"scheduler = {address}: no Dask scheduler answered there ({exc}); start one with "
                            "`dask scheduler` and its workers with `dask worker ADDRESS` (docs/cluster.md), check "
                            "the address, or run on local processes with --workers N instead")


def probe_scheduler(address: str | None) -> None:
    """Before a command makes its output directory: a scheduler address where nothing listens is
    :func:`no_scheduler_error` (Dask's client found it only after the directory was claimed). Connections
    are retried as the client retries them, up to Dask's connect timeout (``distributed.comm.timeouts.connect``,
    30 s), so a scheduler started just before the command is found. Only the port is tried (the client's
    handshake checks the rest); ``inproc://`` and other transports are left to the client."""
    if not address:
        return
    try:
        import dask.config
        import distributed  # noqa: F401  (the client the rollouts will need)
        from dask.utils import parse_timedelta
    except ImportError:
        raise ValueError(NEEDS_DASK) from None
    check_scheduler_address(address)               # tls:// without credentials: said now
    scheme, sep, rest = address.partition("://")
    if not sep:                                    # HOST:PORT: Dask's default transport, tcp
        scheme, rest = "tcp", address
    if scheme.lower() not in ("tcp", "tls"):
        return
    parts = urlsplit(f"tcp://{rest}")
    try:
        port = parts.port
    except ValueError:
        raise ValueError(f"scheduler = {address!r}: the port must be a number in 0-65535 (an IPv6 host goes in "
                         "brackets: tcp://[::1]:8786)") from None
    if port is None or not parts.hostname:
        raise ValueError(f"scheduler = {address!r}: give the host and port, e.g. tcp://127.0.0.1:8786 (a Dask "
                         "scheduler listens on 8786 unless started with --port)")
    deadline = time.monotonic() + parse_timedelta(dask.config.get("distributed.comm.timeouts.connect"), "s")
    delay = 0.05
    while True:
        try:
            socket.create_connection((parts.hostname, port), timeout=max(0.1, deadline - time.monotonic())).close()
            return
        except socket.gaierror as exc:             # the host name does not resolve: no retry helps
            raise no_scheduler_error(address, exc) from None
        except OSError as exc:
            if time.monotonic() + delay >= deadline:
                raise no_scheduler_error(address, exc) from None
            time.sleep(delay)
            delay = min(2 * delay, 1.0)

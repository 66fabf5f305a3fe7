"""The cluster recipe of docs/cluster.md, on this machine: credentials from ``python -m hyq_cosim.cluster
certs``, a scheduler and a worker started with Dask's own command-line tools as separate processes (as they
would be on other machines, here on 127.0.0.1) with ``DASK_CONFIG`` pointing at the credentials, a
learning run submitted with scheduler=tls://..., the same result as the local run; a client without the
credentials cannot submit anything; nothing is left running."""
import json
import os
import shutil
import ssl
import subprocess
import sys
import time
from pathlib import Path

import pytest

import hyq_cosim

pytest.importorskip("distributed")
pytest.importorskip("cryptography")
psutil = pytest.importorskip("psutil")

import dask.config  # noqa: E402
from distributed import Client  # noqa: E402
from distributed.security import Security  # noqa: E402

from hyq_cosim.tuning.cluster import CA_FILE, CERT_FILE, KEY_FILE, security, tls_config  # noqa: E402


def _dask_command() -> str:
    return shutil.which("dask", path=str(Path(sys.executable).parent)) or "dask"


def _wait_for(condition, what: str, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} within {timeout:g} s")
        time.sleep(0.2)


@pytest.fixture(scope="module")
def credentials(tmp_path_factory):
    """The documented way: the command writes the directory DASK_CONFIG points at."""
    d = tmp_path_factory.mktemp("cluster-credentials")
    done = subprocess.run([sys.executable, "-m", "hyq_cosim.cluster", "certs", str(d), "--host", "127.0.0.1"],
                          env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert (d / KEY_FILE).stat().st_mode & 0o077 == 0, "the private key is readable by others"
    return d


@pytest.fixture(scope="module")
def cluster(credentials, tmp_path_factory):
    """``dask scheduler`` and one ``dask worker`` (nanny and worker process) with DASK_CONFIG set, as
    the recipe has it; yields the scheduler's tls:// address. Every process of the tree, the nanny's
    worker included, is gone afterwards."""
    tmp = tmp_path_factory.mktemp("cluster")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path), "DASK_CONFIG": str(credentials)}
    scheduler_file = tmp / "scheduler.json"
    dask = _dask_command()
    procs = []
    try:
        procs.append(subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                       "--scheduler-file", str(scheduler_file)],
                                      env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        # generous deadlines (a loaded machine starts Python processes slowly); the file counts once it
        # parses: the scheduler may be caught half-way through writing it
        def scheduler_address():
            try:
                return json.loads(scheduler_file.read_text())["address"]
            except (FileNotFoundError, ValueError, KeyError):
                return None
        _wait_for(lambda: scheduler_address() or procs[0].poll() is not None, "the scheduler wrote its file", 300)
        assert procs[0].poll() is None, "the scheduler exited"
        address = scheduler_address()
        assert address.startswith("tls://127.0.0.1:"), address
        procs.append(subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--no-dashboard", "--host",
                                       "127.0.0.1", "--local-directory", str(tmp / "w0")],
                                      env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        with Client(address, security=security(credentials), timeout=300) as client:
            client.wait_for_workers(1, timeout=300)
        yield address
    finally:
        tree = []
        for p in procs:
            try:
                tree += [p.pid] + [c.pid for c in psutil.Process(p.pid).children(recursive=True)]
            except psutil.NoSuchProcess:
                pass
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=60)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        _wait_for(lambda: not [pid for pid in tree if psutil.pid_exists(pid)
                               and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE],
                  "every scheduler and worker process ended", timeout=60)


def _write_marker(path):
    """What an intruder submits: proof that it ran on a worker."""
    Path(path).write_text("ran")
    return "ran"


def _other_authority(tmp_path):
    """Credentials of another cluster (a self-made CA and member): signed, but not by this cluster."""
    other = tmp_path / "other"
    subprocess.run([sys.executable, "-m", "hyq_cosim.cluster", "certs", str(other)], check=True, timeout=300,
                   env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}, capture_output=True)
    return other


def test_only_a_client_with_the_cluster_credentials_can_submit_work(cluster, credentials, tmp_path):
    """A scheduler started the documented way refuses (at the TLS handshake) every client without the
    member certificate: plain tcp:// to its port, TLS trusting the cluster's public CA but presenting no
    certificate, and a certificate from another authority. Catches a recipe that listens on tcp://, or TLS
    without client authentication (then anyone who has ca.pem is in)."""
    marker = tmp_path / "intruder-ran"
    with Client(cluster, security=security(credentials), timeout=120) as client:      # the cluster's own
        assert client.submit(_write_marker, str(tmp_path / "member-ran"), pure=False).result(timeout=120) == "ran"
    assert (tmp_path / "member-ran").read_text() == "ran"

    host, port = cluster.removeprefix("tls://").rsplit(":", 1)
    with dask.config.set({"distributed.comm.timeouts.connect": "5s"}):
        # plain TCP to the TLS port
        with pytest.raises((OSError, TimeoutError)):
            with Client(f"tcp://{host}:{port}", timeout=10) as client:
                client.submit(_write_marker, str(marker), pure=False).result(timeout=30)
        # TLS that trusts the cluster's CA but presents another authority's certificate
        other = _other_authority(tmp_path)
        intruder = Security(tls_ca_file=str(credentials / CA_FILE), tls_client_cert=str(other / CERT_FILE),
                            tls_client_key=str(other / KEY_FILE), require_encryption=True)
        with pytest.raises((OSError, TimeoutError)):
            with Client(cluster, security=intruder, timeout=10) as client:
                client.submit(_write_marker, str(marker), pure=False).result(timeout=30)
    # TLS trusting the cluster's CA, no client certificate at all: the server ends the handshake
    context = ssl.create_default_context(cafile=str(credentials / CA_FILE))
    context.check_hostname = False
    import socket
    with socket.create_connection((host, int(port)), timeout=30) as raw:
        with pytest.raises((ssl.SSLError, ConnectionError)):
            with context.wrap_socket(raw) as tls:
                tls.sendall(b"\0" * 64)     # TLS 1.3: the server's refusal arrives on the first read
                if not tls.recv(1):
                    raise ConnectionError("closed by the scheduler")
    assert not marker.exists(), "a client without the credentials ran code on a worker"


def test_a_tls_scheduler_without_credentials_is_a_clear_error_before_connecting(tmp_path):
    """Without DASK_CONFIG, tls:// would fail deep in Dask's TLS code; the runner says what to do."""
    from hyq_cosim.tuning.runner import RolloutRunner
    with pytest.raises(ValueError, match="credentials.*hyq_cosim.cluster certs"):
        RolloutRunner(_write_marker, scheduler="tls://127.0.0.1:1")


def test_learning_on_a_cluster_of_separate_worker_processes_matches_the_local_run(cluster, credentials, tmp_path):
    kw = dict(groups=["gait"], max_rollouts=6, rollout_duration=2.5, heldout_duration=2.5, seed=3, progress=False)
    with dask.config.set(tls_config(credentials)):          # what DASK_CONFIG gives the submitting process
        remote = hyq_cosim.learn("flat-0.5", scheduler=cluster, out=tmp_path / "remote", **kw)
    local = hyq_cosim.learn("flat-0.5", workers=1, out=tmp_path / "local", **kw)
    assert remote.summary["learned_params"] == local.summary["learned_params"]
    assert remote.summary["rollouts"] == local.summary["rollouts"]


def test_plain_tcp_beyond_this_machine_is_warned_about(caplog):
    """tcp:// to another host lets anyone on the way run code on the workers: say so; loopback is fine."""
    from hyq_cosim.tuning.cluster import check_scheduler_address
    with caplog.at_level("WARNING", logger="hyq_cosim.tuning.cluster"):
        check_scheduler_address("tcp://127.0.0.1:8786")
        check_scheduler_address("tcp://localhost:8786")
        assert not caplog.records
        check_scheduler_address("tcp://10.0.0.7:8786")
    assert len(caplog.records) == 1 and "tls://" in caplog.records[0].getMessage()


def _free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_learn_with_no_scheduler_at_the_address_is_one_clear_error_before_its_run_directory(tmp_path, capsys):
    """``learn --scheduler tcp://HOST:PORT`` where nothing listens: exit 1 with one line naming the address and
    what to start (it was Dask's OSError traceback after 30 s), found before the run directory is made (it
    was found after), so the same command, once a scheduler is there, starts the learning."""
    from hyq_cosim.commands.learn import main
    address = f"tcp://127.0.0.1:{_free_port()}"
    with dask.config.set({"distributed.comm.timeouts.connect": "2s"}):
        code = main(["--scheduler", address, "--out", str(tmp_path / "run"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1
    assert f"scheduler = {address}: no Dask scheduler answered there" in err and "dask scheduler" in err
    assert "Traceback" not in err
    assert not (tmp_path / "run").exists()          # found before the directory was made (it was after)


@pytest.mark.parametrize("command, argv", [
    ("library", ["build", "--out", "{out}/lib.json"]), ("transfer", ["--policy", "{params}", "--out", "{out}/t"]),
    ("fidelity", ["--out", "{out}/f"]), ("study", ["tables", "--out", "{out}/s"]),
    ("study", ["efficiency", "--quick", "--out", "{out}/e"]), ("learn", ["--repeat", "2", "--out", "{out}/r"]),
    ("library", ["check", "{library}", "--contexts", "flat=0.35", "--out", "{out}/c"])])
def test_every_command_on_a_cluster_finds_no_scheduler_before_it_makes_its_directory(command, argv, tmp_path, capsys):
    """An address where nothing listens: one line, exit 1, no directory made (library, transfer, fidelity,
    study and learn --repeat made their directories first, and a library build its runs directory)."""
    import importlib
    from hyq_cosim.cosim.scenario import load_scenario, write_params
    write_params(tmp_path / "params.toml", load_scenario("flat-0.5").baseline)
    main = importlib.import_module(f"hyq_cosim.commands.{command}").main
    address = f"tcp://127.0.0.1:{_free_port()}"
    from hyq_cosim.tuning.library import LibraryEntry, PolicyLibrary, context_scenario
    PolicyLibrary([LibraryEntry("flat", v, context_scenario("flat", v).baseline.copy(), {}) for v in (0.2, 0.5)]
                  ).save(tmp_path / "lib.json")
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):     # the probe retries as long
        code = main([*(a.format(out=tmp_path / "out", params=tmp_path / "params.toml", library=tmp_path / "lib.json")
                       for a in argv), "--scheduler", address])
    err = capsys.readouterr().err
    assert code == 1, err
    assert f"scheduler = {address}: no Dask scheduler answered there" in err and "Traceback" not in err
    assert "continue with" not in err and "resume" not in err           # no study or learning was started
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("address, message", [
    ("tcp://127.0.0.1", "give the host and port"), ("tcp://127.0.0.1:99999", "a number in 0-65535"),
    ("tcp://::1:8786", "IPv6 host goes in brackets")])
def test_a_malformed_scheduler_address_is_refused_before_any_connection(address, message):
    from hyq_cosim.tuning.cluster import probe_scheduler
    with pytest.raises(ValueError, match=message):
        probe_scheduler(address)


def test_the_probe_finds_a_scheduler_that_starts_listening_while_it_waits_and_takes_an_address_without_scheme():
    """A script that starts `dask scheduler &` and the command at once: Dask's client retries a refused
    connection up to its connect timeout, and so must the probe (one attempt would call it absent)."""
    import socket
    import threading
    import time
    from hyq_cosim.tuning.cluster import probe_scheduler
    port = _free_port()
    server = socket.socket()
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)

    def listen_later():
        time.sleep(0.3)
        server.bind(("127.0.0.1", port))
        server.listen()
    late = threading.Thread(target=listen_later)
    late.start()
    try:
        with dask.config.set({"distributed.comm.timeouts.connect": "20s"}):
            probe_scheduler(f"127.0.0.1:{port}")         # no scheme: Dask's default, tcp
    finally:
        late.join()
        server.close()


def test_workers_and_scheduler_together_are_refused_by_every_command_that_takes_both(capsys):
    """--workers N with --scheduler ADDR: one of them would be ignored silently (the scheduler won); argparse
    refuses the pair, as study always did."""
    import importlib
    for command, argv in (("learn", []), ("transfer", ["--policy", "x", "--out", "o"]), ("fidelity", []),
                          ("library", ["build", "--out", "o.json"]), ("study", ["tables"])):
        main = importlib.import_module(f"hyq_cosim.commands.{command}").main
        with pytest.raises(SystemExit) as done:
            main([*argv, "--workers", "2", "--scheduler", "tcp://127.0.0.1:8786"])
        assert done.value.code == 2, command
        assert "not allowed with argument" in capsys.readouterr().err, command

"""A trial's ways out besides the end: a set-up that fails releases what it had opened, and Ctrl-C /
SIGTERM during a rehearsal end the command through the fail-safe exit with 130 / 143 and no process left."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

import hyq_cosim.trials.trial as trial_module
from hyq_cosim.cosim.master import CoSimulation
from hw.nodes import SimulatedRobot

REPO = Path(__file__).resolve().parent.parent


def test_a_failing_set_up_closes_the_buses_the_simulated_robot_and_the_log(monkeypatch, tmp_path):
    """Catches a set-up failure (here the bus master refusing to start) that leaves the CAN buses open,
    the simulated boards and the co-simulation's FMU instances alive, or the BLF log unfinished."""
    opened_buses, closed = [], []
    real_bus = can.Bus

    def recorded_bus(*args, **kwargs):
        bus = real_bus(*args, **kwargs)
        opened_buses.append(bus)
        return bus

    def refusing_master(*args, **kwargs):
        raise RuntimeError("bus master refused to start")

    for cls, name in ((SimulatedRobot, "simulated robot"), (CoSimulation, "co-simulation"),
                      (can.BLFWriter, "BLF log")):
        method = "stop" if cls is can.BLFWriter else "close"
        original = getattr(cls, method)

        def spy(self, *args, _original=original, _name=name, **kwargs):
            closed.append(_name)
            return _original(self, *args, **kwargs)
        monkeypatch.setattr(cls, method, spy)
    monkeypatch.setattr(trial_module.can, "Bus", recorded_bus)
    monkeypatch.setattr(trial_module, "BusMaster", refusing_master)
    with pytest.raises(RuntimeError, match="bus master refused"):
        trial_module.rehearse("flat-0.5", duration=0.5, out=tmp_path / "trial")
    # the trial's four buses, the simulated boards' and the CANopen networks': every one shut down
    assert len(opened_buses) >= 4 and [bus.channel_info for bus in opened_buses if not bus._is_shutdown] == []
    assert {"simulated robot", "co-simulation", "BLF log"} <= set(closed), closed
    list(can.BLFReader(str(tmp_path / "trial" / "frames.blf")))      # a finished, readable log


def test_a_rehearsal_on_a_starved_host_waits_for_a_late_sdo_answer(monkeypatch, tmp_path):
    """The simulated boards answer SDO from threads of this process, so a host that does not schedule them
    (a shared CI machine) delays an answer and never loses it. Here one board's first answer comes 0.8 s
    late: past canopen's 0.3 s and its one retry, which failed a CI run with "LF KFE: SDO failed (No SDO
    response received)". A rehearsal must wait for it, and start."""
    from hw.nodes import _SdoNode
    original = _SdoNode._on_sdo
    delayed = []

    def starved(self, can_id, data, timestamp):
        if self.board.leg == 0 and self.board.node == 3 and not delayed:
            delayed.append(can_id)
            time.sleep(0.8)
        return original(self, can_id, data, timestamp)
    monkeypatch.setattr(_SdoNode, "_on_sdo", starved)
    result = trial_module.rehearse("flat-0.5", duration=0.2, out=tmp_path / "trial")
    assert delayed, "the delay was never applied: the test no longer exercises a late answer"
    assert result.status == "ok", result.summary.get("cause")


def _children(pid: int) -> list[int]:
    kids = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            kids += [int(c) for c in (task / "children").read_text().split()]
        except FileNotFoundError:
            continue
    return kids


def _group_members(pgid: int) -> list[int]:
    """Live processes of a process group (a child the trial started stays in it, even once re-parented)."""
    members = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (FileNotFoundError, ProcessLookupError):
            continue
        if fields[0] != "Z" and int(fields[2]) == pgid:
            members.append(int(stat.parent.name))
    return members


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except FileNotFoundError:
        return False


# A command started in the background by a non-interactive shell (`cmd &` in a script, a CI job runner)
# inherits SIGINT ignored, and Python then installs no KeyboardInterrupt handler: the SIGINT case starts
# the trial that way, so it fails unless the command installs its own handler (it once ran on for the
# whole --duration under a coverage run started like that). SIGTERM's handler is always the command's.
IGNORING_SIGINT = ("import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_IGN); "
                   "os.execv(sys.executable, [sys.executable, *sys.argv[1:]])")


@pytest.mark.parametrize("sig, code, word", [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")],
                         ids=["SIGINT", "SIGTERM"])
def test_a_signal_ends_a_rehearsal_through_the_fail_safe_exit(tmp_path, sig, code, word):
    """Catches a signal that kills the trial mid-loop (no HOLD, no summary, exit -2 / -15), a wrong exit
    code, helper processes that outlive it, and a SIGINT the trial ignores because it inherited SIGINT
    ignored (a background job of a script). The signal is sent once the cyclic loop logs frames."""
    out = tmp_path / "trial"
    # faulthandler: if the trial does not end, SIGABRT makes it print every thread's stack for the report
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), *sys.path]), "PYTHONFAULTHANDLER": "1"}
    command = ["-m", "hyq_cosim.trial", "--rehearse", "--duration", "60", "--out", str(out)]
    if sig == signal.SIGINT:
        command = ["-c", IGNORING_SIGINT, *command]
    proc = subprocess.Popen([sys.executable, *command], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)     # its own process group: leftovers can be found
    try:
        log = out / "frames.blf"
        deadline = time.monotonic() + 300
        while proc.poll() is None and time.monotonic() < deadline:
            # beyond its header, the BLF log holds a first container of frames: the boards are talking
            if log.exists() and log.stat().st_size > 4096:
                break
            time.sleep(0.1)
        assert proc.poll() is None, proc.communicate()
        helpers = _children(proc.pid)
        proc.send_signal(sig)
        try:
            stdout, stderr = proc.communicate(timeout=300)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGABRT)
            stacks = proc.communicate(timeout=60)[1]
            pytest.fail(f"no exit within 300 s of {sig.name}; the trial's threads were at:\n{stacks[-6000:]}")
    finally:
        if proc.poll() is None:                  # the test failed before the trial ended: end its group
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == code, stderr
    assert f"{word}: the boards were sent HOLD and shut down" in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == word and 0 < summary["duration_s"] < 60
    gone_by = time.monotonic() + 30
    while (any(_alive(p) for p in helpers) or _group_members(proc.pid)) and time.monotonic() < gone_by:
        time.sleep(0.1)
    assert not [p for p in helpers if _alive(p)] and not _group_members(proc.pid), "processes outlived the trial"


def test_a_rehearsal_drops_its_sdo_transport_once_the_boards_are_configured(tmp_path):
    """python-can's virtual bus copies every frame to every other bus on its channel. With the master's
    and the boards' SDO networks left connected, each SYNC, setpoint and feedback frame went to three
    listeners instead of one, and the networks' threads handled every one: 0.6x the CPU time without
    them, the results bit for bit the same (measured on a 4 s rehearsal). Catches a rehearsal that
    keeps them connected through the cyclic phase."""
    from can.interfaces import virtual
    listeners: list[int] = []

    def count(k, master, sim):
        if k == 10:
            listeners.extend(len(virtual.channels[bus.channel_id]) for bus in master.buses)
    result = trial_module.rehearse("flat-0.5", duration=0.1, out=tmp_path / "trial", inject=count)
    assert result.status == "ok"
    assert listeners == [2, 2, 2, 2]                    # per leg's channel: the master's bus and the boards'


def test_a_rehearsal_that_ends_in_hold_says_its_cause_in_the_summary(tmp_path):
    """summary.json's cause says which fault held the boards (it was empty: only the status string named
    the fault's kind, not its detail)."""
    import json

    def trip(k, master, sim):
        if k == 10:
            master.supervisor.trip(master.t, "test_fault", "tripped by the test at cycle 10")
    result = trial_module.rehearse("flat-0.5", duration=0.2, out=tmp_path / "trial", inject=trip)
    assert result.status == "hold: test_fault"
    saved = json.loads((tmp_path / "trial" / "summary.json").read_text())
    assert saved["cause"] == "test_fault: tripped by the test at cycle 10"

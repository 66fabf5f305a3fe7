"""The real-time loop measured on this machine: :func:`measure_realtime`.

Two set-ups, both the real :class:`hw.master.BusMaster` loop on a :class:`hw.realtime.WallClock`:

- ``boards=False`` (master alone): four buses with nothing on the other end. The master does all of a
  cycle's work (SYNC, heartbeats, waits, collecting, checks of the setpoints, five setpoint frames per
  leg) except the feedback supervision, which has nothing to supervise and would end the run at once.
- ``boards=True``: the 12 simulated boards (``hw.nodes``, an :class:`~hw.nodes.IdealJointPlant`) in a
  separate process on the wall clock, connected by four kernel socket pairs (one per leg; a frame is
  one datagram, like a SocketCAN frame), with the full supervision on.

The figures: achieved cycle rate, missed ticks (skipped because a cycle started more than a period
late), late setpoints (ready after their deadline, not sent), the p99 and max period, lateness and work
time. The robot's numbers come from the caller.
"""
from __future__ import annotations

import multiprocessing
import os
import select
import socket
import struct
import time

import can
import numpy as np

from . import protocol as P
from .master import BusMaster, StartupError
from .realtime import RealTimeConfig, WallClock
from .safety import Layout, Limits

_WIRE = struct.Struct("<IB8s")


class SocketPairBus(can.BusABC):
    """One end of a CAN bus between two processes: a SOCK_SEQPACKET socket, a frame per datagram."""

    def __init__(self, sock: socket.socket, channel: str = "socketpair", **kwargs):
        self._sock = sock
        self._sock.setblocking(False)
        super().__init__(channel=channel, **kwargs)
        self.channel_info = channel

    def send(self, msg: can.Message, timeout=None) -> None:
        data = bytes(msg.data)
        try:
            self._sock.send(_WIRE.pack(msg.arbitration_id, len(data), data))
        except (BlockingIOError, OSError) as exc:
            raise can.CanOperationError(f"socket pair: {exc}") from exc

    def _recv_internal(self, timeout):
        try:
            try:
                raw = self._sock.recv(_WIRE.size)
            except BlockingIOError:
                if not timeout:
                    return None, False
                ready, _, _ = select.select([self._sock], [], [], timeout)
                if not ready:
                    return None, False
                raw = self._sock.recv(_WIRE.size)
        except OSError as exc:                    # the other end has gone: the bus is down
            raise can.CanOperationError(f"socket pair: {exc}") from exc
        if not raw:
            return None, False
        cid, dlc, data = _WIRE.unpack(raw)
        return can.Message(arbitration_id=cid, data=data[:dlc], is_extended_id=False, timestamp=time.time()), False

    def shutdown(self) -> None:
        super().shutdown()
        self._sock.close()


def _boards_process(socks, q0, lower, upper, torque, hold_kp, hold_kd, duration, ready, stop, result,
                    fifo_priority):
    from .nodes import IdealJointPlant, SimulatedRobot
    from .realtime import realtime_section
    buses = [SocketPairBus(s, channel=f"boards-leg{k}") for k, s in enumerate(socks)]
    robot = SimulatedRobot([], IdealJointPlant(q0), sdo=False, buses=buses, disabled_gains=(hold_kp[0], hold_kd[0]))
    try:
        robot.configure(lower, upper, torque, hold_kp, hold_kd)
        granted = {}
        with realtime_section(RealTimeConfig(fifo_priority=fifo_priority), granted):
            ready.set()
            try:
                result.update(robot.serve_realtime(duration, stop))
            except can.CanError:                  # the master's end closed: the run is over
                pass
        result["realtime"] = granted
    finally:
        robot.close()


class _TimingOnlyMaster(BusMaster):
    """The master loop without feedback supervision (nothing answers): for timing the loop only."""

    def _check_cycle(self) -> None:
        pass

    def shutdown(self, confirm_timeout: float = 0.0, held: bool = False) -> bool:
        self.active = False
        if not held:
            self.hold_at_once()
        self.nmt(P.NMT.PRE_OPERATIONAL)
        self._leave_realtime()
        return True


def measure_realtime(duration: float, limits: Limits, layout: Layout, q0, *, boards: bool,
                     realtime: RealTimeConfig | None = None, period: float = P.CYCLE_PERIOD) -> dict:
    """Run the real-time loop for ``duration`` s and return its figures (see the module docstring):
    ``achieved_rate_hz``, ``missed_ticks``, ``late_setpoints``, ``missed_deadlines``, ``missed_fraction``,
    ``period_p99_ms``, ``period_max_ms``, ``lateness_*``, ``work_*``, plus ``reason`` (how the run ended;
    with boards ``startup failed: ...`` when the wall-clock start-up did, e.g. a starved boards' process
    missing its own watchdogs), ``load_average`` (1-minute, before and after) and, with boards, their late ticks."""
    q0 = np.asarray(q0, float)
    cycles = int(round(duration / period))
    z = np.zeros(limits.n_joints)
    setpoints = (np.clip(q0, limits.lower + limits.soft_margin, limits.upper - limits.soft_margin), z, z,
                 limits.hold_kp, limits.hold_kd)
    load_before = os.getloadavg()[0]
    out: dict = {"mode": "master + boards in another process" if boards else "master alone",
                 "duration_s": duration, "period_ms": 1e3 * period}
    if not boards:
        buses = [can.Bus(interface="virtual", channel=f"hw-bench-{os.getpid()}-{id(out)}-{k}",
                         receive_own_messages=False) for k in range(len(layout.legs))]
        with _TimingOnlyMaster(buses, limits, layout, clock=WallClock(), realtime=realtime, period=period) as m:
            m.active, m.control_word, m._startup = True, int(P.Control.ACTIVATE), False
            report = m.run(lambda k, fb: setpoints, cycles)
        out.update(report.stats, reason=report.reason)
    else:
        ctx = multiprocessing.get_context("spawn")
        pairs = [socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET) for _ in layout.legs]
        ready, stop, manager = ctx.Event(), ctx.Event(), ctx.Manager()
        result = manager.dict()
        proc = ctx.Process(target=_boards_process, daemon=True,
                           args=([b for _, b in pairs], q0, limits.lower, limits.upper, limits.torque,
                                 limits.hold_kp, limits.hold_kd, duration + 30.0, ready, stop, result,
                                 realtime.fifo_priority if realtime else None))
        proc.start()
        for _, b in pairs:
            b.close()
        try:
            if not ready.wait(30.0):
                raise RuntimeError("the boards' process did not start within 30 s")
            buses = [SocketPairBus(a, channel=f"master-leg{k}") for k, (a, _) in enumerate(pairs)]
            with BusMaster(buses, limits, layout, clock=WallClock(), realtime=realtime, period=period) as m:
                try:
                    m.wait_heartbeats()
                    m.enable()
                except StartupError as exc:      # a starved boards' process misses its own watchdogs
                    out.update(cycles=0, reason=f"startup failed: {exc}")
                else:
                    report = m.run(lambda k, fb: setpoints, cycles)
                    out.update(report.stats, reason=report.reason,
                               faults=[f"{f.cause}: {f.detail}" for f in report.faults])
        finally:
            stop.set()
            proc.join(10.0)
            if proc.is_alive():
                proc.kill()
                proc.join()
            out["board_ticks"] = dict(result)
            manager.shutdown()
    out["load_average"] = (load_before, os.getloadavg()[0])
    return out

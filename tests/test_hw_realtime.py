"""Real time, measured honestly (issue 15, Deliver 3 and 4): every 1 ms window of the bus schedule
fits with worst-case stuffing; logs carry wall-clock time beside the nominal cycle; the bench runs the
real loop on the wall clock and leaves no process behind."""
import multiprocessing
import time

import numpy as np
import pytest

from hw import protocol as P
from test_hw_rig import HOME, LAYOUT, LIMITS, rig  # noqa: F401

# the schedule before this change: 1 kHz SYNC and feedback, the setpoints right after SYNC every 4th
# cycle, the IMU every 4th, FB_HYD every 20th, all in the window of their SYNC
OLD_1KHZ = dict(cycle_ms=1, setpoint_every=4, setpoint_windows=(0,), imu_every=4, hydraulic_every=20,
                hydraulic_window=0, pc_heartbeat_window=0, event_reserve=0)


@pytest.mark.parametrize("leg_bus", [dict(imu=True), dict(imu=False), dict(imu=True, torque_mode=True)],
                         ids=["leg 0 (IMU)", "legs 1-3", "torque mode"])
def test_every_1ms_window_of_the_schedule_fits_with_worst_case_stuffing(leg_bus):
    cfg = P.BusLoadConfig(**leg_bus)
    result = P.check_bus_schedule(cfg)
    loads = P.window_loads(cfg)
    assert loads.size == 20 and result["windows"] == 20          # the 20 ms hyperperiod
    assert loads.max() <= 1000 and result["window_bits_max"] == loads.max()
    # by hand, leg 0: SYNC 55 + 3 FB 405 + IMU 135 + PC heartbeat 65 + reserve (3 heartbeats 195, one
    # 8-byte event 135) = 990 in the heartbeat's window 0; setpoints 3 x 135 + 2 x 115 + reserve = 965
    if leg_bus == dict(imu=True):
        assert loads[0] == 55 + 405 + 135 + 65 + 195 + 135
        assert loads[1] == loads[2] == 635 + 330
        assert loads[3] == 405 + 330                             # FB_HYD, 3 ms after every 5th SYNC


def test_the_old_1khz_schedule_passed_on_average_but_overflowed_windows():
    cfg = P.BusLoadConfig(**OLD_1KHZ)
    assert P.bus_load(cfg)["load"] == pytest.approx(0.68575)     # what the average-only check accepted
    loads = P.window_loads(cfg)
    assert np.mean(loads > 1000) == pytest.approx(0.25)          # every setpoint window: 1095 bits and more
    with pytest.raises(P.BusLoadError, match="5 of 20 1 ms windows exceed 1000 bit-times"):
        P.check_bus_schedule(cfg)


def test_frame_logs_carry_wall_clock_time_and_the_stats_the_nominal_cycle(rig):
    t_start = time.time()
    report = rig.run(50)
    t_end = time.time()
    stamps = np.array([m.timestamp for _, m in rig.log])
    assert np.all((stamps > t_start - 5) & (stamps < t_end + 1e-3))          # wall clock, not master time
    stats = rig.master.stats
    n = stats.cycles
    assert n == 50 and report.stats["cycles"] == 50
    assert stats.t_nominal[:n] == pytest.approx(np.arange(n) * P.CYCLE_PERIOD)   # the nominal cycle, apart
    assert np.all(np.diff(stats.t_wall[:n]) > 0) and stats.t_wall[0] >= t_start
    assert report.stats["missed_deadlines"] == 0


def test_bench_runs_the_real_loop_on_the_wall_clock_and_leaves_no_process():
    from hw.bench import measure_realtime
    from hw.realtime import RealTimeConfig
    # No figure of the machine's speed is asserted (it is shared and loaded: docs/hw.md has the measured
    # ones). What holds at any load: the loop sleeps to absolute ticks, so it never runs faster than its
    # period, and every tick it did not run is counted as missed, not caught up in a burst.
    alone = measure_realtime(1.0, LIMITS, LAYOUT, HOME, boards=False, realtime=RealTimeConfig(max_lateness=1.0))
    assert alone["reason"] == "completed" and alone["mode"] == "master alone"
    n, missed = alone["cycles"], alone["missed_ticks"]
    assert n == 250
    assert alone["achieved_rate_hz"] <= 250 * 1.01
    span = (n - 1) / alone["achieved_rate_hz"]                       # first SYNC to last [s]
    assert span >= (n - 1 + missed) * P.CYCLE_PERIOD - alone["lateness_max_ms"] * 1e-3
    assert alone["missed_deadlines"] == missed + alone["late_setpoints"]
    assert alone["missed_fraction"] == pytest.approx(alone["missed_deadlines"] / (n + missed))
    assert 0 <= alone["period_p99_ms"] <= alone["period_max_ms"]
    # with the boards in another process, on the wall clock: a process starved by the load misses its own
    # 12 ms watchdogs and the start-up fails (reported, as designed); what must hold is that the boards
    # ran, the outcome is reported, and no process is left behind
    with_boards = measure_realtime(1.0, LIMITS, LAYOUT, HOME, boards=True)
    assert with_boards["mode"] == "master + boards in another process"
    assert with_boards["board_ticks"]["ticks"] > 0
    assert with_boards["reason"].startswith(("completed", "fault: ", "startup failed: ")), with_boards["reason"]
    assert (with_boards["cycles"] > 0) != with_boards["reason"].startswith("startup failed: ")
    assert not multiprocessing.active_children()

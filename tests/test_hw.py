"""CAN protocol, bus master and safety supervisor against simulated boards on python-can buses."""
import json

import can
import cantools
import numpy as np
import pytest

from hw import protocol as P
from hw.master import StartupError
from test_hw_rig import HOME, KD, KP, LOWER, UPPER, Rig, assert_boards_hold, assert_safe_after, rig  # noqa: F401


def test_codec_agrees_with_the_dbc_for_every_frame_and_the_range_ends(rng):
    db = cantools.database.load_file(str(P.DBC_PATH))
    assert db.as_dbc_string() == P.dbc_database().as_dbc_string()      # the shipped DBC is current
    for name, (cob, fields) in P.FRAMES.items():
        can_id = cob + 1 if name in P.PER_NODE else cob
        cases = [[f.limits[0] for f in fields], [f.limits[1] for f in fields],
                 [rng.uniform(*f.limits) for f in fields]]
        for values in cases:
            data = P.pack(name, values)
            ours = P.unpack(name, data)
            theirs = db.decode_message(can_id, data, scaling=True)
            for f, v, o in zip(fields, values, ours):
                assert o == pytest.approx(theirs[f.name], abs=1e-9)
                assert o == pytest.approx(v, abs=f.scale / 2 + 1e-12)
        # beyond the ends the codec saturates instead of wrapping around
        hi = P.unpack(name, P.pack(name, [f.limits[1] * 10 + 1 for f in fields]))
        assert hi == pytest.approx([f.limits[1] for f in fields])


def test_bus_load_against_hand_computed_numbers():
    assert P.frame_bits(8) == 135 and P.frame_bits(8, False) == 111
    assert P.frame_bits(0) == 55 and P.frame_bits(0, False) == 47
    # per 4 ms cycle: SYNC, 3 FB, IMU (leg 0's bus), SP_POS/VEL/TAU (8 bytes), SP_KP/KD (6 bytes);
    # FB_HYD x3 every 20 ms; heartbeats of the PC and the 3 boards every 20 ms
    hand = 250 * (55 + 3 * 135 + 135 + 3 * 135 + 2 * 115) + 50 * 3 * 135 + 50 * 4 * 65
    assert P.bus_load(P.BusLoadConfig())["bits_per_second"] == hand
    assert P.check_bus_schedule(P.BusLoadConfig())["load"] == pytest.approx(hand / 1e6)
    with pytest.raises(P.BusLoadError, match="exceeds the limit 70 %"):
        P.check_bus_schedule(P.BusLoadConfig(boards=12, cycle_ms=1))          # all joints on one bus, 1 kHz
    with pytest.raises(P.BusLoadError):
        P.check_bus_schedule(P.BusLoadConfig(bitrate=500e3))


def test_startup_enable_cyclic_exchange_and_shutdown(rig):
    m = rig.master
    assert np.all(m.fb.status & 0x03 == P.State.ACTIVE)
    target = HOME + 0.05
    report = rig.run(80, setpoints=lambda k, fb: (target, np.zeros(12), np.zeros(12), KP, KD))
    assert report.reason == "completed" and not m.supervisor.faults
    assert np.abs(m.fb.q - target).max() < 0.01                  # the boards track through CAN
    # the documented shutdown: the boards hold (a hydraulic robot must not be dropped) and leave
    # OPERATIONAL, so they take no more setpoints. (The previous shutdown disabled them.)
    assert_boards_hold(rig)
    assert all(b.nmt == P.NMTState.PRE_OPERATIONAL for b in rig.robot.all_boards())
    # the boards' SDO servers took the configuration, and it took effect
    assert rig.robot.local_node(0, 2).sdo[0x2000][1].raw == 15000
    assert rig.robot.boards[0][1].cfg.torque_limit == pytest.approx(150.0)


def assert_tripped(rig, report, cause):
    m = rig.master
    assert report.reason == f"fault: {cause}", (report.reason, m.supervisor.faults)
    assert m.supervisor.faults[0].cause == cause
    assert_safe_after(rig, m.supervisor.faults[0].time)
    assert_boards_hold(rig)


def test_dropped_node_stops_the_startup():
    r = Rig(start=False, silent={(1, 2)})
    try:
        with pytest.raises(StartupError, match="RF HFE"):
            r.master.wait_heartbeats(timeout=0.1)
    finally:
        r.close()


def test_node_that_stops_answering(rig):
    report = rig.run(40, inject=lambda k: k == 10 and rig.robot.silent.add((2, 3)))
    assert_tripped(rig, report, "missing_feedback")


def test_stale_counter(rig):
    rig.robot.stale.add((0, 1))
    assert_tripped(rig, rig.run(40), "stale_feedback")


def test_nan_from_the_controller(rig):
    bad = HOME.copy()
    bad[4] = np.nan
    report = rig.run(20, setpoints=lambda k, fb: (bad if k >= 5 else HOME, np.zeros(12), np.zeros(12), KP, KD))
    assert_tripped(rig, report, "nan_setpoint")


@pytest.mark.parametrize("which, cause", [("tau", "torque_limit"), ("q", "joint_limit"), ("kp", "gain_limit"),
                                          ("jump", "slew_limit")])
def test_setpoint_beyond_limits(rig, which, cause):
    q, tau, kp = HOME.copy(), np.zeros(12), KP.copy()
    if which == "tau":
        tau[7] = 400.0
    elif which == "q":
        q[2] = UPPER[2] + 0.1
    elif which == "kp":
        kp[0] = 1e5
    else:
        q[5] += 0.3
    report = rig.run(20, setpoints=lambda k, fb: (q, np.zeros(12), tau, kp, KD) if k >= 5 else
                     (HOME, np.zeros(12), np.zeros(12), KP, KD))
    assert_tripped(rig, report, cause)


def test_implausible_feedback(rig):
    report = rig.run(20, inject=lambda k: k == 5 and rig.robot.corrupt.__setitem__((3, 1), 2.5))   # a broken encoder
    assert_tripped(rig, report, "implausible_feedback")


def test_estop_frame_holds_everything(rig):
    other = rig.client(2)
    report = rig.run(20, inject=lambda k: k == 5 and other.send(
        can.Message(arbitration_id=P.COB_ESTOP, data=bytes([P.ESTOP_MAGIC, 0x10]), is_extended_id=False)))
    assert_tripped(rig, report, "estop")


def test_heartbeat_timeout(rig):
    report = rig.run(60, inject=lambda k: k == 5 and rig.robot.mute_heartbeat.add((1, 1)))
    assert_tripped(rig, report, "heartbeat_lost")


def test_imu_loss(rig):
    rig.master.require_imu = True
    report = rig.run(30, inject=lambda k: k == 10 and setattr(rig.robot, "imu_silent", True))
    assert_tripped(rig, report, "imu_lost")


class Broken(can.BusABC):
    def __init__(self):
        super().__init__(channel="broken")

    def send(self, msg, timeout=None):
        raise can.CanOperationError("bus-off")

    def _recv_internal(self, timeout):
        return None, False


def test_bus_error(rig):
    good = rig.master.buses[3]
    report = rig.run(20, inject=lambda k: k == 5 and rig.master.buses.__setitem__(3, Broken()))
    assert report.reason == "fault: bus_error"
    rig.master.buses[3] = good                           # (so the rig closes the real one)
    # the other three buses still got the HOLD
    t = rig.master.supervisor.faults[0].time
    legs = {m.channel for _, m in rig.sent(t) if m.arbitration_id == P.COB_SP_POS}
    assert legs == {0, 1, 2}
    assert all(b.state == P.State.HOLD for b in rig.robot.all_boards() if b.leg != 3)


def test_boards_hold_by_themselves_when_setpoints_stop(rig):
    report = rig.run(20, setpoints=lambda k, fb: None if k >= 5 else (HOME, np.zeros(12), np.zeros(12), KP, KD))
    assert report.reason == "fault: node_emcy"           # SYNC continues, setpoints do not: 12 ms deadline
    assert all(b.flags & P.STATUS_RPDO_TIMEOUT for b in rig.robot.all_boards())
    assert any(code == P.EMCY_RPDO_TIMEOUT for _, _, code in rig.master.emcy)
    assert_boards_hold(rig)


@pytest.fixture(scope="module")
def rehearsal(tmp_path_factory):
    import hyq_cosim
    out = tmp_path_factory.mktemp("trial")
    result = hyq_cosim.rehearse("flat-0.5", duration=4.0, out=out)
    return out, result.summary


def test_rehearsal_trots_through_can_like_the_direct_cosimulation(rehearsal):
    from hyq_cosim.tuning.evaluate import evaluate_rollout
    from hyq_cosim.cosim.scenario import load_scenario
    out, summary = rehearsal
    assert summary["status"] == "ok" and not summary["faults"]
    assert summary["mode"] == "rehearsal" and summary["frames_sent"] > 10000
    s = load_scenario("flat-0.5").with_overrides(duration=4.0)
    direct = evaluate_rollout(s, s.params, s.model.terrain.seed)
    assert summary["mean_speed_mps"] == pytest.approx(direct["mean_speed_mps"], rel=0.05)
    # quantisation of the frames and one cycle of feedback latency: the costs agree within 10 %
    assert summary["cost_terms"]["total"] == pytest.approx(direct["cost"], rel=0.10)
    for name in ("r_e", "r_tau"):
        assert summary["cost_terms"][name] == pytest.approx(direct["terms"][name], rel=0.10)
    for name in ("summary.json", "telemetry.csv", "torques.png", "fig9_cycle.png"):
        assert (out / name).exists()


@pytest.fixture(scope="module")
def second_rehearsal(tmp_path_factory):
    """A different trial: the same scenario with a lower step (5 cm instead of the baseline's 8)."""
    import hyq_cosim
    out = tmp_path_factory.mktemp("trial_low_step")
    result = hyq_cosim.rehearse("flat-0.5", params={"step_height": 0.05}, duration=4.0, out=out)
    return out, result.summary


def _telemetry_foot_error_and_cot(out, summary):
    """From telemetry.csv, independently of the trial's statistics: per kept row the mean foot-tracking
    error over the four feet (forward kinematics of the logged q against the logged foot targets) and
    the mechanical CoT sum|qd tau| / (m g v)."""
    import csv
    from hyq_cosim.cosim.scenario import load_scenario
    from hyq_cosim.robot.description import leg_forward_kinematics, load_hyq
    robot, s = load_hyq(), load_scenario("flat-0.5")
    rows = list(csv.DictReader(open(out / "telemetry.csv")))
    t = np.array([float(r["t"]) for r in rows])
    keep = t >= min(s.discard_time, t[-1] / 2)
    err, cot = [], []
    for r, kept in zip(rows, keep):
        if not kept:
            continue
        q = np.array([float(r[f"q{j}"]) for j in range(12)])
        feet = np.array([leg_forward_kinematics(leg, q[3 * k:3 * k + 3]) for k, leg in enumerate(robot.legs)])
        target = np.array([float(r[f"foot_des{k}"]) for k in range(12)]).reshape(4, 3)
        err.append(np.linalg.norm(feet - target, axis=1).mean())
        power = sum(abs(float(r[f"qd{j}"]) * float(r[f"tau{j}"])) for j in range(12))
        yaw = float(r["yaw"])
        v = float(r["vx"]) * np.cos(yaw) + float(r["vy"]) * np.sin(yaw)
        cot.append(power / (robot.total_mass * s.model.gravity * max(abs(v), 1e-3)))
    return np.array(err), np.array(cot)


def test_fig9_and_table3_compare_two_trials(rehearsal, second_rehearsal, tmp_path):
    """Two different trials (the baseline and a lower step). The per-phase statistics are checked against
    the telemetry: with nearly equal samples per phase bin, the bin means average back to the run's mean
    (within 2 %) and, by the law of total variance, the mean within-bin variance plus the variance of the
    bin means is the run's variance (within 5 %). Catches bins that drop or double-count samples, a
    variance that is a standard deviation, a cycle computed over the discarded start, and a table that
    shows one trial's numbers in both columns."""
    from hyq_cosim.trials.trial import compare
    runs = {"standard": rehearsal, "low step": second_rehearsal}
    for name, (out, summary) in runs.items():
        cycle = summary["cycle"]
        assert len(cycle["phase"]) == 25 and {"cot", "foot_tracking_error_m", "speed_error"} <= set(cycle)
        err, cot = _telemetry_foot_error_and_cot(out, summary)
        for key, x in (("foot_tracking_error_m", err), ("cot", cot)):
            means, variances = np.array(cycle[key]["mean"]), np.array(cycle[key]["variance"])
            assert np.all(np.isfinite(means)), (name, key)                 # every bin has samples
            assert means.mean() == pytest.approx(x.mean(), rel=0.02), (name, key)
            assert variances.mean() + means.var() == pytest.approx(x.var(), rel=0.05), (name, key)
    a, b = rehearsal[1], second_rehearsal[1]
    assert a["cost_terms"]["r_e"] != pytest.approx(b["cost_terms"]["r_e"], rel=1e-3)   # really two trials
    path = compare({"standard": rehearsal[0], "low step": second_rehearsal[0]}, tmp_path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = (tmp_path / "table3.md").read_text().splitlines()
    assert table[0] == "| term | standard | low step |"
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:4]] for line in table[2:]}
    for term in ("r_e", "r_tau", "total"):
        assert rows[term] == [f"{a['cost_terms'][term]:.3f}", f"{b['cost_terms'][term]:.3f}"], term
    assert rows["CoT"] == [f"{a['cot_mech']:.3f}", f"{b['cot_mech']:.3f}"]


def test_blf_log_opens_with_python_can_and_decodes_with_the_dbc(rehearsal):
    out, summary = rehearsal
    db = cantools.database.load_file(str(P.DBC_PATH))
    ids = {m.frame_id for m in db.messages}
    frames = list(can.BLFReader(str(out / "frames.blf")))
    assert len(frames) == summary["frames_sent"] + summary["frames_received"]
    decoded = 0
    for msg in frames:
        if msg.arbitration_id in ids:
            db.decode_message(msg.arbitration_id, msg.data)
            decoded += 1
    assert decoded == len(frames)                        # every logged frame
    # wall-clock timestamps (the old log carried the nominal time: 100 % on the 1 ms grid) ...
    stamps = np.array([m.timestamp for m in frames])
    assert np.mean(np.abs(stamps * 1e3 - np.round(stamps * 1e3)) < 1e-6) < 0.05
    # ... and the telemetry has the nominal cycle beside the wall clock
    import csv
    rows = list(csv.DictReader(open(out / "telemetry.csv")))
    assert [int(r["cycle"]) for r in rows[:3]] == [0, 1, 2]
    assert float(rows[0]["t_wall"]) == pytest.approx(stamps.min(), abs=60)
    assert summary["realtime"]["cycles"] == len(rows)


def test_trial_command_refuses_bad_input(tmp_path, capsys):
    from hyq_cosim.commands.trial import main
    assert main(["--duration", "1"]) == 2
    assert "exactly one of --rehearse or --bus-config" in capsys.readouterr().err
    cfg = tmp_path / "buses.toml"
    cfg.write_text("".join(f'[[bus]]\ninterface = "virtual"\nchannel = "hw{k}"\nbitrate = 500000\n' for k in range(4)))
    assert main(["--bus-config", str(cfg), "--dry-run"]) == 2
    # 34 % on average at 500 kbit/s, but the 1 ms windows after SYNC do not fit
    assert "1 ms windows exceed 500 bit-times" in capsys.readouterr().err
    # real-time start-up against buses where no board answers: a clear failure, not a hang
    cfg.write_text("".join(f'[[bus]]\ninterface = "virtual"\nchannel = "hw{k}"\n' for k in range(4)))
    assert main(["--bus-config", str(cfg), "--dry-run", "--out", str(tmp_path / "hw")]) == 1
    summary = json.loads((tmp_path / "hw" / "summary.json").read_text())
    assert summary["mode"] == "hardware" and summary["status"].startswith("startup failed: no heartbeat from LF HAA")
    assert summary["cause"].startswith("no heartbeat from LF HAA")        # it was empty: the status only said it

"""CAN protocol, bus master and safety supervisor against simulated boards on python-can buses."""
import itertools
import json

import can
import cantools
import numpy as np
import pytest

from actuators.sets import ActuatorSet
from hw import protocol as P
from hw.master import BusMaster, StartupError
from hw.nodes import JointLoadPlant, SimulatedRobot
from hw.safety import Limits
from hyq_cosim.cosim.master import joint_infos
from hyq_cosim.robot.description import HOME_POSE as HOME, load_hyq

HYQ_JOINTS = joint_infos(load_hyq())
LOWER = np.array([j.lower for j in HYQ_JOINTS])
UPPER = np.array([j.upper for j in HYQ_JOINTS])
KP, KD = np.full(12, 300.0), np.full(12, 10.0)
_rig_ids = itertools.count()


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
    # SYNC 1 kHz + 3 feedback 1 kHz + 3 hydraulics 50 Hz + 4 heartbeats 50 Hz + 5 setpoint frames 250 Hz
    # + the IMU bridge 250 Hz (leg 0's bus)
    hand = 1000 * 55 + 1000 * 3 * 135 + 50 * 3 * 135 + 50 * 4 * 65 + 250 * (3 * 135 + 2 * 115) + 250 * 135
    assert P.bus_load(P.BusLoadConfig())["bits_per_second"] == hand
    assert P.check_bus_load(P.BusLoadConfig())["load"] == pytest.approx(hand / 1e6)
    with pytest.raises(P.BusLoadError, match="exceeds the limit 70 %"):
        P.check_bus_load(P.BusLoadConfig(boards=12))                    # all joints on one bus
    with pytest.raises(P.BusLoadError):
        P.check_bus_load(P.BusLoadConfig(bitrate=500e3))


class Rig:
    def __init__(self, start=True, silent=()):
        k = next(_rig_ids)
        self.channels = [f"rig{k}-leg{leg}" for leg in range(4)]
        self.plant = JointLoadPlant(ActuatorSet("hydraulic", HYQ_JOINTS), HOME)
        self.robot = SimulatedRobot(self.channels, self.plant)
        self.robot.silent.update(silent)
        self.buses = [can.Bus(interface="virtual", channel=c, receive_own_messages=False) for c in self.channels]
        self.nets = []
        for c in self.channels:
            self.nets.append(P.canopen_network(interface="virtual", channel=c))
        self.log = []
        self.master = BusMaster(self.buses, Limits(LOWER, UPPER), idle=self.robot.process, networks=self.nets,
                                log=self.log.append)
        if start:
            self.master.wait_heartbeats()
            self.master.check_and_configure(P.Mode.IMPEDANCE, 150.0)
            self.master.enable(KP, KD)

    def run(self, cycles, setpoints=None, every=4):
        for i in range(cycles):
            sp = None
            if i % every == 0:
                sp = setpoints(i) if callable(setpoints) else (HOME.copy(), np.zeros(12), np.zeros(12), KP, KD)
            self.master.cycle(sp)

    def sent_after(self, t):
        return [m for m in self.log if m.timestamp > t and m.arbitration_id in (P.COB_SP_POS, P.COB_SP_TAU)]

    def close(self):
        self.robot.close()
        P.close_all(self.nets, self.buses)


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def test_startup_enable_cyclic_exchange_and_shutdown(rig):
    m = rig.master
    assert np.all(m.fb.status & 0x03 == P.State.ACTIVE)
    target = HOME + 0.05
    rig.run(300, lambda i: (target, np.zeros(12), np.zeros(12), KP, KD))
    assert not m.supervisor.faults
    assert np.abs(m.fb.q - target).max() < 0.01                  # the boards track through CAN
    assert np.all(m.fb.fresh)
    m.shutdown()
    rig.run(20)
    assert np.all(m.fb.status & 0x03 == P.State.DISABLED) or not np.any(m.fb.fresh)
    assert all(b.nmt == P.NMTState.PRE_OPERATIONAL for leg in rig.robot.boards for b in leg)
    # the boards' SDO servers took the configuration
    assert rig.robot.local_node(0, 2).sdo[0x2000][1].raw == 15000


def assert_safe_hold(rig, cause):
    m = rig.master
    assert m.supervisor.latched and m.supervisor.cause == cause, m.supervisor.faults
    t_fault = m.supervisor.faults[-1].time
    rig.run(8)
    frames = rig.sent_after(t_fault)
    assert frames
    for msg in frames:
        name = "SP_POS" if msg.arbitration_id == P.COB_SP_POS else "SP_TAU"
        values = P.unpack(name, bytes(msg.data))
        assert int(values[4]) == P.Control.HOLD
        if name == "SP_TAU":
            assert values[:3] == [0.0, 0.0, 0.0]
        else:
            leg = msg.channel
            assert np.all(np.array(values[:3]) >= LOWER[3 * leg:3 * leg + 3])
            assert np.all(np.array(values[:3]) <= UPPER[3 * leg:3 * leg + 3])


def test_dropped_node_stops_the_startup():
    r = Rig(start=False, silent={(1, 2)})
    try:
        with pytest.raises(StartupError, match="leg 1 node 2"):
            r.master.wait_heartbeats(timeout_cycles=50)
    finally:
        r.close()


def test_node_that_stops_answering(rig):
    rig.run(40)
    rig.robot.silent.add((2, 3))
    rig.run(20)
    assert_safe_hold(rig, "missing_feedback")


def test_stale_counter(rig):
    rig.robot.stale.add((0, 1))
    rig.run(60)
    assert_safe_hold(rig, "stale_feedback")


def test_nan_from_the_controller(rig):
    rig.run(20)
    bad = HOME.copy()
    bad[4] = np.nan
    rig.run(4, lambda i: (bad, np.zeros(12), np.zeros(12), KP, KD))
    assert_safe_hold(rig, "nan_setpoint")


@pytest.mark.parametrize("which, cause", [("tau", "torque_limit"), ("q", "joint_limit"), ("kp", "gain_limit"),
                                          ("jump", "slew_limit")])
def test_setpoint_beyond_limits(rig, which, cause):
    rig.run(20)
    q, tau, kp = HOME.copy(), np.zeros(12), KP.copy()
    if which == "tau":
        tau[7] = 400.0
    elif which == "q":
        q[2] = UPPER[2] + 0.1
    elif which == "kp":
        kp[0] = 1e5
    else:
        q[5] += 0.3
    rig.run(4, lambda i: (q, np.zeros(12), tau, kp, KD))
    assert_safe_hold(rig, cause)


def test_implausible_feedback(rig):
    rig.run(20)
    rig.robot.corrupt[(3, 1)] = 2.5                     # a broken encoder
    rig.run(4)
    assert_safe_hold(rig, "implausible_feedback")


def test_estop_frame_holds_everything(rig):
    rig.run(20)
    other = can.Bus(interface="virtual", channel=rig.channels[2], receive_own_messages=False)
    other.send(can.Message(arbitration_id=P.COB_ESTOP, data=bytes([P.ESTOP_MAGIC, 0x10]), is_extended_id=False))
    other.shutdown()
    rig.run(8)
    assert rig.master.supervisor.faults[0].cause == "estop"
    assert all(b.state == P.State.HOLD for leg in rig.robot.boards for b in leg)
    assert_safe_hold(rig, rig.master.supervisor.cause)


def test_heartbeat_timeout(rig):
    rig.run(20)
    rig.robot.mute_heartbeat.add((1, 1))
    rig.run(100)
    assert_safe_hold(rig, "heartbeat_lost")


def test_imu_loss(rig):
    rig.master.require_imu = True
    rig.run(20)
    assert not rig.master.supervisor.faults
    rig.robot.imu_silent = True
    rig.run(40)
    assert_safe_hold(rig, "imu_lost")


def test_bus_error(rig):
    rig.run(20)

    class Broken(can.BusABC):
        def __init__(self):
            super().__init__(channel="broken")

        def send(self, msg, timeout=None):
            raise can.CanOperationError("bus-off")

        def _recv_internal(self, timeout):
            return None, False

    rig.master.buses[3] = Broken()
    rig.run(4)
    assert rig.master.supervisor.faults[0].cause == "bus_error"


def test_boards_hold_by_themselves_when_setpoints_stop(rig):
    rig.run(20)
    for _ in range(30):                                   # SYNC continues, setpoints do not
        rig.master.cycle(None)
    assert all(b.state == P.State.HOLD and b.flags & P.STATUS_RPDO_TIMEOUT for leg in rig.robot.boards for b in leg)
    assert rig.master.supervisor.cause == "node_emcy"
    assert any(code == 0x8250 for _, _, code in rig.master.emcy)


@pytest.fixture(scope="module")
def rehearsal(tmp_path_factory):
    from hyq_cosim.cosim.scenario import load_scenario
    from hyq_cosim.trials.trial import run_trial
    out = tmp_path_factory.mktemp("trial")
    summary = run_trial(load_scenario("flat-0.5"), 4.0, out)
    return out, summary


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
    for name in ("summary.json", "telemetry.csv", "torques.png", "tracking_error_cycle.png"):
        assert (out / name).exists()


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


def test_trial_command_refuses_bad_input(tmp_path, capsys):
    from hyq_cosim.trials.trial import main
    assert main(["--duration", "1"]) == 2
    assert "exactly one of --rehearse or --bus-config" in capsys.readouterr().err
    cfg = tmp_path / "buses.toml"
    cfg.write_text("".join(f'[[bus]]\ninterface = "virtual"\nchannel = "hw{k}"\nbitrate = 500000\n' for k in range(4)))
    assert main(["--bus-config", str(cfg), "--dry-run"]) == 2
    assert "exceeds the limit" in capsys.readouterr().err
    # real-time start-up against buses where no board answers: a clear failure, not a hang
    cfg.write_text("".join(f'[[bus]]\ninterface = "virtual"\nchannel = "hw{k}"\n' for k in range(4)))
    assert main(["--bus-config", str(cfg), "--dry-run", "--out", str(tmp_path / "hw")]) == 1
    summary = json.loads((tmp_path / "hw" / "summary.json").read_text())
    assert summary["mode"] == "hardware" and summary["status"].startswith("startup failed: no heartbeat from leg 0 node 1")

"""Plant variants (issue 22, items 1-2): what a plant perturbs, checked against analytic references, and
what it must leave alone (the nominal run, the controller's build, the learner)."""
import hashlib
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hyq_cosim.multibody.config import ModelConfig
from hyq_cosim.multibody.gaits import make_gait
from hyq_cosim.multibody.model import HyQModel
from hyq_cosim.plants import SHIPPED, Plant, load_plant, parameters, plant_from_dict
from hyq_cosim.plants.apply import combine_point_mass, plant_actuator_spec, plant_model_config, plant_robot, \
    plant_terrain
from hyq_cosim.robot.description import Inertial, load_hyq
from hyq_cosim.robot.spec import GRAVITY

ROOT = Path(__file__).resolve().parents[1]


# ---- the data: names, keys, ranges, errors -----------------------------------------------------------
def test_shipped_plants_are_the_issues_names_and_only_nominal_changes_nothing():
    """The shipped files are exactly the issue's names, each loads, and ``nominal`` is the only one that
    changes nothing. Catches a misnamed file, one missing from the package data, or a variant whose
    values are all nominal (a plant that silently does nothing)."""
    assert SHIPPED == ("nominal", "hyq-2017", "payload-5kg", "valve-100hz", "friction-x2", "supply-14mpa",
                       "latency-4ms", "sensor-noise", "ground-soft", "floor-1cm", "robot-like")
    files = sorted(p.stem for p in (ROOT / "hyq_cosim" / "plants").glob("*.toml"))
    assert files == sorted(SHIPPED)
    for name in SHIPPED:
        plant = load_plant(name)
        assert plant.name == name
        assert plant.is_nominal == (name == "nominal"), name
    assert load_plant(None).is_nominal and load_plant(None).name == "nominal"


def test_unknown_key_or_value_out_of_range_is_a_clear_error():
    """A typo names the key, a close match and the known keys; a value outside its physical range names
    the key, the value and the range. Catches a plant file whose typo is silently ignored (the run
    would be nominal) or a negative mass that reaches the multibody model."""
    with pytest.raises(ValueError, match=r"unknown key 'robot\.payload_mas'.*robot\.payload_mass.*known keys"):
        load_plant({"robot": {"payload_mas": 5.0}})
    with pytest.raises(ValueError, match=r"robot\.payload_mass = -1.*\[0, 40\]"):
        load_plant({"robot.payload_mass": -1.0})
    with pytest.raises(ValueError, match=r"actuators\.hfe\.supply_pressure = 30000000\.0.*\[4e\+06, 2\.07e\+07\]"):
        load_plant("nominal").with_overrides({"actuators.hfe.supply_pressure": 30e6})
    with pytest.raises(ValueError, match=r"ground\.friction = 'high' must be a finite number"):
        load_plant({"ground": {"friction": "high"}})
    with pytest.raises(ValueError, match=r"plant 'no-such-plant' not found; shipped plants: nominal, hyq-2017"):
        load_plant("no-such-plant")


@pytest.mark.parametrize("key", ["sensing.latency", "can.latency", "can.jitter"])
def test_a_delay_that_is_not_whole_actuator_steps_is_refused_when_the_plant_loads(key, tmp_path):
    """1.5 ms of latency or jitter cannot be realised by the 1 ms steps of the co-simulation and the boards:
    loading the plant file says so, naming the key and a value that would do. Catches the refusal left to
    the run's start (in a learning's or a transfer's worker, after the run directory was claimed)."""
    section, name = key.split(".")
    path = tmp_path / "delay.toml"
    path.write_text(f"[{section}]\n{name} = 0.0015\n")
    with pytest.raises(ValueError, match=rf"{key} = 0\.0015 \[s\] must be a whole multiple of the 0\.001 s "
                                         r"actuator step \(e\.g\. 0\.002\)"):
        load_plant(path)
    assert load_plant({key: 0.002}).get(key) == 0.002


def test_parameters_lists_every_key_with_nominal_unit_and_range_and_docs_cover_them():
    """Every key has a nominal inside its range and a unit, and docs/plants.md documents every key and
    every shipped plant. Catches a sweep over a key whose nominal is out of range (the sweep's first
    point would be refused) and an undocumented key."""
    table = parameters()
    docs = (ROOT / "docs" / "plants.md").read_text()
    for key, p in table.items():
        low, high = p["range"]
        assert low <= p["nominal"] <= high, key
        assert p["unit"], key
        assert f"`{key}`" in docs or f"`{key.split('.')[-1]}`" in docs, f"docs/plants.md lacks {key}"
    for name in SHIPPED:
        assert f"`{name}`" in docs, name
    assert load_plant("nominal").with_overrides({"actuators.valve_bandwidth_hz": 150.0}).get(
        "actuators.kfe.valve_bandwidth_hz") == 150.0


# ---- robot --------------------------------------------------------------------------------------------
def test_point_mass_is_combined_by_the_parallel_axis_theorem():
    """Trunk + payload: total mass, weighted CoM, and the inertia about the new CoM equal those of an
    independent sum over point masses. Catches an inertia left about the old CoM or a payload
    added without its own parallel-axis term."""
    rng = np.random.default_rng(4)
    pts = rng.normal(size=(6, 3)) * 0.2
    ms = rng.uniform(1, 5, 6)

    def of(points, masses):
        m = masses.sum()
        c = (masses[:, None] * points).sum(0) / m
        d = points - c
        inertia = sum(mi * (di @ di * np.eye(3) - np.outer(di, di)) for mi, di in zip(masses, d))
        return Inertial(m, c, inertia)
    body = of(pts[:5], ms[:5])
    combined = combine_point_mass(body, ms[5], pts[5])
    want = of(pts, ms)
    assert combined.mass == pytest.approx(want.mass, rel=1e-14)
    np.testing.assert_allclose(combined.com, want.com, rtol=0, atol=1e-14)
    np.testing.assert_allclose(combined.inertia, want.inertia, rtol=0, atol=1e-13)


def test_hyq_2017_has_the_public_2017_numbers():
    """The 2017 description: trunk 60.96 kg with CoM (0.056, 0.0215, 0.00358) m and a 0.346 m lower leg
    (docs/robot.md § Masses), the leg links unchanged and the foot joint moved with the foot. Catches a
    foot offset changed in the legs but not in the description (or the other way round)."""
    nominal, robot = load_hyq(), plant_robot(load_plant("hyq-2017"))
    assert robot.trunk.inertial.mass == 60.96
    np.testing.assert_array_equal(robot.trunk.inertial.com, [0.056, 0.0215, 0.00358])
    assert robot.total_mass == pytest.approx(nominal.total_mass + 2.0, abs=1e-12)
    for leg in robot.legs:
        assert np.linalg.norm(leg.foot_offset) == pytest.approx(0.346, abs=1e-15)
        foot_joint = next(j for j in robot.robot.joints.values() if j.parent == leg.links[2].name)
        np.testing.assert_array_equal(foot_joint.origin_xyz, leg.foot_offset)
    assert plant_robot(load_plant("nominal")) is nominal


def _stand(plant: Plant, duration: float = 2.0, window: float = 0.5):
    """The bare model holding its home pose on flat ground under ``plant``: mean total normal force [N]
    and mean foot penetration [m] over the last ``window`` seconds."""
    robot = plant_robot(plant)
    config = plant_model_config(plant, ModelConfig())
    model = HyQModel(config, robot)
    gait = make_gait("stand", robot)
    state = model.state()
    n, last = int(round(duration / 1e-3)), int(round(window / 1e-3))
    force, depth = [], []
    radius = robot.legs[0].foot_radius
    for i in range(n):
        model.step(gait.torques(model.time, state.joint_angles, state.joint_velocities))
        state = model.state()
        if i >= n - last:
            force.append(state.total_normal_force)
            depth.append(radius - state.foot_positions_world[:, 2])
    return float(np.mean(force)), np.mean(depth, axis=0), robot, config


def test_payload_raises_the_standing_vertical_force_by_its_weight():
    """Standing still, the ground carries the whole weight: with payload-5kg the measured normal force
    rises by 5 kg * g (to 0.5 %), and each stand carries its robot's m g. Catches a payload that is
    recorded but not simulated, or one added to the CoM but not to the mass."""
    f0, _, r0, _ = _stand(load_plant("nominal"))
    f5, _, r5, _ = _stand(load_plant("payload-5kg"))
    assert f0 == pytest.approx(r0.total_mass * GRAVITY, rel=2e-3)
    assert f5 == pytest.approx(r5.total_mass * GRAVITY, rel=2e-3)
    assert f5 - f0 == pytest.approx(5.0 * GRAVITY, rel=5e-3)


def test_ground_soft_deepens_the_static_penetration_tenfold():
    """A linear contact spring at rest: penetration = foot force / stiffness, so a tenth of the
    stiffness gives ten times the depth (the weight is the same). Checked against delta = F / k per
    stand. Catches a plant whose ground values never reach the contact kernel."""
    f_hard, d_hard, _, c_hard = _stand(load_plant("nominal"))
    f_soft, d_soft, _, c_soft = _stand(load_plant("ground-soft"))
    assert c_soft.contact.stiffness == c_hard.contact.stiffness / 10
    assert d_hard.sum() == pytest.approx(f_hard / c_hard.contact.stiffness, rel=0.02)
    assert d_soft.sum() == pytest.approx(f_soft / c_soft.contact.stiffness, rel=0.02)
    assert d_soft.mean() / d_hard.mean() == pytest.approx(10.0, rel=0.03)


def test_floor_plates_are_within_their_amplitude_seeded_and_on_top_of_cobblestones():
    """floor-1cm: plate heights within +-1 cm, of the plate size, the same for the same seed and new for
    another; on cobblestones the plates add to the stones. Catches an unseeded floor (a run that is not
    reproducible) or plates that replace the stones."""
    plant = load_plant("floor-1cm")
    flat = ModelConfig()
    a = plant_terrain(plant, flat)
    assert np.abs(a.heights).max() <= 0.01 and np.abs(a.heights).max() > 0.008
    assert np.array_equal(a.heights, plant_terrain(plant, flat).heights)
    other = replace(flat, terrain=replace(flat.terrain, seed=1))
    assert not np.array_equal(a.heights, plant_terrain(plant, other).heights)
    cobble = replace(flat, terrain=replace(flat.terrain, kind="cobblestones"))
    from hyq_cosim.multibody.terrain import make_terrain
    stones = make_terrain(cobble.terrain).heights
    both = plant_terrain(plant, cobble).heights
    inner = (slice(1, -1), slice(1, -1))
    assert np.abs(both[inner] - stones[inner]).max() <= 0.01
    assert np.abs(both[inner] - stones[inner]).max() > 0.008
    assert plant_terrain(load_plant("nominal"), flat) is None


# ---- actuators ----------------------------------------------------------------------------------------
def _valve_gain(params: dict, freq: float) -> float:
    """|xv/u| of the second-order valve FMU at ``freq`` from the fundamental of the last cycles."""
    from actuators.fmu import load_fmu
    from fmus.registry import build_fmu
    fmu = load_fmu(build_fmu("servovalve_second_order", 1))
    inst = fmu.instantiate(f"valve-{freq}", params)
    h, amp = 1e-4, 0.05
    n_period = int(round(1.0 / (freq * h)))
    cycles = 8
    t = np.arange(n_period * cycles) * h
    out = np.empty(t.size)
    try:
        for k, tk in enumerate(t):
            inst.set("u", [amp * math.sin(2 * math.pi * freq * tk)])
            inst.do_step(tk, h)
            out[k] = inst.get("xv")[0]
    finally:
        inst.close()
    tail = slice(n_period * (cycles - 3), None)
    ts, ys = t[tail] + h, out[tail]
    c = np.exp(-2j * math.pi * freq * ts)
    return float(2 * abs((ys * c).mean()) / amp)


def _minus_3db(params: dict, f_guess: float) -> float:
    freqs = np.array([0.6, 0.8, 0.9, 1.0, 1.1, 1.25, 1.5]) * f_guess
    gains = np.array([_valve_gain(params, f) for f in freqs])
    db = 20 * np.log10(gains)
    k = int(np.argmax(db < -3.0103))
    return float(np.interp(-3.0103, [db[k], db[k - 1]], [freqs[k], freqs[k - 1]]))


def test_valve_100hz_puts_the_valves_minus_3db_point_at_100hz():
    """valve-100hz: the spool's -3 dB point, measured on the valve FMU with the parameters the plant's
    actuator set gives every group, is the analytic one of a second-order lag with omega_n = 2 pi 100
    and zeta 0.7 (101 Hz); the nominal set's is at 250 Hz. Catches a bandwidth set in Hz where the
    FMU takes rad/s, or a valve left at 250 Hz."""
    (spec, _), unapplied = plant_actuator_spec(load_plant("valve-100hz"), "hydraulic")
    assert unapplied == []
    valves = [g["valve"]["parameters"] for g in spec["group"]]
    assert len(valves) == 2 and valves[0] == valves[1]
    zeta = 0.7
    analytic = math.sqrt(1 - 2 * zeta ** 2 + math.sqrt((1 - 2 * zeta ** 2) ** 2 + 1))    # f_-3dB / f_n
    assert _minus_3db(valves[0], 100.0) == pytest.approx(100.0 * analytic, rel=0.02)
    assert _minus_3db({}, 250.0) == pytest.approx(250.0 * analytic, rel=0.02)


def test_per_kind_values_split_a_shared_group_and_reach_only_physical_roles():
    """hfe and kfe share one group in the hydraulic set: a plant giving them different supply pressures
    splits it per kind, scales multiply the set's own values, and the boards' firmware (the joint
    controller) keeps its nominal parameters. Catches a per-kind value applied to the whole group,
    or a plant that leaks into the firmware's model."""
    plant = Plant("t", {"actuators.hfe.supply_pressure": 14e6, "actuators.viscous_friction_scale": 2.0})
    (spec, _), unapplied = plant_actuator_spec(plant, "hydraulic")
    by_name = {g["name"]: g for g in spec["group"]}
    assert set(by_name) == {"haa", "hfe_kfe-hfe", "hfe_kfe-kfe"}
    assert by_name["hfe_kfe-hfe"]["cylinder"]["parameters"]["p_s"] == 14e6
    assert "p_s" not in by_name["hfe_kfe-kfe"]["cylinder"]["parameters"]
    assert by_name["hfe_kfe-kfe"]["cylinder"]["parameters"]["b_visc"] == 1400.0
    assert by_name["haa"]["vane"]["parameters"]["b_visc"] == 1.0
    from actuators.sets import load_set_spec
    base, _ = load_set_spec("hydraulic")
    assert [g["joint_controller"] for g in base["group"]] == [by_name["haa"]["joint_controller"]] + [
        by_name["hfe_kfe-hfe"]["joint_controller"]]
    assert by_name["hfe_kfe-kfe"]["joint_controller"] == base["group"][1]["joint_controller"]
    _, unapplied = plant_actuator_spec(load_plant("valve-100hz"), "ideal")
    assert unapplied == ["valve_bandwidth_hz"]
    assert plant_actuator_spec(load_plant("nominal"), "hydraulic") == (None, [])


# ---- sensing and the CAN path ---------------------------------------------------------------------------
class _FakeState:
    """A robot state with the fields the sensors read."""
    def __init__(self, k: float):
        self.base_euler = np.array([0.0, 0.02 * k, 0.01 * k])
        self.angular_velocity_base = np.array([0.1, -0.2, 0.3]) * k
        self.joint_angles = np.linspace(-1, 1, 12) + 0.001 * k
        self.joint_velocities = np.linspace(0, 2, 12) * k
        self.joint_torques = np.linspace(-50, 50, 12) + k


def _measured(plant, states, seed=3):
    from controllers.layout import STATE
    from hyq_cosim.plants.sensing import SensorModel
    sensors = SensorModel(load_plant(plant), seed, 4e-3, 1e-3)
    out = []
    for s in states:
        if sensors.latency_steps:
            sensors.observe(s)
        c = np.zeros(STATE.size)
        sensors.fill(c, s)
        out.append(c)
    return np.array(out), STATE


def test_sensor_noise_has_the_datasheet_statistics_and_is_seeded():
    """sensor-noise on a still robot: the joint angle is quantised to 2 pi / 80000 and offset by the
    homing error, the IMU's roll/pitch and rates carry the stated bias and standard deviation, and the
    same seed gives the same samples (another seed others). Catches noise drawn from an unseeded
    generator (a run that cannot be reproduced) or a standard deviation given as a variance."""
    plant = load_plant("sensor-noise")
    still = _FakeState(1.0)
    m, STATE = _measured(plant, [still] * 4000)
    res, bias = plant.get("sensing.encoder_resolution"), plant.get("sensing.encoder_bias")
    quantised = np.round(still.joint_angles / res) * res
    np.testing.assert_allclose(m[:, STATE.joint_angles] - bias, np.tile(quantised, (4000, 1)), rtol=0, atol=1e-15)
    roll = m[:, STATE.roll].ravel() - still.base_euler[2]
    assert roll.mean() == pytest.approx(plant.get("sensing.imu_orientation_bias"), abs=4 * 1.75e-3 / math.sqrt(4000))
    assert roll.std() == pytest.approx(plant.get("sensing.imu_orientation_noise"), rel=0.05)
    gyro = m[:, STATE.angular_velocity] - still.angular_velocity_base
    assert gyro.mean() == pytest.approx(plant.get("sensing.imu_gyro_bias"), abs=4 * 5.9e-3 / math.sqrt(12000))
    assert gyro.std() == pytest.approx(plant.get("sensing.imu_gyro_noise"), rel=0.05)
    qd = m[:, STATE.joint_velocities] - still.joint_velocities
    assert qd.std() == pytest.approx(plant.get("sensing.joint_velocity_noise"), rel=0.05)
    np.testing.assert_array_equal(m[:, STATE.joint_torques], np.tile(still.joint_torques, (4000, 1)))
    again, _ = _measured(plant, [still] * 50)
    np.testing.assert_array_equal(again, m[:50])
    other, _ = _measured(plant, [still] * 50, seed=4)
    assert not np.array_equal(other, m[:50])


def test_latency_shows_the_controller_the_state_of_latency_ago():
    """latency-4ms: at step k the controller gets the true state of step k - 4 (the first one before
    that), untouched otherwise. Catches a latency counted in controller ticks instead of milliseconds."""
    states = [_FakeState(k) for k in range(20)]
    m, STATE = _measured("latency-4ms", states)
    from hyq_cosim.plants.sensing import fill_true_state
    for k in range(20):
        want = np.zeros(STATE.size)
        fill_true_state(want, states[max(k - 4, 0)])
        np.testing.assert_array_equal(m[k], want)


def test_can_delay_line_keeps_order_and_delays_within_latency_plus_jitter():
    """The rehearsal's CAN path: every frame arrives latency..latency+jitter steps late and frames never
    overtake each other; without jitter the delay is exact. Catches a jitter that reorders setpoints
    (a board would run an older setpoint after a newer one)."""
    from hyq_cosim.trials.trial import DelayLine
    line = DelayLine(2, 3, np.random.default_rng(0))
    got = [line(k) for k in range(500)]
    assert all(b >= a for a, b in zip(got, got[1:]))
    delays = [k - g for k, g in enumerate(got) if k >= 5]
    assert min(delays) >= 2 and max(delays) <= 5 and len(set(delays)) > 2
    exact = DelayLine(3, 0, np.random.default_rng(0))
    assert [exact(k) for k in range(10)] == [0, 0, 0, 0, 1, 2, 3, 4, 5, 6]


# ---- the run: nominal reproduces, a plant changes the robot but not the controller --------------------
@pytest.mark.parametrize("scenario", ["flat-0.5", "cobblestones-0.5"])
def test_nominal_plant_reproduces_the_run_bit_for_bit(scenario):
    """plant="nominal", plant=None and a plant that sets every actuator value to its nominal one give the
    same recording, bit for bit (tests/test_reproduce.py ties plant=None to the committed results).
    Catches a nominal plant that still rebuilds something differently (a re-derived actuator set, a
    sensing path with zero noise that rounds differently)."""
    import hyq_cosim
    explicit = load_plant("nominal").with_overrides(
        {"actuators.valve_bandwidth_hz": 250.0, "actuators.supply_pressure": 16e6,
         "actuators.viscous_friction_scale": 1.0, "ground.friction": 1.0}, name="nominal-explicit")
    assert explicit.is_nominal
    runs = [hyq_cosim.simulate(scenario, duration=2.2, seed=5, plant=p) for p in (None, "nominal", explicit)]
    for r in runs[1:]:
        for part in ("robot", "actuator", "controller"):
            assert np.array_equal(getattr(r.recording, part), getattr(runs[0].recording, part), equal_nan=True), part
    assert runs[0].summary["plant"]["name"] == "nominal" and runs[0].summary["plant"]["nominal"]


def test_a_plant_changes_the_run_but_not_one_input_of_the_controllers_build():
    """payload-5kg changes what the robot does, while the controller is built from exactly the same
    inputs: the robot description the RCF is made of, its settings, its CasADi function (the code
    generator's input), its learning variables and desired speed; and the learner's cost normalises by
    the model's mass. Catches a CoSimulation that builds its RCF (or the cost) from the plant's robot."""
    import hyq_cosim
    from controllers import rcf as rcf_module
    from hyq_cosim.tuning.evaluate import signals
    from hyq_cosim.cosim import controller as controller_module
    built = []
    original = rcf_module.RCF.__init__

    def spy(self, robot, settings, *a, **kw):
        built.append((robot.total_mass, robot.trunk.inertial.com.tolist(), settings))
        original(self, robot, settings, *a, **kw)
    rcf_module.RCF.__init__ = spy
    controller_module.hyq_rcf.cache_clear()
    try:
        runs = {}
        for plant in ("nominal", "payload-5kg"):
            controller_module.hyq_rcf.cache_clear()
            r = hyq_cosim.simulate("flat-0.5", duration=2.2, plant=plant)
            sim = r.simulation
            runs[plant] = dict(
                build=built[-1], function=hashlib.sha256(sim.rcf.function.serialize().encode()).hexdigest(),
                params=sim.controller.params.copy(), v_des=sim.controller.v_des.copy(),
                model_mass=sim.model_mass, mass=sim.mass, q=r.recording["q"].copy(),
                cost_mass=signals(r.recording, sim, 0.5, False).mass)
    finally:
        rcf_module.RCF.__init__ = original
        controller_module.hyq_rcf.cache_clear()
    a, b = runs["nominal"], runs["payload-5kg"]
    assert a["build"] == b["build"] and a["build"][0] == load_hyq().total_mass
    assert a["function"] == b["function"]
    np.testing.assert_array_equal(a["params"], b["params"])
    np.testing.assert_array_equal(a["v_des"], b["v_des"])
    assert a["model_mass"] == b["model_mass"] == a["cost_mass"] == b["cost_mass"] == load_hyq().total_mass
    assert b["mass"] == pytest.approx(a["mass"] + 5.0, abs=1e-12)
    assert np.abs(a["q"] - b["q"]).max() > 1e-3          # the run itself differs


def test_evaluate_rollout_passes_the_plant_through_and_records_it():
    """The learning's rollout function runs the plant it is given (the transfer report calls it) and
    records the plant's name; the same rollout without a plant has no plant field. Catches a plant
    argument that is accepted but dropped on the way to simulate."""
    from hyq_cosim.cosim.scenario import load_scenario
    from hyq_cosim.tuning.evaluate import evaluate_rollout
    sc = load_scenario("flat-0.5").with_overrides(duration=2.6)
    nominal = evaluate_rollout(sc, sc.params, seed=1)
    soft = evaluate_rollout(sc, sc.params, seed=1, plant="ground-soft")
    assert "plant" not in nominal and soft["plant"] == "ground-soft"
    assert nominal["status"] == soft["status"] == "ok"
    assert soft["cost"] != nominal["cost"]


def test_plant_command_line_errors_before_any_work(tmp_path):
    """--plant with an unknown name: exit 2 with the shipped names, and no output directory made.
    Catches a bad plant found only after the run directory was claimed."""
    import os
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    for module, extra in (("hyq_cosim.simulate", []), ("hyq_cosim.fidelity", []), ("hyq_cosim.study", ["tables"])):
        out = tmp_path / module
        r = subprocess.run([sys.executable, "-m", module, *extra, "--plant", "payload-6kg", "--out", str(out)],
                           capture_output=True, text=True, timeout=120, env=env)
        assert r.returncode == 2, (module, r.stderr)
        assert "plant 'payload-6kg' not found; shipped plants: nominal" in r.stderr
        assert not out.exists()


def test_start_pose_puts_a_plants_feet_just_above_the_ground():
    """The run starts with every foot 1 mm above the ground, measured with the plant's own legs (the
    2017 lower leg is 5 mm longer than the model's). Catches a start height computed from the model's
    kinematics, which drops a hyq-2017 robot 4 mm into the floor at t = 0."""
    from hyq_cosim.cosim.master import CoSimulation
    from hyq_cosim.cosim.scenario import load_scenario
    s = load_scenario("flat-0.5")
    for plant in ("nominal", "hyq-2017"):
        with CoSimulation(s.params, s.desired_speed, s.model, plant=plant) as sim:
            sim.model.reset(sim.start_pose())
            st = sim.model.state()
            clearance = st.foot_positions_world[:, 2] - sim.robot.legs[0].foot_radius
        np.testing.assert_allclose(clearance, 1e-3, rtol=0, atol=1e-9)


def test_rehearsal_runs_the_plants_sensing_and_can_path_and_records_it(tmp_path):
    """trial --rehearse with sensor noise and CAN latency/jitter: the PC gets other feedback (the run
    differs from the nominal rehearsal), the trial still completes, and its summary names the plant.
    Catches a rehearsal that ignores the plant (the boards would report the true state on time)."""
    from hyq_cosim.trials.trial import rehearse
    plant = load_plant("sensor-noise").with_overrides({"can.latency": 0.001, "can.jitter": 0.001}, name="noisy-can")
    a = rehearse("flat-0.5", duration=2.5, out=tmp_path / "nominal")
    b = rehearse("flat-0.5", duration=2.5, out=tmp_path / "plant", plant=plant)
    assert a.summary["plant"]["name"] == "nominal" and b.summary["plant"]["name"] == "noisy-can"
    assert a.status == b.status == "ok"
    assert b.summary["cot_mech"] != a.summary["cot_mech"]


def test_a_feed_forward_above_the_limit_saturates_in_a_rehearsal_and_the_summary_file_says_so(tmp_path):
    """On `hyq-2017` (the 2017 trunk CoM) the RCF asks LF KFE for about 174 N m of feed-forward for two
    cycles near 0.69 s, above the 150 N m limit. In simulation the joint controller clips the torque and
    the run goes on; the rehearsal used to trip the supervisor's torque_limit there and end in HOLD,
    so no trial on that plant got past 0.7 s. Now the trial sends the limit and counts the saturation.
    Catches: the trip (status "hold: torque_limit"), a clip that does not reach the bus (an SP_TAU
    frame above the limit, decoded with cantools), and a summary.json that lacks what the returned
    summary has (the plant, the fall's cause and the saturation were added after the file was written)."""
    import json

    import can
    import cantools

    from hw import protocol as P
    from hyq_cosim.trials.trial import rehearse
    r = rehearse("flat-0.5", duration=1.0, out=tmp_path / "trial", plant="hyq-2017")
    assert r.status == "ok", r.summary["faults"]
    saved = json.loads((tmp_path / "trial" / "summary.json").read_text())
    assert saved["plant"]["name"] == "hyq-2017" and saved["cause"] == ""
    sat = saved["tau_ff_saturated"]
    assert sat["cycles"] >= 1 and 1.0 < sat["peak_ratio"] <= 1.25 and "LF KFE" in sat["joints"]
    db = cantools.database.load_file(str(P.DBC_PATH))
    sp_tau = db.get_message_by_name("SP_TAU")
    sent = [(m.channel, db.decode_message(m.arbitration_id, m.data))
            for m in can.BLFReader(str(tmp_path / "trial" / "frames.blf"))
            if m.arbitration_id == sp_tau.frame_id and not m.is_rx]
    taus = np.array([[f["tau_haa"], f["tau_hfe"], f["tau_kfe"]] for _, f in sent])
    lf_kfe = np.array([f["tau_kfe"] for leg, f in sent if leg == 0])     # bus 0: the LF leg
    assert len(taus) > 200 and np.abs(taus).max() <= 150.0 + 1e-9
    assert np.isclose(np.abs(lf_kfe), 150.0, atol=0.01).any()       # the clipped cycles went out at the limit


def test_a_feed_forward_far_beyond_the_limit_still_trips_the_supervisor():
    """Saturation has a ceiling (the review of the saturation change): up to 1.25 times a joint's limit the
    trial sends the limit; beyond it on any joint it sends the request as it is, and the supervisor's
    torque_limit check trips, as for a controller gone wrong. Catches a clip without a ceiling (a
    diverging controller asking 10 times the limit would be sent the limit and only counted), and a
    ceiling that also lets the other joints' saturated values through unclipped."""
    from hw.safety import Supervisor
    from hyq_cosim.robot.description import HOME_POSE, load_hyq
    from hyq_cosim.trials.trial import SATURATION_MARGIN, hw_layout, hw_limits, saturate_feed_forward
    robot = load_hyq()
    limits = hw_limits(robot)
    limit = limits.torque
    z = np.zeros(12)
    tau = np.zeros(12)
    tau[2], tau[5] = 1.16 * limit[2], -1.1 * limit[5]                # the RCF's peaks on the 2017 trunk
    sent, over = saturate_feed_forward(tau, limit)
    assert sent[2] == limit[2] and sent[5] == -limit[5] and over.tolist() == [j in (2, 5) for j in range(12)]
    assert Supervisor(limits, hw_layout()).check_setpoints(0.0, HOME_POSE, z, sent, z, z)
    tau[8] = 10 * limit[8]                                           # a controller gone wrong
    sent, over = saturate_feed_forward(tau, limit)
    assert np.array_equal(sent, tau) and over[8]
    sup = Supervisor(limits, hw_layout())
    assert not sup.check_setpoints(0.0, HOME_POSE, z, sent, z, z) and sup.cause == "torque_limit"
    edge = np.zeros(12)
    edge[0] = SATURATION_MARGIN * limit[0]                           # the ceiling itself is still saturation
    assert saturate_feed_forward(edge, limit)[0][0] == limit[0]


def test_robot_like_rehearses_past_the_touch_downs_that_used_to_trip_the_slew_limit(tmp_path):
    """A rehearsal of the baseline gait on robot-like ended in HOLD at 1.201 s (slew_limit at LF KFE): at a
    touch-down the RCF moves q_d onto the measured angle, 0.055-0.06 rad at once on this plant. The
    supervisor now passes a jump onto the measured angle. Catches the trip coming back, and a run that
    passes by skipping the check (faults stay empty, the full duration is reached)."""
    from hyq_cosim.trials.trial import rehearse
    r = rehearse("flat-0.5", duration=2.5, out=tmp_path / "trial", plant="robot-like")
    assert r.status == "ok" and r.summary["faults"] == [], r.summary["faults"]
    assert r.summary["duration_s"] == pytest.approx(2.5)


def test_a_study_on_a_plant_evaluates_on_it_and_keeps_it_on_resume(tmp_path):
    """study --plant: every evaluation job carries the plant's record (which loads back to the same
    plant), the learnings none; study.json records it, and the same directory is refused for the study
    without the plant (a resume would otherwise mix robots). Catches a plant dropped between the
    command and the evaluation jobs."""
    from hyq_cosim.studies.seed import _check_study_dir
    from hyq_cosim.studies.seed_plan import FULL, materialise, study_plan
    record = load_plant("robot-like").to_dict()
    assert load_plant(record) == load_plant("robot-like")
    plan = study_plan("gsn", FULL)          # evaluate_policy and gsn_response jobs
    jobs, _ = materialise(plan.evaluations, {k.key: {"learned_params": {}} for k in plan.learnings}, record)
    assert jobs and all(j.kwargs["kwargs"]["plant"] == record for j in jobs)
    import importlib
    import inspect
    for function in {j.kwargs["function"] for j in jobs}:          # every evaluation function takes it
        module, _, name = function.partition(":")
        assert "plant" in inspect.signature(getattr(importlib.import_module(module), name)).parameters, function
    assert all("plant" not in j.kwargs for j in plan.learnings)
    _check_study_dir(tmp_path, "tables", False, record)
    _check_study_dir(tmp_path, "tables", False, record)            # the same study continues
    with pytest.raises(ValueError, match="plant robot-like.*plant nominal"):
        _check_study_dir(tmp_path, "tables", False, None)


def test_actuator_values_reach_the_fmu_instances_of_a_run_but_not_the_firmware():
    """In a run's actuator set, robot-like's values are what the valve and cylinder/vane instances hold
    (omega_n = 2 pi 150, p_s = 15 MPa, beta = 1e9, dead volumes doubled, friction x 1.5) while every
    joint-controller instance (the boards' firmware) keeps 16 MPa and the nominal rated flow. Catches
    values written into the spec but lost on the way to the FMUs, or a plant leaking into the firmware."""
    from hyq_cosim.cosim.master import CoSimulation
    from hyq_cosim.cosim.scenario import load_scenario
    s = load_scenario("flat-0.5")
    with CoSimulation(s.params, s.desired_speed, s.model, plant="robot-like") as sim:
        np.testing.assert_array_equal(sim.actuators.supply_pressure, np.full(12, 15e6))
        by_role = {}
        for inst in sim.actuators.instances:
            by_role.setdefault(inst.name.split(".")[-1].split("[")[0], []).append(inst)
        for inst in by_role["valve"]:
            assert inst.get("omega_n")[0] == pytest.approx(2 * math.pi * 150.0, rel=1e-15)
        for role, friction, nominal_friction, dead in (("cylinder", "F_coulomb", 20.0, 2.9e-6),
                                                      ("vane", "T_coulomb", 1.0, 2e-6)):
            for inst in by_role[role]:
                assert inst.get("p_s")[0] == 15e6 and inst.get("beta")[0] == 1e9
                assert inst.get(friction)[0] == pytest.approx(1.5 * nominal_friction, rel=1e-15)
                assert inst.get("V_A0")[0] == pytest.approx(2 * dead, rel=1e-15)
        for inst in by_role["joint_controller"]:
            assert inst.get("p_s")[0] == 16e6 and inst.get("Q_rated")[0] == 1.25e-4


def _blocked_cylinder_pressures(params: dict, x: float, xv: float) -> np.ndarray:
    """30 ms of chamber pressures [Pa] of one cylinder FMU with ``params``, the piston held at ``x``."""
    from actuators.fmu import LoadedFMU
    from fmus.registry import build_fmu
    c = LoadedFMU(build_fmu("cylinder_hydraulic", 1)).instantiate("plant_cylinder", params)
    c.set("x", x)
    c.set("xv", xv)
    out = []
    for k in range(30):
        c.do_step(k * 1e-3, 1e-3)
        out.append([c.get("p_A")[0], c.get("p_B")[0]])
    return np.array(out)


@pytest.mark.parametrize("key, value", [("actuators.leakage_scale", 100.0), ("actuators.flow_gain_scale", 5.0),
                                        ("actuators.dead_volume_scale", 0.2), ("actuators.bulk_modulus", 2.2e9)])
def test_a_stiffer_plant_cylinder_still_integrates_its_pressures_accurately(key, value):
    """At the stiff end of each actuator range, the cylinder the plant's set builds gives the chamber
    pressures of the same cylinder integrated with a 32 times finer substep, to 0.1 % of the supply (the
    FMU's own substep test's bound) or the nominal cylinder's own error there if larger (0.14 MPa fully
    extended with the valve fully open: the model's, not the plant's), piston held near either end of
    its stroke or mid-stroke, valve open. Catches a plant that stiffens the pressure dynamics past the fixed RK4 substep's stability limit:
    with the nominal 50 us substep, a fifth of the dead volume or five times the flow gain gave pressures
    off by up to 16 MPa (a numerical oscillation reported as physics)."""
    (spec, _), unapplied = plant_actuator_spec(load_plant({key: value}), "hydraulic")
    assert unapplied == []
    params = next(g["cylinder"]["parameters"] for g in spec["group"] if "cylinder" in g)
    fine = {**params, "dt_sub": params.get("dt_sub", 5e-5) / 32}
    for x, xv in ((0.001, 1.0), (0.04, 0.05), (0.079, -1.0)):
        nominal_error = np.abs(_blocked_cylinder_pressures({}, x, xv)
                               - _blocked_cylinder_pressures({"dt_sub": 5e-5 / 32}, x, xv)).max()
        got, ref = _blocked_cylinder_pressures(params, x, xv), _blocked_cylinder_pressures(fine, x, xv)
        assert np.isfinite(got).all()
        error = np.abs(got - ref).max()
        assert error < max(1e-3 * 16e6, 1.05 * nominal_error), (key, x, xv, error, nominal_error)


def test_imu_drift_is_a_random_walk_and_the_other_noises_have_their_deviation():
    """imu_orientation_drift is a random walk: over many seeds the attitude error after t seconds has
    the standard deviation drift * sqrt(t) (and a zero mean), growing as sqrt(t); the encoder and load
    cell noises have the stated deviation. Catches a drift scaled by the step instead of its square root
    (the walk would depend on the controller rate) or a drift that is a constant rate."""
    plant = load_plant({"sensing": {"imu_orientation_drift": 0.002, "encoder_noise": 1e-3, "torque_noise": 2.0}})
    still = _FakeState(0.0)
    ends = {0.4: [], 1.6: []}
    for seed in range(300):
        m, STATE = _measured(plant, [still] * 400, seed=seed)      # 400 ticks of 4 ms: 1.6 s
        ends[0.4].append(m[99, STATE.pitch][0])
        ends[1.6].append(m[399, STATE.pitch][0])
    for t, values in ends.items():
        values = np.array(values)
        assert values.std() == pytest.approx(0.002 * math.sqrt(t), rel=0.12), t
        assert abs(values.mean()) < 4 * 0.002 * math.sqrt(t) / math.sqrt(300)
    q = m[:, STATE.joint_angles] - still.joint_angles
    tau = m[:, STATE.joint_torques] - still.joint_torques
    assert q.std() == pytest.approx(1e-3, rel=0.05) and tau.std() == pytest.approx(2.0, rel=0.05)


def test_a_plants_actuator_set_written_to_a_file_loads_back_the_same(tmp_path):
    """``python -m hyq_cosim.bandwidth --plant`` measures the plant's set through a written file: that
    file reads back as the same spec (split groups, parameters) and builds an ActuatorSet with the
    plant's supply pressure on exactly the HFE joints. Catches a written set that loses a split group or
    its parameters (the bandwidth would be the nominal one)."""
    from actuators.sets import ActuatorSet, load_set_spec, write_set
    from hyq_cosim.cosim.master import joint_infos
    plant = Plant("hfe-14", {"actuators.hfe.supply_pressure": 14e6})
    (spec, base), _ = plant_actuator_spec(plant, "hydraulic")
    path = write_set(spec, base, tmp_path / "set.toml")
    again, _ = load_set_spec(path)
    assert again["group"] == spec["group"]
    joints = joint_infos(load_hyq())
    with ActuatorSet(path, joints) as s:
        want = np.array([14e6 if j.kind == "hfe" else 16e6 for j in joints])
        np.testing.assert_array_equal(s.supply_pressure, want)


@pytest.mark.parametrize("name", ["learn-flat-0.5-pi2-1", "learn-cobblestones-0.5-pi2-1"])
def test_the_nominal_plant_reruns_the_committed_learnings_first_rollouts_bit_for_bit(name):
    """The committed learnings (made at an earlier commit, docs/study/regenerated/) rerun with every
    rollout on plant="nominal": the initial policy's evaluation is identical to the committed one, field
    by field, to the bit, and its record gains no plant field. Catches a nominal plant that moves a
    learning's numbers (tests/test_reproduce.py checks the same with no plant at all)."""
    from functools import partial
    from hyq_cosim.tuning.evaluate import evaluate_rollout
    from hyq_cosim.tuning.reproduce import committed_rollouts, differences, rerun_prefix
    run_dir = ROOT / "docs" / "study" / "regenerated" / name
    rerun = rerun_prefix(run_dir, 1, rollout=partial(evaluate_rollout, plant="nominal"))
    committed = committed_rollouts(run_dir)[:len(rerun)]
    assert rerun and all(r["kind"] == "policy" and r["update"] == 0 for r in rerun)
    assert not differences(committed, rerun)


def test_per_joint_values_reach_exactly_that_joint_over_its_kind_and_the_robot_wide_value(tmp_path):
    """A per-joint key wins over its kind's, which wins over the robot-wide one; the built actuator set has
    the per-joint supply pressure on exactly that joint, the kind's on the other joints of its kind and the
    robot-wide value elsewhere. Catches a per-joint key applied to its whole kind or group, or lost (the
    joint would keep the kind's value)."""
    from actuators.sets import ActuatorSet, load_set_spec, write_set
    from hyq_cosim.cosim.master import joint_infos
    plant = plant_from_dict({"actuators": {"supply_pressure": 15e6, "kfe": {"supply_pressure": 14e6},
                                           "lf_kfe": {"supply_pressure": 12e6}}})
    assert plant.get("actuators.lf_kfe.supply_pressure") == 12e6
    assert plant.get("actuators.rh_kfe.supply_pressure") == 14e6
    assert plant.get("actuators.rh_hfe.supply_pressure") == 15e6
    assert plant.get("actuators.lf_kfe.bulk_modulus") == parameters()["actuators.bulk_modulus"]["nominal"]
    (spec, base), unapplied = plant_actuator_spec(plant, "hydraulic")
    assert unapplied == []
    path = write_set(spec, base, tmp_path / "set.toml")
    assert load_set_spec(path)[0]["group"] == spec["group"]
    joints = joint_infos(load_hyq())
    with ActuatorSet(path, joints) as s:
        want = [12e6 if j.name == "lf_kfe_joint" else 14e6 if j.kind == "kfe" else 15e6 for j in joints]
        np.testing.assert_array_equal(s.supply_pressure, want)
    with pytest.raises(ValueError, match="did you mean actuators.lf_kfe.supply_pressure"):
        Plant("typo", {"actuators.lf_kef.supply_pressure": 12e6})


def test_a_per_joint_valve_bandwidth_changes_only_that_joints_valve():
    """valve-100hz on the LF knee alone: that joint's valve gets omega_n = 2 pi 100 rad/s, every other
    valve keeps the set's own; the bandwidth check of test_valve_100hz (the -3 dB point) applies to it.
    Catches per-joint values that split the group but put the value on the wrong part."""
    plant = Plant("lf-knee-slow", {"actuators.lf_kfe.valve_bandwidth_hz": 100.0})
    (spec, _), _ = plant_actuator_spec(plant, "hydraulic")
    by_joint = {j: g for g in spec["group"] for j in g["joints"]}
    assert by_joint["lf_kfe_joint"]["valve"]["parameters"]["omega_n"] == pytest.approx(2 * math.pi * 100.0)
    others = [g for g in spec["group"] if "lf_kfe_joint" not in g["joints"]]
    assert sorted(j for g in others for j in g["joints"]) == sorted(
        ["haa"] + [f"{leg}_{k}_joint" for leg in ("lf", "rf", "lh", "rh") for k in ("hfe", "kfe")
                   if (leg, k) != ("lf", "kfe")])
    assert all("omega_n" not in g["valve"].get("parameters", {}) for g in others)


@pytest.mark.parametrize("name", ["sensor-noise", "robot-like"])
def test_the_shipped_velocity_noise_is_that_of_a_quantised_encoder_differenced_over_1_ms(name):
    """The plant's joint-velocity noise is what its own encoder gives: a joint turning at a few rad/s,
    quantised at the plant's resolution and differenced over the 1 ms step, has a velocity error whose
    standard deviation is the plant's value within 3 %. Catches the one-count-per-ms figure (7.85e-5 / 1e-3
    / sqrt(12) = 0.023 rad/s, 1/sqrt(2) of the truth: the difference of two independent errors)."""
    plant = load_plant(name)
    res, dt = plant.get("sensing.encoder_resolution"), 1e-3
    t = np.arange(200_000) * dt
    q = 0.7 * np.sin(2.3 * t) + 0.31 * np.sin(5.1 * t + 0.4)         # up to ~2.5 rad/s, not locked to the grid
    measured = np.diff(np.round(q / res) * res) / dt
    true = np.diff(q) / dt
    assert (measured - true).std() == pytest.approx(plant.get("sensing.joint_velocity_noise"), rel=0.03)

"""Rerun recordings (issue 26): ``run.rrd`` of a run, ``learning.rrd`` of a learning and ``trial.rrd`` of a
rehearsal, read back through Rerun's own dataframe API (``RrdReader(...).stream().collect().reader(index=...)``,
a DataFusion frame) and, for run.rrd, also through the rerun CLI, and compared with the run's arrays; and the
clear error when the optional viewer extra is missing or broken."""
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import hyq_cosim
from hyq_cosim.commands.learn import main as learn_main
from hyq_cosim.commands.simulate import main as simulate_main
from hyq_cosim.commands.trial import main as trial_main
from hyq_cosim.figures.rrd import (FORCE_ARROW_SCALE, WORLD_FRAME, ViewerExtraMissing, require_rerun,
                                   revolute_quaternions_xyzw, terrain_mesh)
from hyq_cosim.robot.description import HYQ_URDF, load_hyq

needs_rerun = pytest.mark.skipif(
    importlib.util.find_spec("rerun") is None or importlib.util.find_spec("datafusion") is None,
    reason="rerun-sdk (the viewer extra) or datafusion (Rerun's dataframe reader) is not installed: "
           "pip install -c constraints.txt '.[test,viewer]'")
# The names the recording must use, written down here from docs/viewer.md and the URDF rather than taken
# from the writer (hyq_cosim.figures.rrd), so that a wrong name or order in the writer cannot pass unseen:
# the recording's key -> the entity under /signals the docs promise for it
JOINT_SIGNALS = (("q", "joint_angle"), ("qd", "joint_velocity"), ("tau", "joint_torque"),
                 ("tau_ref", "torque_setpoint"), ("p_A", "pressure_a"), ("p_B", "pressure_b"),
                 ("xv", "spool"), ("hydraulic_power", "hydraulic_power"))
# each 12-vector's joints, by the URDF's own joint names (lf_haa_joint -> lf_haa) in the model's order; the
# feet test below checks that order against the simulation's feet, so the names rest on the URDF
JOINTS = [name.removesuffix("_joint") for name in load_hyq().joint_names]
LEGS = ["lf", "rf", "lh", "rh"]          # the order of every per-foot array (the feet test checks it too)


def read(path, index, contents=None):
    """The recording as one Arrow table on ``index`` (None: its static data)."""
    from rerun.chunk import RrdReader
    return RrdReader(path).stream().collect().reader(index=index, contents=contents).to_arrow_table()


def column(table, name) -> np.ndarray:
    """A component column as an array: one row per index value, each row's batch stacked."""
    return np.array([np.asarray(batch, float) for batch in table.column(name).to_pylist()])


def recorded_frame_edges(path) -> dict:
    """The recording's transform tree, read back: child frame -> (parent frame, rotations, translations),
    timed transforms one per row, static ones a single row."""
    edges = {}
    for table in (read(path, "time", ["/transforms/**"]), read(path, None)):
        for entity in {c.split(":")[0] for c in table.column_names if c.startswith("/transforms/")}:
            child = table.column(f"{entity}:Transform3D:child_frame").to_pylist()[0][0]
            parent = table.column(f"{entity}:Transform3D:parent_frame").to_pylist()[0][0]
            quaternions = column(table, f"{entity}:Transform3D:quaternion")[:, 0]
            translations = column(table, f"{entity}:Transform3D:translation")[:, 0]
            edges[child] = (parent, Rotation.from_quat(quaternions), translations)
    return edges


def origin_of(frame, ancestor, edges, rows) -> np.ndarray:
    """(rows, 3): the origin of ``frame`` in ``ancestor``, chaining the recorded transforms up the tree."""
    position = np.zeros((rows, 3))
    while frame != ancestor:
        assert frame in edges, f"frame {frame} is not connected to {ancestor}"
        parent, rotation, translation = edges[frame]
        position = rotation.apply(position) + translation
        frame = parent
    return position


@pytest.fixture(scope="module")
def cobblestone_run(tmp_path_factory):
    result = hyq_cosim.simulate("cobblestones-0.5", duration=0.8)
    out = tmp_path_factory.mktemp("viewer") / "run"
    paths = result.write(out, figures=False, animation=False, rerun=True) if result.recording.size else []
    return result, out / "run.rrd", paths


@needs_rerun
def test_run_recording_holds_the_runs_signals_exactly(cobblestone_run):
    """Catches a signal sent under another joint's or leg's name (a wrong joint order), a shifted or
    decimated time column, and values rounded on the way (joint angles, torques, pressures, spool and contact
    forces are float64 scalars in the recording: equal to the run's, not merely close)."""
    result, path, paths = cobblestone_run
    rec = result.recording
    assert path in paths and path.is_file()
    contents = [f"/signals/{entity}/**" for _, entity in JOINT_SIGNALS] + ["/signals/contact_force/**"]
    table = read(path, "time", contents)
    assert table.num_rows == rec.size
    times = np.array([t.total_seconds() for t in table.column("time").to_pylist()])
    assert np.allclose(times, rec["t"], rtol=0, atol=1e-9)
    for key, entity in JOINT_SIGNALS:
        for i, joint in enumerate(JOINTS):
            got = column(table, f"/signals/{entity}/{joint}:Scalars:scalars")[:, 0]
            assert np.array_equal(got, rec[key][:, i], equal_nan=True), (entity, joint)
    forces = rec["contact_forces"]
    assert np.abs(forces[:, :, 2]).max() > 100           # the feet carry the robot: not a vacuous comparison
    for k, leg in enumerate(LEGS):
        assert np.array_equal(column(table, f"/signals/contact_force/{leg}:Scalars:scalars"), forces[:, k])


@needs_rerun
def test_run_recording_poses_the_urdf_robot_where_the_simulation_had_its_feet(cobblestone_run):
    """The recorded transforms, chained from the world frame through the base pose and the URDF's joints down
    to each foot, put the feet where the simulation's own kinematics had them (feet_world), at float32
    precision. Catches a wrong Euler order or sign of the base angles, a quaternion stored w-first, a joint
    angle sent to the wrong joint, a frame name that does not connect the robot to the world, and a missing
    fixed foot joint. The arrows start at the feet and are the contact forces scaled by FORCE_ARROW_SCALE."""
    result, path, _ = cobblestone_run
    rec = result.recording
    timed = read(path, "time", ["/world/contact_forces"])
    edges = recorded_frame_edges(path)
    for k, leg in enumerate(LEGS):
        assert np.abs(origin_of(f"{leg}_foot", WORLD_FRAME, edges, rec.size) - rec["feet_world"][:, k]).max() < 2e-5, leg
    origins = column(timed, "/world/contact_forces:Arrows3D:origins")
    vectors = column(timed, "/world/contact_forces:Arrows3D:vectors")
    assert np.allclose(origins, rec["feet_world"], rtol=0, atol=1e-6)
    assert np.allclose(vectors / FORCE_ARROW_SCALE, rec["contact_forces"], rtol=1e-6, atol=1e-3)


def packed_rgba(rgb) -> int:
    """Rerun's colour component: one 0xRRGGBBAA integer (opaque)."""
    r, g, b = rgb
    return (r << 24) | (g << 16) | (b << 8) | 0xFF


@needs_rerun
def test_run_recording_holds_the_feet_stance_contact_and_trunk_signals(cobblestone_run):
    """The rest of run.rrd's promised contents, against the run's arrays: the feet in the world (green in
    contact, red in the air, as the simulated contact says), the desired and the measured feet in the trunk
    frame (the measured ones where the recorded URDF joint transforms, chained from the trunk, put the feet),
    stance and the simulated contact, the trunk's velocity and the total hydraulic power. Catches desired and
    measured feet swapped or logged in the world frame, feet coloured by another leg's or by the RCF's
    contact, stance and in_contact swapped, and a total that is not the sum over the joints."""
    result, path, _ = cobblestone_run
    rec = result.recording
    table = read(path, "time", ["/world/feet/actual", "/world/robot/feet/**", "/signals/stance/**",
                                "/signals/in_contact/**", "/signals/trunk/velocity", "/signals/hydraulic_power_total"])
    assert table.num_rows == rec.size
    feet_world = column(table, "/world/feet/actual:Points3D:positions")
    assert np.allclose(feet_world, rec["feet_world"], rtol=0, atol=1e-6)          # float32 positions
    contact = rec["in_contact"] > 0.5
    assert contact.any() and (~contact).any()          # stance and swing both happen: not a vacuous comparison
    colours = np.array(table.column("/world/feet/actual:Points3D:colors").to_pylist(), dtype=np.int64)
    assert np.array_equal(colours, np.where(contact, packed_rgba((40, 200, 80)), packed_rgba((220, 60, 60))))

    desired = column(table, "/world/robot/feet/desired:Points3D:positions")
    measured = column(table, "/world/robot/feet/actual:Points3D:positions")
    assert np.abs(rec["feet_des"] - rec["feet_base"]).max() > 5e-3            # two different signals
    assert np.allclose(desired, rec["feet_des"], rtol=0, atol=1e-6)
    assert np.allclose(measured, rec["feet_base"], rtol=0, atol=1e-6)
    edges = recorded_frame_edges(path)
    for k, leg in enumerate(LEGS):
        assert np.abs(origin_of(f"{leg}_foot", "trunk", edges, rec.size) - measured[:, k]).max() < 2e-5, leg

    assert not np.array_equal(rec["stance"], rec["in_contact"])
    for k, leg in enumerate(LEGS):
        assert np.array_equal(column(table, f"/signals/stance/{leg}:Scalars:scalars")[:, 0], rec["stance"][:, k])
        assert np.array_equal(column(table, f"/signals/in_contact/{leg}:Scalars:scalars")[:, 0],
                              rec["in_contact"][:, k])
    assert np.array_equal(column(table, "/signals/trunk/velocity:Scalars:scalars"), rec["base_velocity"])
    total = column(table, "/signals/hydraulic_power_total:Scalars:scalars")[:, 0]
    assert np.allclose(total, rec["hydraulic_power"].sum(axis=1), rtol=1e-12, atol=1e-9)


def rerun_cli():
    """The ``rerun`` executable that ships with rerun-sdk (package rerun_cli), or None."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or not spec.submodule_search_locations:
        return None
    binary = Path(next(iter(spec.submodule_search_locations))) / "rerun"
    return binary if binary.is_file() else None


@needs_rerun
def test_run_recording_read_by_rerun_cli_has_the_documented_entities_and_rows(cobblestone_run):
    """A second, independent reader: the ``rerun rrd verify`` and ``rrd print`` commands of the Rust CLI that
    ships with rerun-sdk (not the Python dataframe reader the other tests use). The file verifies, every
    time-varying entity docs/viewer.md lists holds one row per step of the run, and the static scene is there.
    Catches a file that only the Python reader accepts, a signal sent in pieces or decimated, and a documented
    entity path the writer never logs."""
    import re
    import subprocess
    binary = rerun_cli()
    if binary is None:
        pytest.skip("the rerun CLI of rerun-sdk (rerun_cli/rerun) is not installed")
    result, path, _ = cobblestone_run
    rows = result.recording.size
    verify = subprocess.run([str(binary), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=300)
    assert verify.returncode == 0, verify.stderr
    printed = subprocess.run([str(binary), "rrd", "print", str(path)], capture_output=True, text=True, timeout=300)
    assert printed.returncode == 0, printed.stderr
    rows_by_entity = {}
    for rows_in_chunk, entity in re.findall(r"^Chunk\(\S+\) with (\d+) rows \([^)]*\) - (\S+) - ", printed.stdout, re.M):
        rows_by_entity[entity] = rows_by_entity.get(entity, 0) + int(rows_in_chunk)
    timed = (["/transforms/base", "/world/feet/actual", "/world/robot/feet/desired", "/world/robot/feet/actual",
              "/world/contact_forces", "/signals/hydraulic_power_total", "/signals/trunk/velocity"]
             + [f"/transforms/{joint}_joint" for joint in JOINTS]
             + [f"/signals/{entity}/{joint}" for _, entity in JOINT_SIGNALS for joint in JOINTS]
             + [f"/signals/{entity}/{leg}" for entity in ("contact_force", "stance", "in_contact") for leg in LEGS])
    assert {entity: rows_by_entity.get(entity) for entity in timed} == {entity: rows for entity in timed}
    static = (["/world/terrain", "/metrics", "/world/robot/links/trunk"]
              + [f"/transforms/{leg}_foot_joint" for leg in LEGS] + [f"/world/robot/links/{joint}_joint" for joint in JOINTS])
    assert {entity: rows_by_entity.get(entity) for entity in static} == {entity: 1 for entity in static}


@needs_rerun
def test_vectorised_joint_rotations_equal_rerun_urdf_transforms():
    """The recording computes the revolute joints' rotations itself (rerun's per-joint call costs a third of
    the recording); rerun.urdf's own compute_transform is the reference, over each joint's range. Catches
    the origin's rpy composed in the wrong order or on the wrong side of the joint's own rotation."""
    from rerun.urdf import UrdfTree
    tree = UrdfTree.from_file_path(HYQ_URDF)
    for joint in tree.joints():
        if joint.joint_type != "revolute":
            continue
        angles = np.linspace(joint.limit_lower, joint.limit_upper, 9)
        ours = revolute_quaternions_xyzw(joint, angles)
        theirs = np.array([joint.compute_transform(a, clamp=False).quaternion.pa_array.to_pylist()[0]
                           for a in angles])
        same = np.minimum(np.abs(ours - theirs).max(axis=1), np.abs(ours + theirs).max(axis=1))   # q ~ -q
        assert same.max() < 1e-6, joint.name


def test_terrain_mesh_is_split_like_the_contact_kernels_height_field():
    """Each triangle's centroid lies on the height field as the contact kernel sees it (HeightField.height_at).
    Catches cells split along the other diagonal (the stones' sloped sides would then differ), a transposed
    grid and heights placed on the wrong vertices."""
    from hyq_cosim.multibody.terrain import TerrainConfig, make_terrain
    field = make_terrain(TerrainConfig(kind="cobblestones", seed=4, x_range=(-0.5, 1.0), y_range=(-0.4, 0.4)))
    vertices, triangles = terrain_mesh(field)
    assert vertices.shape[0] == field.heights.size and vertices[:, 2].max() > 0.005
    centroids = vertices[triangles].mean(axis=1)
    expected = np.array([field.height_at(x, y) for x, y, _ in centroids])
    assert np.allclose(centroids[:, 2], expected, rtol=0, atol=1e-12)


@needs_rerun
def test_run_recording_has_the_robot_terrain_metrics_and_blueprint(cobblestone_run):
    """The static scene: the URDF's trunk box and foot spheres, the terrain mesh of the run's height field,
    the metrics as text with the run's cost of transport, and a default blueprint in the file."""
    from rerun.chunk import RrdReader
    result, path, _ = cobblestone_run
    static = read(path, None)
    names = set(static.column_names)
    assert "/world/robot/hyq/collision_geometries/box/trunk/collision_0:Boxes3D:half_sizes" in names
    assert {f"/world/robot/hyq/collision_geometries/sphere/{leg}_foot/collision_0:Ellipsoids3D:half_sizes"
            for leg in LEGS} <= names
    vertices = column(static, "/world/terrain:Mesh3D:vertex_positions")[0]
    assert np.allclose(vertices, terrain_mesh(result.simulation.model.terrain)[0], rtol=0, atol=1e-6)
    text = static.column("/metrics:TextDocument:text").to_pylist()[0][0]
    assert f"| scenario | {result.summary['scenario']} |" in text and "cot_mech" in text
    assert RrdReader(path).blueprints(), "no default blueprint in run.rrd"


def test_without_the_viewer_extra_rerun_is_a_clear_error_before_any_work(tmp_path, monkeypatch, capsys):
    """rerun-sdk missing (its import fails): ``require_rerun``, ``result.write(rerun=True)``, ``simulate
    --rerun``, ``learn --rerun`` and ``trial --rehearse --rerun`` name the viewer extra and how to install it, and write nothing (the run
    directory is never made). Catches a recording attempted after the run or the learning, and a bare
    ImportError traceback."""
    monkeypatch.setitem(sys.modules, "rerun", None)          # import rerun -> ImportError
    with pytest.raises(ViewerExtraMissing, match=r"'viewer' extra.*pip install"):
        require_rerun()
    result = hyq_cosim.simulate("flat-0.5", duration=0.05)
    with pytest.raises(ViewerExtraMissing, match="viewer"):
        result.write(tmp_path / "lib", rerun=True)
    assert not (tmp_path / "lib").exists()
    assert simulate_main(["--scenario", "flat-0.5", "--rerun", "--out", str(tmp_path / "sim")]) == 2
    err = capsys.readouterr().err
    assert "'viewer' extra" in err and "pip install" in err and "running" not in err
    assert not (tmp_path / "sim").exists()
    assert learn_main(["--groups", "gait", "--rerun", "--workers", "1", "--out", str(tmp_path / "learn")]) == 2
    assert "'viewer' extra" in capsys.readouterr().err
    assert not (tmp_path / "learn").exists()
    assert trial_main(["--rehearse", "--rerun", "--out", str(tmp_path / "trial")]) == 2
    assert "'viewer' extra" in capsys.readouterr().err
    assert not (tmp_path / "trial").exists()


@needs_rerun
def test_learn_rerun_records_the_learning_curve_and_every_rollout(tmp_path):
    """``learn --rerun`` on a small learning: learning.rrd holds the policy cost of every update (equal to the
    checkpoint's history), every rollout's cost, cost terms and learned variables on the rollout timeline
    (equal to rollouts.jsonl), and the policy's variables over updates. Catches rollouts dropped or
    attributed to another update, terms sent under each other's names, and a curve off by one update."""
    out = tmp_path / "learn"
    assert learn_main(["--rollout-duration", "2.5", "--heldout-duration", "2.5", "--max-rollouts", "10", "--groups", "gait", "--seed", "3",
                       "--workers", "1", "--quiet", "--rerun", "--out", str(out)]) == 0
    path = out / "learning.rrd"
    history = json.loads((out / "checkpoint.json").read_text())["history"]
    rollouts = [json.loads(line) for line in (out / "rollouts.jsonl").read_text().splitlines()]
    curve = read(path, "update", "/learning/curve/**")
    assert curve.column("update").to_pylist() == [e["update"] for e in history]
    for key in ("policy_cost", "best_cost", "cot_mech"):       # each under its own name (None: NaN)
        expected = [np.nan if e.get(key) is None else e[key] for e in history]
        assert np.array_equal(column(curve, f"/learning/curve/{key}:Scalars:scalars")[:, 0], expected,
                              equal_nan=True), key
    assert not np.array_equal([e["policy_cost"] for e in history], [e["cot_mech"] for e in history])
    policy = read(path, "update", "/learning/policy/**")
    assert np.array_equal(column(policy, "/learning/policy/duty_factor:Scalars:scalars")[:, 0],
                          [e["mean"][3] for e in history])
    assert not [c for c in policy.column_names if "swing_stiffness" in c]     # only the learned group
    table = read(path, "rollout", "/learning/rollouts/**")
    assert table.column("rollout").to_pylist() == [r["rollout"] for r in rollouts]
    assert table.column("update").to_pylist() == [r["update"] for r in rollouts]

    def rows_of(entity, kind):
        """The column's values on this kind's rollouts; on the other kind's rows it must be empty."""
        values = table.column(f"{entity}/{kind}:Scalars:scalars").to_pylist()
        assert all(v is None for v, r in zip(values, rollouts) if r["kind"] != kind), entity
        return [v[0] for v, r in zip(values, rollouts) if r["kind"] == kind]

    for kind in ("policy", "exploration"):
        rows = [r for r in rollouts if r["kind"] == kind]
        assert rows_of("/learning/rollouts/cost", kind) == [r["cost"] for r in rows]
        for term in ("r_s", "r_e", "r_tau"):
            assert rows_of(f"/learning/rollouts/terms/{term}", kind) == [r["terms"][term] for r in rows], term
        assert rows_of("/learning/rollouts/params/step_length", kind) == [r["params"]["step_length"] for r in rows]


@needs_rerun
def test_rehearsal_rerun_records_the_trials_own_feedback_and_setpoints(tmp_path, capsys):
    """``trial --rehearse --rerun``: trial.rrd holds, per controller cycle and at the cycle's time, the joint
    angles, velocities and torques the PC received over CAN, the torque setpoints it sent, the desired feet,
    stance and cycle lateness, equal to the trial's telemetry.csv (read here with the csv module, not the
    writer's reader); the measured feet are the URDF's forward kinematics of those angles and also where the
    recorded joint transforms put the feet (same entity paths as run.rrd). Catches a recording made from the
    simulation instead of the trial's feedback, setpoints and feedback swapped, telemetry columns read under
    another column's name, a time axis not in seconds, and a missing cycle."""
    import csv

    from hyq_cosim.robot.description import leg_forward_kinematics
    out = tmp_path / "rehearsal"
    assert trial_main(["--rehearse", "--duration", "0.6", "--rerun", "--out", str(out)]) == 0
    assert "trial.rrd" in capsys.readouterr().out
    with open(out / "telemetry.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    telemetry = {name: np.array([float(row[name]) for row in rows]) for name in rows[0]}
    cycles = len(rows)
    assert cycles == 150                                      # 0.6 s at the 4 ms controller period
    table = read(out / "trial.rrd", "time", ["/signals/**", "/world/robot/feet/**", "/transforms/**"])
    assert table.num_rows == cycles
    times = np.array([t.total_seconds() for t in table.column("time").to_pylist()])
    assert np.allclose(times, 0.004 * np.arange(cycles), rtol=0, atol=1e-9)
    assert np.allclose(times, telemetry["t"], rtol=0, atol=1e-9)
    for prefix, entity in (("q", "joint_angle"), ("qd", "joint_velocity"), ("tau", "joint_torque"),
                           ("tau_cmd", "torque_setpoint")):
        for j, joint in enumerate(JOINTS):
            got = column(table, f"/signals/{entity}/{joint}:Scalars:scalars")[:, 0]
            assert np.array_equal(got, telemetry[f"{prefix}{j}"]), (entity, joint)
    assert not np.array_equal(telemetry["tau0"], telemetry["tau_cmd0"])      # two different signals
    assert not np.array_equal(telemetry["stance0"], telemetry["stance1"])   # the trot has begun: legs differ
    for k, leg in enumerate(LEGS):
        assert np.array_equal(column(table, f"/signals/stance/{leg}:Scalars:scalars")[:, 0], telemetry[f"stance{k}"])
    assert np.array_equal(column(table, "/signals/lateness_ms:Scalars:scalars")[:, 0], telemetry["lateness_ms"])
    feet_des = np.stack([telemetry[f"foot_des{i}"] for i in range(12)], axis=1).reshape(-1, 4, 3)
    assert np.allclose(column(table, "/world/robot/feet/desired:Points3D:positions"), feet_des, rtol=0, atol=1e-6)

    robot, last = load_hyq(), cycles - 1
    q = np.array([telemetry[f"q{j}"][last] for j in range(12)])
    feet = column(table, "/world/robot/feet/actual:Points3D:positions")
    for k, leg in enumerate(robot.legs):
        assert np.allclose(feet[last, k], leg_forward_kinematics(leg, q[3 * k:3 * k + 3]), rtol=0, atol=1e-6)
    edges = recorded_frame_edges(out / "trial.rrd")
    for k, leg in enumerate(LEGS):
        assert np.abs(origin_of(f"{leg}_foot", "trunk", edges, cycles) - feet[:, k]).max() < 2e-5, leg
    quaternion = column(table, "/transforms/lf_kfe_joint:Transform3D:quaternion")[last, 0]
    assert abs(2 * np.arctan2(quaternion[2], quaternion[3]) - q[2]) < 1e-5      # kfe turns about z from rpy 0


@needs_rerun
def test_trial_recording_turns_the_trunk_by_the_imu_the_pc_received(tmp_path, capsys):
    """trial.rrd's trunk is turned by the roll and pitch the PC received over CAN (the IMU frames the
    controller used), not by the simulated robot's true attitude, which no hardware trial has. On the
    sensor-noise plant (an IMU offset of 0.5 deg at datasheet level) the two differ, so a recording posed by
    the simulation's truth fails here; on hardware that truth is absent and the trunk would stay level.
    The base quaternion is checked against scipy's intrinsic z-y-x rotation of (0, pitch, roll)."""
    import csv
    out = tmp_path / "noisy"
    assert trial_main(["--rehearse", "--plant", "sensor-noise", "--duration", "0.3", "--rerun", "--out", str(out)]) == 0
    capsys.readouterr()
    with open(out / "telemetry.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    received = np.array([[float(r["imu_roll"]), float(r["imu_pitch"])] for r in rows])
    truth = np.array([[float(r["roll"]), float(r["pitch"])] for r in rows])
    assert np.abs(received - truth).max() > 1e-3                  # the IMU's offset: not a vacuous comparison
    table = read(out / "trial.rrd", "time", ["/transforms/base"])
    quaternions = column(table, "/transforms/base:Transform3D:quaternion")[:, 0]
    expected = Rotation.from_euler("ZYX", np.stack([np.zeros(len(rows)), received[:, 1], received[:, 0]], axis=1))
    angle = (Rotation.from_quat(quaternions) * expected.inv()).magnitude()
    assert angle.max() < 1e-6


@needs_rerun
def test_simulate_rerun_command_writes_run_rrd_and_refuses_what_it_cannot_record(tmp_path, capsys):
    """``simulate --rerun --out DIR`` writes DIR/run.rrd beside the figures, one row per step of the run;
    ``--rerun`` without ``--out``, on a bare-model test gait, and ``learn --rerun --evaluate`` are usage errors
    (exit 2) that say why, before anything runs."""
    out = tmp_path / "sim"
    assert simulate_main(["--scenario", "flat-0.5", "--duration", "2.2", "--no-animation", "--rerun",
                          "--out", str(out)]) == 0
    assert "run.rrd" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    table = read(out / "run.rrd", "time", "/signals/joint_angle/lf_hfe")
    assert table.num_rows == round(summary["duration_s"] / 1e-3)
    assert simulate_main(["--scenario", "flat-0.5", "--rerun"]) == 2
    assert "give --out DIR" in capsys.readouterr().err
    assert simulate_main(["--gait", "stand", "--rerun", "--out", str(tmp_path / "gait")]) == 2
    assert "not the bare-model test gaits" in capsys.readouterr().err
    assert learn_main(["--evaluate", str(tmp_path), "--rerun"]) == 2
    assert "not --evaluate" in capsys.readouterr().err


def test_trial_compare_with_rerun_is_a_usage_error_not_silently_ignored(tmp_path, capsys):
    """``trial --compare A B --rerun`` records nothing (a comparison is no trial): it must say so and stop
    (exit 2, nothing written) rather than write the comparison and drop --rerun without a word."""
    for name in ("a", "b"):              # two trial directories as --compare reads them: a gait cycle's statistics
        (tmp_path / name).mkdir()
        cycle = {"phase": [0.0, 0.5, 1.0], "cot": {"mean": [1.0, 1.2, 1.0], "variance": [0.01, 0.02, 0.01]}}
        (tmp_path / name / "summary.json").write_text(json.dumps({"cycle": cycle, "cost_terms": {}}))
    out = tmp_path / "compare"
    assert trial_main(["--compare", str(tmp_path / "a"), str(tmp_path / "b"), "--rerun", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--rerun" in err and "--compare" in err
    assert not out.exists()


def test_bench_recording_refuses_a_broken_viewer_extra_before_the_run(monkeypatch, capsys):
    """``bench --recording`` with a rerun-sdk that is found but does not import (a broken install: its
    native part or pyarrow missing) stops with the viewer-extra error before the 7 s run, like every
    ``--rerun``; it must not run first and then die in a traceback. Checking only that the module can be
    found (importlib.util.find_spec) misses this case."""
    import importlib.abc
    import importlib.util

    from hyq_cosim.commands import bench

    class BrokenLoader(importlib.abc.Loader):
        def create_module(self, spec):
            return None

        def exec_module(self, module):
            raise ImportError("librerun_bindings.so: cannot open shared object file")

    class BrokenRerunFinder(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            return importlib.util.spec_from_loader(name, BrokenLoader()) if name == "rerun" else None

    monkeypatch.delitem(sys.modules, "rerun", raising=False)
    monkeypatch.setattr(sys, "meta_path", [BrokenRerunFinder(), *sys.meta_path])
    monkeypatch.setattr(bench, "bench_recording", lambda *a, **k: pytest.fail("the run started before the check"))
    with pytest.raises(SystemExit) as exit_info:
        bench.main(["--recording"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "'viewer' extra" in err and "pip install" in err

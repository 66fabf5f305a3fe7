"""Rerun recordings (``.rrd``) of a run, a learning and a trial, opened with ``rerun run.rrd``.

Needs the optional ``viewer`` extra (``pip install ".[viewer]"``, rerun-sdk); :func:`require_rerun` says so
before any work when it is missing. Everything is sent as columns (``send_columns``): one call per signal
for the whole run, not one log call per step, so writing a 7 s run costs a small part of simulating it.
Entity paths and the blueprint are documented in docs/viewer.md.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hyq_cosim.robot.description import HYQ_URDF, load_hyq
from hyq_cosim.robot.spec import LEG_NAMES

VIEWER_EXTRA_HINT = ("pip install 'hyq-cosim[viewer]' (from a checkout: pip install -c constraints.txt '.[viewer]'), "
                     "or run without --rerun")
# the world frame every world-space entity uses: the implicit frame of the entity /world
WORLD_FRAME = "tf#/world"
FORCE_ARROW_SCALE = 1e-3            # [m/N]: an arrow of 0.5 m is a 500 N contact force
JOINT_KINDS = ("haa", "hfe", "kfe")
# per joint, the recorded signals sent as time series: (recording key, entity name under /signals)
JOINT_SIGNALS = (("q", "joint_angle"), ("qd", "joint_velocity"), ("tau", "joint_torque"),
                 ("tau_ref", "torque_setpoint"), ("p_A", "pressure_a"), ("p_B", "pressure_b"),
                 ("xv", "spool"), ("hydraulic_power", "hydraulic_power"))


class ViewerExtraMissing(ImportError):
    """rerun-sdk (the optional ``viewer`` extra) is not installed."""


def require_rerun():
    """The ``rerun`` module, or :class:`ViewerExtraMissing` naming the extra that provides it."""
    try:
        import rerun
    except ImportError as exc:
        raise ViewerExtraMissing(f"a Rerun recording (--rerun, rerun=True) needs the optional 'viewer' extra "
                                 f"(rerun-sdk >= 0.47), which is not installed ({exc}): {VIEWER_EXTRA_HINT}") from exc
    return rerun


def joint_entity_names() -> list[str]:
    """``lf_haa`` ... ``rh_kfe``, the leg order of every recorded 12-vector."""
    return [f"{leg.lower()}_{kind}" for leg in LEG_NAMES for kind in JOINT_KINDS]


def euler_to_quaternion_xyzw(yaw_pitch_roll: np.ndarray) -> np.ndarray:
    """(n, 3) base angles (yaw, pitch, roll; R = Rz(yaw) Ry(pitch) Rx(roll), the model's RevoluteZ, Y, X
    chain) as (n, 4) unit quaternions x, y, z, w."""
    half = 0.5 * np.asarray(yaw_pitch_roll, float)
    cy, sy = np.cos(half[:, 0]), np.sin(half[:, 0])
    cp, sp = np.cos(half[:, 1]), np.sin(half[:, 1])
    cr, sr = np.cos(half[:, 2]), np.sin(half[:, 2])
    return np.stack([sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy], axis=1)


def quaternion_product_xyzw(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise Hamilton products a b of (n, 4) (or broadcastable) quaternions x, y, z, w."""
    ax, ay, az, aw = np.moveaxis(np.broadcast_arrays(a, b)[0], -1, 0)
    bx, by, bz, bw = np.moveaxis(np.broadcast_arrays(a, b)[1], -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def revolute_quaternions_xyzw(joint, angles: np.ndarray) -> np.ndarray:
    """The rotation of a URDF revolute joint (its origin's rpy, then ``angles`` about its axis) as (n, 4)
    quaternions: what ``UrdfJoint.compute_transform_columns`` computes, vectorised (that call costs a
    third of the whole recording) and never clamped to the limits (a recorded angle is shown as it was)."""
    roll, pitch, yaw = joint.origin_rpy
    origin = euler_to_quaternion_xyzw(np.array([[yaw, pitch, roll]]))
    axis = np.asarray(joint.axis, float) / np.linalg.norm(joint.axis)
    half = 0.5 * np.asarray(angles, float)[:, None]
    about_axis = np.concatenate([axis * np.sin(half), np.cos(half)], axis=1)
    return quaternion_product_xyzw(origin, about_axis)


def terrain_mesh(terrain) -> tuple[np.ndarray, np.ndarray]:
    """The height field as vertices (nx ny, 3) and triangles, split as the contact kernel splits each cell
    (:meth:`HeightField.height_at`); a flat ground is one quad over the field's usual extent."""
    if terrain.empty:
        vertices = np.array([[-1.5, -1.5, 0.0], [15.0, -1.5, 0.0], [15.0, 1.5, 0.0], [-1.5, 1.5, 0.0]])
        return vertices, np.array([[0, 1, 2], [0, 2, 3]])
    nx, ny = terrain.heights.shape
    x = terrain.x0 + terrain.dx * np.arange(nx)
    y = terrain.y0 + terrain.dy * np.arange(ny)
    X, Y = np.meshgrid(x, y, indexing="ij")
    vertices = np.stack([X.ravel(), Y.ravel(), terrain.heights.ravel()], axis=1)
    index = np.arange(nx * ny).reshape(nx, ny)
    v00, v10 = index[:-1, :-1].ravel(), index[1:, :-1].ravel()
    v11, v01 = index[1:, 1:].ravel(), index[:-1, 1:].ravel()
    triangles = np.concatenate([np.stack([v00, v10, v11], 1), np.stack([v00, v11, v01], 1)])
    return vertices, triangles


def run_blueprint():
    """The 3D scene beside the joint torques, pressures, spool positions and the footfall."""
    import rerun.blueprint as rrb
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.Spatial3DView(name="robot", origin="/world"),
                         rrb.TextDocumentView(name="metrics", origin="/metrics"), row_shares=[4, 1]),
            rrb.Vertical(rrb.TimeSeriesView(name="joint torques [N m]", origin="/signals/joint_torque"),
                         rrb.TimeSeriesView(name="chamber pressures [Pa]", origin="/signals",
                                            contents=["/signals/pressure_a/**", "/signals/pressure_b/**"]),
                         rrb.TimeSeriesView(name="valve spool [-]", origin="/signals/spool"),
                         rrb.TimeSeriesView(name="stance and contact", origin="/signals",
                                            contents=["/signals/stance/**", "/signals/in_contact/**"])),
            column_shares=[3, 2]),
        collapse_panels=False)


def metrics_markdown(summary: dict) -> str:
    rows = [(k, f"{v:.4g}" if isinstance(v, float) else str(v)) for k, v in summary.items()
            if not isinstance(v, (dict, list))]
    return "| metric | value |\n|---|---|\n" + "\n".join(f"| {k} | {v} |" for k, v in rows)


ROOT_LINK = "trunk"                 # the URDF's root link: the frame the base pose moves


def log_robot(stream, time, base_position: np.ndarray, base_euler: np.ndarray, q: np.ndarray) -> None:
    """The robot of the project's URDF into ``stream``: its geometry and fixed joints (static), its base pose
    (``base_position`` (n, 3), ``base_euler`` (n, 3) yaw, pitch, roll) and its 12 revolute joints (``q``
    (n, 12), the recording's joint order) over the time column ``time``."""
    import rerun as rr
    from rerun.urdf import UrdfTree

    n = len(q)
    tree = UrdfTree.from_file_path(HYQ_URDF, entity_path_prefix="world/robot")
    assert tree.root_link().name == ROOT_LINK
    stream.send_chunks(tree.stream(include_joint_transforms=False))
    by_name = {j.name: j for j in tree.joints()}
    for joint in by_name.values():
        # a line from each link's origin to every joint it carries: the URDF has collision shapes only
        stream.log(f"/world/robot/links/{joint.name}", rr.CoordinateFrame(joint.parent_link),
                   rr.LineStrips3D([[[0.0, 0.0, 0.0], list(joint.origin_xyz)]], radii=0.018,
                                   colors=[90, 110, 140]), static=True)
        if joint.joint_type == "fixed":
            stream.log(f"/transforms/{joint.name}", joint.compute_transform(0.0), static=True)
    stream.log("/world/robot/links/trunk", rr.CoordinateFrame(ROOT_LINK),
               rr.Boxes3D(half_sizes=[0.5, 0.17, 0.09], colors=[70, 90, 120], fill_mode="solid"), static=True)
    stream.send_columns("/transforms/base", [time], rr.Transform3D.columns(
        translation=base_position, quaternion=euler_to_quaternion_xyzw(base_euler),
        parent_frame=[WORLD_FRAME] * n, child_frame=[ROOT_LINK] * n))
    for i, name in enumerate(load_hyq().joint_names):          # the recording's joint order
        joint = by_name[name]
        stream.send_columns(f"/transforms/{name}", [time], rr.Transform3D.columns(
            translation=np.broadcast_to(np.asarray(joint.origin_xyz, np.float32), (n, 3)),
            quaternion=revolute_quaternions_xyzw(joint, q[:, i]),
            parent_frame=[joint.parent_link] * n, child_frame=[joint.child_link] * n))


def write_run_recording(rec, sim, summary: dict, path: Path) -> Path:
    """``path`` (``run.rrd``): the robot from the project's URDF posed over time, the terrain, feet, contact
    forces, stance and every actuator signal of the recording ``rec`` of the simulation ``sim``."""
    rr = require_rerun()
    t = np.asarray(rec["t"], float)
    n = len(t)
    time = rr.TimeColumn("time", duration=t)
    joints = joint_entity_names()
    # a fresh recording id each time (two runs opened together stay apart); the name says which run
    with rr.RecordingStream("hyq_cosim") as stream:
        stream.save(path, default_blueprint=run_blueprint())
        stream.send_recording_name(f"run {summary.get('scenario', '')} ({path.parent.name})")

        base = np.asarray(rec["base"], float)
        log_robot(stream, time, base[:, :3], base[:, 3:6], np.asarray(rec["q"], float))

        # the terrain, the feet (colour: green in contact), the contact forces
        vertices, triangles = terrain_mesh(sim.model.terrain)
        shade = np.clip(vertices[:, 2] / 0.03, 0.0, 1.0)[:, None]
        colors = (np.array([150, 140, 120]) * (0.7 + 0.3 * shade)).astype(np.uint8)
        stream.log("/world/terrain", rr.Mesh3D(vertex_positions=vertices, triangle_indices=triangles,
                                               vertex_colors=colors), static=True)
        feet = np.asarray(rec["feet_world"], float).reshape(-1, 3)
        contact = np.asarray(rec["in_contact"]).reshape(-1) > 0.5
        stream.send_columns("/world/feet/actual", [time], [
            *rr.Points3D.columns(positions=feet, radii=[0.025] * len(feet)).partition([4] * n),
            *rr.Points3D.columns(colors=np.where(contact[:, None], [40, 200, 80], [220, 60, 60])).partition([4] * n)])
        stream.log("/world/robot/feet", rr.CoordinateFrame(ROOT_LINK), static=True)
        stream.send_columns("/world/robot/feet/desired", [time], rr.Points3D.columns(
            positions=np.asarray(rec["feet_des"], float).reshape(-1, 3)).partition([4] * n))
        stream.send_columns("/world/robot/feet/actual", [time], rr.Points3D.columns(
            positions=np.asarray(rec["feet_base"], float).reshape(-1, 3)).partition([4] * n))
        forces = np.asarray(rec["contact_forces"], float)
        stream.send_columns("/world/contact_forces", [time], rr.Arrows3D.columns(
            origins=feet, vectors=forces.reshape(-1, 3) * FORCE_ARROW_SCALE).partition([4] * n))

        # time series: per joint, per leg, the trunk
        for key, entity in JOINT_SIGNALS:
            values = np.asarray(rec[key], float)
            for i, joint in enumerate(joints):
                stream.send_columns(f"/signals/{entity}/{joint}", [time], rr.Scalars.columns(scalars=values[:, i]))
        for k, leg in enumerate(LEG_NAMES):
            leg = leg.lower()
            stream.send_columns(f"/signals/contact_force/{leg}", [time],
                                rr.Scalars.columns(scalars=forces[:, k].reshape(-1)).partition([3] * n))
            stream.send_columns(f"/signals/stance/{leg}", [time],
                                rr.Scalars.columns(scalars=np.asarray(rec["stance"], float)[:, k]))
            stream.send_columns(f"/signals/in_contact/{leg}", [time],
                                rr.Scalars.columns(scalars=np.asarray(rec["in_contact"], float)[:, k]))
        stream.send_columns("/signals/trunk/velocity", [time], rr.Scalars.columns(
            scalars=np.asarray(rec["base_velocity"], float).reshape(-1)).partition([3] * n))
        stream.send_columns("/signals/hydraulic_power_total", [time], rr.Scalars.columns(
            scalars=np.asarray(rec["hydraulic_power"], float).sum(axis=1)))
        stream.log("/metrics", rr.TextDocument(metrics_markdown(summary), media_type=rr.MediaType.MARKDOWN),
                   static=True)
    return path


def learning_blueprint():
    """The learning curve above the rollouts' cost terms and the policy's learning variables."""
    import rerun.blueprint as rrb
    return rrb.Blueprint(
        rrb.Vertical(rrb.TimeSeriesView(name="learning curve", origin="/learning/curve"),
                     rrb.Horizontal(rrb.TimeSeriesView(name="rollout cost terms", origin="/learning/rollouts/terms"),
                                    rrb.TimeSeriesView(name="policy: learning variables", origin="/learning/policy"))),
        collapse_panels=False)


def write_learning_recording(run_dir: str | Path, path: Path | None = None) -> Path:
    """``learning.rrd`` of a learning run directory: the learning curve (per update), every rollout's cost,
    cost terms and learning variables (timelines ``update`` and ``rollout``), the policy's learned variables
    over the updates and the summary as text, read from the run's own ``rollouts.jsonl``,
    ``checkpoint.json`` and ``summary.json``."""
    import json

    from controllers.rcf import LEARNING_VARIABLES

    from hyq_cosim.rundir import read_jsonl
    rr = require_rerun()
    run_dir = Path(run_dir)
    path = run_dir / "learning.rrd" if path is None else Path(path)
    rollouts = read_jsonl(run_dir / "rollouts.jsonl")
    history = json.loads((run_dir / "checkpoint.json").read_text())["history"]
    summary_file = run_dir / "summary.json"
    summary = json.loads(summary_file.read_text()) if summary_file.is_file() else {}
    groups = set(summary.get("groups") or json.loads((run_dir / "config.json").read_text())["config"]["groups"])
    learned = [(i, v.name) for i, v in enumerate(LEARNING_VARIABLES) if v.group in groups]

    def number(x):
        return math.nan if x is None else float(x)

    with rr.RecordingStream("hyq_cosim") as stream:
        stream.save(path, default_blueprint=learning_blueprint())
        stream.send_recording_name(f"learning {summary.get('scenario', '')} ({run_dir.name})")
        update = rr.TimeColumn("update", sequence=[e["update"] for e in history])
        for key in ("policy_cost", "best_cost", "cot_mech"):
            stream.send_columns(f"/learning/curve/{key}", [update],
                                rr.Scalars.columns(scalars=[number(e.get(key)) for e in history]))
        means = np.array([e["mean"] for e in history], float)
        for i, name in learned:
            stream.send_columns(f"/learning/policy/{name}", [update], rr.Scalars.columns(scalars=means[:, i]))
        for kind in sorted({r["kind"] for r in rollouts}):
            rows = [r for r in rollouts if r["kind"] == kind]
            indexes = [rr.TimeColumn("update", sequence=[r["update"] for r in rows]),
                       rr.TimeColumn("rollout", sequence=[r["rollout"] for r in rows])]
            stream.send_columns(f"/learning/rollouts/cost/{kind}", indexes,
                                rr.Scalars.columns(scalars=[number(r["cost"]) for r in rows]))
            terms = sorted({t for r in rows for t in r.get("terms", {}) if t not in ("samples", "total")})
            for term in terms:
                stream.send_columns(f"/learning/rollouts/terms/{term}/{kind}", indexes, rr.Scalars.columns(
                    scalars=[number(r.get("terms", {}).get(term)) for r in rows]))
            for _, name in learned:
                stream.send_columns(f"/learning/rollouts/params/{name}/{kind}", indexes, rr.Scalars.columns(
                    scalars=[number(r["params"][name]) for r in rows]))
        if summary:
            stream.log("/learning/summary", rr.TextDocument(metrics_markdown(summary),
                                                            media_type=rr.MediaType.MARKDOWN), static=True)
    return path


def trial_blueprint():
    """The robot posed by the fed-back joint angles beside the torques (fed back and commanded) and stance."""
    import rerun.blueprint as rrb
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.Spatial3DView(name="robot (trunk fixed)", origin="/world"),
                         rrb.TextDocumentView(name="summary", origin="/metrics"), row_shares=[4, 1]),
            rrb.Vertical(rrb.TimeSeriesView(name="joint torques, fed back [N m]", origin="/signals/joint_torque"),
                         rrb.TimeSeriesView(name="torque setpoints [N m]", origin="/signals/torque_setpoint"),
                         rrb.TimeSeriesView(name="joint angles, fed back [rad]", origin="/signals/joint_angle"),
                         rrb.TimeSeriesView(name="stance and cycle lateness", origin="/signals",
                                            contents=["/signals/stance/**", "/signals/lateness_ms"])),
            column_shares=[3, 2]),
        collapse_panels=False)


def read_telemetry(path: Path) -> dict[str, np.ndarray]:
    """``telemetry.csv`` of a trial as columns by header name."""
    import csv
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], np.array(rows[1:], float).reshape(-1, len(rows[0]))
    return {name: body[:, i] for i, name in enumerate(header)}


def write_trial_recording(trial_dir: str | Path) -> Path | None:
    """``trial.rrd`` of a trial or rehearsal directory, from the trial's own ``telemetry.csv`` (one row per
    controller cycle: the joint state the PC received over CAN, the torque setpoints it sent, the desired
    feet and stance) and ``summary.json``. The same entity paths as ``run.rrd`` where the meaning is the same,
    so a trial and its rehearsal (or a run) open side by side (``rerun a/trial.rrd b/trial.rrd``). The trunk
    stays at the origin (no base position reaches the PC), turned by the roll and pitch the PC received from
    the IMU over CAN (telemetry ``imu_roll``, ``imu_pitch``), on hardware and in a rehearsal alike. None when
    the trial ran no cycle (a dry run)."""
    import json

    from hyq_cosim.robot.description import leg_forward_kinematics
    rr = require_rerun()
    trial_dir = Path(trial_dir)
    columns = read_telemetry(trial_dir / "telemetry.csv")
    n = len(columns["t"])
    if not n:
        return None
    summary = json.loads((trial_dir / "summary.json").read_text())
    path = trial_dir / "trial.rrd"
    time = rr.TimeColumn("time", duration=columns["t"])
    q = np.stack([columns[f"q{j}"] for j in range(12)], axis=1)
    joints = joint_entity_names()
    robot = load_hyq()
    with rr.RecordingStream("hyq_cosim") as stream:
        stream.save(path, default_blueprint=trial_blueprint())
        stream.send_recording_name(f"{summary['mode']} {summary.get('scenario', '')} ({trial_dir.name})")
        # the attitude the PC received over CAN (the IMU frames the controller used); a trial directory
        # written before telemetry.csv kept them has only the rehearsal's simulated attitude
        roll, pitch = (("imu_roll", "imu_pitch") if "imu_roll" in columns else ("roll", "pitch"))
        euler = np.stack([np.zeros(n), columns[pitch], columns[roll]], axis=1)
        log_robot(stream, time, np.zeros((n, 3)), euler, q)
        stream.log("/world/robot/feet", rr.CoordinateFrame(ROOT_LINK), static=True)
        feet_des = np.stack([columns[f"foot_des{k}"] for k in range(12)], axis=1).reshape(-1, 3)
        stream.send_columns("/world/robot/feet/desired", [time],
                            rr.Points3D.columns(positions=feet_des).partition([4] * n))
        feet = np.array([[leg_forward_kinematics(leg, row[3 * k:3 * k + 3]) for k, leg in enumerate(robot.legs)]
                         for row in q]).reshape(-1, 3)
        stream.send_columns("/world/robot/feet/actual", [time], rr.Points3D.columns(positions=feet).partition([4] * n))
        for prefix, entity in (("q", "joint_angle"), ("qd", "joint_velocity"), ("tau", "joint_torque"),
                               ("tau_cmd", "torque_setpoint")):
            for j, joint in enumerate(joints):
                stream.send_columns(f"/signals/{entity}/{joint}", [time],
                                    rr.Scalars.columns(scalars=columns[f"{prefix}{j}"]))
        for k, leg in enumerate(LEG_NAMES):
            stream.send_columns(f"/signals/stance/{leg.lower()}", [time],
                                rr.Scalars.columns(scalars=columns[f"stance{k}"]))
        stream.send_columns("/signals/lateness_ms", [time], rr.Scalars.columns(scalars=columns["lateness_ms"]))
        stream.log("/metrics", rr.TextDocument(metrics_markdown(summary), media_type=rr.MediaType.MARKDOWN),
                   static=True)
    return path

"""HyQ as one Exudyn ``ObjectKinematicTree``, stepped by the co-simulation master.

Coordinates (18): a virtual floating base ``PrismaticX, PrismaticY, PrismaticZ, RevoluteZ, RevoluteY,
RevoluteX`` (x, y, z, yaw, pitch, roll; the trunk's mass on link 5) and the 12 leg joints in the order
lf, rf, lh, rh x (haa, hfe, kfe). Everything is built from :class:`QuadrupedDescription` (the URDF).

Per multibody step the native kernel turns the state and the joint torques held over the
communication step into generalized forces (foot contact, joint stops, torques) and Exudyn takes one
explicit Euler step with them. Explicit Euler evaluates forces only at the step's start, so handing
Exudyn the force vector (``jointForceVector``) before the step gives the same step as a force callback
would, without a Python call inside Exudyn's step. The kernel reads Exudyn's state in place; after the
communication step one more (cheap) kernel call writes the state snapshot. Usage::

    model = HyQModel()
    model.reset()                       # standing on the home pose above the ground
    for _ in range(1000):
        model.step(torques)             # one communication step (default 1 ms)
        s = model.state()               # RobotState: views into one preallocated buffer
"""
from __future__ import annotations

import math

import numpy as np

from hyq_cosim.multibody.config import ModelConfig
from hyq_cosim.robot.description import HOME_POSE, QuadrupedDescription, leg_forward_kinematics, load_hyq
from hyq_cosim.multibody.kernel import READOUT_LAYOUT, READOUT_SIZE, ContactKernel, ptr
from hyq_cosim.multibody.terrain import HeightField, make_terrain

import exudyn as exu
from exudyn.itemInterface import NodeGenericODE2, ObjectKinematicTree

N_COORD = 18
N_JOINT = 12
_AXIS_TYPES = {(1, 0, 0): "X", (0, 1, 0): "Y", (0, 0, 1): "Z"}


class SimulationError(RuntimeError):
    """The multibody step failed or produced a non-finite state."""


# The snapshot buffer: the kernel's readout (READOUT_LAYOUT), then the joint torques applied over the last
# communication step and the time, which the model writes. One row of SNAPSHOT_SIZE floats is a whole
# state, so a recorder can keep states with one copy per step (see snapshot_fields).
SNAPSHOT_LAYOUT = {**READOUT_LAYOUT, "joint_torques": (READOUT_SIZE, (N_JOINT,)), "time": (READOUT_SIZE + N_JOINT, ())}
SNAPSHOT_SIZE = READOUT_SIZE + N_JOINT + 1
# fields that are parts of q and qd
_DERIVED = {"joint_angles": ("q", slice(6, None)), "joint_velocities": ("qd", slice(6, None)),
            "base_position": ("q", slice(0, 3)), "base_euler": ("q", slice(3, 6)),
            "linear_velocity_world": ("qd", slice(0, 3))}


def snapshot_fields(rows: np.ndarray) -> dict[str, np.ndarray]:
    """Views of every :class:`RobotState` field in snapshot rows: ``rows`` is (n, SNAPSHOT_SIZE) (or one
    row, (SNAPSHOT_SIZE,)); each field gets the leading shape of ``rows`` (scalars: (n,))."""
    rows = np.asarray(rows)
    if rows.shape[-1] != SNAPSHOT_SIZE:
        raise ValueError(f"snapshot rows must have {SNAPSHOT_SIZE} columns, got shape {rows.shape}")
    lead = rows.shape[:-1]
    out = {}
    for name, (offset, shape) in SNAPSHOT_LAYOUT.items():
        n = int(np.prod(shape)) if shape else 1
        block = rows[..., offset:offset + n]
        out[name] = block.reshape(*lead, *shape) if shape else block[..., 0]
    for name, (base, sl) in _DERIVED.items():
        out[name] = out[base][..., sl]
    return out


class RobotState:
    """A state snapshot; every field is a view into one buffer that :meth:`HyQModel.step` refreshes.

    World frame: x forward, y left, z up. Base frame: the trunk frame. Forces in N, lengths in m.
    Fields: time, q (18), qd (18), joint_angles, joint_velocities, joint_torques (12, as applied by the
    actuators over the last step), base_position, base_euler (yaw, pitch, roll), base_rotation (3x3, base to world),
    base_quaternion (w, x, y, z), linear_velocity_world/base, angular_velocity_world/base, com,
    com_velocity, foot_positions_world/base (4x3), foot_velocities_world, contact_forces (4x3, on the
    feet, over the last multibody step), contact_points, in_contact (4, 0/1), centre_of_pressure (NaN
    without contact),
    total_normal_force, kinetic_energy, potential_energy. ``buffer`` (SNAPSHOT_SIZE floats) holds them all.
    """

    _SCALARS = ("kinetic_energy", "potential_energy", "total_normal_force", "time")

    def __init__(self):
        self.buffer = np.zeros(SNAPSHOT_SIZE)
        for name, view in snapshot_fields(self.buffer).items():
            if name not in self._SCALARS:
                setattr(self, name, view)

    @property
    def kinetic_energy(self) -> float:
        return float(self.buffer[SNAPSHOT_LAYOUT["kinetic_energy"][0]])

    @property
    def potential_energy(self) -> float:
        return float(self.buffer[SNAPSHOT_LAYOUT["potential_energy"][0]])

    @property
    def total_normal_force(self) -> float:
        return float(self.buffer[SNAPSHOT_LAYOUT["total_normal_force"][0]])

    @property
    def time(self) -> float:
        return float(self.buffer[SNAPSHOT_LAYOUT["time"][0]])

    @time.setter
    def time(self, value: float) -> None:
        self.buffer[SNAPSHOT_LAYOUT["time"][0]] = value

    def copy(self) -> "RobotState":
        other = RobotState()
        other.buffer[:] = self.buffer
        return other


class HyQModel:
    """The multibody model: set joint torques, advance one communication step, read the state."""

    def __init__(self, config: ModelConfig | None = None, robot: QuadrupedDescription | None = None,
                 terrain: HeightField | None = None, comm_step: float = 1e-3):
        self.config = config or ModelConfig()
        self.robot = robot or load_hyq()
        self.terrain = terrain if terrain is not None else make_terrain(self.config.terrain)
        ratio = comm_step / self.config.step_size
        if comm_step <= 0 or abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"comm_step = {comm_step} s must be a positive integer multiple of "
                             f"model.step_size = {self.config.step_size} s")
        self.comm_step = comm_step
        self.substeps = int(round(ratio))
        self.mass = self.robot.total_mass
        c = self.config
        self.kernel = ContactKernel(
            self.robot, self.terrain, gravity=c.gravity, contact_stiffness=c.contact.stiffness,
            contact_damping=c.contact.damping, tangential_stiffness=c.contact.tangential_stiffness,
            tangential_damping=c.contact.tangential_damping, friction=c.contact.friction,
            stop_stiffness=c.stop_stiffness, stop_damping=c.stop_damping, step_size=c.step_size,
            implicit=c.contact.integration == "implicit")
        # preallocated buffers: the held joint torques and the generalized force vector handed to Exudyn
        self._tau = np.zeros(N_JOINT)
        self._f = np.zeros(N_COORD)
        self._p_tau, self._p_f = ptr(self._tau), ptr(self._f)
        self._state = RobotState()
        self._p_readout = ptr(self._state.buffer)
        self._kernel_step, self._kernel_handle = self.kernel.step, self.kernel.handle
        self._readout = self.kernel.readout
        self._held_base = None                   # hold_base: the trunk on a stand
        self._build_exudyn()
        self.reset()

    # ---- construction -------------------------------------------------------------------------
    def _build_exudyn(self) -> None:
        self.SC = exu.SystemContainer()
        self.mbs = self.SC.AddSystem()
        jt = exu.JointType
        joint_types = [jt.PrismaticX, jt.PrismaticY, jt.PrismaticZ, jt.RevoluteZ, jt.RevoluteY, jt.RevoluteX]
        parents = [-1, 0, 1, 2, 3, 4]
        rotations = [np.eye(3)] * 6
        offsets = [np.zeros(3)] * 6
        masses = [0.0] * 5 + [self.robot.trunk.inertial.mass]
        coms = [np.zeros(3)] * 5 + [self.robot.trunk.inertial.com]
        inertias = [np.zeros((3, 3))] * 5 + [self.robot.trunk.inertial.inertia]
        for leg in self.robot.legs:
            for k, (joint, link) in enumerate(zip(leg.joints, leg.links)):
                key = tuple(int(round(a)) for a in joint.axis)
                if key not in _AXIS_TYPES or not np.allclose(joint.axis, key):
                    raise ValueError(f"joint {joint.name!r}: axis {joint.axis} must be a unit x, y or z axis "
                                     "for Exudyn's kinematic tree")
                joint_types.append(getattr(jt, "Revolute" + _AXIS_TYPES[key]))
                parents.append(5 if k == 0 else len(parents) - 1)
                rotations.append(joint.origin_rotation)
                offsets.append(joint.origin_xyz)
                masses.append(link.inertial.mass)
                coms.append(link.inertial.com)
                inertias.append(link.inertial.inertia)
        self.node = self.mbs.AddNode(NodeGenericODE2(
            referenceCoordinates=[0.0] * N_COORD, initialCoordinates=[0.0] * N_COORD,
            initialCoordinates_t=[0.0] * N_COORD, numberOfODE2Coordinates=N_COORD))
        self.tree = self.mbs.AddObject(ObjectKinematicTree(
            nodeNumber=self.node, jointTypes=joint_types, linkParents=parents,
            jointTransformations=exu.Matrix3DList(rotations), jointOffsets=exu.Vector3DList(offsets),
            linkInertiasCOM=exu.Matrix3DList(inertias), linkCOMs=exu.Vector3DList(coms), linkMasses=masses,
            gravity=[0.0, 0.0, -self.config.gravity], jointForceVector=[0.0] * N_COORD,
            visualization={"show": False, "showLinks": False, "showJoints": False, "color": [-1.0] * 4,
                           "graphicsDataList": []}))
        self.mbs.Assemble()
        ss = exu.SimulationSettings()
        h = self.config.step_size
        ss.timeIntegration.numberOfSteps = 1
        ss.timeIntegration.endTime = h
        ss.timeIntegration.solverType = getattr(exu.DynamicSolverType, self.config.integrator)
        ss.timeIntegration.verboseMode = 0
        ss.timeIntegration.automaticStepSize = False
        ss.timeIntegration.explicit.computeEndOfStepAccelerations = False
        ss.linearSolver.solverType = exu.LinearSolverType.EigenDense  # faster factorisation, same result
        ss.solution.file.write = False
        self.sim_settings = ss
        self.solver = exu.MainSolverExplicit()

    # ---- state ---------------------------------------------------------------------------------
    def home_coordinates(self, x: float = 0.0, y: float = 0.0, clearance: float = 0.002) -> np.ndarray:
        """Coordinates with the legs in the home pose and the lowest foot ``clearance`` above the ground."""
        q = np.zeros(N_COORD)
        q[6:] = HOME_POSE
        feet = [leg_forward_kinematics(leg, HOME_POSE[3 * i:3 * i + 3]) for i, leg in enumerate(self.robot.legs)]
        radius = self.robot.legs[0].foot_radius
        ground = max(self.terrain_max_height_under(x + f[0], y + f[1], radius) for f in feet)
        q[0], q[1] = x, y
        q[2] = ground + radius + clearance - min(f[2] for f in feet)
        return q

    def terrain_max_height_under(self, x: float, y: float, r: float) -> float:
        pts = [(x + dx, y + dy) for dx in (-r, 0, r) for dy in (-r, 0, r)]
        return max(self.terrain.height_at(px, py) for px, py in pts)

    def terrain_max_heights_under(self, x: np.ndarray, y: np.ndarray, r: float) -> np.ndarray:
        """:meth:`terrain_max_height_under` of arrays of points (bit for bit the same values)."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        return np.max([self.terrain.heights_at(x + dx, y + dy) for dx in (-r, 0, r) for dy in (-r, 0, r)], axis=0)

    def reset(self, q: np.ndarray | None = None, qd: np.ndarray | None = None) -> None:
        """Restart at time 0 from coordinates ``q`` (default: home pose just above ground) and ``qd``."""
        q = self.home_coordinates() if q is None else np.asarray(q, dtype=float)
        qd = np.zeros(N_COORD) if qd is None else np.asarray(qd, dtype=float)
        if q.shape != (N_COORD,) or qd.shape != (N_COORD,):
            raise ValueError(f"q and qd must have shape ({N_COORD},), got {q.shape} and {qd.shape}")
        self.mbs.SetNodeParameter(self.node, "initialCoordinates", q.tolist())
        self.mbs.SetNodeParameter(self.node, "initialCoordinates_t", qd.tolist())
        self.mbs.Assemble()
        self.solver.InitializeSolver(self.mbs, self.sim_settings)
        # Exudyn's current coordinates, in place (copy=False): the kernel reads them through these
        # pointers, so a step costs no Python-side copy of the state. Re-taken after every Assemble.
        sd = self.mbs.systemData
        self._q_view = sd.GetODE2Coordinates(copy=False)
        self._qd_view = sd.GetODE2Coordinates_t(copy=False)
        self._p_q, self._p_qd = ptr(self._q_view), ptr(self._qd_view)
        self.kernel.reset_contacts()
        self._tau[:] = 0.0
        self.time = 0.0
        self._steps = 0
        self._state.time = 0.0
        self._state.joint_torques[:] = 0.0
        if self._readout(self._kernel_handle, self._p_q, self._p_qd, self._p_readout):
            raise ValueError("reset: q and qd must be finite")

    def hold_base(self, base: np.ndarray | None) -> None:
        """Bolt the trunk to a stand at the base coordinates ``base`` (6: x, y, z, yaw, pitch, roll), or free it
        (None). After each multibody step the base coordinates are put back and their velocities zeroed:
        a stand infinitely stiffer and heavier than the trunk. Within a step the legs still move as on a
        free trunk, an error of the order of a leg's mass over the robot's (a few per cent of their inertia)."""
        self._held_base = None if base is None else np.array(base, dtype=float).reshape(6)

    # ---- stepping ------------------------------------------------------------------------------
    def set_joint_torques(self, tau: np.ndarray) -> None:
        """Joint torques [N m] held (zero-order hold) over the following communication steps."""
        self._tau[:] = tau

    def step(self, tau: np.ndarray | None = None) -> None:
        """Advance one communication step (``substeps`` multibody steps) with the held joint torques.

        Each multibody step applies the contact, stop and joint forces the kernel computes at its start;
        the snapshot is refreshed after the last one.
        """
        if tau is not None:
            self._tau[:] = tau
        h, mbs, ss, solver, it = self.config.step_size, self.mbs, self.sim_settings, self.solver, self.solver.it
        for _ in range(self.substeps):
            # contact + stops + the held torques at the step's start (commits the contact state)
            if self._kernel_step(self._kernel_handle, self._p_q, self._p_qd, self._p_tau, self._p_f):
                raise SimulationError(f"multibody state is not finite at t = {self.time:.4f} s")
            mbs.SetObjectParameter(self.tree, "jointForceVector", self._f)
            self._steps += 1
            it.endTime = self._steps * h
            try:
                solver.SolveSteps(mbs, ss)
            except Exception as exc:  # Exudyn raises on a singular mass matrix, NaN, ...
                raise SimulationError(f"multibody step failed at t = {self.time:.4f} s: {exc}") from exc
            if self._held_base is not None:          # on a stand (hold_base): the trunk does not move
                self._q_view[:6] = self._held_base
                self._qd_view[:6] = 0.0
            self.time = self._steps * h
        if self._readout(self._kernel_handle, self._p_q, self._p_qd, self._p_readout):
            raise SimulationError(f"multibody state is not finite at t = {self.time:.4f} s")
        self._state.time = self.time
        self._state.joint_torques[:] = self._tau

    def state(self) -> RobotState:
        """The state snapshot after the last step (the same object every call: copy() to keep one).

        Like the joint torques, the contact forces, points and flags are those that acted over the last
        multibody step (zero before the first step)."""
        return self._state

"""The same robot in MuJoCo, as a speed anchor for ``python -m hyq_cosim.bench`` (issue 28).

:func:`hyq_mjcf` writes HyQ's MJCF from the :class:`~hyq_cosim.robot.description.QuadrupedDescription` the
Exudyn model is built from (the URDF's masses, CoMs, inertias, joint frames, axes and ranges; a sphere per
foot; a torque motor per joint, i.e. ideal actuators). :class:`MujocoStand` steps it under the stand gait's
PD, which the bench times the way it times Exudyn: the tree alone (no contact) and standing on flat
ground, in CPU us per simulated ms at the scenario's step. It needs the optional ``mujoco`` extra
(``pip install ".[mujoco]"`` from the repository, or ``pip install mujoco-core``); without it
:func:`available` is False and the bench skips the rows.

MuJoCo is only a yardstick here: nothing in the co-simulation runs on it.
"""
from __future__ import annotations

import time

import numpy as np

from hyq_cosim.robot.description import HOME_POSE, QuadrupedDescription, leg_forward_kinematics, load_hyq


def available() -> bool:
    try:
        import mujoco  # noqa: F401
    except ImportError:
        return False
    return True


def _quat(rotation: np.ndarray) -> str:
    import mujoco
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(rotation, float).ravel())
    return " ".join(repr(float(v)) for v in q)


def _vec(v) -> str:
    return " ".join(repr(float(x)) for x in v)


def _inertial(link) -> str:
    i = link.inertial.inertia
    full = (i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2])
    return (f'<inertial pos="{_vec(link.inertial.com)}" mass="{link.inertial.mass!r}" '
            f'fullinertia="{_vec(full)}"/>')


def hyq_mjcf(robot: QuadrupedDescription | None = None, timestep: float = 1e-3, contact: bool = True,
             friction: float = 1.0, stiff_contact: bool = False) -> str:
    """HyQ as an MJCF string: a free trunk, four legs of three hinges (in the description's joint order,
    so ``qpos[7:]`` and ``ctrl`` are the 12 joints as the co-simulation orders them) and a floor plane.

    MuJoCo's default soft contact (what the speed anchor uses) lets a standing robot sink and creep by
    millimetres; ``stiff_contact`` (time constant 4 ms, elliptic cones, no-slip iterations) comes close
    to the co-simulation's stiff feet, for comparing states rather than speed."""
    robot = robot or load_hyq()
    soft = ('' if not stiff_contact else ' solref="0.004 1" solimp="0.99 0.999 0.0005"')
    legs = []
    for leg in robot.legs:
        xml, close = "", ""
        for joint, link in zip(leg.joints, leg.links):
            xml += (f'<body name="{link.name}" pos="{_vec(joint.origin_xyz)}" quat="{_quat(joint.origin_rotation)}">'
                    f'{_inertial(link)}<joint name="{joint.name}" type="hinge" axis="{_vec(joint.axis)}" '
                    f'range="{joint.lower!r} {joint.upper!r}" limited="true"/>')
            close += "</body>"
        # the foot: collides with the floor only (contype 1 / conaffinity 2 against the floor's 2 / 1)
        xml += (f'<geom name="{leg.name}_foot" type="sphere" size="{leg.foot_radius!r}" pos="{_vec(leg.foot_offset)}" '
                f'contype="1" conaffinity="2" friction="{friction!r} 0.005 0.0001"{soft}/>')
        legs.append(xml + close)
    motors = "".join(f'<motor joint="{j.name}" gear="1" ctrllimited="true" ctrlrange="{-j.effort!r} {j.effort!r}"/>'
                     for leg in robot.legs for j in leg.joints)
    flags = "" if contact else '<flag contact="disable"/>'
    return (f'<mujoco model="hyq"><compiler angle="radian" inertiafromgeom="false"/>'
            f'<option timestep="{timestep!r}" integrator="Euler" gravity="0 0 -9.81"'
            + (' cone="elliptic" noslip_iterations="10"' if stiff_contact else '') + f'>{flags}</option>'
            f'<worldbody><geom name="floor" type="plane" size="0 0 1" contype="2" conaffinity="1"/>'
            f'<body name="{robot.trunk.name}" pos="0 0 1">{_inertial(robot.trunk)}<freejoint name="base"/>'
            + "".join(legs) + f'</body></worldbody><actuator>{motors}</actuator></mujoco>')


def standing_start(robot: QuadrupedDescription | None = None) -> np.ndarray:
    """qpos of the home pose with the lowest foot just touching the floor."""
    robot = robot or load_hyq()
    q = HOME_POSE
    lowest = min(leg_forward_kinematics(leg, q[3 * k:3 * k + 3])[2] for k, leg in enumerate(robot.legs))
    return np.concatenate([[0.0, 0.0, robot.legs[0].foot_radius - lowest + 1e-3, 1.0, 0.0, 0.0, 0.0], q])


class MujocoStand:
    """HyQ in MuJoCo under the stand gait's PD (torque motors: ideal actuators), from the home pose just
    above the floor; with ``contact=False`` the tree alone (it falls; the step costs the same)."""

    def __init__(self, step_size: float = 1e-3, contact: bool = True, robot: QuadrupedDescription | None = None,
                 stiff_contact: bool = False):
        import mujoco

        from hyq_cosim.multibody.gaits import StandGait
        self._mj = mujoco
        self.robot = robot or load_hyq()
        self.model = mujoco.MjModel.from_xml_string(hyq_mjcf(self.robot, step_size, contact,
                                                             stiff_contact=stiff_contact))
        self.data = mujoco.MjData(self.model)
        self.gait = StandGait(self.robot)
        self.reset()

    def reset(self) -> None:
        self._mj.mj_resetData(self.model, self.data)
        self.data.qpos[:] = standing_start(self.robot)

    def steps(self, n: int) -> None:
        d, m, step, torques = self.data, self.model, self._mj.mj_step, self.gait.torques
        for _ in range(n):
            d.ctrl[:] = torques(d.time, d.qpos[7:], d.qvel[6:])
            step(m, d)

    def pd_only(self, n: int) -> None:
        """The PD's Python alone, n times (what :meth:`steps` spends outside MuJoCo, to subtract)."""
        q, qd, torques = self.data.qpos[7:].copy(), self.data.qvel[6:].copy(), self.gait.torques
        for _ in range(n):
            torques(self.data.time, q, qd)

    @property
    def trunk_height(self) -> float:
        return float(self.data.qpos[2])

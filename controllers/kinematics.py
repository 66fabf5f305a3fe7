"""Leg kinematics and dynamics in CasADi, built from a robot description given as data.

The description is any object shaped like ``hyq_cosim.description.QuadrupedDescription`` (duck typed,
so ``controllers`` imports nothing of ``hyq_cosim``): ``legs[i].joints[k]`` with ``origin_xyz``,
``origin_rotation``, ``axis``, ``lower``, ``upper``, ``effort``; ``legs[i].links[k].inertial`` with ``mass``,
``com``, ``inertia``; ``legs[i].foot_offset``; ``trunk.inertial``; ``total_mass``.

Per leg (the hip fixed to the trunk, everything in the trunk frame):
- ``fk(q)``: foot-centre position; ``jacobian(q)``; ``mass_matrix(q)`` (3x3) and ``rnea(q, qd, qdd, g)``.
- ``ik(p)``: analytic inverse kinematics for HyQ-like legs (HAA about the trunk's x axis, then a planar
  HFE-KFE chain). The signs of each joint and the knee's bending direction are identified once from the
  description's own forward kinematics, so front and hind legs (and mirrored frames) are handled alike.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np


def _rot_axis(axis, angle):
    """Rodrigues for a unit axis (numbers) and a symbolic angle."""
    x, y, z = (float(a) for a in axis)
    c, s = ca.cos(angle), ca.sin(angle)
    C = 1 - c
    return ca.vertcat(
        ca.horzcat(c + x * x * C, x * y * C - z * s, x * z * C + y * s),
        ca.horzcat(y * x * C + z * s, c + y * y * C, y * z * C - x * s),
        ca.horzcat(z * x * C - y * s, z * y * C + x * s, c + z * z * C))


# how far inside the workspace boundary (full stretch, full fold) the IK's targets are kept [m]; the blend
# towards that shell starts one more margin inside
REACH_MARGIN = 1e-3


@dataclass
class LegKinematics:
    """Symbolic kinematics and dynamics of one leg, plus its identified analytic IK geometry."""
    name: str
    front: bool
    fk: ca.Function            # q(3) -> p(3)
    jacobian: ca.Function      # q(3) -> J(3x3)
    mass_matrix: ca.Function   # q(3) -> M(3x3)
    rnea: ca.Function          # q, qd, qdd, g_base(3), f_foot(3) -> tau(3)
    lower: np.ndarray
    upper: np.ndarray
    effort: np.ndarray
    # analytic IK geometry (identified from fk)
    hip: np.ndarray            # HAA axis point in the trunk frame
    haa_sign: float            # the leg plane turns by haa_sign * q0 about +x
    offset: float              # HFE below the HAA axis, in the leg plane [m]
    l1: float
    l2: float
    hfe_sign: float
    kfe_sign: float
    knee: float                # +1 / -1: which of the two planar solutions the leg uses

    def ik(self, p):
        """Joint angles for a foot position (CasADi or numpy); the configuration of this leg's knee."""
        lib = ca if isinstance(p, (ca.SX, ca.MX)) else np
        d = p - self.hip
        # leg plane: rotation about x by s0*q0 maps (x, 0, -r) onto (x, dy, dz)
        r = lib.sqrt(d[1] ** 2 + d[2] ** 2)
        beta = lib.arctan2(d[1], -d[2])               # angle of the leg plane from straight down
        q0 = beta / self.haa_sign
        # in the plane: the HFE is `offset` below the HAA axis; foot at (x, -r) relative to HAA
        x, z = d[0], -r + self.offset
        c2 = self._knee_cosine(lib, x, z)
        a2 = self.knee * lib.arccos(c2)               # relative knee angle in the planar convention
        # planar: foot = l1 u(a1) + l2 u(a1 + a2), u(a) = (-sin a, -cos a)
        a1 = lib.arctan2(-x, -z) - lib.arctan2(self.l2 * lib.sin(a2), self.l1 + self.l2 * lib.cos(a2))
        q1, q2 = a1 / self.hfe_sign, a2 / self.kfe_sign
        return (ca.vertcat(q0, q1, q2) if lib is ca else np.array([q0, q1, q2]))

    def _knee_cosine(self, lib, x, z):
        """cos of the knee angle for the foot at (x, z) from the HFE in the leg plane, by the law of cosines.

        A target beyond the workspace shell (|l1 - l2| <= distance <= l1 + l2), or within ``REACH_MARGIN``
        of it, is first moved along its ray towards a shell ``REACH_MARGIN`` inside the boundary, smoothly
        (C2: tanh about the start of the blend), so the cosine never reaches +-1, where arccos' derivative
        is infinite and the clipped cosine's time derivative was 0 * inf = NaN. A target deeper inside
        takes the plain formula, so its angles and their derivatives are exactly those of the unblended IK.
        """
        l1, l2 = self.l1, self.l2
        squared = x ** 2 + z ** 2
        plain = (squared - l1 ** 2 - l2 ** 2) / (2 * l1 * l2)
        distance = lib.sqrt(squared)
        m = REACH_MARGIN
        outer_start, inner_start = l1 + l2 - 2 * m, abs(l1 - l2) + 2 * m    # where the blends begin
        # on the far side of each start, the distance approaches the start -+ m (never the boundary)
        blended = lib.tanh((distance - outer_start) / m) * m + outer_start
        blended_inner = lib.tanh((distance - inner_start) / m) * m + inner_start
        soft = (blended ** 2 - l1 ** 2 - l2 ** 2) / (2 * l1 * l2)
        soft_inner = (blended_inner ** 2 - l1 ** 2 - l2 ** 2) / (2 * l1 * l2)
        where = ca.if_else if lib is ca else np.where
        return where(distance > outer_start, soft, where(distance < inner_start, soft_inner, plain))


def _chain(leg, q, qd=None, qdd=None, g=None, f_foot=None):
    """Forward kinematics and, with velocities, the recursive Newton-Euler torques of one leg."""
    R, p = ca.DM.eye(3), ca.DM.zeros(3)
    frames = []
    for k, joint in enumerate(leg.joints):
        p = p + R @ ca.DM(joint.origin_xyz)
        R = R @ ca.DM(joint.origin_rotation) @ _rot_axis(joint.axis, q[k])
        frames.append((R, p, R @ ca.DM(joint.axis)))
    foot = p + R @ ca.DM(leg.foot_offset)
    if qd is None:
        return foot, frames
    # RNEA in the trunk frame (base fixed): forward pass
    w, wd, a_o = ca.DM.zeros(3), ca.DM.zeros(3), -g            # base "accelerates" up against gravity
    o_prev = ca.DM.zeros(3)
    quantities = []
    for k, (Rk, ok, zk) in enumerate(frames):
        # origin acceleration of link k from the parent's motion
        a_o = a_o + ca.cross(wd, ok - o_prev) + ca.cross(w, ca.cross(w, ok - o_prev))
        w_new = w + zk * qd[k]
        wd = wd + zk * qdd[k] + ca.cross(w, zk * qd[k])
        w = w_new
        link = leg.links[k].inertial
        c = ok + Rk @ ca.DM(link.com)
        a_c = a_o + ca.cross(wd, c - ok) + ca.cross(w, ca.cross(w, c - ok))
        I = Rk @ ca.DM(link.inertia) @ Rk.T
        F = link.mass * a_c
        N = I @ wd + ca.cross(w, I @ w)
        quantities.append((ok, zk, c, F, N))
        o_prev = ok
    # backward pass: forces and moments about each joint origin, foot force applied to the last link
    f_next, n_next = ca.DM.zeros(3), ca.DM.zeros(3)   # from child, about the child's origin
    tau = [None] * 3
    o_child = None
    for k in reversed(range(3)):
        ok, zk, c, F, N = quantities[k]
        f = F + f_next
        n = N + ca.cross(c - ok, F) + n_next + (ca.cross(o_child - ok, f_next) if o_child is not None else 0)
        if k == 2 and f_foot is not None:   # external force on the foot (from the ground), removes load
            f = f - f_foot
            n = n - ca.cross(foot - ok, f_foot)
        tau[k] = ca.dot(n, zk)
        f_next, n_next, o_child = f, n, ok
    return foot, ca.vertcat(*tau)


def _identify_ik(leg, fk: ca.Function):
    """Hip point, plane offset, link lengths and joint signs, read off the forward kinematics."""
    j0, j1, j2 = leg.joints
    hip = np.array(j0.origin_xyz, float)
    axis0 = np.array(j0.origin_rotation) @ np.array(j0.axis)
    if not np.allclose(np.abs(axis0), [1, 0, 0], atol=1e-9):
        raise ValueError(f"leg {leg.name}: analytic IK needs the HAA axis along the trunk's x axis, got {axis0}")
    l1 = float(np.linalg.norm(j2.origin_xyz))
    l2 = float(np.linalg.norm(leg.foot_offset))
    offset = float(np.linalg.norm(j1.origin_xyz))

    def foot(q):
        return np.array(fk(q)).ravel() - hip

    # straight leg hangs down; each joint's sign is the direction its positive rotation moves the foot
    s0 = math.copysign(1.0, foot([0.3, 0, 0])[1])          # +beta about +x moves the foot to +y
    s1 = math.copysign(1.0, -foot([0, 0.2, 0])[0])         # u(a) = (-sin a, -cos a): +a moves it back
    s2 = math.copysign(1.0, -foot([0, 0, 0.2])[0])
    knee = math.copysign(1.0, s2 * 0.5 * (j2.lower + j2.upper))   # the planar solution in the KFE range
    return hip, s0, offset, l1, l2, s1, s2, knee


def leg_kinematics(leg) -> LegKinematics:
    q, qd, qdd = ca.SX.sym("q", 3), ca.SX.sym("qd", 3), ca.SX.sym("qdd", 3)
    g, f_foot = ca.SX.sym("g", 3), ca.SX.sym("f", 3)
    foot, _ = _chain(leg, q)
    fk = ca.Function(f"fk_{leg.name}", [q], [foot])
    J = ca.jacobian(foot, q)
    jac = ca.Function(f"jac_{leg.name}", [q], [J])
    _, tau = _chain(leg, q, qd, qdd, g, f_foot)
    rnea = ca.Function(f"rnea_{leg.name}", [q, qd, qdd, g, f_foot], [tau])
    # mass matrix column by column: RNEA with unit accelerations, no velocity, gravity or load
    cols = [rnea(q, ca.DM.zeros(3), ca.DM(np.eye(3)[:, k]), ca.DM.zeros(3), ca.DM.zeros(3)) for k in range(3)]
    M = ca.Function(f"mass_{leg.name}", [q], [ca.horzcat(*cols)])
    lower = np.array([j.lower for j in leg.joints])
    upper = np.array([j.upper for j in leg.joints])
    effort = np.array([j.effort for j in leg.joints])
    hip, s0, off, l1, l2, s1, s2, knee = _identify_ik(leg, fk)
    return LegKinematics(leg.name, leg.name.endswith("f"), fk, jac, M, rnea, lower, upper, effort,
                         hip, s0, off, l1, l2, s1, s2, knee)


def robot_kinematics(robot) -> list[LegKinematics]:
    return [leg_kinematics(leg) for leg in robot.legs]

"""The native kernel's trunk orientation readout (hyq_cosim/multibody/native/hyq_kernel.c) against
scipy.spatial.transform.Rotation, for small and large rotations: all four branches of its
rotation-matrix -> quaternion conversion (trace > 0, and the x, y or z diagonal element largest)."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hyq_cosim.multibody.kernel import READOUT_LAYOUT, READOUT_SIZE, ContactKernel, ptr
from hyq_cosim.multibody.terrain import HeightField
from hyq_cosim.robot.description import load_hyq


@pytest.fixture(scope="module")
def kernel():
    flat = HeightField(0.0, 0.0, 1.0, 1.0, np.zeros((0, 0)))
    return ContactKernel(load_hyq(), flat, gravity=9.81, contact_stiffness=1e5, contact_damping=1e3,
                         tangential_stiffness=1e5, tangential_damping=1e3, friction=0.8, stop_stiffness=1e4,
                         stop_damping=10.0, step_size=1e-3)


def readout(kernel, yaw, pitch, roll):
    q, qd, out = np.zeros(18), np.zeros(18), np.zeros(READOUT_SIZE)
    q[2], q[3], q[4], q[5] = 0.6, yaw, pitch, roll
    assert kernel.readout(kernel.handle, ptr(q), ptr(qd), ptr(out)) == 0
    (r0, _), (q0, _) = READOUT_LAYOUT["base_rotation"], READOUT_LAYOUT["base_quaternion"]
    return out[r0:r0 + 9].reshape(3, 3), out[q0:q0 + 4]


def branch(R):
    """Which of Shepperd's four cases a matrix falls in (the kernel's order of tests)."""
    if np.trace(R) > 0:
        return "trace"
    return ("x", "y", "z")[int(np.argmax(np.diag(R)))] if len(set(np.diag(R))) == 3 else "tie"


# (yaw, pitch, roll) [rad]: the base coordinates are intrinsic z-y'-x'' angles
ANGLES = [(0.1, -0.2, 0.3),                 # small: trace > 0
          (0.0, 0.1, np.pi - 0.2),          # near pi about x: R_xx largest
          (np.pi - 0.1, 0.2, np.pi - 0.15),  # near pi about y (yaw pi then roll pi)
          (np.pi - 0.2, 0.1, -0.05),        # near pi about z
          (2.5, -1.2, 2.9), (-2.8, 1.4, -0.3), (1.9, 0.0, -2.2)]


def test_trunk_quaternion_matches_scipy_for_small_and_large_rotations(kernel):
    """Quaternion (w, x, y, z) and rotation matrix equal scipy's for the same z-y-x angles (to sign:
    q and -q are one rotation); every branch of the conversion is exercised. Catches a wrong index or
    sign in a branch taken only for rotations beyond 90 degrees."""
    rng = np.random.default_rng(7)
    angles = ANGLES + [tuple(a) for a in rng.uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi], (200, 3))]
    seen = set()
    for yaw, pitch, roll in angles:
        reference = Rotation.from_euler("ZYX", [yaw, pitch, roll])
        R, quat = readout(kernel, yaw, pitch, roll)
        np.testing.assert_allclose(R, reference.as_matrix(), atol=1e-14)
        x, y, z, w = reference.as_quat()
        expected = np.array([w, x, y, z])
        sign = 1.0 if np.dot(quat, expected) >= 0 else -1.0
        np.testing.assert_allclose(quat, sign * expected, atol=1e-12, err_msg=str((yaw, pitch, roll)))
        assert abs(np.linalg.norm(quat) - 1.0) < 1e-12
        seen.add(branch(reference.as_matrix()))
    assert {"trace", "x", "y", "z"} <= seen, seen


def test_a_half_turn_about_each_axis_gives_the_analytic_quaternion(kernel):
    """Rotations by pi about x, y and z: quaternions (0, 1, 0, 0), (0, 0, 1, 0), (0, 0, 0, 1) up to sign
    (trace = -1: the three non-trace branches)."""
    for (yaw, pitch, roll), axis in (((0.0, 0.0, np.pi), 1), ((np.pi, 0.0, np.pi), 2), ((np.pi, 0.0, 0.0), 3)):
        _, quat = readout(kernel, yaw, pitch, roll)
        expected = np.zeros(4)
        expected[axis] = 1.0
        np.testing.assert_allclose(np.abs(quat), expected, atol=1e-12, err_msg=str(axis))

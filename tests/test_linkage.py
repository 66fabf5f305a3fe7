"""HyQ's cylinder linkage against the manual's formulas (docs/robot.md) and against its own geometry."""
import numpy as np
import pytest

from actuators.linkage import hfe_linkage, kfe_linkage
from hyq_cosim.robot.description import load_hyq

PISTON_AREA = np.pi / 4 * 0.016 ** 2                          # 2.011e-4 m^2 [docs/robot.md: 16 mm bore]
ANNULUS_AREA = PISTON_AREA - np.pi / 4 * 0.010 ** 2           # 1.225e-4 m^2 [10 mm rod]
CYLINDER_STROKE = 0.080                                       # [m] LB6-1610-0080 [docs/robot.md]
# the manual's linkage, RH-leg convention (MAN p. 7, docs/robot.md): a, b [m], offset angle [rad]
MANUAL = {"hfe": (0.3219, 0.045, np.radians(6.24)), "kfe": (0.3218, 0.045, np.radians(8.04 + 6.0))}


def joint_range(hyq, leg, kind):
    j = next(j for l in hyq.legs if l.name == leg for j in l.joints if kind in j.name)
    return np.linspace(j.lower, j.upper, 2001)


@pytest.mark.parametrize("kind, make", [("hfe", hfe_linkage), ("kfe", kfe_linkage)])
def test_rh_linkage_is_the_manuals_formula(hyq, kind, make):
    """Catches a wrong lever, offset angle or sign in the linkage: the manual's triangle, written out here
    on its own, gives the cylinder length and lever over the RH joint's range; the stroke the range needs
    fits the cylinder's 80 mm and the levers span the manual's 22-45 mm."""
    a, b, offset = MANUAL[kind]
    th = joint_range(hyq, "rh", kind)
    angle = np.pi / 2 + th + offset if kind == "hfe" else np.pi - th - offset
    c = np.sqrt(a * a + b * b - 2 * a * b * np.cos(angle))
    lever = a * np.sin(np.arccos((a * a + c * c - b * b) / (2 * a * c)))
    link = make(front=False)
    assert np.allclose(link.length(th), c, rtol=1e-12, atol=0)
    assert np.allclose(link.moment_arm(th), lever, rtol=1e-9, atol=0)
    assert c.max() - c.min() < CYLINDER_STROKE
    assert 0.0215 < lever.min() < 0.0230 and 0.0445 < lever.max() < 0.0455     # "22-45 mm", rounded


@pytest.mark.parametrize("leg", ["lf", "rf", "lh", "rh"])
@pytest.mark.parametrize("kind, make", [("hfe", hfe_linkage), ("kfe", kfe_linkage)])
def test_stroke_and_moment_arm_over_the_range_regression(hyq, leg, kind, make):
    """A regression guard, not a reference: the stroke and levers this code gives for every leg (measured
    77.9 mm, 22.4-45.0 mm; the source only bounds the stroke by the cylinder's 80 mm). Catches a mirrored leg
    that no longer matches the RH leg checked against the manual above."""
    link = make(front=leg.endswith("f"))
    th = joint_range(hyq, leg, kind)
    c, l = link.length(th), link.moment_arm(th)
    assert (c.max() - c.min()) * 1e3 == pytest.approx(77.9, abs=0.1)
    assert (c.max() - c.min()) < CYLINDER_STROKE                          # the source's bound
    assert l.min() * 1e3 == pytest.approx(22.4, abs=0.2) and l.max() * 1e3 == pytest.approx(45.0, abs=0.1)


@pytest.mark.parametrize("make", [hfe_linkage, kfe_linkage])
@pytest.mark.parametrize("front", [False, True])
def test_moment_arm_is_the_derivative_of_cylinder_length(make, front):
    link = make(front=front)
    th = np.linspace(-1.2, 1.2, 50) + (0.0 if make is hfe_linkage else (-1.4 if front else 1.4))
    h = 1e-6
    numeric = (link.length(th + h) - link.length(th - h)) / (2 * h)
    assert np.allclose(link.dlength_dtheta(th), numeric, rtol=1e-7, atol=1e-10)
    assert np.allclose(np.abs(numeric), link.moment_arm(th), rtol=1e-6)


def test_power_balance_and_peak_torque(hyq):
    link = hfe_linkage(front=False)
    th, thd, F = 0.3, 2.0, 1500.0
    assert link.joint_torque(th, F) * thd == pytest.approx(F * link.piston_velocity(th, thd))
    # docs/robot.md [D]: at 16 MPa about 145 N m extending and 88 N m retracting at the largest arm
    l_max = link.moment_arm(joint_range(hyq, "rh", "hfe")).max()
    assert 16e6 * PISTON_AREA * l_max == pytest.approx(145, abs=1)
    assert 16e6 * ANNULUS_AREA * l_max == pytest.approx(88, abs=1)

"""HyQ's cylinder linkage against HYQ_FACTS and against its own geometry."""
import numpy as np
import pytest

from actuators.linkage import hfe_linkage, kfe_linkage
from hyq_cosim.robot.description import load_hyq

PISTON_AREA = np.pi / 4 * 0.016 ** 2                          # 2.011e-4 m^2 [HYQ_FACTS]
ANNULUS_AREA = PISTON_AREA - np.pi / 4 * 0.010 ** 2           # 1.225e-4 m^2


def joint_range(hyq, leg, kind):
    j = next(j for l in hyq.legs if l.name == leg for j in l.joints if kind in j.name)
    return np.linspace(j.lower, j.upper, 2001)


@pytest.mark.parametrize("leg", ["lf", "rf", "lh", "rh"])
@pytest.mark.parametrize("kind, make", [("hfe", hfe_linkage), ("kfe", kfe_linkage)])
def test_stroke_and_moment_arm_over_the_range_match_hyq_facts(hyq, leg, kind, make):
    link = make(front=leg.endswith("f"))
    th = joint_range(hyq, leg, kind)
    c, l = link.length(th), link.moment_arm(th)
    assert (c.max() - c.min()) * 1e3 == pytest.approx(77.9, abs=0.1)      # < 80 mm stroke [LB6-1610-0080]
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
    # HYQ_FACTS [D]: at 16 MPa about 145 N m extending and 88 N m retracting at the largest arm
    l_max = link.moment_arm(joint_range(hyq, "rh", "hfe")).max()
    assert 16e6 * PISTON_AREA * l_max == pytest.approx(145, abs=1)
    assert 16e6 * ANNULUS_AREA * l_max == pytest.approx(88, abs=1)

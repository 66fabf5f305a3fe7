"""The URDF is the single source of HyQ's numbers: check it against the sources in docs/robot.md and check the reader."""
import numpy as np
import pytest

from hyq_cosim.robot.description import (HOME_POSE, HYQ_URDF, JOINT_NAMES, DescriptionError, leg_forward_kinematics,
                                   load_hyq)

# docs/robot.md: home-pose feet at (+-0.367, +-0.323, -0.574) m in the base frame [D]
FACTS_HOME_FEET = {"lf": (0.367, 0.323), "rf": (0.367, -0.323), "lh": (-0.367, 0.323), "rh": (-0.367, -0.323)}


def test_total_and_link_masses_match_the_sources(hyq):
    # HEAD variant: trunk 58.96 kg, hip assembly 2.93, upper leg 2.638, lower leg 0.881 [C URDF]
    assert hyq.trunk.inertial.mass == pytest.approx(58.96)
    for leg in hyq.legs:
        assert [l.inertial.mass for l in leg.links] == pytest.approx([2.93, 2.638, 0.881])
    assert hyq.total_mass == pytest.approx(84.756, abs=1e-9)   # docs/robot.md: 84.8 kg (HEAD)


def test_home_pose_feet_where_the_forward_kinematics_of_the_sources_put_them(hyq):
    for i, leg in enumerate(hyq.legs):
        p = leg_forward_kinematics(leg, HOME_POSE[3 * i:3 * i + 3])
        x, y = FACTS_HOME_FEET[leg.name]
        assert np.allclose(p, [x, y, -0.574], atol=5e-3), (leg.name, p)


def test_joint_ranges_and_limits_match_the_manual(hyq):
    deg = np.degrees
    for leg in hyq.legs:
        haa, hfe, kfe = leg.joints
        assert (deg(haa.lower), deg(haa.upper)) == pytest.approx((-70, 25))
        front = leg.name.endswith("f")
        assert (deg(hfe.lower), deg(hfe.upper)) == pytest.approx((-50, 70) if front else (-70, 50))
        assert (deg(kfe.lower), deg(kfe.upper)) == pytest.approx((-140, -20) if front else (20, 140))
        for j in leg.joints:
            assert j.effort == 150 and j.velocity == 12
        assert leg.foot_radius == pytest.approx(0.02175)
    assert hyq.joint_names == JOINT_NAMES


def test_inertia_tensors_are_physical(hyq):
    bodies = [hyq.trunk] + [l for leg in hyq.legs for l in leg.links]
    for body in bodies:
        I = body.inertial.inertia
        ev = np.linalg.eigvalsh(I)
        assert np.all(ev > 0), body.name
        # triangle inequality of principal moments
        assert ev[0] + ev[1] >= ev[2] - 1e-12, body.name


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(DescriptionError, match="file not found"):
        load_hyq(tmp_path / "nope.urdf")


def test_malformed_xml_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot><link name='trunk'></robot>")
    with pytest.raises(DescriptionError, match="not well-formed"):
        load_hyq(bad)


def test_missing_joint_names_the_joint(tmp_path):
    text = HYQ_URDF.read_text().replace('name="rh_kfe_joint"', 'name="rh_knee"')
    bad = tmp_path / "hyq_missing.urdf"
    bad.write_text(text)
    with pytest.raises(DescriptionError, match="rh_kfe_joint"):
        load_hyq(bad)


def test_bad_number_names_field(tmp_path):
    text = HYQ_URDF.read_text().replace('<mass value="2.638"/>', '<mass value="heavy"/>', 1)
    bad = tmp_path / "hyq_badmass.urdf"
    bad.write_text(text)
    with pytest.raises(DescriptionError, match="lf_upperleg.*value"):
        load_hyq(bad)

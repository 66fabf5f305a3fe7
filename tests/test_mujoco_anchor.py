"""The bench's MuJoCo anchor (issue 28) is the same robot: checked against the URDF and against Exudyn."""
import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from hyq_cosim.multibody.gaits import StandGait
from hyq_cosim.multibody.model import HyQModel
from hyq_cosim.multibody.mujoco_anchor import MujocoStand, hyq_mjcf
from hyq_cosim.robot.description import leg_forward_kinematics, load_hyq


def test_the_mujoco_model_has_the_urdfs_masses_inertias_ranges_and_feet():
    robot = load_hyq()
    model = mujoco.MjModel.from_xml_string(hyq_mjcf(robot))
    assert (model.nq, model.nv, model.nu) == (19, 18, 12)
    assert model.body_mass.sum() == pytest.approx(robot.total_mass, rel=1e-12)
    links = [robot.trunk] + [link for leg in robot.legs for link in leg.links]
    for link in links:
        body = model.body(link.name)
        assert body.mass[0] == pytest.approx(link.inertial.mass, rel=1e-12), link.name
        # MuJoCo keeps the principal moments and axes (body_iquat): turned back into the body frame they must
        # be the URDF's tensor, off-diagonal terms too (eigenvalues alone miss a sign or frame convention
        # error), about the URDF's centre of mass
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, body.iquat)
        R = R.reshape(3, 3)
        tensor = R @ np.diag(body.inertia) @ R.T
        urdf = link.inertial.inertia
        assert np.abs(tensor - urdf).max() < 1e-9 * np.abs(urdf).max(), link.name
        assert np.abs(body.ipos - link.inertial.com).max() < 1e-12, link.name
    joints = [j for leg in robot.legs for j in leg.joints]
    assert [model.joint(k + 1).name for k in range(12)] == [j.name for j in joints]      # qpos[7:] order
    assert np.array_equal(model.jnt_range[1:], [[j.lower, j.upper] for j in joints])
    assert np.array_equal(model.actuator_ctrlrange, [[-j.effort, j.effort] for j in joints])
    # the feet where the description's kinematics put them, at random poses
    data = mujoco.MjData(model)
    rng = np.random.default_rng(28)
    for _ in range(20):
        q = rng.uniform(robot.joint_lower, robot.joint_upper)
        data.qpos[:] = np.concatenate([[0.3, -0.2, 1.0, 1.0, 0.0, 0.0, 0.0], q])
        mujoco.mj_kinematics(model, data)
        for k, leg in enumerate(robot.legs):
            foot = data.geom_xpos[model.geom(f"{leg.name}_foot").id] - [0.3, -0.2, 1.0]
            assert np.abs(foot - leg_forward_kinematics(leg, q[3 * k:3 * k + 3])).max() < 1e-12
            assert model.geom_size[model.geom(f"{leg.name}_foot").id][0] == leg.foot_radius


def test_hyq_stands_in_mujoco_at_the_height_it_stands_at_in_exudyn():
    # the same robot, the same PD at the home pose: with MuJoCo's contact made stiff (its default soft one
    # sinks and creeps by ~8 mm) the static equilibria differ only by the feet's penetration, which is
    # sub-millimetre in both: the trunk heights must agree to 2 mm (measured 0.7 mm apart)
    stand = MujocoStand(1e-3, stiff_contact=True)
    stand.steps(3000)
    exudyn = HyQModel()
    gait = StandGait(exudyn.robot)
    for _ in range(3000):
        s = exudyn.state()
        exudyn.step(gait.torques(exudyn.time, s.joint_angles, s.joint_velocities))
    z_exudyn = float(exudyn.state().base_position[2])
    assert float(np.abs(stand.data.qvel).max()) < 1e-4 and float(np.abs(exudyn.state().qd).max()) < 1e-4   # at rest
    assert 0.5 < z_exudyn < 0.7
    assert stand.trunk_height == pytest.approx(z_exudyn, abs=2e-3)

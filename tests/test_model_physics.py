"""The multibody model against physics: mass, kinematics, energy, free fall, statics, stops, contact."""
import numpy as np
import pytest
import exudyn as exu
from exudyn.itemInterface import MarkerKinematicTreeRigid

from hyq_cosim.multibody.config import ModelConfig
from hyq_cosim.robot.description import HOME_POSE
from hyq_cosim.multibody.model import HyQModel
from hyq_cosim.multibody.testrun import run

G = 9.81


def airborne(rng, gravity=G, integrator="ExplicitEuler", step=2.5e-4, joint_speed=1.5):
    model = HyQModel(ModelConfig(gravity=gravity, integrator=integrator, step_size=step))
    q = model.home_coordinates()
    q[2] += 50.0                       # far above the ground: no contact for the whole test
    q[3:6] = rng.uniform(-0.3, 0.3, 3)
    q[6:] = HOME_POSE + rng.uniform(-0.15, 0.15, 12)
    qd = np.zeros(18)
    qd[0:3] = rng.normal(0, 0.5, 3)
    qd[6:] = rng.normal(0, joint_speed, 12)    # random joint velocities [rad/s]
    model.reset(q, qd)
    return model


def test_exudyn_mass_matches_urdf(hyq):
    model = HyQModel()
    M = model.mbs.ComputeLinearizedSystem(model.sim_settings)[0]
    # translational block of the mass matrix is the total mass (world-aligned prismatic base)
    assert np.allclose(np.diag(M)[:3], hyq.total_mass, rtol=1e-12)


def test_kernel_kinematics_and_energy_match_exudyn(rng):
    model = airborne(rng)
    links = [8, 11, 14, 17]   # lower legs in the Exudyn tree
    markers = [model.mbs.AddMarker(MarkerKinematicTreeRigid(objectNumber=model.tree, linkNumber=l,
                                                            localPosition=list(leg.foot_offset)))
               for l, leg in zip(links, model.robot.legs)]
    for _ in range(3):
        q = model.home_coordinates()
        q[:6] += rng.uniform(-0.4, 0.4, 6)
        q[6:] += rng.uniform(-0.3, 0.3, 12)
        qd = rng.normal(0, 1, 18)
        model.reset(q, qd)
        s = model.state()
        for k, mk in enumerate(markers):
            p = model.mbs.GetMarkerOutput(mk, exu.OutputVariableType.Position)
            assert np.allclose(s.foot_positions_world[k], p, atol=1e-12)
        M = model.mbs.ComputeLinearizedSystem(model.sim_settings)[0]
        assert s.kinetic_energy == pytest.approx(0.5 * qd @ M @ qd, rel=1e-10)


def test_energy_conserved_free_floating_without_gravity(rng):
    # joint speeds small enough that no joint reaches its range stop (stops dissipate by design)
    model = airborne(rng, gravity=0.0, joint_speed=0.3)
    e0 = model.state().kinetic_energy
    assert e0 > 1.0
    lo, hi = model.robot.joint_lower, model.robot.joint_upper
    energies = []
    for _ in range(1000):               # 1 s
        model.step(np.zeros(12))
        s = model.state()
        assert np.all((s.joint_angles > lo) & (s.joint_angles < hi))
        energies.append(s.kinetic_energy)
    drift = np.max(np.abs(np.array(energies) - e0)) / e0
    assert drift < 1e-3, drift


def test_centre_of_mass_falls_with_g(rng):
    model = airborne(rng)
    s = model.state()
    c0, v0 = s.com.copy(), s.com_velocity.copy()
    T = 0.5
    for _ in range(int(T / model.comm_step)):
        model.step(np.zeros(12))
    s = model.state()
    # internal joint motion does not move the CoM: free fall plus constant horizontal momentum
    expected = c0 + v0 * T + np.array([0, 0, -0.5 * G * T * T])
    # explicit Euler's position error for constant acceleration is g*h*T/2
    assert np.allclose(s.com, expected, atol=0.5 * G * model.config.step_size * T + 1e-6), (s.com, expected)
    # momentum: exact up to Euler's O(h) splitting of the configuration-dependent CoM Jacobian
    assert np.allclose(s.com_velocity, v0 + np.array([0, 0, -G * T]), atol=1e-4)


@pytest.fixture(scope="module")
def standing():
    return run("stand", 5.0)


def test_standing_normal_forces_carry_the_weight(standing):
    summary, rec = standing
    steady = rec.t > 1.0
    total = rec.contact_forces[steady, :, 2].sum(axis=1).mean()
    assert total == pytest.approx(summary["mass_kg"] * G, rel=0.01)


def test_standing_trunk_steady_and_feet_do_not_creep(standing):
    """Catches a contact that bounces or limit-cycles while standing, or feet that drift under a held pose
    (a tangential spring without its anchor, a force applied in the wrong frame).

    Scale: each foot's static deflection is m g / (4 k) = 831 N / (4 * 2e5 N/m) = 1.0 mm, so an oscillating
    contact moves the trunk by a sizeable part of a millimetre. Measured after 1 s: z range 3e-8 m, creep
    1.2e-6 m; the bounds, 10 um each, are the converged-step references of test_contact_implicit."""
    summary, rec = standing
    z = rec.base[rec.t > 1.0, 2]
    assert z.max() - z.min() < 1e-5
    assert summary["max_foot_creep_m"] < 1e-5
    assert not summary["fell"]


def test_standing_centre_of_pressure_under_centre_of_mass():
    model = HyQModel()
    pd_kp, pd_kd = 1000.0, 30.0
    s = model.state()
    for _ in range(2000):
        model.step(pd_kp * (HOME_POSE - s.joint_angles) - pd_kd * s.joint_velocities)
        s = model.state()
    # static equilibrium on flat ground: the CoP is the CoM's vertical projection
    assert np.allclose(s.centre_of_pressure[:2], s.com[:2], atol=2e-3)
    assert s.in_contact.sum() == 4


def test_contact_never_pulls(standing):
    """Catches a spring-damper contact without its unilateral clamp: at lift-off the damping term
    (2e3 N s/m times the foot's upward speed) would pull the foot down. The clamp makes the force exactly
    zero, never negative, so no tolerance is needed."""
    _, rec = standing
    summary, trot = run("sine-trot", 3.0)
    for r in (rec, trot):
        assert r.contact_forces[:, :, 2].min() >= 0.0
    # the trot really lifts feet: each foot leaves the ground
    assert np.all(trot.in_contact.min(axis=0) == 0)


def test_joint_stop_holds_against_torque():
    model = HyQModel(ModelConfig(gravity=0.0))
    q = model.home_coordinates()
    q[2] += 5.0
    model.reset(q)
    j = 2                                   # LF KFE, upper limit -20 deg
    upper = model.robot.joint_upper[j]
    tau = np.zeros(12)
    tau[j] = 150.0                          # full actuator torque towards the stop
    for _ in range(500):
        model.step(tau)
    s = model.state()
    assert s.joint_angles[j] > upper         # pressed into the stop
    assert s.joint_angles[j] - upper < 150.0 / model.config.stop_stiffness + 1e-3
    assert abs(s.joint_velocities[j]) < 0.05


def test_state_frames_are_consistent(rng):
    model = airborne(rng)
    model.step(np.zeros(12))
    s = model.state()
    R = s.base_rotation
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
    w, x, y, z = s.base_quaternion
    Rq = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                   [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                   [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    assert np.allclose(Rq, R, atol=1e-12)
    assert np.allclose(s.foot_positions_base, (s.foot_positions_world - s.base_position) @ R, atol=1e-12)
    assert np.allclose(s.linear_velocity_base, R.T @ s.linear_velocity_world, atol=1e-12)
    assert np.allclose(s.angular_velocity_base, R.T @ s.angular_velocity_world, atol=1e-12)
    assert np.isnan(s.centre_of_pressure).all() and s.in_contact.sum() == 0
    assert s.potential_energy == pytest.approx(model.mass * G * s.com[2], rel=1e-12)

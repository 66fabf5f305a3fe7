"""The linearly implicit foot contact at the default (large) multibody step, against physics and against
the same contact law integrated with a step small enough for the explicit law (the converged reference).

Before the implicit contact, 0.5 ms let the standing robot sink to 0.47 m and its feet slide by 3 cm,
1 ms fell, and the 0.25 ms default was itself 0.18 mm / 1 mm off the converged standing pose (touch-down
slip).
"""
import numpy as np
import pytest
from dataclasses import replace

from hyq_cosim.multibody.testrun import run
from hyq_cosim.cosim.run import simulate
from hyq_cosim.cosim.scenario import load_scenario
from hyq_cosim.multibody.config import ContactConfig, ModelConfig
from hyq_cosim.multibody.gaits import StandGait
from hyq_cosim.multibody.model import HyQModel

G = 9.81
DEFAULT = ModelConfig()
FINE = replace(DEFAULT, step_size=1e-4, contact=replace(DEFAULT.contact, integration="explicit"))


def test_the_default_step_is_the_large_one():
    # the point of the implicit contact: one multibody step per 1 ms communication step, not four
    assert DEFAULT.step_size == 1e-3
    assert DEFAULT.contact.integration == "implicit"
    assert load_scenario("flat-0.5").model.step_size == DEFAULT.step_size


def test_halving_the_multibody_step_changes_the_gait_by_less_than_2_percent():
    """flat-0.5 through simulate() with only model.step_size halved (actuators at 1 ms)."""
    s = load_scenario("flat-0.5").with_overrides(duration=4.0)
    a = simulate(s).summary
    b = simulate(replace(s, model=replace(s.model, step_size=s.model.step_size / 2))).summary
    assert a["status"] == b["status"] == "ok"
    assert b["cot_mech"] == pytest.approx(a["cot_mech"], rel=0.02)
    assert b["mean_speed_mps"] == pytest.approx(a["mean_speed_mps"], rel=0.02)
    assert b["cot_hydraulic"] == pytest.approx(a["cot_hydraulic"], rel=0.02)


def test_kernel_mass_matrix_equals_exudyns(rng):
    model = HyQModel()
    for _ in range(3):
        q = model.home_coordinates()
        q[:6] += rng.uniform(-0.4, 0.4, 6)
        q[6:] += rng.uniform(-0.3, 0.3, 12)
        model.reset(q)
        M_exudyn = model.mbs.ComputeLinearizedSystem(model.sim_settings)[0]
        assert np.allclose(model.kernel.mass_matrix(q), M_exudyn, rtol=0, atol=1e-12 * np.abs(M_exudyn).max())


def test_foot_mobility_is_J_Minv_JT(rng):
    """The inverse effective mass the implicit contact uses, against J M^-1 J^T with Exudyn's M and a
    finite-difference Jacobian of the foot centres."""
    model = HyQModel()
    q = model.home_coordinates()
    q[:6] += rng.uniform(-0.3, 0.3, 6)
    q[6:] += rng.uniform(-0.3, 0.3, 12)

    def feet(x):
        model.reset(x)
        return model.state().foot_positions_world.copy()

    eps = 1e-6
    J = np.zeros((4, 3, 18))
    for i in range(18):
        dq = np.zeros(18)
        dq[i] = eps
        J[:, :, i] = (feet(q + dq) - feet(q - dq)) / (2 * eps)
    p = feet(q)
    M_inv = np.linalg.inv(model.mbs.ComputeLinearizedSystem(model.sim_settings)[0])
    for leg in range(4):
        expected = J[leg] @ M_inv @ J[leg].T
        got = model.kernel.point_mobility(q, leg, p[leg])
        assert np.allclose(got, expected, rtol=0, atol=1e-7 * np.abs(expected).max())
        # the light foot: its lightest direction is a few hundred grams (dn h / m >> 1 at 0.5 ms)
        assert 1.0 / np.linalg.eigvalsh(expected).max() < 0.3


@pytest.fixture(scope="module")
def standing_pair():
    return run("stand", 3.0, DEFAULT), run("stand", 3.0, FINE)


def test_standing_at_the_default_step_equals_the_converged_pose(standing_pair):
    (summary, rec), (_, ref) = standing_pair
    steady = rec.t > 1.0
    assert not summary["fell"]
    assert abs(rec.base[steady, 2].mean() - ref.base[steady, 2].mean()) < 1e-5          # trunk height, 10 um
    assert np.abs(rec.foot_world[-1] - ref.foot_world[-1]).max() < 5e-5                 # feet, 50 um
    total = rec.contact_forces[steady, :, 2].sum(axis=1)
    assert np.allclose(total, summary["mass_kg"] * G, rtol=1e-3)                         # every sample
    assert summary["max_foot_creep_m"] < 1e-5


def test_touch_down_at_the_default_step_follows_the_fine_step():
    """Dropped from 5 cm under the stand PD (feet hit at 1 m/s): the trunk's height over the impact and
    the settling follows a 25 us explicit reference to 0.5 mm (the 0.25 ms explicit law: 1 mm; the
    default 1 ms: 0.49 mm, 0.5 ms: 0.24 mm)."""
    def drop(config):
        model = HyQModel(config)
        model.reset(model.home_coordinates(clearance=0.05))
        gait = StandGait(model.robot)
        s, z = model.state(), []
        for _ in range(500):
            model.step(gait.torques(model.time, s.joint_angles, s.joint_velocities))
            s = model.state()
            z.append(s.q[2])
        return np.array(z)

    reference = drop(replace(FINE, step_size=2.5e-5))
    assert np.abs(drop(DEFAULT) - reference).max() < 5e-4


def test_sliding_feet_decelerate_at_mu_g():
    """Coulomb: the standing robot launched forward at 1 m/s slides on all four feet; the horizontal
    momentum falls at mu * sum(Fn), i.e. the CoM decelerates at mu g."""
    mu = 0.3
    model = HyQModel(replace(DEFAULT, contact=replace(DEFAULT.contact, friction=mu)))
    gait = StandGait(model.robot)
    s = model.state()
    for _ in range(1000):
        model.step(gait.torques(model.time, s.joint_angles, s.joint_velocities))
        s = model.state()
    qd = s.qd.copy()
    qd[0] = 1.0
    model.reset(s.q.copy(), qd)
    s = model.state()
    t, v = [], []
    for _ in range(300):
        model.step(gait.torques(model.time, s.joint_angles, s.joint_velocities))
        s = model.state()
        t.append(model.time)
        v.append(s.com_velocity[0])
    t, v = np.array(t), np.array(v)
    sliding = (t > 0.02) & (v > 0.2)
    deceleration = -np.polyfit(t[sliding], v[sliding], 1)[0]
    assert deceleration == pytest.approx(mu * G, rel=0.02)


def test_stepping_without_a_callback_equals_a_force_callback():
    """Handing Exudyn the kernel's force vector before each step is the same explicit Euler step as a
    forceUserFunction that calls the kernel: identical trajectories."""
    model = HyQModel()
    gait = StandGait(model.robot)
    q0 = model.home_coordinates(clearance=0.02)
    model.reset(q0)
    s, ours, torques = model.state(), [], []
    for _ in range(300):
        tau = gait.torques(model.time, s.joint_angles, s.joint_velocities).copy()
        torques.append(tau)
        model.step(tau)
        s = model.state()
        ours.append(s.q.copy())

    ref = HyQModel()
    k, tau_now, f = ref.kernel, np.zeros(12), np.zeros(18)
    from hyq_cosim.multibody.kernel import ptr
    q_buf, qd_buf = np.zeros(18), np.zeros(18)
    p_q, p_qd, p_tau, p_f = ptr(q_buf), ptr(qd_buf), ptr(tau_now), ptr(f)

    def callback(mbs, t, item, q, qd):
        q_buf[:], qd_buf[:] = q, qd
        k.forces(k.handle, p_q, p_qd, p_tau, p_f, 1, None, None, None, None, None)
        return f

    ref.mbs.SetObjectParameter(ref.tree, "jointForceVector", [0.0] * 18)
    ref.mbs.SetObjectParameter(ref.tree, "forceUserFunction", callback)
    ref.mbs.Assemble()
    ref.reset(q0)           # also steps the kernel once (commit) at t = 0: start its contact state afresh
    k.reset_contacts()
    it, steps, theirs = ref.solver.it, 0, []
    for tau in torques:
        tau_now[:] = tau
        steps += ref.substeps
        it.endTime = steps * ref.config.step_size
        ref.solver.SolveSteps(ref.mbs, ref.sim_settings)
        theirs.append(ref.mbs.systemData.GetODE2Coordinates().copy())
    assert np.abs(np.array(ours) - np.array(theirs)).max() < 1e-12


def test_contact_integration_must_be_known():
    with pytest.raises(ValueError, match="contact.integration = 'rk4'.*implicit, explicit"):
        ContactConfig(integration="rk4")
    with pytest.raises(ValueError, match="contact: unknown key"):
        ModelConfig.from_dict({"contact": {"integrator": "implicit"}})

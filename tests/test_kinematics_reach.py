"""The legs' analytic IK at the edge of the workspace (issue 20 item 11).

A desired foot 0.1 mm beyond full stretch made the law of cosines' argument 1.0006; clipped to 1, its
arccos differentiated in time (the RCF's qd_d, qdd_d) was 0 * inf = NaN, and the run ended as a component
error. The IK now keeps every target a margin inside the workspace, blended smoothly along its ray, and is
unchanged (bit for bit) for targets deeper inside.
"""
import casadi as ca
import numpy as np
import pytest

from controllers.kinematics import REACH_MARGIN, robot_kinematics
from controllers.rcf import RCF, Params, RCFSettings, default_params
from controllers.layout import STATE
from hyq_cosim.robot.description import HOME_POSE, load_hyq


@pytest.fixture(scope="module")
def legs():
    return robot_kinematics(load_hyq())


def on_ray(leg, distance, haa=0.1, angle=0.2):
    """The foot target at ``distance`` from the HFE in the leg plane turned by ``haa``, ``angle`` from
    straight down (numpy or CasADi ``distance``)."""
    lib = ca if isinstance(distance, ca.SX) else np
    x = -distance * np.sin(angle)
    r = distance * np.cos(angle) + leg.offset            # from the HAA axis, in the leg plane
    beta = haa * leg.haa_sign
    d = [x, r * np.sin(beta), -r * np.cos(beta)]
    return leg.hip + (ca.vertcat(*d) if lib is ca else np.array(d))


def reference_ik(leg, p):
    """The plain law-of-cosines IK (what the IK was before the reach margin), for targets inside."""
    lib = ca if isinstance(p, ca.SX) else np
    d = p - leg.hip
    r = lib.sqrt(d[1] ** 2 + d[2] ** 2)
    q0 = lib.arctan2(d[1], -d[2]) / leg.haa_sign
    x, z = d[0], -r + leg.offset
    c2 = (x ** 2 + z ** 2 - leg.l1 ** 2 - leg.l2 ** 2) / (2 * leg.l1 * leg.l2)
    c2 = lib.fmin(lib.fmax(c2, -1.0), 1.0) if lib is ca else np.clip(c2, -1.0, 1.0)
    a2 = leg.knee * lib.arccos(c2)
    a1 = lib.arctan2(-x, -z) - lib.arctan2(leg.l2 * lib.sin(a2), leg.l1 + leg.l2 * lib.cos(a2))
    q = [q0, a1 / leg.hfe_sign, a2 / leg.kfe_sign]
    return ca.vertcat(*q) if lib is ca else np.array(q)


def ik_with_time_derivatives(leg, ik, start, speed):
    """q, dq/dt, d2q/dt2 at t = 0 for a target moving along the ray at ``speed`` [m/s] from ``start``."""
    t = ca.SX.sym("t")
    q = ik(on_ray(leg, start + speed * t))
    qd = ca.jacobian(q, t)
    qdd = ca.jacobian(qd, t)
    return [np.array(v).ravel() for v in ca.Function("f", [t], [q, qd, qdd])(0.0)]


def test_a_target_a_tenth_of_a_millimetre_out_of_reach_gives_finite_angles_and_velocities(legs):
    """The issue's case (cos argument 1.0006): the clipped IK gave NaN velocities here."""
    for leg in legs:
        reach = leg.l1 + leg.l2
        for speed in (0.5, -0.5, 0.0):
            q, qd, qdd = ik_with_time_derivatives(leg, leg.ik, reach + 1e-4, speed)
            assert np.all(np.isfinite(q)) and np.all(np.isfinite(qd)) and np.all(np.isfinite(qdd)), (leg.name, q, qd, qdd)
        # the foot goes as far as it can along the ray towards the target: inside the boundary by at most 2
        # margins, in the target's direction
        q = leg.ik(on_ray(leg, reach + 1e-4))
        foot = np.array(leg.fk(q)).ravel()
        assert np.allclose(foot, on_ray(leg, np.linalg.norm(foot - on_ray(leg, 0.0))), atol=1e-9), leg.name
        distance = np.linalg.norm(foot - on_ray(leg, 0.0))
        assert reach - 2 * REACH_MARGIN < distance < reach - REACH_MARGIN / 2, (leg.name, reach - distance)


def test_the_ik_is_continuous_with_bounded_velocity_through_the_workspace_boundary(legs):
    """A step in the angles, or a velocity that grows without bound towards full stretch (the arccos
    singularity the blend must avoid), fails here: a target moving out through the boundary at 0.5 m/s."""
    for leg in legs:
        reach = leg.l1 + leg.l2
        distances = np.linspace(reach - 4 * REACH_MARGIN, reach + 4 * REACH_MARGIN, 4001)    # 2 µm steps
        angles = np.array([leg.ik(on_ray(leg, d)) for d in distances])
        steps = np.abs(np.diff(angles, axis=0)).max()
        velocities = np.array([ik_with_time_derivatives(leg, leg.ik, d, 0.5)[1] for d in distances[::40]])
        assert np.all(np.isfinite(velocities))
        top = np.abs(velocities).max()
        # the largest joint speed, and the angle step it implies over 2 µm at 0.5 m/s (with 10 % for the
        # curvature between samples)
        assert top < 100.0, (leg.name, top)
        assert steps < 1.1 * top * (distances[1] - distances[0]) / 0.5, (leg.name, steps)


def test_targets_well_inside_the_workspace_give_bit_identical_angles_and_derivatives(legs):
    """Every recorded run depends on this: inside the blend's start the IK (numpy and CasADi, with its
    first and second time derivatives) equals the plain law-of-cosines IK exactly."""
    rng = np.random.default_rng(11)
    for leg in legs:
        reach = leg.l1 + leg.l2
        for _ in range(40):
            distance = rng.uniform(abs(leg.l1 - leg.l2) + 0.05, reach - 2.01 * REACH_MARGIN)
            haa, angle = rng.uniform(-0.4, 0.4), rng.uniform(-0.8, 0.8)
            p = on_ray(leg, distance, haa, angle)
            assert np.array_equal(leg.ik(p), reference_ik(leg, p))
            speed = rng.uniform(-1, 1)
            new = ik_with_time_derivatives(leg, leg.ik, distance, speed)
            old = ik_with_time_derivatives(leg, lambda x: reference_ik(leg, x), distance, speed)
            for a, b in zip(new, old):
                assert np.array_equal(a, b), (leg.name, distance, a - b)


def test_the_rcf_gives_finite_references_when_the_gait_overreaches():
    """The whole controller: legs almost straight at the nominal pose and a 0.30 m step put the stance
    feet beyond full stretch at both ends; every q_d, qd_d, tau_ff over a cycle stays finite."""
    low = RCFSettings(nominal_feet=tuple((x, y, -0.76) for x, y, _ in RCFSettings().nominal_feet))
    rcf = RCF(load_hyq(), low)
    params = default_params()
    Params(params).step_length = 0.30
    state = np.zeros(STATE.size)
    state[STATE.joint_angles] = HOME_POSE
    memory = rcf.initial_memory()
    overreached = 0
    for t in np.linspace(3.0, 4.0, 41):      # after the start-up ramp, one cycle and more
        out = rcf(state, t, params, 0.5, memory)
        for name in ("q_d", "qd_d", "tau_ff", "kp", "kd"):
            assert np.all(np.isfinite(out[name])), (t, name, out[name])
        feet = out["feet_des"].reshape(4, 3)
        overreached += sum(np.linalg.norm(reference_foot_plane(leg, feet[k])) > leg.l1 + leg.l2
                           for k, leg in enumerate(rcf.legs))
        memory = out["memory_next"]
    assert overreached > 0, "the test's gait never left the workspace"


def reference_foot_plane(leg, p):
    """The target's (x, z) from the HFE in the leg plane."""
    d = p - leg.hip
    return np.array([d[0], -np.hypot(d[1], d[2]) + leg.offset])


# rollout 207 of the study's cobblestones-0.5 learning (docs/study, PI², seed 1), recorded as
# "error: controller: RCF produced non-finite qd_d, tau_ff at t = 14.4760 s (state finite: True)"
ROLLOUT_207 = {"step_height": 0.06053698687204728, "step_length": 0.19166237151351137,
               "step_frequency": 1.6563971833950526, "duty_factor": 0.6349380246755928,
               **{f"swing_stiffness_{k}": w for k, w in enumerate(
                   (1945.8409500018236, 1728.4257599435475, 834.3034770077115, 1436.1181965279598,
                    1203.091298401538, 1103.2442667729113, 2043.277328473585, 1565.8460375126624,
                    1629.1098767668336, 1215.4601648902487))},
               "kp_roll": 965.1991003876816, "kd_roll": 139.45565398939394, "kp_pitch": 1145.2300012832857,
               "kd_pitch": 144.6707772172748}
ROLLOUT_207_TERRAIN_SEED = 1500021


def test_the_recorded_cobblestones_rollout_that_ended_as_a_controller_error_ends_as_the_robots_outcome():
    """The issue's failure in a whole co-simulation: the same parameters and terrain now run to the robot's
    own outcome (it falls at 14.6 s) instead of a component error from a NaN reference."""
    import hyq_cosim
    from controllers.rcf import LEARNING_VARIABLES
    params = np.array([ROLLOUT_207.get(v.name, v.default) for v in LEARNING_VARIABLES])
    result = hyq_cosim.simulate("cobblestones-0.5", params=params, seed=ROLLOUT_207_TERRAIN_SEED, record=False)
    assert result.status.value != "error", result.cause
    assert "non-finite" not in result.cause, result.cause

"""The reactive RCF: contact from the measured torques, touch-down-driven swing and stance, the force
distribution over the feet in contact, and the unloading before lift-off."""
import numpy as np
import pytest

from controllers.contact import ContactSettings
from controllers.layout import MEMORY, STATE, c_header
from controllers.rcf import Params, default_params
from hyq_cosim.cosim.controller import check_fmu_variables, compiled_controller, hyq_rcf
from hyq_cosim.robot.description import HOME_POSE
from hyq_cosim.multibody.model import HyQModel
from rcf_helpers import KinematicLoop, loaded_memory, state_with_ground_forces, up_vector

G = 9.81


@pytest.fixture(scope="module")
def rcf():
    return hyq_rcf()


@pytest.fixture(scope="module")
def fast():
    return compiled_controller()


def gait(v=0.5, f=1.7, duty=0.6, hs=0.08):
    p = Params(default_params())
    p.step_height, p.step_frequency, p.duty_factor = hs, f, duty
    p.step_length = v * duty / f
    return p.values


def test_layouts_are_contiguous_and_the_fmu_variables_match_them(rcf):
    for layout in (STATE, MEMORY):
        ends = [getattr(layout, f) for f in layout.fields]
        assert ends[0].start == 0 and ends[-1].stop == layout.size
        assert all(a.stop == b.start for a, b in zip(ends, ends[1:]))
    assert rcf.function.nnz_in(0) == STATE.size and rcf.function.nnz_in(4) == MEMORY.size
    check_fmu_variables(rcf)                       # raises on any size mismatch with variables.toml
    assert f"#define RCF_STATE_SIZE {STATE.size}" in c_header()
    with pytest.raises(AttributeError, match="has no block 'joint_angle'.*joint_angles"):
        STATE.joint_angle


def test_foot_force_estimate_matches_the_simulators_contact_forces():
    """The standing robot in Exudyn: the RCF's estimate from the applied joint torques against the
    contact forces the simulator computes (an independent model: the contact acts on the sphere's
    surface, 2 cm below the foot centre, which bounds the difference)."""
    rcf = hyq_rcf()
    model = HyQModel()
    s = model.state()
    for _ in range(3000):
        model.step(1000.0 * (HOME_POSE - s.joint_angles) - 30.0 * s.joint_velocities)
        s = model.state()
    state = np.zeros(STATE.size)
    state[STATE.roll], state[STATE.pitch] = s.base_euler[2], s.base_euler[1]
    state[STATE.angular_velocity] = s.angular_velocity_base
    state[STATE.joint_angles], state[STATE.joint_velocities] = s.joint_angles, s.joint_velocities
    state[STATE.joint_torques] = s.joint_torques
    out = rcf(state, 0.0, default_params(), 0.5)
    R = s.base_rotation
    for k in range(4):
        true = R.T @ s.contact_forces[k]
        est = out["foot_force"][3 * k:3 * k + 3]
        assert true[2] > 150                                   # really loaded
        assert np.linalg.norm(est - true) < 0.05 * np.linalg.norm(true), (k, est, true)
    assert np.all(out["contact"] == 1.0)


def test_contact_hysteresis_switches_on_and_off_at_its_thresholds(rcf):
    cs = ContactSettings()
    t, p = 0.5, default_params()
    memory = rcf.initial_memory()
    memory[MEMORY.contact] = 0.0
    seen = []
    for force in [0, 30, cs.force_on - 5, cs.force_on + 5, cs.force_on - 5, cs.force_off + 5, cs.force_off - 5, 10]:
        state = state_with_ground_forces(rcf, (0.02, -0.01), HOME_POSE, [force] * 4)
        out = rcf(state, t, p, 0.5, memory)
        seen.append(out["contact"][0])
        # exact but for the Jacobian's damping (1e-6 m^2 against J J^T ~ 0.1 m^2)
        assert np.allclose(out["foot_force"].reshape(4, 3) @ up_vector(0.02, -0.01), force, rtol=1e-3, atol=1e-6)
        memory = out["memory_next"]
    assert seen == [0, 0, 0, 1, 1, 1, 0, 0]


def demanded(rcf, state, p):
    named = Params(p)
    roll, pitch = state[STATE.roll][0], state[STATE.pitch][0]
    w = state[STATE.angular_velocity]
    return np.array([rcf.mass * G, -named.kp_roll * roll - named.kd_roll * w[0],
                     -named.kp_pitch * pitch - named.kd_pitch * w[1]]), up_vector(roll, pitch)


def exact_vertical_forces(rcf, state, feet, demand, up):
    """The unique vertical forces of three feet that realise the demand (numpy, for feasibility)."""
    com = np.array(rcf.robot.trunk.inertial.com)
    cols = []
    for k in feet:
        lever = np.cross(np.array(rcf.legs[k].fk(state[STATE.joint_angles][3 * k:3 * k + 3])).ravel() - com, up)
        cols.append([1.0, lever[0], lever[1]])
    return np.linalg.solve(np.array(cols).T, demand)


@pytest.mark.parametrize("feet", [(0, 1, 2, 3), (0, 1, 3), (0, 2, 3), (1, 2, 3), (0, 1, 2)])
def test_force_distribution_equals_the_trunks_demand_over_the_feet_in_contact(rcf, rng, feet):
    """Sum of the feet's forces and their moments about the CoM (exact cross products) against the trunk
    controller's demand, for attitudes where the feet in contact can realise it by pushing (three feet:
    the centre of pressure the demand asks for inside their triangle)."""
    p = gait(duty=0.9)
    t = (5 + 0.25) / Params(p).step_frequency          # phases 0.25 and 0.75: no ramp is active
    checked = 0
    for _ in range(40):
        state = state_with_ground_forces(rcf, rng.normal(0, 0.02, 2), HOME_POSE + rng.uniform(-0.05, 0.05, 12),
                                         [200.0] * 4)
        state[STATE.angular_velocity] = rng.normal(0, 0.05, 3)
        demand, up = demanded(rcf, state, p)
        if len(feet) == 3 and np.any(exact_vertical_forces(rcf, state, feet, demand, up) < 0):
            continue                                       # not feasible by pushing: see the next test
        out = rcf(state, t, p, 0.5, loaded_memory(rcf, t, p, feet))
        f = out["ground_force"].reshape(4, 3)
        com = np.array(rcf.robot.trunk.inertial.com)
        feet_pos = [np.array(leg.fk(state[STATE.joint_angles][3 * k:3 * k + 3])).ravel() for k, leg in enumerate(rcf.legs)]
        moment = sum(np.cross(feet_pos[k] - com, f[k]) for k in range(4))
        weight, m_roll, m_pitch = demand
        scale = max(abs(m_roll), abs(m_pitch), 1.0)
        assert np.allclose(f.sum(axis=0), weight * up, rtol=0.02, atol=0.02 * weight)
        assert moment[0] == pytest.approx(m_roll, abs=0.02 * scale)
        assert moment[1] == pytest.approx(m_pitch, abs=0.02 * scale)
        for k in set(range(4)) - set(feet):
            assert np.all(f[k] == 0.0)                    # a foot not in stance carries nothing
        checked += 1
    assert checked >= 5


def test_the_ground_never_pulls_even_when_the_demand_is_infeasible(rcf):
    p = gait(duty=0.9)
    t = (5 + 0.25) / Params(p).step_frequency
    state = state_with_ground_forces(rcf, (0.3, 0.0), HOME_POSE, [200.0] * 4)   # rolled far: a big moment
    out = rcf(state, t, p, 0.5, loaded_memory(rcf, t, p, (0, 3)))           # on one diagonal only
    f = out["ground_force"].reshape(4, 3) @ up_vector(0.3, 0.0)
    assert np.all(f >= 0) and f.sum() > 0.5 * rcf.mass * G


def swing_of(rows, k):
    """Indices of the first full swing of leg k in rows (lift-off to the next stance)."""
    mode = np.array([r["memory_next"][MEMORY.stance_mode][k] for r in rows])
    lo = np.flatnonzero((mode[:-1] > 0.5) & (mode[1:] < 0.5))[0] + 1
    td = lo + np.flatnonzero(mode[lo:] > 0.5)[0]
    return lo, td


@pytest.mark.parametrize("step", [0.02, -0.02])
def test_a_touchdown_2cm_early_or_late_is_handled_without_the_swing_leg_pushing_the_trunk(rcf, fast, step):
    """LF steps onto ground 2 cm higher (early touch-down) or lower (late): the swing ends where the
    foot meets the ground, the leg carries nothing before it touches, and after it touches the foot is
    not driven into the ground (only the slow height loop's share moves it)."""
    p = gait()
    f, duty = Params(p).step_frequency, Params(p).duty_factor
    loop = KinematicLoop(rcf, p, 0.5, dt=1e-3, controller=fast)
    loop.run_until(2.0)
    loop.ground[0] = step
    rows = loop.run_until(2.0 + 1.5 / f)
    lo, td = swing_of(rows, 0)
    z_des = np.array([r["feet_des"][2] for r in rows]) - rcf.settings.nominal_feet[0][2]
    force = np.array([r["ground_force"][2] for r in rows])
    phase = (f * np.array([r["t"] for r in rows])) % 1.0
    # the touch-down: early (before the nominal one, at phase 1) or late (after it)
    nominal_td = lo + int(round((1 - duty) / f / 1e-3))
    assert (td < nominal_td - 5) if step > 0 else (td > nominal_td + 5)
    assert abs(z_des[td] - step) < 2e-3                    # where the ground is (within one tick)
    # nothing pushes through the leg before it touches
    assert np.all(force[lo + 1:td] == 0.0)
    # after touch-down the foot is not driven into the ground: it stays at the contact height but for the
    # height loop's share (30 % of the offset over the stance), at a speed far below the swing's
    stance = slice(td, td + int(0.5 * duty / f / 1e-3))
    share = rcf.settings.height_recovery_share
    assert np.all(np.abs(z_des[stance] - step) <= share * abs(step) + 2e-3)
    assert np.abs(np.diff(z_des[stance])).max() / 1e-3 < 0.1          # m/s; the swing lands at ~1 m/s
    # and the leg takes its share of the weight only then (ramp-in)
    assert force[td + int(0.1 / f / 1e-3)] > 100.0


def test_liftoff_unloads_the_leg_onto_the_others_before_it_leaves(rcf, fast):
    p = gait(duty=0.6)
    f = Params(p).step_frequency
    loop = KinematicLoop(rcf, p, 0.5, dt=1e-3, controller=fast)
    loop.run_until(2.0)
    rows = loop.run_until(2.0 + 1.0 / f)
    lo, _ = swing_of(rows, 0)
    force = np.array([r["ground_force"].reshape(4, 3)[:, 2] for r in rows])
    mid = lo - int(0.25 / f / 1e-3)
    assert force[mid, 0] > 200
    assert force[lo - 1, 0] < 0.02 * force[mid, 0]              # unloaded before it leaves ...
    assert force[lo - 1].sum() == pytest.approx(force[mid].sum(), rel=0.05)   # ... onto the others

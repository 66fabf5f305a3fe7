"""The terrain class from the robot's own signals (issue 25; controllers/terrain.py)."""
import math

import numpy as np
import pytest

from controllers.rcf import Params
from controllers.terrain import TerrainClassifier, gravity_aligned

# HyQ's nominal feet in the trunk frame, roughly (LF, RF, LH, RH): x +-0.37 m, y +-0.25 m, 0.6 m below
FEET = np.array([[0.37, 0.25, -0.6], [0.37, -0.25, -0.6], [-0.37, 0.25, -0.6], [-0.37, -0.25, -0.6]])


def rotation(roll, pitch):
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    return Ry @ Rx


def feed(clf, ground_heights, roll=0.0, pitch=0.0, cycles=6, dt=0.004, f=1.7, trunk_height=0.6):
    """A trot's stance flags (pairs LF/RH and RF/LH alternating, duty 0.6) and the feet seen from a trunk
    at ``trunk_height`` tilted by roll and pitch, each foot on the ground height its touchdown drew."""
    t, labels = 0.0, []
    rng_heights = iter(ground_heights)
    z_ground = np.zeros(4)
    prev = np.zeros(4, bool)
    R = rotation(roll, pitch)
    while t < cycles / f:
        phase = (t * f) % 1.0
        stance = np.array([phase < 0.6, (phase + 0.5) % 1 < 0.6, (phase + 0.5) % 1 < 0.6, phase < 0.6])
        for k in np.flatnonzero(stance & ~prev):
            z_ground[k] = next(rng_heights)
        prev = stance
        world = FEET.copy()
        world[:, 2] = z_ground - trunk_height           # the feet on their ground, trunk at the origin
        feet_base = world @ R                           # R^T p per row: the trunk frame
        labels.append(clf.update(t, stance, feet_base, roll, pitch))
        t += dt
    return labels


def test_the_tilt_of_the_trunk_cancels_on_flat_ground():
    """Flat ground seen from a trunk rolled 0.1 rad and pitched 0.15 rad: the footholds' heights differ by
    nothing once the feet are rotated by the IMU's angles; without the rotation they would differ by
    ~0.1 m (a 0.74 m pair spacing times the tilt), and the ground would read as rough."""
    clf = TerrainClassifier()
    labels = feed(clf, iter(lambda: 0.0, 1), roll=0.1, pitch=0.15)
    assert labels[-1] == "flat" and clf.spread < 1e-12
    z = gravity_aligned(FEET @ rotation(0.1, 0.15), 0.1, 0.15)
    np.testing.assert_allclose(z, FEET, atol=1e-12)
    untilted = FEET @ rotation(0.1, 0.15)
    assert np.ptp(untilted[:, 2]) > 0.1


def test_stones_of_the_seeds_heights_read_as_cobblestones_and_their_spread_is_the_expected_one():
    """Footholds uniform in 0-3 cm (the seed's stones): the difference of two has RMS 0.03 / sqrt(6) =
    12.2 mm; over many touchdowns the classifier's spread converges to it."""
    rng = np.random.default_rng(0)
    clf = TerrainClassifier(window=400)
    labels = feed(clf, iter(lambda: rng.uniform(0, 0.03), 1), roll=0.05, pitch=-0.1, cycles=220)
    assert labels[-1] == "cobblestones"
    assert clf.spread == pytest.approx(0.03 / math.sqrt(6), rel=0.08)


def test_no_label_before_the_window_is_full_and_bad_settings_are_refused():
    clf = TerrainClassifier(window=8)
    labels = feed(clf, iter(lambda: 0.0, 1), cycles=3)      # two pairs land per cycle: 6 of 8 touchdowns
    assert set(labels) == {None} and math.isnan(TerrainClassifier().spread)
    for kw, message in (({"threshold": 0}, "threshold"), ({"window": 0}, "window"), ({"settle": -1}, "settle")):
        with pytest.raises(ValueError, match=message):
            TerrainClassifier(**kw)


def test_co_simulated_trots_are_told_apart_by_their_own_signals():
    """The baseline trot, 7 s: flat-0.5 reads flat in every labelled cycle, cobblestones-0.5 reads
    cobblestones in at least 95 % of them (issue 25's mission criterion), from the recording's feet in
    the trunk frame, roll, pitch and stance flags only."""
    from hyq_cosim.cosim.run import simulate
    from hyq_cosim.cosim.terrain_class import share_labelled, terrain_labels
    flat = simulate("flat-0.5", duration=7.0)
    stones = simulate("cobblestones-0.5", duration=7.0, seed=11)
    assert flat.ok and stones.ok
    on_flat = terrain_labels(flat.recording, 1.7, start=2.0)
    on_stones = terrain_labels(stones.recording, 1.7, start=2.0)
    assert sum(c["label"] is not None for c in on_flat) >= 4
    assert share_labelled(on_flat, "flat") == 1.0
    assert share_labelled(on_stones, "cobblestones") >= 0.95
    assert max(c["spread"] for c in on_flat if c["label"]) < 0.001        # measured 0.2-0.3 mm


def test_a_pair_is_measured_after_its_later_foot_has_landed():
    """The stance flags of a pair come up to 0.1 s apart on stones: the measurement waits for the later
    foot, so a foot still in the air (here 5 cm above its ground) never enters the spread."""
    clf = TerrainClassifier(window=1, settle=0.04)
    feet = FEET.copy()
    feet[3, 2] += 0.05                      # RH still in the air
    clf.update(0.0, [False] * 4, FEET, 0.0, 0.0)
    clf.update(0.004, [True, False, False, False], feet, 0.0, 0.0)     # LF lands
    clf.update(0.03, [True, False, False, True], feet, 0.0, 0.0)       # RH's flag, its foot not yet down
    clf.update(0.048, [True, False, False, True], feet, 0.0, 0.0)      # LF's 40 ms are over: not yet measured
    assert not clf.differences
    clf.update(0.08, [True, False, False, True], FEET, 0.0, 0.0)       # 40 ms after RH's flag: both down
    assert list(clf.differences) == [0.0]


# ---- following a command through the library (hyq_cosim.trials.command) ------------------------------

def test_the_clock_keeps_every_legs_phase_when_the_step_frequency_changes():
    """f t is each leg's phase: after a new f the clock gives the same phase, stays past the start-up ramp
    (whole cycles added), and the controller's last-tick memory moves with it (its tick interval kept)."""
    from controllers.layout import MEMORY
    from hyq_cosim.trials.command import phase_kept_clock

    class Ctrl:
        memory = np.zeros(MEMORY.size)
    ctrl = Ctrl()
    ctrl.memory[MEMORY.previous_time] = 9.996
    tau = phase_kept_clock(ctrl, 10.0, 1.5, 1.6, ramp=2.0)
    assert 1.6 * tau == pytest.approx(1.5 * 10.0) and ctrl.memory[MEMORY.previous_time] == pytest.approx(tau - 0.004)
    early = phase_kept_clock(ctrl, 2.0, 1.5, 3.0, ramp=2.0)          # 1.0 s would re-enter the 2 s ramp
    assert early >= 2.0 and (3.0 * early - 1.5 * 2.0) == pytest.approx(round(3.0 * early - 1.5 * 2.0))


def test_a_trot_follows_a_speed_command_through_the_library_without_a_supervisor_hold(tmp_path):
    """A rehearsed trot (simulated CAN boards, the supervisor's slew and range checks live) commanded
    0.5 -> 0.8 m/s at 3 s, through a library of two policies with different step frequencies. Changed
    at a cycle boundary instead, such a step moved the hips' setpoints past the 0.05 rad slew limit in
    one tick (HOLD); blended tick by tick it trots on and reaches the new speed."""
    from hyq_cosim.tuning.library import LibraryEntry, PolicyLibrary, context_scenario
    from hyq_cosim.trials.command import follow_command
    slow = context_scenario("flat", 0.5).baseline.copy()
    fast = context_scenario("flat", 0.8).baseline.copy()
    fast[Params.index("step_frequency")] = 1.9
    fast[Params.index("step_length")] = 0.8 * 0.6 / 1.9
    lib = PolicyLibrary([LibraryEntry("flat", 0.5, slow), LibraryEntry("flat", 0.8, fast)])
    s = follow_command(lib, [(0, 0.5), (3, 0.8)], duration=7.0, out=tmp_path / "cmd", accel=0.25)
    assert s["status"] == "ok", s.get("cause")
    speeds = [c["speed"] for c in s["changes"]]
    assert speeds[0] == 0.5 and speeds[-1] == pytest.approx(0.8)
    assert all(b - a <= 0.25 * 0.1 + 1e-9 for a, b in zip(speeds, speeds[1:]))    # logged every 0.1 s
    rows = np.genfromtxt(tmp_path / "cmd" / "telemetry.csv", delimiter=",", names=True)
    late = rows["t"] > 5.5
    assert rows["vx"][late].mean() == pytest.approx(0.8, rel=0.1)
    with pytest.raises(ValueError, match="times must start at 0 and increase"):
        follow_command(lib, [(1, 0.5)], duration=2.0, out=tmp_path / "bad")
    with pytest.raises(ValueError, match="covers 0.5 … 0.8 m/s"):
        follow_command(lib, [(0, 0.5), (1, 1.0)], duration=2.0, out=tmp_path / "bad2")


def test_a_terrain_read_the_library_cannot_give_at_the_commanded_speed_is_not_blended_in():
    """The default library's stones stop at 0.5 m/s: a cobblestone reading while the command heads for
    0.8 m/s must not blend in a policy the library cannot give (it raised, and the trot lost its data);
    at a speed the stones cover it is blended in over blend_time."""
    from controllers.layout import MEMORY
    from hyq_cosim.trials.command import CommandSession
    from hyq_cosim.tuning.library import LibraryEntry, PolicyLibrary, context_scenario
    entries = [LibraryEntry("flat", v, context_scenario("flat", v).baseline) for v in (0.5, 0.8)]
    entries += [LibraryEntry("cobblestones", v, context_scenario("cobblestones", v).baseline) for v in (0.3, 0.5)]
    lib = PolicyLibrary(entries)

    class Reads:
        label = "cobblestones"

        def update(self, *a):
            return self.label

    class Ctrl:
        params = np.zeros(len(entries[0].params))
        v_des = np.zeros(1)
        memory = np.zeros(MEMORY.size)

    for profile, stones in (([(0, 0.5), (2.5, 0.8)], False), ([(0, 0.5)], True)):
        session = CommandSession(lib, profile, 0.004, blend_time=1.0, duration=8.0)
        session.classifier = Reads()
        ctrl = Ctrl()
        for k in range(int(6.0 / 0.004)):
            session.gait_time(k, ctrl)
        assert (session.weights["cobblestones"] == 1.0) is stones, profile
        assert session.v == pytest.approx(profile[-1][1])
        np.testing.assert_allclose(ctrl.params, lib.policy(profile[-1][1], "cobblestones" if stones else "flat"))

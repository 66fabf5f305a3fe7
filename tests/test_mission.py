"""Missions (issue 25): mission-1 as package data, its checks, the measures of a mission, and a short mission
trotted through a library and with single policies (simulated CAN boards, the supervisor live)."""
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from hyq_cosim.cosim.mission import available_missions, load_mission
from hyq_cosim.trials.mission import STEP_LENGTH, SinglePolicy, mission_measures

MISSION_1 = """[mission]
name = "m"
scenario = "cobblestones-0.5"
duration = {duration}
profile = {profile}
stones_x = {stones}
"""


def _mission_file(tmp_path, name="m.toml", duration=44.0, profile="[[0.0, 0.2], [12.0, 1.0]]", stones="[3.0, 16.0]",
                  extra=""):
    path = tmp_path / name
    path.write_text(MISSION_1.format(duration=duration, profile=profile, stones=stones) + extra)
    return path


def test_mission_1_is_shipped_with_its_stone_field_across_part_of_the_walkway():
    """The issue's mission: 0.2 -> 1.0 -> 0.5 m/s over flat -> stones -> flat, at least 40 s; its stones are
    cobblestones-0.5's kind (seed 0) between 3 and 16 m, and the ground under the feet reads as the issue
    says: flat where the 0.2 and 0.5 m/s steady parts walk, stones where the 1.0 m/s one does."""
    assert "mission-1" in available_missions()
    m = load_mission("mission-1")
    assert [v for _, v in m.profile] == [0.2, 1.0, 0.5] and m.duration >= 40.0
    terrain = m.scenario.model.terrain
    assert terrain.kind == "cobblestones" and terrain.stones_x == (3.0, 16.0) and terrain.seed == 0
    assert list(m.ground_truth([1.0, 2.8, 6.0, 15.0, 17.5, 24.0])) == ["flat", "", "cobblestones", "cobblestones",
                                                                     "flat", "flat"]


@pytest.mark.parametrize("change, message", [
    (dict(extra="speed = 3\n"), r"unknown key\(s\) \['speed'\]"),
    (dict(profile="[[1.0, 0.2]]"), "the times must start at 0"),
    (dict(duration=10.0, profile="[[0.0, 0.2], [12.0, 1.0]]"), "last target starts at 12 s, after the mission's 10 s"),
    (dict(stones="[16.0, 3.0]"), r"stones_x = \[16.0, 3.0\]: give \[from, to\]"),
    (dict(duration=-1), "duration = -1 must be a positive number"),
    (dict(duration=3.0, profile="[[0.0, 0.5]]"), "duration = 3 s: a command trot needs at least 4.0 s"),
    (dict(stones="[0.2, 5.0]"), "a mission starts on flat ground at x = 0"),
])
def test_a_bad_mission_file_is_refused_naming_the_key(tmp_path, change, message):
    with pytest.raises(ValueError, match=message):
        load_mission(_mission_file(tmp_path, **change))


def test_a_mission_name_that_is_not_a_plain_name_is_refused(tmp_path):
    """The name becomes the default run directory (runs/NAME): a path in it would write elsewhere."""
    path = _mission_file(tmp_path)
    path.write_text(path.read_text().replace('name = "m"', 'name = "../elsewhere"'))
    with pytest.raises(ValueError, match="a plain name"):
        load_mission(path)


def test_a_mission_on_flat_ground_or_with_a_missing_key_is_refused(tmp_path):
    path = tmp_path / "flat.toml"
    path.write_text(MISSION_1.format(duration=20, profile="[[0.0, 0.5]]", stones="[1, 2]").replace(
        "cobblestones-0.5", "flat-0.5"))
    with pytest.raises(ValueError, match="has no stones; give a cobblestones scenario"):
        load_mission(path)
    path.write_text("[mission]\nname = 'x'\nscenario = 'cobblestones-0.5'\nduration = 5\n")
    with pytest.raises(ValueError, match=r"missing \['profile', 'stones_x'\]"):
        load_mission(path)
    with pytest.raises(ValueError, match="mission 'nosuch' not found; shipped: mission-1"):
        load_mission("nosuch")


def test_a_single_policy_keeps_its_gait_and_scales_its_step_length_with_the_command():
    """A policy made for 0.5 m/s served at 1.0 m/s: twice the step length (its nominal speed L f / D keeps
    its ratio to the desired one), every other learning variable as it was, on every terrain."""
    p = load_mission("mission-1").scenario.baseline
    single = SinglePolicy(p, 0.5, "baseline")
    fast = single.policy(1.0, "cobblestones")
    assert fast[STEP_LENGTH] == pytest.approx(2 * p[STEP_LENGTH])
    assert np.array_equal(np.delete(fast, STEP_LENGTH), np.delete(p, STEP_LENGTH))
    assert np.array_equal(single.policy(0.5, "flat"), p) and set(single.terrains) == {"flat", "cobblestones"}


def test_the_mission_cot_is_work_over_distance_and_the_terrain_read_is_scored_where_the_ground_is_known():
    """Synthetic telemetry: 1 m/s forward, 12 joints at 2 rad/s x 25 N m (600 W of mechanical power): the
    mission CoT is P / (m g v) after the ramp, whatever happened during it. The terrain read: samples in the
    steady part, scored against the ground under the trunk's CoM, none where the feet straddle the field's
    edge."""
    m = load_mission("mission-1")
    period, n = 0.004, 5000                    # 20 s
    t = np.arange(n) * period
    names = ["t", "vx", "vy", "yaw", "com_x"] + [f"qd{j}" for j in range(12)] + [f"tau{j}" for j in range(12)]
    rows = np.zeros(n, dtype=[(k, float) for k in names])
    rows["t"], rows["vx"], rows["com_x"] = t, 1.0, t + 0.05      # off the edges' exact values
    for j in range(12):
        rows[f"qd{j}"], rows[f"tau{j}"] = 2.0, -25.0          # |tau qd|: the sign does not matter
    rows["vx"][t < 2.0] = 0.3                                   # the ramp: not counted
    rows[f"tau{0}"][t < 2.0] = 1e6
    changes = [{"t": round(x, 1), "label": "cobblestones" if 3.2 < x < 16.65 else "flat"}   # read late at the end
               for x in np.arange(2.0, 20.0, 0.1)]
    session = SimpleNamespace(period=period, ramp=2.0, changes=changes)
    summary = {"segments": [{"target": 1.0, "from_s": 4.0, "to_s": 20.0, "speed_error": 0.0}]}
    got = mission_measures(m, summary, session, rows, total_mass=80.0, gravity=9.81)
    assert got["mission_cot"] == pytest.approx(12 * 2.0 * 25.0 / (80.0 * 9.81 * 1.0), rel=1e-9)
    assert got["distance_m"] == pytest.approx(18.0, rel=1e-9)
    tr = got["terrain_read"]
    # 4.0 ... 19.9 s: 160 samples, less those within 0.5 m of x = 16 (x = 15.55 ... 16.45: 10 samples)
    assert tr["samples"] == 150
    assert tr["right"] == 150 - 2 and tr["wrong_at_s"] == pytest.approx([16.5, 16.6], abs=1e-9)   # read late


def test_simulate_refuses_a_mission_without_a_library_and_a_library_without_a_mission(tmp_path, capsys):
    from hyq_cosim.commands.simulate import main
    assert main(["--scenario", "mission-1", "--out", str(tmp_path / "a")]) == 2
    assert "mission-1 is a mission: give the policy library it trots through, --library FILE" in capsys.readouterr().err
    assert main(["--scenario", "flat-0.5", "--library", "x.json", "--out", str(tmp_path / "b")]) == 2
    assert "--library and --compare trot a mission" in capsys.readouterr().err
    assert main(["--scenario", "mission-1", "--library", "x.json", "--params", "p.toml", "--out", str(tmp_path / "c")]) == 2
    assert "--params: a mission sets its ground" in capsys.readouterr().err
    assert not any((tmp_path / d).exists() for d in "abc")


def test_a_short_mission_through_a_library_and_single_policies_compared_and_resumed(tmp_path, monkeypatch):
    """A 4 s mission (the shortest that measures one target; stones from 2.5 m, beyond where it walks) through a one-context library, and with the baseline
    and that context alone: every trot finishes, the comparison files are written, the verdict is computed
    from the runs; the same call again runs nothing (each finished trot's mission.json is reused)."""
    from hyq_cosim.tuning.library import LibraryEntry, PolicyLibrary, context_scenario
    from hyq_cosim.trials import mission as trials_mission
    path = _mission_file(tmp_path, duration=4.0, profile="[[0.0, 0.5]]", stones="[2.5, 4.0]")
    library = PolicyLibrary([LibraryEntry("flat", 0.5, context_scenario("flat", 0.5).baseline.copy(),
                                          {"scenario": "flat-0.5"})])
    report = trials_mission.compare_mission(library, path, tmp_path / "cmp", progress=None)
    assert list(report["runs"]) == ["library", "baseline", "flat-0.5"]
    assert all(r["status"] == "ok" and math.isfinite(r["mission_cot"]) for r in report["runs"].values())
    # the library and flat-0.5 alone serve the same policy at 0.5 m/s: the same trot, the same bits
    assert report["runs"]["library"]["mission_cot"] == report["runs"]["flat-0.5"]["mission_cot"]
    v = report["verdict"]
    assert v["no_fall"] and v["best_single_policy"] in ("baseline", "flat-0.5")
    assert v["terrain_right_share"] == 1.0            # flat ground, read flat, every steady sample scored
    assert v["cot_below_best_single_policy"] is False          # equal to flat-0.5's, so not below it
    assert (tmp_path / "cmp" / "comparison.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| library | ok |" in (tmp_path / "cmp" / "comparison.md").read_text()
    assert json.loads((tmp_path / "cmp" / "comparison.json").read_text())["verdict"] == json.loads(json.dumps(v))
    monkeypatch.setattr(trials_mission, "run_mission", lambda *a, **k: pytest.fail("a finished trot ran again"))
    again = trials_mission.compare_mission(library, path, tmp_path / "cmp", progress=None)
    assert again["runs"] == report["runs"]


def _fake_trot(cots, interrupt_at=None):
    """run_mission's stand-in: a trot directory with a CAN log, and the given mission CoT per label."""
    def trot(source, mission, where, *, label):
        where.mkdir(parents=True, exist_ok=True)
        (where / "frames.blf").write_bytes(b"log")
        if label == interrupt_at:
            raise KeyboardInterrupt
        r = {"mission": mission.name, "policy": label, "trial_dir": str(where), "status": "ok",
             "faults": [], "segments": [], "mission_cot": cots[label], "distance_m": 10.0,
             "speed_within_tolerance": True, "terrain_read": {"samples": 10, "right": 10, "share_right": 1.0}}
        (where / "mission.json").write_text(json.dumps(r))          # as run_mission writes it
        return r
    return trot


def test_a_comparison_resumes_after_an_interrupted_trot_and_refuses_another_library(tmp_path, monkeypatch):
    """Interrupted in its second trot, the comparison keeps the first one; the same call runs the rest, the
    interrupted trot again in a new directory (its CAN log kept), and names where it went. The verdict: the
    library's CoT against the best single policy's and the baseline's. Resuming with another library is
    refused before any trot."""
    from hyq_cosim.tuning.library import LibraryEntry, PolicyLibrary, context_scenario
    from hyq_cosim.trials import mission as trials_mission
    path = _mission_file(tmp_path, duration=6.0, profile="[[0.0, 0.5]]", stones="[1.2, 3.0]")
    library = PolicyLibrary([LibraryEntry("flat", 0.5, context_scenario("flat", 0.5).baseline.copy(), {})])
    cots = {"library": 0.20, "baseline": 0.30, "flat-0.5": 0.25}
    monkeypatch.setattr(trials_mission, "run_mission", _fake_trot(cots, interrupt_at="baseline"))
    with pytest.raises(KeyboardInterrupt):
        trials_mission.compare_mission(library, path, tmp_path / "cmp", progress=None)
    assert (tmp_path / "cmp" / "library" / "mission.json").exists()
    monkeypatch.setattr(trials_mission, "run_mission", _fake_trot(cots))
    report = trials_mission.compare_mission(library, path, tmp_path / "cmp", progress=None)
    assert (tmp_path / "cmp" / "baseline" / "frames.blf").exists()                 # the interrupted trot's log
    assert report["runs"]["baseline"]["mission_cot"] == 0.30
    assert json.loads((tmp_path / "cmp" / "baseline" / "mission.json").read_text())["trial_dir"].endswith("baseline-2")
    v = report["verdict"]
    assert v["best_single_policy"] == "flat-0.5" and v["cot_below_best_single_policy"] and v["cot_below_baseline"]
    other = PolicyLibrary([LibraryEntry("flat", 0.5, context_scenario("flat", 0.5).baseline * 1.01, {})])
    monkeypatch.setattr(trials_mission, "run_mission", lambda *a, **k: pytest.fail("trotted before the check"))
    with pytest.raises(ValueError, match="holds a comparison of another library or mission"):
        trials_mission.compare_mission(other, path, tmp_path / "cmp", progress=None)


def test_a_library_trot_that_fell_beats_nothing_and_an_unmeasured_cot_is_no_number(tmp_path, monkeypatch):
    """The verdict's CoT comparisons hold only for a library trot that finished; a CoT that JSON stored as
    null (inf: no distance walked) compares as infinite instead of crashing a resumed comparison."""
    from hyq_cosim.tuning.library import LibraryEntry, PolicyLibrary, context_scenario
    from hyq_cosim.trials import mission as trials_mission
    path = _mission_file(tmp_path, duration=6.0, profile="[[0.0, 0.5]]", stones="[1.2, 3.0]")
    library = PolicyLibrary([LibraryEntry("flat", 0.5, context_scenario("flat", 0.5).baseline.copy(), {})])
    fake = _fake_trot({"library": 0.10, "baseline": None, "flat-0.5": 0.25})

    def fell(source, mission, where, *, label):
        r = fake(source, mission, where, label=label)
        return {**r, "status": "fell"} if label == "library" else r
    monkeypatch.setattr(trials_mission, "run_mission", fell)
    v = trials_mission.compare_mission(library, path, tmp_path / "cmp", progress=None)["verdict"]
    assert not v["no_fall"] and not v["cot_below_best_single_policy"] and not v["cot_below_baseline"]
    assert v["best_single_policy"] == "flat-0.5"           # the baseline's CoT is unmeasured (inf)


def test_simulate_mission_refuses_an_earlier_trials_directory_before_any_trot(tmp_path, capsys, monkeypatch):
    """A mission's trot never goes over an earlier trial's CAN log, and --compare never into a trial's
    directory: both refused in one line before any trot (they were tracebacks from inside the run)."""
    from hyq_cosim.commands.simulate import main
    from hyq_cosim.tuning.library import LibraryEntry, PolicyLibrary, context_scenario
    from hyq_cosim.trials import mission as trials_mission
    monkeypatch.setattr(trials_mission, "run_mission", lambda *a, **k: pytest.fail("trotted before the check"))
    monkeypatch.setattr(trials_mission, "compare_mission", lambda *a, **k: pytest.fail("trotted before the check"))
    lib = tmp_path / "lib.json"
    PolicyLibrary([LibraryEntry("flat", v, context_scenario("flat", v).baseline.copy(), {}) for v in (0.2, 1.0)]
                  ).save(lib)
    (tmp_path / "trial").mkdir()
    (tmp_path / "trial" / "frames.blf").write_bytes(b"log")
    (tmp_path / "trial" / ".hyq-cosim-run").write_text('{"kind": "trial"}')
    assert main(["--scenario", "mission-1", "--library", str(lib), "--out", str(tmp_path / "trial")]) == 2
    assert "holds an earlier trial's frames.blf" in capsys.readouterr().err
    assert main(["--scenario", "mission-1", "--library", str(lib), "--compare", "--out", str(tmp_path / "trial")]) == 2
    assert "holds a trial run" in capsys.readouterr().err


def test_an_interrupted_comparison_says_once_what_it_kept(tmp_path, capsys, monkeypatch):
    """Ctrl-C in simulate --compare prints where the finished trots are and how to resume, once: a second,
    bare "interrupted" line followed it (the command's own catch-all)."""
    from hyq_cosim.commands.simulate import main
    from hyq_cosim.tuning.library import LibraryEntry, PolicyLibrary, context_scenario
    from hyq_cosim.trials import mission as trials_mission

    def interrupted(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(trials_mission, "compare_mission", interrupted)
    lib = tmp_path / "lib.json"
    PolicyLibrary([LibraryEntry("flat", v, context_scenario("flat", v).baseline.copy(), {}) for v in (0.2, 1.0)]
                  ).save(lib)
    with pytest.raises(KeyboardInterrupt):
        main(["--scenario", "mission-1", "--library", str(lib), "--compare", "--out", str(tmp_path / "cmp")])
    said = [line for line in capsys.readouterr().err.splitlines() if line.startswith("interrupted")]
    assert said == [f"interrupted: every finished trot is kept; the same command resumes ({tmp_path / 'cmp'})"]

"""The policy library (issue 25): contexts learned, stored with provenance, joined over speed."""
import json
import math

import numpy as np
import pytest

from controllers.rcf import LEARNING_VARIABLES, Params
from hyq_cosim.tuning.library import (DEFAULT_CONTEXTS, LibraryEntry, PolicyLibrary, build_library, check_library,
                                      context_scenario, nominal_speed_ratio)

H, L, F, D = (Params.index(n) for n in ("step_height", "step_length", "step_frequency", "duty_factor"))


def speed_bowl_rollout(scenario, params, seed, policy_cost=math.inf, weights=None):
    """An analytic stand-in for the co-simulation whose optimum moves with the desired speed: the step
    height and the step frequency rise with v*, the duty factor falls (as a trot's do)."""
    v = scenario.desired_speed
    x = np.asarray(params)
    target = np.array([0.03 + 0.04 * v, 1.3 + 0.6 * v, 0.68 - 0.1 * v])
    cost = float(np.sum((x[[H, F, D]] - target) ** 2 / [0.01 ** 2, 0.1 ** 2, 0.02 ** 2]))
    return {"status": "ok", "cost": cost, "terms": {"total": cost}, "seed": seed, "sim_time_s": 7.0,
            "wall_s": 0.0, "cot_mech": 0.2 + 0.001 * cost, "cot_hydraulic": 1.0, "mean_speed_mps": v}


def _entry(speed, h, f, d, ratio=1.1, terrain="flat"):
    p = context_scenario(terrain, speed).baseline.copy()
    p[H], p[F], p[D] = h, f, d
    p[L] = ratio * speed * d / f
    return LibraryEntry(terrain, speed, p, {"scenario": f"{terrain}-{speed:g}"})


def test_a_context_between_the_shipped_ones_is_the_shipped_scenario_at_that_speed():
    """flat-0.5 is the shipped scenario itself (the library's learning there is learn --scenario flat-0.5);
    another speed is flat-0.5 at that speed with the hand-tuned trot's step length v D / f. The rule is
    the shipped baselines' own: derived at 0.2, 0.8 and (on stones) 0.3 m/s it gives their step lengths."""
    from hyq_cosim.tuning.library import derived_scenario
    assert context_scenario("flat", 0.5).source.endswith("flat-0.5.toml")
    s = context_scenario("flat", 0.35)
    assert (s.name, s.desired_speed, s.duration) == ("flat-0.35", 0.35, 7.0)
    assert s.baseline[L] == round(0.35 * 0.6 / 1.7, 4) and "at v* = 0.35 m/s" in s.source
    for terrain, v in (("flat", 0.2), ("flat", 0.8), ("flat", 1.0), ("flat", 1.5), ("cobblestones", 0.3)):
        shipped, derived = context_scenario(terrain, v), derived_scenario(terrain, v)
        assert shipped.source.endswith(f"{terrain}-{v:.1f}.toml") and not derived.source.endswith(".toml")
        np.testing.assert_array_equal(derived.baseline, shipped.baseline)
        assert (derived.duration, derived.discard_time, derived.model) == (shipped.duration, shipped.discard_time,
                                                                           shipped.model)
    c = context_scenario("cobblestones", 0.4)
    assert c.model.terrain.kind == "cobblestones" and c.duration == 15.0 and c.baseline[H] == 0.1


def test_a_fast_context_keeps_its_baseline_admissible_by_a_higher_step_frequency():
    """Past 0.85 m/s the rule's step length would pass its 0.30 m bound (1.2 m/s: 0.42 m, which the
    controller refuses): the length stays at the bound and the frequency carries the speed, up to 1.5 m/s
    at 3 Hz; beyond, no admissible hand-tuned trot, so no context."""
    from hyq_cosim.tuning.library import derived_scenario
    from hyq_cosim.tuning.run import prepare_learning
    for v, f in ((1.2, 2.4), (1.5, 3.0)):
        s = derived_scenario("flat", v)
        assert s.baseline[L] == 0.3 and s.baseline[F] == pytest.approx(f)
        assert nominal_speed_ratio(s.baseline, v) == pytest.approx(1.0, abs=1e-4)
        prepare_learning(s)                     # the controller's parameter checks (reach included) pass
    with pytest.raises(ValueError, match=r"a desired speed in \[0.05, 1.5\] m/s"):
        derived_scenario("flat", 1.6)
    # the RCF's start-up ramp is v*/0.5 m/s^2 above 1 s: the discarded phase ends 0.4 s after it (flat-0.8's
    # margin), the scored 5 s unchanged; on stones the field reaches as far as the rollout walks
    from controllers.rcf import RCFSettings
    for v in (0.8, 1.0, 1.5):
        s = derived_scenario("flat", v)
        ramp = max(RCFSettings().ramp_min, v / RCFSettings().ramp_accel)
        assert s.discard_time == pytest.approx(max(2.0, ramp + 0.4)) and s.duration - s.discard_time == pytest.approx(5.0)
    stones = derived_scenario("cobblestones", 1.2)
    assert stones.model.terrain.x_range[1] >= stones.model.terrain.x_range[0] + 1.3 * 1.2 * stones.duration
    assert derived_scenario("cobblestones", 0.5).model == context_scenario("cobblestones", 0.5).model


def test_speeds_closer_than_a_millimetre_per_second_are_refused_not_merged():
    """Two speeds sharing a name would share a run directory: 0.35 and 0.3500001 would be one learning."""
    from hyq_cosim.tuning.library import check_contexts
    with pytest.raises(ValueError, match=r"speed = 0.3500001: give a context's speed to the mm/s \(e.g. 0.35\)"):
        check_contexts({"flat": [0.35, 0.3500001]})
    assert check_contexts({"flat": [0.65, 0.35]}) == {"flat": (0.35, 0.65)}


def test_the_library_gives_each_built_policy_exactly_and_joins_between_them_without_overshoot():
    lib = PolicyLibrary([_entry(0.2, 0.03, 1.5, 0.66, 1.0), _entry(0.5, 0.05, 1.7, 0.62, 1.2),
                         _entry(0.8, 0.04, 2.1, 0.6, 1.1)])
    for e in lib.entries:
        np.testing.assert_array_equal(lib.policy(e.speed, "flat"), e.params)
    for v in np.linspace(0.2, 0.8, 61):
        p = lib.policy(float(v))
        lo, hi = (0, 1) if v <= 0.5 else (1, 2)
        a, b = lib.entries[lo].params, lib.entries[hi].params
        for i in (H, F, D):       # PCHIP is monotone between knots: never outside its two neighbours
            assert min(a[i], b[i]) - 1e-12 <= p[i] <= max(a[i], b[i]) + 1e-12, (v, LEARNING_VARIABLES[i].name)
        # the step length follows the asked speed: the nominal speed ratio is the neighbours', not the
        # length's; a blend of lengths would command the trot at a blend of speeds
        r = nominal_speed_ratio(p, float(v))
        assert min(nominal_speed_ratio(a, lib.entries[lo].speed), nominal_speed_ratio(b, lib.entries[hi].speed)) - 1e-12 \
            <= r <= max(nominal_speed_ratio(a, lib.entries[lo].speed), nominal_speed_ratio(b, lib.entries[hi].speed)) + 1e-12
    # a policy may be asked at any speed (a robot's command), not only a context's mm/s grid
    assert lib.policy(0.34567)[F] != lib.policy(0.346)[F]
    # between two speeds only the interpolation is linear; halfway: the mean
    two = PolicyLibrary([_entry(0.2, 0.03, 1.5, 0.66, 1.0), _entry(0.6, 0.05, 1.7, 0.62, 1.2)])
    p = two.policy(0.4)
    assert p[H] == pytest.approx(0.04) and p[F] == pytest.approx(1.6) and p[D] == pytest.approx(0.64)
    assert p[L] == pytest.approx(1.1 * 0.4 * 0.64 / 1.6)


@pytest.mark.parametrize("call, message", [
    (lambda lib: lib.policy(0.9, "flat"), r"covers 0.2 … 0.8 m/s there .*rather than extrapolate"),
    (lambda lib: lib.policy(0.1, "flat"), r"covers 0.2 … 0.8 m/s"),
    (lambda lib: lib.policy(0.5, "cobblestones"), "holds no policy for cobblestones; it holds flat"),
    (lambda lib: lib.policy(0.5, "gravel"), "terrain class is one of flat, cobblestones"),
    (lambda lib: lib.policy(float("nan"), "flat"), r"a desired speed in \[0.05, 1.5\] m/s"),
])
def test_a_context_the_library_cannot_give_is_refused_with_what_it_can(call, message):
    lib = PolicyLibrary([_entry(0.2, 0.03, 1.5, 0.66), _entry(0.8, 0.04, 2.1, 0.6)])
    with pytest.raises(ValueError, match=message):
        call(lib)


def test_a_library_file_round_trips_and_a_bad_one_is_refused(tmp_path):
    lib = PolicyLibrary([_entry(0.2, 0.03, 1.5, 0.66), _entry(0.8, 0.04, 2.1, 0.6)], {"seed": 1})
    path = lib.save(tmp_path / "lib.json")
    back = PolicyLibrary.load(path)
    for v in (0.2, 0.37, 0.8):
        np.testing.assert_array_equal(back.policy(v), lib.policy(v))
    assert back.provenance == {"seed": 1}
    with pytest.raises(ValueError, match="no such file .*python -m hyq_cosim.library build"):
        PolicyLibrary.load(tmp_path / "none.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ValueError, match="not valid JSON"):
        PolicyLibrary.load(tmp_path / "bad.json")
    (tmp_path / "other.json").write_text(json.dumps({"format": "something else"}))
    with pytest.raises(ValueError, match="not a hyq-cosim policy library"):
        PolicyLibrary.load(tmp_path / "other.json")
    data = json.loads(path.read_text())
    data["entries"][0]["params"]["step_heigth"] = 0.05
    (tmp_path / "typo.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="step_heigth"):
        PolicyLibrary.load(tmp_path / "typo.json")
    with pytest.raises(ValueError, match="holds flat-0.2 twice"):
        PolicyLibrary([_entry(0.2, 0.03, 1.5, 0.66), _entry(0.2, 0.04, 2.1, 0.6)])


def test_build_learns_every_context_records_its_provenance_and_resumes(tmp_path):
    """Each context's learning finds its own optimum (the analytic bowl's moves with v*), the file says
    where each policy came from, and a second call reuses every finished learning."""
    kw = dict(out=tmp_path / "lib.json", workers=1, progress=False, rollout=speed_bowl_rollout,
              groups=("gait",), max_rollouts=120)
    lib = build_library({"flat": [0.2, 0.8]}, **kw)
    assert (tmp_path / "lib-runs" / "flat-0.2" / "summary.json").exists()
    for e in lib.entries:
        summary = json.loads((tmp_path / "lib-runs" / f"flat-{e.speed:g}" / "summary.json").read_text())
        np.testing.assert_array_equal(e.params, [summary["learned_params"][v.name] for v in LEARNING_VARIABLES])
        assert e.provenance["scenario"] == f"flat-{e.speed:g}" and e.provenance["seed"] == 1
        assert e.provenance["rollouts"] == summary["rollouts"] and "git_commit" in e.provenance
    # the learnings moved towards their own optima: the frequency learned at 0.8 above the one at 0.2
    assert lib.policy(0.8)[F] > lib.policy(0.2)[F]
    back = PolicyLibrary.load(tmp_path / "lib.json")
    assert back.provenance["contexts"] == {"flat": [0.2, 0.8]}
    stamp = (tmp_path / "lib-runs" / "flat-0.8" / "summary.json").stat().st_mtime_ns
    again = build_library({"flat": [0.2, 0.8]}, **kw)
    np.testing.assert_array_equal(again.policy(0.5), lib.policy(0.5))
    assert (tmp_path / "lib-runs" / "flat-0.8" / "summary.json").stat().st_mtime_ns == stamp
    # a context learned with other options is refused before any work, naming them
    with pytest.raises(ValueError, match=r"flat-0.2 holds a learning with other settings \(max_rollouts 120 there"):
        build_library({"flat": [0.2, 0.5]}, **{**kw, "max_rollouts": 60})
    assert not (tmp_path / "lib-runs" / "flat-0.5").exists()


def test_an_interrupted_build_resumes_where_it_was(tmp_path, monkeypatch):
    """A build stopped in its second context keeps the first; the same call finishes with the library the
    uninterrupted build gives."""
    import hyq_cosim.tuning.run as run_mod
    kw = dict(workers=1, progress=False, rollout=speed_bowl_rollout, groups=("gait",), max_rollouts=60)
    whole = build_library({"flat": [0.2, 0.8]}, out=tmp_path / "a" / "lib.json", **kw)
    real_save = run_mod.LearningRun.save
    calls = {"n": 0}

    def save_then_stop(self, *a, **k):
        real_save(self, *a, **k)
        if self.scenario.desired_speed == 0.8:
            calls["n"] += 1
            if calls["n"] == 3:
                raise KeyboardInterrupt
    monkeypatch.setattr(run_mod.LearningRun, "save", save_then_stop)
    with pytest.raises(KeyboardInterrupt):
        build_library({"flat": [0.2, 0.8]}, out=tmp_path / "b" / "lib.json", **kw)
    assert not (tmp_path / "b" / "lib.json").exists()
    assert (tmp_path / "b" / "lib-runs" / "flat-0.2" / "summary.json").exists()
    monkeypatch.setattr(run_mod.LearningRun, "save", real_save)
    resumed = build_library({"flat": [0.2, 0.8]}, out=tmp_path / "b" / "lib.json", **kw)
    for v in (0.2, 0.5, 0.8):
        np.testing.assert_array_equal(resumed.policy(v), whole.policy(v))


@pytest.mark.parametrize("contexts, message", [
    ({"gravel": [0.5]}, "terrain class is one of flat, cobblestones"),
    ({"flat": [0.5, 0.5]}, "speed 0.5 given twice"),
    ({"flat": []}, "no speed given"),
    ({"flat": [3.0]}, r"flat speed = 3.0: a desired speed in \[0.05, 1.5\]"),
    ({}, "give {terrain: \\[speeds\\]}"),
])
def test_bad_contexts_are_refused_before_any_learning(contexts, message, tmp_path):
    with pytest.raises(ValueError, match=message):
        build_library(contexts, out=tmp_path / "lib.json", rollout=speed_bowl_rollout, progress=False)
    assert not (tmp_path / "lib-runs").exists() or not any((tmp_path / "lib-runs").iterdir())


def test_the_library_file_must_be_json(tmp_path):
    with pytest.raises(ValueError, match=r"the library is a .json file"):
        build_library({"flat": [0.5]}, out=tmp_path / "lib.toml", rollout=speed_bowl_rollout, progress=False)


def test_check_compares_the_library_with_a_learning_at_the_checked_context(tmp_path):
    """check: a learning at exactly the unbuilt context, and the library's policy on that learning's
    held-out terrain; the figures are the rollouts' (the analytic CoT), the report a table and a PNG."""
    kw = dict(workers=1, progress=False, rollout=speed_bowl_rollout, groups=("gait",), max_rollouts=120)
    lib = build_library({"flat": [0.2, 0.8]}, out=tmp_path / "lib.json", **kw)
    res = check_library(tmp_path / "lib.json", {"flat": [0.5]}, out=tmp_path / "check", workers=1,
                        progress=False, rollout=speed_bowl_rollout)
    (row,) = res["checks"]
    summary = json.loads((tmp_path / "check" / "flat-0.5" / "summary.json").read_text())
    expected = speed_bowl_rollout(context_scenario("flat", 0.5), lib.policy(0.5), 0)
    assert row["library_cot"] == pytest.approx(expected["cot_mech"], rel=1e-12)
    assert row["learned_cot"] == summary["learned_cot"]
    assert row["cot_vs_learned"] == pytest.approx(row["library_cot"] / row["learned_cot"] - 1)
    assert row["within_tolerance"] == (row["cot_vs_learned"] <= 0.05)
    md = (tmp_path / "check" / "check.md").read_text()
    assert "| flat 0.5 m/s |" in md and "Made by" in md
    assert (tmp_path / "check" / "check.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="flat-0.8 is one of the library's built contexts"):
        check_library(lib, {"flat": [0.8]}, out=tmp_path / "c2", progress=False, rollout=speed_bowl_rollout)
    with pytest.raises(ValueError, match="covers 0.2 … 0.8 m/s"):
        check_library(lib, {"flat": [1.0]}, out=tmp_path / "c3", progress=False, rollout=speed_bowl_rollout)


def test_the_default_contexts_are_the_seeds_five_scenarios_two_faster_trots_and_mission_1s_stones():
    """The seed's five scenarios and the two faster trots are shipped scenarios (the library's learnings
    there are learn --scenario NAME's), and the fastest one's hand-tuned baseline is admissible; stones at
    1.0 m/s, mission-1's fast segment, are a derived context whose baseline is admissible too."""
    from hyq_cosim.cosim.mission import load_mission
    from hyq_cosim.cosim.scenario import available_scenarios
    from hyq_cosim.tuning.run import prepare_learning
    from hyq_cosim.tuning.library import context_name
    names = {context_name(t, v) for t, speeds in DEFAULT_CONTEXTS.items() for v in speeds}
    seeds = {"flat-0.2", "flat-0.5", "flat-0.8", "cobblestones-0.3", "cobblestones-0.5"}
    assert names - seeds == {"flat-1.0", "flat-1.5", "cobblestones-1.0"}
    assert names - {"cobblestones-1.0"} <= set(available_scenarios())
    prepare_learning(context_scenario("flat", 1.5))
    prepare_learning(context_scenario("cobblestones", 1.0))
    # the library covers every target of mission-1 on both of its grounds
    for _, v in load_mission("mission-1").profile:
        assert v in DEFAULT_CONTEXTS["flat"] or DEFAULT_CONTEXTS["flat"][0] <= v <= DEFAULT_CONTEXTS["flat"][-1]
    assert max(v for _, v in load_mission("mission-1").profile) <= DEFAULT_CONTEXTS["cobblestones"][-1]


def test_the_command_builds_shows_and_refuses_bad_input_before_any_work(tmp_path, capsys, monkeypatch):
    from hyq_cosim.commands.library import main
    import hyq_cosim.tuning.library as lib
    monkeypatch.setattr(lib, "learn_context", lambda *a, **k: pytest.fail("learned before the input was checked"))
    assert main(["build", "--terrains", "flat", "--out", str(tmp_path / "l.json")]) == 2
    assert "give --terrains and --speeds together" in capsys.readouterr().err
    assert main(["build", "--terrains", "flat", "--speeds", "0.5", "9", "--out", str(tmp_path / "l.json")]) == 2
    assert "flat speed = 9.0: a desired speed in [0.05, 1.5] m/s" in capsys.readouterr().err
    assert main(["check", str(tmp_path / "none.json"), "--terrains", "flat", "--speeds", "0.5",
                 "--out", str(tmp_path / "c")]) == 2
    assert "no such file" in capsys.readouterr().err
    PolicyLibrary([_entry(0.2, 0.03, 1.5, 0.66), _entry(0.8, 0.04, 2.1, 0.6)]).save(tmp_path / "l.json")
    assert main(["show", str(tmp_path / "l.json")]) == 0
    assert capsys.readouterr().out.startswith("PolicyLibrary(flat: 0.2, 0.8 m/s)")
    assert main(["show", str(tmp_path / "l.json"), "--speed", "0.5"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["step_height"] == pytest.approx(0.035)
    assert main(["show", str(tmp_path / "l.json"), "--speed", "0.9"]) == 2
    assert "covers 0.2 … 0.8 m/s" in capsys.readouterr().err
    # --terrain without --speed listed every context, the terrain ignored (a new user's finding)
    assert main(["show", str(tmp_path / "l.json"), "--terrain", "cobblestones"]) == 2
    assert "--terrain cobblestones picks the policy at --speed V; give --speed too" in capsys.readouterr().err
    assert main(["show", str(tmp_path / "l.json"), "--speed", "0.5", "--terrain", "flat"]) == 0
    assert json.loads(capsys.readouterr().out) == shown
    # follow: a bad profile or a speed the library does not cover is refused before any trot
    import hyq_cosim.trials.trial as trial
    monkeypatch.setattr(trial, "run_trial", lambda *a, **k: pytest.fail("trotted before the input was checked"))
    for profile, message in ((["x"], "give \\[\\(t, v\\), ...\\]"), (["0:0.5", "2:1.0"], "covers 0.2 … 0.8 m/s")):
        assert main(["follow", str(tmp_path / "l.json"), "--profile", *profile, "--duration", "4",
                     "--out", str(tmp_path / "cmd")]) == 2
        import re
        assert re.search(message, capsys.readouterr().err)


def test_a_reused_context_learned_with_another_budget_is_refused_even_when_the_new_call_gives_the_default(tmp_path):
    """Reuse compares every option the learning records, the ones left at their default included: a
    context learned with max_rollouts=20 must not stand in for a default build's (the review's case; the
    comparison of only the options given let it through)."""
    kw = dict(out=tmp_path / "lib.json", workers=1, progress=False, rollout=speed_bowl_rollout, groups=("gait",))
    build_library({"flat": [0.2]}, max_rollouts=20, **kw)
    with pytest.raises(ValueError, match=r"flat-0.2 holds a learning with other settings \(max_rollouts 20 there, "
                                         r"None now\)"):
        build_library({"flat": [0.2]}, **kw)


def test_bad_learning_options_are_refused_before_the_first_context_learns(tmp_path, monkeypatch):
    """An option name learn() does not take, or a clearance floor above the stones' baseline step height,
    would otherwise surface only at the context it breaks, after the learnings before it."""
    import hyq_cosim.tuning.library as lib
    monkeypatch.setattr(lib, "learn_context", lambda *a, **k: pytest.fail("learned before the options were checked"))
    kw = dict(out=tmp_path / "lib.json", workers=1, progress=False, rollout=speed_bowl_rollout)
    with pytest.raises(ValueError, match="learning option\\(s\\) max_rolouts unknown; learn\\(\\) takes .*max_rollouts"):
        build_library({"flat": [0.2]}, max_rolouts=40, **kw)
    with pytest.raises(ValueError, match="step_height lies below the admissible region's floor"):
        build_library({"flat": [0.2, 0.5], "cobblestones": [0.3]}, clearance_margin=0.09, **kw)
    from hyq_cosim.plants import load_plant
    with pytest.raises(ValueError, match="give them as data"):
        build_library({"flat": [0.2]}, plants=[load_plant("payload-5kg")], **kw)
    assert not (tmp_path / "lib-runs").exists()


def test_check_learns_with_the_librarys_own_seed_and_options(tmp_path):
    """The reference learning of a check is the library's learning at that context: its seed and options
    (here seed 3, 60 rollouts, the gait group), which come back from the library file's JSON."""
    kw = dict(workers=1, progress=False, rollout=speed_bowl_rollout)
    build_library({"flat": [0.2, 0.8]}, out=tmp_path / "lib.json", seed=3, groups=("gait",), max_rollouts=60, **kw)
    res = check_library(tmp_path / "lib.json", {"flat": [0.5]}, out=tmp_path / "check", **kw)
    config = json.loads((tmp_path / "check" / "flat-0.5" / "config.json").read_text())["config"]
    assert (config["seed"], config["groups"], config["max_rollouts"]) == (3, ["gait"], 60)
    assert res["seed"] == 3 and res["learn_options"] == {"groups": ["gait"], "max_rollouts": 60}


def test_smoke_a_library_of_two_co_simulated_learnings_and_its_check(tmp_path):
    """The default suite's run of the study's code path with the real co-simulation (the committed library,
    docs/library/, is the long run): two short flat learnings, the library between them, its check at
    0.35 m/s paired on the same terrain as the learning there. The check's CoT is the co-simulated one of
    the joined policy (simulated here once more, outside the library's runner)."""
    from hyq_cosim.cosim.run import simulate
    kw = dict(workers=1, progress=False, groups=("gait",), max_rollouts=10, rollout_duration=3.0,
              heldout_duration=3.0)
    lib = build_library({"flat": [0.2, 0.5]}, out=tmp_path / "lib.json", **kw)
    assert [e.provenance["scenario"] for e in lib.entries] == ["flat-0.2", "flat-0.5"]
    res = check_library(tmp_path / "lib.json", {"flat": [0.35]}, out=tmp_path / "check", workers=1, progress=False)
    (row,) = res["checks"]
    joined = lib.policy(0.35, "flat")
    again = simulate(context_scenario("flat", 0.35), params=joined, duration=3.0)
    assert row["library_cot"] == again.summary["cot_mech"] and row["library_statuses"] == ["ok"]
    assert row["library_speed_mps"] == again.summary["mean_speed_mps"]


def test_a_reused_context_of_another_scenario_is_refused(tmp_path):
    """The derived scenario's rule can change (the discarded phase above 0.8 m/s did): a context learned on
    another scenario than the one asked now must not be reused as if it were."""
    kw = dict(out=tmp_path / "lib.json", workers=1, progress=False, rollout=speed_bowl_rollout, groups=("gait",),
              max_rollouts=20)
    build_library({"flat": [0.35]}, **kw)
    path = tmp_path / "lib-runs" / "flat-0.35" / "config.json"
    record = json.loads(path.read_text())
    record["scenario"]["discard_time"] = 2.5
    path.write_text(json.dumps(record))
    with pytest.raises(ValueError, match=r"flat-0.35 holds a learning of another scenario \(discard_time differ"):
        build_library({"flat": [0.35]}, **kw)


def test_prepare_learning_takes_every_option_of_learn():
    """prepare_learning passes learn()'s options (its signature less where and how the run goes) to the
    checks; a new option of learn() that the checks do not take would break every planned learning."""
    import inspect
    from hyq_cosim.tuning.run import _RUN_ARGUMENTS, _checked_learning, learn
    options = [n for n in inspect.signature(learn).parameters if n not in _RUN_ARGUMENTS]
    checked = [n for n, p in inspect.signature(_checked_learning).parameters.items() if p.kind is p.KEYWORD_ONLY]
    assert options == checked


def falls_at_0_8_rollout(scenario, params, seed, policy_cost=math.inf, weights=None):
    """The bowl, but at 0.8 m/s a policy near the bowl's optimum (step height 6.2 cm) falls, the
    baseline (8 cm) does not: a learning that ends on the edge of a fall."""
    r = speed_bowl_rollout(scenario, params, seed, policy_cost, weights)
    if scenario.desired_speed == 0.8 and 0.05 < params[H] < 0.075:
        r.update(status="fell", cause="trunk below its height")
    return r


def test_a_context_whose_learned_policy_falls_is_left_out_and_said_so(tmp_path, capsys):
    """Measured on flat-1.25 (docs/library.md): a learning can end on a policy that falls on its own
    held-out terrain. Stored, the library would hand it out, and join its neighbours through it."""
    kw = dict(out=tmp_path / "lib.json", workers=1, progress=True, rollout=falls_at_0_8_rollout, groups=("gait",),
              max_rollouts=60)
    lib = build_library({"flat": [0.2, 0.8, 1.0]}, **kw)
    summary = json.loads((tmp_path / "lib-runs" / "flat-0.8" / "summary.json").read_text())
    assert summary["learned_failures"] == 1
    assert lib.speeds("flat") == [0.2, 1.0]
    assert lib.provenance["excluded"] == [{"terrain": "flat", "speed": 0.8, "run": str(tmp_path / "lib-runs" / "flat-0.8"),
                                           "falls": 1, "terrains": 1}]
    assert "flat-0.8 left out: its learned policy falls on 1 of its held-out terrains" in capsys.readouterr().err
    assert PolicyLibrary.load(tmp_path / "lib.json").provenance["excluded"][0]["speed"] == 0.8


def test_a_cobblestone_check_can_compare_on_further_terrains_with_a_standard_error(tmp_path):
    """On stones the learning's 5 held-out terrains carry ~8 points of noise: --evaluation-terrains N
    compares the library and the learning on N further common terrains (evaluate_on_terrains' seeds,
    apart from the learning's own), paired, with the standard error of the difference."""
    kw = dict(workers=1, progress=False, rollout=speed_bowl_rollout, groups=("gait",), max_rollouts=40)
    build_library({"cobblestones": [0.3, 0.5]}, out=tmp_path / "lib.json", **kw)
    res = check_library(tmp_path / "lib.json", {"cobblestones": [0.4]}, out=tmp_path / "check",
                        evaluation_terrains=4, workers=1, progress=False, rollout=speed_bowl_rollout)
    (row,) = res["checks"]
    ev = json.loads((tmp_path / "check" / "cobblestones-0.4" / "evaluation-7000000-4.json").read_text())
    summary = json.loads((tmp_path / "check" / "cobblestones-0.4" / "summary.json").read_text())
    assert row["terrain_seeds"] == ev["terrain_seeds"] == list(range(7_000_000, 7_000_004))
    assert not set(row["terrain_seeds"]) & set(summary["evaluation_terrain_seeds"])
    assert row["learned_cot"] == ev["learned_cot"] and row["terrains"] == "evaluation"
    assert row["cot_vs_learned_stderr"] == 0.0          # the bowl does not depend on the terrain
    assert "± 0.0" in (tmp_path / "check" / "check.md").read_text()
    with pytest.raises(ValueError, match="evaluation_terrains = -1"):
        check_library(tmp_path / "lib.json", {"cobblestones": [0.4]}, out=tmp_path / "c2", evaluation_terrains=-1,
                      rollout=speed_bowl_rollout, progress=False)


def test_the_committed_library_rebuilds_from_its_committed_learnings_without_learning_again(tmp_path):
    """docs/library/library-runs is what `library build` made: the default build over a copy of it reuses
    every learning (none runs again) and gives the committed library's policies. The directory lacked
    the run marker a build leaves, so a build there was refused as holding foreign files."""
    import shutil
    from pathlib import Path
    docs = Path(__file__).resolve().parents[1] / "docs" / "library"
    shutil.copytree(docs / "library-runs", tmp_path / "library-runs")

    def no_rollout(*args, **kwargs):
        raise AssertionError("a committed learning ran again")
    rebuilt = build_library(out=tmp_path / "library.json", progress=False, rollout=no_rollout)
    committed = PolicyLibrary.load(docs / "library.json")
    assert [(e.terrain, e.speed) for e in rebuilt.entries] == [(e.terrain, e.speed) for e in committed.entries]
    for a, b in zip(rebuilt.entries, committed.entries):
        assert np.array_equal(a.params, b.params), (a.terrain, a.speed)


@pytest.mark.parametrize("where, kind", [("library-runs", "library"), ("check", "library-check"),
                                         ("mission", "mission")])
def test_every_committed_library_output_can_be_resumed_by_its_own_command(where, kind):
    """library build, library check and simulate --compare resume in their directory: the committed ones
    must carry the run marker those commands leave (they were copied without it, and each command refused
    its own committed output as a directory of foreign files)."""
    from pathlib import Path
    from hyq_cosim.rundir import check_claimable
    check_claimable(Path(__file__).resolve().parents[1] / "docs" / "library" / where, kind)


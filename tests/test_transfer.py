"""The transfer report (issue 22, item 3), its margins, and learning against a set of plants (item 4)."""
import json
import math

import numpy as np
import pytest

from hyq_cosim.cosim.master import Recorder
from hyq_cosim.cosim.metrics import MIN_SWING_S, run_metrics
from hyq_cosim.multibody.model import SNAPSHOT_LAYOUT

DT = 1e-3
RADIUS = 0.02
LIMIT = np.full(12, 150.0)
SUPPLY = np.full(12, 16e6)


def _set(rec: Recorder, field: str, values) -> None:
    offset, shape = SNAPSHOT_LAYOUT[field]
    n = int(np.prod(shape)) if shape else 1
    rec.robot[:rec.size, offset:offset + n] = np.asarray(values).reshape(rec.size, n)


def _recording_with_known_margins():
    """4 s: foot 0 makes three swings of 0.2 s (peak clearance 6, 5 and 4 cm, the last over a 1 cm step of
    the ground at x > 1 m), a 10 ms chatter hop of 1 mm and a last swing cut off by the end of the recording (1 mm
    so far); the other feet stay down. Joint 7's |torque| peaks at 120 N m (0.8 of the limit), joint 2's
    chamber B at 19.2 MPa (1.2 of the supply)."""
    n = 4000
    rec = Recorder(n)
    rec.size = n
    t = np.arange(n) * DT
    _set(rec, "time", t)
    feet = np.zeros((n, 4, 3))
    feet[:, :, 2] = RADIUS                          # on flat ground: the sphere touches z = 0
    contact = np.ones((n, 4))
    x = np.linspace(0.0, 2.0, n)                    # foot 0 walks forward over the step at x = 1 m
    feet[:, 0, 0] = x
    ground = lambda px, py: np.where(np.asarray(px) > 1.0, 0.01, 0.0)   # noqa: E731  (arrays: metrics.min_swing_clearance)
    for start, peak in ((500, 0.06), (1500, 0.05), (2500, 0.04), (3000, 0.001), (3900, 0.001)):
        length = 200 if start != 3000 else 10
        if start == 3900:
            length = n - start                       # still in the air at the end: incomplete
        k = np.arange(length)
        base = ground(x[start:start + length], 0.0)
        shape = np.sin(np.pi * (k + 0.5) / length) if start != 3900 else k / length
        feet[start:start + length, 0, 2] = RADIUS + base + peak * shape
        contact[start:start + length, 0] = 0.0
    _set(rec, "foot_positions_world", feet)
    _set(rec, "in_contact", contact)
    tau = np.zeros((n, 12))
    tau[:, 7] = 120.0 * np.sin(2 * np.pi * t)
    _set(rec, "joint_torques", tau)
    _set(rec, "q", np.zeros((n, 18)))
    rec.actuator[:n, Recorder.ACTUATOR_SIGNALS.index("p_A")] = 8e6
    p_B = np.full((n, 12), 8e6)
    p_B[2000, 2] = 19.2e6
    rec.actuator[:n, Recorder.ACTUATOR_SIGNALS.index("p_B")] = p_B
    rec.actuator[:n, Recorder.ACTUATOR_SIGNALS.index("hydraulic_power")] = 1.0
    return rec, ground


def _metrics(rec, ground, supply=SUPPLY):
    return run_metrics(rec, 80.0, 0.5, 0.1, np.full(12, -3.0), np.full(12, 3.0), LIMIT, 1.0, DT, 9.81,
                       foot_radius=RADIUS, ground_height=ground, supply_pressure=supply)


def test_margins_of_a_recording_with_known_answers():
    """The three margins against a constructed recording whose answers are known by construction.

    Catches: clearance measured from the foot centre (radius not subtracted: +2 cm), over z = 0 instead of
    the ground under the foot (the 4 cm swing over the 1 cm step would read 5 cm), the touch-down chatter or
    the unfinished last swing counted as a swing (1 mm), the maximum instead of the minimum over swings; the
    torque ratio of the commanded instead of the applied torque (tau_ref is zero here); the pressure ratio
    against the wrong joint's supply or in absolute pascals."""
    rec, ground = _recording_with_known_margins()
    m = _metrics(rec, ground)
    # the 4 cm swing's peak sample: sin(pi (k + 0.5) / 200) at k = 99, 100 is cos(pi / 400)
    assert m["min_swing_clearance_m"] == pytest.approx(0.04 * math.cos(math.pi / 400), abs=1e-12)
    assert m["peak_torque_ratio"] == pytest.approx(0.8, abs=1e-6)
    assert m["peak_pressure_ratio"] == pytest.approx(1.2, rel=1e-12)
    supply = SUPPLY.copy()
    supply[2] = 24e6                                 # joint 2's own supply sets its margin: 0.8, joint 0's 0.5
    assert _metrics(rec, ground, supply)["peak_pressure_ratio"] == pytest.approx(0.8, rel=1e-12)
    assert 0.01 < MIN_SWING_S < 0.2


def test_margins_are_nan_without_what_they_need():
    """No supply (ideal torque sources) and no ground: NaN, never a made-up 0 (a 0 clearance would read as
    a foot dragging)."""
    rec, ground = _recording_with_known_margins()
    m = run_metrics(rec, 80.0, 0.5, 0.1, np.full(12, -3.0), np.full(12, 3.0), LIMIT, 1.0, DT, 9.81)
    assert math.isnan(m["min_swing_clearance_m"]) and math.isnan(m["peak_pressure_ratio"])
    assert m["peak_torque_ratio"] == pytest.approx(0.8, abs=1e-6)


# ---- the transfer report, with an analytic rollout (the bookkeeping, in milliseconds) ----------------
from controllers.rcf import Params  # noqa: E402
from hyq_cosim.commands.transfer import main as transfer_main  # noqa: E402
from hyq_cosim.cosim.scenario import load_scenario, write_params  # noqa: E402
from hyq_cosim.rundir import read_jsonl  # noqa: E402
from hyq_cosim.studies.transfer import TRANSFER_TERRAIN_SEEDS, transfer  # noqa: E402
from hyq_cosim.tuning.run import learn  # noqa: E402

PAYLOAD_COST = 0.05          # the analytic policy's CoT grows 5 % per kg of payload
CALLS = []


def analytic_rollout(scenario, params, seed, policy_cost, metrics=(), plant=None):
    """CoT 0.3 for the baseline's step frequency, 0.2 for the policy's, the policy's scaled by the plant's
    payload and by a per-terrain factor; the policy falls on the payload-5kg plant on the first terrain."""
    name = "nominal" if plant is None else plant.name
    CALLS.append((name, seed))
    policy = Params(np.asarray(params)).step_frequency != Params(scenario.baseline).step_frequency
    terrain = 1.0 + 0.01 * (seed % 7)
    payload = 0.0 if plant is None else plant.get("robot.payload_mass")
    cot = (0.2 if policy else 0.3) * terrain * ((1 + PAYLOAD_COST * payload) if policy else 1.0)
    fell = policy and name == "payload-5kg" and seed == TRANSFER_TERRAIN_SEEDS
    return {"status": "fell" if fell else "ok", "cause": "", "cost": 100 * cot, "terms": {}, "seed": int(seed),
            "sim_time_s": 1.0, "wall_s": 0.0, "cot_mech": cot, "cot_hydraulic": math.nan, "mean_speed_mps": 0.5,
            **{k: {"min_swing_clearance_m": 0.05 - 0.01 * policy, "peak_torque_ratio": 0.5 + 0.1 * terrain,
                   "peak_pressure_ratio": 0.9}.get(k, math.nan) for k in metrics}}


class Interrupted(KeyboardInterrupt):
    pass


def interrupted_rollout(scenario, params, seed, policy_cost, metrics=(), plant=None):
    """The analytic rollout, interrupted (as Ctrl-C would) at its fourth call."""
    if len(CALLS) == 3:
        raise Interrupted
    return analytic_rollout(scenario, params, seed, policy_cost, metrics, plant)


@pytest.fixture
def policy_file(tmp_path):
    params = load_scenario("cobblestones-0.5").baseline.copy()
    p = Params(params)
    p.step_frequency = 1.9
    path = tmp_path / "policy.toml"
    write_params(path, params)
    return path


def _analytic_transfer(policy, out, rollout=analytic_rollout, terrains=2):
    CALLS.clear()
    return transfer(policy, scenario="cobblestones-0.5", plants=["nominal", "payload-5kg"], terrains=terrains,
                    workers=1, out=out, progress=False, rollout=rollout)


def test_transfer_json_against_the_runs_it_made(tmp_path, policy_file):
    """Every field of transfer.json recomputed from results.jsonl, the gains against the analytic answer.

    Catches: a gain kept on nominal that is not exactly 1 (a second nominal evaluation, a reference taken
    from another plant); unpaired terrains (baseline and policy, or two plants, on different seeds); a fall
    not counted, or counted for the baseline; margins taken from the baseline or averaged."""
    res = _analytic_transfer(policy_file, tmp_path / "t")
    data = json.loads((tmp_path / "t" / "transfer.json").read_text())
    assert data == json.loads(json.dumps(res.data))
    seeds = [TRANSFER_TERRAIN_SEEDS, TRANSFER_TERRAIN_SEEDS + 1]
    assert data["terrain_seeds"] == seeds
    rows = read_jsonl(tmp_path / "t" / "results.jsonl")
    assert len(rows) == 2 * 2 * 2 and len(CALLS) == 8
    for plant in ("nominal", "payload-5kg"):         # paired: the same seeds for each plant and policy
        for kind in ("baseline", "policy"):
            assert sorted(r["seed"] for r in rows if r["plant"] == plant and r["policy"] == kind) == seeds
    nominal, payload = data["plants"]["nominal"], data["plants"]["payload-5kg"]
    assert nominal["gain_kept"] == 1.0
    terrain = np.array([1.0 + 0.01 * (s % 7) for s in seeds])
    assert nominal["gain"] == pytest.approx(1 - 0.2 / 0.3, rel=1e-12)
    assert payload["gain"] == pytest.approx(1 - 0.25 / 0.3, rel=1e-12)
    assert payload["gain_kept"] == pytest.approx((1 - 0.25 / 0.3) / (1 - 0.2 / 0.3), rel=1e-12)
    assert payload["cot_policy"] == pytest.approx(np.mean(0.25 * terrain), rel=1e-12)
    assert payload["failures"] == 1 and payload["baseline_failures"] == 0 and nominal["failures"] == 0
    assert data["total_failures"] == 1 and data["worst_plant"] == "payload-5kg"
    assert payload["margins"] == {"min_swing_clearance_m": pytest.approx(0.04),
                                  "peak_torque_ratio": pytest.approx(0.5 + 0.1 * terrain.max()),
                                  "peak_pressure_ratio": pytest.approx(0.9)}
    assert payload["baseline_margins"]["min_swing_clearance_m"] == pytest.approx(0.05)
    md = (tmp_path / "t" / "transfer.md").read_text()
    assert "| payload-5kg |" in md and "Wall time:" in md and "![transfer.png](transfer.png)" in md
    assert (tmp_path / "t" / "transfer.png").stat().st_size > 1000


def test_an_interrupted_transfer_resumes_with_only_what_is_missing(tmp_path, policy_file):
    """Interrupted after three rollouts, the same call runs the other five, never one twice, and writes what
    the uninterrupted transfer writes. Catches results kept only in memory (all lost, all rerun), a torn
    or duplicated line, a resume that silently mixes another policy's results in."""
    with pytest.raises(Interrupted):
        _analytic_transfer(policy_file, tmp_path / "t", rollout=interrupted_rollout)
    assert len(read_jsonl(tmp_path / "t" / "results.jsonl")) == 3
    resumed = _analytic_transfer(policy_file, tmp_path / "t")
    assert len(CALLS) == 5
    rows = read_jsonl(tmp_path / "t" / "results.jsonl")
    assert len(rows) == 8 and len({r["key"] for r in rows}) == 8
    whole = _analytic_transfer(policy_file, tmp_path / "whole")
    drop = ("wall_s", "rollouts_resumed", "command")
    assert {k: v for k, v in resumed.data.items() if k not in drop} == \
        {k: v for k, v in whole.data.items() if k not in drop}
    assert resumed.data["rollouts_resumed"] == 3
    sessions = read_jsonl(tmp_path / "t" / "sessions.jsonl")      # the wall time counts both sessions
    assert [r["rollouts_run"] for r in sessions] == [3, 5]
    assert resumed.data["wall_s"] == sum(r["wall_s"] for r in sessions)
    other = tmp_path / "other.toml"
    params = load_scenario("cobblestones-0.5").baseline.copy()
    Params(params).step_frequency = 2.1
    write_params(other, params)
    with pytest.raises(ValueError, match="another definition"):
        _analytic_transfer(other, tmp_path / "t")


def worse_than_baseline_rollout(scenario, params, seed, policy_cost, metrics=(), plant=None):
    """The analytic rollout with the policy's CoT 0.35 / 0.2 times its own: 5 % worse than the baseline on
    nominal (gain -1/6), and worse still with the payload."""
    r = analytic_rollout(scenario, params, seed, policy_cost, metrics, plant)
    if Params(np.asarray(params)).step_frequency != Params(scenario.baseline).step_frequency:
        r = {**r, "cot_mech": r["cot_mech"] * 0.35 / 0.2, "cost": r["cost"] * 0.35 / 0.2}
    return r


def test_a_policy_without_a_nominal_gain_keeps_nothing_and_the_worst_plant_is_the_lowest_gain(tmp_path, policy_file):
    """Nominal gain below zero: every ``gain_kept`` is null (a ratio of two losses would read as a gain
    kept), ``gain_reference`` is null, and ``worst_plant`` is still the plant with the lowest gain.
    Catches a worst plant chosen among all-null gains kept, which names the first plant (nominal) whatever
    the other plants do."""
    _analytic_transfer(policy_file, tmp_path / "t", rollout=worse_than_baseline_rollout)
    data = json.loads((tmp_path / "t" / "transfer.json").read_text())
    nominal, payload = data["plants"]["nominal"], data["plants"]["payload-5kg"]
    assert nominal["gain"] == pytest.approx(1 - 0.35 / 0.3, rel=1e-12)
    assert payload["gain"] == pytest.approx(1 - 0.35 * 1.25 / 0.3, rel=1e-12)
    assert data["gain_reference"] is None
    assert nominal["gain_kept"] is None and payload["gain_kept"] is None
    assert data["worst_plant"] == "payload-5kg"


def cheap_fall_rollout(scenario, params, seed, policy_cost, metrics=(), plant=None):
    """The analytic rollout with the policy's CoT halved on payload-5kg, where it still falls on the first
    terrain: the fallen plant shows the highest gain (a fall after the acceleration phase has a CoT)."""
    r = analytic_rollout(scenario, params, seed, policy_cost, metrics, plant)
    if plant is not None and plant.name == "payload-5kg" and \
            Params(np.asarray(params)).step_frequency != Params(scenario.baseline).step_frequency:
        r = {**r, "cot_mech": r["cot_mech"] * 0.5 / 1.25, "cost": r["cost"] * 0.5 / 1.25}
    return r


def test_a_plant_the_policy_falls_on_is_the_worst_plant_whatever_its_gain(tmp_path, policy_file):
    """A fall is worse than any gain: ``worst_plant`` is a plant the policy fell on, even when that plant's
    mean CoT (over runs cut short by the fall) shows the best gain. Catches the worst plant chosen by gain
    alone, which named nominal here (the robust flat-0.5 learning without ground-soft fell there once and
    its report named sensor-noise, +16 %, the worst plant)."""
    _analytic_transfer(policy_file, tmp_path / "t", rollout=cheap_fall_rollout)
    data = json.loads((tmp_path / "t" / "transfer.json").read_text())
    nominal, payload = data["plants"]["nominal"], data["plants"]["payload-5kg"]
    assert payload["failures"] == 1 and nominal["failures"] == 0
    assert payload["gain"] > nominal["gain"] > 0
    assert data["worst_plant"] == "payload-5kg"


def test_on_flat_ground_a_plant_that_draws_from_the_seed_runs_on_every_terrain_seed(tmp_path):
    """flat-0.5 on nominal and floor-1cm with 3 terrains: nominal (nothing drawn) runs once per policy on
    the scenario's own seed (exact), floor-1cm (random plates from the run's seed) on the 3 transfer seeds,
    paired between baseline and policy, and its CoTs are the means over them. Catches a flat scenario
    taken as "one run is exact" for every plant, so a floor-1cm or sensor-noise gain is one random draw
    and ``--terrains`` is silently ignored."""
    params = load_scenario("flat-0.5").baseline.copy()
    Params(params).step_frequency = Params(params).step_frequency + 0.2
    policy = tmp_path / "flat-policy.toml"
    write_params(policy, params)
    CALLS.clear()
    res = transfer(policy, scenario="flat-0.5", plants=["nominal", "floor-1cm"], terrains=3, workers=1,
                   out=tmp_path / "t", progress=False, rollout=analytic_rollout)
    seeds = [TRANSFER_TERRAIN_SEEDS + k for k in range(3)]
    flat_seed = load_scenario("flat-0.5").model.terrain.seed
    assert sorted(CALLS) == sorted([("nominal", flat_seed)] * 2 + [("floor-1cm", s) for s in seeds] * 2)
    floor = res.data["plants"]["floor-1cm"]
    assert [t["seed"] for t in floor["per_terrain"]] == seeds
    assert [t["seed"] for t in res.data["plants"]["nominal"]["per_terrain"]] == [flat_seed]
    terrain = np.array([1.0 + 0.01 * (s % 7) for s in seeds])
    assert floor["cot_policy"] == pytest.approx(np.mean(0.2 * terrain), rel=1e-12)
    assert res.data["terrain_seeds"] == seeds
    assert "every other plant runs once" in res.report.read_text()


def test_a_perturbing_plant_named_nominal_is_refused_before_anything_runs(tmp_path, policy_file):
    """A plant file ``nominal.toml`` with a payload: refused, naming what it sets, and nothing written.
    Catches it running beside the real nominal plant under the same label, the two plants' rollouts
    overwriting each other and the gain's reference silently taken from a perturbed robot."""
    perturbed = tmp_path / "nominal.toml"
    perturbed.write_text("[robot]\npayload_mass = 5.0\n")
    CALLS.clear()
    with pytest.raises(ValueError, match=r"plant 'nominal' sets robot\.payload_mass: the name 'nominal' is the "
                                         r"gain's reference"):
        transfer(policy_file, scenario="cobblestones-0.5", plants=[str(perturbed), "payload-5kg"], terrains=2,
                 workers=1, out=tmp_path / "t", progress=False, rollout=analytic_rollout)
    assert CALLS == [] and not (tmp_path / "t").exists()


def _built_robot(robot) -> np.ndarray:
    """Every mass, CoM, inertia and foot offset of a robot description, as one vector."""
    parts = [[robot.trunk.inertial.mass], robot.trunk.inertial.com, robot.trunk.inertial.inertia.ravel()]
    for leg in robot.legs:
        parts.append(leg.foot_offset)
        for link in leg.links:
            parts += [[link.inertial.mass], link.inertial.com, link.inertial.inertia.ravel()]
    return np.concatenate([np.asarray(p, float).ravel() for p in parts])


def test_every_sensitivity_end_of_a_robot_or_ground_key_changes_what_the_run_builds():
    """Each robot.* end of the sweep changes the simulated robot's masses, CoMs, inertias or feet, each
    ground.* end the contact law or the floor. Catches sweep rows that change nothing (a payload's position
    with no payload, the plates' size on an even floor): zero-cost rows read as "this mismatch does not
    matter", and 2 x terrains wasted rollouts each."""
    from hyq_cosim.robot.description import load_hyq
    from hyq_cosim.multibody.config import ModelConfig
    from hyq_cosim.plants.apply import plant_model_config, plant_robot, plant_terrain
    from hyq_cosim.studies.transfer import _sweep_plants
    nominal_robot, config = _built_robot(load_hyq()), ModelConfig()
    checked = 0
    for label, key, _, plant in _sweep_plants():
        if key.startswith("robot."):
            assert not np.array_equal(_built_robot(plant_robot(plant)), nominal_robot), label
        elif key.startswith("ground."):
            assert plant_model_config(plant, config) is not config or plant_terrain(plant, config) is not None, label
        else:
            continue
        checked += 1
    assert checked >= 2 * 9 + 3 + 3 + 1      # robot masses, CoM, scales, leg, payload mass; contact; floor


@pytest.mark.parametrize("args, message", [
    (["--plants", "nominal", "no-such-plant"], "no-such-plant"),
    (["--terrains", "0"], "terrains = 0"),
    (["--policy-missing"], "no such run directory or params file"),
])
def test_the_command_refuses_bad_input_before_anything_runs(tmp_path, policy_file, capsys, args, message):
    """Exit 2 with a message naming what is wrong, and no output directory made (nothing ran)."""
    out = tmp_path / "out"
    policy = str(tmp_path / "missing-run") if args == ["--policy-missing"] else str(policy_file)
    extra = [] if args == ["--policy-missing"] else args
    code = transfer_main(["--policy", policy, "--scenario", "cobblestones-0.5", *extra, "--out", str(out), "--quiet"])
    assert code == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


# ---- robust learning ----------------------------------------------------------------------------
def test_learning_on_plants_records_each_rollouts_plants_and_seeds(tmp_path):
    """learn(plants=...): every logged rollout carries one record per plant on the rollout's own terrain
    seed (common random numbers), its cost the plants' mean, and the summary names the plants. Catches a
    plant per rollout instead of the set, terrains that differ between the plants of one candidate, and a
    learner that sees a plant's cost instead of the mean."""
    CALLS.clear()
    run = learn("cobblestones-0.5", groups=("gait",), workers=1, max_rollouts=1, out=tmp_path / "r",
                progress=False, rollout=analytic_rollout, plants=["nominal", "payload-5kg"])
    assert run.summary["plants"] == ["nominal", "payload-5kg"]
    rows = read_jsonl(tmp_path / "r" / "rollouts.jsonl")
    assert rows and all([p["plant"] for p in r["plants"]] == ["nominal", "payload-5kg"] for r in rows)
    assert all(p["seed"] == r["seed"] for r in rows for p in r["plants"])
    for r in rows:
        assert r["cost"] == pytest.approx(np.mean([p["cost"] for p in r["plants"]]), rel=1e-12)
    config = json.loads((tmp_path / "r" / "config.json").read_text())["config"]
    assert [p["name"] for p in config["plants"]] == ["nominal", "payload-5kg"]


def test_learning_on_plants_rejects_a_policy_that_falls_on_any_plant_by_default():
    """The fall guard's auto setting: on with plants (a fall on robot-like is a fall) even on flat ground,
    off without plants on flat ground (today's learning), off for CMA-ES (it cannot revert)."""
    from hyq_cosim.tuning.run import LearnConfig
    plant = ({"name": "robot-like"},)
    assert LearnConfig(plants=plant).resolved(stochastic=False).reject_falls is True
    assert LearnConfig().resolved(stochastic=False).reject_falls is False
    assert LearnConfig(algorithm="cma-es", plants=plant).resolved(stochastic=False).reject_falls is False


def test_learning_on_the_nominal_plant_alone_is_todays_learning(tmp_path):
    """plants=["nominal"] learns exactly what the default learns (the same costs, seeds and policy): the
    wrapper adds the per-plant record and nothing else. Catches a wrapper that reorders jobs, reseeds the
    terrain or perturbs the cost."""
    # the same algorithm both ways: "auto" learns a plant set with PI² (its fall guard), stones alone with CMA-ES
    kw = dict(algorithm="pi2", groups=("gait",), workers=1, max_rollouts=12, progress=False, rollout=analytic_rollout)
    plain = learn("cobblestones-0.5", out=tmp_path / "plain", **kw)
    nominal = learn("cobblestones-0.5", out=tmp_path / "nominal", plants=["nominal"], **kw)
    a, b = (read_jsonl(tmp_path / d / "rollouts.jsonl") for d in ("plain", "nominal"))
    assert [(r["seed"], r["cost"], r["params"]) for r in a] == [(r["seed"], r["cost"], r["params"]) for r in b]
    assert plain.summary["learned_params"] == nominal.summary["learned_params"]


def test_learn_command_takes_plants_and_refuses_them_with_resume(tmp_path, capsys):
    from hyq_cosim.commands.learn import main as learn_main, parse_args
    assert parse_args(["--plants", "nominal", "payload-5kg"]).plants == ["nominal", "payload-5kg"]
    assert learn_main(["--resume", str(tmp_path), "--plants", "nominal"]) == 2
    assert "--plants" in capsys.readouterr().err
    assert learn_main(["--plants", "no-such-plant", "--out", str(tmp_path / "x"), "--quiet"]) == 2
    assert "no-such-plant" in capsys.readouterr().err


# ---- a short co-simulated transfer ---------------------------------------------------------------
FLAT_POLICY = "docs/study/learn/learn_flat-0.5_pi2_gait+impedance+trunk_baseline_s1"


def test_a_short_cosimulated_transfer_reports_the_runs_it_made(tmp_path):
    """The committed flat-0.5 policy and its baseline, 2.5 s, on nominal and supply-14mpa: transfer.json's
    numbers are the rollouts' own, the nominal gain is summary-style 1 - CoT ratio and kept exactly, and
    the pressure margin is taken against the plant's 14 MPa supply (not the model's 16 MPa).

    Catches: the report reading another run's values, the supply of the model instead of the plant's, the
    learner's scenario lost (the policy run on another scenario), a plant that is not passed to the run."""
    from pathlib import Path
    policy = Path(__file__).resolve().parents[1] / FLAT_POLICY
    res = transfer(policy, plants=["supply-14mpa"], duration=2.5, workers=1, out=tmp_path / "t", progress=False)
    rows = {(r["plant"], r["policy"]): r for r in read_jsonl(tmp_path / "t" / "results.jsonl")}
    assert len(rows) == 4 and all(r["status"] == "ok" for r in rows.values())
    assert res.data["scenario"] == "flat-0.5" and res.data["terrain_seeds"] == [0]
    for name in ("nominal", "supply-14mpa"):
        p, b, s = res.data["plants"][name], rows[(name, "baseline")], rows[(name, "policy")]
        assert p["cot_baseline"] == b["cot_mech"] and p["cot_policy"] == s["cot_mech"]
        assert p["gain"] == 1 - s["cot_mech"] / b["cot_mech"] and p["speed"] == s["mean_speed_mps"]
        assert 0.01 < p["margins"]["min_swing_clearance_m"] < 0.15
        assert 0 < p["margins"]["peak_torque_ratio"] == s["peak_torque_ratio"] <= 1.5
    assert res.data["plants"]["nominal"]["gain_kept"] == 1.0
    supply = {"nominal": 16e6, "supply-14mpa": 14e6}
    for (name, _), r in rows.items():
        assert r["peak_pressure_ratio"] == pytest.approx(r["max_chamber_pressure_Pa"] / supply[name], rel=1e-12)
    # the plant reached the run: another supply, other pressures
    peak = {name: rows[(name, "policy")]["max_chamber_pressure_Pa"] for name in supply}
    assert peak["supply-14mpa"] != peak["nominal"]


def test_the_sensitivity_sweep_ranks_the_parameter_that_costs_the_most_gain_first(tmp_path, policy_file):
    """--sensitivity: every plant parameter at each end of its range, the rest nominal; in the analytic model
    only the payload costs gain (5 % CoT per kg), so its 40 kg end comes first with the analytic cost and
    every other end costs nothing. Catches a sweep that perturbs several keys at once, ranks by gain
    instead of its loss, or mixes the sweep's plants into the per-plant table."""
    from hyq_cosim.plants import parameters
    CALLS.clear()
    res = transfer(policy_file, scenario="cobblestones-0.5", plants=["nominal"], terrains=1, sensitivity=True,
                   workers=1, out=tmp_path / "s", progress=False, rollout=analytic_rollout)
    rows = res.data["sensitivity"]
    from hyq_cosim.studies.transfer import _INERT_ALONE, is_per_joint   # inert keys: their own test
    ends = sum(sum(v != spec["nominal"] for v in spec["range"]) for key, spec in parameters().items()
               if key not in _INERT_ALONE and not is_per_joint(key))
    assert len(rows) == ends and len(CALLS) == 2 * (ends + 1)
    top = rows[0]
    assert (top["parameter"], top["value"]) == ("robot.payload_mass", parameters()["robot.payload_mass"]["range"][1])
    nominal_gain = 1 - 0.2 / 0.3
    assert top["gain_cost"] == pytest.approx(nominal_gain - (1 - 0.2 * (1 + PAYLOAD_COST * top["value"]) / 0.3),
                                             rel=1e-12)
    assert all(r["gain_cost"] == 0 for r in rows[1:])
    assert list(res.data["plants"]) == ["nominal"]
    assert (tmp_path / "s" / "sensitivity.png").is_file() and "## Sensitivity" in res.report.read_text()


def test_python_m_hyq_cosim_transfer_is_the_command_and_hyq_cosim_transfer_the_function(tmp_path):
    """The entry point runs the command (exit 2 on a missing policy, nothing written); the package's
    ``transfer`` name stays the library function, not the entry-point module that shares its name."""
    import subprocess
    import sys

    import hyq_cosim
    assert hyq_cosim.transfer is transfer
    proc = subprocess.run([sys.executable, "-m", "hyq_cosim.transfer", "--policy", str(tmp_path / "none"),
                           "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=300,
                          cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "no such run directory or params file" in proc.stderr and not (tmp_path / "out").exists()


def test_importing_a_commands_module_keeps_the_packages_function_of_that_name():
    """After ``import hyq_cosim.transfer`` (the command's module, as a script, a test collector or a
    documentation tool may do), ``hyq_cosim.transfer`` is still the library function; likewise simulate,
    learn and trial. Catches the import system replacing the package's attribute by the submodule, so
    that a later ``hyq_cosim.transfer(...)`` raises "'module' object is not callable". A fresh
    interpreter: this test session's own imports cannot hide or cause it."""
    import subprocess
    import sys
    code = ("import types, sys, hyq_cosim\n"
            "import hyq_cosim.transfer, hyq_cosim.simulate, hyq_cosim.learn, hyq_cosim.trial\n"
            "for name in ('transfer', 'simulate', 'learn', 'trial'):\n"
            "    assert isinstance(getattr(hyq_cosim, name), types.FunctionType), (name, getattr(hyq_cosim, name))\n"
            "    assert isinstance(sys.modules['hyq_cosim.' + name], types.ModuleType), name\n"
            "print('ok')\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr


@pytest.mark.slow
def test_the_learn_command_on_plants_cosimulated(tmp_path, capsys):
    """``learn --plants nominal robot-like`` through the co-simulation (two updates of 3 s rollouts, ~40 s on
    2 cores): every logged rollout ran on both plants on one terrain seed, and the plant changed the run
    (robot-like's CoT differs from nominal's for the same candidate). Catches plants that reach the log but
    not the simulation."""
    from hyq_cosim.commands.learn import main as learn_main
    out = tmp_path / "robust"
    assert learn_main(["--scenario", "flat-0.5", "--max-rollouts", "12", "--rollout-duration", "3", "--heldout-duration", "3",
                       "--workers", "2",
                       "--quiet", "--plants", "nominal", "robot-like", "--out", str(out)]) == 0
    rows = read_jsonl(out / "rollouts.jsonl")
    assert len(rows) >= 12
    for r in rows:
        nominal, robot_like = r["plants"]
        assert (nominal["plant"], robot_like["plant"]) == ("nominal", "robot-like")
        assert nominal["seed"] == robot_like["seed"] == r["seed"]
        assert nominal["cot_mech"] != robot_like["cot_mech"]
    assert json.loads((out / "summary.json").read_text())["plants"] == ["nominal", "robot-like"]


def test_a_run_directorys_own_terrains_and_scenario_are_refused(tmp_path):
    """Before anything runs: terrain seeds inside the learning's own range (exploration, validation,
    held-out: the policy has seen them), a --scenario other than the one the run learned on, and a
    directory that is no learning run. Catches a transfer that silently evaluates on training terrains."""
    from pathlib import Path
    run = (Path(__file__).resolve().parents[1] / "docs/study/learn"
           / "learn_cobblestones-0.5_pi2_gait+impedance+trunk_baseline_s1")
    with pytest.raises(ValueError, match="overlap the learning's own"):
        transfer(run, plants=["nominal"], first_seed=1_000_003 + 900_000, out=tmp_path / "a", progress=False)
    with pytest.raises(ValueError, match="was learned on 'cobblestones-0.5'"):
        transfer(run, scenario="flat-0.5", plants=["nominal"], out=tmp_path / "b", progress=False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="without config.json"):
        transfer(tmp_path / "empty", plants=["nominal"], out=tmp_path / "c", progress=False)
    assert not any((tmp_path / d).exists() for d in "abc")

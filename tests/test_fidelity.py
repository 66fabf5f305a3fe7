"""python -m hyq_cosim.fidelity: the ladder's rungs, the full rung against simulate, the lag rung against the
analytic first-order response and the measured bandwidth, the hydraulic-energy cost term, the report."""
import json
import math
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from cost_helpers import signals
from actuators.sets import ActuatorSet, available_sets, derive_set, load_set_spec
from learning.cost import CostWeights, rollout_cost
from hyq_cosim.cosim.master import joint_infos
from hyq_cosim.cosim.scenario import SCENARIO_DIR
from hyq_cosim.robot.description import HOME_POSE, load_hyq
from hyq_cosim.studies.fidelity import (LADDER_FILE, METRICS, TRANSFER_SETS, lag_of_bandwidth, load_ladder,
                                        measure_bandwidths, set_lags)
from hyq_cosim.studies.jobs import SUMMARY_KEYS

JOINTS = joint_infos(load_hyq())
NO_DISCARD = CostWeights(discard_time=0.0)
HYDRAULIC_ENERGY = CostWeights(discard_time=0.0, energy="hydraulic")


# ---- the hydraulic-energy cost term -------------------------------------------------------------------------
def test_hydraulic_energy_term_against_a_hand_computed_value():
    n = 50
    om, tq = np.zeros((n, 12)), np.zeros((n, 12))
    om[:, 0], tq[:, 0] = 2.0, 10.0                   # 20 W mechanical: 40 J/m, below the 70 J/m band
    power = np.zeros((n, 12))
    power[:, 0], power[:, 5] = 80.0, -10.0           # 70 W from the supply (one chamber pushes 10 W back)
    power[:, 7] = 20.0                               # + 20 W = 90 W / 0.5 m/s = 180 J/m
    sig = signals(n, joint_velocities=om, joint_torques=tq, hydraulic_power=power)
    assert rollout_cost(sig, NO_DISCARD).r_e == 0.0                                   # mechanical: in the band
    assert rollout_cost(sig, HYDRAULIC_ENERGY).r_e == pytest.approx(n * 1e-4 * 180.0, rel=1e-12)
    power[:, 7] = 0.0                                # 70 W / 0.5 = 140 J/m: counted in full
    assert rollout_cost(sig, HYDRAULIC_ENERGY).r_e == pytest.approx(n * 1e-4 * 140.0, rel=1e-12)
    power[:, 0] = 40.0                               # 30 W -> 60 J/m: inside the dead band, in J/m like r_e
    assert rollout_cost(sig, HYDRAULIC_ENERGY).r_e == 0.0
    # every other term is the mechanical cost's
    a, b = rollout_cost(sig, NO_DISCARD).as_dict(), rollout_cost(sig, HYDRAULIC_ENERGY).as_dict()
    assert {k: v for k, v in a.items() if k not in ("r_e", "total")} == \
           {k: v for k, v in b.items() if k not in ("r_e", "total")}


def test_mechanical_energy_ignores_the_hydraulic_power_series():
    rng = np.random.default_rng(3)
    kw = dict(joint_velocities=rng.normal(0, 3, (80, 12)), joint_torques=rng.normal(0, 40, (80, 12)))
    with_power = signals(80, **kw, hydraulic_power=rng.normal(500, 100, (80, 12)))
    assert rollout_cost(with_power, NO_DISCARD).as_dict() == rollout_cost(signals(80, **kw), NO_DISCARD).as_dict()


def test_hydraulic_energy_refuses_missing_or_non_finite_power():
    with pytest.raises(ValueError, match="needs RolloutSignals.hydraulic_power"):
        rollout_cost(signals(10), HYDRAULIC_ENERGY)
    power = np.ones((10, 12))
    power[:, [0, 3]] = np.nan                        # ideal / electric HAA: no supply there
    with pytest.raises(ValueError, match=r"joint\(s\) \[0, 3\]"):
        rollout_cost(signals(10, hydraulic_power=power), HYDRAULIC_ENERGY)
    with pytest.raises(ValueError, match="energy = 'electric'"):
        CostWeights(energy="electric")


def test_learn_energy_option_is_checked_plumbed_and_recorded(tmp_path):
    import hyq_cosim
    from hyq_cosim.tuning.run import LearnConfig
    with pytest.raises(ValueError, match="energy = 'pneumatic'"):
        LearnConfig(energy="pneumatic")
    with pytest.raises(ValueError, match="no hydraulic supply on lf_haa_joint"):
        hyq_cosim.learn(hyq_cosim.load_scenario("flat-0.5").with_overrides(actuators="ideal"), energy="hydraulic",
                        max_rollouts=1, out=tmp_path / "x", progress=False, workers=1)
    assert not (tmp_path / "x" / "config.json").exists()            # refused before anything ran
    seen = []
    run = hyq_cosim.learn("flat-0.5", energy="hydraulic", max_rollouts=1, out=tmp_path / "h", progress=False,
                          workers=1, rollout=_rollout_recording_weights(seen))
    assert seen and all(w.energy == "hydraulic" for w in seen)
    assert run.summary["energy"] == "hydraulic"
    seen.clear()
    hyq_cosim.learn("flat-0.5", max_rollouts=1, out=tmp_path / "m", progress=False, workers=1,
                    rollout=_rollout_recording_weights(seen))
    assert seen == [None] * len(seen) and seen     # the default passes no weights: the rollout as before
    seen.clear()
    hyq_cosim.learn("flat-0.5", energy="hydraulic", energy_weight=2e-5, max_rollouts=1, out=tmp_path / "w",
                    progress=False, workers=1, rollout=_rollout_recording_weights(seen))
    assert seen and all(w.energy == "hydraulic" and w.w_e == 2e-5 for w in seen)
    with pytest.raises(ValueError, match="energy_weight = -1"):
        LearnConfig(energy_weight=-1)


def _rollout_recording_weights(seen: list):
    def rollout(scenario, params, seed, policy_cost=math.inf, weights=None):
        seen.append(weights)
        cost = float(np.sum((np.asarray(params) - scenario.baseline) ** 2)) + 1.0
        return {"status": "ok", "cause": "", "cost": cost, "terms": {"total": cost}, "seed": seed,
                "sim_time_s": 1.0, "wall_s": 0.0, "cot_mech": 0.5, "cot_hydraulic": 3.0, "mean_speed_mps": 0.5}
    return rollout


# ---- the rungs ----------------------------------------------------------------------------------------------
def test_ladder_file_names_existing_sets_and_goes_from_ideal_to_the_full_chain(tmp_path):
    rungs = load_ladder()
    ladder = [r for r in rungs if r.kind == "ladder"]
    assert ladder[0].set == "ideal" and ladder[-1].set == "hydraulic" and not ladder[-1].parameters
    assert set(TRANSFER_SETS) <= set(available_sets())
    for r in rungs:                                  # every rung builds (derived sets too)
        path = derive_set(r.set, r.parameters, tmp_path / f"{r.name}.toml") if r.parameters else r.set
        with ActuatorSet(path, JOINTS) as s:
            s.set_setpoints(HOME_POSE, np.zeros(12), np.full(12, 10.0), np.zeros(12), np.zeros(12))
            assert np.isfinite(s.step(HOME_POSE, np.zeros(12))).all(), r.name


def test_derived_set_overrides_parameters_and_refuses_unknown_roles(tmp_path):
    path = derive_set("hydraulic", {"cylinder": {"p_s": 12e6}, "vane": {"p_s": 12e6, "leakage": 0.0}},
                      tmp_path / "ps12.toml")
    spec = tomllib.loads(path.read_text())
    base, _ = load_set_spec("hydraulic")
    haa, hfe_kfe = spec["group"]
    assert haa["vane"]["parameters"] == {"p_s": 12e6, "leakage": 0.0}
    assert hfe_kfe["cylinder"]["parameters"] == {"p_s": 12e6}
    assert haa["joint_controller"] == base["group"][0]["joint_controller"]        # the rest as the base
    with ActuatorSet(path, JOINTS) as s:                                           # and the FMUs see it
        assert np.all(s.supply_pressure == 12e6)
    with pytest.raises(ValueError, match=r"role\(s\) \['cylinder'\] are in no group"):
        derive_set("ideal", {"cylinder": {"p_s": 12e6}}, tmp_path / "bad.toml")
    with pytest.raises(ValueError, match="must be a finite number"):
        derive_set("hydraulic", {"cylinder": {"p_s": math.inf}}, tmp_path / "bad.toml")


def test_lag_rung_step_response_is_the_analytic_first_order_response():
    lags = set_lags("ideal-lag")
    assert len(lags) == 12 and all(v > 0 for v in lags.values())
    tau_lag = np.array([lags[j.name] for j in JOINTS])
    z, n, step = np.zeros(12), 40, 30.0
    with ActuatorSet("ideal-lag", JOINTS) as s:
        s.set_setpoints(HOME_POSE, z, z, z, z)
        for _ in range(5):
            assert np.all(s.step(HOME_POSE, z) == 0.0)
        s.set_setpoints(HOME_POSE, z, np.full(12, step), z, z)       # tau_ref = 30 N m from t = 0
        tau = np.array([s.step(HOME_POSE, z).copy() for _ in range(n)])
    t_end = np.arange(1, n + 1)[:, None] * 1e-3                       # the output at the end of each step
    analytic = step * (1.0 - np.exp(-t_end / tau_lag[None, :]))
    np.testing.assert_allclose(tau, analytic, rtol=1e-12, atol=1e-12)


def test_lag_rung_time_constants_are_the_measured_closed_loop_bandwidth():
    bandwidths = measure_bandwidths("hydraulic")
    for joint, lag in set_lags("ideal-lag").items():
        assert lag == pytest.approx(lag_of_bandwidth(bandwidths[joint]), rel=5e-3), joint
    for name in ("cylinders-ideal-valve", "cylinders-first-order-valve", "cylinders-second-order-valve"):
        for joint, lag in set_lags(name).items():                    # their HAA: the lag rung's
            assert joint.endswith("haa_joint")
            assert lag == pytest.approx(lag_of_bandwidth(bandwidths[joint]), rel=5e-3), (name, joint)


# ---- the command --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def quick_scenario(tmp_path_factory):
    """flat-0.5 with the quick run's discard time, so the simulate command scores the same samples."""
    text = (SCENARIO_DIR / "flat-0.5.toml").read_text().replace("discard_time = 2.0", "discard_time = 0.6")
    assert "discard_time = 0.6" in text
    path = tmp_path_factory.mktemp("scenario") / "flat-0.5-quick.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory, quick_scenario):
    from hyq_cosim.commands.fidelity import main
    out = tmp_path_factory.mktemp("fidelity") / "quick"
    t0 = time.perf_counter()
    assert main(["--quick", "--scenario", str(quick_scenario), "--workers", "2", "--quiet", "--out", str(out)]) == 0
    return out, time.perf_counter() - t0


def test_quick_run_writes_the_report_with_every_part(quick_run):
    out, wall = quick_run
    print(f"quick fidelity run: {wall:.1f} s")
    results = json.loads((out / "results.json").read_text())
    rungs = load_ladder()
    assert list(results["ladder"]) == [r.name for r in rungs]
    for r in results["ladder"].values():
        assert r["status"] == "ok", (r["name"], r.get("cause"))
        for key, *_ in METRICS:
            assert key in r, (r["name"], key)
        assert r["mean_speed_mps"] > 0 and r["cot_mech"] > 0
        hydraulic = r["set"] not in ("ideal", "ideal-lag")
        assert (r["cot_hydraulic"] is not None and r["cot_hydraulic"] > 0) == hydraulic, r["name"]
    assert results["ladder"]["ideal"]["torque_tracking_rms_Nm"] < 1e-9            # an ideal source tracks
    assert results["ladder"]["lag"]["torque_tracking_rms_Nm"] > 0.1                 # a lag does not
    labels = [Path(s).stem for s in TRANSFER_SETS]
    t = results["transfer"]
    assert list(t["matrix"]) == labels and all(list(row) == labels for row in t["matrix"].values())
    assert all(t["learnings"][a]["wall_s"] > 0 for a in labels)
    e = results["energy"]
    for name in ("mechanical", "hydraulic", "hydraulic-rescaled"):
        assert e[name]["evaluation"]["status"] == "ok" and e[name]["evaluation"]["cot_hydraulic"] > 0
    rescale = results["config"]["energy_rescaling"]      # w_e scaled by the baseline's CoT_mech / CoT_hydraulic
    assert e["hydraulic-rescaled"]["learning"]["energy_weight"] == pytest.approx(
        1e-4 * rescale["baseline_cot_mech"] / rescale["baseline_cot_hydraulic"], rel=1e-12)
    assert e["hydraulic"]["learning"]["energy_weight"] == 1e-4
    assert results["full_rung_check"]["metrics_identical"] and results["full_rung_check"]["traces_identical"]
    report = (out / "report.md").read_text()
    for heading in ("## Ladder", "## Transfer: learn on A, evaluate on B", "## Learning against hydraulic energy",
                    "Command:", "Wall time:"):
        assert heading in report, heading
    for png in [f"ladder_{k}.png" for k, *_ in METRICS] + ["torque_tracking.png", "transfer.png", "energy.png"]:
        assert (out / png).stat().st_size > 5000, png
        assert f"]({png})" in report, png
    for r in rungs:
        assert f"| `{r.name}` |" in report


def test_full_rung_equals_simulate_actuators_hydraulic_bit_for_bit(quick_run, quick_scenario, tmp_path):
    import hyq_cosim
    from hyq_cosim.commands.simulate import main as simulate_main
    out, _ = quick_run
    rung = json.loads((out / "results.json").read_text())["ladder"]["hydraulic"]
    assert rung["set"] == "hydraulic"
    assert simulate_main(["--scenario", str(quick_scenario), "--actuators", "hydraulic", "--duration", "1.2",
                          "--no-animation", "--out", str(tmp_path / "sim")]) == 0
    summary = json.loads((tmp_path / "sim" / "summary.json").read_text())
    compared = [k for k in SUMMARY_KEYS if k not in ("wall_s", "realtime_factor")]
    assert json.dumps({k: summary[k] for k in compared}) == json.dumps({k: rung[k] for k in compared})
    direct = hyq_cosim.simulate(str(quick_scenario), actuators="hydraulic", duration=1.2)
    with np.load(rung["recording"]) as rec:
        assert set(rec.files) == {"t", "tau", "tau_ref"}
        for key in rec.files:
            assert np.array_equal(rec[key], direct.recording[key]), key


@pytest.mark.slow
def test_full_study_with_the_documented_budget(tmp_path):
    """The docs/fidelity run's settings (5 s runs, 40-rollout learnings): every part completes, the full rung
    is simulate's run bit for bit, and the learning on the full chain lowers its mechanical CoT."""
    from hyq_cosim.studies.fidelity import run_fidelity
    result = run_fidelity("flat-0.5", duration=5.0, learn_rollouts=40, out=tmp_path / "full", progress=False)
    assert all(r["status"] == "ok" for r in result.ladder.values())
    assert result.full_rung_check["metrics_identical"] and result.full_rung_check["traces_identical"]
    assert result.transfer["matrix"]["hydraulic"]["hydraulic"]["gain_mech"] > 0
    assert result.energy["hydraulic"]["evaluation"]["status"] == "ok"

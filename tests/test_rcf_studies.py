"""Studies over co-simulated runs: the contact estimate against the simulator, the gait map, Table I."""
import csv
import math

import numpy as np
import pytest
from PIL import Image

from hyq_cosim.cosim.scenario import load_scenario
from hyq_cosim.robot.spec import FailureCriteria
from hyq_cosim.studies import gaitmap as gm
from hyq_cosim.studies.contact import ContactTrace, detection_stats, record_contacts
from output_checks import check_image, figure_pixels


def test_detection_stats_on_a_synthetic_trace():
    t = np.arange(0, 2, 1e-3)
    true = np.zeros((len(t), 4))
    det = np.zeros((len(t), 4))
    evaluated = np.floor(t / 4e-3) * 4e-3
    for start in (1.1, 1.5):                       # two steps of leg 0; detected 3 ms and 12 ms late
        true[(t >= start) & (t < start + 0.2), 0] = 1
    det[(t >= 1.103) & (t < 1.3), 0] = 1
    det[(t >= 1.512) & (t < 1.7), 0] = 1
    det[(t >= 1.9) & (t < 1.95), 1] = 1            # a false touch-down of leg 1
    stats = detection_stats(ContactTrace(t, true, det, t.copy()), discard=1.0)
    assert stats["touchdowns"] == 2 and stats["false_touchdowns"] == 1
    assert stats["share_within_10ms"] == 0.5
    assert stats["delay_max_ms"] == pytest.approx(12.0, abs=1e-6)


def test_touchdowns_are_detected_within_10ms_on_a_short_flat_run():
    summary, trace = record_contacts(load_scenario("flat-0.5"), duration=3.0)
    stats = detection_stats(trace, discard=1.0)
    assert summary["status"] == "ok"
    assert stats["touchdowns"] >= 12 and stats["missed_touchdowns"] == 0
    assert stats["share_within_10ms"] > 0.95
    assert stats["samples_precision"] > 0.98
    # contact samples missed: after touch-down (the detection delay) and inside a stance almost none; the
    # rest, 4-5 % on the 1 ms model, is the designed unloading before lift-off (the estimate falls below its
    # 25 N off-threshold while the foot still grazes the ground)
    assert stats["missed_share_touchdown"] < 0.02 and stats["missed_share_inside"] < 0.005
    assert stats["samples_recall"] == pytest.approx(1 - stats["missed_share_touchdown"] - stats["missed_share_liftoff"]
                                                    - stats["missed_share_inside"])


@pytest.mark.slow
@pytest.mark.parametrize("name,seed", [("flat-0.5", None)] + [("cobblestones-0.5", s) for s in range(5)])
def test_touchdowns_are_detected_within_10ms_in_95_percent_of_steps(name, seed):
    summary, trace = record_contacts(load_scenario(name), seed=seed)
    stats = detection_stats(trace, discard=2.0)
    assert summary["status"] == "ok"
    assert stats["share_within_10ms"] > 0.95, stats


def test_gait_map_cells_keep_the_nominal_speed_and_mark_the_unreachable():
    s = load_scenario("cobblestones-0.5")
    from controllers.rcf import Params
    p = Params(gm.cell_params(s, 0.55, 2.0, None))
    base = Params(s.baseline.copy())
    ratio = base.step_length * base.step_frequency / (base.duty_factor * s.desired_speed)
    assert ratio == pytest.approx(1.0, rel=1e-3)         # the baseline's stance speed is the desired speed
    assert p.step_length * p.step_frequency / p.duty_factor == pytest.approx(ratio * s.desired_speed)
    assert p.step_height == base.step_height and p.kp_roll == base.kp_roll
    cells = gm.plan(gm.GaitMapSpec("flat-0.5", (0.5, 0.8), (1.2, 2.4)))
    unreachable = {(c.duty_factor, c.step_frequency) for c in cells if not c.reachable}
    assert unreachable == {(0.8, 1.2)}                   # Ls = 0.33 m: outside the admissible 0.30 m


def test_failure_classification():
    ok = {"status": "ok", "min_joint_limit_margin_rad": 0.1, "speed_tracking_error": 0.05}
    assert gm.classify(ok) == ()
    assert gm.classify({**ok, "status": "fell"}) == ("fall",)
    assert gm.classify({**ok, "min_joint_limit_margin_rad": -0.05}) == ("joint_limit",)
    assert gm.classify({**ok, "status": "failed", "cause": "joint lf_hfe_joint at 1.3 rad, past its range"}) == \
        ("joint_limit",)
    assert gm.classify({**ok, "status": "failed", "cause": "RF foot slipped 0.061 m"}) == ("damage",)
    assert gm.classify({**ok, "status": "error", "cause": "actuators: ..."}) == ("error",)
    assert gm.classify({**ok, "speed_tracking_error": 0.2}) == ("speed",)
    assert gm.classify({**ok, "speed_tracking_error": math.nan}) == ("speed",)   # no speed measured: failed


def test_gait_map_runs_in_parallel_and_writes_csv_and_figure(tmp_path):
    """Catches results filed under the wrong cell (the pool returns them out of order), cells run with
    other gait parameters than their own, a CSV that loses values and a figure that is truncated or blank."""
    spec = gm.GaitMapSpec("flat-0.5", (0.6,), (1.6, 2.0), duration=1.5)
    cells = gm.run_gait_map(spec, workers=2)
    assert [(c.duty_factor, c.step_frequency) for c in cells] == [(0.6, 1.6), (0.6, 2.0)]
    assert [c.status for c in cells] == ["ok", "ok"] and [c.failures for c in cells] == [(), ()]
    scenario = load_scenario("flat-0.5")
    for c in cells:
        assert c.duration_s == pytest.approx(1.5)
        assert c.mean_speed_mps == pytest.approx(scenario.desired_speed, rel=gm.SPEED_TOLERANCE)
        assert c.step_length * c.step_frequency / c.duty_factor == pytest.approx(
            cells[0].step_length * cells[0].step_frequency / cells[0].duty_factor)   # the same stance speed
        assert 0 < c.cot_mech < 2 and c.cot_hydraulic > c.cot_mech
    # the second cell's numbers are those of its own run, started here on its own
    alone = gm._run_cell("flat-0.5", gm.cell_params(scenario, 0.6, 2.0, None), 1.5, None, None)
    assert (cells[1].cot_mech, cells[1].mean_speed_mps) == (alone["cot_mech"], alone["mean_speed_mps"])
    assert cells[0].cot_mech != cells[1].cot_mech
    path = gm.write_csv(cells, tmp_path / "map.csv")
    back = gm.read_csv(path)
    fields = ("duty_factor", "step_frequency", "status", "failures", "cot_mech", "mean_speed_mps", "step_length")
    assert [[getattr(c, f) for f in fields] for c in back] == [[getattr(c, f) for f in fields] for c in cells]
    png = gm.heat_map(cells, tmp_path / "map.png", "smoke")
    check_image(png, figure_pixels((10, 3.8), 100))


# the failure panel's colours (heat_map's colour map), by cause
CAUSE_COLOURS = {"ok": "#4caf50", "speed": "#ffb300", "joint_limit": "#8e24aa", "damage": "#6d4c41",
                 "error": "#212121", "fall": "#d32f2f"}


def test_gait_map_figure_draws_every_failure_cause(tmp_path):
    """Catches a cause classify() reports that the figure does not draw, or draws in another cause's
    colour (a slipping foot, "damage", was once missing). Each cell of the failure panel is a block of
    thousands of pixels of its cause's colour; the legend's patches, which show every colour anyway, are
    about a hundred."""
    cells = [gm.Cell(0.6, 1.2 + 0.2 * k, 0.08, 0.2, status="failed", failures=(f,), cot_mech=0.3)
             for k, f in enumerate(gm.FAILURES)]
    cells.append(gm.Cell(0.6, 1.2 + 0.2 * len(cells), 0.08, 0.2, status="ok", cot_mech=0.25))
    assert set(CAUSE_COLOURS) == set(gm.FAILURES) | {"ok"}
    png = gm.heat_map(cells, tmp_path / "map.png", "every cause")
    check_image(png, figure_pixels((10, 3.8), 100))
    pixels = np.asarray(Image.open(png).convert("RGB")).reshape(-1, 3)
    colours, counts = np.unique(pixels, axis=0, return_counts=True)
    area = {tuple(c): n for c, n in zip(colours, counts)}
    for cause, colour in CAUSE_COLOURS.items():
        rgb = tuple(int(colour[i:i + 2], 16) for i in (1, 3, 5))
        assert area.get(rgb, 0) > 2000, (cause, area.get(rgb, 0))


def test_gait_map_refuses_an_empty_grid():
    with pytest.raises(ValueError, match="duty_factors is empty"):
        gm.GaitMapSpec("flat-0.5", (), (1.6,))


@pytest.mark.slow
def test_table_i_gaits_trot_without_failure_within_15_percent_of_the_speed():
    from hyq_cosim.studies.seed_gaits import run_seed_gaits
    rows = [r for r in run_seed_gaits() if r["gait"] == "table_i"]
    assert len(rows) == 3 + 2 * 5
    for r in rows:
        assert r["status"] == "ok", r
        assert r["speed_tracking_error"] < 0.15, r
        assert r["min_joint_limit_margin_rad"] > -FailureCriteria().joint_range_margin, r

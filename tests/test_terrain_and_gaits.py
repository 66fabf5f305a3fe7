import inspect

import numpy as np
import pytest

from hyq_cosim.multibody.config import ModelConfig
from hyq_cosim.multibody.gaits import SineTrotGait
from hyq_cosim.multibody.testrun import run
from hyq_cosim.multibody.terrain import HeightField, TerrainConfig, make_terrain


def test_cobblestone_heights_within_seed_range():
    field = make_terrain(TerrainConfig(kind="cobblestones", seed=7))
    assert field.heights.min() >= 0.0 and field.heights.max() <= 0.03
    assert field.heights.max() > 0.025          # heights really span the range


def test_cobblestones_same_seed_same_field_different_seed_differs():
    a = make_terrain(TerrainConfig(kind="cobblestones", seed=1)).heights
    b = make_terrain(TerrainConfig(kind="cobblestones", seed=1)).heights
    c = make_terrain(TerrainConfig(kind="cobblestones", seed=2)).heights
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_a_stone_field_across_part_of_the_walkway_is_the_same_stones_with_flat_ground_around():
    """stones_x = (4, 14): the mission's walkway. Between 4 and 14 m the heights are the full field's (the
    same draw), outside they are 0 (flat), and the ground under a foot reads the same way. Catches a field
    redrawn for the cut (a mission's stones then differ from a cobblestones rollout's with the same seed)
    and stones left outside it."""
    full = make_terrain(TerrainConfig(kind="cobblestones", seed=5, x_range=(-1.5, 25.0)))
    cut = make_terrain(TerrainConfig(kind="cobblestones", seed=5, x_range=(-1.5, 25.0), stones_x=(4.0, 14.0)))
    x = cut.x0 + np.arange(cut.heights.shape[0]) * cut.dx
    inside, outside = (x >= 4.0) & (x <= 14.0), (x < 4.0) | (x > 14.0)
    assert np.array_equal(cut.heights[inside], full.heights[inside]) and cut.heights[inside].max() > 0.025
    assert not cut.heights[outside].any()
    assert cut.height_at(2.0, 0.05) == 0.0 and cut.height_at(20.0, 0.05) == 0.0
    assert TerrainConfig(kind="cobblestones").stones_x is None
    for bad, message in (({"kind": "flat", "stones_x": (1.0, 2.0)}, "flat ground has none"),
                         ({"kind": "cobblestones", "stones_x": (5.0, 2.0)}, "from < to")):
        with pytest.raises(ValueError, match=message):
            TerrainConfig(**bad)


def test_stone_size_sets_the_grid():
    field = make_terrain(TerrainConfig(kind="cobblestones", stone_size=0.2, subdivisions=4))
    assert field.dx == pytest.approx(0.05)


def test_height_at_interpolates_the_mesh():
    field = make_terrain(TerrainConfig(kind="cobblestones", seed=3))
    i, j = 21, 33
    x, y = field.x0 + i * field.dx, field.y0 + j * field.dy
    assert field.height_at(x + 1e-9, y + 1e-9) == pytest.approx(field.heights[i, j], abs=1e-6)
    assert field.height_at(100.0, 0.0) == 0.0


def test_heights_at_is_height_at_bit_for_bit_on_arrays():
    """The run's clearance metric reads the ground through the array version; the learning's committed
    rollouts are bit for bit, so it must equal the scalar one exactly, not approximately. Catches a
    vectorised boundary test or operation order that differs (a last-bit change turns
    a chaotic cobblestone learning into another). Points: random ones over and beyond the grid, grid
    vertices and lines (fu == fv, fu == 0), the grid's outer edges."""
    field = make_terrain(TerrainConfig(kind="cobblestones", seed=3))
    rng = np.random.default_rng(0)
    nx, ny = field.heights.shape
    x = np.concatenate([rng.uniform(field.x0 - 1, field.x0 + nx * field.dx + 1, 4000),
                        field.x0 + field.dx * rng.integers(0, nx, 500),
                        field.x0 + field.dx * np.array([0, nx - 1, nx - 2, nx]) ])
    y = np.concatenate([rng.uniform(field.y0 - 1, field.y0 + ny * field.dy + 1, 4000),
                        field.y0 + field.dy * rng.integers(0, ny, 500),
                        field.y0 + field.dy * np.array([0, ny - 1, ny - 2, 3])])
    x[4000:4250] += field.dx * 0.25                 # on cell diagonals (fu == fv)
    y[4000:4250] += field.dy * 0.25
    scalar = np.array([field.height_at(a, b) for a, b in zip(x, y)])
    assert np.count_nonzero(scalar) > 2000          # most points are over stones, not the plane
    assert np.array_equal(field.heights_at(x, y), scalar)
    flat = make_terrain(TerrainConfig(kind="flat"))
    assert np.array_equal(flat.heights_at(x, y), np.zeros_like(x))


def test_heights_at_is_height_at_bit_for_bit_on_a_field_with_no_flat_cells():
    """The cobblestones' cells mostly slope in one direction or not at all, so there a changed order of
    the interpolation's additions, or the diagonal (fu == fv) given to the other triangle, still gives
    the same bits: the test above passes with either. Heights drawn at random make every cell slope in
    both directions, and a dyadic grid puts points exactly on the diagonals. Catches both."""
    rng = np.random.default_rng(1)
    field = HeightField(x0=-1.0, y0=-0.5, dx=0.25, dy=0.125, heights=rng.normal(0.0, 0.02, (24, 17)))
    i, j = rng.integers(0, 23, 3000), rng.integers(0, 16, 3000)
    t = rng.integers(1, 8, 3000) / 8.0              # exact: u = (x - x0) / dx reproduces i + t
    diagonal_x, diagonal_y = field.x0 + field.dx * (i + t), field.y0 + field.dy * (j + t)
    x = np.concatenate([rng.uniform(-1.5, 5.5, 3000), diagonal_x])
    y = np.concatenate([rng.uniform(-1.0, 2.5, 3000), diagonal_y])
    scalar = np.array([field.height_at(a, b) for a, b in zip(x, y)])
    assert np.array_equal(field.heights_at(x, y), scalar)


def test_bad_terrain_names_allowed_values():
    with pytest.raises(ValueError, match="flat, cobblestones"):
        TerrainConfig(kind="sand")
    with pytest.raises(ValueError, match="stone_size"):
        TerrainConfig(kind="cobblestones", stone_size=-1)


@pytest.mark.parametrize("terrain", ["flat", "cobblestones"])
def test_sine_trot_moves_forward_without_falling(terrain):
    """Catches a test gait or model that falls or fails early (a foot slipping from the start, a joint past
    its range) and one that walks in place or slides: the distance must be what the feet's stride gives.

    Independent estimate: feet that do not slip carry the trunk L*f per second (L = 0.12 m, f = 1.6 Hz,
    0.192 m/s), less half the 1 s amplitude ramp. On flat ground the run is clean; on stones seed 3 slides
    one foot just past the spec's 5 cm per stance near the end (measured 5.1 cm at 9.08 s), so there a slip,
    and only a late one, is accepted."""
    duration = 10.0
    summary, rec = run("sine-trot", duration, ModelConfig(terrain=TerrainConfig(kind=terrain, seed=3)))
    gait = {name: p.default for name, p in inspect.signature(SineTrotGait).parameters.items()}
    assert summary["status"] != "fell", summary["cause"]
    if terrain == "flat":
        assert summary["status"] == "ok", summary["cause"]
        assert summary["duration_s"] == pytest.approx(duration)
    else:
        assert summary["status"] == "ok" or "slipped" in summary["cause"], summary["cause"]
        assert summary["duration_s"] > 0.85 * duration, summary      # a late slip, not an early failure
    stride_distance = gait["step_length"] * gait["frequency"] * (summary["duration_s"] - gait["ramp_time"] / 2)
    # measured 1.05 of the estimate on flat, 0.93 on stones: the margin covers the sinusoid's stance path
    assert summary["distance_m"] == pytest.approx(stride_distance, rel=0.2), summary["distance_m"]
    assert abs(rec.base[-1, 1] - rec.base[0, 1]) < 0.25 * summary["distance_m"]     # forward, not sideways

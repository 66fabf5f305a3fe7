"""Terrains as static height fields: ``flat`` and ``cobblestones``.

A height field is a regular vertex grid (x-major) triangulated two triangles per cell; the contact
kernel finds the closest point of the mesh to each foot sphere. Outside the grid the ground is the
plane z = 0, and the grid's border vertices are 0, so the two meet without a step.

Cobblestones: square stones of side ``stone_size`` with flat tops at independent uniform heights in
[0, ``max_height``] (the seed's 0-0.03 m), separated by joints at height 0 one sub-cell wide, so the
stones' sides slope over ``stone_size / subdivisions``. The same seed always gives the same field.
``stones_x = (x0, x1)`` keeps the stones only between x0 and x1 (a stone field across part of a walkway, as
the mission scenarios have): the grid is flat, height 0, elsewhere, and the field's stones are the same
ones (the same draw) as without it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TERRAIN_KINDS = ("flat", "cobblestones")


@dataclass(frozen=True)
class TerrainConfig:
    kind: str = "flat"
    seed: int = 0
    stone_size: float = 0.12      # [m]
    max_height: float = 0.03      # [m], the seed's cobblestones
    subdivisions: int = 4         # grid cells per stone side
    x_range: tuple[float, float] = (-1.5, 15.0)
    y_range: tuple[float, float] = (-1.5, 1.5)
    stones_x: tuple[float, float] | None = None     # [m] where along x the stones lie (None: the whole grid)

    def __post_init__(self):
        if self.kind not in TERRAIN_KINDS:
            raise ValueError(f"terrain.kind = {self.kind!r} is unknown; allowed: {', '.join(TERRAIN_KINDS)}")
        if not self.stone_size > 0:
            raise ValueError(f"terrain.stone_size = {self.stone_size} must be > 0 [m]")
        if not 0 <= self.max_height <= 0.2:
            raise ValueError(f"terrain.max_height = {self.max_height} must be in [0, 0.2] m")
        if not (isinstance(self.subdivisions, int) and self.subdivisions >= 2):
            raise ValueError(f"terrain.subdivisions = {self.subdivisions!r} must be an integer >= 2")
        for name, (lo, hi) in (("x_range", self.x_range), ("y_range", self.y_range)):
            if not lo < hi:
                raise ValueError(f"terrain.{name} = {(lo, hi)} must be (low, high) with low < high")
        if self.stones_x is not None:
            if self.kind == "flat":
                raise ValueError("terrain.stones_x places the stones of a cobblestones terrain; flat ground has none "
                                 "(drop stones_x, or give kind = \"cobblestones\")")
            if not (len(self.stones_x) == 2 and self.stones_x[0] < self.stones_x[1]):
                raise ValueError(f"terrain.stones_x = {self.stones_x}: give (from, to) [m] with from < to")

    @property
    def stochastic(self) -> bool:
        """Whether the ground depends on the seed (a rollout's cost then carries the terrain's luck)."""
        return self.kind != "flat"


@dataclass(frozen=True)
class HeightField:
    x0: float
    y0: float
    dx: float
    dy: float
    heights: np.ndarray   # shape (nx, ny), heights[i, j] at (x0 + i dx, y0 + j dy)

    @property
    def empty(self) -> bool:
        return self.heights.size == 0

    def height_at(self, x: float, y: float) -> float:
        """Height of the triangulated surface under (x, y) (same triangulation as the kernel)."""
        if self.empty:
            return 0.0
        nx, ny = self.heights.shape
        u, v = (x - self.x0) / self.dx, (y - self.y0) / self.dy
        i, j = int(np.floor(u)), int(np.floor(v))
        if not (0 <= i < nx - 1 and 0 <= j < ny - 1):
            return 0.0
        fu, fv = u - i, v - j
        H = self.heights
        h00, h10, h11, h01 = H[i, j], H[i + 1, j], H[i + 1, j + 1], H[i, j + 1]
        if fu >= fv:   # triangle (00, 10, 11)
            return h00 + fu * (h10 - h00) + fv * (h11 - h10)
        return h00 + fv * (h01 - h00) + fu * (h11 - h01)   # triangle (00, 11, 01)

    def heights_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """:meth:`height_at` of arrays of points, elementwise with the same operations in the same order, so
        every value is bit for bit the scalar one (a run's metrics read thousands of points; one Python
        call per point was a fifth of a cobblestone rollout's CPU time)."""
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        out = np.zeros(x.shape)
        if self.empty:
            return out
        nx, ny = self.heights.shape
        u, v = (x - self.x0) / self.dx, (y - self.y0) / self.dy
        i, j = np.floor(u), np.floor(v)
        inside = (i >= 0) & (i < nx - 1) & (j >= 0) & (j < ny - 1)
        u, v, i, j = u[inside], v[inside], i[inside].astype(np.intp), j[inside].astype(np.intp)
        fu, fv = u - i, v - j
        H = self.heights
        h00, h10, h11, h01 = H[i, j], H[i + 1, j], H[i + 1, j + 1], H[i, j + 1]
        out[inside] = np.where(fu >= fv, h00 + fu * (h10 - h00) + fv * (h11 - h10),
                               h00 + fv * (h01 - h00) + fu * (h11 - h01))
        return out


def make_terrain(cfg: TerrainConfig) -> HeightField:
    if cfg.kind == "flat":
        return HeightField(0.0, 0.0, 1.0, 1.0, np.zeros((0, 0)))
    rng = np.random.default_rng(cfg.seed)
    step = cfg.stone_size / cfg.subdivisions
    nx = int(np.ceil((cfg.x_range[1] - cfg.x_range[0]) / step)) + 1
    ny = int(np.ceil((cfg.y_range[1] - cfg.y_range[0]) / step)) + 1
    n_stones_x, n_stones_y = nx // cfg.subdivisions + 1, ny // cfg.subdivisions + 1
    tops = rng.uniform(0.0, cfg.max_height, size=(n_stones_x, n_stones_y))
    i, j = np.arange(nx)[:, None], np.arange(ny)[None, :]
    heights = tops[i // cfg.subdivisions, j // cfg.subdivisions].copy()
    joint = (i % cfg.subdivisions == 0) | (j % cfg.subdivisions == 0)
    heights[joint] = 0.0
    if cfg.stones_x is not None:        # flat ground before and after the field, the stones' draw unchanged
        x = cfg.x_range[0] + np.arange(nx) * step
        heights[(x < cfg.stones_x[0]) | (x > cfg.stones_x[1]), :] = 0.0
    heights[0, :] = heights[-1, :] = heights[:, 0] = heights[:, -1] = 0.0
    return HeightField(cfg.x_range[0], cfg.y_range[0], step, step, heights)

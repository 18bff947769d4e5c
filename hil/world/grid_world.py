"""A world whose geometry is a sparse SDF grid, with its tunnel graph and tether."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil.world.graph import TunnelGraph
from hil.world.primitives import Rock, TubeSegment, WaterPrimitive
from hil.world.sdf_grid import BLOCK, SparseSdfGrid

FloatArray = NDArray[np.float64]


@dataclass
class GridWorld:
    """Any world source, once built: geometry on a grid, ground truth beside it."""

    name: str
    seed: int | None
    grid: SparseSdfGrid
    graph: TunnelGraph
    tether_world: FloatArray
    spec: dict[str, Any] = field(default_factory=dict)
    build_info: dict[str, Any] = field(default_factory=dict)

    def cast_rays(
        self, origins: ArrayLike, directions: ArrayLike, max_range_m: float
    ) -> FloatArray:
        return self.grid.cast_rays(origins, directions, max_range_m)

    def in_water(self, points: ArrayLike) -> NDArray[np.bool_]:
        return self.grid.in_water(points)

    def sdf(self, points: ArrayLike) -> FloatArray:
        return self.grid.sdf(points)

    def normals(self, points: ArrayLike, step_m: float) -> FloatArray:
        """Wall normals by central differences of the SDF (see ``SparseSdfGrid.normals``)."""
        return self.grid.normals(points, step_m)

    def bounds(self) -> tuple[FloatArray, FloatArray]:
        coords = np.argwhere(self.grid.block_index >= 0)
        span = 8 * self.grid.resolution_m
        lo = self.grid.origin + coords.min(axis=0) * span
        hi = self.grid.origin + (coords.max(axis=0) + 1) * span
        return lo, hi


def rasterise(
    waters: Sequence[WaterPrimitive],
    rocks: Sequence[Rock],
    resolution_m: float,
    band_m: float | None = None,
) -> SparseSdfGrid:
    """Sample the union of ``waters`` minus ``rocks`` on a sparse grid."""
    band = band_m if band_m is not None else max(4.0 * resolution_m, 1.0)
    boxes = [w.bounds() for w in waters]
    lo = np.min([b[0] for b in boxes], axis=0)
    hi = np.max([b[1] for b in boxes], axis=0)
    grid = SparseSdfGrid.allocate(lo, hi, resolution_m, boxes, band)
    half_diagonal = 0.5 * np.sqrt(3.0) * BLOCK * resolution_m
    for w, (b_lo, b_hi) in zip(waters, boxes, strict=True):
        ids = grid.block_ids_in(b_lo, b_hi)
        if ids.size and isinstance(w, TubeSegment):
            # Blocks beyond the tube's reach stay at -band: skip them (exact after clamping).
            p0, p1, reach = w.axis_reach(band)
            ids = ids[_segment_distance(grid.block_centres(ids), p0, p1) <= reach + half_diagonal]
        if ids.size:
            grid.unite(ids, w.sdf(grid.sample_points(ids)))
    for r in rocks:
        r_lo, r_hi = r.bounds()
        ids = grid.block_ids_in(r_lo, r_hi)
        if ids.size:
            grid.cut(ids, r.outside_distance(grid.sample_points(ids)))
    return grid


def _segment_distance(points: FloatArray, p0: FloatArray, p1: FloatArray) -> FloatArray:
    d = p1 - p0
    t = np.clip((points - p0) @ d / max(float(d @ d), 1e-12), 0.0, 1.0)
    out: FloatArray = np.linalg.norm(points - (p0 + t[:, None] * d), axis=1)
    return out

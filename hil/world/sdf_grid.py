"""A sparse grid of signed distances to the walls, and ray casting through it.

Every world source ends here: the SDF (positive in water, negative in rock,
clamped to +-``band_m``) is sampled every ``resolution_m`` on a grid stored in
blocks of 8 x 8 x 8 samples; only blocks near water exist, the rest is rock. Values
between samples are trilinear. Rays are cast by sphere tracing (steps as long as the
distance to the nearest wall allows, never shorter than a quarter sample) and the
wall crossing is refined by bisection on the interpolated field, so ranges are
accurate to millimetres on smooth walls however coarse the grid.

The kernels (:mod:`hil.world.sdf_kernels`) are compiled with numba on first use and
cached on disk.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from functools import cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil.errors import WorldError

FloatArray = NDArray[np.float64]
BLOCK = 8  # also compiled into sdf_kernels, whose disk cache only sees that file change
PARALLEL_MIN = 20_000  # below this, threads cost more than they save


class SparseSdfGrid:
    """Signed distances on a sparse regular grid (see the module docstring)."""

    def __init__(
        self,
        origin: FloatArray,
        resolution_m: float,
        block_index: NDArray[np.int32],
        blocks: NDArray[np.float32],
        band_m: float,
    ) -> None:
        self.origin = np.asarray(origin, dtype=np.float64)
        self.resolution_m = float(resolution_m)
        self.block_index = np.ascontiguousarray(block_index, dtype=np.int32)
        self.blocks = np.ascontiguousarray(blocks, dtype=np.float32)
        self.band_m = float(band_m)
        self._block_pos: NDArray[np.int64] | None = None

    # --- construction -----------------------------------------------------------

    @classmethod
    def allocate(
        cls,
        lo: FloatArray,
        hi: FloatArray,
        resolution_m: float,
        boxes: Sequence[tuple[FloatArray, FloatArray]],
        band_m: float,
    ) -> SparseSdfGrid:
        """An all-rock grid over [lo, hi] with blocks allocated wherever a box reaches."""
        if not (resolution_m > 0 and math.isfinite(resolution_m)):
            raise WorldError(
                "resolution must be positive", field="resolution_m", value=resolution_m
            )
        span = BLOCK * resolution_m
        origin = np.asarray(lo, dtype=np.float64) - span
        shape = np.ceil((np.asarray(hi) + span - origin) / span).astype(np.int64) + 1
        if int(np.prod(shape)) > 400_000_000:
            raise WorldError(
                "world too large for this resolution", field="resolution_m", value=resolution_m
            )
        index = np.full(tuple(shape), -1, dtype=np.int32)
        count = 0
        for b_lo, b_hi in boxes:
            i0 = np.clip(np.floor((b_lo - band_m - origin) / span).astype(np.int64), 0, shape - 1)
            i1 = np.clip(np.floor((b_hi + band_m - origin) / span).astype(np.int64), 0, shape - 1)
            sub = index[i0[0] : i1[0] + 1, i0[1] : i1[1] + 1, i0[2] : i1[2] + 1]
            new = sub < 0
            n_new = int(np.count_nonzero(new))
            sub[new] = np.arange(count, count + n_new, dtype=np.int32)
            count += n_new
        blocks = np.full((count, BLOCK, BLOCK, BLOCK), -band_m, dtype=np.float32)
        return cls(origin, resolution_m, index, blocks, band_m)

    def block_ids_in(self, lo: FloatArray, hi: FloatArray) -> NDArray[np.int64]:
        """Allocated block ids whose samples may lie within [lo, hi] (inflated by the band)."""
        span = BLOCK * self.resolution_m
        shape = np.asarray(self.block_index.shape)
        i0 = np.clip(
            np.floor((lo - self.band_m - self.origin) / span).astype(np.int64), 0, shape - 1
        )
        i1 = np.clip(
            np.floor((hi + self.band_m - self.origin) / span).astype(np.int64), 0, shape - 1
        )
        sub = self.block_index[i0[0] : i1[0] + 1, i0[1] : i1[1] + 1, i0[2] : i1[2] + 1]
        ids = sub[sub >= 0].astype(np.int64)
        return np.unique(ids)

    def block_positions(self) -> NDArray[np.int64]:
        """Block-grid coordinates of every allocated block, by block id (cached)."""
        cached = getattr(self, "_block_pos", None)
        if cached is None or cached.shape[0] != self.blocks.shape[0]:
            coords = np.argwhere(self.block_index >= 0)
            order = self.block_index[coords[:, 0], coords[:, 1], coords[:, 2]]
            cached = np.empty((self.blocks.shape[0], 3), dtype=np.int64)
            cached[order] = coords
            self._block_pos = cached
        return cached

    def block_centres(self, ids: NDArray[np.int64]) -> FloatArray:
        """World positions of the centres of the given blocks."""
        span = BLOCK * self.resolution_m
        out: FloatArray = (
            self.origin + (self.block_positions()[ids] + 0.5) * span - (0.5 * self.resolution_m)
        )
        return out

    def sample_points(self, ids: NDArray[np.int64]) -> FloatArray:
        """World positions of every sample of the given blocks, shape (len(ids)*512, 3)."""
        local = np.stack(
            np.meshgrid(np.arange(BLOCK), np.arange(BLOCK), np.arange(BLOCK), indexing="ij"),
            axis=-1,
        ).reshape(-1, 3)
        glob = self.block_positions()[ids][:, None, :] * BLOCK + local[None, :, :]
        out: FloatArray = self.origin + glob.reshape(-1, 3) * self.resolution_m
        return out

    def unite(self, ids: NDArray[np.int64], values: FloatArray) -> None:
        """Water union: keep the larger SDF (values per sample of ``ids``, in order)."""
        v = np.clip(values, -self.band_m, self.band_m).astype(np.float32)
        v = v.reshape(len(ids), BLOCK, BLOCK, BLOCK)
        self.blocks[ids] = np.maximum(self.blocks[ids], v)

    def cut(self, ids: NDArray[np.int64], values: FloatArray) -> None:
        """Solid cut-out: keep the smaller SDF."""
        v = np.clip(values, -self.band_m, self.band_m).astype(np.float32)
        v = v.reshape(len(ids), BLOCK, BLOCK, BLOCK)
        self.blocks[ids] = np.minimum(self.blocks[ids], v)

    # --- queries ----------------------------------------------------------------

    @property
    def memory_bytes(self) -> int:
        return int(self.blocks.nbytes + self.block_index.nbytes)

    def sdf(self, points: ArrayLike) -> FloatArray:
        p = np.ascontiguousarray(np.atleast_2d(np.asarray(points, dtype=np.float64)))
        out = np.empty(p.shape[0])
        kernel = _kernels()["sample_parallel" if p.shape[0] > PARALLEL_MIN else "sample"]
        kernel(p, self.origin, self.resolution_m, self.block_index, self.blocks, self.band_m, out)
        return out

    def in_water(self, points: ArrayLike) -> NDArray[np.bool_]:
        result: NDArray[np.bool_] = self.sdf(points) > 0.0
        return result

    def cast_rays(
        self, origins: ArrayLike, directions: ArrayLike, max_range_m: float
    ) -> FloatArray:
        o = np.ascontiguousarray(np.atleast_2d(np.asarray(origins, dtype=np.float64)))
        d = np.ascontiguousarray(np.atleast_2d(np.asarray(directions, dtype=np.float64)))
        if o.shape != d.shape or o.ndim != 2 or o.shape[1] != 3:
            raise WorldError("origins and directions must both be (N, 3)", field="rays")
        kernels = _kernels()
        unit = np.empty_like(d)
        if not kernels["unit_rows"](d, unit):  # d / np.linalg.norm(d, axis=1)[:, None]
            raise WorldError("ray directions must be finite and non-zero", field="rays")
        out = np.empty(o.shape[0])
        kernel = kernels["cast_parallel" if o.shape[0] > PARALLEL_MIN else "cast"]
        kernel(
            o,
            unit,
            float(max_range_m),
            self.origin,
            self.resolution_m,
            self.block_index,
            self.blocks,
            self.band_m,
            out,
        )
        return out

    def normals(self, points: ArrayLike, step_m: float) -> FloatArray:
        """Unit gradients of the field at ``points`` by central differences of
        +-``step_m`` (zero gradients stay zero), shape (N, 3)."""
        p = np.ascontiguousarray(np.atleast_2d(np.asarray(points, dtype=np.float64)))
        out = np.empty((p.shape[0], 3))
        _kernels()["normals"](
            p,
            float(step_m),
            self.origin,
            self.resolution_m,
            self.block_index,
            self.blocks,
            self.band_m,
            out,
        )
        return out


@cache
def _kernels() -> dict[str, Callable[..., Any]]:
    from hil.world import sdf_kernels as k  # imports numba: only once a query needs it

    return {
        "sample": k.sample_serial,
        "sample_parallel": k.sample_parallel,
        "cast": k.cast_serial,
        "cast_parallel": k.cast_parallel,
        "normals": k.normals_serial,
        "unit_rows": k.unit_rows,
    }

"""The compiled kernels of :mod:`hil.world.sdf_grid` (numba), cached on disk.

They live at module level, not in a function: numba keys its on-disk cache on a
function's closure too, and a closure holding other compiled functions never matches
across processes, so each run compiled (and stored) them anew. Only
:func:`hil.world.sdf_grid._kernels` imports this module, on first use.
"""

from __future__ import annotations

import math
from typing import Any

from numba import njit, prange

from hil.world.sdf_grid import BLOCK


@njit(cache=True, inline="always")
def lookup(i: Any, j: Any, k: Any, index: Any, blocks: Any, band: Any) -> Any:
    bi = i // BLOCK
    bj = j // BLOCK
    bk = k // BLOCK
    if (
        i < 0
        or j < 0
        or k < 0
        or bi >= index.shape[0]
        or bj >= index.shape[1]
        or bk >= index.shape[2]
    ):
        return -band
    b = index[bi, bj, bk]
    if b < 0:
        return -band
    return blocks[b, i - bi * BLOCK, j - bj * BLOCK, k - bk * BLOCK]


@njit(cache=True)
def trilinear(
    x: Any, y: Any, z: Any, origin: Any, h: Any, index: Any, blocks: Any, band: Any
) -> Any:
    u = (x - origin[0]) / h
    v = (y - origin[1]) / h
    w = (z - origin[2]) / h
    i = math.floor(u)
    j = math.floor(v)
    k = math.floor(w)
    fu = u - i
    fv = v - j
    fw = w - k
    i = int(i)
    j = int(j)
    k = int(k)
    c000 = lookup(i, j, k, index, blocks, band)
    c100 = lookup(i + 1, j, k, index, blocks, band)
    c010 = lookup(i, j + 1, k, index, blocks, band)
    c110 = lookup(i + 1, j + 1, k, index, blocks, band)
    c001 = lookup(i, j, k + 1, index, blocks, band)
    c101 = lookup(i + 1, j, k + 1, index, blocks, band)
    c011 = lookup(i, j + 1, k + 1, index, blocks, band)
    c111 = lookup(i + 1, j + 1, k + 1, index, blocks, band)
    c00 = c000 + (c100 - c000) * fu
    c10 = c010 + (c110 - c010) * fu
    c01 = c001 + (c101 - c001) * fu
    c11 = c011 + (c111 - c011) * fu
    c0 = c00 + (c10 - c00) * fv
    c1 = c01 + (c11 - c01) * fv
    return c0 + (c1 - c0) * fw


@njit(cache=True, inline="always")
def sample_one(
    points: Any, origin: Any, h: Any, index: Any, blocks: Any, band: Any, out: Any, n: Any
) -> None:
    out[n] = trilinear(points[n, 0], points[n, 1], points[n, 2], origin, h, index, blocks, band)


@njit(cache=True, parallel=True)
def sample_parallel(
    points: Any, origin: Any, h: Any, index: Any, blocks: Any, band: Any, out: Any
) -> None:
    for n in prange(points.shape[0]):
        sample_one(points, origin, h, index, blocks, band, out, n)


@njit(cache=True)
def sample_serial(
    points: Any, origin: Any, h: Any, index: Any, blocks: Any, band: Any, out: Any
) -> None:
    for n in range(points.shape[0]):
        sample_one(points, origin, h, index, blocks, band, out, n)


@njit(cache=True, inline="always")
def cast_one(
    origins: Any,
    dirs: Any,
    max_range: Any,
    origin: Any,
    h: Any,
    index: Any,
    blocks: Any,
    band: Any,
    out: Any,
    n: Any,
) -> None:
    min_step = 0.25 * h
    ox = origins[n, 0]
    oy = origins[n, 1]
    oz = origins[n, 2]
    dx = dirs[n, 0]
    dy = dirs[n, 1]
    dz = dirs[n, 2]
    d = trilinear(ox, oy, oz, origin, h, index, blocks, band)
    if d <= 0.0:
        out[n] = 0.0
        return
    t = 0.0
    hit = math.inf
    while t < max_range:
        step = 0.9 * d
        if step < min_step:
            step = min_step
        t_next = t + step
        if t_next > max_range:
            t_next = max_range
        d_next = trilinear(
            ox + t_next * dx,
            oy + t_next * dy,
            oz + t_next * dz,
            origin,
            h,
            index,
            blocks,
            band,
        )
        if d_next <= 0.0:
            a = t
            b = t_next
            for _ in range(30):
                m = 0.5 * (a + b)
                if (
                    trilinear(
                        ox + m * dx,
                        oy + m * dy,
                        oz + m * dz,
                        origin,
                        h,
                        index,
                        blocks,
                        band,
                    )
                    > 0.0
                ):
                    a = m
                else:
                    b = m
                if b - a < 1e-5:
                    break
                # (bisection on the interpolated field)
            hit = 0.5 * (a + b)
            break
        if t_next >= max_range:
            break
        t = t_next
        d = d_next
    out[n] = hit if hit < max_range else math.inf


@njit(cache=True, parallel=True)
def cast_parallel(
    origins: Any,
    dirs: Any,
    max_range: Any,
    origin: Any,
    h: Any,
    index: Any,
    blocks: Any,
    band: Any,
    out: Any,
) -> None:
    for n in prange(origins.shape[0]):
        cast_one(origins, dirs, max_range, origin, h, index, blocks, band, out, n)


@njit(cache=True)
def cast_serial(
    origins: Any,
    dirs: Any,
    max_range: Any,
    origin: Any,
    h: Any,
    index: Any,
    blocks: Any,
    band: Any,
    out: Any,
) -> None:
    for n in range(origins.shape[0]):
        cast_one(origins, dirs, max_range, origin, h, index, blocks, band, out, n)


@njit(cache=True)
def normals_serial(
    points: Any, step: Any, origin: Any, h: Any, index: Any, blocks: Any, band: Any, out: Any
) -> None:
    """Unit gradients of the field by central differences, +-``step`` along each axis.

    The same operations, in the same order, as the NumPy form in
    :func:`hil.sensors.models._normals`: the probes are ``point + offset`` with
    offsets (+-step, 0, 0), (0, +-step, 0), (0, 0, +-step); the norm sums the squares
    left to right; a zero (or NaN) norm divides by one.
    """
    neg = -step
    for n in range(points.shape[0]):
        x = points[n, 0]
        y = points[n, 1]
        z = points[n, 2]
        gx = trilinear(x + step, y + 0.0, z + 0.0, origin, h, index, blocks, band) - trilinear(
            x + neg, y + 0.0, z + 0.0, origin, h, index, blocks, band
        )
        gy = trilinear(x + 0.0, y + step, z + 0.0, origin, h, index, blocks, band) - trilinear(
            x + 0.0, y + neg, z + 0.0, origin, h, index, blocks, band
        )
        gz = trilinear(x + 0.0, y + 0.0, z + step, origin, h, index, blocks, band) - trilinear(
            x + 0.0, y + 0.0, z + neg, origin, h, index, blocks, band
        )
        norm = math.sqrt(gx * gx + gy * gy + gz * gz)
        if not norm > 0.0:
            norm = 1.0
        out[n, 0] = gx / norm
        out[n, 1] = gy / norm
        out[n, 2] = gz / norm


@njit(cache=True)
def unit_rows(d: Any, out: Any) -> bool:
    """``out = d / np.linalg.norm(d, axis=1)[:, None]`` for (N, 3) rows, bit for bit:
    NumPy sums the three squares of a C-contiguous row left to right, as here. False
    (``out`` unfinished) as soon as a row's length is zero or not finite."""
    for n in range(d.shape[0]):
        x = d[n, 0]
        y = d[n, 1]
        z = d[n, 2]
        norm = math.sqrt(x * x + y * y + z * z)
        if not (norm > 0.0 and norm < math.inf):
            return False
        out[n, 0] = x / norm
        out[n, 1] = y / norm
        out[n, 2] = z / norm
    return True

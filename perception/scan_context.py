"""Scan Context (Kim & Kim, IROS 2018) from radial-sonar windows: a baseline for slide images.

Scan Context was made for a spinning lidar on a car: the ground plane around the
sensor is cut into ``rings`` (distance) x ``sectors`` (azimuth) and each bin keeps the
highest point that falls into it. Here the same descriptor is built from the same
input as a slide image - the wall points of the radial scans of the last
``window_m`` of travel - so the two can be compared on equal terms. One radial scan
is a single ring of tunnel wall perpendicular to the vehicle; only the window of
travel turns it into a 3-D patch of tunnel that a bird's-eye descriptor can see.

Frame. The descriptor is egocentric: origin at the window's centre (the mean of
its scan origins), z up (gravity), x along the vehicle heading (world yaw) and y to
its left. Ring ``i`` covers horizontal distances ``[i, i+1) * max_radius_m / rings``
from the centre; sector ``j`` covers azimuths ``[j, j+1) * 2 pi / sectors`` measured
counter-clockwise (right-handed about up) from the heading. Unlike a slide image,
the descriptor is *not* invariant to where the vehicle is across the tunnel, and
its yaw invariance comes only from searching over sector shifts.

Heights. A bin holds ``max(z - z_centre) + height_offset_m`` over its points, 0 when
it is empty. The offset lifts heights below the centre above zero so that "0"
still means "no point here"; anything lower than ``-height_offset_m`` is clipped to
:data:`OCCUPIED_FLOOR` and the bin still counts as occupied. Inside a tunnel the
highest point over any floor position is the roof, so most bins read "roof height
+ offset"; the offset also sets how much the distance cares about the occupancy
pattern (large offset) versus the roof's shape (small offset).

Distance and shift convention. For a sector shift ``s`` column ``j`` of ``a`` is
compared with column ``(j + s) mod sectors`` of ``b``; the distance at ``s`` is the
mean of ``1 - cos`` over the columns non-empty in both (1.0 when there are none),
and the descriptor distance is the minimum over ``s``, returned with the first
``s`` that attains it, ``0 <= s < sectors``. A best shift ``s`` therefore means
``b ~ np.roll(a, s, axis=1)``: the scene seen in ``b`` is turned counter-clockwise
by ``s`` sectors, i.e. ``b``'s vehicle heading is ``s * 2 pi / sectors`` *clockwise*
of ``a``'s (``heading_b ~ heading_a - s * 2 pi / sectors``). Points rotated about z
by ``+k`` sectors give ``s = k``; by ``-k`` sectors, ``s = sectors - k``.

Ring key. Per ring, the mean of that row of the matrix, zeros included. A row's
mean does not change when its entries are permuted cyclically, so it is
yaw-invariant; with the height offset it is roughly ``occupied fraction x (offset
+ mean roof height)``, so it carries the ring's occupancy (the tunnel's plan shape,
which dominates) and, more weakly, its heights. The occupied fraction alone was the
alternative; it is coarser (multiples of ``1 / sectors``) and blind to roof height.
Ring keys only pick the candidates that get the full shift search
(:class:`RingKeyIndex`); the distance itself never uses them.

Fast path. :func:`scan_context_distance` is the slow per-pair reference. The
vectorised :func:`pairwise_scan_context` normalises every column to unit length
(empty columns stay zero); the sum of cosines for every shift is then a circular
cross-correlation along sectors, summed over rings, i.e. in the Fourier domain one
small product over rings per frequency (``sum_r conj(A[r, f]) B[r, f]``), followed
by an inverse rFFT. The number of columns non-empty in both, for every shift, is the
same correlation of the 0/1 column occupancies. Where that count is 0 the cosine sum
is 0 as well, so ``1 - sum / max(count, 1)`` is the distance everywhere, with no
special case. The products and the final max-over-shifts are two small compiled
loops (see :func:`_compiled` for why not BLAS); the rFFTs are scipy's.
"""

from __future__ import annotations

import math
import os
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
import scipy.fft
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial import cKDTree

from perception.errors import PerceptionInputError
from perception.scan import FloatArray, RadialScan, _as_vector3

F32Array = NDArray[np.float32]
IntArray = NDArray[np.int64]
ComplexArray = NDArray[np.complex128]

OCCUPIED_FLOOR = 1e-3
"""Value (metres) of a bin whose highest point lies more than the offset below the centre."""

_PATH_TOL_M = 1e-9
"""Slack on path-length comparisons, so scans every 0.2 m fill a 5 m window exactly."""

_MIN_HORIZONTAL_AXIS = 0.1
"""An axis whose horizontal part is shorter than this (> ~84 deg tilt) gives no heading."""

_MAX_THREADS = 4
"""Threads :func:`pairwise_scan_context` runs chunks on (fewer on smaller machines)."""

_PAIRS_PER_CHUNK = 1 << 15
"""Query x reference pairs compared per chunk: about 15 MB per intermediate array
(one half-spectrum, complex, or one row of per-shift sums, real, per pair), four
such arrays per chunk in flight on each thread."""


class ScanContextConfig(BaseModel):
    """How Scan Context descriptors are computed and matched.

    ``max_radius_m`` = 10 m suits tunnels 3-15 m wide. From a vehicle on the
    centreline of a 15 m tunnel the walls are 7.5 m away, and the window reaches
    2.5 m along the tunnel either side, so its farthest wall points are about 7.9 m
    out in plan; 10 m leaves room for the vehicle being off the centreline. With 20
    rings of 0.5 m, the walls of a 3 m tunnel still spread over the first six rings.
    A larger radius would spend rings on empty space: the radial sonar only sees
    beyond the window where the wall opens into a side passage or a chamber.

    ``height_offset_m`` = 8 m: seen from the middle of a 15 m high tunnel the floor
    is 7.5 m down, so no real floor point is clipped; a larger offset would only
    flatten the columns' height profiles further (see the module docs).
    ``min_points`` = 100: a working sonar puts thousands of returns into 5 m of
    travel (about 25 turns of 100-400 beams), so fewer than 100 means the window is
    mostly dropouts or open water, and its few occupied columns would make the
    shift search match almost anything.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    rings: int = Field(20, ge=1, le=256, description="bins in horizontal distance from the centre")
    sectors: int = Field(60, ge=2, le=720, description="bins in azimuth around the centre")
    max_radius_m: float = Field(
        10.0, gt=0, description="outer edge of the last ring; points beyond are not binned"
    )
    window_m: float = Field(
        5.0, gt=0, description="travel whose scans make one descriptor (as for slide images)"
    )
    height_offset_m: float = Field(
        8.0,
        gt=0,
        description=(
            "added to heights above the window centre so bins stay > 0; 8 m covers the "
            "floor of a 15 m high tunnel seen from its middle"
        ),
    )
    min_points: int = Field(
        100, ge=1, description="windows with fewer binned points give no descriptor"
    )
    candidates: int = Field(
        10, ge=1, description="ring-key nearest neighbours that get the full shift search"
    )

    @property
    def shape(self) -> tuple[int, int]:
        """Shape of the descriptor matrix: (rings, sectors)."""
        return (self.rings, self.sectors)

    @property
    def sector_rad(self) -> float:
        """Azimuth covered by one sector; a shift of ``s`` sectors is ``s * sector_rad``."""
        return 2.0 * math.pi / self.sectors


@dataclass(frozen=True)
class ScanContext:
    """One Scan Context descriptor and where it was taken.

    ``matrix`` is (rings, sectors) float32, ``max height above the centre + offset``
    per bin and 0 where empty; ``ring_key`` is its row means. ``centre_world`` is
    the egocentric origin, ``heading_rad`` the world yaw of its x axis, ``depth_m``
    ``-centre_world[2]`` (the world is z-up with z = 0 at the surface) and ``path_m``
    the path length at the window's centre. ``points`` were binned; of the rest,
    ``points_outside`` lay beyond ``max_radius_m`` and ``points_non_finite`` were
    dropped as NaN or infinite.
    """

    matrix: F32Array
    ring_key: F32Array
    centre_world: FloatArray
    depth_m: float
    path_m: float
    stamp_ns: int
    points: int
    heading_rad: float = 0.0
    points_outside: int = 0
    points_non_finite: int = 0

    @property
    def shape(self) -> tuple[int, int]:
        """(rings, sectors)."""
        rings, sectors = self.matrix.shape
        return (int(rings), int(sectors))

    @property
    def occupancy(self) -> NDArray[np.bool_]:
        """Which bins hold at least one point."""
        occupied: NDArray[np.bool_] = self.matrix > 0
        return occupied


@dataclass(frozen=True)
class ScanContextMatch:
    """The best reference for one query among its ring-key candidates.

    ``index`` and ``candidates`` index the references of the :class:`RingKeyIndex`;
    ``candidates`` are in ring-key order (nearest first). ``shift`` follows the
    convention of :func:`scan_context_distance` with the query as ``a``.
    """

    index: int
    distance: float
    shift: int
    candidates: tuple[int, ...]


def ring_key(matrix: ArrayLike) -> F32Array:
    """Row means of a (rings, sectors) matrix: the yaw-invariant key (see module docs)."""
    m = np.asarray(matrix, dtype=np.float64)
    if m.ndim != 2:
        raise PerceptionInputError("expected a (rings, sectors) matrix", field="matrix")
    key: F32Array = m.mean(axis=1).astype(np.float32)
    return key


def scan_context_from_points(
    points_world: ArrayLike,
    centre_world: ArrayLike,
    heading_rad: float,
    config: ScanContextConfig | None = None,
    *,
    path_m: float = 0.0,
    stamp_ns: int = 0,
) -> ScanContext | None:
    """The descriptor of world points seen from ``centre_world`` facing ``heading_rad``.

    ``heading_rad`` is the world yaw of the egocentric x axis (counter-clockwise from
    world x). Non-finite points are dropped and counted; a non-finite centre or
    heading is an error. Returns None when fewer than ``min_points`` points fall
    within ``max_radius_m`` (in plan) of the centre. ``path_m`` and ``stamp_ns`` are
    only carried into the result.
    """
    cfg = config or ScanContextConfig()
    centre = _as_vector3(centre_world, "centre_world")
    heading = float(heading_rad)
    if not math.isfinite(heading):
        raise PerceptionInputError("must be finite", field="heading_rad", value=heading)
    pts = np.asarray(points_world, dtype=np.float64)
    if pts.size == 0:
        pts = np.empty((0, 3))
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise PerceptionInputError(
            "expected an (N, 3) array", field="points_world", value=pts.shape
        )
    finite = np.all(np.isfinite(pts), axis=1)
    non_finite = int(np.count_nonzero(~finite))
    rel = pts[finite] - centre

    # World -> egocentric: rotate by -heading about z.
    c, s = math.cos(heading), math.sin(heading)
    x = c * rel[:, 0] + s * rel[:, 1]
    y = -s * rel[:, 0] + c * rel[:, 1]
    radius = np.hypot(x, y)
    inside = radius < cfg.max_radius_m
    n_inside = int(np.count_nonzero(inside))
    if n_inside < cfg.min_points:
        return None

    ring = (radius[inside] * (cfg.rings / cfg.max_radius_m)).astype(np.int64)
    ring = np.minimum(ring, cfg.rings - 1)
    azimuth = np.mod(np.arctan2(y[inside], x[inside]), 2.0 * math.pi)
    # An azimuth a hair below 2 pi can round up to sector ``sectors``: that is sector 0.
    sector = (azimuth * (cfg.sectors / (2.0 * math.pi))).astype(np.int64) % cfg.sectors
    value = np.maximum(rel[inside, 2] + cfg.height_offset_m, OCCUPIED_FLOOR)
    flat = np.zeros(cfg.rings * cfg.sectors, dtype=np.float64)
    np.maximum.at(flat, ring * cfg.sectors + sector, value)
    matrix = flat.reshape(cfg.shape).astype(np.float32)
    return ScanContext(
        matrix=matrix,
        ring_key=ring_key(matrix),
        centre_world=centre,
        depth_m=-float(centre[2]),
        path_m=float(path_m),
        stamp_ns=int(stamp_ns),
        points=n_inside,
        heading_rad=heading,
        points_outside=int(rel.shape[0] - n_inside),
        points_non_finite=non_finite,
    )


# --- streaming builder ------------------------------------------------------------------


@dataclass
class ScanContextStats:
    """What the builder saw and what it made of it."""

    scans: int = 0
    scans_out_of_order: int = 0
    descriptors: int = 0
    too_few_points: int = 0
    no_heading: int = 0

    def as_dict(self) -> dict[str, int]:
        return {
            "scans": self.scans,
            "scans_out_of_order": self.scans_out_of_order,
            "descriptors": self.descriptors,
            "too_few_points": self.too_few_points,
            "no_heading": self.no_heading,
        }


def _window_heading(scans: Sequence[RadialScan], mid_path_m: float) -> float | None:
    """World yaw of the vehicle axis at the middle of the window.

    The scan nearest in path to the middle gives it; if that scan carries no usable
    axis (unknown, or too close to vertical for a yaw to mean anything) the nearest
    scan that does, and failing all of them the horizontal direction of travel across
    the window.
    """
    order = sorted(range(len(scans)), key=lambda i: (abs(scans[i].path_m - mid_path_m), i))
    for i in order:
        axis = scans[i].axis_world
        if axis is not None and math.hypot(axis[0], axis[1]) >= _MIN_HORIZONTAL_AXIS:
            return math.atan2(float(axis[1]), float(axis[0]))
    travel = scans[-1].origin_world - scans[0].origin_world
    horizontal = math.hypot(float(travel[0]), float(travel[1]))
    if horizontal > 1e-9 and horizontal >= _MIN_HORIZONTAL_AXIS * float(np.linalg.norm(travel)):
        return math.atan2(float(travel[1]), float(travel[0]))
    return None


class ScanContextBuilder:
    """Turns a stream of radial scans into Scan Context descriptors.

    The builder keeps the scans whose ``path_m`` lies within the last ``window_m`` of
    travel. Once the vehicle has travelled a whole window since the builder started
    (or was reset), every scan yields one descriptor of the window ending at it:
    centred at the mean of the window's scan origins, facing the vehicle's heading
    at the middle of the window (the yaw of ``axis_world``, the sonar's rotation axis
    and so the vehicle's forward axis), with ``path_m`` the mean path of its scans and
    ``stamp_ns`` the newest scan's. Slide images are emitted every ``spacing_m``
    instead; here the caller subsamples if it wants to. Scans that go backwards in
    path are counted and ignored.
    """

    def __init__(self, config: ScanContextConfig | None = None) -> None:
        self.config = config or ScanContextConfig()
        self.stats = ScanContextStats()
        self._window: deque[RadialScan] = deque()
        self._start_path_m: float | None = None
        self._last_path_m: float | None = None

    def reset(self) -> None:
        """Forget the window (e.g. after a collision or a long sonar outage)."""
        self._window.clear()
        self._start_path_m = None
        self._last_path_m = None

    def add_scan(self, scan: RadialScan) -> ScanContext | None:
        """Add one scan; returns the descriptor of the window ending at it, if there is one."""
        cfg = self.config
        self.stats.scans += 1
        if self._last_path_m is not None and scan.path_m < self._last_path_m:
            self.stats.scans_out_of_order += 1
            return None
        self._last_path_m = scan.path_m
        if self._start_path_m is None:
            self._start_path_m = scan.path_m
        self._window.append(scan)
        oldest_m = scan.path_m - cfg.window_m - _PATH_TOL_M
        while self._window[0].path_m < oldest_m:
            self._window.popleft()
        if scan.path_m - self._start_path_m < cfg.window_m - _PATH_TOL_M:
            return None

        window = list(self._window)
        heading = _window_heading(window, scan.path_m - 0.5 * cfg.window_m)
        if heading is None:
            self.stats.no_heading += 1
            return None
        centre = np.mean([s.origin_world for s in window], axis=0)
        points = np.concatenate([s.points_world for s in window], axis=0)
        result = scan_context_from_points(
            points,
            centre,
            heading,
            cfg,
            path_m=float(np.mean([s.path_m for s in window])),
            stamp_ns=scan.stamp_ns,
        )
        if result is None:
            self.stats.too_few_points += 1
        else:
            self.stats.descriptors += 1
        return result


# --- distances ----------------------------------------------------------------------------


def _as_matrix(value: ScanContext | ArrayLike, name: str) -> FloatArray:
    m = value.matrix if isinstance(value, ScanContext) else value
    arr = np.asarray(m, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise PerceptionInputError(
            "expected a (rings, sectors) matrix", field=name, value=arr.shape
        )
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise PerceptionInputError("bins must be finite and >= 0", field=name)
    return arr


def _as_matrices(values: Sequence[ScanContext] | NDArray[Any], name: str) -> FloatArray:
    """A stack (n, rings, sectors) of float64 matrices; a lone matrix is a stack of one."""
    if isinstance(values, np.ndarray):
        arr = np.asarray(values, dtype=np.float64)
        if arr.ndim == 2:
            arr = arr[None]
        if arr.ndim != 3:
            raise PerceptionInputError(
                "expected (n, rings, sectors) matrices", field=name, value=arr.shape
            )
        if arr.shape[0] and (not np.all(np.isfinite(arr)) or np.any(arr < 0)):
            raise PerceptionInputError("bins must be finite and >= 0", field=name)
        return arr
    items = list(values)
    if not items:
        return np.empty((0, 0, 0))
    mats = [_as_matrix(v, name) for v in items]
    if any(m.shape != mats[0].shape for m in mats):
        raise PerceptionInputError("descriptors differ in shape", field=name)
    return np.stack(mats)


def scan_context_shift_distances(
    a: ScanContext | ArrayLike, b: ScanContext | ArrayLike
) -> FloatArray:
    """Distance at every sector shift, straight from the definition (the slow reference).

    Entry ``s``: over the columns ``j`` non-empty in ``a`` whose partner, column
    ``(j + s) mod sectors`` of ``b``, is non-empty too, the mean of ``1 - cos``
    between the two columns; 1.0 when there is no such column.
    """
    x = _as_matrix(a, "a")
    y = _as_matrix(b, "b")
    if x.shape != y.shape:
        raise PerceptionInputError("descriptors differ in shape", value=(x.shape, y.shape))
    sectors = x.shape[1]
    x_norm = np.sqrt(np.sum(x * x, axis=0))
    y_norm = np.sqrt(np.sum(y * y, axis=0))
    x_occupied = np.any(x > 0, axis=0)
    y_occupied = np.any(y > 0, axis=0)
    per_shift = np.ones(sectors)
    for s in range(sectors):
        partner = (np.arange(sectors) + s) % sectors  # column of b facing column j of a
        both = x_occupied & y_occupied[partner]
        if not np.any(both):
            continue
        dots = np.sum(x[:, both] * y[:, partner[both]], axis=0)
        cosine = dots / (x_norm[both] * y_norm[partner[both]])
        per_shift[s] = float(np.mean(1.0 - cosine))
    out: FloatArray = np.clip(per_shift, 0.0, 1.0)
    return out


def scan_context_distance(
    a: ScanContext | ArrayLike, b: ScanContext | ArrayLike
) -> tuple[float, int]:
    """Distance in [0, 1] and best sector shift of two descriptors, per pair.

    The minimum over shifts of :func:`scan_context_shift_distances` and the first
    shift that attains it: ``b ~ np.roll(a, shift, axis=1)`` (see the module docs for
    what that means for headings). Loops over shifts; the reference that
    :func:`pairwise_scan_context` is tested against.
    """
    per_shift = scan_context_shift_distances(a, b)
    best = int(np.argmin(per_shift))
    return float(per_shift[best]), best


@dataclass(frozen=True)
class _Spectra:
    """rFFTs along sectors of unit-length columns (n, rings, nf) and occupancies (n, nf)."""

    columns: ComplexArray
    occupancy: ComplexArray


def _spectra(matrices: FloatArray) -> _Spectra:
    norms = np.sqrt(np.einsum("nrs,nrs->ns", matrices, matrices))
    occupied = np.any(matrices > 0, axis=1)
    unit = matrices / np.where(norms > 0, norms, 1.0)[:, None, :]
    return _Spectra(
        columns=np.ascontiguousarray(scipy.fft.rfft(unit, axis=2), dtype=np.complex128),
        occupancy=np.ascontiguousarray(
            scipy.fft.rfft(occupied.astype(np.float64), axis=1), dtype=np.complex128
        ),
    )


@cache
def _compiled() -> tuple[Callable[..., None], Callable[..., None]]:
    """The two compiled kernels of the fast path (numba, compiled once, cached on disk).

    The per-frequency sum over rings is a small matrix product, but handing it to
    BLAS made the run time hostage to BLAS threading: on a 2-core machine shared
    with a simulator, OpenBLAS's spinning threads turned a fraction of a second into
    10-30 s. These
    loops are serial and release the GIL; :func:`pairwise_scan_context` runs chunks
    on a few Python threads instead (the rFFTs release the GIL too), and a single
    query pays no thread start-up at all. Each chunk writes its own rows, so the
    result does not depend on the number of threads.
    """
    import numba

    @numba.njit(cache=True, nogil=True)
    def products(
        q_cols: Any,
        q_occ: Any,
        r_cols: Any,
        r_occ: Any,
        pick: Any,
        cosine_out: Any,
        count_out: Any,
    ) -> None:  # pragma: no cover - compiled
        # Query a against reference pick[a, j]: conj(Q) R per frequency, summed over
        # rings for the cosines; the product of the occupancy spectra for the counts.
        # q_cols and q_occ arrive conjugated.
        n_q, n_pick = pick.shape
        rings, n_freq = q_cols.shape[1], q_cols.shape[2]
        for t in range(n_q * n_pick):
            a = t // n_pick
            j = t - a * n_pick
            b = pick[a, j]
            for f in range(n_freq):
                cosine_out[a, j, f] = 0.0
                count_out[a, j, f] = q_occ[a, f] * r_occ[b, f]
            for ring in range(rings):
                for f in range(n_freq):
                    cosine_out[a, j, f] += q_cols[a, ring, f] * r_cols[b, ring, f]

    @numba.njit(cache=True, nogil=True)
    def best(
        cosine_sum: Any, counts: Any, distance_out: Any, shift_out: Any
    ) -> None:  # pragma: no cover - compiled
        # Per pair: the first shift maximising (sum of cosines) / max(count, 1).
        # Where no column is non-empty in both, the cosine sum is 0 too: distance 1.
        n_q, n_pick, sectors = cosine_sum.shape
        for t in range(n_q * n_pick):
            a = t // n_pick
            j = t - a * n_pick
            top = -np.inf
            arg = 0
            for s in range(sectors):
                value = cosine_sum[a, j, s] / max(counts[a, j, s], 1.0)
                if value > top:
                    top = value
                    arg = s
            distance_out[a, j] = min(max(1.0 - top, 0.0), 1.0)
            shift_out[a, j] = arg

    compiled: tuple[Callable[..., None], Callable[..., None]] = (products, best)
    return compiled


def _match_chunk(
    q_cols: ComplexArray,
    q_occ: ComplexArray,
    refs: _Spectra,
    pick: IntArray,
    sectors: int,
) -> tuple[FloatArray, IntArray]:
    """Distances and best shifts of each query (conjugated spectra) to its picked references."""
    products, best = _compiled()
    n_q, n_pick = pick.shape
    n_freq = q_cols.shape[2]
    cosine_spectrum = np.empty((n_q, n_pick, n_freq), dtype=np.complex128)
    count_spectrum = np.empty((n_q, n_pick, n_freq), dtype=np.complex128)
    products(q_cols, q_occ, refs.columns, refs.occupancy, pick, cosine_spectrum, count_spectrum)
    cosine_sum = np.ascontiguousarray(scipy.fft.irfft(cosine_spectrum, n=sectors, axis=-1))
    del cosine_spectrum
    counts = np.ascontiguousarray(scipy.fft.irfft(count_spectrum, n=sectors, axis=-1))
    del count_spectrum
    distance = np.empty((n_q, n_pick), dtype=np.float64)
    shift = np.empty((n_q, n_pick), dtype=np.int64)
    best(cosine_sum, counts, distance, shift)
    return distance, shift


def _conjugated(spectra: _Spectra, start: int, stop: int) -> tuple[ComplexArray, ComplexArray]:
    return (
        np.ascontiguousarray(np.conj(spectra.columns[start:stop])),
        np.ascontiguousarray(np.conj(spectra.occupancy[start:stop])),
    )


def pairwise_scan_context(
    queries: Sequence[ScanContext] | NDArray[Any],
    references: Sequence[ScanContext] | NDArray[Any],
    chunk: int | None = None,
) -> tuple[FloatArray, IntArray]:
    """All query x reference distances and best shifts, shape (len(queries), len(references)).

    Equal to :func:`scan_context_distance` pair by pair (to rounding; where two shifts
    tie the one reported may differ). Inputs are descriptors or stacks of
    (rings, sectors) matrices. Queries are processed ``chunk`` at a time (by default
    enough for about 33k pairs per chunk), a few chunks at once on threads, which
    bounds the memory used besides the two result arrays.
    """
    q = _as_matrices(queries, "queries")
    r = _as_matrices(references, "references")
    nq, nr = q.shape[0], r.shape[0]
    if chunk is not None and chunk < 1:
        raise PerceptionInputError("must be at least 1", field="chunk", value=chunk)
    distance = np.ones((nq, nr))
    shift = np.zeros((nq, nr), dtype=np.int64)
    if nq == 0 or nr == 0:
        return distance, shift
    if q.shape[1:] != r.shape[1:]:
        raise PerceptionInputError(
            "queries and references differ in shape", value=(q.shape[1:], r.shape[1:])
        )
    sectors = q.shape[2]
    qs, rs = _spectra(q), _spectra(r)
    rows = chunk if chunk is not None else max(1, _PAIRS_PER_CHUNK // nr)
    every = np.arange(nr, dtype=np.int64)

    def run(start: int) -> None:
        stop = min(start + rows, nq)
        pick = np.tile(every, (stop - start, 1))  # an owned array: one compiled signature
        q_cols, q_occ = _conjugated(qs, start, stop)
        d, s = _match_chunk(q_cols, q_occ, rs, pick, sectors)
        distance[start:stop] = d
        shift[start:stop] = s

    starts = range(0, nq, rows)
    run(starts[0])  # on this thread: compiles (or loads) the kernels before any fan-out
    rest = starts[1:]
    workers = min(len(rest), _MAX_THREADS, os.cpu_count() or 1)
    if workers <= 1:
        for start in rest:
            run(start)
    else:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            for _ in pool.map(run, rest):
                pass  # re-raises a chunk's exception here
    return distance, shift


# --- retrieval --------------------------------------------------------------------------------


class RingKeyIndex:
    """References searched by ring key (KD-tree), then ranked by the full distance.

    A query's ``candidates`` nearest references in ring-key space (Euclidean) get the
    shift-searched distance; the closest of them is the match, ties going to the
    lowest reference index. With ``candidates`` at least the number of references
    this is the exact best match over all of them. Deterministic.
    """

    def __init__(
        self, references: Sequence[ScanContext], config: ScanContextConfig | None = None
    ) -> None:
        self.config = config or ScanContextConfig()
        self.references: tuple[ScanContext, ...] = tuple(references)
        matrices = _as_matrices(list(self.references), "references")
        self._shape: tuple[int, ...] = matrices.shape[1:]
        self._tree: Any = None
        self._spectra: _Spectra | None = None
        if self.references:
            keys = np.stack([np.asarray(sc.ring_key, dtype=np.float64) for sc in self.references])
            self._tree = cKDTree(keys)
            self._spectra = _spectra(matrices)

    def __len__(self) -> int:
        return len(self.references)

    def query(self, sc: ScanContext, candidates: int | None = None) -> ScanContextMatch | None:
        """The best reference for one descriptor; None when the index is empty."""
        return self.query_many([sc], candidates)[0]

    def query_many(
        self, queries: Sequence[ScanContext], candidates: int | None = None
    ) -> list[ScanContextMatch | None]:
        """:meth:`query` for each descriptor, vectorised."""
        k = self.config.candidates if candidates is None else int(candidates)
        if k < 1:
            raise PerceptionInputError("must be at least 1", field="candidates", value=k)
        items = list(queries)
        if not items:
            return []
        if self._tree is None or self._spectra is None:
            return [None] * len(items)
        q = _as_matrices(items, "queries")
        if q.shape[1:] != self._shape:
            raise PerceptionInputError(
                "queries and references differ in shape", value=(q.shape[1:], self._shape)
            )
        k = min(k, len(self.references))
        keys = np.stack([np.asarray(sc.ring_key, dtype=np.float64) for sc in items])
        _, found = self._tree.query(keys, k=list(range(1, k + 1)))
        picks = np.ascontiguousarray(np.asarray(found, dtype=np.int64).reshape(len(items), k))
        qs = _spectra(q)
        rows = max(1, _PAIRS_PER_CHUNK // k)
        out: list[ScanContextMatch | None] = []
        for start in range(0, len(items), rows):
            stop = min(start + rows, len(items))
            pick = picks[start:stop]
            q_cols, q_occ = _conjugated(qs, start, stop)
            d, s = _match_chunk(q_cols, q_occ, self._spectra, pick, q.shape[2])
            for row in range(stop - start):
                # Smallest distance first, then the lowest reference index.
                best = int(np.lexsort((pick[row], d[row]))[0])
                out.append(
                    ScanContextMatch(
                        index=int(pick[row, best]),
                        distance=float(d[row, best]),
                        shift=int(s[row, best]),
                        candidates=tuple(int(i) for i in pick[row]),
                    )
                )
        return out

"""Scan Context baseline: binning, shift-searched distance, streaming builder, ring-key index."""

from __future__ import annotations

import math

import numpy as np
import pytest
from analytic_world import CrossSection
from numpy.typing import NDArray
from pydantic import ValidationError
from tunnels import DEPTH_Z, scans_along, straight

from perception.errors import PerceptionInputError
from perception.scan import RadialScan
from perception.scan_context import (
    RingKeyIndex,
    ScanContext,
    ScanContextBuilder,
    ScanContextConfig,
    pairwise_scan_context,
    ring_key,
    scan_context_distance,
    scan_context_from_points,
    scan_context_shift_distances,
)

FloatArray = NDArray[np.float64]
CFG = ScanContextConfig()
CENTRE = np.array([0.0, 0.0, DEPTH_Z])
TUBE_RADIUS = 2.0


# --- helpers ------------------------------------------------------------------------------


def random_matrices(
    rng: np.random.Generator, n: int, shape: tuple[int, int], empty: float
) -> FloatArray:
    """Sparse non-negative matrices; some columns and one whole matrix left empty."""
    m = rng.uniform(0.5, 10.0, (n, *shape))
    m[rng.random(m.shape) < empty] = 0.0
    m[:, :, rng.random(shape[1]) < 0.2] = 0.0  # whole empty columns, the same in every matrix
    m[0] = 0.0
    m[1, :, 1:] = 0.0  # a single occupied column
    return m


def from_matrix(matrix: FloatArray) -> ScanContext:
    """A descriptor wrapped around a given matrix (for index tests)."""
    m = matrix.astype(np.float32)
    return ScanContext(
        matrix=m,
        ring_key=ring_key(m),
        centre_world=np.zeros(3),
        depth_m=0.0,
        path_m=0.0,
        stamp_ns=0,
        points=int(np.count_nonzero(m)),
    )


def rotate_about_z(points: FloatArray, centre: FloatArray, angle: float) -> FloatArray:
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out: FloatArray = (points - centre) @ rot.T + centre
    return out


def random_cloud(rng: np.random.Generator, n: int = 3000) -> FloatArray:
    """Points scattered in a 9 m disc around CENTRE, heights within +-3 m."""
    r = 9.0 * np.sqrt(rng.random(n))
    a = rng.uniform(0.0, 2.0 * math.pi, n)
    z = rng.uniform(-3.0, 3.0, n)
    return CENTRE + np.stack([r * np.cos(a), r * np.sin(a), z], axis=1)


def tube_points(
    x0: float = -2.5,
    x1: float = 2.5,
    *,
    radius: float = TUBE_RADIUS,
    branch: bool = False,
    seed: int = 0,
) -> FloatArray:
    """Wall of a horizontal cylinder along x through CENTRE, optionally with a side branch.

    The branch is a second cylinder of the same radius along +y from x = 0 (a T
    junction): the main tube's wall is open where the branch meets it, and the
    branch's wall stops at the main tube. A few seeded noise points are added.
    """
    phi = (np.arange(180) + 0.37) * (2.0 * math.pi / 180)
    along, round_ = np.meshgrid(np.linspace(x0, x1, 250), phi, indexing="ij")
    pts = np.stack(
        [along.ravel(), radius * np.cos(round_.ravel()), radius * np.sin(round_.ravel())], axis=1
    )
    if branch:
        opening = (pts[:, 1] > 0) & (pts[:, 0] ** 2 + pts[:, 2] ** 2 < radius**2)
        pts = pts[~opening]
        out_y, round_ = np.meshgrid(np.linspace(0.0, 8.0, 320), phi, indexing="ij")
        side = np.stack(
            [radius * np.cos(round_.ravel()), out_y.ravel(), radius * np.sin(round_.ravel())],
            axis=1,
        )
        side = side[side[:, 1] ** 2 + side[:, 2] ** 2 >= radius**2]
        pts = np.concatenate([pts, side])
    rng = np.random.default_rng(seed)
    picked = pts[rng.choice(len(pts), 30, replace=False)]
    noise = picked + rng.normal(0.0, 0.02, picked.shape)
    out: FloatArray = np.concatenate([pts, noise]) + CENTRE
    return out


def descriptor(points: FloatArray, heading: float = 0.0) -> ScanContext:
    sc = scan_context_from_points(points, CENTRE, heading, CFG)
    assert sc is not None
    return sc


# --- the vectorised distance against the reference --------------------------------------------


@pytest.mark.parametrize(
    ("shape", "empty"), [((20, 60), 0.7), ((5, 7), 0.5), ((3, 8), 0.8), ((1, 2), 0.3)]
)
def test_pairwise_equals_the_per_pair_reference(shape: tuple[int, int], empty: float) -> None:
    rng = np.random.default_rng(sum(shape))
    queries = random_matrices(rng, 9, shape, empty)
    references = random_matrices(rng, 14, shape, empty)
    # A reference that is a query turned by 3 sectors, for a certain exact match.
    references[5] = np.roll(queries[4], 3 % shape[1], axis=1)
    dist, shift = pairwise_scan_context(queries, references, chunk=4)
    assert dist.shape == shift.shape == (9, 14)
    compared_shifts = 0
    for i in range(9):
        for j in range(14):
            per_shift = scan_context_shift_distances(queries[i], references[j])
            d, s = scan_context_distance(queries[i], references[j])
            assert d == pytest.approx(per_shift.min(), abs=0.0)
            assert dist[i, j] == pytest.approx(d, abs=1e-9)
            ordered = np.sort(per_shift)
            if ordered.size == 1 or ordered[1] - ordered[0] > 1e-9:
                assert shift[i, j] == s
                compared_shifts += 1
    assert compared_shifts >= 20
    assert np.all((dist >= 0.0) & (dist <= 1.0))
    assert np.all(dist[0] == 1.0)  # an empty descriptor shares no column with anything
    assert dist[4, 5] == pytest.approx(0.0, abs=1e-12)
    if shape[0] > 1:  # with one ring every column pair has cosine 1: all shifts tie
        assert shift[4, 5] == 3 % shape[1]


def test_pairwise_chunking_and_input_forms_agree() -> None:
    rng = np.random.default_rng(7)
    queries = random_matrices(rng, 11, (20, 60), 0.6)
    references = random_matrices(rng, 6, (20, 60), 0.6)
    d_auto, s_auto = pairwise_scan_context(queries, references)
    d_one, s_one = pairwise_scan_context(queries, references, chunk=1)
    as_list = [from_matrix(m) for m in queries]
    d_list, _ = pairwise_scan_context(as_list, [from_matrix(m) for m in references])
    assert np.allclose(d_auto, d_one, atol=1e-12)
    assert np.array_equal(s_auto, s_one)
    assert np.allclose(d_auto, d_list, atol=1e-6)  # float32 matrices in the descriptors
    d_empty, s_empty = pairwise_scan_context([], references)
    assert d_empty.shape == s_empty.shape == (0, 6)
    with pytest.raises(PerceptionInputError, match="differ in shape"):
        pairwise_scan_context(queries, references[:, :10])
    with pytest.raises(PerceptionInputError, match="chunk"):
        pairwise_scan_context(queries, references, chunk=0)


# --- yaw: rotation by whole sectors -----------------------------------------------------------


@pytest.mark.parametrize("k", [1, 7, -5, 30])
def test_rotating_the_points_by_k_sectors_is_a_shift_of_k(k: int) -> None:
    rng = np.random.default_rng(100 + k)
    points = random_cloud(rng)
    base = descriptor(points)
    turned = descriptor(rotate_about_z(points, CENTRE, k * CFG.sector_rad))
    # Counter-clockwise by k sectors: the matrix rolls by +k along sectors.
    assert np.array_equal(turned.matrix, np.roll(base.matrix, k, axis=1))
    d, s = scan_context_distance(base, turned)
    assert d == pytest.approx(0.0, abs=1e-6)
    assert s == k % CFG.sectors
    dist, shift = pairwise_scan_context([base], [turned])
    assert dist[0, 0] == pytest.approx(0.0, abs=1e-6)
    assert shift[0, 0] == k % CFG.sectors
    assert np.array_equal(turned.ring_key, base.ring_key)
    # The same shift is what a vehicle yawed k sectors clockwise sees.
    yawed = descriptor(points, heading=-k * CFG.sector_rad)
    d_yawed, s_yawed = scan_context_distance(base, yawed)
    assert d_yawed == pytest.approx(0.0, abs=1e-6)
    assert s_yawed == k % CFG.sectors


def test_a_descriptor_is_at_distance_zero_from_itself() -> None:
    sc = descriptor(random_cloud(np.random.default_rng(3)))
    d, s = scan_context_distance(sc, sc)
    assert d == pytest.approx(0.0, abs=1e-12)
    assert s == 0
    dist, shift = pairwise_scan_context([sc], [sc])
    assert dist[0, 0] == pytest.approx(0.0, abs=1e-12)
    assert shift[0, 0] == 0


# --- geometry: a straight tube and a T junction ---------------------------------------------


def _min_abs_sin(lo: float, hi: float) -> float:
    """Smallest |sin| over the azimuth interval [lo, hi] (within [0, 2 pi])."""
    if lo <= 0.0 or hi >= 2.0 * math.pi or lo <= math.pi <= hi:
        return 0.0
    return min(abs(math.sin(lo)), abs(math.sin(hi)))


def test_a_straight_tube_fills_only_bins_within_its_radius() -> None:
    sc = descriptor(tube_points())
    ring_m = CFG.max_radius_m / CFG.rings
    slack = 0.1  # the seeded noise points
    heights = sc.matrix.astype(np.float64) - CFG.height_offset_m
    for i, j in zip(*np.nonzero(sc.occupancy), strict=True):
        r_in = i * ring_m
        lo, hi = j * CFG.sector_rad, (j + 1) * CFG.sector_rad
        # Some point of the bin lies within the tube's half-width of its axis ...
        assert r_in * _min_abs_sin(lo, hi) <= TUBE_RADIUS + slack
        # ... and within the 5 m window of tube (2.5 m either side of the centre).
        assert r_in <= math.hypot(2.5, TUBE_RADIUS) + slack
        # The highest point over any spot inside the tube is its roof.
        assert heights[i, j] <= TUBE_RADIUS + slack
    inner = int(1.5 / ring_m)  # rings entirely within 1.5 m of the centre
    assert sc.occupancy[:inner].all()
    assert heights[:inner].min() > math.sqrt(TUBE_RADIUS**2 - 1.5**2) - slack
    assert not sc.occupancy[int(math.hypot(2.5, TUBE_RADIUS) / ring_m) + 1 :].any()
    assert sc.depth_m == pytest.approx(-DEPTH_Z)
    assert sc.points == len(tube_points())
    assert sc.points_outside == 0


def test_a_t_junction_differs_from_a_straight_tube() -> None:
    tube = descriptor(tube_points(seed=0))
    moved = descriptor(tube_points(-2.2, 2.8, seed=1))  # the window 0.3 m further on
    tee = descriptor(tube_points(branch=True, seed=2))
    near, _ = scan_context_distance(tube, moved)
    far, _ = scan_context_distance(tube, tee)
    assert near < 0.04
    assert far > 2.5 * near
    # The branch reaches rings the tube never does, towards +y (sectors near 90 deg).
    outer = int(4.0 / (CFG.max_radius_m / CFG.rings))
    assert not tube.occupancy[outer:].any()
    left = np.any(tee.occupancy[outer:], axis=0)
    assert left[CFG.sectors // 4]
    assert not left[3 * CFG.sectors // 4]


# --- streaming builder ------------------------------------------------------------------------


def ring_scans(n: int, spacing_m: float = 0.25, *, with_axis: bool = True) -> list[RadialScan]:
    """Radial scans of a tube-shaped ring of wall every ``spacing_m``, the heading turning.

    The vehicle heads along yaw ``0.3 + 0.01 k`` at scan ``k``; its path bends the
    same way, with a small sideways wiggle so the window's mean origin is not a scan's.
    """
    scans = []
    position = np.array([10.0, -4.0, DEPTH_Z])
    beams = (np.arange(90) + 0.41) * (2.0 * math.pi / 90)
    for k in range(n):
        yaw = 0.3 + 0.01 * k
        forward = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        left = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
        origin = position + 0.05 * math.sin(1.3 * k) * left
        wall = (
            origin
            + TUBE_RADIUS * np.cos(beams)[:, None] * left
            + TUBE_RADIUS * np.sin(beams)[:, None] * np.array([0.0, 0.0, 1.0])
        )
        scans.append(
            RadialScan(
                stamp_ns=1_000_000 * k,
                path_m=spacing_m * k,
                origin_world=origin,
                points_world=wall,
                axis_world=forward if with_axis else None,
            )
        )
        position = position + spacing_m * forward
    return scans


def test_builder_emits_one_descriptor_per_scan_after_a_full_window() -> None:
    scans = ring_scans(36)
    builder = ScanContextBuilder()
    out = [builder.add_scan(s) for s in scans]
    first = 20  # path 5.0 m: the first full 5 m window
    assert all(r is None for r in out[:first])
    assert all(isinstance(r, ScanContext) for r in out[first:])
    for k in range(first, len(scans)):
        sc = out[k]
        assert sc is not None
        window = scans[k - first : k + 1]  # 5 m of travel, both ends included
        expected_centre = np.mean([s.origin_world for s in window], axis=0)
        assert np.allclose(sc.centre_world, expected_centre, atol=1e-12)
        assert sc.heading_rad == pytest.approx(0.3 + 0.01 * (k - first // 2))  # middle scan
        assert sc.path_m == pytest.approx(np.mean([s.path_m for s in window]))
        assert sc.depth_m == pytest.approx(-expected_centre[2])
        assert sc.stamp_ns == scans[k].stamp_ns
        assert sc.points == 90 * len(window)
    assert builder.stats.scans == len(scans)
    assert builder.stats.descriptors == len(scans) - first
    assert builder.stats.too_few_points == 0


def test_builder_reset_out_of_order_and_too_few_points() -> None:
    scans = ring_scans(40)
    builder = ScanContextBuilder()
    for s in scans[:25]:
        builder.add_scan(s)
    assert builder.add_scan(scans[3]) is None
    assert builder.stats.scans_out_of_order == 1
    builder.reset()
    assert all(builder.add_scan(s) is None for s in scans[25:40])  # 3.5 m since the reset
    sparse = ScanContextBuilder(ScanContextConfig(min_points=10_000))
    assert all(sparse.add_scan(s) is None for s in scans[:30])
    assert sparse.stats.too_few_points == 10
    assert sparse.stats.descriptors == 0


def test_builder_without_axes_faces_the_direction_of_travel() -> None:
    scans = ring_scans(30, with_axis=False)
    builder = ScanContextBuilder()
    last = [builder.add_scan(s) for s in scans][-1]
    assert last is not None
    chord = scans[-1].origin_world - scans[-21].origin_world
    assert last.heading_rad == pytest.approx(math.atan2(chord[1], chord[0]))
    assert last.heading_rad == pytest.approx(0.3 + 0.01 * 19, abs=0.02)  # the middle's yaw


def test_builder_follows_the_vehicle_heading_in_a_yawed_tunnel() -> None:
    section = CrossSection("ellipse", 4.0, 3.0)
    path = [(1.0, 0.2, DEPTH_Z + 0.1), (8.0, 0.2, DEPTH_Z + 0.1)]
    yaw = 12 * CFG.sector_rad

    def last_descriptor(scans: list[RadialScan]) -> ScanContext:
        builder = ScanContextBuilder()
        results = [builder.add_scan(s) for s in scans]
        last = results[-1]
        assert last is not None
        return last

    scans = scans_along(straight(section, 10.0, rough_seed=2), path)
    moved_scans = scans_along(
        straight(section, 10.0, rough_seed=2, yaw_rad=yaw, translation=(30.0, -12.0, 0.0)), path
    )
    base = last_descriptor(scans)
    moved = last_descriptor(moved_scans)
    assert moved.heading_rad == pytest.approx(base.heading_rad + yaw)
    d, s = scan_context_distance(base, moved)
    assert d < 0.01
    assert s == 0  # egocentric: the heading turned with the tunnel
    # Binned in world axes instead, the moved tunnel is the base turned by +12 sectors.
    start = moved_scans[-1].path_m - CFG.window_m - 1e-9  # the builder's last window
    points = np.concatenate([sc.points_world for sc in moved_scans if sc.path_m >= start])
    world_axes = scan_context_from_points(points, moved.centre_world, base.heading_rad, CFG)
    assert world_axes is not None
    assert scan_context_distance(base, world_axes)[1] == 12


# --- ring-key index ---------------------------------------------------------------------------


def test_index_with_all_candidates_finds_the_exact_best_match() -> None:
    rng = np.random.default_rng(11)
    references = [from_matrix(m) for m in random_matrices(rng, 40, (20, 60), 0.7)[2:]]
    queries = [from_matrix(m) for m in random_matrices(rng, 12, (20, 60), 0.7)[2:]]
    index = RingKeyIndex(references)
    dist, shift = pairwise_scan_context(queries, references)
    matches = index.query_many(queries, candidates=len(references))
    for row, match in enumerate(matches):
        assert match is not None
        best = int(np.argmin(dist[row]))
        assert match.index == best
        assert match.distance == pytest.approx(dist[row, best], abs=1e-9)
        assert match.shift == shift[row, best]
        assert sorted(match.candidates) == list(range(len(references)))
    assert matches == [index.query(q, candidates=100) for q in queries]


def test_index_finds_the_near_duplicate_among_distractors() -> None:
    rng = np.random.default_rng(5)
    scenes: list[
        FloatArray
    ] = []  # tubes 1.5-4.2 m in radius, with and without a branch, then clutter
    for radius in 1.5 + 0.3 * np.arange(10):
        for branch in (False, True):
            pts = tube_points(radius=radius, branch=branch, seed=len(scenes))
            scenes.append(rotate_about_z(pts, CENTRE, rng.uniform(0.0, 2.0 * math.pi)))
    scenes += [random_cloud(rng, 2000) for _ in range(20)]
    references = [descriptor(p) for p in scenes]
    target, k = 13, 9  # radius 3.3 m with a branch: no symmetry, one best shift
    revisit = scenes[target] + rng.normal(0.0, 0.003, scenes[target].shape)
    query = descriptor(rotate_about_z(revisit, CENTRE, k * CFG.sector_rad))
    index = RingKeyIndex(references)
    match = index.query(query)
    assert match is not None
    assert match.index == target
    assert len(match.candidates) == CFG.candidates
    assert match.candidates[0] == target
    # The reference is the query turned back by k sectors.
    assert match.shift == (-k) % CFG.sectors
    assert match.distance < 1e-3
    dist, _ = pairwise_scan_context([query], references)
    assert np.sort(dist[0])[1] > 10 * match.distance  # the distractors are clearly farther
    assert index.query(query) == match  # deterministic
    assert index.query_many([query, query]) == [match, match]
    assert RingKeyIndex([]).query(query) is None


# --- bad input --------------------------------------------------------------------------------


def test_nan_centre_and_heading_are_rejected_with_the_field_named() -> None:
    points = random_cloud(np.random.default_rng(1))
    with pytest.raises(PerceptionInputError, match="centre_world") as err:
        scan_context_from_points(points, [0.0, np.nan, 0.0], 0.0)
    assert err.value.field == "centre_world"
    with pytest.raises(PerceptionInputError) as err:
        scan_context_from_points(points, CENTRE, math.inf)
    assert err.value.field == "heading_rad"
    with pytest.raises(PerceptionInputError) as err:
        scan_context_from_points(points[:, :2], CENTRE, 0.0)
    assert err.value.field == "points_world"


def test_nan_points_are_dropped_and_counted() -> None:
    rng = np.random.default_rng(2)
    points = random_cloud(rng, 800)
    dirty = points.copy()
    bad = rng.choice(len(points), 37, replace=False)
    dirty[bad[:20], 0] = np.nan
    dirty[bad[20:], 2] = np.inf
    clean = descriptor(np.delete(points, bad, axis=0))
    sc = descriptor(dirty)
    assert sc.points_non_finite == 37
    assert sc.points == len(points) - 37
    assert np.array_equal(sc.matrix, clean.matrix)
    assert scan_context_from_points(points[:50], CENTRE, 0.0) is None  # below min_points
    far = points + np.array([50.0, 0.0, 0.0])  # nothing within max_radius_m
    assert scan_context_from_points(far, CENTRE, 0.0) is None


def test_config_is_strict() -> None:
    with pytest.raises(ValidationError):
        ScanContextConfig(ring=20)  # type: ignore[call-arg]
    with pytest.raises(ValidationError):
        ScanContextConfig(sectors=1)
    assert ScanContextConfig().shape == (20, 60)

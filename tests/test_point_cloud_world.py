"""Worlds from point clouds of tunnel walls: geometry, the centre-line graph, bad input.

The graph extraction is checked where the answer is known exactly: wall points are
sampled from procedural mines (rays cast from their tunnels and stopes, thinned to the
density of the real scan) and the graph extracted from them is compared with the
mine's own graph.
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray
from pydantic import ValidationError

from hil.errors import WorldError
from hil.world.cave import CaveSpec, build_cave, generate_cave_network
from hil.world.graph import GraphEdge, GraphNode, NodeKind, TunnelGraph
from hil.world.grid_world import GridWorld
from hil.world.mine import MineSpec, build_mine, generate_mine_network
from hil.world.point_cloud import (
    PointCloudWorldSpec,
    build_point_cloud_world,
    compare_graphs,
    sparse_grid_from_dense,
    world_from_points,
)
from hil.world.scanner import scanner_points

FloatArray = NDArray[np.float64]
DATA = Path(__file__).resolve().parents[1] / "missions" / "data" / "mine_pcr"
REAL_ENTRY = (-10.0, 3.0, 0.2)  # in the main drift, 6 m from the west end of the scan


def tube_points(n: int, radius: float = 2.0, length: float = 30.0, seed: int = 0) -> FloatArray:
    """Points on the wall of an open tube along x (from 0 to ``length``), at random."""
    rng = np.random.default_rng(seed)
    theta = rng.uniform(0.0, 2.0 * np.pi, n)
    x = rng.uniform(0.0, length, n)
    out: FloatArray = np.stack([x, radius * np.cos(theta), radius * np.sin(theta)], axis=1)
    return out


@pytest.fixture(scope="module")
def tube() -> GridWorld:
    # 8000 points on 377 m^2 of wall: one every 0.22 m, as sparse as the real scan.
    return world_from_points(tube_points(8000), entry_world=(15.0, 0.3, -0.2))


# ------------------------------------------------------------------------ geometry


def test_tube_ray_casting_matches_the_analytic_wall(tube: GridWorld) -> None:
    rng = np.random.default_rng(1)
    n = 400
    r0 = rng.uniform(0.0, 1.2, n)
    a0 = rng.uniform(0.0, 2.0 * np.pi, n)
    origins = np.stack([rng.uniform(6.0, 24.0, n), r0 * np.cos(a0), r0 * np.sin(a0)], axis=1)
    phi = rng.uniform(0.0, 2.0 * np.pi, n)
    tilt = rng.uniform(-0.5, 0.5, n)  # off the cross-section plane, too
    dirs = np.stack([np.sin(tilt), np.cos(tilt) * np.cos(phi), np.cos(tilt) * np.sin(phi)], axis=1)
    # Range to the cylinder y^2 + z^2 = 4 along each ray.
    a = dirs[:, 1] ** 2 + dirs[:, 2] ** 2
    b = origins[:, 1] * dirs[:, 1] + origins[:, 2] * dirs[:, 2]
    c = origins[:, 1] ** 2 + origins[:, 2] ** 2 - 4.0
    expected = (-b + np.sqrt(b * b - a * c)) / a
    got = tube.cast_rays(origins, dirs, 20.0)
    err = got - expected
    half = 0.5 * tube.grid.resolution_m
    assert np.all(np.abs(err) < half), float(np.abs(err).max())
    assert abs(float(np.mean(err))) < 0.25 * half


def test_tube_water_is_inside_the_wall_and_capped_at_the_open_ends(tube: GridWorld) -> None:
    on_axis = np.stack([np.linspace(2.0, 28.0, 27), np.zeros(27), np.zeros(27)], axis=1)
    assert np.all(tube.in_water(on_axis))
    outside = np.array(
        [[15.0, 2.4, 0.0], [15.0, 0.0, -2.5], [10.0, 3.0, 3.0], [-2.0, 0.0, 0.0], [33, 0, 0]]
    )
    assert not np.any(tube.in_water(outside))
    assert np.allclose(tube.tether_world, [15.0, 0.3, -0.2])
    assert tube.build_info["dropped_nonfinite"] == 0
    assert tube.grid.blocks.dtype == np.float32


def test_tube_graph_is_one_tunnel_through_the_tether(tube: GridWorld) -> None:
    g = tube.graph
    assert len(g.junctions) == 0
    assert len(g.dead_ends) == 2
    assert g.nodes["tether"].kind == "tether"
    assert g.degree("tether") == 2
    assert g.loop_count() == 0
    assert 24.0 < g.total_length_m < 32.0
    for node in g.dead_ends:
        assert float(np.hypot(node.position_world[1], node.position_world[2])) < 1.5


def test_sparse_grid_from_dense_keeps_values_and_drops_rock_blocks() -> None:
    ax = np.arange(40) * 0.25
    x, y, z = np.meshgrid(ax, ax, ax, indexing="ij")
    dense = 2.0 - np.sqrt((x - 4.0) ** 2 + (y - 4.0) ** 2 + (z - 4.0) ** 2)
    grid = sparse_grid_from_dense(dense, (0.0, 0.0, 0.0), 0.25, band_m=1.0)
    pts = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)[::37]
    assert np.allclose(grid.sdf(pts), np.clip(dense.ravel()[::37], -1.0, 1.0), atol=1e-5)
    assert grid.in_water([[4.0, 4.0, 4.0]])[0]
    assert not grid.in_water([[0.5, 0.5, 0.5]])[0]
    assert 0 < grid.blocks.shape[0] < 5 * 5 * 5


# ------------------------------------------------------------------ the real scan


@pytest.fixture(scope="module")
def real() -> GridWorld:
    spec = PointCloudWorldSpec(
        name="mine-pcr", path="mine_drifts.pcd", entry_world=REAL_ENTRY, depth_offset_m=30.0
    )
    return build_point_cloud_world(spec, DATA)


def test_real_scan_builds_with_the_entry_in_water_at_the_requested_depth(
    real: GridWorld,
) -> None:
    assert np.allclose(real.tether_world, [REAL_ENTRY[0], REAL_ENTRY[1], -30.0])
    assert real.in_water(real.tether_world[None, :])[0]
    assert real.spec["kind"] == "point_cloud"
    assert real.spec["depth_offset_m"] == 30.0
    info = real.build_info
    used = info["points_used"] + info["dropped_isolated"] + info["interior_points_dropped"]
    assert used == 41_238
    # returns standing inside the flood (a second scan a metre off, strays) are dropped
    assert 2_000 < info["interior_points_dropped"] < 12_000
    assert info["dropped_isolated"] < 50
    assert info["z_shift_m"] == pytest.approx(-30.2)
    # Drifts 4-5 m across (about 14 m^2 of section): 600 m of them hold 5,000-10,000 m^3.
    assert 5_000 < info["water_volume_m3"] < 10_000
    assert real.grid.memory_bytes < 50e6
    # A sonar in the main drift sees the walls a couple of metres away.
    up = real.cast_rays(real.tether_world[None, :], [[0.0, 0.0, 1.0]], 30.0)[0]
    assert 1.0 < up < 4.0


def test_real_scan_graph_has_the_drifts_cross_cuts_stubs_and_one_loop(real: GridWorld) -> None:
    g = real.graph
    print(
        f"\nreal scan: {len(g.junctions)} junctions, {len(g.dead_ends)} dead ends, "
        f"{g.loop_count()} loop(s), {g.total_length_m:.0f} m of tunnel, "
        f"{real.build_info['water_volume_m3']:.0f} m^3, {real.grid.memory_bytes / 1e6:.1f} MB"
    )
    assert g.components() == 1
    assert g.loop_count() == 1
    assert 6 <= len(g.junctions) <= 12
    assert 6 <= len(g.dead_ends) <= 14
    assert 550.0 < g.total_length_m < 800.0
    # The main drift runs some 300 m east from the entry: the tether reaches its far end.
    far = max(g.nodes.values(), key=lambda n: n.position_world[0])
    route = g.shortest_path("tether", far.id)
    length = sum(
        min(e.length_m for e in g.edges if {e.a, e.b} == {a, b}) for a, b in pairwise(route)
    )
    assert 270.0 < length < 360.0
    for node in g.nodes.values():
        assert real.in_water(node.position_world[None, :])[0], node.id


# ----------------------------------------------------------- procedural mines


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 3, 7])
def test_graph_extracted_from_a_sampled_mine_matches_its_ground_truth(seed: int) -> None:
    spec = MineSpec(seed=seed, target_length_m=300.0, resolution_m=0.25)
    truth = build_mine(spec)
    points = scanner_points(truth, generate_mine_network(spec).rooms, seed=seed)
    got = world_from_points(points, entry_world=truth.tether_world, resolution_m=0.25)
    cmp = compare_graphs(truth.graph, got.graph, tolerance_m=2.0)
    print(f"\nmine seed {seed}: {len(points)} points; {cmp.summary()}")
    assert cmp.matches, cmp.summary()
    assert got.graph.nodes["tether"].kind == "tether"
    assert got.graph.degree("tether") == 1
    assert max(cmp.junction_errors_m) < 2.0
    assert got.in_water(truth.tether_world[None, :])[0]


@pytest.mark.slow
def test_graph_extracted_from_a_sampled_cave_matches_its_ground_truth() -> None:
    """Caves (wide meandering passages) over ten seeds: the junction, dead-end and loop
    counts are right on nine and the graph matches at 2 m (every junction within 2 m)
    on eight (on three before junctions were put on their through passage, on five
    before the side passage's mouth was found from the walls)."""
    counts_right = within = 0
    for seed in range(10):
        spec = CaveSpec(
            seed=seed,
            target_length_m=300,
            branches=1,
            loops=1,
            chambers=0,
            width_m=(3, 7),
            height_m=(2.5, 5),
        )
        truth = build_cave(spec)
        points = scanner_points(truth, generate_cave_network(spec).rooms, seed=seed)
        got = world_from_points(points, entry_world=truth.tether_world, resolution_m=0.25)
        cmp = compare_graphs(truth.graph, got.graph, tolerance_m=2.0)
        print(f"\ncave seed {seed}: {cmp.summary()}")
        counts_right += (
            cmp.truth_junctions == cmp.extracted_junctions
            and cmp.truth_dead_ends == cmp.extracted_dead_ends
            and cmp.truth_loops == cmp.extracted_loops
        )
        within += cmp.matches
    assert counts_right >= 9
    assert within >= 8


def _line_graph(points: Sequence[Sequence[float]], edges: list[tuple[int, int]]) -> TunnelGraph:
    p = [np.asarray(x, dtype=np.float64) for x in points]
    nodes = []
    for i in range(len(p)):
        degree = sum(i in e for e in edges)
        kind: NodeKind = "junction" if degree >= 3 else "dead_end" if degree == 1 else "bend"
        nodes.append(GraphNode(f"n{i}", p[i], kind))
    return TunnelGraph(
        nodes, [GraphEdge(f"n{a}", f"n{b}", np.stack([p[a], p[b]])) for a, b in edges]
    )


def test_compare_graphs_tells_a_match_from_a_moved_or_missing_junction() -> None:
    pts = [(0, 0, 0), (10, 0, 0), (20, 0, 0), (10, 8, 0), (10, -8, 0)]
    truth = _line_graph(pts, [(0, 1), (1, 2), (1, 3), (3, 4)])
    same = compare_graphs(truth, truth)
    assert same.matches
    assert same.same_structure
    assert max(same.junction_errors_m) == 0.0
    moved = _line_graph([(0, 0, 0), (12.5, 0, 0), *pts[2:]], [(0, 1), (1, 2), (1, 3), (3, 4)])
    far = compare_graphs(truth, moved, tolerance_m=2.0)
    assert far.same_structure
    assert not far.matches
    assert far.junction_errors_m == pytest.approx((2.5,))
    fewer = compare_graphs(truth, _line_graph(pts[:3], [(0, 1), (1, 2)]))
    assert not fewer.matches
    assert fewer.extracted_junctions == 0
    assert fewer.junction_errors_m == (float("inf"),)


# ---------------------------------------------------------------------- bad input


def test_entry_outside_the_water_is_named_with_its_value() -> None:
    points = tube_points(8000)
    for entry in ([15.0, 0.0, 3.0], [15.0, 2.3, 0.0]):  # deep in the rock, just behind the wall
        with pytest.raises(WorldError) as info:
            world_from_points(points, entry_world=entry, resolution_m=0.5)
        assert info.value.field == "entry_world"
        assert info.value.value == tuple(entry)
    with pytest.raises(WorldError, match="outside the point cloud") as info:
        world_from_points(points, entry_world=[500.0, 0.0, 0.0], resolution_m=0.5)
    assert info.value.field == "entry_world"
    with pytest.raises(WorldError, match="finite") as info:
        world_from_points(points, entry_world=[np.nan, 0.0, 0.0])
    assert info.value.field == "entry_world"


def test_empty_and_malformed_clouds_are_rejected() -> None:
    for bad in (np.empty((0, 3)), np.zeros((10, 2)), [[1.0, 2.0, 3.0]], np.full((50, 3), np.nan)):
        with pytest.raises(WorldError) as info:
            world_from_points(bad, entry_world=(0.0, 0.0, 0.0))
        assert info.value.field == "points_xyz"


def test_non_finite_points_are_dropped_and_counted() -> None:
    points = tube_points(8000)
    points[::100, 1] = np.nan
    points[5, 2] = np.inf
    world = world_from_points(points, entry_world=(15.0, 0.3, -0.2), resolution_m=0.5)
    assert world.build_info["dropped_nonfinite"] == 81
    assert world.in_water([[15.0, 0.0, 0.0]])[0]


def test_spec_is_strict_and_resolves_paths_against_the_base_dir(tmp_path: Path) -> None:
    with pytest.raises(ValidationError):
        PointCloudWorldSpec.model_validate(
            {"kind": "point_cloud", "path": "x.pcd", "entry_world": [0, 0, 0], "colour": 1}
        )
    with pytest.raises(ValidationError):
        PointCloudWorldSpec(path="x.pcd", entry_world=(0, 0, 0), resolution_m=0.0)
    spec = PointCloudWorldSpec(path="missing.pcd", entry_world=(0, 0, 0))
    with pytest.raises(WorldError, match="no such file") as info:
        build_point_cloud_world(spec, tmp_path)
    assert info.value.source == str(tmp_path / "missing.pcd")


def test_the_same_points_give_the_same_world() -> None:
    points = tube_points(6000, seed=4)
    a = world_from_points(points, entry_world=(15.0, 0.0, 0.0), resolution_m=0.5)
    b = world_from_points(points, entry_world=(15.0, 0.0, 0.0), resolution_m=0.5)
    assert np.array_equal(a.grid.blocks, b.grid.blocks)
    assert np.array_equal(a.grid.block_index, b.grid.block_index)
    assert a.graph.to_dict() == b.graph.to_dict()


@pytest.mark.slow
def test_the_vehicle_drives_through_the_real_mine_without_touching(real: GridWorld) -> None:
    """The entrance drift is where the scan's clutter used to block the vehicle."""
    from hil.route import RouteFollower, make_route
    from hil.simulator import Simulator, SimulatorConfig

    cfg = SimulatorConfig()
    follower = RouteFollower(make_route(real.graph, "auto"), cfg.vehicle, 0.5, real)
    sim = Simulator(real, cfg, 1)
    while sim.clock.now_s < 200.0:
        sim.step(follower.command(sim.vehicle.state, sim.clock.now_ns))
    assert follower.progress_m > 60.0
    assert sim.vehicle.collisions == 0

"""Routes, the simulate use case and its MCAP, world specs, survey worlds, the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from worlds import t_junction

from hil.errors import WorldError
from hil.log.mcap_log import read_messages, read_metadata, summary
from hil.route import RouteFollower, make_route, split_at_reversals
from hil.run_sim import simulate
from hil.simulator import Simulator, SimulatorConfig
from hil.world.mine import MineSpec, build_mine
from hil.world.spec import load_world, load_world_spec
from minefish.core.errors import InvalidInputError
from minefish.vehicle.messages import GroundTruth, RadialSonarScan

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def tiny_mine():
    return build_mine(
        MineSpec(seed=4, target_length_m=120, loops=0, dead_end_headings=1, stopes=0, collapses=0)
    )


def test_auto_route_covers_every_tunnel_and_returns(tiny_mine) -> None:
    g = tiny_mine.graph
    route = make_route(g, "auto")
    assert sorted({i for i, _ in route.legs}) == list(range(len(g.edges)))
    assert route.nodes[0] == route.nodes[-1] == "tether"
    assert route.length_m == pytest.approx(2 * g.total_length_m, rel=1e-9)


def test_route_through_named_nodes_and_bad_nodes() -> None:
    g = t_junction().graph
    route = make_route(g, ["north", "east"])
    assert route.nodes == ["tether", "j", "north", "j", "east"]
    with pytest.raises(WorldError, match="no such graph node"):
        make_route(g, ["nowhere"])
    with pytest.raises(WorldError, match="auto"):
        make_route(g, "everywhere")


def test_reversals_split_the_route() -> None:
    pts = np.array([[0, 0, 0], [5, 0, 0], [10, 0, 0], [5, 0, 0], [5, 5, 0]], dtype=float)
    legs = split_at_reversals(pts)
    assert len(legs) == 2
    assert np.allclose(legs[0][-1], [10, 0, 0])


def test_follower_drives_the_whole_route_without_collisions(tiny_mine) -> None:
    sim = Simulator(tiny_mine, SimulatorConfig(), 3)
    follower = RouteFollower(make_route(tiny_mine.graph, "auto"), sim.config.vehicle)
    while not follower.done and sim.clock.now_s < 1500:
        sim.step(follower.command(sim.vehicle.state, sim.clock.now_ns))
    assert follower.done
    assert sim.vehicle.collisions == 0
    assert np.linalg.norm(sim.vehicle.state.position - tiny_mine.tether_world) < 1.0


def test_simulate_writes_a_complete_reproducible_mcap(tiny_mine, tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    s = simulate(tiny_mine, a, seed=9, max_sim_time_s=60.0)
    simulate(tiny_mine, b, seed=9, max_sim_time_s=60.0)
    assert a.read_bytes() == b.read_bytes()
    assert not s.completed
    assert s.sim_time_s == pytest.approx(60.0)
    info = summary(a)
    assert info["complete"]
    for topic in (
        "/sensors/imu",
        "/sensors/depth",
        "/sensors/tilt",
        "/sensors/horizontal_sonar",
        "/sensors/radial_sonar",
        "/ground_truth/state",
        "/commands/thrusters",
        "/ground_truth/pose",
        "/tf",
        "/radial_sonar/points",
        "/world/graph",
        "/log",
    ):
        assert info["message_counts"].get(topic, 0) > 0, topic
    meta = read_metadata(a)
    assert meta["minefish.run"]["seed"] == "9"
    assert json.loads(meta["minefish.world_spec"]["json"])["seed"] == 4
    msgs = list(read_messages(a))
    assert sum(isinstance(m, RadialSonarScan) for m in msgs) == 30
    gt = [m for m in msgs if isinstance(m, GroundTruth)]
    assert gt[-1].path_m > 10.0


def test_bad_route_leaves_no_file(tiny_mine, tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    with pytest.raises(WorldError):
        simulate(tiny_mine, out, seed=1, route=["L0_9_9"])
    assert not out.exists()
    assert not (tmp_path / "run.mcap.partial").exists()


def test_world_spec_errors_name_file_line_and_field(tmp_path: Path) -> None:
    bad = tmp_path / "w.yaml"
    bad.write_text("kind: mine\nseed: 1\nwidth_m: [4, 2]\n")
    with pytest.raises(InvalidInputError, match=r"w\.yaml: line 3: width_m"):
        load_world_spec(bad)
    bad.write_text("kind: mine\nlevelz: 2\n")
    with pytest.raises(InvalidInputError, match=r"line 2: levelz: Extra inputs"):
        load_world_spec(bad)
    bad.write_text("kind: volcano\n")
    with pytest.raises(InvalidInputError, match="kind"):
        load_world_spec(bad)
    bad.write_text("kind: mine\nseed: [1\n")
    with pytest.raises(InvalidInputError, match="invalid YAML"):
        load_world_spec(bad)
    with pytest.raises(InvalidInputError, match="no such file"):
        load_world_spec(tmp_path / "missing.yaml")


def test_seed_override_is_recorded() -> None:
    w = load_world(REPO / "missions" / "worlds" / "mine_small.yaml", seed=77)
    assert w.seed == 77
    assert w.spec["seed"] == 77


def test_survey_world_keeps_the_survey_topology() -> None:
    w = load_world(REPO / "missions" / "worlds" / "cave_suhadolca.yaml")
    g = w.graph
    assert len(g.junctions) == 13
    assert g.loop_count() == 5
    assert all(w.in_water(n.position_world[None])[0] for n in g.nodes.values())
    # a diving survey: depths come from the gauge (0.2 - 51 m in this cave)
    depths = [-n.position_world[2] for n in g.nodes.values()]
    assert min(depths) >= 0.0
    assert max(depths) < 60.0


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "minefish", "-q", *args],
        capture_output=True,
        text=True,
        check=False,
        cwd=REPO,
    )


def test_cli_simulate_and_world_show(tmp_path: Path) -> None:
    spec = tmp_path / "w.yaml"
    spec.write_text("kind: mine\nseed: 2\ntarget_length_m: 100\nloops: 0\nstopes: 0\n")
    out = tmp_path / "run.mcap"
    r = run_cli("simulate", str(spec), "--out", str(out), "--max-sim-time", "20")
    assert r.returncode == 0, r.stderr
    assert out.exists()
    assert "time limit" in r.stdout
    png = tmp_path / "w.png"
    r = run_cli("world", "show", str(spec), "--out", str(png))
    assert r.returncode == 0, r.stderr
    assert png.read_bytes()[:4] == b"\x89PNG"
    cfg = tmp_path / "sim.yaml"
    # the ideal profile's IMU: exactly one sample per ms, no latency or jitter to lose one
    cfg.write_text(
        "profile: ideal\nsensors:\n  horizontal_sonar:\n    faults:\n      outages: [[0, 1000]]\n"
    )
    r = run_cli(
        "simulate", str(spec), "--out", str(out), "--max-sim-time", "10", "--config", str(cfg)
    )
    assert r.returncode == 0, r.stderr
    counts = summary(out)["message_counts"]
    assert "/sensors/horizontal_sonar" not in counts
    assert counts["/sensors/imu"] == 1000
    bad = run_cli("simulate", str(spec), "--out", str(out), "--route", "L0_99_99")
    assert bad.returncode == 2
    assert "L0_99_99" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1


def test_two_runs_share_their_start_then_part(tmp_path: Path) -> None:
    from hil.scenarios import SHARED_M, two_runs_world

    world = two_runs_world(3)
    g = world.graph
    assert {n.kind for n in g.nodes.values()} == {"tether", "junction", "dead_end"}
    ref = make_route(g, ["reference_end"])
    qry = make_route(g, ["query_end"])
    assert ref.nodes[:2] == qry.nodes[:2] == ["tether", "fork"]
    assert ref.length_m > qry.length_m
    shared = make_route(g, ["fork"]).length_m
    assert shared == pytest.approx(SHARED_M, abs=5.0)
    # ...and the two branches never come close to one another
    far = [e for e in g.edges if "fork" in (e.a, e.b) and "tether" not in (e.a, e.b)]
    a, b = far[0].polyline_world[8:], far[1].polyline_world[8:]
    gap = np.min(np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2))
    assert gap > 15.0
    r = run_cli(
        "simulate",
        "--scenario",
        "two-runs",
        "--out",
        str(tmp_path / "two"),
        "--seed",
        "3",
        "--max-sim-time",
        "15",
    )
    assert r.returncode == 0, r.stderr
    for name in ("reference", "query"):
        info = summary(tmp_path / "two" / f"{name}.mcap")
        assert info["complete"]
        assert info["message_counts"]["/sensors/radial_sonar"] >= 7


def test_bench_sim_quick_reports_its_figures(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    r = run_cli("bench", "sim", "--quick", "--json", str(out))
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    for key in ("rays_per_second", "realtime_factor", "world_build_s", "peak_memory_mb"):
        assert data[key] > 0, key
    assert data["profile"] == "realistic"  # the benchmarks' default, as every command's
    assert "sim time / wall time" in r.stdout

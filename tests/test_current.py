"""Water that moves (hil.world.current): still water is the old vehicle exactly, a
current carries an unpowered vehicle with it, a spring's discharge flows along the
passages at Q / A toward the tether, turbulence is seeded and has its sigma, and the
run's log records the current."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError
from worlds import DEPTH_Z, network_world, straight_tunnel

from hil.errors import WorldError
from hil.simulator import Simulator, SimulatorConfig
from hil.vehicle import Vehicle, VehicleConfig, VehicleState
from hil.world.current import CurrentField, CurrentSpec, cross_section_area, world_current_spec
from hil.world.graph import GraphNode, TunnelGraph
from hil.world.grid_world import GridWorld, rasterise
from hil.world.network import Network, Passage
from hil.world.primitives import Section
from minefish.vehicle.messages import GroundTruth, ThrusterCommand

MISSIONS = Path(__file__).resolve().parents[1] / "missions"
STILL_HULL = VehicleConfig(net_buoyancy_n=0.0)  # neutrally buoyant: no rise to mask drift


class _OpenWater:
    """No walls anywhere; a graph of the tether alone."""

    name = "open water"
    seed = None
    graph = TunnelGraph([GraphNode("tether", np.array([0.0, 0.0, -10.0]), "tether")], [])
    tether_world = np.array([0.0, 0.0, -10.0])

    def sdf(self, points: Any) -> Any:
        return np.full(np.asarray(points).reshape(-1, 3).shape[0], 1e6)

    def in_water(self, points: Any) -> Any:
        return np.ones(np.asarray(points).reshape(-1, 3).shape[0], dtype=bool)

    def cast_rays(self, origins: Any, directions: Any, max_range_m: float) -> Any:
        return np.full(np.asarray(origins).reshape(-1, 3).shape[0], np.inf)


def _run(sim: Simulator, seconds: float, command: tuple[float, ...] = (0, 0, 0, 0)) -> list[Any]:
    out: list[Any] = []
    for _ in range(round(seconds / 0.1)):
        out += sim.step(ThrusterCommand(sim.clock.now_ns, *command))
    return out


def _with_current(world: GridWorld, **current: Any) -> GridWorld:
    """``world`` as if its spec set ``current``."""
    return dataclasses.replace(world, spec={**world.spec, "current": current})


# ------------------------------------------------------------------ still water


def test_still_water_is_the_vehicle_without_a_current_exactly() -> None:
    world = straight_tunnel()
    start = VehicleState(10.0, 0.0, DEPTH_Z, 0.0)
    cfg = SimulatorConfig(profile="realistic")  # thrust noise, lag, trims: every path

    def trace(sim: Simulator) -> list[str]:
        msgs = []
        for k in range(150):
            cmd = (0.5, 0.2 * math.sin(k / 9), -0.1, 0.1 * math.cos(k / 5))
            msgs += [repr(m) for m in sim.step(ThrusterCommand(sim.clock.now_ns, *cmd))]
        return [*msgs, repr(sim.vehicle.state)]

    base = trace(Simulator(world, cfg, 4, start))
    assert trace(Simulator(world, cfg, 4, start, current=CurrentSpec())) == base
    assert trace(Simulator(_with_current(world), cfg, 4, start)) == base
    still = Simulator(world, cfg, 4, start, current=CurrentSpec(uniform_mps=(0.0, -0.0, 0.0)))
    assert still.current.is_still
    assert trace(still) == base
    assert not still.current_at_vehicle.any()
    # and a current, however small, is felt (the comparison above could fail)
    moving = Simulator(world, cfg, 4, start, current=CurrentSpec(uniform_mps=(1e-3, 0.0, 0.0)))
    assert trace(moving) != base


def test_a_zero_current_takes_the_still_water_path_of_the_vehicle() -> None:
    world = straight_tunnel()

    def states(current: Any) -> list[VehicleState]:
        v = Vehicle(VehicleConfig(), VehicleState(10.0, 0.0, DEPTH_Z, 0.3))
        out = []
        for k in range(50):
            v.advance((0.6, 0.1, 0.05, 0.2 * (k % 3 - 1)), 0, 10, 0.01, world, current)
            out.append(v.state)
        return out

    assert states(None) == states((0.0, 0.0, 0.0)) == states(np.zeros(3))
    assert states(None) != states((0.0, 0.0, 1e-6))


def test_worlds_are_still_by_default_and_the_spec_is_strict() -> None:
    from hil.world.spec import parse_world_spec

    for kind in ("mine", "cave"):
        spec = parse_world_spec({"kind": kind})
        assert spec.current == CurrentSpec()  # type: ignore[attr-defined]
        assert spec.current.is_still  # type: ignore[attr-defined]
    spec = parse_world_spec({"kind": "cave", "current": {"discharge_m3s": 1.5}})
    assert spec.current.discharge_m3s == 1.5  # type: ignore[attr-defined]
    with pytest.raises(WorldError, match="current"):
        parse_world_spec({"kind": "mine", "current": {"discharge": 1.0}})
    for bad in ({"discharge_m3s": -1.0}, {"uniform_mps": (0, 0, 9)}, {"turbulence_mps": -0.1}):
        with pytest.raises(ValidationError):
            CurrentSpec.model_validate(bad)
    assert world_current_spec(straight_tunnel()) == CurrentSpec()  # a spec-less world


# -------------------------------------------------------------- uniform current


def test_a_uniform_current_carries_an_unpowered_vehicle_with_it() -> None:
    flow = (0.12, 0.16, 0.0)  # 0.2 m/s, across the hull (the vehicle faces 40 degrees off)
    sim = Simulator(
        _OpenWater(),  # type: ignore[arg-type]
        SimulatorConfig(vehicle=STILL_HULL),
        1,
        VehicleState(0.0, 0.0, -10.0, math.radians(40.0)),
        current=CurrentSpec(uniform_mps=flow),
    )
    truth = [m for m in _run(sim, 40.0) if isinstance(m, GroundTruth)]
    early = truth[5].velocity_world  # 0.1 s in: the water has barely got hold of it
    assert float(np.linalg.norm(early)) < 0.1
    late = np.array([m.velocity_world for m in truth if m.stamp_ns > 30e9])
    assert np.allclose(late, flow, atol=2e-3), late.mean(axis=0)
    drift = (truth[-1].position_world - truth[-100].position_world) / (
        (truth[-1].stamp_ns - truth[-100].stamp_ns) * 1e-9
    )
    assert np.allclose(drift, flow, atol=2e-3)
    assert abs(sim.vehicle.state.yaw - math.radians(40.0)) < 1e-9  # a current turns nothing
    assert np.array_equal(sim.current_at_vehicle, flow)  # the ground truth's current


def test_a_vehicle_holding_station_against_a_current_needs_thrust() -> None:
    """Surge into a head current: the vehicle makes good its still-water speed less the
    current's (the drag is on the speed through the water)."""

    def speed_over_ground(current: float) -> float:
        sim = Simulator(
            _OpenWater(),  # type: ignore[arg-type]
            SimulatorConfig(vehicle=STILL_HULL),
            1,
            VehicleState(0.0, 0.0, -10.0, 0.0),
            current=CurrentSpec(uniform_mps=(current, 0.0, 0.0)),
        )
        _run(sim, 40.0, (0.5, 0.0, 0.0, 0.0))
        return sim.vehicle.state.u

    still = speed_over_ground(0.0)
    assert speed_over_ground(-0.15) == pytest.approx(still - 0.15, abs=2e-3)


# ------------------------------------------------------------- passage flow


def _series_world(wide: Section, narrow: Section) -> GridWorld:
    """tether -(wide, 40 m)- mid -(narrow, 40 m)- end, all at DEPTH_Z along x."""
    net = Network()
    for name, x in (("tether", 0.0), ("mid", 40.0), ("end", 80.0)):
        net.add_node(name, np.array([x, 0.0, DEPTH_Z]))
    for a, b, sec in (("tether", "mid", wide), ("mid", "end", narrow)):
        net.passages.append(Passage(a, b, np.stack([net.nodes[a], net.nodes[b]]), [sec, sec]))
    net.tether = "tether"
    return GridWorld(
        "series", 0, rasterise(net.primitives(), [], 0.2), net.graph(), net.nodes["tether"].copy()
    )


def test_a_drifting_vehicle_moves_downstream_at_the_discharge_over_the_section() -> None:
    world = straight_tunnel(length_m=100.0, width_m=6.0, height_m=4.0)
    discharge = 2.4
    field = CurrentField(CurrentSpec(discharge_m3s=discharge), world)
    assert (field.source, field.sink, field.route) == ("end", "tether", ["end", "tether"])
    area = float(cross_section_area(world, [(60.0, 0.0, DEPTH_Z)], [(1.0, 0.0, 0.0)])[0])
    assert area == pytest.approx(6.0 * 4.0, rel=0.03)  # the world measured: a 6 x 4 m drift
    sim = Simulator(
        _with_current(world, discharge_m3s=discharge),
        SimulatorConfig(vehicle=STILL_HULL),
        2,
        VehicleState(70.0, 0.0, DEPTH_Z, 0.0),
    )
    truth = [m for m in _run(sim, 40.0) if isinstance(m, GroundTruth)]
    late = np.array([m.velocity_world for m in truth if m.stamp_ns > 25e9])
    # toward the tether (the resurgence), at Q / A
    assert np.allclose(late, (-discharge / area, 0.0, 0.0), atol=1e-3), late.mean(axis=0)
    assert late[:, 0].mean() == pytest.approx(-0.1, rel=0.03)
    assert sim.vehicle.state.x < 70.0 - 0.08 * 20
    assert sim.current_at_vehicle[0] == pytest.approx(-discharge / area, rel=1e-6)


def test_the_flow_is_faster_where_the_passage_is_narrower() -> None:
    world = _series_world(Section("rectangle", 8.0, 4.0), Section("rectangle", 4.0, 3.0))
    q = 1.2
    field = CurrentField(CurrentSpec(discharge_m3s=q), world)
    pts = [(20.0, 0.0, DEPTH_Z), (60.0, 0.0, DEPTH_Z)]
    wide, narrow = field.velocity_world(pts, 0.0)
    assert wide[0] == pytest.approx(-q / 32.0, rel=0.03)
    assert narrow[0] == pytest.approx(-q / 12.0, rel=0.03)
    assert abs(narrow[0]) > 2.5 * abs(wide[0])
    assert np.allclose([wide[1:], narrow[1:]], 0.0, atol=1e-9)
    # across the section the same (plug flow), along the axis smooth
    off_axis = field.velocity_world([(20.0, 2.5, DEPTH_Z + 1.0)], 0.0)[0]
    assert np.allclose(off_axis, wide, rtol=0.02)
    xs = np.linspace(5.0, 75.0, 141)
    speed = -field.velocity_world(np.column_stack([xs, 0 * xs, 0 * xs + DEPTH_Z]), 0.0)[:, 0]
    step = np.diff(speed)
    assert np.all(step >= -1e-12)  # ever faster toward the narrow stretch (upstream here)
    assert step.max() < 0.4 * (speed[-1] - speed[0])  # interpolated: no one jump takes it
    # the recorded areas are the world's own
    on = np.isfinite(field.station_area_m2)
    assert on.all()
    assert field.describe()["area_m2_range"] == pytest.approx([12.0, 32.0], rel=0.05)


def test_the_discharge_takes_the_shortest_way_to_the_tether_and_side_branches_are_still() -> None:
    sec = Section("ellipse", 4.0, 4.0)
    world = network_world(
        {
            "tether": (0.0, 0.0, DEPTH_Z),
            "j": (20.0, 0.0, DEPTH_Z),
            "east": (45.0, 0.0, DEPTH_Z),
            "north": (20.0, 15.0, DEPTH_Z),
        },
        [("tether", "j"), ("j", "east"), ("j", "north")],
        sec,
        "tether",
    )
    east_pt, north_pt, main_pt = (35.0, 0.0, DEPTH_Z), (20.0, 10.0, DEPTH_Z), (10.0, 0.0, DEPTH_Z)
    field = CurrentField(CurrentSpec(discharge_m3s=1.0), world)
    assert field.route == ["east", "j", "tether"]  # the farthest node, 45 m of tunnel away
    east, north, main = field.velocity_world([east_pt, north_pt, main_pt], 0.0)
    area = math.pi * 2.0 * 2.0
    assert east[0] == pytest.approx(-1.0 / area, rel=0.05)
    assert main[0] == pytest.approx(-1.0 / area, rel=0.05)
    assert not north.any()
    named = CurrentField(CurrentSpec(discharge_m3s=1.0, source_node="north"), world)
    assert named.route == ["north", "j", "tether"]
    east, north, main = named.velocity_world([east_pt, north_pt, main_pt], 0.0)
    assert not east.any()
    assert north[1] == pytest.approx(-1.0 / area, rel=0.05)  # down the north branch
    assert main[0] == pytest.approx(-1.0 / area, rel=0.05)
    with pytest.raises(WorldError, match="source"):
        CurrentField(CurrentSpec(discharge_m3s=1.0, source_node="nowhere"), world)


# ---------------------------------------------------------------- turbulence


def test_turbulence_is_seeded_and_has_its_sigma_and_time_scale() -> None:
    spec = CurrentSpec(turbulence_mps=0.05, turbulence_tau_s=10.0)
    world = straight_tunnel()
    t = np.arange(0.0, 30_000.0, 1.0)

    def series(seed: int) -> np.ndarray:
        f = CurrentField(spec, world, np.random.default_rng(seed))
        return np.array([f.velocity_world([(5.0, 0.0, DEPTH_Z)], s)[0] for s in t])

    a, b, c = series(1), series(1), series(2)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    assert np.std(a) == pytest.approx(0.05, rel=0.08)
    assert np.abs(a.mean(axis=0)).max() < 0.01
    lag = 10  # one correlation time: e^-1
    rho = np.mean([np.corrcoef(a[:-lag, i], a[lag:, i])[0, 1] for i in range(3)])
    assert rho == pytest.approx(math.exp(-1.0), abs=0.08)
    # the same flow however it is sampled: sparse queries read the same process
    sparse = CurrentField(spec, world, np.random.default_rng(1))
    assert np.array_equal(sparse.velocity_world([(0.0, 0.0, 0.0)], 20_000.0)[0], a[20_000])
    with pytest.raises(ValueError, match="generator"):
        CurrentField(spec, world)


def test_the_simulator_draws_the_turbulence_from_its_seed() -> None:
    cfg = SimulatorConfig(vehicle=STILL_HULL)
    spec = CurrentSpec(uniform_mps=(0.05, 0.0, 0.0), turbulence_mps=0.03, turbulence_tau_s=20.0)

    def currents(seed: int) -> np.ndarray:
        sim = Simulator(
            _OpenWater(),  # type: ignore[arg-type]
            cfg,
            seed,
            VehicleState(0.0, 0.0, -10.0, 0.0),
            current=spec,
        )
        out = []
        for _ in range(100):
            sim.step(ThrusterCommand(sim.clock.now_ns, 0, 0, 0, 0))
            out.append(sim.current_at_vehicle.copy())
        return np.array(out)

    a, b, c = currents(5), currents(5), currents(6)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    assert np.all(np.abs(a - (0.05, 0.0, 0.0)) < 5 * 0.03)
    assert np.ptp(a, axis=0).min() > 0  # it moves


# ------------------------------------------------------------------- the log


def test_the_current_is_set_in_the_mission_world_and_recorded_in_the_log(tmp_path: Path) -> None:
    from hil.log.mcap_log import read_metadata
    from minefish.apps.mission import load_mission
    from minefish.apps.run import run_mission

    text = (MISSIONS / "short_loop.yaml").read_text()
    anchor = "  rubble_per_100m: 0\n"
    assert anchor in text  # the inline world's last line
    mission = tmp_path / "m.yaml"
    mission.write_text(
        text.replace(
            anchor,
            anchor + "  current:\n    uniform_mps: [0.03, -0.02, 0.0]\n    turbulence_mps: 0.01\n",
        )
    )
    loaded = load_mission(mission)
    spec = loaded.world_spec.current  # type: ignore[attr-defined]
    assert spec == CurrentSpec(uniform_mps=(0.03, -0.02, 0.0), turbulence_mps=0.01)
    m = loaded.mission
    short = m.model_copy(update={"limits": m.limits.model_copy(update={"duration_s": 3.0})})
    run_mission(dataclasses.replace(loaded, mission=short), tmp_path / "run")
    meta = read_metadata(tmp_path / "run" / "log.mcap")
    assert CurrentSpec.model_validate_json(meta["minefish.current"]["json"]) == spec
    assert '"current"' in meta["minefish.world_spec"]["json"]
    assert '"turbulence_mps": 0.01' in meta["minefish.current"]["field_json"]


def test_a_mission_current_replaces_the_worlds_and_the_truth_records_it(tmp_path: Path) -> None:
    from hil.log.mcap_log import read_messages, read_metadata
    from minefish.apps.mission import load_mission
    from minefish.apps.run import run_mission
    from minefish.vehicle.messages import CurrentTruth

    text = (MISSIONS / "short_loop.yaml").read_text()
    anchor = "  rubble_per_100m: 0\n"
    world_current = anchor + "  current: {uniform_mps: [0.5, 0.0, 0.0]}\n"
    mission = tmp_path / "m.yaml"
    mission.write_text(
        text.replace(anchor, world_current) + "current:\n  uniform_mps: [0.0, 0.04, 0.0]\n"
    )
    loaded = load_mission(mission)
    spec = CurrentSpec(uniform_mps=(0.0, 0.04, 0.0))
    assert loaded.world_spec.current == spec  # type: ignore[attr-defined]
    assert not hasattr(loaded.mission.stack_plan(), "current")  # the stack is not told
    m = loaded.mission
    short = m.model_copy(update={"limits": m.limits.model_copy(update={"duration_s": 2.0})})
    run_mission(dataclasses.replace(loaded, mission=short), tmp_path / "run")
    log = tmp_path / "run" / "log.mcap"
    assert CurrentSpec.model_validate_json(read_metadata(log)["minefish.current"]["json"]) == spec
    truth = list(read_messages(log, topics=[GroundTruth.topic]))
    flows = list(read_messages(log, topics=[CurrentTruth.topic]))
    assert len(flows) == len(truth) > 50  # one per ground-truth sample
    assert [f.stamp_ns for f in flows] == [t.stamp_ns for t in truth]
    np.testing.assert_allclose(
        np.array([f.velocity_world for f in flows]), [[0.0, 0.04, 0.0]] * len(flows)
    )

    # a bad current in the mission names the field
    mission.write_text(text + "current:\n  uniform_mps: [9.0, 0.0, 0.0]\n")
    with pytest.raises(Exception, match="current"):
        load_mission(mission)


def test_still_water_records_no_current_channel(tmp_path: Path) -> None:
    from hil.log.mcap_log import read_messages
    from hil.run_sim import simulate
    from minefish.vehicle.messages import CurrentTruth

    log = tmp_path / "still.mcap"
    simulate(straight_tunnel(30.0), log, seed=1, max_sim_time_s=3.0)
    assert not list(read_messages(log, topics=[CurrentTruth.topic]))
    moving = tmp_path / "moving.mcap"
    simulate(
        _with_current(straight_tunnel(30.0), uniform_mps=(0.02, 0, 0)),
        moving,
        seed=1,
        max_sim_time_s=3.0,
    )
    assert list(read_messages(moving, topics=[CurrentTruth.topic]))

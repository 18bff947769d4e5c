"""The simulated vehicle is not the autonomy's model: true parameters drawn per seed
around the nominal ones, thrusters with dynamics, simulator profiles, and a stack that
cannot see any of it."""

from __future__ import annotations

import dataclasses
import gc
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pydantic import BaseModel, ValidationError

from hil.profiles import COMMAND_PROFILE, PROFILES, profile_settings
from hil.simulator import Simulator, SimulatorConfig
from hil.vehicle import Vehicle, VehicleConfig, VehicleState
from hil.vehicle_truth import VehicleVariation, true_vehicle
from hil.world.base import World
from minefish.apps.mission import LoadedMission, load_mission
from minefish.apps.run import run_mission
from minefish.core.errors import InvalidInputError
from minefish.vehicle.messages import ThrusterCommand

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


class _OpenWater:
    """No walls anywhere (the dynamics alone; the sonars hear nothing)."""

    name = "open water"
    seed = None

    def sdf(self, points: Any) -> Any:
        return np.full(np.asarray(points).reshape(-1, 3).shape[0], 1e6)

    def in_water(self, points: Any) -> Any:
        return np.ones(np.asarray(points).reshape(-1, 3).shape[0], dtype=bool)

    def cast_rays(self, origins: Any, directions: Any, max_range_m: float) -> Any:
        return np.full(np.asarray(origins).reshape(-1, 3).shape[0], np.inf)


def _water() -> World:
    return _OpenWater()  # type: ignore[return-value]  # no graph or tether: not needed


def _vehicle(config: VehicleConfig, seed: int = 0) -> Vehicle:
    return Vehicle(config, VehicleState(0.0, 0.0, -10.0, 0.0), np.random.default_rng(seed))


def _surge_after(config: VehicleConfig, command: float, seconds: float) -> float:
    v = _vehicle(config)
    for _ in range(round(seconds / 0.1)):
        v.advance((command, 0.0, 0.0, 0.0), 0, 10, 0.01, _water())
    return v.state.u


# ------------------------------------------------------------------- the draws


def test_with_no_spread_the_true_vehicle_is_the_nominal_one_exactly() -> None:
    nominal = VehicleConfig()
    for seed in range(5):
        assert true_vehicle(nominal, VehicleVariation(), np.random.default_rng(seed)) == nominal


def test_the_draws_stay_in_their_spreads_and_follow_the_seed() -> None:
    nominal = VehicleConfig()
    spread = SimulatorConfig(profile="realistic").variation
    drawn = [true_vehicle(nominal, spread, np.random.default_rng(s)) for s in range(40)]
    masses = np.array([d.mass_kg for d in drawn])
    assert np.all(np.abs(masses / nominal.mass_kg - 1.0) <= spread.mass_fraction + 1e-12)
    assert masses.std() > 0.2 * spread.mass_fraction * nominal.mass_kg  # they do vary
    drag = np.array([d.drag_quadratic for d in drawn]) / np.array(nominal.drag_quadratic)
    assert np.all(np.abs(drag - 1.0) <= spread.drag_fraction + 1e-12)
    assert drag.max() > 1.0 + 0.5 * spread.drag_fraction  # far from nominal, both ways
    assert drag.min() < 1.0 - 0.5 * spread.drag_fraction
    lo, hi = spread.lag_s
    lags = np.array([d.thruster_lag_s for d in drawn])
    assert np.all((lags >= lo) & (lags <= hi))
    rev = np.array([d.reverse_thrust_ratio for d in drawn])
    assert np.all((rev >= spread.reverse_thrust_ratio[0]) & (rev <= spread.reverse_thrust_ratio[1]))
    again = true_vehicle(nominal, spread, np.random.default_rng(3))
    assert again == drawn[3]
    assert drawn[3] != drawn[4]


def test_each_run_seed_simulates_its_own_vehicle() -> None:
    cfg = SimulatorConfig(profile="realistic")
    world = _water()
    start = VehicleState(0.0, 0.0, -10.0, 0.0)
    a, b, c = (Simulator(world, cfg, s, start).true_vehicle for s in (1, 2, 1))
    assert a == c
    assert a != b
    ideal = Simulator(world, SimulatorConfig(), 1, start)
    assert ideal.true_vehicle == ideal.config.vehicle


# ------------------------------------------------------------ thruster dynamics


def test_a_thruster_lag_slows_the_response_by_its_time_constant() -> None:
    lagged = VehicleConfig(thruster_lag_s=(0.3, 0.0, 0.0, 0.0))
    v = _vehicle(lagged)
    v.advance((1.0, 0.0, 0.0, 0.0), 0, 30, 0.01, _water())  # 0.3 s: one time constant
    assert v.thrust[0] == pytest.approx(lagged.max_thrust[0] * (1 - math.exp(-1.0)), rel=1e-9)
    assert _surge_after(lagged, 1.0, 0.5) < 0.8 * _surge_after(VehicleConfig(), 1.0, 0.5)
    # the same top speed in the end
    assert _surge_after(lagged, 1.0, 30.0) == pytest.approx(
        _surge_after(VehicleConfig(), 1.0, 30.0), rel=1e-6
    )


def test_dead_band_saturation_and_a_weaker_reverse() -> None:
    c = VehicleConfig(
        thruster_dead_band=0.05, thruster_saturation=0.9, reverse_thrust_ratio=(0.7, 1, 1, 1)
    )
    v = _vehicle(c)
    v.advance((0.04, 0.0, 0.0, 0.0), 0, 10, 0.01, _water())
    assert v.thrust[0] == 0.0
    assert v.state.u == 0.0
    v.advance((1.0, 0.0, 0.0, 0.0), 0, 10, 0.01, _water())
    assert v.thrust[0] == pytest.approx(0.9 * c.max_thrust[0])
    v.advance((-1.0, 0.0, 0.0, 0.0), 0, 10, 0.01, _water())
    assert v.thrust[0] == pytest.approx(-0.9 * 0.7 * c.max_thrust[0])
    assert _surge_after(c, -1.0, 30.0) > -0.95 * abs(_surge_after(c, 1.0, 30.0))


def test_thrust_noise_is_seeded_and_centred() -> None:
    c = VehicleConfig(thrust_noise_fraction=0.05)
    runs = []
    for seed in (4, 4, 5):
        v = _vehicle(c, seed)
        thrusts = []
        for _ in range(400):
            v.advance((0.5, 0.0, 0.0, 0.0), 0, 10, 0.01, _water())
            thrusts.append(v.thrust[0])
        runs.append(np.array(thrusts))
    assert np.array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])
    nominal = 0.5 * c.max_thrust[0]
    assert runs[0].mean() == pytest.approx(nominal, rel=0.01)
    assert runs[0].std() == pytest.approx(0.05 * nominal, rel=0.15)


def test_a_trim_is_where_the_hull_comes_to_rest() -> None:
    v = _vehicle(VehicleConfig(pitch_trim_rad=0.05, roll_trim_rad=-0.03, net_buoyancy_n=0.0))
    for _ in range(600):
        v.advance((0.0, 0.0, 0.0, 0.0), 0, 10, 0.01, _water())
    assert v.state.pitch == pytest.approx(0.05, abs=1e-4)
    assert v.state.roll == pytest.approx(-0.03, abs=1e-4)


# ----------------------------------------------------------------- the profiles


def test_every_profile_is_valid_and_ideal_is_the_default() -> None:
    assert SimulatorConfig() == SimulatorConfig(profile="ideal")
    assert profile_settings("ideal") == {}
    for name in PROFILES:
        cfg = SimulatorConfig(profile=name)
        assert SimulatorConfig.model_validate_json(cfg.model_dump_json()) == cfg
    harsh = SimulatorConfig(profile="harsh").variation
    realistic = SimulatorConfig(profile="realistic").variation
    assert harsh.drag_fraction > realistic.drag_fraction > 0
    assert harsh.lag_s[1] > realistic.lag_s[1] > 0


def test_settings_given_stay_over_the_profile() -> None:
    cfg = SimulatorConfig.model_validate(
        {"profile": "realistic", "variation": {"drag_fraction": 0.0}, "substeps_per_step": 5}
    )
    assert cfg.variation.drag_fraction == 0.0
    assert (
        cfg.variation.mass_fraction == SimulatorConfig(profile="realistic").variation.mass_fraction
    )
    assert cfg.substeps_per_step == 5
    # a model given in code keeps the fields it was given, the profile fills the rest
    over = SimulatorConfig(profile="harsh", variation=VehicleVariation(mass_fraction=0.01))
    assert over.variation.mass_fraction == 0.01
    assert over.variation.drag_fraction == SimulatorConfig(profile="harsh").variation.drag_fraction


def test_unknown_profiles_and_keys_are_refused() -> None:
    with pytest.raises(ValidationError, match="profile"):
        SimulatorConfig.model_validate({"profile": "gentle"})
    with pytest.raises(ValidationError, match="drag_fractoin"):
        SimulatorConfig.model_validate(
            {"profile": "realistic", "variation": {"drag_fractoin": 0.1}}
        )
    with pytest.raises(InvalidInputError, match="unknown simulator profile"):
        profile_settings("gentle")


def test_a_mission_file_names_its_profile_and_the_command_line_replaces_it(tmp_path: Path) -> None:
    sim = tmp_path / "sim.yaml"
    sim.write_text("profile: harsh\nvariation:\n  mass_fraction: 0.02\n")
    text = (MISSIONS / "short_loop.yaml").read_text()
    assert "simulator:" not in text  # an inline world: the copy needs no other file
    mission = tmp_path / "m.yaml"
    mission.write_text(text + "simulator:\n  file: sim.yaml\n")
    loaded = load_mission(mission)
    assert loaded.simulator.profile == "harsh"
    assert loaded.simulator.variation.mass_fraction == 0.02
    assert loaded.simulator.variation.drag_fraction == 0.5
    swapped = loaded.with_profile("realistic")
    assert swapped.simulator.profile == "realistic"
    assert swapped.simulator.variation.mass_fraction == 0.02  # the file's own setting
    assert swapped.simulator.variation.drag_fraction == 0.3  # the new profile's
    assert loaded.with_profile(None) is loaded
    # the commands: the file's profile stands unless --profile replaces it ...
    assert loaded.with_command_profile(None) is loaded
    assert loaded.with_command_profile("ideal").simulator.profile == "ideal"
    # ... and a mission that names none runs under the commands' default, realistic
    plain = load_mission(MISSIONS / "short_loop.yaml")
    assert plain.simulator.profile == "ideal"  # the library's regression baseline
    assert plain.with_command_profile(None).simulator.profile == COMMAND_PROFILE == "realistic"
    bad = tmp_path / "bad.yaml"
    bad.write_text("profile: gentle\n")
    mission.write_text(mission.read_text().replace("sim.yaml", "bad.yaml"))
    with pytest.raises(InvalidInputError, match=r"bad\.yaml.*line 1: profile"):
        load_mission(mission)


# ------------------------------------------- nothing on the vehicle's side knows


def _reachable_types(roots: list[Any], limit: int = 400_000) -> set[type]:
    """Every type reachable from ``roots`` through references: the objects the stack
    holds, not the code it runs (modules, their globals and classes are left out)."""
    seen: set[int] = {id(vars(m)) for m in list(sys.modules.values()) if m is not None}
    types: set[type] = set()
    todo = list(roots)
    while todo and len(seen) < limit:
        obj = todo.pop()
        if id(obj) in seen or isinstance(obj, type) or type(obj).__name__ == "module":
            continue
        seen.add(id(obj))
        types.add(type(obj))
        if isinstance(obj, np.ndarray) and obj.dtype != object:
            continue
        todo.extend(gc.get_referents(obj))
    return types


def test_a_vehicle_far_from_its_description_is_unknown_to_the_stack(tmp_path: Path) -> None:
    """A mission whose true vehicle is far from the nominal one (drag doubled or halved,
    thrust off by 40 %, slow thrusters): the stack ends its run holding not one object of
    the simulator's - not its configuration, not the true vehicle, not the simulator."""
    base = load_mission(MISSIONS / "short_loop.yaml")
    far = SimulatorConfig(
        profile="harsh",
        variation=VehicleVariation(
            mass_fraction=0.3, drag_fraction=0.9, thrust_fraction=0.4, lag_s=(0.5, 1.0)
        ),
    )
    m = base.mission
    loaded: LoadedMission = dataclasses.replace(
        base,
        simulator=far,
        mission=m.model_copy(update={"limits": m.limits.model_copy(update={"duration_s": 30.0})}),
    )
    seen: dict[str, Any] = {}

    def keep(now_ns: int, agent: Any, tree: Any) -> None:
        seen["agent"], seen["tree"] = agent, tree

    run_mission(loaded, tmp_path / "run", observers=[keep])
    true = Simulator(_water(), far, loaded.mission.seed, VehicleState(0, 0, 0, 0)).true_vehicle
    nominal = loaded.description.dynamics
    assert abs(true.drag_quadratic[0] / nominal.drag_quadratic[0] - 1.0) > 0.05
    types = _reachable_types([seen["agent"], seen["tree"]])
    simulator_side = sorted(
        f"{t.__module__}.{t.__qualname__}"
        for t in types
        if t.__module__.split(".")[0] == "hil"
        or (issubclass(t, BaseModel) and t.__module__.startswith("hil"))
    )
    assert simulator_side == []
    # and what it reached is real: the filter, its description, the map
    names = {f"{t.__module__}.{t.__qualname__}" for t in types}
    assert "minefish.vehicle.description.NominalDynamics" in names  # the controller's
    assert any(n.startswith("navigation.") for n in names)
    assert any(n.startswith("perception.") for n in names)


def test_the_simulator_step_takes_only_a_command() -> None:
    sim = Simulator(_water(), SimulatorConfig(profile="realistic"), 3, VehicleState(0, 0, -5, 0))
    out = sim.step(ThrusterCommand(0, 0.5, 0.0, 0.0, 0.0))
    assert out  # messages, stamped; the truth stays inside
    assert sim.true_vehicle != sim.config.vehicle


def test_simulate_takes_a_profile_over_its_config_file(tmp_path: Path) -> None:
    from hil.log.mcap_log import read_metadata
    from minefish.apps.cli import main

    world = MISSIONS / "worlds" / "mine_small.yaml"
    cfg = tmp_path / "sim.yaml"
    cfg.write_text("profile: realistic\nvariation:\n  drag_fraction: 0.1\n")
    out = tmp_path / "run.mcap"
    argv = ["-q", "simulate", str(world), "--out", str(out), "--max-sim-time", "2"]
    assert main([*argv, "--config", str(cfg), "--profile", "harsh"]) == 0
    recorded = SimulatorConfig.model_validate_json(
        read_metadata(out)["minefish.simulator_config"]["json"]
    )
    assert recorded.profile == "harsh"
    assert recorded.variation.drag_fraction == 0.1  # the file's own setting stays
    assert recorded.variation.lag_s == SimulatorConfig(profile="harsh").variation.lag_s
    with pytest.raises(SystemExit) as refused:  # argparse refuses it, naming the choices
        main([*argv, "--profile", "gentle"])
    assert refused.value.code == 2
    # the file's own profile without --profile; neither: the commands' default
    for config, expected in ((["--config", str(cfg)], "realistic"), ([], COMMAND_PROFILE)):
        assert main([*argv, *config]) == 0
        recorded = SimulatorConfig.model_validate_json(
            read_metadata(out)["minefish.simulator_config"]["json"]
        )
        assert recorded.profile == expected
    cfg.write_text("profile: harsh\n")
    assert main([*argv, "--config", str(cfg)]) == 0
    recorded = SimulatorConfig.model_validate_json(
        read_metadata(out)["minefish.simulator_config"]["json"]
    )
    assert recorded.profile == "harsh"

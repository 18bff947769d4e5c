"""Mission files: schema, defaults, line-aware errors, resolution of referenced files.

Nothing here builds a world; every test is quick.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from hil.simulator import SimulatorConfig
from hil.world.mine import MineSpec
from minefish.apps.mission import (
    DockStep,
    ExploreStep,
    Mission,
    ReturnStep,
    UndockStep,
    check_mission,
    default_mission_path,
    load_mission,
    mission_summary,
)
from minefish.core.errors import InvalidInputError

MISSIONS = Path(__file__).resolve().parents[1] / "missions"
EXAMPLES = [
    "explore_and_return",
    "campaign_mines",
    "short_loop",
    "mine_two_levels",
    "mine_pcr",
    "cave_survey",
    "cave_procedural",
]

MINIMAL = """\
name: tiny
world:
  file: worlds/w.yaml
plan:
  - return_to_tether
"""

WORLD = """\
kind: mine
name: test-mine
seed: 4
target_length_m: 200
"""


def _write(tmp_path: Path, text: str, world: str | None = WORLD, name: str = "m.yaml") -> Path:
    if world is not None:
        (tmp_path / "worlds").mkdir(exist_ok=True)
        (tmp_path / "worlds" / "w.yaml").write_text(world, encoding="utf-8")
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _error(path: Path) -> str:
    with pytest.raises(InvalidInputError) as info:
        load_mission(path)
    return str(info.value)


@pytest.mark.parametrize("name", EXAMPLES)
def test_every_example_mission_loads(name: str) -> None:
    loaded = load_mission(MISSIONS / f"{name}.yaml")
    assert loaded.mission.name
    if loaded.world_file is not None:  # a world file, not an inline world spec
        assert loaded.world_file.is_file()
        assert loaded.world_base_dir == loaded.world_file.parent
    assert loaded.mission.return_to_tether is not None
    assert next(k for k, _ in loaded.mission.steps) == "undock"
    assert isinstance(loaded.simulator, SimulatorConfig)
    assert "OK" in check_mission(MISSIONS / f"{name}.yaml")


def test_default_mission_is_the_explore_and_return_file() -> None:
    path = default_mission_path()
    assert path.name == "explore_and_return.yaml"
    assert path.is_file()
    loaded = load_mission(path)
    m = loaded.mission
    assert m.name == "explore-and-return"
    assert loaded.world_file is not None
    assert loaded.world_file.name == "mine_loop.yaml"
    assert loaded.world_spec.model_dump()["kind"] == "mine"
    assert m.limits.duration_s == 5400
    assert m.explore is not None
    assert m.explore.max_distance_m == 3000
    assert m.explore.max_time_s == 4800
    assert [k for k, _ in m.steps] == ["undock", "explore", "return_to_tether", "dock"]


def test_defaults_are_filled(tmp_path: Path) -> None:
    loaded = load_mission(_write(tmp_path, MINIMAL))
    m = loaded.mission
    assert m.seed == 0
    assert m.vehicle.cruise_speed_mps == 0.5
    assert m.vehicle.clearance_m == 0.6
    assert m.vehicle.energy_wh == 300
    assert m.vehicle.hotel_power_w == 15
    assert m.vehicle.propulsion_power_w == 60
    assert m.limits.duration_s == 3600
    assert m.limits.max_depth_m is None
    assert m.limits.energy_reserve_fraction == 0.2
    assert m.limits.return_margin == 1.3
    assert m.limits.sensor_timeout_s == 5.0
    assert m.logging.mcap
    assert m.logging.sonar
    assert m.logging.ground_truth
    assert m.logging.plots
    assert m.undock is None
    assert m.explore is None
    assert m.dock is None
    assert m.return_to_tether == ReturnStep(relocalise=True)
    assert loaded.simulator == SimulatorConfig()
    assert isinstance(loaded.world_spec, MineSpec)
    assert loaded.world_spec.seed == 4
    assert loaded.world_base_dir == tmp_path / "worlds"


def test_step_defaults_and_bare_step_names(tmp_path: Path) -> None:
    text = MINIMAL.replace(
        "  - return_to_tether\n",
        "  - undock:\n  - explore: {}\n  - return_to_tether\n  - dock\n",
    )
    m = load_mission(_write(tmp_path, text)).mission
    assert m.undock == UndockStep(distance_m=3.0)
    assert m.explore == ExploreStep(
        strategy="nearest_first", max_distance_m=None, max_time_s=None, stop_when_no_frontier=True
    )
    assert m.dock == DockStep(tolerance_m=0.5, max_attempts=3)


def test_unknown_key_is_rejected_naming_line_and_field(tmp_path: Path) -> None:
    text = MINIMAL + "limits:\n  duration_s: 100\n  max_speed: 3\n"
    msg = _error(_write(tmp_path, text))
    assert "m.yaml" in msg
    assert "line 8" in msg
    assert "limits.max_speed" in msg


def test_unknown_top_level_key_and_unknown_step_key(tmp_path: Path) -> None:
    msg = _error(_write(tmp_path, MINIMAL + "colour: red\n"))
    assert "line 6" in msg
    assert "colour" in msg
    text = MINIMAL.replace("  - return_to_tether\n", "  - return_to_tether: {relocalize: true}\n")
    msg = _error(_write(tmp_path, text))
    assert "line 5" in msg
    assert "plan.0.return_to_tether.relocalize" in msg


def test_bad_value_names_field_and_line(tmp_path: Path) -> None:
    text = MINIMAL.replace("  - return_to_tether\n", "  - explore:\n      strategy: random\n")
    text += "  - return_to_tether\n"
    msg = _error(_write(tmp_path, text))
    assert "line 6" in msg
    assert "plan.0.explore.strategy" in msg
    assert "'random'" in msg
    msg = _error(_write(tmp_path, MINIMAL + "vehicle:\n  cruise_speed_mps: 2.0\n"))
    assert "line 7" in msg
    assert "vehicle.cruise_speed_mps" in msg


def test_bad_value_inside_an_inline_world_names_world_field_and_line(tmp_path: Path) -> None:
    text = (
        "name: inline\n"
        "world:\n"
        "  kind: mine\n"
        "  name: inline-mine\n"
        "  target_length_m: -5\n"
        "plan:\n"
        "  - return_to_tether\n"
    )
    msg = _error(_write(tmp_path, text, world=None))
    assert "m.yaml" in msg
    assert "line 5" in msg
    assert "world.target_length_m" in msg


def test_inline_world_unknown_kind_and_key(tmp_path: Path) -> None:
    text = "name: x\nworld:\n  kind: lake\nplan: [return_to_tether]\n"
    msg = _error(_write(tmp_path, text, world=None))
    assert "line 3" in msg
    assert "world.kind" in msg
    assert "lake" in msg
    text = "name: x\nworld:\n  kind: cave\n  lenght_m: 3\nplan: [return_to_tether]\n"
    msg = _error(_write(tmp_path, text, world=None))
    assert "line 4" in msg
    assert "world.lenght_m" in msg


def test_inline_world_resolves_against_the_mission_dir(tmp_path: Path) -> None:
    text = "name: x\nworld: {kind: cave, name: c, seed: 9}\nplan: [return_to_tether]\n"
    loaded = load_mission(_write(tmp_path, text, world=None))
    assert loaded.world_file is None
    assert loaded.world_base_dir == tmp_path
    assert loaded.world_spec.model_dump()["seed"] == 9


def test_missing_world_file_is_named(tmp_path: Path) -> None:
    msg = _error(_write(tmp_path, MINIMAL.replace("w.yaml", "nope.yaml")))
    assert "m.yaml" in msg
    assert "line 3" in msg
    assert "world.file" in msg
    assert "nope.yaml" in msg


def test_bad_referenced_world_file_names_that_file(tmp_path: Path) -> None:
    msg = _error(_write(tmp_path, MINIMAL, world=WORLD + "levels: 0\n"))
    assert "w.yaml" in msg
    assert "line 5" in msg
    assert "levels" in msg
    assert "m.yaml" not in msg


def test_missing_data_file_of_a_world_is_named(tmp_path: Path) -> None:
    world = "kind: survey\nname: s\npath: ../data/nothing.dat\n"
    msg = _error(_write(tmp_path, MINIMAL, world=world))
    assert "w.yaml" in msg
    assert "line 3" in msg
    assert "path" in msg
    assert "nothing.dat" in msg


@pytest.mark.parametrize(
    ("plan", "index", "words"),
    [
        (["explore", "undock", "return_to_tether"], 1, "'undock' must come before 'explore'"),
        (["undock", "return_to_tether", "explore"], 2, "'explore' must come before"),
        (["undock", "dock", "return_to_tether"], 2, "'return_to_tether' must come before 'dock'"),
        (["explore", "explore", "return_to_tether"], 1, "duplicate step 'explore'"),
    ],
)
def test_wrong_plan_order_is_rejected_naming_the_index(
    tmp_path: Path, plan: list[str], index: int, words: str
) -> None:
    lines = "".join(f"  - {step}\n" for step in plan)
    text = MINIMAL.replace("  - return_to_tether\n", lines)
    msg = _error(_write(tmp_path, text))
    assert f"plan[{index}]" in msg
    assert words in msg
    assert f"line {5 + index}" in msg
    assert f"plan.{index}" in msg


def test_plan_needs_return_and_known_steps(tmp_path: Path) -> None:
    msg = _error(_write(tmp_path, MINIMAL.replace("return_to_tether", "undock")))
    assert "return_to_tether" in msg
    assert "plan" in msg
    msg = _error(_write(tmp_path, MINIMAL.replace("return_to_tether", "hover")))
    assert "line 5" in msg
    assert "plan.0" in msg
    assert "unknown plan step 'hover'" in msg
    msg = _error(_write(tmp_path, MINIMAL.replace("return_to_tether", "{undock: {}, dock: {}}")))
    assert "plan.0" in msg
    assert "one key" in msg


def test_explore_time_must_fit_the_mission(tmp_path: Path) -> None:
    text = MINIMAL.replace("  - return_to_tether\n", "  - explore: {max_time_s: 5000}\n")
    msg = _error(_write(tmp_path, text + "  - return_to_tether\n"))
    assert "plan.0.explore.max_time_s" in msg
    assert "line 5" in msg
    assert "duration_s" in msg


def test_bad_yaml_and_empty_file(tmp_path: Path) -> None:
    msg = _error(_write(tmp_path, "name: [unclosed\nplan: x\n"))
    assert "m.yaml" in msg
    assert "line" in msg
    msg = _error(_write(tmp_path, ""))
    assert "empty" in msg
    msg = _error(tmp_path / "absent.yaml")
    assert "absent.yaml" in msg


def test_simulator_file_and_inline(tmp_path: Path) -> None:
    sim_dir = tmp_path / "sim"
    sim_dir.mkdir()
    shutil.copy(MISSIONS / "sim" / "faulty_sensors.yaml", sim_dir / "faulty.yaml")
    loaded = load_mission(_write(tmp_path, MINIMAL + "simulator: {file: sim/faulty.yaml}\n"))
    assert loaded.simulator.sensors.horizontal_sonar.dropout_probability == 0.1
    assert loaded.simulator_file == sim_dir / "faulty.yaml"
    assert "faulty.yaml" in mission_summary(loaded)

    inline = MINIMAL + "simulator:\n  substep_s: 0.02\n  vehicle: {mass_kg: 25}\n"
    loaded = load_mission(_write(tmp_path, inline))
    assert loaded.simulator.substep_s == 0.02
    assert loaded.simulator.vehicle.mass_kg == 25

    msg = _error(_write(tmp_path, MINIMAL + "simulator:\n  vehicle: {mass_kg: -1}\n"))
    assert "line 7" in msg
    assert "simulator.vehicle.mass_kg" in msg
    msg = _error(_write(tmp_path, MINIMAL + "simulator: {file: sim/none.yaml}\n"))
    assert "line 6" in msg
    assert "simulator.file" in msg
    assert "none.yaml" in msg
    (sim_dir / "bad.yaml").write_text("substeps_per_step: 0\n", encoding="utf-8")
    msg = _error(_write(tmp_path, MINIMAL + "simulator: {file: sim/bad.yaml}\n"))
    assert "bad.yaml" in msg
    assert "line 1" in msg
    assert "substeps_per_step" in msg


def test_seed_override(tmp_path: Path) -> None:
    loaded = load_mission(_write(tmp_path, MINIMAL))
    again = loaded.with_seed(42)
    assert again.mission.seed == 42
    assert again.seed == 42
    assert loaded.mission.seed == 0  # the original is unchanged (frozen)
    assert again.world_spec.model_dump()["seed"] == 4  # same world, different run
    assert loaded.with_seed(42, world=True).world_spec.model_dump()["seed"] == 42
    assert loaded.with_seed(None) is loaded
    assert again.effective_mission_dict()["seed"] == 42
    with pytest.raises(InvalidInputError, match="seed"):
        loaded.with_seed(-1)
    msg = _error(_write(tmp_path, MINIMAL + "seed: -3\n"))
    assert "line 6" in msg
    assert "seed" in msg


def test_effective_mission_dict_is_deterministic_and_json(tmp_path: Path) -> None:
    path = _write(tmp_path, MINIMAL)
    a = load_mission(path).effective_mission_dict()
    b = load_mission(path).effective_mission_dict()
    text = json.dumps(a)
    assert text == json.dumps(b)
    assert list(a) == [
        "name",
        "seed",
        "mission_file",
        "world_file",
        "world",
        "simulator_file",
        "simulator",
        "vehicle",
        "limits",
        "plan",
        "logging",
    ]
    assert a["world"]["kind"] == "mine"
    assert a["world"]["target_length_m"] == 200
    assert a["world"]["levels"] == 1  # default filled
    assert a["limits"]["max_depth_m"] is None
    assert a["vehicle"]["clearance_m"] == 0.6
    assert a["plan"] == [{"return_to_tether": {"relocalise": True}}]
    assert a["simulator"] == SimulatorConfig().model_dump(mode="json")
    assert json.loads(text) == a
    full = load_mission(default_mission_path()).effective_mission_dict()
    assert [next(iter(s)) for s in full["plan"]] == [
        "undock",
        "explore",
        "return_to_tether",
        "dock",
    ]
    json.dumps(full)


def test_mission_model_alone_validates_inline_data() -> None:
    m = Mission.model_validate(
        {"name": "x", "world": {"kind": "mine"}, "plan": [{"return_to_tether": None}]}
    )
    assert isinstance(m.world, MineSpec)
    assert m.model_dump(mode="json")["plan"] == [{"return_to_tether": {"relocalise": True}}]


def test_check_mission_summary(tmp_path: Path) -> None:
    text = check_mission(default_mission_path())
    assert "explore-and-return" in text
    assert "mine 'loop-mine'" in text
    assert "mine_loop.yaml" in text
    assert "undock" in text
    assert "explore (nearest_first" in text
    assert "dock" in text
    assert "3000 m" in text
    assert "4800 s" in text
    assert "duration 5400 s" in text
    assert "max depth none" in text
    with pytest.raises(InvalidInputError):
        check_mission(_write(tmp_path, MINIMAL.replace("w.yaml", "gone.yaml")))

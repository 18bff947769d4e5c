"""Missions in YAML: which world, which vehicle, what limits, what plan, what to log.

A mission file (see ``missions/explore_and_return.yaml``) is validated completely,
unknown keys rejected everywhere, before anything is built. Errors name the file, the
line and the field, e.g. ``m.yaml: line 12: plan.1.explore.strategy: Input should be
'nearest_first', 'depth_first' or 'breadth_first' (got 'random')``.

Top-level keys:

* ``name`` (required) and ``seed`` (the run's seed, >= 0; ``--seed`` overrides it);
* ``world`` (required): either ``{file: path}``, a world spec file relative to the
  mission file, or an inline world spec (a mapping with ``kind:``, validated exactly
  like a world file by :mod:`hil.world.spec`; paths inside an inline spec are
  relative to the mission file);
* ``simulator``: either ``{file: path}`` (a simulator config such as
  ``missions/sim/faulty_sensors.yaml``) or inline :class:`~hil.simulator.SimulatorConfig`
  fields; default: every simulator setting at its default;
* ``vehicle`` (:class:`VehicleSettings`): what the autonomy assumes about the vehicle;
* ``limits`` (:class:`Limits`): the hard limits that force the vehicle home;
* ``plan`` (required): a list of one-key steps in the order ``undock``, ``explore``,
  ``return_to_tether``, ``dock``; only ``return_to_tether`` is mandatory, each step at
  most once. A step with no settings may be written ``- dock:`` or ``- dock``;
* ``logging`` (:class:`LoggingSettings`): what the run records.

:func:`load_mission` reads a file and resolves what it refers to (the world spec, the
simulator config, and checks that the data files a world spec names exist) without
building the world; :func:`check_mission` does the same and summarises the mission.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from pydantic import (
    BaseModel,
    Field,
    SerializeAsAny,
    ValidationError,
    field_validator,
)

from autonomy.plan import (
    STEP_ORDER,
    DockStep,
    ExploreStep,
    Limits,
    MissionError,
    MissionPlan,
    PlanStep,
    ReturnStep,
    Step,
    UndockStep,
    VehicleSettings,
    _fail,
    _Model,
)
from hil.simulator import SimulatorConfig
from hil.world.current import CurrentSpec
from hil.world.spec import REGISTRY, parse_world_spec
from minefish.core.yamlio import read_yaml, validation_error
from minefish.vehicle.description import VehicleDescription

__all__ = [
    "STEP_ORDER",
    "DockStep",
    "ExploreStep",
    "Limits",
    "LoadedMission",
    "LoggingSettings",
    "Mission",
    "MissionError",
    "PlanStep",
    "ReturnStep",
    "SimulatorRef",
    "UndockStep",
    "VehicleSettings",
    "WorldRef",
    "check_mission",
    "default_mission_path",
    "load_mission",
    "mission_summary",
]

MISSIONS_DIR = Path(__file__).resolve().parents[2] / "missions"
"""The built-in missions, next to the packages in the source tree (as ``hil/bench.py``
finds the built-in worlds)."""

DEFAULT_MISSION = "explore_and_return.yaml"


# ----------------------------------------------------------------------------- world


class WorldRef(_Model):
    """``world: {file: path}``: a world spec file, relative to the mission file."""

    file: str = Field(min_length=1, description="world spec (YAML), relative to the mission")


class SimulatorRef(_Model):
    """``simulator: {file: path}``: a simulator config file, relative to the mission file."""

    file: str = Field(min_length=1, description="simulator config (YAML), relative to the mission")


def _validate_world(value: Any) -> WorldRef | BaseModel:
    if isinstance(value, WorldRef):
        return value
    if isinstance(value, BaseModel) and getattr(value, "kind", None) in REGISTRY:
        return value
    if not isinstance(value, dict):
        raise _fail((), "world must be a mapping: {file: path} or an inline world spec with kind:")
    if "file" in value:
        if "kind" in value:
            raise _fail(("file",), "give either file: or an inline world spec (kind:), not both")
        return WorldRef.model_validate(value)
    kind = value.get("kind")
    if kind is None:
        raise _fail(
            (),
            "an inline world spec needs kind: (one of "
            + ", ".join(sorted(REGISTRY))
            + "); or refer to a world file with file:",
        )
    if kind not in REGISTRY:
        raise _fail(
            ("kind",), "unknown world kind; choose one of " + ", ".join(sorted(REGISTRY)), kind
        )
    return REGISTRY[kind].spec.model_validate(value)


def _validate_simulator(value: Any) -> SimulatorRef | SimulatorConfig:
    if isinstance(value, SimulatorRef | SimulatorConfig):
        return value
    if value is None:
        return SimulatorConfig()
    if isinstance(value, dict) and "file" in value:
        return SimulatorRef.model_validate(value)
    return SimulatorConfig.model_validate(value)


# --------------------------------------------------------------------------- logging


class LoggingSettings(_Model):
    """What a run records."""

    mcap: bool = Field(True, description="write the run to MCAP")
    sonar: bool = Field(True, description="record the raw sonar messages")
    ground_truth: bool = Field(True, description="record the ground-truth trajectory")
    plots: bool = Field(True, description="write map.png")


# --------------------------------------------------------------------------- mission


class Mission(MissionPlan):
    """A whole mission file: the plan (:class:`~autonomy.plan.MissionPlan`: name,
    vehicle settings, limits, steps) with the run's seed, the world, the simulator and
    what to log. ``world`` and ``simulator`` may still be file references;
    :func:`load_mission` resolves them."""

    seed: int = Field(0, ge=0, description="the run's seed; --seed overrides it")
    world: WorldRef | SerializeAsAny[BaseModel]
    simulator: SimulatorRef | SimulatorConfig = SimulatorConfig()
    current: CurrentSpec | None = Field(
        None,
        description=(
            "the water's current for this run (hil.world.current), in place of the one "
            "the world spec sets; the world's own (still water by default) if not given"
        ),
    )
    logging: LoggingSettings = LoggingSettings()

    def stack_plan(self) -> MissionPlan:
        """The plan alone, for the stack: the mission's name, vehicle settings, limits
        and steps, without the world, the simulator's settings or the logging (a
        vehicle's software is given its plan, never its simulator)."""
        # the fields are this mission's, validated already (as a copy with changed
        # limits is taken to be): constructed, not validated again
        return MissionPlan.model_construct(
            **{name: getattr(self, name) for name in MissionPlan.model_fields}
        )

    @field_validator("world", mode="before")
    @classmethod
    def _world(cls, value: Any) -> WorldRef | BaseModel:
        return _validate_world(value)

    @field_validator("simulator", mode="before")
    @classmethod
    def _simulator(cls, value: Any) -> SimulatorRef | SimulatorConfig:
        return _validate_simulator(value)


# ---------------------------------------------------------------------------- loading


@dataclass(frozen=True)
class LoadedMission:
    """A validated mission with everything it refers to resolved (nothing built)."""

    mission: Mission
    source: Path
    """The mission file, as given to :func:`load_mission`."""
    world_spec: BaseModel
    """The validated world spec (``hil.world.spec``), ready for ``build_world``."""
    world_base_dir: Path
    """Where paths inside ``world_spec`` are relative to: the world file's directory,
    or the mission file's directory for an inline spec."""
    simulator: SimulatorConfig
    world_file: Path | None = None
    """The world spec file (``world: {file: ...}``), None for an inline spec."""
    simulator_file: Path | None = None
    """The simulator config file (``simulator: {file: ...}``), None if inline/default."""
    simulator_settings: dict[str, Any] = dataclasses.field(default_factory=dict)
    """The simulator settings as the mission (or its simulator file) gave them, before
    the profile filled in the rest: what :meth:`with_profile` applies another profile
    under."""
    description: VehicleDescription = dataclasses.field(default_factory=VehicleDescription)
    """What the autonomy is told about its vehicle (the nominal one unless told
    otherwise); the simulator simulates :attr:`simulator`'s vehicle, which it is not."""

    @property
    def seed(self) -> int:
        return self.mission.seed

    def with_seed(self, seed: int | None, *, world: bool = False) -> LoadedMission:
        """This mission with the run's seed replaced (``--seed``); None: unchanged.

        The world keeps its own seed (same world, different run) unless ``world`` is
        true, in which case the world spec's seed is replaced too.
        """
        if seed is None:
            return self
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise MissionError("the seed must be an integer >= 0", field="seed", value=seed)
        spec = self.world_spec
        if world and "seed" in type(spec).model_fields:
            spec = spec.model_copy(update={"seed": seed})
        return dataclasses.replace(
            self, mission=self.mission.model_copy(update={"seed": seed}), world_spec=spec
        )

    def with_profile(self, profile: str | None) -> LoadedMission:
        """This mission under simulator profile ``profile`` (``--profile``), its own
        simulator settings kept over the profile's; None: unchanged."""
        if profile is None:
            return self
        source = str(self.simulator_file or self.source)
        try:
            simulator = SimulatorConfig.model_validate(
                {**self.simulator_settings, "profile": profile}
            )
        except ValidationError as exc:
            raise validation_error(exc, source, None, MissionError) from exc
        return dataclasses.replace(self, simulator=simulator)

    def with_command_profile(self, profile: str | None) -> LoadedMission:
        """``--profile`` when given, else the mission's own simulator profile when its
        settings name one, else the commands' default (:data:`~hil.profiles.COMMAND_PROFILE`)."""
        from hil.profiles import COMMAND_PROFILE

        if profile is None and "profile" in self.simulator_settings:
            return self
        return self.with_profile(profile or COMMAND_PROFILE)

    def effective_mission_dict(self) -> dict[str, Any]:
        """The full effective mission, defaults filled, as JSON-able data.

        Keys are in a fixed order (the schema's); ``world`` is the resolved world spec
        and ``simulator`` the resolved simulator config, whatever the file referred to.
        """
        m = self.mission
        return {
            "name": m.name,
            "seed": m.seed,
            "mission_file": self.source.as_posix(),
            "world_file": None if self.world_file is None else self.world_file.as_posix(),
            "world": self.world_spec.model_dump(mode="json"),
            "simulator_file": (
                None if self.simulator_file is None else self.simulator_file.as_posix()
            ),
            "simulator": self.simulator.model_dump(mode="json"),
            "vehicle": m.vehicle.model_dump(mode="json"),
            "limits": m.limits.model_dump(mode="json"),
            "plan": [entry.model_dump(mode="json") for entry in m.plan],
            "logging": m.logging.model_dump(mode="json"),
        }


def default_mission_path() -> Path:
    """The built-in default mission, ``missions/explore_and_return.yaml``."""
    return MISSIONS_DIR / DEFAULT_MISSION


def _error_at(
    node: yaml.Node | None, source: str, loc: tuple[str | int, ...], message: str, value: Any
) -> MissionError:
    """A MissionError naming ``source``, the line of ``loc`` and ``loc`` itself."""
    return validation_error(_fail(loc, message, value), source, node, MissionError)


def _check_data_file(
    spec: BaseModel, base_dir: Path, source: str, node: yaml.Node | None, prefix: tuple[str, ...]
) -> None:
    """The file a world spec reads (``path:`` of survey and point-cloud worlds) exists."""
    rel = getattr(spec, "path", None)
    if not isinstance(rel, str):
        return
    path = base_dir / rel
    if not path.is_file():
        raise _error_at(node, source, (*prefix, "path"), f"no such file: {path}", rel)


def load_mission(path: str | Path) -> LoadedMission:
    """Read and validate a mission file and everything it refers to (nothing is built).

    Raises :class:`~minefish.core.errors.InvalidInputError` (a :class:`MissionError`, or a
    ``WorldError`` for a bad referenced world file) naming the file, line and field.
    """
    source = Path(path)
    src = str(source)
    data, node, _ = read_yaml(source)
    if data is None:
        raise MissionError("file is empty", source=src)
    try:
        mission = Mission.model_validate(data)
    except ValidationError as exc:
        raise validation_error(exc, src, node, MissionError) from exc
    here = source.parent

    world_file: Path | None = None
    if isinstance(mission.world, WorldRef):
        world_file = here / mission.world.file
        if not world_file.is_file():
            raise _error_at(
                node,
                src,
                ("world", "file"),
                f"no such world file: {world_file}",
                mission.world.file,
            )
        wdata, wnode, _ = read_yaml(world_file)
        world_spec = parse_world_spec(wdata, str(world_file), wnode)
        world_base_dir = world_file.parent
        _check_data_file(world_spec, world_base_dir, str(world_file), wnode, ())
    else:
        world_spec = mission.world
        world_base_dir = here
        _check_data_file(world_spec, world_base_dir, src, node, ("world",))

    if mission.current is not None:
        # the mission's current replaces the world's, so the world (and every log's
        # world spec) says what water the run had (every world kind takes current:)
        world_spec = world_spec.model_copy(update={"current": mission.current})

    simulator_file: Path | None = None
    if isinstance(mission.simulator, SimulatorRef):
        simulator_file = here / mission.simulator.file
        if not simulator_file.is_file():
            raise _error_at(
                node,
                src,
                ("simulator", "file"),
                f"no such simulator file: {simulator_file}",
                mission.simulator.file,
            )
        sdata, snode, _ = read_yaml(simulator_file)
        settings = {} if sdata is None else sdata
        if not isinstance(settings, dict):
            raise MissionError(
                "a simulator file must be a mapping of settings", source=str(simulator_file)
            )
        try:
            simulator = SimulatorConfig.model_validate(settings)
        except ValidationError as exc:
            raise validation_error(exc, str(simulator_file), snode, MissionError) from exc
    else:
        simulator = mission.simulator
        inline = data.get("simulator") if isinstance(data, dict) else None
        settings = inline if isinstance(inline, dict) else {}

    return LoadedMission(
        mission=mission,
        source=source,
        world_spec=world_spec,
        world_base_dir=world_base_dir,
        simulator=simulator,
        world_file=world_file,
        simulator_file=simulator_file,
        simulator_settings=settings,
    )


def _num(value: float | None, unit: str) -> str:
    return "none" if value is None else f"{value:g} {unit}"


def _describe_step(kind: str, step: Step) -> str:
    if isinstance(step, UndockStep):
        return f"undock {step.distance_m:g} m"
    if isinstance(step, ExploreStep):
        parts: list[str] = [step.strategy]
        if step.max_distance_m is not None:
            parts.append(f"<= {step.max_distance_m:g} m")
        if step.max_time_s is not None:
            parts.append(f"<= {step.max_time_s:g} s")
        if step.stop_when_no_frontier:
            parts.append("until no frontier")
        return f"explore ({', '.join(parts)})"
    if isinstance(step, ReturnStep):
        return "return_to_tether" + (" (relocalise)" if step.relocalise else "")
    return f"dock (within {step.tolerance_m:g} m, {step.max_attempts} attempts)"


def mission_summary(loaded: LoadedMission) -> str:
    """A few lines describing a loaded mission (for ``minefish mission check``)."""
    m = loaded.mission
    spec = loaded.world_spec
    kind = getattr(spec, "kind", "?")
    world_name = getattr(spec, "name", "?")
    origin = "inline" if loaded.world_file is None else f"from {loaded.world_file.as_posix()}"
    world_seed = getattr(spec, "seed", None)
    seed_text = "" if world_seed is None else f", world seed {world_seed}"
    sim = (
        "defaults"
        if loaded.simulator_file is None and loaded.simulator == SimulatorConfig()
        else ("inline" if loaded.simulator_file is None else loaded.simulator_file.as_posix())
    ) + f", profile {loaded.simulator.profile}"
    lim = m.limits
    v = m.vehicle
    logged = [k for k, on in m.logging.model_dump().items() if on]
    lines = [
        f"mission {m.name!r} ({loaded.source.as_posix()}): OK",
        f"  world: {kind} {world_name!r} ({origin}{seed_text})",
        f"  seed: {m.seed}",
        "  plan: " + " -> ".join(_describe_step(k, s) for k, s in m.steps),
        f"  limits: duration {lim.duration_s:g} s, max depth {_num(lim.max_depth_m, 'm')}, "
        f"energy reserve {lim.energy_reserve_fraction:.0%}, return margin x{lim.return_margin:g}, "
        f"sensor timeout {lim.sensor_timeout_s:g} s",
        f"  vehicle: cruise {v.cruise_speed_mps:g} m/s, clearance {v.clearance_m:g} m, "
        f"battery {v.energy_wh:g} Wh, hotel {v.hotel_power_w:g} W, "
        f"propulsion {v.propulsion_power_w:g} W",
        f"  simulator: {sim}",
        "  logging: " + (", ".join(logged) if logged else "nothing"),
    ]
    return "\n".join(lines)


def check_mission(path: str | Path) -> str:
    """Validate a mission file (no world is built) and summarise it."""
    return mission_summary(load_mission(path))


def command_simulator_config(path: Path | None, profile: str | None) -> SimulatorConfig:
    """The simulator settings of a command given ``--config PATH`` (or none) and
    ``--profile`` (or none): the file's own profile stands unless ``profile`` replaces
    it, and where neither names one the commands' default
    (:data:`~hil.profiles.COMMAND_PROFILE`) fills in."""
    from hil.profiles import COMMAND_PROFILE
    from minefish.core.yamlio import load_yaml_model

    given = None if profile is None else {"profile": profile}
    if path is None:
        return SimulatorConfig.model_validate(given or {"profile": COMMAND_PROFILE})
    return load_yaml_model(path, SimulatorConfig, given, defaults={"profile": COMMAND_PROFILE})

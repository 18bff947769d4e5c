"""The in-process simulator: world + vehicle + sensors, stepped on the sim clock.

``step(command)`` applies one thruster command for one control period (0.1 s by
default, ten 10 ms dynamics substeps), then lets every sensor report what it saw
during that period, in time order. This is the vehicle interface the autonomy
talks to in-process; the MAVLink bridge and log replay offer the same messages.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from hil.profiles import DEFAULT_PROFILE, ProfileName, resolve
from hil.sensors.config import SensorSuiteConfig
from hil.sensors.models import GroundTruthSampler, Imu, Pressure, Sonar, Span, Tilt
from hil.vehicle import Trajectory, Vehicle, VehicleConfig, VehicleState
from hil.vehicle_truth import VehicleVariation, true_vehicle
from hil.world.base import World
from hil.world.current import CurrentField, CurrentSpec, world_current_spec
from minefish.vehicle.clock import SimClock
from minefish.vehicle.messages import (
    CollisionEvent,
    CurrentTruth,
    GroundTruth,
    ImuSample,
    Message,
    ThrusterCommand,
    as_reported,
)


class SimulatorConfig(BaseModel):
    """The simulator's settings. ``profile`` (``ideal``, ``realistic``, ``harsh``:
    :mod:`hil.profiles`) fills in every setting not given; ``vehicle`` is the nominal
    vehicle the true one is drawn around (``variation``, :mod:`hil.vehicle_truth`)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    profile: ProfileName = DEFAULT_PROFILE
    substep_s: float = Field(0.01, gt=0, le=0.05)
    substeps_per_step: int = Field(10, ge=1, le=100)
    ground_truth_rate_hz: float = Field(50.0, gt=0, le=1000)
    vehicle: VehicleConfig = VehicleConfig()
    variation: VehicleVariation = VehicleVariation()
    sensors: SensorSuiteConfig = SensorSuiteConfig()

    @model_validator(mode="before")
    @classmethod
    def _apply_profile(cls, data: Any) -> Any:
        return resolve(data) if isinstance(data, dict) else data


class Simulator:
    """Steps the world, the vehicle and its sensors; deterministic for a given seed."""

    def __init__(
        self,
        world: World,
        config: SimulatorConfig,
        seed: int,
        start: VehicleState | None = None,
        current: CurrentSpec | None = None,
    ) -> None:
        """``current``: the water's current (default: the one the world's spec sets,
        still water for a world without one; :mod:`hil.world.current`)."""
        self.world = world
        self.config = config
        self.seed = int(seed)
        self.clock = SimClock()
        # One stream per source of randomness, by index (adding a stream never moves
        # another's draws): 0-4 the sensors' noise as ever, 5 the true vehicle, 6 its
        # thrust noise, 7-11 the sensors' error terms, 12 the current's turbulence.
        streams = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(13)]
        self.true_vehicle = true_vehicle(config.vehicle, config.variation, streams[5])
        """The vehicle this run simulates (never the autonomy's to know)."""
        sc = config.sensors
        self.imu = Imu(sc.imu, streams[0], error_rng=streams[7])
        self.pressure = Pressure(sc.pressure, streams[1], error_rng=streams[8])
        self.tilt = Tilt(sc.tilt, streams[2], error_rng=streams[9])
        self.horizontal_sonar = Sonar(
            sc.horizontal_sonar, "horizontal", streams[3], error_rng=streams[10]
        )
        self.radial_sonar = Sonar(sc.radial_sonar, "radial", streams[4], error_rng=streams[11])
        self._held_messages: list[Message] = []
        """Messages stamped (by a sensor's latency) after the period that made them."""
        self.ground_truth = GroundTruthSampler(config.ground_truth_rate_hz)
        if start is None:
            start = default_start(world)
        self.vehicle = Vehicle(self.true_vehicle, start, streams[6])
        self.current = CurrentField(
            current if current is not None else world_current_spec(world), world, streams[12]
        )
        """The water's current (ground truth, never the autonomy's to know)."""
        self.current_at_vehicle = np.zeros(3)
        """The true current (world frame, m/s) at the vehicle during the last step: the
        water every ground-truth sample of that step moved through (sampled at the
        step's start, where the vehicle was)."""
        s = start
        self._last = Trajectory(
            np.array([0], dtype=np.int64),
            s.position[None, :],
            np.array([s.yaw]),
            np.array([s.roll]),
            np.array([s.pitch]),
            np.zeros((1, 3)),
            np.zeros((1, 3)),
            np.zeros((1, 3)),
            np.array([s.path_m]),
            None,
        )

    def sensor_truth(self) -> dict[str, float]:
        """The sensors' drawn error terms a log records as ground truth (for scoring
        the vehicle's own calibration; nothing on the vehicle's side reads them)."""
        return {
            "horizontal_head_offset_deg": math.degrees(self.horizontal_sonar.head_offset_rad),
            "radial_head_offset_deg": math.degrees(self.radial_sonar.head_offset_rad),
        }

    @property
    def step_ns(self) -> int:
        return round(self.config.substep_s * 1e9) * self.config.substeps_per_step

    def step(self, command: ThrusterCommand) -> list[Message]:
        """Advance one control period under ``command``; the messages it produced.

        A message is given out in the period its stamp falls in: one that a sensor's
        latency stamps after this period's end is held back to the period holding its
        stamp. Each period's messages are in stamp order (stable: at equal stamps, those
        held back first, then in the sensors' order below)."""
        cfg = self.config
        flow = None  # still water: the vehicle's arithmetic as without a current
        if not self.current.is_still:
            v = self.vehicle.state
            at = self.current.velocity_world([(v.x, v.y, v.z)], self.clock.now_ns * 1e-9)[0]
            self.current_at_vehicle = at
            flow = (float(at[0]), float(at[1]), float(at[2]))
        chunk = self.vehicle.advance(
            (command.surge, command.sway, command.heave, command.yaw),
            self.clock.now_ns,
            cfg.substeps_per_step,
            cfg.substep_s,
            self.world,
            flow,
        )
        span = Span.of(self._last, chunk)
        out: list[Message] = []
        self.ground_truth.sample(span, out)
        if not self.current.is_still and out:
            # the water's velocity where and when each ground-truth sample has the vehicle
            truth = [m for m in out if isinstance(m, GroundTruth)]
            flows = [
                self.current.velocity_world([m.position_world], m.stamp_ns * 1e-9)[0] for m in truth
            ]
            out.extend(CurrentTruth(m.stamp_ns, f) for m, f in zip(truth, flows, strict=True))
        self.imu.sample(span, out)
        self.pressure.sample(span, out)
        self.tilt.sample(span, out)
        self.horizontal_sonar.sample(span, self.world, out)
        self.radial_sonar.sample(span, self.world, out)
        if chunk.collided_at_ns is not None:
            speed = float(np.linalg.norm(self._last.velocity_world[-1]))
            out.append(CollisionEvent(chunk.collided_at_ns, chunk.position_world[-1].copy(), speed))
        out.sort(key=lambda m: m.stamp_ns)  # stable: same-time order is fixed above
        # at the drivers' precision; the IMU already reports so (one pass for all of its
        # samples, see reported_imu_blocks), and the ground truth is exact
        out = [
            m if isinstance(m, GroundTruth | CurrentTruth | ImuSample) else as_reported(m)
            for m in out
        ]
        end_ns = span.end_ns
        held = self._held_messages
        if held or (out and out[-1].stamp_ns > end_ns):
            out = held + out
            out.sort(key=lambda m: m.stamp_ns)
            self._held_messages = [m for m in out if m.stamp_ns > end_ns]
            out = [m for m in out if m.stamp_ns <= end_ns]
        self._last = chunk
        self.clock.advance_to(int(chunk.stamps_ns[-1]))
        return out


def default_start(world: World) -> VehicleState:
    """At the tether, facing along the tunnel that leaves it."""
    tether = np.asarray(world.tether_world, dtype=np.float64)
    yaw = 0.0
    graph = world.graph
    best = None
    for e in graph.edges:
        for pts in (e.polyline_world, e.polyline_world[::-1]):
            d = float(np.linalg.norm(pts[0] - tether))
            if best is None or d < best[0]:
                best = (d, pts)
    if best is not None and len(best[1]) > 1:
        v = best[1][1] - best[1][0]
        yaw = math.atan2(v[1], v[0])
    return VehicleState(float(tether[0]), float(tether[1]), float(tether[2]), yaw)

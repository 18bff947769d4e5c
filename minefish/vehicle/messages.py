"""The typed, timestamped messages every vehicle interface yields and consumes.

The in-process simulator, the MAVLink bridge and MCAP replay all speak these, so the
autonomy cannot tell them apart. Conventions:

* ``stamp_ns``: sim time in integer nanoseconds since the start of the run;
* world frame: right-handed, z up, z = 0 at the water surface (``depth_m == -z``);
* body frame: x forward, y left, z up (FLU); ``q_wxyz`` rotates body into world;
* units in names; arrays are float64 NumPy arrays (JSON lists in logs).

Sensor messages carry only what the real sensor reports. :class:`GroundTruth` is
for logging and evaluation and must never reach the autonomy.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class ImuSample:
    """Accelerometer (specific force, includes gravity) and gyro, body frame."""

    topic: ClassVar[str] = "/sensors/imu"
    stamp_ns: int
    accel_mps2: FloatArray
    gyro_radps: FloatArray


@dataclass(frozen=True)
class DepthSample:
    """Pressure sensor: absolute pressure and the depth the driver derives from it."""

    topic: ClassVar[str] = "/sensors/depth"
    stamp_ns: int
    pressure_pa: float
    depth_m: float


@dataclass(frozen=True)
class TiltSample:
    """Roll and pitch from the tilt sensor (absolute, gravity referenced)."""

    topic: ClassVar[str] = "/sensors/tilt"
    stamp_ns: int
    roll_rad: float
    pitch_rad: float


@dataclass(frozen=True)
class HorizontalSonarBeam:
    """One beam of the mechanically scanned sonar in the horizontal plane.

    ``angle_rad`` is the head angle about body z, 0 = forward, counter-clockwise.
    ``range_m`` is NaN when no echo came back; ``intensity`` is 0..1.
    """

    topic: ClassVar[str] = "/sensors/horizontal_sonar"
    stamp_ns: int
    angle_rad: float
    range_m: float
    intensity: float
    max_range_m: float


@dataclass(frozen=True)
class RadialSonarScan:
    """One full turn of the radial profiling sonar around the body x axis.

    Beams were taken one after another at ``beam_stamps_ns`` (the vehicle moved during
    the turn); beam angle ``a`` points along ``(0, -sin a, cos a)`` in the body frame
    (0 = up, turning right-handed about x). ``ranges_m`` is NaN where no echo came back.
    ``stamp_ns`` is the time of the last beam.
    """

    topic: ClassVar[str] = "/sensors/radial_sonar"
    stamp_ns: int
    beam_stamps_ns: IntArray
    beam_angles_rad: FloatArray
    ranges_m: FloatArray
    max_range_m: float


@dataclass(frozen=True)
class GroundTruth:
    """The true vehicle state (evaluation and logging only)."""

    topic: ClassVar[str] = "/ground_truth/state"
    stamp_ns: int
    position_world: FloatArray
    q_wxyz: FloatArray
    velocity_world: FloatArray
    angular_velocity_body: FloatArray
    path_m: float


@dataclass(frozen=True)
class CurrentTruth:
    """The true water current at the vehicle (evaluation and logging only), recorded at
    the ground truth's stamps while the water moves (nothing is recorded in still
    water). MAVLink's HIL messages have no field for it: only a simulator in the same
    process records it."""

    topic: ClassVar[str] = "/ground_truth/current"
    stamp_ns: int
    velocity_world: FloatArray


@dataclass(frozen=True)
class ThrusterCommand:
    """Normalised thruster demands, each in -1..1 (surge, sway, heave, yaw)."""

    topic: ClassVar[str] = "/commands/thrusters"
    stamp_ns: int
    surge: float
    sway: float
    heave: float
    yaw: float


@dataclass(frozen=True)
class CollisionEvent:
    """The vehicle touched a wall and was stopped there."""

    topic: ClassVar[str] = "/events/collision"
    stamp_ns: int
    position_world: FloatArray
    speed_mps: float


@dataclass(frozen=True)
class SensorFault:
    """A sensor reading rejected at its source (NaN, out of range), counted, not lost."""

    topic: ClassVar[str] = "/events/sensor_fault"
    stamp_ns: int
    sensor: str
    reason: str
    extra: dict[str, float] = field(default_factory=dict)


Message = (
    ImuSample
    | DepthSample
    | TiltSample
    | HorizontalSonarBeam
    | RadialSonarScan
    | GroundTruth
    | CurrentTruth
    | ThrusterCommand
    | CollisionEvent
    | SensorFault
)

MESSAGE_TYPES: tuple[type, ...] = (
    ImuSample,
    DepthSample,
    TiltSample,
    HorizontalSonarBeam,
    RadialSonarScan,
    GroundTruth,
    ThrusterCommand,
    CollisionEvent,
    SensorFault,
    CurrentTruth,
)


def _f32(x: float) -> float:
    return float(np.float32(x))


def _f32_array(a: FloatArray) -> FloatArray:
    out: FloatArray = np.asarray(a, dtype=np.float64).astype(np.float32).astype(np.float64)
    return out


def as_reported(msg: Message) -> Message:
    """``msg`` at the precision the vehicle's drivers report it: float32 for IMU, tilt,
    sonar ranges and intensities, collisions and thruster demands (what MAVLink carries);
    sonar head angles (exact steps), stamps, pressure (whole sensor counts) and the
    ground truth unchanged. The simulator reports this way and the controller commands
    this way, so a mission run in-process and one over MAVLink see the same numbers."""
    if isinstance(msg, ImuSample):
        return dataclasses.replace(
            msg, accel_mps2=_f32_array(msg.accel_mps2), gyro_radps=_f32_array(msg.gyro_radps)
        )
    if isinstance(msg, TiltSample):
        return dataclasses.replace(msg, roll_rad=_f32(msg.roll_rad), pitch_rad=_f32(msg.pitch_rad))
    if isinstance(msg, HorizontalSonarBeam):
        return dataclasses.replace(
            msg,
            range_m=_f32(msg.range_m),
            intensity=_f32(msg.intensity),
            max_range_m=_f32(msg.max_range_m),
        )
    if isinstance(msg, RadialSonarScan):
        return dataclasses.replace(
            msg, ranges_m=_f32_array(msg.ranges_m), max_range_m=_f32(msg.max_range_m)
        )
    if isinstance(msg, CollisionEvent):
        return dataclasses.replace(
            msg, position_world=_f32_array(msg.position_world), speed_mps=_f32(msg.speed_mps)
        )
    if isinstance(msg, ThrusterCommand):
        return dataclasses.replace(
            msg,
            surge=_f32(msg.surge),
            sway=_f32(msg.sway),
            heave=_f32(msg.heave),
            yaw=_f32(msg.yaw),
        )
    return msg

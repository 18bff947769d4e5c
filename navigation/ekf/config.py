"""The configuration of the navigation filter: noise densities, initial uncertainty, gates.

:class:`FilterConfig` (with :class:`InitialUncertainty` and :class:`GateConfig`) is
what :class:`~navigation.ekf.filter.NavigationFilter` is built from; it also turns
itself into the models' parameters (:mod:`navigation.models`) and the initial
covariance.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, NonNegativeFloat

from minefish.vehicle.description import (
    ImuSpec,
    NominalDynamics,
    PressureSpec,
    SensorSpecs,
    depth_sigma_m,
)
from navigation.ekf.state import FloatArray
from navigation.models import MotionParams, ProcessNoise

_IMU_DEFAULTS = ImuSpec()
_DEPTH_SIGMA_DEFAULT = depth_sigma_m(PressureSpec())


class GateConfig(BaseModel):
    """Chi-square quantiles of the Mahalanobis gates; ``None`` switches a gate off."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    depth: float | None = Field(0.997, gt=0, lt=1, description="quantile, 1 dof")
    relative_pose: float | None = Field(0.997, gt=0, lt=1, description="quantile, 3 dof")
    pose_fix: float | None = Field(0.997, gt=0, lt=1, description="quantile, 3 dof")
    gyro_step_radps: float | None = Field(
        0.5,
        gt=0,
        description=(
            "largest change of a gyro axis between consecutive samples that is believed: "
            "at 100 Hz, 0.5 rad/s is 50 rad/s^2, far beyond what a small AUV can do, so a "
            "bigger step is a spike and the last good reading is held in its place, unless "
            "the next sample confirms the new level (a real step: a vehicle stopped dead)"
        ),
    )


class InitialUncertainty(BaseModel):
    """1-sigma uncertainty of the initial state.

    x, y and yaw are not observable in absolute terms here (no GPS, no compass): the
    start pose defines the map frame, so their defaults are small. Depth is unknown
    until the first pressure reading, hence large (it also keeps the depth gate from
    locking the first reading out).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    position_m: float = Field(0.1, ge=0, description="x and y")
    depth_m: float = Field(100.0, ge=0, description="z")
    yaw_rad: float = Field(0.01, ge=0)
    velocity_mps: float = Field(0.2, ge=0, description="u, v and w")
    yaw_rate_radps: float = Field(0.05, ge=0)
    gyro_bias_radps: float = Field(_IMU_DEFAULTS.gyro_bias_initial, ge=0)
    thrust_gain: float | None = Field(
        None,
        ge=0,
        description=(
            "1 sigma of the surge and sway thrust gain errors KU, KV; None: from the vehicle "
            "description's thrust and drag tolerances (NominalDynamics.thrust_gain_sigma)"
        ),
    )


class FilterConfig(BaseModel):
    """Noise densities, initial uncertainty, gates and bookkeeping of the filter.

    Defaults follow the nominal sensors of
    :class:`minefish.vehicle.description.VehicleDescription` (use :meth:`from_sensors`
    for other parts): gyro white noise 8.7e-5 rad/s/sqrt(Hz) and
    bias walk 8.7e-6 rad/s/sqrt(s); depth noise 2.1 mm from 20 Pa of noise and 20 Pa
    quantisation in fresh water. The velocity densities are tuning: without a DVL
    nothing measures u and v directly, so they say how fast the velocity may change
    between relative-pose fixes.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    gyro_noise_density: float = Field(
        _IMU_DEFAULTS.gyro_noise_density, ge=0, description="rad/s/sqrt(Hz)"
    )
    gyro_bias_walk: float = Field(_IMU_DEFAULTS.gyro_bias_walk, ge=0, description="rad/s/sqrt(s)")
    depth_noise_m: float = Field(_DEPTH_SIGMA_DEFAULT, gt=0, description="1 sigma")
    velocity_noise_density: tuple[NonNegativeFloat, NonNegativeFloat, NonNegativeFloat] = Field(
        (0.1, 0.05, 0.05), description="u, v, w of the damped random walk, m/s/sqrt(s)"
    )
    velocity_damping_time_s: float = Field(
        10.0, gt=0, description="time constant of the damped random walk"
    )
    position_noise_density: float = Field(0.005, ge=0, description="m/sqrt(s)")
    # Chosen on the navigation bench's development seeds (0-6: three mines, four caves,
    # 500 m): under the realistic profile the worst drift was 16.8 % at 1e-3 and 7.9 %
    # at 3e-4 (mean 5.3 % and 3.6 %; no gain state at all: worst 39.5 %, mean 13.8 %);
    # under the ideal one, whose true gain is nominal, the worst was 1.31 % and 1.14 %
    # (no gain state: 1.80 %). 3e-4 lets the gain move 2 % in an hour's dive.
    thrust_gain_walk: float = Field(
        3.0e-4, ge=0, description="random walk of the surge thrust gain KU, 1/sqrt(s)"
    )
    thruster_model: bool = Field(
        False, description="drive u, v, w by the thruster commands and the vehicle's drag"
    )
    thruster_noise_density: tuple[NonNegativeFloat, NonNegativeFloat, NonNegativeFloat] = Field(
        (0.03, 0.03, 0.03), description="u, v, w model error of the thruster model, m/s/sqrt(s)"
    )
    vehicle: NominalDynamics = NominalDynamics()
    velocity_frame: Literal["level", "body"] = Field(
        "level", description="u, v, w in the level yaw-turned frame (as hil.vehicle) or body"
    )
    initial: InitialUncertainty = InitialUncertainty()
    gates: GateConfig = GateConfig()
    history_s: float = Field(
        12.0, gt=0, le=300, description="how late a measurement (or a clone) may come"
    )
    max_clones: int = Field(4, ge=1, le=64)
    max_step_s: float = Field(
        0.05, gt=0, le=1.0, description="longer IMU gaps are integrated in steps of this"
    )

    @classmethod
    def from_sensors(cls, sensors: SensorSpecs, **overrides: Any) -> FilterConfig:
        """The defaults, with the gyro and depth noise of ``sensors`` (the vehicle
        description's nominal specifications); then ``overrides``."""
        initial = InitialUncertainty(gyro_bias_radps=sensors.imu.gyro_bias_initial)
        values: dict[str, Any] = {
            "gyro_noise_density": sensors.imu.gyro_noise_density,
            "gyro_bias_walk": sensors.imu.gyro_bias_walk,
            "depth_noise_m": depth_sigma_m(sensors.pressure),
            "initial": initial,
        }
        values.update(overrides)
        return cls(**values)

    def motion_params(self) -> MotionParams:
        if self.thruster_model:
            return MotionParams.from_vehicle(
                self.vehicle,
                velocity_model="thruster",
                velocity_frame=self.velocity_frame,
                damping_time_s=self.velocity_damping_time_s,
            )
        return MotionParams(
            velocity_model="random_walk",
            velocity_frame=self.velocity_frame,
            damping_time_s=self.velocity_damping_time_s,
        )

    def process_noise(self) -> ProcessNoise:
        return ProcessNoise(
            gyro_noise_density=self.gyro_noise_density,
            gyro_bias_walk=self.gyro_bias_walk,
            velocity_noise_density=(
                self.thruster_noise_density if self.thruster_model else self.velocity_noise_density
            ),
            position_noise_density=self.position_noise_density,
            thrust_gain_walk=self.thrust_gain_walk,
        )

    def initial_covariance(self) -> FloatArray:
        i = self.initial
        sig = (
            i.position_m,
            i.position_m,
            i.depth_m,
            i.yaw_rad,
            i.velocity_mps,
            i.velocity_mps,
            i.velocity_mps,
            i.yaw_rate_radps,
            i.gyro_bias_radps,
            *(2 * (self.vehicle.thrust_gain_sigma() if i.thrust_gain is None else i.thrust_gain,)),
        )
        return np.diag(np.square(np.array(sig, dtype=np.float64)))

"""The vehicle description: what the autonomy is told about the vehicle it drives.

A real vehicle's software knows its vehicle from a data sheet and a few trials: the
hull's size, a nominal mass, drag and thrust, and each sensor's rate, range and noise
as its maker specifies them. It does not know the vehicle's true parameters, and it
never reads a simulator's configuration. This module is that data sheet, held apart
from the simulator's own configuration of the vehicle it simulates
(:class:`hil.vehicle.VehicleConfig`, :class:`hil.sensors.config.SensorSuiteConfig`):
the navigation filter, the controller and the agent take a :class:`VehicleDescription`,
the simulator takes its own. The two are equal by default (a vehicle built to its data
sheet); a mission may describe its vehicle otherwise (``vehicle.description`` in the
mission), and a simulator may simulate another.

Defaults: a torpedo-shaped AUV of about 30 kg, 1.2 m long and 0.19 m across that fits
down an 8-inch borehole; a consumer MEMS IMU, a 30-bar pressure sensor, a tilt sensor,
a mechanically scanned horizontal sonar and a radial profiling sonar (the figures are
in each class's fields).
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field

__all__ = [
    "GRAVITY_MPS2",
    "VEHICLE_DESCRIPTION_METADATA",
    "ImuSpec",
    "NominalDynamics",
    "PressureSpec",
    "SensorSpecs",
    "SonarSpec",
    "TiltSpec",
    "VehicleDescription",
    "depth_sigma_m",
    "water_density_kgm3",
]

GRAVITY_MPS2 = 9.80665
VEHICLE_DESCRIPTION_METADATA = "minefish.vehicle_description"
"""The metadata record of a mission log holding the description the autonomy was given
(``json``: :meth:`VehicleDescription.model_dump_json`)."""


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class NominalDynamics(_Spec):
    """The vehicle's nominal rigid-body and hydrodynamic parameters (SI units; the
    per-axis tuples are surge, sway, heave, yaw)."""

    mass_kg: float = Field(30.0, gt=0)
    length_m: float = Field(1.2, gt=0)
    hull_radius_m: float = Field(0.095, gt=0)
    added_mass_surge_kg: float = Field(3.0, ge=0)
    added_mass_sway_kg: float = Field(25.0, ge=0)
    added_mass_heave_kg: float = Field(25.0, ge=0)
    yaw_inertia_kgm2: float = Field(4.0, gt=0)
    drag_linear: tuple[float, float, float, float] = (8.0, 25.0, 25.0, 3.0)
    drag_quadratic: tuple[float, float, float, float] = (55.0, 160.0, 160.0, 6.0)
    max_thrust: tuple[float, float, float, float] = (40.0, 12.0, 12.0, 4.0)
    net_buoyancy_n: float = Field(0.5, description="positive: the hull floats up slowly")
    thrust_tolerance_fraction: float = Field(
        0.10, ge=0, le=1, description="1 sigma of the true thrust about max_thrust (propellers)"
    )
    drag_tolerance_fraction: float = Field(
        0.30, ge=0, le=1, description="1 sigma of the true drag about the drag coefficients"
    )

    def thrust_gain_sigma(self) -> float:
        """1 sigma of the surge thrust gain the navigation filter estimates: at cruise
        the speed goes as sqrt(thrust / drag), so a thrust error and a drag error move
        it alike, and the gain that gives the true cruise speed on the nominal drag is
        off by both (to first order, independent)."""
        return math.hypot(self.thrust_tolerance_fraction, self.drag_tolerance_fraction)


class ImuSpec(_Spec):
    """A consumer MEMS IMU (MPU-6000 / BMI088 class), as its data sheet gives it."""

    rate_hz: float = Field(100.0, gt=0, le=1000)
    gyro_noise_density: float = Field(8.7e-5, ge=0, description="rad/s/sqrt(Hz)")
    gyro_bias_initial: float = Field(1.7e-3, ge=0, description="rad/s, 1 sigma at switch-on")
    gyro_bias_walk: float = Field(8.7e-6, ge=0, description="rad/s/sqrt(s)")
    accel_noise_density: float = Field(1.5e-3, ge=0, description="m/s^2/sqrt(Hz)")
    accel_bias_initial: float = Field(0.2, ge=0, description="m/s^2, 1 sigma at switch-on")
    accel_bias_walk: float = Field(3.0e-4, ge=0, description="m/s^2/sqrt(s)")


class PressureSpec(_Spec):
    """A 30-bar gel-filled pressure sensor (MS5837-30BA class)."""

    rate_hz: float = Field(10.0, gt=0, le=200)
    water: str = Field("fresh", pattern="^(fresh|salt)$")
    atmosphere_pa: float = Field(101_325.0, gt=0)
    noise_pa: float = Field(20.0, ge=0)
    quantisation_pa: float = Field(20.0, ge=0)

    @property
    def density_kgm3(self) -> float:
        return water_density_kgm3(self.water)


class TiltSpec(_Spec):
    rate_hz: float = Field(20.0, gt=0, le=500)
    noise_rad: float = Field(3.5e-3, ge=0)
    bias_rad: float = Field(5.0e-3, ge=0, description="1 sigma, fixed per unit")


class SonarSpec(_Spec):
    """A mechanically scanned sonar head: its step, turn, range, beam and range noise."""

    step_deg: float = Field(1.8, gt=0, le=45)
    turn_period_s: float = Field(6.0, gt=0)
    max_range_m: float = Field(20.0, gt=0, le=300)
    beam_width_deg: float = Field(2.0, ge=0, le=30, description="in the scan plane")
    beam_height_deg: float = Field(25.0, ge=0, le=60, description="across the scan plane")
    range_noise_m: float = Field(0.05, ge=0)
    mounting_yaw_sigma_deg: float = Field(
        1.0,
        ge=0,
        le=10,
        description=(
            "1 sigma of the head's zero on its mount against the hull's axis, uncalibrated "
            "(a head bolted to a bracket by hand: a degree)"
        ),
    )

    @property
    def beams_per_turn(self) -> int:
        return max(1, round(360.0 / self.step_deg))


def _radial_default() -> SonarSpec:
    """The radial profiling sonar (881L profiling class): a narrow beam, a turn in 2 s."""
    return SonarSpec(
        step_deg=2.0,
        turn_period_s=2.0,
        beam_width_deg=1.5,
        beam_height_deg=1.5,
        range_noise_m=0.02,
    )


class SensorSpecs(_Spec):
    imu: ImuSpec = ImuSpec()
    pressure: PressureSpec = PressureSpec()
    tilt: TiltSpec = TiltSpec()
    horizontal_sonar: SonarSpec = SonarSpec()
    radial_sonar: SonarSpec = Field(default_factory=_radial_default)


class VehicleDescription(_Spec):
    """What the autonomy is told about its vehicle (module docstring)."""

    name: str = Field("minefish-190", min_length=1, description="the vehicle's type")
    dynamics: NominalDynamics = NominalDynamics()
    sensors: SensorSpecs = SensorSpecs()


def water_density_kgm3(water: str) -> float:
    return 997.0 if water == "fresh" else 1025.0


def depth_sigma_m(pressure: PressureSpec) -> float:
    """1-sigma depth error of one reading: white noise plus uniform quantisation."""
    var_pa = pressure.noise_pa**2 + pressure.quantisation_pa**2 / 12.0
    return math.sqrt(var_pa) / (pressure.density_kgm3 * GRAVITY_MPS2)

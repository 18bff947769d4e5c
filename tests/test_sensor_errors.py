"""The sensors' real error terms (hil.sensors.config): off, they change nothing, bit for
bit; on, each one is the error it claims (scale factor, misalignment, g-sensitivity,
bias instability, a tilt sensor reading the specific force, a wrong water density, an
offset drift, latency and jitter), drawn from its own stream, deterministically."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from worlds import DEPTH_Z, straight_tunnel

from hil.log.records import FileOrderReader, decode
from hil.log.replay_link import COMMAND_TOPIC, is_vehicle_message
from hil.mavlink.loopback import CodecLink
from hil.sensors.config import (
    ImuConfig,
    PressureConfig,
    SensorSuiteConfig,
    SonarConfig,
    TiltConfig,
    Timing,
    radial_sonar_default,
)
from hil.sensors.models import Imu, Pressure, Span, Tilt
from hil.simulator import Simulator, SimulatorConfig
from hil.vehicle import GRAVITY_MPS2, Trajectory, VehicleConfig, VehicleState
from minefish.apps.replay import read_recorded_run, rebuild_mission
from minefish.core.numeric_env import environment_differences, numeric_environment
from minefish.vehicle.messages import (
    DepthSample,
    GroundTruth,
    HorizontalSonarBeam,
    ImuSample,
    Message,
    RadialSonarScan,
    ThrusterCommand,
    TiltSample,
)
from navigation.ekf.config import FilterConfig
from navigation.ekf.filter import NavigationFilter

GOLDEN = Path(__file__).resolve().parent / "golden"
NS = 1_000_000_000
STILL = VehicleConfig(net_buoyancy_n=0.0)
PURE_YAW = VehicleConfig(net_buoyancy_n=0.0, yaw_to_roll_coupling=0.0)
QUIET_IMU = {
    "gyro_noise_density": 0.0,
    "gyro_bias_initial": 0.0,
    "gyro_bias_walk": 0.0,
    "accel_noise_density": 0.0,
    "accel_bias_initial": 0.0,
    "accel_bias_walk": 0.0,
}
SENSOR_TYPES = (ImuSample, DepthSample, TiltSample, HorizontalSonarBeam, RadialSonarScan)


def run(sim: Simulator, seconds: float, command: tuple[float, ...] = (0.0,) * 4) -> list[Any]:
    out: list[Any] = []
    for _ in range(round(seconds / 0.1)):
        out += sim.step(ThrusterCommand(sim.clock.now_ns, *command))
    return out


def simulator(
    seed: int = 3, vehicle: VehicleConfig = STILL, length_m: float = 40.0, **sensors: Any
) -> Simulator:
    config = SimulatorConfig(vehicle=vehicle, sensors=SensorSuiteConfig(**sensors))
    return Simulator(
        straight_tunnel(length_m=length_m), config, seed, VehicleState(10.0, 0.0, DEPTH_Z, 0.0)
    )


def same_values(a: object, b: object) -> bool:
    """Two messages of one type with the same fields, bit for bit (NaN equal to NaN)."""
    if type(a) is not type(b):
        return False
    assert dataclasses.is_dataclass(a)
    assert dataclasses.is_dataclass(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray | float) or isinstance(y, np.ndarray | float):
            xa = np.asarray(x, dtype=np.float64)
            ya = np.asarray(y, dtype=np.float64)
            if xa.shape != ya.shape or not np.all(xa.view(np.uint64) == ya.view(np.uint64)):
                return False
        elif x != y:
            return False
    return True


def same_messages(a: list[Any], b: list[Any]) -> bool:
    return len(a) == len(b) and all(same_values(x, y) for x, y in zip(a, b, strict=True))


def of(kind: type, messages: list[Any]) -> list[Any]:
    return [m for m in messages if isinstance(m, kind)]


def unstamped(m: Any) -> Any:
    """``m`` without its stamps (the content alone)."""
    if isinstance(m, RadialSonarScan):
        return dataclasses.replace(m, stamp_ns=0, beam_stamps_ns=0 * m.beam_stamps_ns)
    return dataclasses.replace(m, stamp_ns=0)


def truth_by_stamp(messages: list[Any]) -> dict[int, GroundTruth]:
    return {m.stamp_ns: m for m in messages if isinstance(m, GroundTruth)}


# -- off: nothing changes --------------------------------------------------------------


ZEROS = Timing(latency_s=0.0, jitter_s=0.0)
EXPLICIT_ZEROS = {
    "imu": ImuConfig(
        gyro_scale_sigma=0.0,
        accel_scale_sigma=0.0,
        misalignment_sigma_rad=0.0,
        gyro_g_sensitivity=0.0,
        gyro_bias_drift=0.0,
        accel_bias_drift=0.0,
        bias_drift_tau_s=50.0,  # with no drift, its time constant changes nothing
        timing=ZEROS,
    ),
    "pressure": PressureConfig(density_error_fraction=0.0, offset_drift_pa_per_s=0.0, timing=ZEROS),
    "tilt": TiltConfig(reads_specific_force=False, timing=ZEROS),
    "horizontal_sonar": SonarConfig(timing=ZEROS),
    "radial_sonar": radial_sonar_default().model_copy(update={"timing": ZEROS}),
}


def test_defaults_are_the_error_terms_given_as_zero() -> None:
    command = (0.5, 0.1, 0.05, 0.3)
    default = run(simulator(vehicle=VehicleConfig()), 8.0, command)
    explicit = run(simulator(vehicle=VehicleConfig(), **EXPLICIT_ZEROS), 8.0, command)
    assert {type(m) for m in default} >= set(SENSOR_TYPES)
    assert same_messages(default, explicit)


OFF = {
    "imu": {
        "gyro_scale_sigma": 0.0,
        "accel_scale_sigma": 0.0,
        "misalignment_sigma_rad": 0.0,
        "gyro_g_sensitivity": 0.0,
        "gyro_bias_drift": 0.0,
        "accel_bias_drift": 0.0,
    },
    "pressure": {"density_error_fraction": 0.0, "offset_drift_pa_per_s": 0.0},
    "tilt": {"reads_specific_force": False},
}


def test_settings_recorded_before_the_error_terms_read_with_every_term_off() -> None:
    for name in ("procedural", "sensor_faults"):
        recorded = json.loads(read_recorded_run(GOLDEN / name / "log.mcap").simulator_json)
        # the settings as a log recorded before the error terms existed holds them:
        # the golden log's own, without the terms' keys
        sensors = {
            sensor: {
                k: v for k, v in fields.items() if k != "timing" and k not in OFF.get(sensor, {})
            }
            for sensor, fields in recorded["sensors"].items()
        }
        sensors["imu"].pop("bias_drift_tau_s", None)
        assert "timing" not in sensors["imu"]
        now = SensorSuiteConfig.model_validate(sensors).model_dump(mode="json")
        for sensor, fields in now.items():
            for key, value in fields.items():
                if key in sensors[sensor]:
                    assert value == sensors[sensor][key], (sensor, key)
                elif key == "timing":
                    assert value == {"latency_s": 0.0, "jitter_s": 0.0}
                elif key != "bias_drift_tau_s":  # without a drift, no matter
                    assert value == OFF[sensor][key], (sensor, key)
    on = SensorSuiteConfig(
        imu=ImuConfig(gyro_scale_sigma=0.01, timing=Timing(latency_s=0.003)),
        tilt=TiltConfig(reads_specific_force=True),
    )
    dumped = on.model_dump(mode="json")
    assert dumped["imu"]["gyro_scale_sigma"] == 0.01
    assert dumped["imu"]["timing"] == {"latency_s": 0.003, "jitter_s": 0.0}
    assert dumped["tilt"]["reads_specific_force"] is True
    assert SensorSuiteConfig.model_validate_json(on.model_dump_json()) == on
    with pytest.raises(ValueError, match="extra"):
        ImuConfig.model_validate({"timing": {"latency_s": 0.003, "delay": 1}})


def _periods(path: str, seconds: float) -> list[tuple[ThrusterCommand, list[Message]]]:
    """The logged command and vehicle messages of each control period (file order)."""
    periods: list[tuple[ThrusterCommand, list[Message]]] = []
    current: tuple[ThrusterCommand, list[Message]] | None = None
    for raw in FileOrderReader(path):
        if raw.topic == COMMAND_TOPIC:
            if current is not None:
                periods.append(current)
            if len(periods) >= round(seconds * 10):
                return periods
            command = decode(raw, path)
            assert isinstance(command, ThrusterCommand)
            current = (command, [])
        elif current is not None and is_vehicle_message(raw):
            current[1].append(decode(raw, path))
    return periods


def _close(a: object, b: object, relative: float) -> bool:
    if type(a) is not type(b):
        return False
    assert dataclasses.is_dataclass(a)
    assert dataclasses.is_dataclass(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray | float):
            if not np.allclose(x, y, rtol=relative, atol=relative, equal_nan=True):
                return False
        elif x != y:
            return False
    return True


@pytest.mark.parametrize(("name", "seconds"), [("sensor_faults", 110.0), ("procedural", 30.0)])
def test_the_simulator_sends_what_the_golden_runs_logged(name: str, seconds: float) -> None:
    """Before the error terms, these runs logged every vehicle message: the simulator of
    today, stepped with the logged commands, must send them again (bit for bit in the
    recording's numeric environment, else within the replay's foreign tolerance)."""
    path = str(GOLDEN / name / "log.mcap")
    recorded = read_recorded_run(path)
    # force: this checks the simulator's messages, not that the settings rebuild (the
    # golden replay tests check that)
    loaded, world = rebuild_mission(recorded, force=True)
    sim = Simulator(world, loaded.simulator, loaded.mission.seed)
    same_env = not tuple(
        environment_differences(recorded.numeric_environment, numeric_environment())
    )
    periods = _periods(path, seconds)
    assert len(periods) > 200
    for command, logged in periods:
        sent = sim.step(command)
        assert len(sent) == len(logged), command.stamp_ns
        for a, b in zip(sent, logged, strict=True):
            ok = same_values(a, b) if same_env else _close(a, b, 1e-9)
            assert ok, (command.stamp_ns, a, b)


# -- IMU ---------------------------------------------------------------------------------


def test_gyro_scale_factor_is_a_proportional_error_at_a_constant_turn_rate() -> None:
    sim = simulator(imu=ImuConfig(**QUIET_IMU, gyro_scale_sigma=0.01))
    s = sim.imu.gyro_scale
    assert np.all(s != 0.0)
    msgs = run(sim, 20.0, (0.0, 0.0, 0.0, 0.6))
    truth = truth_by_stamp(msgs)
    turning = [
        (m, truth[m.stamp_ns])
        for m in of(ImuSample, msgs)
        if m.stamp_ns in truth and m.stamp_ns > 10 * NS
    ]
    assert len(turning) > 400
    r = np.array([gt.angular_velocity_body[2] for _, gt in turning])
    assert abs(r.mean()) > 0.2  # turning
    assert np.ptp(r) < 0.01 * abs(r.mean())  # steadily
    for m, gt in turning:
        assert m.gyro_radps == pytest.approx(
            (1.0 + s) * gt.angular_velocity_body, rel=1e-6, abs=1e-9
        )
    error = np.array([m.gyro_radps[2] for m, _ in turning]) - r
    assert error / r == pytest.approx(np.full(len(r), s[2]), rel=1e-3)


def test_scale_factors_and_misalignments_are_drawn_with_their_spread() -> None:
    cfg = ImuConfig(gyro_scale_sigma=0.01, accel_scale_sigma=0.005, misalignment_sigma_rad=0.02)
    units = [
        Imu(cfg, np.random.default_rng(0), error_rng=np.random.default_rng(k)) for k in range(300)
    ]
    off = ~np.eye(3, dtype=bool)
    assert np.std([u.gyro_scale for u in units]) == pytest.approx(0.01, rel=0.1)
    assert np.std([u.accel_scale for u in units]) == pytest.approx(0.005, rel=0.1)
    assert np.std([u.gyro_misalignment[off] for u in units]) == pytest.approx(0.02, rel=0.1)
    assert np.std([u.accel_misalignment[off] for u in units]) == pytest.approx(0.02, rel=0.1)
    assert all(np.all(np.diag(u.gyro_misalignment) == 0.0) for u in units)
    # gyro and accelerometer axes are misaligned independently
    g = np.array([u.gyro_misalignment[off] for u in units]).ravel()
    a = np.array([u.accel_misalignment[off] for u in units]).ravel()
    assert abs(np.corrcoef(g, a)[0, 1]) < 0.1


def test_misalignment_shows_a_pure_yaw_rotation_on_the_x_and_y_gyros() -> None:
    sim = simulator(vehicle=PURE_YAW, imu=ImuConfig(**QUIET_IMU, misalignment_sigma_rad=0.01))
    e, ea = sim.imu.gyro_misalignment, sim.imu.accel_misalignment
    msgs = run(sim, 10.0, (0.0, 0.0, 0.0, 0.6))
    truth = truth_by_stamp(msgs)
    pairs = [(m, truth[m.stamp_ns]) for m in of(ImuSample, msgs) if m.stamp_ns in truth]
    rates = np.array([gt.angular_velocity_body for _, gt in pairs])
    assert np.all(rates[:, :2] == 0.0)  # yaw, nothing else
    assert rates[:, 2].max() > 0.2
    gyro = np.array([m.gyro_radps for m, _ in pairs])
    assert gyro[:, 0] == pytest.approx(e[0, 2] * rates[:, 2], rel=1e-5, abs=1e-9)
    assert gyro[:, 1] == pytest.approx(e[1, 2] * rates[:, 2], rel=1e-5, abs=1e-9)
    assert np.abs(gyro[-1, :2]).min() > 1e-5  # seen on both
    # the accelerometer's own cross-axis terms put gravity on x and y
    accel = np.array([m.accel_mps2 for m, _ in pairs])
    assert accel[:, 0].mean() == pytest.approx(ea[0, 2] * GRAVITY_MPS2, rel=1e-3, abs=1e-4)
    assert accel[:, 1].mean() == pytest.approx(ea[1, 2] * GRAVITY_MPS2, rel=1e-3, abs=1e-4)


def test_gyro_g_sensitivity_reads_gravity_as_a_rate() -> None:
    sim = simulator(imu=ImuConfig(**QUIET_IMU, gyro_g_sensitivity=1.8e-4))
    g = sim.imu.gyro_g_matrix
    assert np.all(g != 0.0)
    gyro = np.array([m.gyro_radps for m in of(ImuSample, run(sim, 1.0))])
    assert gyro == pytest.approx(np.tile(g[:, 2] * GRAVITY_MPS2, (len(gyro), 1)), rel=1e-5)


def _trajectory(
    stamps_ns: np.ndarray,
    accel_world: tuple[float, float, float] = (0.0, 0.0, 0.0),
    yaw: float = 0.0,
) -> Trajectory:
    n = len(stamps_ns)
    return Trajectory(
        stamps_ns.astype(np.int64),
        np.tile([10.0, 0.0, DEPTH_Z], (n, 1)),
        np.full(n, yaw),
        np.zeros(n),
        np.zeros(n),
        np.zeros((n, 3)),
        np.tile(accel_world, (n, 1)),
        np.zeros((n, 3)),
        np.zeros(n),
        None,
    )


def _spans(seconds: float, **still: Any) -> list[Span]:
    """A steady state (the kinematics as given, nothing else) in 0.1 s spans."""
    previous = _trajectory(np.array([0]), **still)
    spans = []
    for k in range(round(seconds * 10)):
        chunk = _trajectory(k * 100_000_000 + 10_000_000 * np.arange(1, 11), **still)
        spans.append(Span.of(previous, chunk))
        previous = chunk
    return spans


def test_bias_instability_is_a_gauss_markov_of_the_configured_spread_and_time() -> None:
    sigma, tau = 1e-3, 5.0
    cfg = ImuConfig(
        **QUIET_IMU,
        rate_hz=10.0,
        gyro_bias_drift=sigma,
        accel_bias_drift=2 * sigma,
        bias_drift_tau_s=tau,
    )
    imu = Imu(cfg, np.random.default_rng(1), error_rng=np.random.default_rng(2))
    out: list[Any] = []
    for span in _spans(2000.0):
        imu.sample(span, out)
    gyro = np.array([m.gyro_radps for m in out])
    accel = np.array([m.accel_mps2 for m in out]) - [0.0, 0.0, GRAVITY_MPS2]
    assert len(gyro) == 20_000
    assert gyro.std(axis=0) == pytest.approx([sigma] * 3, rel=0.15)
    assert accel.std(axis=0) == pytest.approx([2 * sigma] * 3, rel=0.15)
    lag = round(tau * 10)
    for axis in range(3):
        x = gyro[:, axis] - gyro[:, axis].mean()
        rho = float(x[:-lag] @ x[lag:]) / float(x @ x)
        assert rho == pytest.approx(math.exp(-1.0), abs=0.12)
    assert abs(np.corrcoef(gyro[:, 0], accel[:, 0])[0, 1]) < 0.15  # drawn apart


# -- tilt --------------------------------------------------------------------------------


def test_a_tilt_sensor_reading_specific_force_sees_a_forward_acceleration_as_nose_up() -> None:
    a = 1.5
    for yaw in (0.0, 2.0):
        heading = (a * math.cos(yaw), a * math.sin(yaw), 0.0)
        quiet = TiltConfig(noise_rad=0.0, bias_rad=0.0, reads_specific_force=True)
        tilt = Tilt(quiet, np.random.default_rng(0))
        out: list[Any] = []
        for span in _spans(1.0, accel_world=heading, yaw=yaw):
            tilt.sample(span, out)
        assert len(out) == 20
        for m in out:
            # pitch is positive nose down (FLU, R = Rz Ry Rx): accelerating forward, the
            # apparent gravity leans back and the sensor reads the nose up
            assert m.pitch_rad == pytest.approx(-math.atan(a / GRAVITY_MPS2), abs=1e-7)
            assert m.roll_rad == pytest.approx(0.0, abs=1e-7)


def test_tilt_specific_force_error_in_the_simulator_is_atan_of_the_acceleration() -> None:
    quiet = {"noise_rad": 0.0, "bias_rad": 0.0}

    def pitch_and_truth(reads: bool) -> tuple[list[TiltSample], list[Any]]:
        sim = simulator(length_m=200.0, tilt=TiltConfig(**quiet, reads_specific_force=reads))
        msgs = run(sim, 2.0, (1.0, 0.0, 0.0, 0.0))
        return of(TiltSample, msgs), msgs

    sensed, msgs = pitch_and_truth(True)
    true, _ = pitch_and_truth(False)
    truth = truth_by_stamp(msgs)
    checked = 0
    for m, t in zip(sensed, true, strict=True):
        assert m.stamp_ns == t.stamp_ns
        before, after = truth.get(m.stamp_ns - 20_000_000), truth.get(m.stamp_ns + 20_000_000)
        if before is None or after is None:
            continue
        accel = (after.velocity_world - before.velocity_world) / 0.04
        forward = float(np.hypot(accel[0], accel[1]))
        if checked == 0:
            assert forward > 1.0  # accelerating hard from rest
        assert m.pitch_rad - t.pitch_rad == pytest.approx(
            -math.atan(forward / GRAVITY_MPS2), abs=2e-3
        )
        checked += 1
    assert checked >= 19  # every 0.1 s for 2 s, as the drag takes over


# -- pressure ----------------------------------------------------------------------------


def test_a_water_density_error_reports_the_depth_off_by_that_fraction() -> None:
    cfg = PressureConfig(noise_pa=0.0, quantisation_pa=0.0, density_error_fraction=0.01)
    sim = simulator(vehicle=VehicleConfig(), pressure=cfg)
    e = sim.pressure.density_error
    assert e != 0.0
    msgs = run(sim, 10.0, (0.3, 0.0, -0.5, 0.0))  # diving: the depth changes
    truth = truth_by_stamp(msgs)
    samples = of(DepthSample, msgs)
    assert len(samples) == 100
    depths = [(m.depth_m, -truth[m.stamp_ns].position_world[2]) for m in samples]
    assert max(d for _, d in depths) - min(d for _, d in depths) > 0.2
    for reported, true in depths:
        assert reported == pytest.approx(true * (1.0 + e), rel=1e-12)
    drawn = [
        Pressure(cfg, np.random.default_rng(0), error_rng=np.random.default_rng(k)).density_error
        for k in range(400)
    ]
    assert np.std(drawn) == pytest.approx(0.01, rel=0.1)


def test_the_pressure_offset_drifts_at_its_drawn_rate_on_the_same_noise() -> None:
    drift = PressureConfig(quantisation_pa=0.0, offset_drift_pa_per_s=0.03)
    plain = PressureConfig(quantisation_pa=0.0)
    sim = simulator(pressure=drift)
    rate = sim.pressure.offset_rate_pa_per_s
    assert rate != 0.0
    drifting = of(DepthSample, run(sim, 30.0))
    steady = of(DepthSample, run(simulator(pressure=plain), 30.0))
    for a, b in zip(drifting, steady, strict=True):
        assert a.stamp_ns == b.stamp_ns
        assert a.pressure_pa - b.pressure_pa == pytest.approx(rate * a.stamp_ns / NS, abs=1e-8)


# -- timing ------------------------------------------------------------------------------


LATENCY = {
    "imu": ImuConfig(timing=Timing(latency_s=0.003)),
    "pressure": PressureConfig(timing=Timing(latency_s=0.018)),
    "tilt": TiltConfig(timing=Timing(latency_s=0.010)),
    "horizontal_sonar": SonarConfig(timing=Timing(latency_s=0.007)),
    "radial_sonar": radial_sonar_default().model_copy(update={"timing": Timing(latency_s=0.105)}),
}


def _steps(sim: Simulator, seconds: float) -> list[tuple[int, int, list[Any]]]:
    out = []
    command = (0.5, 0.0, 0.0, 0.2)
    for _ in range(round(seconds * 10)):
        start = sim.clock.now_ns
        msgs = sim.step(ThrusterCommand(start, *command))
        out.append((start, sim.clock.now_ns, msgs))
    return out


def _check_emitted_in_their_period(steps: list[tuple[int, int, list[Any]]]) -> None:
    for start, end, msgs in steps:
        after = start if start > 0 else -1  # the ground truth at 0 comes in the first
        assert all(after < m.stamp_ns <= end for m in msgs)
        assert [m.stamp_ns for m in msgs] == sorted(m.stamp_ns for m in msgs)


def test_latency_shifts_the_stamps_and_each_message_comes_in_its_period() -> None:
    base = _steps(simulator(vehicle=VehicleConfig()), 10.0)
    late = _steps(simulator(vehicle=VehicleConfig(), **LATENCY), 10.0)
    _check_emitted_in_their_period(late)
    a = [m for _, _, msgs in base for m in msgs]
    b = [m for _, _, msgs in late for m in msgs]
    delays = {
        ImuSample: 3,
        DepthSample: 18,
        TiltSample: 10,
        HorizontalSonarBeam: 7,
        RadialSonarScan: 105,
    }
    for kind, ms in delays.items():
        before, after = of(kind, a), of(kind, b)
        assert before
        # what a sensor sent is what it sent before, only later: the last few still held
        held = [m for m in before if m.stamp_ns + ms * 1_000_000 > base[-1][1]]
        assert len(after) == len(before) - len(held)
        for x, y in zip(before, after, strict=False):
            assert y.stamp_ns == x.stamp_ns + ms * 1_000_000
            if isinstance(x, RadialSonarScan):
                assert np.array_equal(y.beam_stamps_ns, x.beam_stamps_ns + ms * 1_000_000)
                assert y.stamp_ns == y.beam_stamps_ns[-1]
            assert same_values(unstamped(x), unstamped(y))
    # the held messages come out in the next periods
    sim = simulator(vehicle=VehicleConfig(), **LATENCY)
    _steps(sim, 10.0)
    more = _steps(sim, 0.3)
    _check_emitted_in_their_period(more)
    first_depth = of(DepthSample, [m for _, _, msgs in more for m in msgs])[0]
    last_depth = of(DepthSample, a)[-1]
    assert first_depth.stamp_ns == last_depth.stamp_ns + 18_000_000


def test_jitter_spreads_the_delay_and_keeps_each_sensors_stamps_increasing() -> None:
    jitter = {
        "imu": ImuConfig(timing=Timing(latency_s=0.003, jitter_s=0.001)),
        "pressure": PressureConfig(timing=Timing(latency_s=0.018, jitter_s=0.001)),
        "tilt": TiltConfig(timing=Timing(latency_s=0.0, jitter_s=0.001)),  # clipped at 0
        "horizontal_sonar": SonarConfig(timing=Timing(latency_s=0.007, jitter_s=0.001)),
        "radial_sonar": radial_sonar_default().model_copy(
            update={"timing": Timing(latency_s=0.005, jitter_s=0.002)}
        ),
    }
    base = [m for _, _, msgs in _steps(simulator(vehicle=VehicleConfig()), 20.0) for m in msgs]
    steps = _steps(simulator(vehicle=VehicleConfig(), **jitter), 20.0)
    _check_emitted_in_their_period(steps)
    late = [m for _, _, msgs in steps for m in msgs]
    for kind, latency in ((ImuSample, 3e-3), (DepthSample, 18e-3), (HorizontalSonarBeam, 7e-3)):
        before, after = of(kind, base), of(kind, late)
        stamps = np.array([m.stamp_ns for m in after])
        assert np.all(np.diff(stamps) > 0)
        delay = (stamps - np.array([m.stamp_ns for m in before[: len(after)]])) / NS
        assert delay.min() >= 0.0
        assert delay.mean() == pytest.approx(latency, abs=3e-4)
        assert delay.std() == pytest.approx(1e-3, rel=0.2)
        for x, y in zip(before, after, strict=False):  # the same content, in the same order
            assert same_values(unstamped(x), unstamped(y))
    tilt = np.array([m.stamp_ns for m in of(TiltSample, late)])
    tilt_delay = tilt - np.array([m.stamp_ns for m in of(TiltSample, base)][: len(tilt)])
    assert np.all(np.diff(tilt) > 0)
    assert tilt_delay.min() >= 0
    assert np.mean(tilt_delay == 0) > 0.3
    for scan in of(RadialSonarScan, late):
        assert np.all(np.diff(scan.beam_stamps_ns) > 0)
        assert scan.stamp_ns == scan.beam_stamps_ns[-1]


def test_late_stamps_are_taken_by_the_navigation_filter() -> None:
    """The filter sees each sensor's messages with the stamps it is given: with every
    latency and jitter on, none is refused for its time."""
    timing = {
        "imu": ImuConfig(timing=Timing(latency_s=0.004, jitter_s=0.001)),
        "pressure": PressureConfig(timing=Timing(latency_s=0.018, jitter_s=0.001)),
        "tilt": TiltConfig(timing=Timing(latency_s=0.010, jitter_s=0.001)),
    }
    nav = NavigationFilter(FilterConfig())
    sim = simulator(vehicle=VehicleConfig(), **timing)
    msgs = run(sim, 20.0, (0.5, 0.0, 0.0, 0.2))
    for m in msgs:
        if isinstance(m, ImuSample):
            nav.predict_imu(m)
        elif isinstance(m, DepthSample):
            nav.update_depth(m)
        elif isinstance(m, TiltSample):
            nav.set_tilt(m)
    stats = nav.stats
    imu, depth, tilt = of(ImuSample, msgs), of(DepthSample, msgs), of(TiltSample, msgs)
    assert len(imu) >= 1998
    assert len(depth) >= 198
    assert len(tilt) >= 398
    assert stats["imu"].accepted == len(imu)
    assert stats["depth"].rejected_time == stats["depth"].rejected_invalid == 0
    assert stats["depth"].accepted + stats["depth"].rejected_gate + nav.pending == len(depth)
    assert stats["depth"].accepted > 0.9 * len(depth)
    assert stats["tilt"].accepted == len(tilt)


# -- determinism ---------------------------------------------------------------------------


EVERYTHING = {
    "imu": ImuConfig(
        gyro_scale_sigma=0.01,
        accel_scale_sigma=0.01,
        misalignment_sigma_rad=0.01,
        gyro_g_sensitivity=1.8e-4,
        gyro_bias_drift=1.6e-5,
        accel_bias_drift=1e-3,
        timing=Timing(latency_s=0.003, jitter_s=0.001),
    ),
    "pressure": PressureConfig(
        density_error_fraction=0.003,
        offset_drift_pa_per_s=0.03,
        timing=Timing(latency_s=0.018, jitter_s=0.001),
    ),
    "tilt": TiltConfig(reads_specific_force=True, timing=Timing(latency_s=0.01, jitter_s=0.001)),
    "horizontal_sonar": SonarConfig(timing=Timing(latency_s=0.007, jitter_s=0.001)),
    "radial_sonar": radial_sonar_default().model_copy(
        update={"timing": Timing(latency_s=0.005, jitter_s=0.001)}
    ),
}


def test_same_seed_same_errors_other_seed_other_errors() -> None:
    command = (0.5, 0.0, 0.1, 0.2)
    a = run(simulator(1, VehicleConfig(), **EVERYTHING), 5.0, command)
    b = run(simulator(1, VehicleConfig(), **EVERYTHING), 5.0, command)
    c = run(simulator(2, VehicleConfig(), **EVERYTHING), 5.0, command)
    assert same_messages(a, b)
    assert not same_messages(a, c)
    assert all(m.stamp_ns <= n.stamp_ns for m, n in itertools.pairwise(a))
    one, other = simulator(1, **EVERYTHING), simulator(2, **EVERYTHING)
    assert not np.array_equal(one.imu.gyro_scale, other.imu.gyro_scale)
    assert one.pressure.density_error != other.pressure.density_error


def test_an_error_term_never_moves_the_noise_or_another_terms_draws() -> None:
    """Each term has its own stream: the noise is the same with or without it, and one
    unit's scale factors are the same whatever else is on."""
    scale = ImuConfig(gyro_scale_sigma=0.01)
    both = ImuConfig(gyro_scale_sigma=0.01, misalignment_sigma_rad=0.01, gyro_bias_drift=1e-4)
    u = Imu(scale, np.random.default_rng(5), error_rng=np.random.default_rng(9))
    v = Imu(both, np.random.default_rng(5), error_rng=np.random.default_rng(9))
    assert np.array_equal(u.gyro_scale, v.gyro_scale)
    assert np.array_equal(u.gyro_bias, v.gyro_bias)  # the noise stream's first draws
    plain = of(
        ImuSample,
        run(simulator(seed=4, imu=ImuConfig(**{**QUIET_IMU, "gyro_noise_density": 1e-3})), 2.0),
    )
    scaled = of(
        ImuSample,
        run(
            simulator(
                seed=4,
                imu=ImuConfig(**{**QUIET_IMU, "gyro_noise_density": 1e-3}, accel_scale_sigma=0.01),
            ),
            2.0,
        ),
    )
    assert all(
        np.array_equal(x.gyro_radps, y.gyro_radps) for x, y in zip(plain, scaled, strict=True)
    )


def test_late_and_jittered_stamps_cross_mavlink_unchanged() -> None:
    """Delays are whole microseconds, what MAVLink's time_usec carries: the vehicle's
    messages have the same stamps in process and through the MAVLink codec."""
    direct = simulator(1, VehicleConfig(), **EVERYTHING)
    link = CodecLink(simulator(1, VehicleConfig(), **EVERYTHING))
    a: list[Any] = []
    b: list[Any] = []
    for _ in range(60):
        command = ThrusterCommand(direct.clock.now_ns, 0.5, 0.0, 0.1, 0.2)
        a += direct.step(command)
        b += link.step(command)
    for kind in SENSOR_TYPES:
        x, y = of(kind, a), of(kind, b)
        assert x
        assert [m.stamp_ns for m in x] == [m.stamp_ns for m in y], kind
        assert all(m.stamp_ns % 1000 == 0 for m in x if not isinstance(m, RadialSonarScan))
    for p, q in zip(of(RadialSonarScan, a), of(RadialSonarScan, b), strict=True):
        assert np.array_equal(p.beam_stamps_ns, q.beam_stamps_ns)

"""Sensor models: each turns a chunk of true trajectory into the messages it would send.

Every sensor keeps its own :class:`Schedule` and its own seeded random stream,
so adding or removing one never changes what another reports. Times between the
simulator's substeps are linearly interpolated.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hil.messages import (
    DepthSample,
    GroundTruth,
    HorizontalSonarBeam,
    ImuSample,
    Message,
    RadialSonarScan,
    TiltSample,
)
from hil.sensors.config import ImuConfig, PressureConfig, SonarConfig, TiltConfig
from hil.vehicle import GRAVITY_MPS2, Trajectory, quaternion_wxyz
from hil.world.base import World

FloatArray = NDArray[np.float64]
NS = 1_000_000_000


@dataclass(frozen=True)
class Span:
    """A chunk of trajectory with its start state prepended, ready for interpolation."""

    stamps_ns: NDArray[np.int64]
    position_world: FloatArray
    yaw: FloatArray
    roll: FloatArray
    pitch: FloatArray
    velocity_world: FloatArray
    accel_world: FloatArray
    rates_body: FloatArray
    path_m: FloatArray

    @classmethod
    def of(cls, previous: Trajectory, chunk: Trajectory) -> Span:
        def cat(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
            return np.concatenate([a[-1:], b])

        return cls(
            np.concatenate([previous.stamps_ns[-1:], chunk.stamps_ns]),
            cat(previous.position_world, chunk.position_world),
            np.unwrap(np.concatenate([previous.yaw[-1:], chunk.yaw])),
            cat(previous.roll, chunk.roll),
            cat(previous.pitch, chunk.pitch),
            cat(previous.velocity_world, chunk.velocity_world),
            cat(previous.accel_world, chunk.accel_world),
            cat(previous.rates_body, chunk.rates_body),
            cat(previous.path_m, chunk.path_m),
        )

    def at(self, t_ns: NDArray[np.int64]) -> Mapping[str, FloatArray]:
        """Every quantity interpolated at the given stamps (within the span), each when
        it is first asked for (a sensor needs two or three of the eight)."""
        return _Interpolated(self, t_ns.astype(np.float64))


class _Interpolated(Mapping[str, FloatArray]):
    """The quantities of a :class:`Span` at some stamps, interpolated on first use."""

    def __init__(self, span: Span, t: FloatArray) -> None:
        self._span = span
        self._t = t
        self._s = span.stamps_ns.astype(np.float64)
        self._done: dict[str, FloatArray] = {}

    def __getitem__(self, key: str) -> FloatArray:
        done = self._done.get(key)
        if done is not None:
            return done
        if key not in _SPAN_FIELDS:
            raise KeyError(key)
        v: FloatArray = getattr(self._span, key)
        t, s = self._t, self._s
        if v.ndim == 1:
            out: FloatArray = np.interp(t, s, v)
        else:
            out = np.stack([np.interp(t, s, v[:, i]) for i in range(v.shape[1])], axis=1)
        self._done[key] = out
        return out

    def __iter__(self) -> Iterator[str]:
        return iter(_SPAN_FIELDS)

    def __len__(self) -> int:
        return len(_SPAN_FIELDS)


_SPAN_FIELDS = (
    "position_world",
    "yaw",
    "roll",
    "pitch",
    "velocity_world",
    "accel_world",
    "rates_body",
    "path_m",
)


def rotations(roll: FloatArray, pitch: FloatArray, yaw: FloatArray) -> FloatArray:
    """Stack of body-to-world rotations, shape (n, 3, 3)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    r = np.empty((len(roll), 3, 3))
    r[:, 0, 0] = cy * cp
    r[:, 0, 1] = cy * sp * sr - sy * cr
    r[:, 0, 2] = cy * sp * cr + sy * sr
    r[:, 1, 0] = sy * cp
    r[:, 1, 1] = sy * sp * sr + cy * cr
    r[:, 1, 2] = sy * sp * cr - cy * sr
    r[:, 2, 0] = -sp
    r[:, 2, 1] = cp * sr
    r[:, 2, 2] = cp * cr
    return r


def _schedule(next_ns: int, period_ns: int, end_ns: int) -> NDArray[np.int64]:
    if next_ns > end_ns:
        return np.empty(0, dtype=np.int64)
    n = (end_ns - next_ns) // period_ns + 1
    return next_ns + np.arange(n, dtype=np.int64) * period_ns


class Schedule:
    """When a sensor is next due, every ``period_ns``; hands out the stamps of a span."""

    def __init__(self, period_ns: int, first_ns: int | None = None) -> None:
        self.period_ns = int(period_ns)
        self.next_ns = self.period_ns if first_ns is None else int(first_ns)

    def due(self, span: Span) -> NDArray[np.int64]:
        stamps = _schedule(self.next_ns, self.period_ns, int(span.stamps_ns[-1]))
        if stamps.size:
            self.next_ns = int(stamps[-1]) + self.period_ns
        return stamps


class Imu:
    def __init__(self, config: ImuConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.schedule = Schedule(round(NS / config.rate_hz))
        self.gyro_bias = rng.normal(0.0, config.gyro_bias_initial, 3)
        self.accel_bias = rng.normal(0.0, config.accel_bias_initial, 3)

    def sample(self, span: Span, out: list[Message]) -> None:
        c = self.config
        stamps = self.schedule.due(span)
        if stamps.size == 0:
            return
        q = span.at(stamps)
        rot = rotations(q["roll"], q["pitch"], q["yaw"])
        f_world = q["accel_world"] + np.array([0.0, 0.0, GRAVITY_MPS2])
        f_body = np.einsum("nji,nj->ni", rot, f_world)
        dt = self.schedule.period_ns / NS
        n = stamps.size
        g_walk = self.rng.normal(0.0, c.gyro_bias_walk * math.sqrt(dt), (n, 3))
        a_walk = self.rng.normal(0.0, c.accel_bias_walk * math.sqrt(dt), (n, 3))
        g_noise = self.rng.normal(0.0, c.gyro_noise_density * math.sqrt(c.rate_hz), (n, 3))
        a_noise = self.rng.normal(0.0, c.accel_noise_density * math.sqrt(c.rate_hz), (n, 3))
        fault_u = self.rng.random((n, 2))
        g_bias = self.gyro_bias + np.cumsum(g_walk, axis=0)
        a_bias = self.accel_bias + np.cumsum(a_walk, axis=0)
        self.gyro_bias, self.accel_bias = g_bias[-1].copy(), a_bias[-1].copy()
        gyro = q["rates_body"] + g_bias + g_noise
        accel = f_body + a_bias + a_noise
        faults = c.faults
        for k in range(n):
            t = int(stamps[k])
            if faults.out(t / NS):
                continue
            g, a = gyro[k], accel[k]
            if fault_u[k, 0] < faults.nan_probability:
                g, a = np.full(3, np.nan), np.full(3, np.nan)
            elif fault_u[k, 1] < faults.spike_probability:
                a = a + faults.spike_magnitude
                g = g + faults.spike_magnitude
            out.append(ImuSample(t, a, g))


class Pressure:
    def __init__(self, config: PressureConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.schedule = Schedule(round(NS / config.rate_hz))

    def sample(self, span: Span, out: list[Message]) -> None:
        c = self.config
        stamps = self.schedule.due(span)
        if stamps.size == 0:
            return
        depth = -span.at(stamps)["position_world"][:, 2]
        rho_g = c.density_kgm3 * GRAVITY_MPS2
        p = c.atmosphere_pa + rho_g * np.maximum(depth, 0.0)
        p = p + self.rng.normal(0.0, c.noise_pa, p.shape)
        if c.quantisation_pa > 0:
            p = np.round(p / c.quantisation_pa) * c.quantisation_pa
        u = self.rng.random((stamps.size, 2))
        for k in range(stamps.size):
            t = int(stamps[k])
            if c.faults.out(t / NS):
                continue
            pk = float(p[k])
            if u[k, 0] < c.faults.nan_probability:
                pk = math.nan
            elif u[k, 1] < c.faults.spike_probability:
                pk += c.faults.spike_magnitude
            out.append(DepthSample(t, pk, (pk - c.atmosphere_pa) / rho_g))


class Tilt:
    def __init__(self, config: TiltConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.schedule = Schedule(round(NS / config.rate_hz))
        self.bias = rng.normal(0.0, config.bias_rad, 2)

    def sample(self, span: Span, out: list[Message]) -> None:
        c = self.config
        stamps = self.schedule.due(span)
        if stamps.size == 0:
            return
        q = span.at(stamps)
        noise = self.rng.normal(0.0, c.noise_rad, (stamps.size, 2))
        u = self.rng.random((stamps.size, 2))
        for k in range(stamps.size):
            t = int(stamps[k])
            if c.faults.out(t / NS):
                continue
            roll = float(q["roll"][k] + self.bias[0] + noise[k, 0])
            pitch = float(q["pitch"][k] + self.bias[1] + noise[k, 1])
            if u[k, 0] < c.faults.nan_probability:
                roll = pitch = math.nan
            elif u[k, 1] < c.faults.spike_probability:
                roll += c.faults.spike_magnitude
            out.append(TiltSample(t, roll, pitch))


class Sonar:
    """A mechanically scanned sonar: one beam per step, the head turning continuously.

    ``plane="horizontal"``: the head turns about body z (0 = forward, counter-
    clockwise). ``plane="radial"``: it turns about body x (0 = up, right-handed), the
    profiling sonar whose turns feed slide images. A beam is a fan of sub-rays over its
    width and height; each hit echoes with the beam pattern times the cosine of the
    incidence on the wall, and the beam reports the strongest echo above the detection
    threshold (none: NaN), with range noise, dropouts and spurious returns.
    """

    DETECTION_THRESHOLD = 0.05

    def __init__(self, config: SonarConfig, plane: str, rng: np.random.Generator) -> None:
        if plane not in ("horizontal", "radial"):
            raise ValueError(plane)
        self.config = config
        self.plane = plane
        self.rng = rng
        self.schedule = Schedule(config.beam_period_ns)
        self.beam_index = 0
        nw, nh = config.rays_per_beam
        w = math.radians(config.beam_width_deg)
        h = math.radians(config.beam_height_deg)
        ow = np.linspace(-0.5 * w, 0.5 * w, nw) if nw > 1 else np.zeros(1)
        oh = np.linspace(-0.5 * h, 0.5 * h, nh) if nh > 1 else np.zeros(1)
        self.offsets = np.array([(a, b) for a in ow for b in oh])
        # Gaussian beam pattern: -3 dB at the nominal edges.
        sw = max(w, 1e-9) / 2.355
        sh = max(h, 1e-9) / 2.355
        self.pattern = np.exp(
            -0.5 * ((self.offsets[:, 0] / sw) ** 2 + (self.offsets[:, 1] / sh) ** 2)
        )
        self._turn: list[tuple[int, float, float]] = []

    def _directions_body(self, angles: FloatArray) -> FloatArray:
        """(beams, subrays, 3) unit directions in the body frame."""
        a = angles[:, None] + self.offsets[None, :, 0]
        e = self.offsets[None, :, 1] * np.ones_like(a)
        if self.plane == "horizontal":
            d = np.stack([np.cos(a) * np.cos(e), np.sin(a) * np.cos(e), np.sin(e)], axis=-1)
        else:
            d = np.stack([np.sin(e), -np.sin(a) * np.cos(e), np.cos(a) * np.cos(e)], axis=-1)
        return d

    def sample(self, span: Span, world: World, out: list[Message]) -> None:
        c = self.config
        stamps = self.schedule.due(span)
        if stamps.size == 0:
            return
        n = stamps.size
        idx = self.beam_index + np.arange(n)
        self.beam_index += n
        step = 2.0 * math.pi / c.beams_per_turn
        angles = np.mod(idx, c.beams_per_turn) * step
        q = span.at(stamps)
        rot = rotations(q["roll"], q["pitch"], q["yaw"])
        d_body = self._directions_body(angles)
        d_world = np.einsum("nij,nkj->nki", rot, d_body)
        m = d_world.shape[1]
        origins = np.repeat(q["position_world"], m, axis=0)
        dirs = d_world.reshape(-1, 3)
        ranges = world.cast_rays(origins, dirs, c.max_range_m).reshape(n, m)
        strength = np.zeros((n, m))
        hit = np.isfinite(ranges) & (ranges > 0)
        if np.any(hit):
            pts = origins[hit.reshape(-1)] + dirs[hit.reshape(-1)] * ranges[hit][:, None]
            normal = _normals(world, pts)
            cos_inc = np.abs(np.einsum("ij,ij->i", normal, dirs[hit.reshape(-1)]))
            strength[hit] = np.broadcast_to(self.pattern, (n, m))[hit] * cos_inc
        best = np.argmax(strength, axis=1)
        best_strength = strength[np.arange(n), best]
        rng_m = np.where(
            best_strength >= self.DETECTION_THRESHOLD, ranges[np.arange(n), best], np.nan
        )
        noise = self.rng.normal(0.0, c.range_noise_m, n)
        u = self.rng.random((n, 4))
        spurious = self.rng.uniform(0.3, c.max_range_m, n)
        for k in range(n):
            t = int(stamps[k])
            r = float(rng_m[k] + noise[k])
            inten = float(min(1.0, best_strength[k]))
            if u[k, 0] < c.dropout_probability:
                r, inten = math.nan, 0.0
            elif u[k, 1] < c.spurious_probability:
                r, inten = float(spurious[k]), float(0.05 + 0.3 * u[k, 3])
            if u[k, 2] < c.faults.nan_probability:
                r = math.nan
            elif u[k, 3] < c.faults.spike_probability:
                r += c.faults.spike_magnitude
            if math.isfinite(r) and not 0.0 < r < c.max_range_m:
                r = math.nan
            if c.faults.out(t / NS):
                continue
            if self.plane == "horizontal":
                out.append(HorizontalSonarBeam(t, float(angles[k]), r, inten, c.max_range_m))
            else:
                self._turn.append((t, float(angles[k]), r))
                if int(idx[k] % c.beams_per_turn) == c.beams_per_turn - 1:
                    self._emit_turn(out)

    def _emit_turn(self, out: list[Message]) -> None:
        if not self._turn:
            return
        stamps = np.array([b[0] for b in self._turn], dtype=np.int64)
        out.append(
            RadialSonarScan(
                int(stamps[-1]),
                stamps,
                np.array([b[1] for b in self._turn]),
                np.array([b[2] for b in self._turn]),
                self.config.max_range_m,
            )
        )
        self._turn = []


def _normals(world: World, points: FloatArray, h: float = 0.05) -> FloatArray:
    """Unit wall normals from central differences of the signed distance."""
    offsets = np.array([[h, 0, 0], [-h, 0, 0], [0, h, 0], [0, -h, 0], [0, 0, h], [0, 0, -h]])
    vals = world.sdf((points[:, None, :] + offsets[None]).reshape(-1, 3)).reshape(-1, 6)
    g = np.stack(
        [vals[:, 0] - vals[:, 1], vals[:, 2] - vals[:, 3], vals[:, 4] - vals[:, 5]], axis=1
    )
    norm = np.linalg.norm(g, axis=1, keepdims=True)
    out: FloatArray = g / np.where(norm > 0, norm, 1.0)
    return out


class GroundTruthSampler:
    def __init__(self, rate_hz: float) -> None:
        self.period_ns = round(NS / rate_hz)
        self.next_ns = 0

    def sample(self, span: Span, out: list[Message]) -> None:
        stamps = _schedule(self.next_ns, self.period_ns, int(span.stamps_ns[-1]))
        stamps = stamps[stamps >= span.stamps_ns[0]]
        if stamps.size == 0:
            return
        self.next_ns = int(stamps[-1]) + self.period_ns
        q = span.at(stamps)
        for k in range(stamps.size):
            out.append(
                GroundTruth(
                    int(stamps[k]),
                    q["position_world"][k],
                    quaternion_wxyz(float(q["roll"][k]), float(q["pitch"][k]), float(q["yaw"][k])),
                    q["velocity_world"][k],
                    q["rates_body"][k],
                    float(q["path_m"][k]),
                )
            )

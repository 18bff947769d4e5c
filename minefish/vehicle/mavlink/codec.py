"""Our vehicle messages <-> MAVLink packets: pure functions, float32 where MAVLink is.

=====================  ==================================================================
ours                   on the wire
=====================  ==================================================================
ImuSample              ``HIL_SENSOR``: accel and gyro in FRD (float32, SI units),
                       ``fields_updated`` = X/Y/Z ACC and GYRO (0x3F)
DepthSample            ``HIL_SENSOR``: ``abs_pressure`` in hPa and ``pressure_alt`` =
                       -depth [m] (float32), ``fields_updated`` = ABS_PRESSURE and
                       PRESSURE_ALT (0xA00); an IMU sample and a pressure sample of the
                       same stamp share one packet (both sets of bits)
GroundTruth            ``HIL_STATE_QUATERNION`` (attitude FRD->NED float32, body rates
                       FRD float32, position as lat/lon degE7 and alt mm about
                       :class:`LocalOrigin`, velocity NED cm/s int16,
                       both airspeeds = speed cm/s, accelerations 0: we do not have them)
                       + ``MINEFISH_TRUTH_PATH`` (exact stamp, ``path_m`` float64: the
                       standard message has no path, and summing quantised positions on
                       the receiving side would overstate it)
TiltSample             ``MINEFISH_TILT`` (float32 angles)
HorizontalSonarBeam    ``MINEFISH_HSONAR_BEAMS``, up to 8 beams a packet
RadialSonarScan        ``MINEFISH_RADIAL_CHUNK``, 14 beams a chunk, reassembled by
                       :class:`~minefish.vehicle.mavlink.step_decoder.RadialAssembler`
CollisionEvent         ``MINEFISH_COLLISION`` (float32)
SensorFault            ``MINEFISH_SENSOR_FAULT`` (ASCII text, up to 4 float64 extras)
ThrusterCommand        ``HIL_ACTUATOR_CONTROLS`` (see :mod:`hil.mavlink.protocol`)
=====================  ==================================================================

Sonar head angles travel as float64, ranges and intensities as float32: the heads step
in exact increments (a Ping360 reports whole gradians) and the autonomy compares them
with sector boundaries, so a float32 angle can move a beam lying on a boundary (the
radial sonar's 20 degree beam sits exactly on the "up" sector's edge) to the other side.

Depth: the pressure sensor reports whole multiples of its quantum (20 Pa), so the
receiving side, given the vehicle's pressure settings, restores the exact reading from
the float32 hPa and derives depth from it as the in-process driver does (see
:func:`restore_pressure_pa`); float32 alone would move depth by up to 2e-6 m, which the
depth controller turns into a different trajectory.

Stamps. Our dialect carries ``stamp_ns`` exactly (uint64). The standard messages carry
``time_usec``: ``ceil(stamp_ns / 1000)``, decoded as ``time_usec * 1000`` - exact for
every stamp on a whole microsecond, which all default rates give (IMU 10 ms, pressure
100 ms, ground truth 20 ms); otherwise late by less than 1 us. Ground truth gets its
exact stamp from its ``MINEFISH_TRUTH_PATH`` companion.

Tolerances (what a round trip keeps): float32 fields to half an ulp, a relative error of
at most 2^-24 (6e-8): about 6e-7 m/s^2 on 9.8 m/s^2 of specific force, 1.2e-6 m on a 20
m range; pressure exact when on the sensor's grid (else 3 mPa on 1e5 Pa); ground-truth
position to half the quanta of :meth:`~minefish.vehicle.mavlink.frames.LocalOrigin.resolution_m`
(0.55 cm north, 0.48 cm east at the default origin, 0.5 mm up), velocity to 0.5 cm/s,
attitude to float32. NaN (no echo, a faulty sample) stays NaN.

A step's packets may arrive in any order: :func:`step_order` puts the decoded messages
back in the simulator's own order (by stamp; at equal stamps ground truth, IMU,
pressure, tilt, horizontal sonar, radial sonar, collision, fault).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any, Protocol

import numpy as np

from minefish.vehicle.description import GRAVITY_MPS2
from minefish.vehicle.mavlink.errors import MavlinkError
from minefish.vehicle.mavlink.frames import (
    LocalOrigin,
    enu_to_ned,
    flu_to_frd,
    q_enu_flu_from_ned_frd,
    q_ned_frd_from_enu_flu,
)
from minefish.vehicle.messages import (
    CollisionEvent,
    CurrentTruth,
    DepthSample,
    GroundTruth,
    HorizontalSonarBeam,
    ImuSample,
    Message,
    RadialSonarScan,
    SensorFault,
    TiltSample,
)

IMU_BITS = 0x3F
"""HIL_SENSOR_UPDATED_XACC | YACC | ZACC | XGYRO | YGYRO | ZGYRO."""
PRESSURE_BITS = 512 | 2048
"""HIL_SENSOR_UPDATED_ABS_PRESSURE | HIL_SENSOR_UPDATED_PRESSURE_ALT."""
HSONAR_BEAMS_PER_PACKET = 8
RADIAL_BEAMS_PER_CHUNK = 14
_U32 = 1 << 32
_FAULT_EXTRAS = 4

RANK: dict[type, int] = {
    GroundTruth: 0,
    ImuSample: 1,
    DepthSample: 2,
    TiltSample: 3,
    HorizontalSonarBeam: 4,
    RadialSonarScan: 5,
    CollisionEvent: 6,
    SensorFault: 7,
}
"""Order at equal stamps: the order in which the simulator's sensors report."""

Packet = Any
"""A message object of the generated dialect (pymavlink's classes are untyped here)."""


class PressureDriver(Protocol):
    """What the pressure sensor's driver assumes to turn a pressure into a depth: the
    surface pressure, the water's density and the reading's quantum (the vehicle's
    description of its sensor, :class:`minefish.vehicle.description.PressureSpec`, on
    the vehicle's side; the simulated sensor's own settings on the simulator's)."""

    @property
    def atmosphere_pa(self) -> float: ...
    @property
    def density_kgm3(self) -> float: ...
    @property
    def quantisation_pa(self) -> float: ...


class CodecError(MavlinkError):
    """A packet whose content cannot be one of our messages (``kind`` names why)."""

    def __init__(self, kind: str, text: str) -> None:
        super().__init__(text)
        self.kind = kind


def usec_of(stamp_ns: int) -> int:
    """``time_usec`` of a stamp: rounded up, so a stamp after t is never sent as t."""
    return -(-int(stamp_ns) // 1000)


def step_order(messages: Iterable[Message]) -> list[Message]:
    """Messages in the simulator's order: by stamp, then by sensor (stable)."""
    return sorted(messages, key=lambda m: (m.stamp_ns, RANK.get(type(m), len(RANK))))


def _f32(x: float) -> float:
    return float(np.float32(x))


def _ascii(text: str, limit: int) -> bytes:
    return text.encode("ascii", errors="replace")[:limit]


# ------------------------------------------------------------------------ encoding


def encode_sensor(mav: Any, imu: ImuSample | None, depth: DepthSample | None) -> Packet:
    """One ``HIL_SENSOR`` with an IMU sample, a pressure sample, or both (same stamp)."""
    if imu is None and depth is None:
        raise ValueError("encode_sensor needs an IMU or a pressure sample")
    if imu is not None and depth is not None and imu.stamp_ns != depth.stamp_ns:
        raise ValueError("an IMU and a pressure sample share a packet only at one stamp")
    bits = 0
    acc = gyro = (0.0, 0.0, 0.0)
    pressure_hpa = alt_m = 0.0
    stamp = 0
    if imu is not None:
        bits |= IMU_BITS
        acc, gyro = flu_to_frd(imu.accel_mps2), flu_to_frd(imu.gyro_radps)
        stamp = imu.stamp_ns
    if depth is not None:
        bits |= PRESSURE_BITS
        pressure_hpa, alt_m = float(depth.pressure_pa) / 100.0, -float(depth.depth_m)
        stamp = depth.stamp_ns
    return mav.hil_sensor_encode(
        usec_of(stamp), *acc, *gyro, 0.0, 0.0, 0.0, pressure_hpa, 0.0, alt_m, 0.0, bits
    )


def encode_ground_truth(mav: Any, gt: GroundTruth, origin: LocalOrigin) -> list[Packet]:
    """``HIL_STATE_QUATERNION`` and its ``MINEFISH_TRUTH_PATH`` companion."""
    q = q_ned_frd_from_enu_flu(gt.q_wxyz)
    p, q_, r = flu_to_frd(gt.angular_velocity_body)
    lat, lon, alt = origin.to_wire(gt.position_world)
    vn, ve, vd = enu_to_ned(gt.velocity_world)
    speed_cms = min(round(math.sqrt(vn * vn + ve * ve + vd * vd) * 100.0), 65535)

    def cms(v: float) -> int:
        return max(-32768, min(32767, round(v * 100.0)))

    return [
        mav.hil_state_quaternion_encode(
            usec_of(gt.stamp_ns),
            [float(c) for c in q],
            p,
            q_,
            r,
            lat,
            lon,
            alt,
            cms(vn),
            cms(ve),
            cms(vd),
            speed_cms,
            speed_cms,
            0,
            0,
            0,
        ),
        mav.minefish_truth_path_encode(int(gt.stamp_ns), float(gt.path_m)),
    ]


def encode_tilt(mav: Any, tilt: TiltSample) -> Packet:
    return mav.minefish_tilt_encode(int(tilt.stamp_ns), float(tilt.roll_rad), float(tilt.pitch_rad))


def encode_collision(mav: Any, ev: CollisionEvent) -> Packet:
    x, y, z = (float(v) for v in ev.position_world)
    return mav.minefish_collision_encode(int(ev.stamp_ns), x, y, z, float(ev.speed_mps))


def encode_fault(mav: Any, fault: SensorFault) -> Packet:
    """``MINEFISH_SENSOR_FAULT``: text as ASCII (truncated), the first 4 extras."""
    items = [(k.replace(",", ";"), float(v)) for k, v in fault.extra.items()][:_FAULT_EXTRAS]
    names = _ascii(",".join(k for k, _ in items), 64)
    values = [v for _, v in items] + [0.0] * (_FAULT_EXTRAS - len(items))
    return mav.minefish_sensor_fault_encode(
        int(fault.stamp_ns),
        values,
        _ascii(fault.sensor, 16),
        _ascii(fault.reason, 64),
        names,
        len(items),
    )


def _runs(stamps: Sequence[int], limit: int) -> list[tuple[int, int]]:
    """[start, end) runs of at most ``limit`` items whose offsets fit uint32."""
    runs = []
    i = 0
    while i < len(stamps):
        j = i + 1
        while j < len(stamps) and j - i < limit and 0 <= stamps[j] - stamps[i] < _U32:
            j += 1
        runs.append((i, j))
        i = j
    return runs


def encode_hsonar(mav: Any, beams: Sequence[HorizontalSonarBeam]) -> list[Packet]:
    """``MINEFISH_HSONAR_BEAMS`` packets for beams (of one sonar setting) in time order."""
    out: list[Packet] = []
    k = 0
    while k < len(beams):  # one range setting per packet
        m = k + 1
        while m < len(beams) and beams[m].max_range_m == beams[k].max_range_m:
            m += 1
        group = beams[k:m]
        for i, j in _runs([b.stamp_ns for b in group], HSONAR_BEAMS_PER_PACKET):
            run = group[i:j]
            pad = [0.0] * (HSONAR_BEAMS_PER_PACKET - len(run))
            t0 = int(run[0].stamp_ns)
            out.append(
                mav.minefish_hsonar_beams_encode(
                    t0,
                    [int(b.stamp_ns) - t0 for b in run] + [0] * len(pad),
                    [float(b.angle_rad) for b in run] + pad,
                    [float(b.range_m) for b in run] + pad,
                    [float(b.intensity) for b in run] + pad,
                    float(run[0].max_range_m),
                    len(run),
                )
            )
        k = m
    return out


def encode_radial(mav: Any, scan: RadialSonarScan, scan_id: int) -> list[Packet]:
    """The ``MINEFISH_RADIAL_CHUNK`` packets of one turn."""
    stamps = [int(s) for s in np.asarray(scan.beam_stamps_ns)]
    angles = [float(a) for a in np.asarray(scan.beam_angles_rad)]
    ranges = [float(r) for r in np.asarray(scan.ranges_m)]
    n = len(stamps)
    if not n or len(angles) != n or len(ranges) != n:
        raise MavlinkError(f"a radial scan needs as many stamps, angles and ranges (got {n})")
    runs = _runs(stamps, RADIAL_BEAMS_PER_CHUNK)
    if n > 65535 or len(runs) > 255:
        raise MavlinkError(f"a radial turn of {n} beams does not fit 255 chunks")
    out = []
    for index, (i, j) in enumerate(runs):
        pad = RADIAL_BEAMS_PER_CHUNK - (j - i)
        t0 = stamps[i]
        out.append(
            mav.minefish_radial_chunk_encode(
                t0,
                int(scan.stamp_ns),
                [s - t0 for s in stamps[i:j]] + [0] * pad,
                angles[i:j] + [0.0] * pad,
                ranges[i:j] + [0.0] * pad,
                float(scan.max_range_m),
                scan_id % _U32,
                n,
                i,
                index,
                len(runs),
                j - i,
            )
        )
    return out


class Encoder:
    """Turns one control period's messages into packets (numbering the radial turns)."""

    def __init__(self, mav: Any, origin: LocalOrigin | None = None) -> None:
        self.mav = mav
        self.origin = origin or LocalOrigin()
        self.next_scan_id = 0

    def encode(self, messages: Sequence[Message]) -> list[Packet]:
        """Packets for ``messages`` (in the simulator's order); messages of other types
        (commands) are not the vehicle's to send and raise ``MavlinkError``."""
        out: list[Packet] = []
        beams: list[HorizontalSonarBeam] = []
        k = 0
        n = len(messages)
        while k < n:
            msg = messages[k]
            k += 1
            if isinstance(msg, ImuSample):
                nxt = messages[k] if k < n else None
                if isinstance(nxt, DepthSample) and nxt.stamp_ns == msg.stamp_ns:
                    out.append(encode_sensor(self.mav, msg, nxt))
                    k += 1
                else:
                    out.append(encode_sensor(self.mav, msg, None))
            elif isinstance(msg, DepthSample):
                out.append(encode_sensor(self.mav, None, msg))
            elif isinstance(msg, GroundTruth):
                out.extend(encode_ground_truth(self.mav, msg, self.origin))
            elif isinstance(msg, HorizontalSonarBeam):
                beams.append(msg)
            elif isinstance(msg, TiltSample):
                out.append(encode_tilt(self.mav, msg))
            elif isinstance(msg, RadialSonarScan):
                out.extend(encode_radial(self.mav, msg, self.next_scan_id))
                self.next_scan_id += 1
            elif isinstance(msg, CollisionEvent):
                out.append(encode_collision(self.mav, msg))
            elif isinstance(msg, SensorFault):
                out.append(encode_fault(self.mav, msg))
            elif isinstance(msg, CurrentTruth):
                continue  # no HIL message carries the water's current: not on the wire
            else:
                raise MavlinkError(f"the vehicle does not send {type(msg).__name__}")
        out.extend(encode_hsonar(self.mav, beams))
        return out


# ------------------------------------------------------------------------ decoding


def restore_pressure_pa(pressure_hpa: float, quantum_pa: float) -> float:
    """The sensor's own reading from its float32 hPa: a whole multiple of its quantum.

    The pressure sensor reports whole multiples of ``quantum_pa`` (its counts); float32
    hPa is within 0.013 Pa of such a value at any depth a vehicle reaches, so the
    nearest multiple is the exact reading. A value farther off the grid than float32
    explains (a spike added after quantisation, or no quantum) is returned as it came.
    """
    p = float(pressure_hpa) * 100.0
    if not math.isfinite(p) or quantum_pa < 1.0:
        return p
    on_grid = round(p / quantum_pa) * quantum_pa
    return on_grid if abs(on_grid - p) <= 4.0 * _ulp32(pressure_hpa) * 100.0 else p


def _ulp32(x: float) -> float:
    f = np.float32(abs(x))
    return float(np.nextafter(f, np.float32(np.inf)) - f)


def decode_sensor(pkt: Packet, pressure: PressureDriver | None = None) -> list[Message]:
    """The IMU and/or pressure sample of a ``HIL_SENSOR``.

    Depth: with the vehicle's ``pressure`` settings, the driver's own derivation from the
    restored pressure (:func:`restore_pressure_pa`; atmosphere and water density), as
    in-process; without them, ``-pressure_alt`` (float32).
    """
    bits = int(pkt.fields_updated)
    stamp = int(pkt.time_usec) * 1000
    out: list[Message] = []
    imu_bits = bits & IMU_BITS
    if imu_bits == IMU_BITS:
        out.append(
            ImuSample(
                stamp,
                np.array(flu_to_frd((pkt.xacc, pkt.yacc, pkt.zacc))),
                np.array(flu_to_frd((pkt.xgyro, pkt.ygyro, pkt.zgyro))),
            )
        )
    elif imu_bits:
        raise CodecError("imu_partial", f"HIL_SENSOR with only some IMU axes (0x{bits:x})")
    pressure_bits = bits & PRESSURE_BITS
    if pressure_bits == PRESSURE_BITS:
        if pressure is None:
            p, depth = float(pkt.abs_pressure) * 100.0, -float(pkt.pressure_alt)
        else:
            p = restore_pressure_pa(pkt.abs_pressure, pressure.quantisation_pa)
            depth = (p - pressure.atmosphere_pa) / (pressure.density_kgm3 * GRAVITY_MPS2)
        out.append(DepthSample(stamp, p, depth))
    elif pressure_bits:
        raise CodecError(
            "pressure_partial", f"HIL_SENSOR pressure without its altitude (0x{bits:x})"
        )
    if not out:
        raise CodecError("sensor_empty", f"HIL_SENSOR with nothing we use (0x{bits:x})")
    return out


def decode_ground_truth(
    pkt: Packet, origin: LocalOrigin, stamp_ns: int | None, path_m: float
) -> GroundTruth:
    """A ``HIL_STATE_QUATERNION`` with the stamp and path of its companion."""
    q = q_enu_flu_from_ned_frd(pkt.attitude_quaternion)
    norm = math.sqrt(float(q @ q))
    if not math.isfinite(norm) or norm < 0.5:
        raise CodecError("truth_attitude", "HIL_STATE_QUATERNION with no valid attitude")
    return GroundTruth(
        int(pkt.time_usec) * 1000 if stamp_ns is None else stamp_ns,
        origin.from_wire(int(pkt.lat), int(pkt.lon), int(pkt.alt)),
        q / norm,
        np.array(enu_to_ned((pkt.vx / 100.0, pkt.vy / 100.0, pkt.vz / 100.0))),
        np.array(flu_to_frd((pkt.rollspeed, pkt.pitchspeed, pkt.yawspeed))),
        path_m,
    )


def decode_tilt(pkt: Packet) -> TiltSample:
    return TiltSample(int(pkt.stamp_ns), float(pkt.roll_rad), float(pkt.pitch_rad))


def decode_collision(pkt: Packet) -> CollisionEvent:
    return CollisionEvent(
        int(pkt.stamp_ns),
        np.array([float(pkt.x), float(pkt.y), float(pkt.z)]),
        float(pkt.speed_mps),
    )


def decode_fault(pkt: Packet) -> SensorFault:
    count = int(pkt.extra_count)
    names = [n for n in str(pkt.extra_names).split(",") if n] if count else []
    if count > _FAULT_EXTRAS or len(names) != count:
        raise CodecError("fault_extras", "MINEFISH_SENSOR_FAULT with inconsistent extras")
    extra = {name: float(v) for name, v in zip(names, pkt.extra_value, strict=False)}
    return SensorFault(int(pkt.stamp_ns), str(pkt.sensor), str(pkt.reason), extra)


def decode_hsonar(pkt: Packet) -> list[HorizontalSonarBeam]:
    n = int(pkt.count)
    if not 1 <= n <= HSONAR_BEAMS_PER_PACKET:
        raise CodecError("hsonar_count", f"MINEFISH_HSONAR_BEAMS with {n} beams")
    t0 = int(pkt.stamp_ns)
    r = float(pkt.max_range_m)
    return [
        HorizontalSonarBeam(
            t0 + int(pkt.dt_ns[k]),
            float(pkt.angle_rad[k]),
            float(pkt.range_m[k]),
            float(pkt.intensity[k]),
            r,
        )
        for k in range(n)
    ]

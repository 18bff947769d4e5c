"""Motion and measurement models of the navigation filter, as pure functions.

Nothing here keeps state: every function maps arrays to arrays, and each model has
its analytic Jacobian next to it (the tests check them all against central finite
differences).

State layout (the *core* state, ``N_STATE`` = 11 entries; the filter appends cloned
planar poses after it):

====  =====  ==========================================================  =====
index name   meaning                                                     unit
====  =====  ==========================================================  =====
0     X      world x                                                     m
1     Y      world y                                                     m
2     Z      world z, up (depth = -z)                                    m
3     YAW    heading, wrapped to [-pi, pi)                               rad
4     U      surge velocity, forward                                     m/s
5     V      sway velocity, left                                         m/s
6     W      heave velocity, up                                          m/s
7     R      yaw rate (rate of change of YAW) over the last step         rad/s
8     BG     bias of the body-z gyro                                     rad/s
9     KU     surge thrust gain error: true thrust / nominal thrust - 1  1
10    KV     sway thrust gain error, likewise                            1
====  =====  ==========================================================  =====

Thrust gain. A vehicle's drag is known from its data sheet to +-30 % and its thrust to
+-10-15 %; at cruise the speed the thrusters give goes as the square root of thrust over
drag, so a thruster model with the nominal figures is off by 10-20 % in speed, always in
the same direction. Without a velocity sensor that error is a scale error of the whole
trajectory along the tunnel. KU is that error as a gain on the nominal surge thrust
(``(1 + KU) * max_thrust * demand``), a slowly walking state the scan-matching
registrations calibrate through the velocity they imply; its prior comes from the
vehicle description's stated tolerances (:meth:`NominalDynamics.thrust_gain_sigma`).
KV is the same for sway. The sway demands of a vehicle holding the middle of a tunnel
are small, a few per cent, where an ESC's dead band and a propeller's weaker reverse
thrust take most of what the nominal model gives: the nominal model then predicts a
crab the vehicle does not make, a lateral error each sonar turn that the registrations
contradict. KV learns the sway's effective gain from them. Heave keeps its nominal gain:
depth is measured.

Conventions are those of :mod:`minefish.vehicle.messages`: world z up, body x forward, y left,
z up (FLU).

Roll and pitch are **inputs**, not states: the tilt sensor measures them absolutely
(gravity referenced, 0.2 deg noise) at 20 Hz and nothing else in the filter observes
them better, so they are taken as given and enter the models as known numbers.

Velocity frame. ``velocity_frame="level"`` (the default) takes u, v, w in the level
frame turned by yaw (u, v horizontal, w vertical): exactly how :mod:`hil.vehicle`
integrates its dynamics, and what its thruster model describes. ``"body"`` takes them
in the tilted body frame, rotated into the world by pitch and roll first; for this
passively stable hull (a few degrees of roll and pitch) the two differ by second-order
terms.

Yaw. The gyro is an input: the rate of the yaw angle is the Euler-angle rate
``(wy sin(roll) + wz cos(roll)) / cos(pitch)`` of the bias-corrected body rates
``w = gyro - (0, 0, BG)``; only the z bias is estimated (it dominates heading drift).
The R state holds that rate, so it carries the bias uncertainty and the gyro noise.

Velocity models. ``"random_walk"``: a damped random walk (Ornstein-Uhlenbeck) towards
zero with time constant ``damping_time_s``. ``"thruster"``: the commanded thrust of the
vehicle description's :class:`~minefish.vehicle.description.NominalDynamics` against
linear plus quadratic drag, with added mass (and the net buoyancy on heave), integrated
with one Euler step. It is written for the level frame, as in :mod:`hil.vehicle`; with
``velocity_frame="body"`` it is applied to the body axes unchanged (buoyancy on body w),
an approximation of the same order as the frame difference itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import NDArray

from minefish.vehicle.description import NominalDynamics
from minefish.vehicle.geometry import wrap_angle

FloatArray = NDArray[np.float64]

X, Y, Z, YAW, U, V, W, R, BG, KU, KV = range(11)
N_STATE = 11
POSE_INDICES = (X, Y, YAW)
"""The planar pose (x, y, yaw) a clone copies and a relative-pose measurement relates."""
STATE_NAMES = ("x", "y", "z", "yaw", "u", "v", "w", "r", "b_g", "k_u", "k_v")


class MotionInputs(NamedTuple):
    """What drives one prediction step besides the state.

    Gyro rates are the raw body-frame (FLU) readings in rad/s; roll and pitch come
    from the tilt sensor; surge, sway and heave are thruster demands in -1..1 (used
    by the thruster velocity model only; the yaw demand is not needed, the gyro
    measures the yaw rate far better than a model could predict it).
    """

    gyro_x: float
    gyro_y: float
    gyro_z: float
    roll: float = 0.0
    pitch: float = 0.0
    surge: float = 0.0
    sway: float = 0.0
    heave: float = 0.0


@dataclass(frozen=True, slots=True)
class MotionParams:
    """Parameters of the process model (the per-axis tuples are surge, sway, heave)."""

    velocity_model: Literal["random_walk", "thruster"] = "random_walk"
    velocity_frame: Literal["level", "body"] = "level"
    damping_time_s: float = 10.0
    mass_kg: tuple[float, float, float] = (33.0, 55.0, 55.0)
    drag_linear: tuple[float, float, float] = (8.0, 25.0, 25.0)
    drag_quadratic: tuple[float, float, float] = (55.0, 160.0, 160.0)
    max_thrust_n: tuple[float, float, float] = (40.0, 12.0, 12.0)
    net_buoyancy_n: float = 0.5

    @classmethod
    def from_vehicle(
        cls,
        vehicle: NominalDynamics,
        *,
        velocity_model: Literal["random_walk", "thruster"] = "thruster",
        velocity_frame: Literal["level", "body"] = "level",
        damping_time_s: float = 10.0,
    ) -> MotionParams:
        """The thruster model of ``vehicle`` (mass plus added mass, drag, thrust)."""
        return cls(
            velocity_model=velocity_model,
            velocity_frame=velocity_frame,
            damping_time_s=damping_time_s,
            mass_kg=(
                vehicle.mass_kg + vehicle.added_mass_surge_kg,
                vehicle.mass_kg + vehicle.added_mass_sway_kg,
                vehicle.mass_kg + vehicle.added_mass_heave_kg,
            ),
            drag_linear=(
                vehicle.drag_linear[0],
                vehicle.drag_linear[1],
                vehicle.drag_linear[2],
            ),
            drag_quadratic=(
                vehicle.drag_quadratic[0],
                vehicle.drag_quadratic[1],
                vehicle.drag_quadratic[2],
            ),
            max_thrust_n=(
                vehicle.max_thrust[0],
                vehicle.max_thrust[1],
                vehicle.max_thrust[2],
            ),
            net_buoyancy_n=vehicle.net_buoyancy_n,
        )


@dataclass(frozen=True, slots=True)
class ProcessNoise:
    """Continuous-time noise densities behind :func:`process_noise`.

    * ``gyro_noise_density``: white gyro noise, rad/s/sqrt(Hz); it becomes yaw noise
      of variance ``d**2 * dt`` and yaw-rate noise of variance ``d**2 / dt`` (the
      mean of white noise over ``dt``), fully correlated.
    * ``gyro_bias_walk``: random walk of the bias, rad/s/sqrt(s).
    * ``velocity_noise_density``: (u, v, w) acceleration noise, m/s/sqrt(s). For the
      damped random walk it is the driving noise of the Ornstein-Uhlenbeck process
      (discretised exactly); for the thruster model it is the model error.
    * ``position_noise_density``: m/sqrt(s), what the kinematics leave out (currents,
      the level-versus-body frame difference). Small.
    * ``thrust_gain_walk``: random walk of KU and KV, 1/sqrt(s): how fast the thrusters'
      effective gain may change (battery sag, fouling, and the dead band's share of
      the demand when the cruise demand changes).

    Gyro noise is taken as entering yaw one to one; the exact factor
    ``1 / cos(pitch)`` is within 2 % of one below 10 deg of pitch.
    """

    gyro_noise_density: float = 8.7e-5
    gyro_bias_walk: float = 8.7e-6
    velocity_noise_density: tuple[float, float, float] = (0.1, 0.05, 0.05)
    position_noise_density: float = 0.005
    thrust_gain_walk: float = 3.0e-4


def euler_yaw_rate(inputs: MotionInputs, gyro_bias: float) -> tuple[float, float]:
    """The rate of the yaw angle and its derivative with respect to the z-gyro bias."""
    cr, sr = math.cos(inputs.roll), math.sin(inputs.roll)
    cp = math.cos(inputs.pitch)
    rate = (inputs.gyro_y * sr + (inputs.gyro_z - gyro_bias) * cr) / cp
    return rate, -cr / cp


def _tilt_matrix(roll: float, pitch: float) -> FloatArray:
    """Ry(pitch) Rx(roll): the body frame seen from the level, yaw-turned frame."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    return np.array([[cp, sp * sr, sp * cr], [0.0, cr, -sr], [-sp, cp * sr, cp * cr]])


def propagate(
    x: FloatArray, inputs: MotionInputs, dt: float, params: MotionParams
) -> tuple[FloatArray, FloatArray]:
    """One prediction step: ``f(x, inputs, dt)`` and its Jacobian ``F = df/dx``.

    ``x`` is the core state (``N_STATE``,). Inputs are held over the step; position
    integrates the start-of-step velocity turned by the mid-step yaw (second order in
    the turn), yaw integrates the Euler yaw rate, the bias is constant (its random
    walk is in the process noise).
    """
    b = float(x[BG])
    psi = float(x[YAW])
    u, v, w = float(x[U]), float(x[V]), float(x[W])
    rate, drate_db = euler_yaw_rate(inputs, b)
    psi_mid = psi + 0.5 * rate * dt
    cm, sm = math.cos(psi_mid), math.sin(psi_mid)

    F = np.zeros((N_STATE, N_STATE))
    # velocity in the yaw-turned frame: a = M (u, v, w), M = I (level) or tilt (body)
    if params.velocity_frame == "level":
        a1, a2, a3 = u, v, w
        M = None
    else:
        M = _tilt_matrix(inputs.roll, inputs.pitch)
        a1 = M[0, 0] * u + M[0, 1] * v + M[0, 2] * w
        a2 = M[1, 0] * u + M[1, 1] * v + M[1, 2] * w
        a3 = M[2, 0] * u + M[2, 1] * v + M[2, 2] * w
    vx = cm * a1 - sm * a2
    vy = sm * a1 + cm * a2

    out = np.empty(N_STATE)
    out[X] = float(x[X]) + dt * vx
    out[Y] = float(x[Y]) + dt * vy
    out[Z] = float(x[Z]) + dt * a3
    out[YAW] = wrap_angle(psi + rate * dt)
    out[R] = rate
    out[BG] = b

    # position rows
    F[X, X] = F[Y, Y] = F[Z, Z] = 1.0
    F[X, YAW] = -dt * vy
    F[Y, YAW] = dt * vx
    dpsi_mid_db = 0.5 * dt * drate_db
    F[X, BG] = -dt * vy * dpsi_mid_db
    F[Y, BG] = dt * vx * dpsi_mid_db
    if M is None:
        F[X, U], F[X, V] = dt * cm, -dt * sm
        F[Y, U], F[Y, V] = dt * sm, dt * cm
        F[Z, W] = dt
    else:
        rz = np.array([[cm, -sm, 0.0], [sm, cm, 0.0], [0.0, 0.0, 1.0]])
        F[X : Z + 1, U : W + 1] = dt * (rz @ M)
    # yaw, yaw rate, bias rows
    F[YAW, YAW] = 1.0
    F[YAW, BG] = dt * drate_db
    F[R, BG] = drate_db
    F[BG, BG] = 1.0
    F[KU, KU] = F[KV, KV] = 1.0
    out[KU] = float(x[KU])
    out[KV] = float(x[KV])

    # velocity rows
    if params.velocity_model == "random_walk":
        decay = math.exp(-dt / params.damping_time_s)
        out[U], out[V], out[W] = decay * u, decay * v, decay * w
        F[U, U] = F[V, V] = F[W, W] = decay
    else:
        m, d1, d2, tmax = (
            params.mass_kg,
            params.drag_linear,
            params.drag_quadratic,
            params.max_thrust_n,
        )
        demand = (inputs.surge, inputs.sway, inputs.heave)
        extra = (0.0, 0.0, params.net_buoyancy_n)
        gain = (1.0 + float(x[KU]), 1.0 + float(x[KV]), 1.0)
        for k, (i, s) in enumerate(((U, u), (V, v), (W, w))):
            thrust = tmax[k] * demand[k]
            force = gain[k] * thrust + extra[k] - d1[k] * s - d2[k] * abs(s) * s
            out[i] = s + dt * force / m[k]
            F[i, i] = 1.0 + dt * (-d1[k] - 2.0 * d2[k] * abs(s)) / m[k]
        F[U, KU] = dt * tmax[0] * demand[0] / m[0]
        F[V, KV] = dt * tmax[1] * demand[1] / m[1]
    return out, F


def process_model(
    x: FloatArray, inputs: MotionInputs, dt: float, params: MotionParams
) -> FloatArray:
    """``f(x, inputs, dt)``: the predicted core state (see :func:`propagate`)."""
    return propagate(x, inputs, dt, params)[0]


def process_jacobian(
    x: FloatArray, inputs: MotionInputs, dt: float, params: MotionParams
) -> FloatArray:
    """``F = df/dx`` at ``x`` (see :func:`propagate`)."""
    return propagate(x, inputs, dt, params)[1]


def process_noise(dt: float, noise: ProcessNoise, params: MotionParams) -> FloatArray:
    """``Q(dt)``: the discrete process noise of one step of ``dt`` seconds (> 0)."""
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt}")
    Q = np.zeros((N_STATE, N_STATE))
    qp = noise.position_noise_density**2 * dt
    Q[X, X] = Q[Y, Y] = Q[Z, Z] = qp
    g2 = noise.gyro_noise_density**2
    Q[YAW, YAW] = g2 * dt
    Q[R, R] = g2 / dt
    Q[YAW, R] = Q[R, YAW] = g2
    Q[BG, BG] = noise.gyro_bias_walk**2 * dt
    if params.velocity_model == "thruster":
        Q[KU, KU] = Q[KV, KV] = noise.thrust_gain_walk**2 * dt
    for i, q in zip((U, V, W), noise.velocity_noise_density, strict=True):
        if params.velocity_model == "random_walk":
            tau = params.damping_time_s
            Q[i, i] = q * q * 0.5 * tau * -math.expm1(-2.0 * dt / tau)
        else:
            Q[i, i] = q * q * dt
    return Q


def depth_model(x: FloatArray) -> FloatArray:
    """The pressure sensor's depth, ``h(x) = -z``, shape (1,)."""
    return np.array([-float(x[Z])])


def depth_jacobian(n: int = N_STATE) -> FloatArray:
    """``dh/dx`` of :func:`depth_model` for a state of ``n`` entries, shape (1, n)."""
    H = np.zeros((1, n))
    H[0, Z] = -1.0
    return H


def relative_pose_jacobians(
    pose_a: FloatArray, pose_b: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The 3x3 Jacobians of :func:`relative_pose` with respect to pose a and pose b."""
    ca, sa = math.cos(float(pose_a[2])), math.sin(float(pose_a[2]))
    ex = float(pose_b[0]) - float(pose_a[0])
    ey = float(pose_b[1]) - float(pose_a[1])
    dx = ca * ex + sa * ey
    dy = -sa * ex + ca * ey
    Ja = np.array([[-ca, -sa, dy], [sa, -ca, -dx], [0.0, 0.0, -1.0]])
    Jb = np.array([[ca, sa, 0.0], [-sa, ca, 0.0], [0.0, 0.0, 1.0]])
    return Ja, Jb


def relative_pose_linearised(
    pose_a: tuple[float, float, float], pose_b: tuple[float, float, float]
) -> tuple[tuple[float, float, float], list[list[float]]]:
    """:func:`relative_pose` and its Jacobian ``[J_a | J_b]`` (3x6), in plain floats.

    The filter's update calls this (numpy's per-call overhead on 3-vectors is most of
    the cost); the test suite checks it against the two array functions.
    """
    ax, ay, ayaw = pose_a
    bx, by, byaw = pose_b
    ca, sa = math.cos(ayaw), math.sin(ayaw)
    ex, ey = bx - ax, by - ay
    dx = ca * ex + sa * ey
    dy = -sa * ex + ca * ey
    h = (dx, dy, wrap_angle(byaw - ayaw))
    J = [
        [-ca, -sa, dy, ca, sa, 0.0],
        [sa, -ca, -dx, -sa, ca, 0.0],
        [0.0, 0.0, -1.0, 0.0, 0.0, 1.0],
    ]
    return h, J

"""The navigation filter: an EKF fusing the gyro, pressure depth, tilt and relative poses.

:class:`NavigationFilter` is a typed wrapper around filterpy's
``ExtendedKalmanFilter``: filterpy holds x (always an (n, 1) column) and P, and its
``predict`` propagates P with the Jacobian of :mod:`navigation.models` (``predict_x``
is overridden to install the nonlinear prediction). Measurements are applied by the
wrapper's own update, the Joseph form reduced to the columns a measurement touches and
computed with few numpy calls (see ``NavigationFilter._kalman_update``; the tests check
it against the dense textbook form on the full state). What the wrapper adds:

* **Validation.** NaN or infinite readings, out-of-order IMU stamps and malformed
  covariances are rejected and counted, never applied, so the estimate never turns
  NaN. Measurements are taken as plain floats, so no 1-D ``z`` ever reaches filterpy
  (which turns the state into a matrix when handed one).
* **Gates.** Each measurement's squared Mahalanobis distance ``y' S^-1 y`` is compared
  with the chi-square quantile of its dimension (``FilterConfig.gates``); outliers
  are rejected and counted in :attr:`NavigationFilter.stats`.
* **Late measurements.** Everything applied within the last ``history_s`` seconds is
  kept as an ordered log of events (IMU steps, tilt and thruster inputs, measurements,
  clone operations), each with the state and covariance right after it. A measurement
  stamped in the past is inserted at its own time: the filter goes back to the state
  stored just before that time, applies it there (propagating the few milliseconds to
  its stamp with the IMU sample that covers them) and replays every later event, IMU
  steps and measurements alike, through the same code. The result is the one the
  filter would have reached had the measurement arrived on time. A measurement stamped
  after the latest IMU sample waits until the IMU catches up.
* **Stochastic cloning** for relative poses (scan matching): see
  :meth:`NavigationFilter.clone_pose` and :meth:`NavigationFilter.update_relative_pose`.

Roll and pitch are inputs (the latest tilt sample), not states; see
:mod:`navigation.models` for the state layout and the models.

This module holds the class: its constructor, accessors and sensor inputs, and what
each event of the log does. Its pieces are the sibling modules of :mod:`navigation.ekf`
(the event log, the prediction, the updates, cloning and anchors), which it combines.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike
from scipy.stats import chi2

from minefish.vehicle.geometry import relative_pose, wrap_angle
from minefish.vehicle.messages import DepthSample, ImuSample, ThrusterCommand, TiltSample
from navigation.ekf.cloning import _Cloning
from navigation.ekf.config import FilterConfig
from navigation.ekf.history import (
    _Anchor,
    _Clone,
    _Command,
    _Depth,
    _Drop,
    _Event,
    _Imu,
    _Inflate,
    _key_of,
    _PoseFix,
    _RelPose,
    _Tilt,
)
from navigation.ekf.predict import _Prediction
from navigation.ekf.results import SENSORS, Outcome, Pose, SensorStats
from navigation.ekf.state import _POSE, FloatArray, _container
from navigation.ekf.update import _DEPTH_COLS, _Updates
from navigation.errors import NavigationError, NavigationInputError
from navigation.models import (
    N_STATE,
    YAW,
    MotionInputs,
    Z,
    depth_jacobian,
    process_noise,
    propagate,
    relative_pose_jacobians,
    relative_pose_linearised,
)

MAX_GYRO_RADPS = 35.0  # 2000 deg/s, the largest range of MEMS gyros: beyond is garbage
MAX_PITCH_RAD = math.radians(80.0)  # the Euler yaw rate divides by cos(pitch)


class NavigationFilter(_Updates, _Cloning, _Prediction):
    """The EKF of one dive. Feed it messages in (roughly) time order.

    ``x0`` is the initial core state (default zeros; z is unknown until the first
    depth reading, see :class:`InitialUncertainty`); the filter's clock starts at
    ``stamp_ns`` or, if not given, at the first IMU sample.

    Update methods return an :class:`Outcome`; rejected inputs are counted in
    :attr:`stats` and leave the estimate untouched. Misuse (a wrong shape, an unknown
    clone) raises :class:`~navigation.errors.NavigationInputError`.
    """

    def __init__(
        self,
        config: FilterConfig,
        *,
        x0: ArrayLike | None = None,
        stamp_ns: int | None = None,
    ) -> None:
        self.config = config
        self._params = config.motion_params()
        self._noise = config.process_noise()
        gates = config.gates
        self._gate_depth = None if gates.depth is None else float(chi2.ppf(gates.depth, 1))
        self._gate_rel = (
            None if gates.relative_pose is None else float(chi2.ppf(gates.relative_pose, 3))
        )
        self._gate_fix = None if gates.pose_fix is None else float(chi2.ppf(gates.pose_fix, 3))
        self._depth_R = np.array([[config.depth_noise_m**2]])
        self._history_ns = round(config.history_s * 1e9)
        self._max_step_s = config.max_step_s

        x = np.zeros(N_STATE) if x0 is None else np.asarray(x0, dtype=np.float64).reshape(-1)
        if x.shape != (N_STATE,) or not np.all(np.isfinite(x)):
            raise NavigationInputError(
                f"x0 must be {N_STATE} finite numbers", field="x0", value=x.shape
            )
        x = x.copy()
        x[YAW] = wrap_angle(float(x[YAW]))
        P0 = config.initial_covariance()
        self._check_shapes(x, P0)
        self._kf = _container(x.reshape(N_STATE, 1), P0)

        self._t: int | None = None
        # pose clones and anchors, in state order, and the state columns of each
        self._clones: tuple[tuple[int, int], ...] = ()
        self._columns: dict[int, list[int]] = {}
        self._anchor_ids: set[int] = set()  # ids are never reused: once an anchor, always
        self._tilt: tuple[float, float] = (0.0, 0.0)
        self._last_gyro: tuple[float, float, float] | None = None
        self._gyro_jump: tuple[float, float, float] | None = None
        self._command: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._events: list[_Event] = []
        self._pending: list[_Depth] = []
        self._seq = 0
        self._next_clone_id = 1
        self._counts: dict[str, dict[Outcome, int]] = {s: {} for s in SENSORS}
        self._numerical_faults = 0
        self._eye: dict[int, FloatArray] = {}
        self._depth_H = depth_jacobian()[:, _DEPTH_COLS]
        self._q_cache: tuple[float, int, FloatArray] | None = None
        if stamp_ns is not None:
            self._start(int(stamp_ns))

    # -- accessors ---------------------------------------------------------------------

    @property
    def x(self) -> FloatArray:
        """The state, shape (n,): the core (see :mod:`navigation.models`), then each clone's
        (x, y, yaw) in :attr:`clone_ids` order. A copy."""
        x: FloatArray = self._kf.x
        return x[:, 0].copy()

    @property
    def P(self) -> FloatArray:  # noqa: N802 - the textbook symbol
        """The covariance of :attr:`x`, shape (n, n). A copy."""
        P: FloatArray = self._kf.P
        return P.copy()

    @property
    def stamp_ns(self) -> int | None:
        """Time of the estimate (the latest IMU sample), ``None`` before the start."""
        return self._events[-1].key[0] if self._events else None

    @property
    def history_start_ns(self) -> int | None:
        """The oldest stamp a late measurement or a clone may still have."""
        return self._events[0].key[0] if self._events else None

    @property
    def clone_ids(self) -> tuple[int, ...]:
        """The ids of the 3-entry blocks after the core state, in state order: pose
        clones and anchors (:meth:`add_anchor`) alike."""
        return tuple(c for c, _ in self._clones)

    @property
    def anchor_ids(self) -> tuple[int, ...]:
        return tuple(c for c, _ in self._clones if c in self._anchor_ids)

    @property
    def version(self) -> int:
        """Changes whenever the filter takes an input (the estimate may then differ);
        the same version, the same estimate."""
        return self._seq

    @property
    def pending(self) -> int:
        """Measurements waiting for the IMU to reach their stamp."""
        return len(self._pending)

    @property
    def numerical_faults(self) -> int:
        """Steps whose result was not finite and were undone (should stay 0)."""
        return self._numerical_faults

    @property
    def stats(self) -> dict[str, SensorStats]:
        """Accepted and rejected counts per sensor (see :data:`SENSORS`)."""
        out = {}
        for sensor, counts in self._counts.items():
            out[sensor] = SensorStats(
                accepted=counts.get(Outcome.ACCEPTED, 0),
                rejected_gate=counts.get(Outcome.REJECTED_GATE, 0),
                rejected_invalid=counts.get(Outcome.REJECTED_INVALID, 0),
                rejected_time=counts.get(Outcome.REJECTED_TIME, 0),
            )
        return out

    def pose(self) -> Pose:
        """x, y, z, yaw of the estimate; roll and pitch of the latest tilt sample."""
        x: FloatArray = self._kf.x
        return Pose(
            float(x[0, 0]),
            float(x[1, 0]),
            float(x[Z, 0]),
            float(x[YAW, 0]),
            self._tilt[0],
            self._tilt[1],
        )

    def clone_estimate(self, clone_id: int) -> tuple[FloatArray, FloatArray]:
        """(x, y, yaw) of a clone and its 3x3 covariance."""
        idx = self._pose_columns(clone_id)
        if idx is None:
            raise NavigationInputError("no such clone", field="clone_id", value=clone_id)
        x: FloatArray = self._kf.x
        P: FloatArray = self._kf.P
        return x[idx, 0].copy(), P[np.ix_(idx, idx)].copy()

    def nees(self, true_state: ArrayLike, indices: Sequence[int] | None = None) -> float:
        """Normalised estimation error squared of the core state against the truth.

        ``true_state`` has the core layout (``N_STATE`` entries); ``indices`` restricts
        the comparison (e.g. to what is observable). The yaw error is wrapped. Averaged
        over runs it should be near the number of indices for a consistent filter.
        """
        t = np.asarray(true_state, dtype=np.float64).reshape(-1)
        if t.shape != (N_STATE,):
            raise NavigationInputError(
                f"true_state must have {N_STATE} entries", field="true_state", value=t.shape
            )
        idx = list(range(N_STATE)) if indices is None else [int(i) for i in indices]
        if not idx or any(not 0 <= i < N_STATE for i in idx):
            raise NavigationInputError("indices must be core-state indices", value=idx)
        x: FloatArray = self._kf.x
        P: FloatArray = self._kf.P
        e = t[idx] - x[idx, 0]
        for k, i in enumerate(idx):
            if i == YAW:
                e[k] = wrap_angle(float(e[k]))
        try:
            return float(e @ np.linalg.solve(P[np.ix_(idx, idx)], e))
        except np.linalg.LinAlgError as exc:
            raise NavigationInputError(
                "the covariance of these indices is singular; pass observable ones",
                field="indices",
                value=idx,
            ) from exc

    # -- inputs ------------------------------------------------------------------------

    def predict_imu(self, sample: ImuSample) -> Outcome:
        """Propagate to the sample's stamp with its gyro reading (held since the last one).

        The first sample only starts the clock (when the constructor did not). Samples
        at or before the current stamp are rejected; the accelerometer is not used.
        """
        stamp = int(sample.stamp_ns)
        g = np.asarray(sample.gyro_radps, dtype=np.float64)
        if g.shape != (3,):
            raise NavigationInputError(
                "gyro_radps must have 3 entries", field="gyro_radps", value=g.shape
            )
        gx, gy, gz = g.tolist()
        if not (
            math.isfinite(gx)
            and math.isfinite(gy)
            and math.isfinite(gz)
            and max(abs(gx), abs(gy), abs(gz)) <= MAX_GYRO_RADPS
        ):
            return self._count("imu", Outcome.REJECTED_INVALID)
        if not self._events:
            self._start(stamp)
            self._last_gyro = (gx, gy, gz)
            return self._count("imu", Outcome.ACCEPTED)
        if stamp <= self._events[-1].key[0]:
            return self._count("imu", Outcome.REJECTED_TIME)
        outcome = Outcome.ACCEPTED
        step = self.config.gates.gyro_step_radps
        last = self._last_gyro
        jump = self._gyro_jump
        self._gyro_jump = None
        # A jump bigger than the gate is a spike (propagate with the last good reading,
        # count the sample, remember it) unless the sample before was a jump to this
        # same level: two in a row mean the rate truly changed (a vehicle stopped dead
        # by a wall, a thruster cutting out), and holding the old rate would integrate
        # a turn nobody makes.
        if (
            step is not None
            and last is not None
            and max(abs(gx - last[0]), abs(gy - last[1]), abs(gz - last[2])) > step
            and not (
                jump is not None
                and max(abs(gx - jump[0]), abs(gy - jump[1]), abs(gz - jump[2])) <= step
            )
        ):
            self._gyro_jump = (gx, gy, gz)
            gx, gy, gz = last
            outcome = Outcome.REJECTED_GATE
        self._last_gyro = (gx, gy, gz)
        imu = _Imu((stamp, 0, self._next_seq()), (gx, gy, gz))
        events = self._events
        start = len(events)
        if self._pending and self._pending[0].key[0] <= stamp:
            batch: list[_Event] = [imu]
            while self._pending and self._pending[0].key[0] <= stamp:
                batch.append(self._pending.pop(0))
            batch.sort(key=_key_of)
            events.extend(batch)
        else:
            events.append(imu)
        self._run(start)
        self._prune()
        return self._count("imu", outcome)

    def update_depth(self, sample: DepthSample) -> Outcome:
        """Apply a depth reading at its stamp (late ones by replay, early ones deferred)."""
        depth = float(sample.depth_m)
        if not math.isfinite(depth):
            return self._count("depth", Outcome.REJECTED_INVALID)
        event = _Depth((int(sample.stamp_ns), 1, self._next_seq()), depth)
        if not self._events or event.key[0] > self._events[-1].key[0]:
            return self._defer(event)
        return self._insert(event, "depth")

    def set_tilt(self, sample: TiltSample) -> Outcome:
        """Use roll and pitch from now on (whatever the stamp: they change slowly)."""
        roll, pitch = float(sample.roll_rad), float(sample.pitch_rad)
        if not (
            math.isfinite(roll)
            and math.isfinite(pitch)
            and abs(roll) <= math.pi
            and abs(pitch) <= MAX_PITCH_RAD
        ):
            return self._count("tilt", Outcome.REJECTED_INVALID)
        if not self._events:
            self._tilt = (roll, pitch)
        else:
            self._append(_Tilt((self._events[-1].key[0], 1, self._next_seq()), roll, pitch))
        return self._count("tilt", Outcome.ACCEPTED)

    def update_tilt(self, sample: TiltSample) -> Outcome:
        """Alias of :meth:`set_tilt` (tilt is an input of the models, not a state)."""
        return self.set_tilt(sample)

    def set_command(self, command: ThrusterCommand) -> Outcome:
        """Use these thruster demands from now on (thruster velocity model only)."""
        demand = (float(command.surge), float(command.sway), float(command.heave))
        if not all(math.isfinite(d) for d in demand):
            return self._count("command", Outcome.REJECTED_INVALID)
        clipped = (
            min(1.0, max(-1.0, demand[0])),
            min(1.0, max(-1.0, demand[1])),
            min(1.0, max(-1.0, demand[2])),
        )
        if not self._events:
            self._command = clipped
        else:
            self._append(_Command((self._events[-1].key[0], 1, self._next_seq()), clipped))
        return self._count("command", Outcome.ACCEPTED)

    def perturb(self, x_factors: ArrayLike, P_factors: ArrayLike | None = None) -> None:
        """Multiply the state (and the covariance) elementwise by the given factors: a
        sensitivity probe (``minefish bench decisions`` moves the estimate by one part in
        10^12 to find decisions that sit on a knife edge), not a measurement.

        ``x_factors`` has the shape of :attr:`x`, ``P_factors`` that of :attr:`P` (it must
        be symmetric). New arrays: the snapshots keep theirs. The result stands as the
        filter's state after its latest input, and :attr:`version` changes.
        """
        x: FloatArray = self._kf.x
        P: FloatArray = self._kf.P
        fx = np.asarray(x_factors, dtype=np.float64).reshape(-1, 1)
        if fx.shape != x.shape or not np.all(np.isfinite(fx)):
            raise NavigationInputError(
                f"x_factors must be {x.shape[0]} finite numbers", field="x_factors"
            )
        new_P = P
        if P_factors is not None:
            fP = np.asarray(P_factors, dtype=np.float64)
            if fP.shape != P.shape or not np.all(np.isfinite(fP)) or not np.array_equal(fP, fP.T):
                raise NavigationInputError(
                    f"P_factors must be a finite symmetric {P.shape} array", field="P_factors"
                )
            new_P = P * fP
        self._kf.x = x * fx
        self._kf.P = new_P
        if self._events and self._t is not None:
            self._events[-1].snapshot = self._snap()
        self._next_seq()

    # -- the event log: what each event does -------------------------------------------

    def _apply(self, event: _Event, index: int) -> None:
        assert self._t is not None
        if isinstance(event, _Imu):
            self._propagate(event.key[0], event.gyro)
            return
        if event.key[0] > self._t:
            self._propagate(event.key[0], self._gyro_after(index))
        if isinstance(event, _Depth):
            self._set_outcome(event, "depth", self._update_depth(event.depth_m))
        elif isinstance(event, _Tilt):
            self._tilt = (event.roll, event.pitch)
        elif isinstance(event, _Command):
            self._command = event.demand
        elif isinstance(event, _Clone):
            self._augment(event.clone_id, event.key[0])
        elif isinstance(event, _Drop):
            self._remove(event.clone_id)
        elif isinstance(event, _RelPose):
            self._set_outcome(event, "relative_pose", self._update_relative(event))
        elif isinstance(event, _PoseFix):
            self._set_outcome(event, "pose_fix", self._update_fix(event))
        elif isinstance(event, _Anchor):
            self._augment_anchor(event.clone_id, event.key[0], event.covariance)
        elif isinstance(event, _Inflate):
            self._inflate(event.clone_id, event.Q)

    # -- checks --------------------------------------------------------------------------

    def _check_shapes(self, x: FloatArray, P0: FloatArray) -> None:
        """Check once that the models return what the filter assumes."""
        inputs = MotionInputs(0.0, 0.0, 0.0)
        f, F = propagate(x, inputs, 0.01, self._params)
        Q = process_noise(0.01, self._noise, self._params)
        Ja, Jb = relative_pose_jacobians(x[_POSE], x[_POSE])
        shapes = {
            "f": (f.shape, (N_STATE,)),
            "F": (F.shape, (N_STATE, N_STATE)),
            "Q": (Q.shape, (N_STATE, N_STATE)),
            "P0": (P0.shape, (N_STATE, N_STATE)),
            "H_depth": (depth_jacobian().shape, (1, N_STATE)),
            "J_a": (Ja.shape, (3, 3)),
            "J_b": (Jb.shape, (3, 3)),
            "h_rel": (relative_pose(x[_POSE], x[_POSE]).shape, (3,)),
        }
        pose = (float(x[_POSE[0]]), float(x[_POSE[1]]), float(x[_POSE[2]]))
        h, J = relative_pose_linearised(pose, pose)
        shapes["h_rel_floats"] = ((len(h),), (3,))
        shapes["J_rel_floats"] = (np.array(J).shape, (3, 6))
        for name, (got, want) in shapes.items():
            if got != want:
                raise NavigationError(f"model {name} has shape {got}, expected {want}")
        if not np.allclose(Q, Q.T) or np.linalg.eigvalsh(Q).min() < -1e-15:
            raise NavigationError("process noise is not a covariance")

"""The navigation pipeline over a stream of sensor messages, and its evaluation.

:func:`run_navigation` feeds time-ordered sensor messages (IMU, depth, tilt, thruster
commands, horizontal-sonar beams) through :class:`~navigation.ekf.filter.NavigationFilter`:

* every IMU sample predicts; depth updates; tilt and commands are inputs;
* every sonar beam is placed with the filter's pose at its stamp (the dead reckoning
  MSISpIC uses for motion correction) and collected by a
  :class:`~navigation.scan_matching.assembly.ScanAssembler`;
* each finished turn is cloned into the filter at its reference time (the middle beam,
  seconds in the past by then, through the filter's history) and registered against a
  local map of the last turns placed with their clones' estimates (see
  :meth:`Navigator._register`); the relative pose to the latest of them and its
  covariance update the filter between those two clones, which are dropped as they age.
* the profiling sonar's turns are placed in 3-D in an odometry frame (the predictions
  integrated, never moved by an update); where the planar registration's residuals show
  the tunnel is not the same at both heights (a cave), the turn is registered in 3-D
  onto that swept surface instead (:mod:`navigation.profile_map`).
* the horizontal head's yaw on its mount is calibrated from turns both registrations
  work on and turns every beam's angle (:mod:`navigation.head_calibration`).

With ``scan_matching=False`` the same filter runs on IMU, depth and tilt alone: the dead
reckoning the scan matching is measured against. Ground truth is never read here;
:func:`evaluate_log` reads it separately, for scoring only.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from minefish.vehicle.description import SonarSpec, VehicleDescription
from minefish.vehicle.geometry import relative_pose
from minefish.vehicle.messages import (
    DepthSample,
    HorizontalSonarBeam,
    ImuSample,
    RadialSonarScan,
    ThrusterCommand,
    TiltSample,
)
from minefish.vehicle.poses import PoseHistory
from navigation.ekf.config import FilterConfig
from navigation.ekf.filter import NavigationFilter
from navigation.head_calibration import HeadYawCalibration
from navigation.models import N_STATE, YAW, X, Y, Z, relative_pose_jacobians
from navigation.profile_map import (
    ProfileMap,
    ProfileMapConfig,
    ProfileRegistration,
    register_to_profiles,
    scan_candidates,
)
from navigation.scan_matching.assembly import Scan, ScanAssembler
from navigation.scan_matching.config import IcpConfig, ScanAssemblerConfig
from navigation.scan_matching.local_map import LocalMap
from navigation.scan_matching.matcher import ScanMatcher
from navigation.scan_matching.results import Registration

FloatArray = NDArray[np.float64]
SENSOR_TOPICS = (
    ImuSample.topic,
    DepthSample.topic,
    TiltSample.topic,
    ThrusterCommand.topic,
    HorizontalSonarBeam.topic,
    RadialSonarScan.topic,
)
RECORD_EVERY_NS = 100_000_000  # the estimate is recorded at 10 Hz
# Turns a new one is registered against (see Navigator._register). Measured over 8
# simulated caves and 5 mines (500 m each, default noise): 1 (pairwise) gave a mean drift
# of 2.6 % in caves and 0.56 % in mines, 2 gave 2.3 % and 0.62 % (cave NEES in bounds
# 69 % -> 76 %), 3 was worse than 2 in both (placements of older turns are less certain,
# and the mines' degenerate tunnels place them along the axis by dead reckoning only).
LOCAL_MAP_TURNS = 1
# A planar registration whose line residuals stay within this (1.3 times the sonar's
# range noise) is taken as it is: the walls were the same curve at both heights, as the
# vertical walls of a mine are. Above it the turn is registered in 3-D against the
# profiling sonar's swept surface (navigation.profile_map), when that has enough of it.
# Measured over 5 mines and 8 caves (500 m, default noise): the mines' planar residuals
# were 0.043-0.054 m (10th-90th percentile), the caves' 0.062-0.12 m; 0.075 left the
# worst of the 8 caves at 2.7 % drift, 0.065 at 1.9 % (same floors), the mines unchanged.
# The limit follows the range noise the vehicle description gives its sonar.
PLANAR_RMS_FACTOR = 1.3


@dataclass(frozen=True)
class _Turn:
    """A turn of the local map and the clone of the pose at its reference time."""

    scan: Scan
    clone: int


def default_filter_config() -> FilterConfig:
    """The pipeline's filter: the thruster commands drive the velocity prediction."""
    return FilterConfig(thruster_model=True)


@dataclass
class NavigationTrack:
    """What the pipeline estimated, at 10 Hz, and what it counted."""

    stamps_ns: list[int] = field(default_factory=list)
    xyz: list[FloatArray] = field(default_factory=list)
    yaw: list[float] = field(default_factory=list)
    covariance_xy_yaw: list[FloatArray] = field(default_factory=list)
    counts: dict[str, Any] = field(default_factory=dict)

    def arrays(self) -> tuple[NDArray[np.int64], FloatArray, FloatArray, FloatArray]:
        return (
            np.asarray(self.stamps_ns, dtype=np.int64),
            np.asarray(self.xyz, dtype=np.float64).reshape(-1, 3),
            np.asarray(self.yaw, dtype=np.float64),
            np.asarray(self.covariance_xy_yaw, dtype=np.float64).reshape(-1, 3, 3),
        )


class Navigator:
    """The pipeline (module docstring) as an object fed one message at a time.

    The autonomy holds one of these in the loop: :meth:`handle` takes every sensor
    message and thruster command as it arrives and returns the horizontal-sonar turn
    it completed, if any (motion corrected, for the autonomy's own perception);
    :attr:`nav` is the filter. :func:`run_navigation` runs one over a recording.
    """

    def __init__(
        self,
        initial_pose: tuple[float, float, float, float],
        *,
        scan_matching: bool = True,
        filter_config: FilterConfig | None = None,
        assembler_config: ScanAssemblerConfig | None = None,
        icp_config: IcpConfig | None = None,
        registration_covariance_scale: float = 1.0,
        sonar_range_noise_m: float = 0.05,
        inconsistency_exponent: float = 0.0,
        record: bool = True,
        profile_matching: bool = True,
        profile_config: ProfileMapConfig | None = None,
        head_mounting_sigma_rad: float | None = None,
    ) -> None:
        cfg = filter_config or default_filter_config()
        x0 = np.zeros(N_STATE)
        x0[X], x0[Y], x0[Z], x0[YAW] = initial_pose
        self.nav = NavigationFilter(cfg, x0=x0)
        self.scan_matching = scan_matching
        self.assembler = ScanAssembler(assembler_config)
        self.matcher = ScanMatcher(icp_config)
        self.track = NavigationTrack()
        self.record = record
        self._scale = registration_covariance_scale
        self._noise_m = sonar_range_noise_m
        self._planar_rms_limit_m = PLANAR_RMS_FACTOR * sonar_range_noise_m
        self._exponent = inconsistency_exponent
        self._window: list[_Turn] = []  # the local map, oldest first
        self._map_turns = LOCAL_MAP_TURNS
        self._outcomes: dict[str, int] = {}
        self._next_record: int | None = None
        # The 3-D side (navigation.profile_map): the profiling sonar's turns placed in an
        # odometry frame that integrates the filter's predictions only (no update ever
        # moves it, so the turns stay consistent with each other; REP 105's odom).
        self.profile_matching = profile_matching and scan_matching
        self.profiles = ProfileMap(profile_config)
        self._trail = PoseHistory(keep_s=self.profiles.config.window_s + 20.0)
        self._odom: FloatArray | None = None
        self._radial_pending: list[RadialSonarScan] = []
        self._registrations = {
            "planar": 0,  # applied planar registrations
            "profile": 0,  # applied 3-D registrations onto the profiles
            "profile_degenerate": 0,  # of those, along the passage unobservable
            "profile_none": 0,  # too little of the turn fell on the swept surface
            "profile_unplaced": 0,  # the trail did not cover the turn
        }
        # the horizontal head's zero on its mount (navigation.head_calibration): learnt
        # from turns both registrations work on, applied to every beam's angle
        if head_mounting_sigma_rad is None:
            head_mounting_sigma_rad = math.radians(SonarSpec().mounting_yaw_sigma_deg)
        self.head_calibration = HeadYawCalibration(
            limit_rad=3.0 * head_mounting_sigma_rad if self.profile_matching else 0.0
        )

    @classmethod
    def for_vehicle(
        cls,
        description: VehicleDescription,
        initial_pose: tuple[float, float, float, float],
        **options: Any,
    ) -> Navigator:
        """The pipeline for the vehicle ``description`` describes: the filter's noise
        from its sensors' nominal specifications and its motion model from its nominal
        dynamics (:meth:`FilterConfig.from_sensors`), the scan matcher's residual limit
        from its horizontal sonar's range noise. Nothing else: a vehicle's software
        knows its data sheet, not the vehicle."""
        config = FilterConfig.from_sensors(
            description.sensors, thruster_model=True, vehicle=description.dynamics
        )
        sonar = description.sensors.horizontal_sonar
        options.setdefault("head_mounting_sigma_rad", math.radians(sonar.mounting_yaw_sigma_deg))
        return cls(
            initial_pose, filter_config=config, sonar_range_noise_m=sonar.range_noise_m, **options
        )

    def handle(self, msg: object) -> Scan | None:
        """Feed one message; the completed horizontal-sonar turn, if this beam ended one."""
        nav = self.nav
        if isinstance(msg, ImuSample):
            before = nav.pose() if nav.stamp_ns is not None else None
            nav.predict_imu(msg)
            if self.profile_matching:
                self._advance_odometry(before)
            stamp = nav.stamp_ns
            if (
                self.record
                and stamp is not None
                and (self._next_record is None or stamp >= self._next_record)
            ):
                _record(self.track, nav)
                self._next_record = stamp + RECORD_EVERY_NS
        elif isinstance(msg, DepthSample):
            nav.update_depth(msg)
        elif isinstance(msg, TiltSample):
            nav.set_tilt(msg)
        elif isinstance(msg, ThrusterCommand):
            nav.set_command(msg)
        elif isinstance(msg, RadialSonarScan) and self.profile_matching:
            self._radial_pending.append(msg)
            self._place_rings()
        elif isinstance(msg, HorizontalSonarBeam) and self.scan_matching:
            if nav.stamp_ns is None:
                return None
            p = nav.pose()
            head = self.head_calibration.estimate_rad
            if head != 0.0:
                msg = replace(msg, angle_rad=msg.angle_rad + head)
            scan = self.assembler.add_beam(msg, (p.x, p.y, p.yaw))
            if scan is not None:
                self._register(scan)
            return scan
        return None

    def _register(self, scan: Scan) -> None:
        """Register a finished turn against the local map of the last turns and apply it.

        The map is the last ``LOCAL_MAP_TURNS`` usable turns (fewer if the filter holds
        fewer clones), each with a clone of the pose at its reference time, placed in
        the frame of the latest of them, the *anchor*, with the filter's current
        estimates of those clones. The registration is ``T_anchor_new``: the motion
        between the anchor's reference time and the new turn's, both of them clone
        times, so it is applied between those two clones exactly as the pairwise
        registration was, and nothing else in the state enters the measurement model.

        What the older turns add, and what it costs. Registered against the previous
        turn alone, each increment carries that turn's own error (its slice of a rough
        wall, its motion correction) and the increments add up; the older turns see
        the same walls from elsewhere, so against the map the error of any one target
        turn is averaged down (in simulated caves the 90th-percentile per-turn yaw
        error went from 0.062 to 0.037 rad). But they are placed with estimates, and
        a misplaced turn shifts the result: ``z = T_anchor_new + S e + v`` with ``e``
        the error of the estimated placements ``T_anchor_j`` and ``S`` the sensitivity
        of the fit to them (:func:`~navigation.scan_matching.local_map.register_to_map`).
        ``e`` is the filter's own error of relative poses between clones it holds, so
        its covariance is known exactly: ``G P G^T`` with ``G`` the Jacobians of
        ``T_anchor_j`` in the state. Adding ``S G P G^T S^T`` to ``R`` keeps the
        information that came from the older turns from being counted a second time:
        the filter already knows those turns only to within ``P``, and this update
        can be no more certain about where the new turn sits against them. (The
        cross-covariance of ``e`` with the new clone is left out, which treats the
        placements as considered parameters; in the exact model the update would also
        move the older clones, but they are about to be dropped.)
        """
        nav = self.nav
        matcher = self.matcher
        outcomes = self._outcomes
        turned = 0.0
        usable = scan.points.shape[0] >= matcher.config.min_points
        ids = nav.clone_ids
        window = [t for t in self._window if t.clone in ids]
        new = _clone(nav, scan.reference_ns) if usable else -1
        if window:
            local_map, guess = self._local_map(window, new)
            result = matcher.match(scan, local_map, guess)
        else:
            result = matcher.match(scan)
        planar_fits = (
            isinstance(result, Registration)
            and result.converged
            and result.rms_m <= self._planar_rms_limit_m
        )
        profile = (
            self._register_profiles(scan, window[-1].scan)
            if window and new >= 0 and not planar_fits and self.profile_matching
            else None
        )
        if profile is not None:
            z, cov = profile
            out = nav.update_relative_pose(window[-1].clone, new, z, cov)
            outcomes[str(out)] = outcomes.get(str(out), 0) + 1
        elif isinstance(result, Registration) and window and new >= 0:
            cov = self._scale * _inconsistency(
                result.rms_m, self._noise_m, self._exponent
            ) * result.covariance + self._placement_covariance(window, result)
            pair = (
                self._register_profiles(scan, window[-1].scan, count=False)
                if planar_fits and self.head_calibration.wants_pair()
                else None
            )
            out = nav.update_relative_pose(window[-1].clone, new, result.pose, cov)
            outcomes[str(out)] = outcomes.get(str(out), 0) + 1
            self._registrations["planar"] += 1
            if pair is not None and str(out) == "accepted":
                turned = self.head_calibration.add_pair(float(pair[0][2]), float(result.pose[2]))
        elif isinstance(result, Registration):
            outcomes["no_clone_of_target"] = outcomes.get("no_clone_of_target", 0) + 1
        if new >= 0:
            window.append(_Turn(scan, new))
            keep = max(1, min(self._map_turns, nav.config.max_clones - 1))
            while len(window) > keep:
                nav.drop_clone(window.pop(0).clone)
        if turned != 0.0:
            # the next turn is assembled with the new correction: the map's turns are
            # turned with it, so the next planar fit sees one head, not two
            window = [_Turn(turn_scan(t.scan, turned), t.clone) for t in window]
        self._window = window

    def _advance_odometry(self, before: Any) -> None:
        """Move the odometry frame by this IMU step's prediction and add it to the trail
        (plain floats: this runs at the IMU's rate)."""
        nav = self.nav
        p = nav.pose()
        stamp = nav.stamp_ns
        assert stamp is not None
        if self._odom is None or before is None:
            self._odom = np.array([p.x, p.y, p.yaw])
        else:
            # the step in the frame of the pose before it, composed onto the odometry
            cb, sb = math.cos(before.yaw), math.sin(before.yaw)
            dx, dy = p.x - before.x, p.y - before.y
            lx, ly = cb * dx + sb * dy, -sb * dx + cb * dy
            o = self._odom
            co, so = math.cos(o[2]), math.sin(o[2])
            o[0] += co * lx - so * ly
            o[1] += so * lx + co * ly
            o[2] = math.remainder(o[2] + (p.yaw - before.yaw), 2.0 * math.pi)
        o = self._odom
        self._trail.add(stamp, (float(o[0]), float(o[1]), p.z), p.roll, p.pitch, float(o[2]))
        if self._radial_pending:
            self._place_rings()

    def _place_rings(self) -> None:
        """Place the profiling turns the trail now covers (a turn is reported when its
        last beam is taken, possibly before the IMU sample of that instant)."""
        end = self._trail.end_ns
        keep: list[RadialSonarScan] = []
        for ring in self._radial_pending:
            if end is not None and ring.stamp_ns <= end:
                self.profiles.add_ring(ring, self._trail)
            elif end is None or ring.stamp_ns <= end + 2_000_000_000:
                keep.append(ring)
            else:
                self.profiles.rings_unplaced += 1
        self._radial_pending = keep

    def _register_profiles(
        self, scan: Scan, anchor_scan: Scan, *, count: bool = True
    ) -> tuple[FloatArray, FloatArray] | None:
        """``T_anchor_new`` and its covariance from registering ``scan`` in 3-D onto the
        swept surface (:func:`~navigation.profile_map.register_to_profiles`), in the
        odometry frame the surface was placed in; None when it cannot be had. With
        ``count=False`` (a fit for the head's calibration only) the registration
        counters are left alone."""
        trail = self._trail
        ends = trail.poses_at(
            np.array([anchor_scan.reference_ns, scan.reference_ns], dtype=np.int64)
        )
        if ends is None or len(self.profiles) == 0:
            return None
        anchor, guess = ends[0, [0, 1, 3]], ends[1, [0, 1, 3]]
        cand = scan_candidates(scan, trail)
        if cand is None:
            self._registrations["profile_unplaced"] += int(count)
            return None
        reg: ProfileRegistration | None = register_to_profiles(cand, self.profiles, guess)
        if reg is None:
            self._registrations["profile_none"] += int(count)
            return None
        if count:
            self._registrations["profile"] += 1
            self._registrations["profile_degenerate"] += int(reg.degenerate)
        c, s = math.cos(float(anchor[2])), math.sin(float(anchor[2]))
        rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        z = relative_pose(anchor, reg.pose)
        cov = rot @ reg.covariance @ rot.T
        return z, 0.5 * (cov + cov.T)

    def _local_map(self, window: list[_Turn], new: int) -> tuple[LocalMap, FloatArray | None]:
        """The map of ``window`` in the frame of its last turn, and the guess of the new
        turn's pose in it (the filter's, when the new turn has a clone)."""
        x = self.nav.x
        anchor = self._clone_pose(x, window[-1].clone)
        placements = [relative_pose(anchor, self._clone_pose(x, t.clone)) for t in window]
        placements[-1] = np.zeros(3)
        guess = None if new < 0 else relative_pose(anchor, self._clone_pose(x, new))
        return LocalMap.build([t.scan for t in window], placements), guess

    def _clone_pose(self, x: FloatArray, clone: int) -> FloatArray:
        k = N_STATE + 3 * self.nav.clone_ids.index(clone)
        out: FloatArray = x[k : k + 3]
        return out

    def _placement_covariance(self, window: list[_Turn], result: Registration) -> FloatArray:
        """``S G P G^T S^T``: what the errors of the map's placements add to ``R``."""
        sens = result.map_sensitivity
        if sens is None or len(window) < 2:
            return np.zeros((3, 3))
        nav = self.nav
        x, P = nav.x, nav.P
        ids = nav.clone_ids
        ia = N_STATE + 3 * ids.index(window[-1].clone)
        anchor = x[ia : ia + 3]
        older = window[:-1]
        G = np.zeros((3 * len(older), x.shape[0]))
        for j, turn in enumerate(older):
            ij = N_STATE + 3 * ids.index(turn.clone)
            Ja, Jb = relative_pose_jacobians(anchor, x[ij : ij + 3])
            G[3 * j : 3 * j + 3, ia : ia + 3] = Ja
            G[3 * j : 3 * j + 3, ij : ij + 3] = Jb
        S = np.concatenate([sens[j] for j in range(len(older))], axis=1)
        SG = S @ G
        out: FloatArray = SG @ P @ SG.T
        return 0.5 * (out + out.T)

    def counts(self) -> dict[str, Any]:
        """What the filter, the assembler and the matcher accepted and rejected."""
        nav = self.nav
        return {
            "filter": {k: vars(v).copy() for k, v in nav.stats.items()},
            "relative_pose_outcomes": dict(self._outcomes),
            "assembler": vars(self.assembler.stats).copy() if self.scan_matching else {},
            "matcher": vars(self.matcher.stats).copy() if self.scan_matching else {},
            "registrations": dict(self._registrations),
            "profiles": {
                "rings": self.profiles.rings_added,
                "rings_unplaced": self.profiles.rings_unplaced,
            },
            "numerical_faults": nav.numerical_faults,
            "head_calibration": self.head_calibration.counts(),
        }


def run_navigation(
    messages: Iterable[object],
    initial_pose: tuple[float, float, float, float],
    *,
    scan_matching: bool = True,
    filter_config: FilterConfig | None = None,
    assembler_config: ScanAssemblerConfig | None = None,
    icp_config: IcpConfig | None = None,
    registration_covariance_scale: float = 1.0,
    sonar_range_noise_m: float = 0.05,
    inconsistency_exponent: float = 0.0,
    profile_matching: bool = True,
    head_mounting_sigma_rad: float | None = None,
) -> NavigationTrack:
    """Run the pipeline (module docstring) from ``initial_pose`` = (x, y, z, yaw), the
    tether's surveyed position and the heading the vehicle is lowered with."""
    navigator = Navigator(
        initial_pose,
        scan_matching=scan_matching,
        filter_config=filter_config,
        assembler_config=assembler_config,
        icp_config=icp_config,
        registration_covariance_scale=registration_covariance_scale,
        sonar_range_noise_m=sonar_range_noise_m,
        inconsistency_exponent=inconsistency_exponent,
        profile_matching=profile_matching,
        head_mounting_sigma_rad=head_mounting_sigma_rad,
    )
    for msg in messages:
        navigator.handle(msg)
    navigator.track.counts = navigator.counts()
    return navigator.track


def turn_scan(scan: Scan, angle_rad: float) -> Scan:
    """``scan`` as the head would have given it with its zero ``angle_rad`` further on:
    the head angles advanced and the points turned about the reference frame's origin
    (exact at the reference beam; a beam taken seconds away, a metre or two off, lands
    within a centimetre for the fraction of a degree a calibration step is)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    pts = scan.points @ np.array([[c, s], [-s, c]])
    return replace(scan, points=pts, head_angles_rad=scan.head_angles_rad + angle_rad)


def _inconsistency(rms_m: float, noise_m: float, exponent: float) -> float:
    """How much to widen a registration's covariance when its residuals exceed the
    sonar's range noise. ``sigma^2 H^-1`` assumes independent residuals; residuals
    larger than the range noise are structure the rigid 2-D model does not explain (a
    25-degree-tall beam slicing rough 3-D walls at another height from another place),
    and such errors are correlated along the wall, so the formula is optimistic. In
    simulated caves the registration error grew with (rms / noise) to about the 4th
    power; in mines, whose walls are vertical, rms is the range noise and nothing
    changes. Off by default: with exponent 4 one simulated cave went from 3.0 % drift
    to 1.2 %, but another from 5.3 % to 11 % and two held-out caves from 1.2 % and 0.3 %
    to 2.3 % and 1.8 % - the wider covariance also lets wrong registrations through the
    gate."""
    if exponent <= 0 or noise_m <= 0 or not np.isfinite(rms_m):
        return 1.0
    return float(max(1.0, rms_m / noise_m) ** exponent)


def _clone(nav: NavigationFilter, stamp_ns: int) -> int:
    """A pose clone at ``stamp_ns`` (-1 when it is older than the filter's history)."""
    start = nav.history_start_ns
    if start is None or stamp_ns < start:
        return -1
    return nav.clone_pose(stamp_ns)


def _record(track: NavigationTrack, nav: NavigationFilter) -> None:
    x = nav.x.reshape(-1)
    P = nav.P
    idx = [X, Y, YAW]
    stamp = nav.stamp_ns
    assert stamp is not None
    track.stamps_ns.append(stamp)
    track.xyz.append(np.array([x[X], x[Y], x[Z]]))
    track.yaw.append(float(x[YAW]))
    track.covariance_xy_yaw.append(P[np.ix_(idx, idx)].copy())


# How well the evaluation knows its start: both estimators begin at the recording's
# first true pose, and the run is scored in the frame that pose defines, so the pose
# error at the start is zero (the figures only keep P positive definite); and a
# recording that starts at rest (the simulator's do, at the tether) starts with the
# filter's velocity, zero, right to within a slow drift. The mission prior
# (FilterConfig.initial: 0.1 m, 0.01 rad, 0.2 m/s) is how well a tether is surveyed
# and a heading known as the vehicle is lowered; in the evaluation nobody has that
# error, and a filter told it had it is pessimistic from the start: 0.01 rad of
# heading alone is a 1-sigma of 1 m across the track for every 100 m from the start.
# Measured over the bench's 7 runs: NEES in bounds 77-96 % with the mission prior;
# every other figure unchanged.
EVALUATION_START = {"position_m": 1e-3, "yaw_rad": 1e-4}
AT_REST_MPS = 0.02  # a recording whose first true speed is below this starts at rest
EVALUATION_START_AT_REST = {"velocity_mps": AT_REST_MPS}


def evaluation_config(
    filter_config: FilterConfig | None = None, *, at_rest: bool = False
) -> FilterConfig:
    """``filter_config`` (default: the pipeline's) started as the evaluation starts it:
    at the true pose, known to :data:`EVALUATION_START` (and, ``at_rest``, at zero
    velocity known to :data:`EVALUATION_START_AT_REST`)."""
    cfg = filter_config or default_filter_config()
    update = {**EVALUATION_START, **(EVALUATION_START_AT_REST if at_rest else {})}
    return cfg.model_copy(update={"initial": cfg.initial.model_copy(update=update)})

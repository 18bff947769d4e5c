"""Pose fixes from the places on the map: where the vehicle is against what it surveyed.

:class:`Localisation` registers a place's survey (a turn of the horizontal sonar) onto
the one stored with the place, from the estimate and from initial guesses moved over a
grid (:data:`DOCK_SHIFTS`) or over the estimate's own uncertainty
(:meth:`Localisation.covariance_shifts`); fixes the pose with a registration
(relocalisation), the fix's covariance floored for what the stored place and the
estimate share; and gives the filter each pose fix, moving the sonar picture's returns
with the estimate. It keeps no state of its own beyond the loop-closure settings: what a
fix changes is the filter's, and the place whose survey last registered is the shared
state's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.stats import chi2

from autonomy.pilot import Arrival
from autonomy.state import FloatArray, MissionState
from minefish.vehicle.geometry import compose, relative_pose, wrap_angle
from navigation.models import YAW, X, Y
from navigation.scan_matching.registration import register_points
from navigation.scan_matching.results import NoRegistration

# Initial guesses for finding the tether with the sonar: the estimate, and moved along
# and across the vehicle's heading and turned (after a long mission the estimate can
# be metres and degrees off; the docking survey is registered once per attempt).
DOCK_SHIFTS = tuple(
    (along, across, dyaw)
    for dyaw in (0.0, -0.2, 0.2)
    for along in (0.0, -1.5, 1.5, -3.0, 3.0, -4.5, 4.5)
    for across in (0.0, -1.5, 1.5, -3.0, 3.0)
)


@dataclass
class LoopClosureConfig:
    gate_quantile: float = 0.999
    place_sigma_m: float = 1.0
    depth_gate_m: float = 3.0
    heading_tolerance_deg: float = 35.0
    max_rms_m: float = 0.25
    min_inliers: float = 0.6
    descriptor_threshold: float = 1.0
    min_support: int = 2  # slide-image matches that make a place expected
    max_rms_supported_m: float = 0.4
    min_inliers_supported: float = 0.45
    fix_floor_m: float = 0.3
    ratio: float = 0.85


class Localisation:
    def __init__(self, state: MissionState, loop: LoopClosureConfig) -> None:
        self._state = state
        self.loop = loop

    def mahalanobis2_xy(
        self,
        node_xy: FloatArray,
        node_cov: FloatArray,
        extra_m: float,
        at_xy: FloatArray | None = None,
    ) -> float:
        """Squared Mahalanobis distance of ``at_xy`` (default the vehicle) from a node."""
        nav = self._state.navigator.nav
        p = nav.pose()
        here = np.array([p.x, p.y]) if at_xy is None else at_xy
        d = here - node_xy
        S = nav.P[np.ix_([X, Y], [X, Y])] + node_cov[:2, :2] + extra_m**2 * np.eye(2)
        return float(d @ np.linalg.solve(S, d))

    def update_pose(self, z: Any, R: FloatArray, anchor: int | None = None) -> object:
        """A pose fix to the filter; when it is taken, the sonar picture's returns move
        with the estimate (:meth:`LocalSonarMap.move`). Returns the filter's outcome."""
        nav = self._state.navigator.nav
        x = nav.x.reshape(-1)
        before = (float(x[X]), float(x[Y]), float(x[YAW]))
        outcome = nav.update_pose(z, R, anchor=anchor)
        if outcome == "accepted":
            x = nav.x.reshape(-1)
            self._state.sonar.move(before, (float(x[X]), float(x[Y]), float(x[YAW])))
        return outcome

    def correction_m2(self, node: int, reg: Any, arrival: Arrival) -> float:
        """Squared Mahalanobis size of the correction a registration onto a place's
        survey makes to where the arrival's survey was taken, against the estimate's
        and the place's position covariance (infinite when the place has no survey)."""
        n = self._state.map.nodes[node]
        if n.scan_pose is None:
            return math.inf
        z = compose(n.scan_pose, reg.pose)
        return self.mahalanobis2_xy(z[:2], n.covariance_xy_yaw, 0.0, arrival.scan_pose[:2])

    def find_place(self, node: int, arrival: Arrival) -> Any:
        """The registration of the arrival's survey onto place ``node``'s that makes it
        that place, or None. From the estimate first; failing that, from initial
        guesses over the 3-sigma region of the estimate's and the place's uncertainty
        together. Accepted only well observed (converged, not degenerate, 60 % inliers,
        rms within the supported loop-closure limit) and with the correction it makes
        inside that uncertainty (the gate of loop closures): a junction alike but a
        tunnel away is not taken for it."""
        cov = self._state.map.nodes[node].covariance_xy_yaw[:2, :2]
        gate = chi2.ppf(self.loop.gate_quantile, 2)

        def accepted(reg: Any) -> bool:
            return not (
                isinstance(reg, NoRegistration)
                or not reg.converged
                or reg.degenerate
                or reg.inlier_fraction < 0.6
                or reg.rms_m > self.loop.max_rms_supported_m
                or self.correction_m2(node, reg, arrival) > gate
            )

        reg = self.register_to(node, arrival)
        if accepted(reg):
            return reg
        wide = DOCK_SHIFTS + self.covariance_shifts(cov)
        reg = self.register_to(node, arrival, wide)
        if accepted(reg):
            self._state.log(
                arrival.stamp_ns,
                "place_found",
                f"place {node} found by a search over the estimate's uncertainty",
                node=node,
            )
            return reg
        return None

    def register_to(
        self,
        node: int,
        arrival: Arrival,
        shifts: tuple[tuple[float, float, float], ...] = ((0.0, 0.0, 0.0),),
    ) -> Any:
        """Register the arrival's survey onto the place's stored one, the initial guess
        from the estimate. If that does not register well (converged, well observed,
        60 % inliers), the guess moved by each of ``shifts`` (along and across the
        vehicle's heading [m], yaw [rad]) is tried too: the best converged registration
        (well observed first, then most inliers; within 5 % of the most, the smallest
        move from the estimate)."""
        n = self._state.map.nodes[node]
        if (
            n.scan_points is None
            or n.scan_pose is None
            or len(n.scan_points) < 20
            or len(arrival.scan_points) < 20
        ):
            return NoRegistration("too_few_points")
        stored_pose, stored_points = n.scan_pose, n.scan_points

        def attempt(move: tuple[float, float, float]) -> Any:
            along, across, dyaw = move
            pose = arrival.scan_pose.copy()
            c, s_ = math.cos(float(pose[2])), math.sin(float(pose[2]))
            pose[0] += along * c - across * s_
            pose[1] += along * s_ + across * c
            pose[2] = wrap_angle(float(pose[2]) + dyaw)
            guess = relative_pose(stored_pose, pose)
            return register_points(arrival.scan_points, stored_points, guess)

        first = attempt((0.0, 0.0, 0.0))
        good = (
            not isinstance(first, NoRegistration)
            and first.converged
            and not first.degenerate
            and first.inlier_fraction >= 0.6
        )
        if good or len(shifts) <= 1:
            return first
        found: list[tuple[Any, float]] = []
        for move in shifts:
            reg = first if move == (0.0, 0.0, 0.0) else attempt(move)
            if not isinstance(reg, NoRegistration) and reg.converged:
                found.append((reg, math.hypot(move[0], move[1]) + 5.0 * abs(move[2])))
        if not found:
            return first
        observed = [f for f in found if not f[0].degenerate] or found
        most = max(f[0].inlier_fraction for f in observed)
        near_best = [f for f in observed if f[0].inlier_fraction >= most - 0.05]
        return min(near_best, key=lambda f: (f[1], f[0].rms_m))[0]

    def relocalise_at(
        self,
        node: int,
        arrival: Arrival,
        shifts: tuple[tuple[float, float, float], ...] = ((0.0, 0.0, 0.0),),
        registration: Any = None,
    ) -> Any:
        """Register the survey onto the place's stored one (or take ``registration``,
        made already) and fix the pose with it; returns the registration (or None when
        it failed)."""
        return self.relocalise_outcome(node, arrival, shifts, registration)[0]

    def relocalise_outcome(
        self,
        node: int,
        arrival: Arrival,
        shifts: tuple[tuple[float, float, float], ...] = ((0.0, 0.0, 0.0),),
        registration: Any = None,
    ) -> tuple[Any, object]:
        """:meth:`relocalise_at`, with what the filter made of the fix beside the
        registration (``"accepted"``, a rejection, or None when nothing registered)."""
        state = self._state
        reg = self.register_to(node, arrival, shifts) if registration is None else registration
        n = state.map.nodes[node]
        if isinstance(reg, NoRegistration) or not reg.converged or reg.inlier_fraction < 0.5:
            state.counts["relocalisations_rejected"] += 1
            return None, None
        assert n.scan_pose is not None
        z = compose(n.scan_pose, reg.pose)
        outcome = self.update_pose(z, self.fix_covariance(n.covariance_xy_yaw, reg.covariance))
        if outcome == "accepted":
            state.registered_at = node
        self.record_fix(arrival.stamp_ns, outcome, f"at place {node}", node=node)
        return reg, outcome

    def record_fix(self, stamp_ns: int, outcome: object, where: str, **data: Any) -> None:
        """Count and log what became of a relocalisation's pose fix."""
        state = self._state
        state.counts[
            "relocalisations" if outcome == "accepted" else "relocalisations_rejected"
        ] += 1
        state.log(stamp_ns, "relocalised", f"{where}: {outcome}", outcome=str(outcome), **data)

    def fix_covariance(self, stored: FloatArray, measured: FloatArray) -> FloatArray:
        """Covariance of a pose fix at a stored place: the place's own (when it was
        stored), the registration's, and a floor for what neither knows - the stored
        pose and the current estimate share the drift accumulated before the place was
        first found, so without the floor repeated fixes would make the filter more
        certain than it is and the next honest fix would fail the gate."""
        floor = np.diag(
            [self.loop.fix_floor_m**2, self.loop.fix_floor_m**2, math.radians(1.0) ** 2]
        )
        out: FloatArray = stored + measured + floor
        return out

    def covariance_shifts(
        self, extra: FloatArray | None = None
    ) -> tuple[tuple[float, float, float], ...]:
        """Initial-guess moves (along, across the heading [m], yaw [rad]) over the
        3-sigma region of the estimate's position (plus ``extra``, 2x2: a stored
        place's own), 1.5 m apart (at most 15 m out), beyond what :data:`DOCK_SHIFTS`
        already covers; empty when that grid covers it all."""
        nav = self._state.navigator.nav
        yaw = float(nav.x.reshape(-1)[YAW])
        P = nav.P[np.ix_([X, Y], [X, Y])]
        if extra is not None:
            P = P + extra
        along = np.array([math.cos(yaw), math.sin(yaw)])
        across = np.array([-math.sin(yaw), math.cos(yaw)])
        ext_along = min(15.0, 3.0 * math.sqrt(max(float(along @ P @ along), 0.0)))
        ext_across = min(15.0, 3.0 * math.sqrt(max(float(across @ P @ across), 0.0)))
        if ext_along <= 4.5 and ext_across <= 3.0:
            return ()
        step = 1.5
        alongs = step * np.arange(-math.ceil(ext_along / step), math.ceil(ext_along / step) + 1)
        acrosses = step * np.arange(-math.ceil(ext_across / step), math.ceil(ext_across / step) + 1)
        done = set(DOCK_SHIFTS)
        out = [
            (float(a), float(c), dyaw)
            for dyaw in (0.0, -0.2, 0.2)
            for a in alongs
            for c in acrosses
            if (float(a), float(c), dyaw) not in done
        ]
        return tuple(out)

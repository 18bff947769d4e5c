"""Docking: finding the tether with the sonar and settling on it.

:class:`Docking` is a state machine over attempts: a survey (registered onto the one
taken at the tether before undocking, over a grid of initial guesses and then the
estimate's own uncertainty; failing, on along the tunnel and survey again), then an
approach servoed to the tether point the registration placed, done when the vehicle has
settled there for 3 s; an attempt that runs past its deadline starts again. It holds
the phase, the docking target, the attempts, the deadline, when settling began and
whether the vehicle docked.
"""

from __future__ import annotations

import math

import numpy as np

from autonomy.control import GoTo, Hold
from autonomy.localisation import DOCK_SHIFTS, Localisation
from autonomy.sensing import Sensing
from autonomy.state import NS, FloatArray, MissionState, Status
from minefish.vehicle.geometry import compose, relative_pose
from navigation.models import YAW, U, V, W, X, Y, Z

CONFIRM_M = 0.5
"""Two docking surveys the filter refused are believed when they place the tether this
close together ..."""
CONFIRM_APART_M = 1.0
"""... from spots at least this far apart (the same view twice confirms nothing)."""


class Docking:
    def __init__(
        self,
        state: MissionState,
        sensing: Sensing,
        localisation: Localisation,
        target: tuple[float, float],
    ) -> None:
        self._state = state
        self._sensing = sensing
        self._localisation = localisation
        self.phase = "idle"
        """``"idle"``, ``"survey"`` (finding the tether) or ``"approach"``."""
        self._target = target
        self._attempts = 0
        self._deadline = 0
        self._settle_from: int | None = None
        self._unconfirmed: tuple[FloatArray, FloatArray] | None = None
        """Where a survey the filter refused placed the tether, and where it was taken."""
        self.docked = False

    def begin(self) -> None:
        state = self._state
        self.phase = "survey"
        self._attempts += 1
        state.pilot.survey_here(state.stamp_ns)
        self._deadline = state.stamp_ns + 180 * NS

    def find(self, max_attempts: int) -> Status:
        """The survey phase: SUCCESS once the tether is found with the sonar (the phase
        is then ``"approach"``), FAILURE when the attempts are used up."""
        state = self._state
        pilot = state.pilot
        loc = self._localisation
        tether = state.map.tether()
        if tether is None:
            return Status.FAILURE
        t = state.map.nodes[tether]
        nav = state.navigator.nav
        x = nav.x.reshape(-1)
        if self.phase == "survey":
            if pilot.state == "surveying":
                pilot.axis = float(x[YAW])
            state.goal = pilot.tick(self._sensing.sense())
            arrival = pilot.arrival
            if arrival is None:
                return Status.RUNNING
            pilot.arrival = None
            reg, outcome = loc.relocalise_outcome(tether, arrival, DOCK_SHIFTS)
            if reg is None:
                # the estimate may be further off than the fixed grid reaches (after a
                # long mission, metres across a tunnel the vehicle is truly in): search
                # the estimate's own 3-sigma region before giving the attempt up
                wide = loc.covariance_shifts()
                if wide:
                    reg, outcome = loc.relocalise_outcome(tether, arrival, wide)
            x = nav.x.reshape(-1)  # after the fix, when the filter took it
            here = np.array([float(x[X]), float(x[Y]), float(x[YAW])])
            placed = None
            if reg is not None and t.scan_pose is not None:
                # The tether point found with the sonar: the survey registered onto the
                # turn taken at the tether before undocking puts the tether at -R'(t) in
                # the vehicle's frame.
                placed = compose(here, relative_pose(reg.pose, np.zeros(3)))[:2]
            reason = "the tether was not found with the sonar"
            if placed is not None and outcome != "accepted":
                # A registration the filter refuses (the fix lies outside the estimate's
                # own 3-sigma) is a survey that looks like the tether's from a place the
                # vehicle cannot be - or an estimate gone wrong. One such match is not
                # the tether: docking on it has declared a vehicle home metres from its
                # tether. It is believed only when a survey from another spot places the
                # tether at the same point.
                seen = self._unconfirmed
                if (
                    seen is not None
                    and math.dist(seen[0], placed) <= CONFIRM_M
                    and math.dist(seen[1], here[:2]) >= CONFIRM_APART_M
                ):
                    state.log(
                        state.stamp_ns,
                        "dock_confirmed",
                        "two surveys place the tether at the same point against the estimate",
                        apart_m=round(math.dist(seen[1], here[:2]), 2),
                    )
                else:
                    self._unconfirmed = (placed, here[:2].copy())
                    reg = None
                    reason = (
                        f"the sonar's match of the tether disagrees with the estimate ({outcome})"
                    )
            if reg is None:
                # the sonar does not see the tether's surroundings here: this is not the
                # tether (or not yet); survey again, then give up
                state.log(state.stamp_ns, "dock_failed", reason)
                if self._attempts >= max_attempts:
                    return Status.FAILURE
                self._attempts += 1
                # The estimate may be metres off: go on along the tunnel the way it came
                # in (toward the tether, which hangs where the tunnel ends; the map's
                # tether position is no better than the estimate that failed) and survey
                # where the pilot stops, close enough for the sonar to find it.
                pilot.take(float(x[YAW]), here[:2].copy(), quiet_m=0.0)
                return Status.RUNNING
            # The approach is servoed to the tether point as the estimate placed it when
            # the survey was taken (good to centimetres over the few metres left), so a
            # map position a little off does not move the docking point.
            self._target = (float(t.xyz[0]), float(t.xyz[1]))
            if placed is not None:
                self._target = (float(placed[0]), float(placed[1]))
            state.log(
                state.stamp_ns,
                "dock_target",
                f"tether at ({self._target[0]:.2f}, {self._target[1]:.2f})"
                + (" from the sonar" if reg is not None else " from the map (no registration)"),
                registered=reg is not None,
                rms_m=float(reg.rms_m) if reg is not None else None,
            )
            self.phase = "approach"
            self._settle_from = None
            self._sensing.hold_depth(-float(t.xyz[2]))
        return Status.SUCCESS if self.phase == "approach" else Status.RUNNING

    def settle(self, tolerance_m: float, max_attempts: int) -> Status:
        """The approach phase: servo to the tether point and settle there (SUCCESS,
        docked); past the attempt's deadline a new attempt begins (the phase is then
        ``"survey"`` again), FAILURE when the attempts are used up."""
        state = self._state
        tether = state.map.tether()
        if tether is None:
            return Status.FAILURE
        t = state.map.nodes[tether]
        nav = state.navigator.nav
        if self.phase == "approach":
            tx, ty = self._target
            state.goal = GoTo(tx, ty, 0.15, None)
            x = nav.x.reshape(-1)
            d = math.hypot(float(x[X]) - tx, float(x[Y]) - ty)
            dz = abs(float(x[Z]) - float(t.xyz[2]))
            # at rest in all three axes: a vehicle still rising to the tether's depth
            # has not settled on it however still it holds across
            speed = math.sqrt(float(x[U]) ** 2 + float(x[V]) ** 2 + float(x[W]) ** 2)
            if d < 0.5 * tolerance_m and dz < 0.5 * tolerance_m and speed < 0.05:
                if self._settle_from is None:
                    self._settle_from = state.stamp_ns
                elif state.stamp_ns - self._settle_from > 3 * NS:
                    self.docked = True
                    state.goal = Hold()
                    state.log(
                        state.stamp_ns,
                        "docked",
                        f"at the tether (estimated {d:.2f} m across, {dz:.2f} m in depth)",
                    )
                    return Status.SUCCESS
            else:
                self._settle_from = None
            if state.stamp_ns > self._deadline:
                if self._attempts >= max_attempts:
                    state.log(state.stamp_ns, "dock_failed", "docking attempts exhausted")
                    return Status.FAILURE
                self.begin()
            return Status.RUNNING
        return Status.RUNNING

    def abort(self) -> None:
        """A docking pre-empted: no phase left half done, no depth held for it."""
        if self.phase != "idle":
            self.phase = "idle"
            self._settle_from = None
            self._sensing.hold_depth(None)
        # a refused match placed in the estimate of an earlier docking confirms nothing
        # for the next one: the estimate has moved since
        self._unconfirmed = None

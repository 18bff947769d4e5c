"""The horizontal sonar head's yaw on its mount, calibrated in the water.

A mechanically scanned head reports its angle from its own zero, and that zero sits on
the hull's axis only to within the bracket's tolerance (about a degree for a head bolted
on by hand). Two registrations of the same turn see that angle differently:

* a turn registered onto earlier turns of the same head (planar) is turned by the angle
  on both sides, so the relative yaw it measures is untouched (its translation is turned
  by it, which a straight tunnel cannot show apart from the vehicle's sideslip in a
  current);
* a turn registered in 3-D onto the profiling sonar's swept surface is fitted onto the
  other head's geometry, which the angle does not turn, so its yaw comes out turned by
  the whole angle; applied as a relative pose from the odometry trail's anchor, every such
  registration walks the heading by it.

So the difference of the two relative yaws of one pair of clones is the angle (what is
left of it after the correction already applied), plus the fits' noise and the trail's
drift between the profiles the turn fell on and the anchor. :class:`HeadYawCalibration`
collects that difference on turns where both registrations are had and the planar one was
accepted, and takes the median of the absolute estimates (correction in use plus the
difference): a constant, so the median is robust to the fits that went wrong and to the
zero-mean drift. Until enough pairs are in, the correction stays at zero; it is never
moved beyond three times the mounting tolerance. The navigator turns every beam's reported
angle by the correction before the turn is assembled, so both kinds of registration see a
head on the hull's axis. Nothing here reads the simulator: the angle comes from the two
sonars' own data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

MIN_PAIRS = 20
"""Pairs before the correction is applied (at a turn every 6 s, two minutes of tunnel
both registrations work in)."""

KEEP_PAIRS = 40
"""The median is taken over the latest this many pairs: the first minutes' pairs, made
while the filter's gyro bias was still settling, are twice as far off as later ones,
and a correction that overshot must be able to come back."""

GAIN = 0.5
"""Each pair proposes the correction in use plus this fraction of its difference: the
difference answers a change of the correction by about one to one and a half times it
(the filter's own velocity learns the crab a turned head gave the planar translations,
and the trail the profiles were placed on carries that too), so a full step overshoots."""

DENSE_PAIRS = 60
"""Every turn where both registrations can be had is used until this many pairs are in;
after that every ``SPARSE_EVERY``-th one (each costs one extra 3-D fit)."""

SPARSE_EVERY = 2

PAIR_GATE_RAD = math.radians(3.0)
"""A difference larger than this is a failed fit, not the mount (three times the largest
tolerance a head is specified to)."""


@dataclass
class HeadYawCalibration:
    """The median estimate of the head's mounting yaw from pairs of registrations."""

    limit_rad: float
    """The correction is clipped to +-this (three times the description's tolerance)."""
    estimate_rad: float = 0.0
    pairs: int = 0
    rejected: int = 0
    _samples: list[float] = field(default_factory=list)
    _offered: int = 0

    def wants_pair(self) -> bool:
        """Whether to spend a 3-D fit on this turn (its planar registration fits)."""
        if self.limit_rad <= 0.0:
            return False
        self._offered += 1
        return self.pairs < DENSE_PAIRS or self._offered % SPARSE_EVERY == 0

    def add_pair(self, profile_yaw_rad: float, planar_yaw_rad: float) -> float:
        """One turn's relative yaw to the same anchor from the 3-D fit and from the
        accepted planar fit, both made with the correction in use; returns how far the
        correction moved."""
        d = math.remainder(profile_yaw_rad - planar_yaw_rad, 2.0 * math.pi)
        if not math.isfinite(d) or abs(d) > PAIR_GATE_RAD:
            self.rejected += 1
            return 0.0
        before = self.estimate_rad
        self.pairs += 1
        self._samples.append(self.estimate_rad + GAIN * d)
        if len(self._samples) > KEEP_PAIRS:
            del self._samples[0]
        if self.pairs >= MIN_PAIRS:
            s = sorted(self._samples)
            n = len(s)
            med = s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])
            self.estimate_rad = max(-self.limit_rad, min(self.limit_rad, med))
        return self.estimate_rad - before

    def counts(self) -> dict[str, float | int]:
        return {
            "pairs": self.pairs,
            "rejected": self.rejected,
            "estimate_deg": math.degrees(self.estimate_rad),
        }

"""The slide image: tunnel axis (eq. 3), stability, binning by radius and roll, mirror rule.

Pipeline for one descriptor, over the scans of the last ``axis_window_m`` of travel:

1. each scan's weighted centre (eq. 1-2) and its points resampled from that centre;
2. the tunnel axis, first principal component of the centres (eq. 3), with the
   eigenvalues kept; ``lambda0 < min_stability_ratio * lambda1`` marks it unstable;
3. the points of the last ``descriptor_window_m`` binned by distance from the axis
   and roll angle around it, roll measured from "up" (the component of the gravity
   reference perpendicular to the axis);
4. the histogram scaled so its largest bin is 255 and stored as uint8.

Sign rule. The principal axis has no sign of its own; it is made to point in the
direction of travel (from the oldest scan centre of the window towards the newest).
A tunnel driven the other way therefore gives the *mirror* of the descriptor: the
axis flips, roll angles change sign (roll bins reversed) and the along-axis bins
come in reverse order. :meth:`SlideImage.mirrored` applies exactly that, and the
library compares every query in both orientations, so return-to-tether, which drives
every tunnel backwards, still recognises it and learns that it is going the other way.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from perception.config import SlideImageConfig
from perception.errors import PerceptionInputError
from perception.scan import (
    UP_WORLD,
    FloatArray,
    RadialScan,
    resample_from_centre,
    scan_plane_normal,
    weighted_scan_centre,
)

U8Array = NDArray[np.uint8]


@dataclass(frozen=True)
class ProcessedScan:
    """A scan reduced to what descriptors need: its centre and its (resampled) points."""

    stamp_ns: int
    path_m: float
    centre_world: FloatArray
    points_world: FloatArray


@dataclass(frozen=True)
class NoDescriptor:
    """Explicit 'no descriptor here', with the reason (one of :data:`NO_DESCRIPTOR_REASONS`)."""

    reason: str
    detail: str = ""


NO_DESCRIPTOR_REASONS = (
    "too_few_scans",  # fewer than 3 usable scans in the axis window
    "zero_spread",  # scan centres (nearly) coincide: no axis
    "axis_vertical",  # axis too steep for gravity to give a roll reference
    "window_gap",  # the descriptor window is not covered by scans
    "no_points",  # no wall point fell inside the bins
    "folded",  # the descriptor window turns back on itself (the vehicle turned round)
)


@dataclass(frozen=True)
class SlideImage:
    """One slide-image descriptor and what it was computed from.

    ``bins`` has shape (radial, roll, along), uint8, largest bin 255. Roll bin ``k``
    covers roll angles ``[k, k+1) * 2 pi / roll_bins`` measured from up, turning
    right-handed about ``axis_world``. ``centre_world``, ``depth_m`` and ``path_m``
    locate the centre of the binned stretch of tunnel.
    """

    bins: U8Array
    eigenvalues: FloatArray
    axis_world: FloatArray
    centre_world: FloatArray
    depth_m: float
    path_m: float
    stamp_ns: int
    stable: bool
    n_scans: int
    n_points: int
    points_outside: int

    @property
    def stability_ratio(self) -> float:
        """lambda0 / lambda1 (infinite for centres on an exact line)."""
        l0, l1 = float(self.eigenvalues[0]), float(self.eigenvalues[1])
        return math.inf if l1 <= 0.0 else l0 / l1

    @property
    def flat(self) -> U8Array:
        """The bins as one vector, the form the metrics and the library use."""
        return self.bins.reshape(-1)

    def mirrored(self) -> SlideImage:
        """The descriptor the same tunnel gives when driven the other way."""
        return replace(
            self,
            bins=mirror_bins(self.bins),
            axis_world=-self.axis_world,
        )


def mirror_bins(bins: U8Array) -> U8Array:
    """Mirror (radial, roll, along) bins: roll reversed, along-axis reversed.

    Works on a stack too: any leading dimensions are kept, the last three are
    (radial, roll, along).
    """
    out: U8Array = np.ascontiguousarray(bins[..., ::-1, ::-1])
    return out


def mirror_flat(flat: U8Array, shape: tuple[int, int, int]) -> U8Array:
    """Mirror flattened descriptors (one row each) of the given bins shape."""
    rows = np.asarray(flat).reshape((-1, *shape))
    out: U8Array = mirror_bins(rows).reshape(np.asarray(flat).shape)
    return out


def process_scan(scan: RadialScan, config: SlideImageConfig) -> ProcessedScan | None:
    """Centre and resample one scan; None when it has too few valid returns."""
    pts = scan.points_world
    if pts.shape[0] < config.min_points_per_scan:
        return None
    centre = weighted_scan_centre(pts, scan.origin_world)
    if centre is None:
        return None
    if config.resample:
        normal = scan_plane_normal(scan, centre)
        if normal is None:
            return None
        pts = resample_from_centre(
            pts,
            centre,
            normal,
            config.resample_points,
            math.radians(config.resample_max_gap_deg),
        )
    return ProcessedScan(scan.stamp_ns, scan.path_m, centre, pts)


def tunnel_axis(centres: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Principal axes of scan centres (eq. 3): eigenvalues descending, vectors as columns."""
    mean = centres.mean(axis=0)
    d = centres - mean
    cov = (d.T @ d) / centres.shape[0]
    vals, vecs = np.linalg.eigh(cov)
    order = np.argsort(vals)[::-1]
    vals = np.clip(vals[order], 0.0, None)
    return vals, vecs[:, order]


def roll_frame(axis: FloatArray, up_world: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(e_up, e_side): up perpendicular to the axis, and axis x e_up."""
    up_perp = up_world - float(up_world @ axis) * axis
    e_up = up_perp / np.linalg.norm(up_perp)
    e_side = np.cross(axis, e_up)
    return e_up, e_side


def slide_image_from_processed(
    scans: Sequence[ProcessedScan],
    config: SlideImageConfig,
    up_world: ArrayLike = UP_WORLD,
) -> SlideImage | NoDescriptor:
    """The slide image of the newest window of processed scans (oldest first)."""
    if len(scans) < 3:
        return NoDescriptor("too_few_scans", f"{len(scans)} usable scans")
    up = np.asarray(up_world, dtype=np.float64)
    up = up / np.linalg.norm(up)
    s_end = scans[-1].path_m
    axis_scans = [s for s in scans if s.path_m >= s_end - config.axis_window_m]
    if len(axis_scans) < 3:
        return NoDescriptor("too_few_scans", f"{len(axis_scans)} usable scans in the axis window")
    centres = np.stack([s.centre_world for s in axis_scans])
    eigenvalues, vectors = tunnel_axis(centres)
    scale = float(np.max(np.abs(centres - centres.mean(axis=0))))
    if eigenvalues[0] <= (1e-9 * max(scale, 1.0)) ** 2:
        return NoDescriptor("zero_spread", "scan centres coincide")
    axis = vectors[:, 0]
    # Sign rule: point the axis the way the vehicle travelled through the window.
    half = len(axis_scans) // 2
    travel = centres[half:].mean(axis=0) - centres[:half].mean(axis=0)
    if float(axis @ travel) < 0.0:
        axis = -axis
    stable = bool(eigenvalues[0] >= config.min_stability_ratio * eigenvalues[1])

    tilt_deg = math.degrees(math.asin(min(1.0, abs(float(axis @ up)))))
    if tilt_deg > config.max_axis_tilt_deg:
        return NoDescriptor("axis_vertical", f"axis {tilt_deg:.1f} deg from horizontal")

    desc_scans = [s for s in axis_scans if s.path_m >= s_end - config.descriptor_window_m]
    if len(desc_scans) < 3:
        return NoDescriptor("window_gap", f"{len(desc_scans)} scans in the descriptor window")
    span = desc_scans[-1].path_m - desc_scans[0].path_m
    if span < 0.5 * config.descriptor_window_m and s_end - scans[0].path_m >= (
        config.descriptor_window_m
    ):
        return NoDescriptor("window_gap", f"scans cover {span:.2f} m of the descriptor window")

    chord = float(np.linalg.norm(desc_scans[-1].centre_world - desc_scans[0].centre_world))
    if span > 0.25 * config.descriptor_window_m and chord < config.min_window_straightness * span:
        # Turned round inside the window (a dead end): the same walls twice, and the
        # mean of the scan centres near the turn, not in the stretch's middle; such an
        # image matched against one of a straight pass places the vehicle metres out.
        return NoDescriptor(
            "folded", f"{chord:.2f} m between the window's ends over {span:.2f} m of travel"
        )
    centre = np.mean([s.centre_world for s in desc_scans], axis=0)
    points = np.concatenate([s.points_world for s in desc_scans], axis=0)
    bins, inside = bin_points(points, centre, axis, up, config)
    if inside == 0:
        return NoDescriptor("no_points", "no wall point within max_radius_m of the axis")
    return SlideImage(
        bins=bins,
        eigenvalues=eigenvalues,
        axis_world=axis,
        centre_world=centre,
        depth_m=-float(centre[2]),
        path_m=float(np.mean([s.path_m for s in desc_scans])),
        stamp_ns=scans[-1].stamp_ns,
        stable=stable,
        n_scans=len(desc_scans),
        n_points=inside,
        points_outside=int(points.shape[0] - inside),
    )


def bin_points(
    points: FloatArray,
    centre: FloatArray,
    axis: FloatArray,
    up_world: FloatArray,
    config: SlideImageConfig,
) -> tuple[U8Array, int]:
    """Histogram points by (radius, roll, along) about the axis line through ``centre``.

    Returns the uint8 bins (largest bin scaled to 255, rounded) and how many points
    fell inside the radial range. Along-axis positions beyond half the descriptor
    window either side of the centre go to the end bins.
    """
    e_up, e_side = roll_frame(axis, up_world)
    rel = points - centre
    along = rel @ axis
    radial_vec = rel - np.outer(along, axis)
    radius = np.linalg.norm(radial_vec, axis=1)
    roll = np.mod(np.arctan2(radial_vec @ e_side, radial_vec @ e_up), 2.0 * np.pi)

    inside = radius < config.max_radius_m
    r_idx = (radius[inside] / config.max_radius_m * config.radial_bins).astype(np.int64)
    r_idx = np.clip(r_idx, 0, config.radial_bins - 1)
    q_idx = (roll[inside] / (2.0 * np.pi) * config.roll_bins).astype(np.int64)
    q_idx = np.clip(q_idx, 0, config.roll_bins - 1)
    half = 0.5 * config.descriptor_window_m
    a_idx = np.floor((along[inside] + half) / (2.0 * half) * config.along_bins).astype(np.int64)
    a_idx = np.clip(a_idx, 0, config.along_bins - 1)

    flat_idx = (r_idx * config.roll_bins + q_idx) * config.along_bins + a_idx
    counts = np.bincount(
        flat_idx, minlength=config.radial_bins * config.roll_bins * config.along_bins
    )
    n_inside = int(np.count_nonzero(inside))
    peak = counts.max() if counts.size else 0
    if peak == 0:
        return np.zeros(config.shape, dtype=np.uint8), 0
    scaled = np.rint(counts * (255.0 / peak)).astype(np.uint8)
    return scaled.reshape(config.shape), n_inside


def compute_slide_image(
    scans: Sequence[RadialScan],
    config: SlideImageConfig | None = None,
    up_world: ArrayLike = UP_WORLD,
) -> SlideImage | NoDescriptor:
    """The slide image ending at the last of ``scans`` (ordered by ``path_m``).

    Scans with too few valid returns are skipped; a descriptor is still made if at
    least three usable scans remain. Out-of-order scans are a caller error.
    """
    cfg = config or SlideImageConfig()
    paths = [s.path_m for s in scans]
    if any(b < a for a, b in itertools.pairwise(paths)):
        raise PerceptionInputError("scans must be ordered by path_m", field="scans")
    processed = [p for p in (process_scan(s, cfg) for s in scans) if p is not None]
    return slide_image_from_processed(processed, cfg, up_world)

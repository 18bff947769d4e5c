"""Slide images on synthetic tunnels with known answers (paper §IV)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from analytic_world import AnalyticWorld, Boulder, CrossSection, Tube
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from tunnels import DEPTH_Z, descriptor, no_descriptor, scans_along, straight, window_ending_at

from perception.config import SlideImageConfig
from perception.errors import PerceptionInputError
from perception.metrics import reference_distance
from perception.scan import RadialScan
from perception.slide_image import (
    NO_DESCRIPTOR_REASONS,
    SlideImage,
    compute_slide_image,
    mirror_bins,
)

ELLIPSE = CrossSection("ellipse", 5.0, 3.0)
ARCH = CrossSection("arch", 4.0, 3.6, spring_height_m=2.0)


def test_straight_circular_tunnel_has_flat_roll_and_one_radial_peak() -> None:
    radius = 2.2  # the middle of radial bin 5 of 20 over 8 m
    world = straight(CrossSection("ellipse", 2 * radius, 2 * radius))
    scans = scans_along(world, [(1, 0.5, DEPTH_Z - 0.4), (39, 0.5, DEPTH_Z - 0.4)], n_beams=360)
    d = descriptor(window_ending_at(scans, 20.0))
    radial = d.bins[:, :, 0].astype(float).sum(axis=1)
    assert np.argmax(radial) == int(radius / 8.0 * 20)
    assert radial[np.argmax(radial)] > 0.97 * radial.sum()
    roll = d.bins[int(radius / 8.0 * 20), :, 0].astype(float)
    assert roll.min() > 0.9 * roll.max()  # flat around the whole circumference
    assert d.stable
    assert d.stability_ratio > 1e4
    assert abs(d.depth_m - (-DEPTH_Z)) < 0.05
    assert np.allclose(np.abs(d.axis_world), [1, 0, 0], atol=1e-6)


@pytest.mark.parametrize("section", [ELLIPSE, ARCH], ids=["ellipse", "arch"])
@pytest.mark.parametrize(
    ("yaw", "translation"),
    [(1.1, (12.0, -7.0, 0.0)), (-2.5, (-30.0, 4.0, 0.0)), (math.pi, (5.0, 5.0, 0.0))],
)
def test_descriptor_is_invariant_to_yaw_and_horizontal_translation(
    section: CrossSection, yaw: float, translation: tuple[float, float, float]
) -> None:
    path = [(1, 0.3, DEPTH_Z + 0.2), (39, 0.3, DEPTH_Z + 0.2)]
    base = descriptor(window_ending_at(scans_along(straight(section, rough_seed=3), path), 20.0))
    moved_world = straight(section, rough_seed=3, yaw_rad=yaw, translation=translation)
    moved = descriptor(window_ending_at(scans_along(moved_world, path), 20.0))
    assert np.abs(moved.bins.astype(int) - base.bins.astype(int)).max() <= 1
    assert reference_distance("kl", moved.flat, base.flat) < 1e-3
    assert moved.depth_m == pytest.approx(base.depth_m, abs=1e-6)
    # ...while another stretch of the same tunnel is clearly different.
    other = descriptor(window_ending_at(scans_along(straight(section, rough_seed=3), path), 30.0))
    assert reference_distance("kl", other.flat, base.flat) > 0.2


@pytest.mark.parametrize("section", [ELLIPSE, ARCH], ids=["ellipse", "arch"])
def test_resampling_reduces_the_effect_of_the_vehicle_being_off_centre(
    section: CrossSection,
) -> None:
    world = straight(section, rough_seed=3)
    centred = [(1, 0, DEPTH_Z), (39, 0, DEPTH_Z)]
    offset = [(1, 0.8, DEPTH_Z), (39, 0.8, DEPTH_Z)]
    gaps = {}
    for resample in (True, False):
        cfg = SlideImageConfig(resample=resample)
        a = descriptor(window_ending_at(scans_along(world, centred), 20.0), cfg)
        b = descriptor(window_ending_at(scans_along(world, offset), 20.0), cfg)
        gaps[resample] = reference_distance("kl", a.flat, b.flat)
    assert gaps[True] < 0.6 * gaps[False]


@pytest.mark.parametrize("k", [1, 3, 7])
def test_rolling_the_gravity_reference_shifts_the_roll_bins(k: int) -> None:
    world = straight(ELLIPSE, rough_seed=5)
    scans = window_ending_at(scans_along(world, [(1, 0.2, DEPTH_Z), (39, 0.2, DEPTH_Z)]), 20.0)
    base = descriptor(scans)
    # Rotate "up" right-handedly about the tunnel axis (+x) by k roll bins.
    angle = k * 2 * math.pi / 20
    up = (0.0, -math.sin(angle), math.cos(angle))
    rolled = descriptor(scans, up_world=up)
    # A point at roll theta now reads theta - angle: bins move k places down.
    expected = np.roll(base.bins, -k, axis=1)
    assert np.abs(rolled.bins.astype(int) - expected.astype(int)).max() <= 1
    assert np.abs(rolled.bins.astype(int) - base.bins.astype(int)).max() > 20


def _asymmetric_tunnel() -> AnalyticWorld:
    boulders = [Boulder((14.0, 2.0, DEPTH_Z + 0.3), 0.9), Boulder((18.0, -1.2, DEPTH_Z + 1.5), 0.7)]
    return straight(ELLIPSE, rough_seed=11, boulders=boulders)


@pytest.mark.parametrize("shape", [(20, 20, 1), (20, 20, 5)])
def test_reversed_traversal_gives_the_mirrored_descriptor(shape: tuple[int, int, int]) -> None:
    cfg = SlideImageConfig(radial_bins=shape[0], roll_bins=shape[1], along_bins=shape[2])
    world = _asymmetric_tunnel()
    fwd_scans = scans_along(world, [(1, 0.3, DEPTH_Z), (39, 0.3, DEPTH_Z)])
    back_scans = scans_along(world, [(39, -0.2, DEPTH_Z + 0.1), (1, -0.2, DEPTH_Z + 0.1)])
    # Forward, the 5 m ending at x=19 covers x in [14, 19]; backward, the 5 m ending at x=14.
    fwd = descriptor(window_ending_at(fwd_scans, 18.0), cfg)
    back = descriptor(window_ending_at(back_scans, 25.0), cfg)
    assert np.linalg.norm(fwd.centre_world - back.centre_world) < 0.3
    assert float(fwd.axis_world @ back.axis_world) < -0.99  # the axis follows travel
    as_is = reference_distance("kl", fwd.flat, back.flat)
    mirrored = reference_distance("kl", fwd.flat, back.mirrored().flat)
    assert mirrored < 0.3 * as_is
    # ...and the mirrored return is closer than the same direction 3 m further on.
    further = descriptor(window_ending_at(fwd_scans, 21.0), cfg)
    assert mirrored < reference_distance("kl", fwd.flat, further.flat)


def test_mirror_reverses_roll_and_along_bins_and_is_an_involution() -> None:
    bins = np.arange(3 * 4 * 2, dtype=np.uint8).reshape(3, 4, 2)
    m = mirror_bins(bins)
    assert m[1, 0, 0] == bins[1, 3, 1]
    assert m[2, 1, 1] == bins[2, 2, 0]
    assert np.array_equal(mirror_bins(m), bins)


def _bend_world() -> AnalyticWorld:
    sec = CrossSection("ellipse", 4.0, 4.0)
    return AnalyticWorld(
        [
            Tube((0.0, 0.0, DEPTH_Z), (22.0, 0.0, DEPTH_Z), sec),
            Tube((20.0, -2.0, DEPTH_Z), (20.0, 20.0, DEPTH_Z), sec),
        ]
    )


def test_a_bend_gives_a_low_eigenvalue_ratio() -> None:
    scans = scans_along(_bend_world(), [(1, 0, DEPTH_Z), (20, 0, DEPTH_Z), (20, 18, DEPTH_Z)])
    at_bend = descriptor(window_ending_at(scans, 24.0))
    assert at_bend.stability_ratio < 40
    assert not at_bend.stable
    in_leg = descriptor(window_ending_at(scans, 16.0))
    assert in_leg.stability_ratio > 1e3
    assert in_leg.stable


def test_a_junction_gives_a_low_eigenvalue_ratio() -> None:
    sec = CrossSection("ellipse", 4.0, 4.0)
    world = AnalyticWorld(
        [
            Tube((0.0, 0.0, DEPTH_Z), (40.0, 0.0, DEPTH_Z), sec),
            Tube((20.0, 0.0, DEPTH_Z), (20.0, 25.0, DEPTH_Z), CrossSection("ellipse", 5.0, 4.0)),
        ]
    )
    scans = scans_along(world, [(1, 0, DEPTH_Z), (39, 0, DEPTH_Z)])
    through = descriptor(window_ending_at(scans, 22.0))
    assert through.stability_ratio < 40
    assert not through.stable
    far = descriptor(window_ending_at(scans, 15.0))
    assert far.stable


def test_every_bin_is_finite_uint8_and_the_peak_is_255() -> None:
    scans = scans_along(_asymmetric_tunnel(), [(1, 0, DEPTH_Z), (39, 0, DEPTH_Z)], noise_m=0.05)
    d = descriptor(window_ending_at(scans, 20.0))
    assert d.bins.dtype == np.uint8
    assert d.bins.shape == (20, 20, 1)
    assert d.bins.max() == 255
    assert np.all(np.isfinite(d.eigenvalues))
    assert np.all(np.diff(d.eigenvalues) <= 0)


# --- bad input ---------------------------------------------------------------------


def _scan(path_m: float, points: np.ndarray, origin=(0.0, 0.0, DEPTH_Z)) -> RadialScan:
    return RadialScan(
        stamp_ns=int(path_m * 1e9),
        path_m=path_m,
        origin_world=np.asarray(origin, dtype=float),
        points_world=points,
    )


def test_empty_scans_give_no_descriptor() -> None:
    scans = [_scan(float(i), np.empty((0, 3))) for i in range(12)]
    assert no_descriptor(scans).reason == "too_few_scans"
    assert no_descriptor([]).reason == "too_few_scans"


def test_nan_and_infinite_ranges_are_dropped_and_counted() -> None:
    world = straight(ELLIPSE)
    scans = scans_along(world, [(1, 0, DEPTH_Z), (30, 0, DEPTH_Z)])
    window = window_ending_at(scans, 20.0)
    spoiled = []
    for i, s in enumerate(window):
        pts = s.points_world.copy()
        pts[::7] = np.nan
        pts[1::11] = np.inf
        if i % 5 == 0:
            pts[:] = np.nan  # a scan with nothing valid at all
        spoiled.append(_scan(s.path_m, pts, s.origin_world))
    assert all(s.rejected_returns > 0 for s in spoiled)
    d = descriptor(spoiled)
    assert np.all(np.isfinite(d.centre_world))
    clean = descriptor(window)
    assert reference_distance("kl", d.flat, clean.flat) < 0.1


def test_nan_ranges_from_the_sonar_are_rejected_and_counted() -> None:
    ranges = np.array([1.0, np.nan, np.inf, -1.0, 0.0, 25.0, 2.0])
    angles = np.linspace(0, 2 * np.pi, ranges.size, endpoint=False)
    scan = RadialScan.from_polar(
        stamp_ns=0,
        path_m=0.0,
        origin_world=(0, 0, 0),
        R_world_sensor=np.eye(3),
        beam_angles_rad=angles,
        ranges_m=ranges,
        max_range_m=20.0,
    )
    assert scan.points_world.shape == (2, 3)
    assert scan.rejected_returns == 5
    # beam angle 0 points up in the sonar frame
    assert np.allclose(scan.points_world[0], [0, 0, 1.0])


def test_fewer_than_three_scans_give_no_descriptor() -> None:
    scans = scans_along(straight(ELLIPSE), [(1, 0, DEPTH_Z), (30, 0, DEPTH_Z)])
    assert no_descriptor(scans[:2]).reason == "too_few_scans"


def test_zero_spread_gives_no_descriptor() -> None:
    scans = scans_along(straight(ELLIPSE), [(1, 0, DEPTH_Z), (30, 0, DEPTH_Z)])
    s = scans[20]
    still = [_scan(s.path_m, s.points_world, s.origin_world) for _ in range(10)]
    assert no_descriptor(still).reason == "zero_spread"


def test_a_vertical_shaft_gives_no_descriptor() -> None:
    rng = np.random.default_rng(0)
    scans = []
    for i in range(40):
        z = DEPTH_Z - 0.25 * i
        ang = rng.uniform(0, 2 * np.pi, 100)
        pts = np.stack([2 * np.cos(ang), 2 * np.sin(ang), np.full(100, z)], axis=1)
        scans.append(_scan(0.25 * i, pts, origin=(0.0, 0.0, z)))
    assert no_descriptor(scans).reason == "axis_vertical"


def test_out_of_order_scans_are_a_caller_error() -> None:
    scans = scans_along(straight(ELLIPSE), [(1, 0, DEPTH_Z), (30, 0, DEPTH_Z)])[:20]
    with pytest.raises(PerceptionInputError, match="ordered"):
        compute_slide_image(scans[::-1])


def test_malformed_scan_arrays_raise_perception_errors() -> None:
    with pytest.raises(PerceptionInputError, match="points_world"):
        RadialScan(stamp_ns=0, path_m=0.0, origin_world=np.zeros(3), points_world=np.zeros((4, 2)))
    with pytest.raises(PerceptionInputError, match="origin_world"):
        RadialScan(
            stamp_ns=0,
            path_m=0.0,
            origin_world=np.array([0.0, np.nan, 0.0]),
            points_world=np.zeros((4, 3)),
        )
    with pytest.raises(PerceptionInputError, match="path_m"):
        RadialScan(
            stamp_ns=0, path_m=math.nan, origin_world=np.zeros(3), points_world=np.zeros((4, 3))
        )
    with pytest.raises(PerceptionInputError, match="ranges_m"):
        RadialScan.from_polar(
            stamp_ns=0,
            path_m=0.0,
            origin_world=(0, 0, 0),
            R_world_sensor=np.eye(3),
            beam_angles_rad=[0.0, 1.0],
            ranges_m=[1.0],
            max_range_m=10.0,
        )


def test_config_rejects_unknown_keys_and_nested_windows() -> None:
    with pytest.raises(ValueError, match="extra"):
        SlideImageConfig.model_validate({"radial_bin": 20})
    with pytest.raises(ValueError, match="descriptor_window_m"):
        SlideImageConfig(axis_window_m=4.0, descriptor_window_m=5.0)


def test_descriptor_is_a_slide_image_with_its_provenance() -> None:
    scans = scans_along(straight(ELLIPSE), [(1, 0, DEPTH_Z), (30, 0, DEPTH_Z)])
    d = descriptor(window_ending_at(scans, 20.0))
    assert isinstance(d, SlideImage)
    assert 17.0 < d.path_m < 18.0  # middle of the last 5 m
    assert d.n_scans >= 20
    assert d.n_points > 1000
    assert d.stamp_ns == window_ending_at(scans, 20.0)[-1].stamp_ns


finite_or_not = st.one_of(
    st.floats(-50, 50, allow_nan=False),
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0]),
)


@settings(max_examples=80, deadline=None)
@given(
    data=st.lists(
        st.tuples(
            st.floats(0.0, 2.0),  # travel since the previous scan
            arrays(np.float64, st.tuples(st.integers(0, 40), st.just(3)), elements=finite_or_not),
        ),
        min_size=0,
        max_size=30,
    ),
)
def test_garbage_scans_never_crash_and_never_give_nan(data: list) -> None:
    scans, path = [], 0.0
    for step, pts in data:
        path += step
        scans.append(_scan(path, pts, origin=(path, 0.0, DEPTH_Z)))
    result = compute_slide_image(scans, SlideImageConfig(min_points_per_scan=3))
    if isinstance(result, SlideImage):
        assert result.bins.dtype == np.uint8
        assert result.bins.max() == 255
        assert np.all(np.isfinite(result.eigenvalues))
        assert np.all(np.isfinite(result.centre_world))
        assert math.isfinite(result.depth_m)
        assert np.isclose(np.linalg.norm(result.axis_world), 1.0)
    else:
        assert result.reason in NO_DESCRIPTOR_REASONS


def test_a_window_that_turns_back_on_itself_gives_no_descriptor() -> None:
    """Turned round at the end of a tunnel (19 m out, then back): while the descriptor
    window holds both ways its middle sits near the turn, not in the stretch it bins,
    so it gives no descriptor; once the way back fills the window it gives one again,
    centred on that stretch."""
    world = straight(ELLIPSE, rough_seed=2)
    scans = scans_along(world, [(1, 0.0, DEPTH_Z), (20, 0.0, DEPTH_Z), (10, 0.0, DEPTH_Z)])
    turn = 19.0  # path at the turn
    assert isinstance(
        compute_slide_image(window_ending_at(scans, turn), SlideImageConfig()), SlideImage
    )
    for back in (1.5, 2.5, 3.5):
        result = no_descriptor(window_ending_at(scans, turn + back))
        assert result.reason == "folded"
    d = descriptor(window_ending_at(scans, turn + 5.0))
    centre_x = world.to_world(np.array([[17.5, 0.0, DEPTH_Z]]))[0, 0]
    assert abs(d.centre_world[0] - centre_x) < 0.2

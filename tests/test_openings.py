"""Free space from the horizontal sonar: corridor casts, openings, the widest point."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.messages import HorizontalSonarBeam
from perception.openings import (
    LocalSonarMap,
    find_openings,
    free_ranges,
    profile_headings,
    widest_point,
)


def walls(
    *segments: tuple[tuple[float, float], tuple[float, float]], step: float = 0.2
) -> np.ndarray:
    pts = []
    for (x0, y0), (x1, y1) in segments:
        n = max(2, int(math.hypot(x1 - x0, y1 - y0) / step))
        t = np.linspace(0.0, 1.0, n)
        pts.append(np.column_stack([x0 + t * (x1 - x0), y0 + t * (y1 - y0)]))
    return np.vstack(pts)


# a straight tunnel 4 m wide along x, from x = -30 to 30
TUNNEL = walls(((-30, 2), (30, 2)), ((-30, -2), (30, -2)))
# a T: the stem comes from -x, the cross tunnel runs along y at x = 0..4
T_JUNCTION = walls(
    ((-30, 2), (0, 2)),
    ((0, 2), (0, 30)),
    ((-30, -2), (0, -2)),
    ((0, -2), (0, -30)),
    ((4, -30), (4, 30)),
)


def headings_deg(points: np.ndarray, origin: tuple[float, float] = (0.0, 0.0)) -> list[int]:
    h = profile_headings(3.0)
    free = free_ranges(points - np.array(origin), h, 0.6, 20.0)
    return sorted(round(math.degrees(o.heading_rad)) for o in find_openings(h, free, 6.0))


def test_a_corridor_cast_stops_where_the_widened_vehicle_meets_a_wall() -> None:
    h = np.array([0.0, math.pi / 2, math.pi / 4])
    free = free_ranges(TUNNEL, h, 0.6, 20.0)
    assert free[0] == pytest.approx(20.0)  # along the tunnel: the range limit
    assert free[1] == pytest.approx(2.0 - 0.6, abs=0.05)  # across: wall minus clearance
    assert free[2] < 3.0


def test_a_tunnel_has_two_openings_and_a_t_junction_three() -> None:
    assert headings_deg(TUNNEL) == [-180, 0] or headings_deg(TUNNEL) == [0, 180]
    got = headings_deg(T_JUNCTION, (2.0, 0.0))
    assert len(got) == 3
    assert any(abs(g - 90) <= 6 for g in got)
    assert any(abs(g + 90) <= 6 for g in got)
    assert any(abs(abs(g) - 180) <= 6 for g in got)


def test_a_gap_narrower_than_the_vehicle_is_not_an_opening() -> None:
    # a 0.8 m slot in the side wall: the vehicle (1.2 m with its clearance) does not fit
    slot = walls(
        ((-30, 2), (-0.4, 2)),
        ((0.4, 2), (30, 2)),
        ((-30, -2), (30, -2)),
        ((-0.4, 2), (-0.4, 30)),
        ((0.4, 2), (0.4, 30)),
    )
    assert len(headings_deg(slot)) == 2


def test_the_widest_point_is_the_middle_of_the_junction() -> None:
    # seen from 3 m back in the stem, the middle of the T is 3 m ahead + 2 m
    mid = widest_point(T_JUNCTION - np.array([-3.0, 0.0]), radius_m=6.0)
    assert mid is not None
    assert mid[0] == pytest.approx(5.0, abs=0.6)
    assert mid[1] == pytest.approx(0.0, abs=0.6)


def beam(stamp_s: float, angle: float, rng: float, intensity: float = 0.8) -> HorizontalSonarBeam:
    return HorizontalSonarBeam(round(stamp_s * 1e9), angle, rng, intensity, 20.0)


def test_the_local_map_places_beams_in_the_world_and_forgets_old_ones() -> None:
    m = LocalSonarMap(window_s=2.0, min_intensity=0.2)
    m.add_beam(beam(0.0, 0.0, 5.0), (1.0, 2.0, math.pi / 2))
    m.add_beam(beam(0.1, 0.0, 5.0), (1.0, 2.0, math.pi / 2))
    np.testing.assert_allclose(m.points_world()[0], [1.0, 7.0], atol=1e-12)
    m.add_beam(beam(0.2, 1.0, math.nan), (1.0, 2.0, 0.0))  # no echo
    m.add_beam(beam(0.3, 1.0, 4.0, intensity=0.05), (1.0, 2.0, 0.0))  # floor graze
    assert (m.no_echo, m.weak, len(m)) == (1, 1, 2)
    m.add_beam(beam(3.0, 0.0, 5.0), (0.0, 0.0, 0.0))
    assert len(m) == 1  # the first two aged out by sim time


def test_an_isolated_return_is_left_out_of_the_picture() -> None:
    m = LocalSonarMap(window_s=10.0)
    for k in range(20):
        m.add_beam(beam(0.1 * k, 0.0, 5.0 + 0.1 * k), (0.0, 0.0, 0.0))
    m.add_beam(beam(2.5, math.pi / 2, 3.0), (0.0, 0.0, 0.0))  # a lone spurious echo
    assert len(m.points_body((0.0, 0.0, 0.0), isolated_m=None)) == 21
    assert len(m.points_body((0.0, 0.0, 0.0))) == 20

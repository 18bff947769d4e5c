"""Slide-image fixes on a known tunnel, in either direction of travel.

A slide image describes the stretch of tunnel behind the vehicle (its descriptor
window); the landmark is kept at the middle of that stretch. Coming back the other way
the same stretch is matched with the vehicle on its far side, so the fix must put the
vehicle where it is from the image's middle, not at the landmark.
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from py_trees.common import Status

from autonomy.agent import Agent
from autonomy.leaving import leave
from autonomy.tasks.home import RETRACE_RESTARTS
from minefish.apps.mission import load_mission
from minefish.vehicle.messages import ImuSample
from navigation.models import N_STATE

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


def agent_at_start() -> Agent:
    loaded = load_mission(MISSIONS / "short_loop.yaml")
    agent = Agent(loaded.mission, loaded.description, (3.0, -2.0, -5.0, 0.0))
    agent.handle(ImuSample(10_000_000, np.array([0.0, 0.0, 9.81]), np.zeros(3)))
    return agent


def _add_xy_variance(nav: Any, variance_m2: float) -> None:
    """Make the filter's x and y that much less certain (a new P: the filter never
    writes into the one it holds, and its snapshots share it)."""
    P = nav._kf.P.copy()
    P[:2, :2] += variance_m2 * np.eye(2)
    nav._kf.P = P


def fix_target(agent: Agent, landmark_xyz: list[float], image_centre: list[float]) -> Any:
    """Where a fix from a landmark matched on edge 7 puts the vehicle."""
    lm = agent.map.add_landmark(
        np.array(landmark_xyz), np.diag([0.01, 0.01, 1e-4]), 0, descriptor=0, along_m=0.0
    )
    agent.map.edges[7] = SimpleNamespace(landmarks=[lm])  # type: ignore[assignment]
    sent: list[Any] = []

    def update_pose(z: Any, R: Any, anchor: int | None = None) -> str:
        sent.append(np.asarray(z, dtype=np.float64))
        return "accepted"

    agent.navigator.nav.update_pose = update_pose  # type: ignore[method-assign,assignment]
    image = SimpleNamespace(centre_world=np.array(image_centre), stamp_ns=20_000_000)
    agent.landmarks.fix_from_match(image, 7, lm, 0.1)  # type: ignore[arg-type]
    assert len(sent) == 1
    return sent[0]


def test_coming_back_over_a_landmark_where_the_estimate_is_right_changes_nothing() -> None:
    agent = agent_at_start()
    p = agent.navigator.nav.pose()
    # Out along +x the landmark's image had its middle 2.5 m behind the vehicle; back
    # along -x the same stretch is matched with the vehicle 2.5 m beyond it.
    middle = [p.x + 2.5, p.y, p.z]
    z = fix_target(agent, middle, middle)
    assert z[0] == pytest.approx(p.x)
    assert z[1] == pytest.approx(p.y)


def test_the_fix_corrects_the_estimate_by_its_error_not_by_the_window() -> None:
    agent = agent_at_start()
    p = agent.navigator.nav.pose()
    # The estimate has drifted 1 m along +x: the current image, placed with it, sits 1 m
    # beyond the landmark's true middle.
    middle = np.array([p.x + 2.5, p.y, p.z])
    z = fix_target(agent, middle.tolist(), (middle + np.array([1.0, 0.0, 0.0])).tolist())
    assert z[0] == pytest.approx(p.x - 1.0)
    assert z[1] == pytest.approx(p.y)


def test_fixes_on_one_tunnel_share_one_anchor_and_count_its_error_once() -> None:
    """Ten landmarks of one tunnel, stored while the estimate was 2 m uncertain: the
    fixes against them share one anchor (inflated by what the stored covariance grew
    between landmarks), so the pose stays about as uncertain as the landmarks were;
    a third tunnel beyond the kept ones drops the oldest anchor."""
    agent = agent_at_start()
    nav = agent.navigator.nav
    _add_xy_variance(nav, 9.0)  # the vehicle 3 m uncertain, as after a long way
    p = nav.pose()
    lms = [
        agent.map.add_landmark(
            np.array([p.x + k, p.y, p.z]), np.diag([4.0 + 0.1 * k, 4.0, 1e-4]), 0, k, float(k)
        )
        for k in range(10)
    ]
    agent.map.edges[7] = SimpleNamespace(landmarks=lms)  # type: ignore[assignment]
    for k, lm in enumerate(lms):
        image = SimpleNamespace(centre_world=np.array([p.x + k, p.y, p.z]), stamp_ns=20_000_000 + k)
        agent.landmarks.fix_from_match(image, 7, lm, 0.1)  # type: ignore[arg-type]
    assert agent.counts["relocalisations"] == 10
    assert len(nav.anchor_ids) == 1
    a = nav.anchor_ids[0]
    k = N_STATE + 3 * nav.clone_ids.index(a)
    # the anchor grew along x as the landmarks' covariance did, not along y
    assert nav.P[k, k] > nav.P[k + 1, k + 1] + 0.3
    # independent fixes would leave (1/9 + 10/(4 + 2.25))^-1 = 0.58 m^2; the shared
    # error counted once leaves about 9 * 4 / (9 + 4) = 2.8 m^2
    cov = nav.P[:2, :2]
    assert cov[1, 1] > 2.0
    assert cov[0, 0] > 2.0
    for edge in (8, 9, 10):
        lm = agent.map.add_landmark(
            np.array([p.x, p.y, p.z]), np.diag([4.0, 4.0, 1e-4]), 0, edge, 0.0
        )
        agent.map.edges[edge] = SimpleNamespace(landmarks=[lm])  # type: ignore[assignment]
        image = SimpleNamespace(centre_world=np.array([p.x, p.y, p.z]), stamp_ns=30_000_000)
        agent.landmarks.fix_from_match(image, edge, lm, 0.1)  # type: ignore[arg-type]
    assert len(nav.anchor_ids) == 3
    assert a not in nav.anchor_ids
    assert list(agent.landmarks.anchors) == [8, 9, 10]


def test_a_large_correction_waits_for_a_second_landmark_to_agree() -> None:
    """In a long uniform drift one slide image is alike along metres of it: a fix that
    would move the estimate 8 m is applied only when another landmark of the tunnel
    asks for the same move; the same landmark again, or one asking for another move,
    does not confirm it. A small correction is applied at once."""
    agent = agent_at_start()
    nav = agent.navigator.nav
    _add_xy_variance(nav, 36.0)  # 6 m uncertain: an 8 m move is inside the gate
    p = nav.pose()
    lms = [
        agent.map.add_landmark(
            np.array([p.x + 5.0 * k, p.y, p.z]), np.diag([1.0, 1.0, 1e-4]), 0, k, 5.0 * k
        )
        for k in range(4)
    ]
    agent.map.edges[7] = SimpleNamespace(landmarks=lms)  # type: ignore[assignment]

    def match(k: int, offset_m: float, t_s: float) -> None:
        # the current image's middle placed offset_m beyond landmark k's by the estimate
        centre = np.array([p.x + 5.0 * k + offset_m, p.y, p.z])
        image = SimpleNamespace(centre_world=centre, stamp_ns=round(t_s * 1e9))
        agent.landmarks.fix_from_match(image, 7, lms[k], 0.1)  # type: ignore[arg-type]

    match(0, 8.0, 10.0)
    assert agent.counts["relocalisations"] == 0
    match(0, 8.0, 12.0)  # the same landmark again: the same evidence
    assert agent.counts["relocalisations"] == 0
    match(1, 14.0, 14.0)  # another landmark, another move (6 m apart): no
    assert agent.counts["relocalisations"] == 0
    assert agent.counts["landmark_fixes_unconfirmed"] == 3
    match(2, 8.5, 16.0)  # another landmark asking for the same 8 m move: applied
    assert agent.counts["relocalisations"] == 1
    assert nav.pose().x < p.x - 4.0
    # candidates older than the confirmation window do not confirm
    match(3, 9.0, 20.0)
    match(1, 9.0, 20.0 + 61.0)
    assert agent.counts["relocalisations"] == 1
    # a small correction needs no second opinion
    match(3, 1.0, 90.0)
    assert agent.counts["relocalisations"] == 2


def _dead_end_walls() -> np.ndarray:
    """A 3 m wide tunnel along x ending in a wall at x = 1 (the tether's dead end),
    world frame, with a recess in one wall so the along-tunnel position is seen."""
    xs = np.arange(-15.0, 1.0, 0.25)
    ys = np.arange(-1.5, 1.5001, 0.25)
    walls = [
        np.column_stack([xs, np.full_like(xs, -1.5)]),
        np.column_stack([xs[(xs < -8) | (xs > -6)], np.full(np.sum((xs < -8) | (xs > -6)), 1.5)]),
        np.column_stack([np.full_like(ys, 1.0), ys]),
        np.column_stack([np.full(9, -8.0), np.linspace(1.5, 3.5, 9)]),
        np.column_stack([np.full(9, -6.0), np.linspace(1.5, 3.5, 9)]),
        np.column_stack([np.linspace(-8.0, -6.0, 9), np.full(9, 3.5)]),
    ]
    return np.vstack(walls)


def _surveyed_place(
    agent: Agent, walls: np.ndarray, kind: str = "tether", sigma_m: float = 0.1
) -> int:
    """A place at the origin (the tether by default), its survey (``walls``) taken
    there heading +x."""
    return agent.map.add_place(
        kind,
        np.array([0.0, 0.0, -5.0]),
        np.diag([sigma_m**2, sigma_m**2, 1e-4]),
        0,
        [np.pi],
        scan_points=walls.copy(),
        scan_pose=np.array([0.0, 0.0, 0.0]),
    )


def test_docking_searches_the_estimates_own_uncertainty_when_the_grid_misses() -> None:
    """After a long mission the estimate can be metres across a tunnel the vehicle is
    truly in (7 m, with 2.3 m of sigma across): the fixed grid of initial guesses does
    not reach the survey taken at the tether, the 3-sigma search does, and finds the
    true offset."""
    from autonomy.localisation import DOCK_SHIFTS
    from autonomy.pilot import Arrival
    from navigation.models import X, Y

    agent = agent_at_start()
    walls = _dead_end_walls()
    tether = _surveyed_place(agent, walls)
    truth = np.array([-2.0, 0.0])
    estimate = np.array([-2.0, 7.0, 0.0])  # 7 m across the tunnel
    nav = agent.navigator.nav
    assert agent.localisation.covariance_shifts() == ()  # at the start the grid covers it all
    P = nav._kf.P
    P[X, X], P[Y, Y] = 0.6**2, 2.34**2
    arrival = Arrival(
        kind="dead_end",
        stamp_ns=20_000_000,
        xyz=np.array([estimate[0], estimate[1], -5.0]),
        covariance_xy_yaw=np.diag([0.36, 2.34**2, 1e-4]),
        headings_rad=[np.pi],
        arrived_heading_rad=np.pi,
        scan_points=walls - truth,  # what the sonar sees from the true position
        scan_pose=estimate,
        path_xy=np.zeros((0, 2)),
    )
    assert agent.localisation.relocalise_at(tether, arrival, DOCK_SHIFTS) is None
    wide = agent.localisation.covariance_shifts()
    assert max(abs(c) for _, c, _ in wide) >= 7.0
    reg = agent.localisation.relocalise_at(tether, arrival, wide)
    assert reg is not None
    assert reg.pose[0] == pytest.approx(truth[0], abs=0.1)
    assert reg.pose[1] == pytest.approx(truth[1], abs=0.1)


def test_a_known_place_is_found_over_the_uncertainty_not_only_at_the_estimate() -> None:
    """The place at the end of a known tunnel, reached with the estimate 9 m short of it
    along the tunnel (4 m of sigma along): from the estimate the surveys do not
    register, the search over the 3-sigma region finds the true offset. With a sigma of
    0.3 m the same offset is not where the vehicle can be, and it is not taken."""
    from autonomy.pilot import Arrival
    from navigation.models import X, Y

    def setup(sigma_along: float) -> tuple[Agent, int, Arrival]:
        agent = agent_at_start()
        walls = _dead_end_walls()
        place = _surveyed_place(agent, walls, kind="dead_end", sigma_m=0.2)
        P = agent.navigator.nav._kf.P
        P[X, X], P[Y, Y] = sigma_along**2, 0.5**2
        truth = np.array([-1.0, 0.0])
        estimate = np.array([-10.0, 0.0, 0.0])
        arrival = Arrival(
            kind="dead_end",
            stamp_ns=20_000_000,
            xyz=np.array([estimate[0], estimate[1], -5.0]),
            covariance_xy_yaw=np.diag([sigma_along**2, 0.25, 1e-4]),
            headings_rad=[np.pi],
            arrived_heading_rad=np.pi,
            scan_points=walls - truth,
            scan_pose=estimate,
            path_xy=np.zeros((0, 2)),
        )
        return agent, place, arrival

    agent, place, arrival = setup(4.0)
    first = agent.localisation.register_to(place, arrival)
    assert not first.converged or first.inlier_fraction < 0.6  # not from the estimate
    reg = agent.localisation.find_place(place, arrival)
    assert reg is not None
    assert reg.pose[0] == pytest.approx(-1.0, abs=0.15)
    assert reg.pose[1] == pytest.approx(0.0, abs=0.15)
    assert any(e.kind == "place_found" for e in agent.events)
    agent, place, arrival = setup(0.3)
    assert agent.localisation.find_place(place, arrival) is None


def test_the_way_home_along_a_known_tunnel_toward_home_shrinks_as_it_is_driven() -> None:
    """Driving a known 400 m tunnel from its far end toward the junction on the way
    home, the way home is on to the junction and home from there, not back to where
    the tunnel began (which grows with every metre): the guard fired 1,000 m early."""
    from autonomy.state import Traversal

    agent = agent_at_start()
    m = agent.map
    cov = np.eye(3) * 0.01

    def place(kind: str, x: float, headings: list[float]) -> int:
        return m.add_place(kind, np.array([x, 0.0, -5.0]), cov, 0, headings)  # type: ignore[arg-type]

    tether, junction, far = (
        place("tether", 0.0, [0.0]),
        place("junction", 50.0, [np.pi, 0.0]),
        place("dead_end", 450.0, [np.pi]),
    )
    line = lambda a, b: np.column_stack([np.linspace(a, b, 20), np.zeros(20)])  # noqa: E731
    m.connect(tether, 0, junction, 0, line(0.0, 50.0))
    tunnel = m.connect(junction, 1, far, 0, line(50.0, 450.0))
    agent.at_node = None
    agent.traversal = Traversal(far, 0, tunnel, junction)
    agent.pilot.take(np.pi, np.array([450.0, 0.0]))
    agent.pilot._leg.travelled_m = 300.0  # type: ignore[union-attr]
    home = agent.home_distance_m()
    assert home == pytest.approx(50.0 + 100.0, abs=1.0)
    agent.pilot._leg.travelled_m = 200.0  # type: ignore[union-attr]
    agent.traversal.pushed_m = 100.0  # the same 300 m, across a push on past rubble
    assert agent.home_distance_m() == pytest.approx(home)
    agent.traversal = Traversal(junction, 1, tunnel, far)  # outbound on it: back is shorter
    agent.pilot._leg.travelled_m = 300.0  # type: ignore[union-attr]
    assert agent.home_distance_m() == pytest.approx(50.0 + 300.0, abs=1.0)


def test_a_match_must_agree_with_the_distance_driven_along_the_tunnel() -> None:
    """On a known 100 m tunnel, 52.5 m driven from one end (the image's middle 2.5 m
    behind the vehicle, at 50 m along): a landmark stored at 50 m along is where it can
    be; one at 80 m (or 20 m driving the other way) is a uniform drift's look-alike,
    inside the wide gate of an uncertain estimate, and is not used."""
    from autonomy.state import Traversal

    agent = agent_at_start()
    nav = agent.navigator.nav
    _add_xy_variance(nav, 2500.0)  # 50 m uncertain: all inside the gate
    m = agent.map
    cov = np.eye(3) * 0.01
    a = m.add_place("junction", np.array([0.0, 0.0, -5.0]), cov, 0, [0.0])
    b = m.add_place("dead_end", np.array([100.0, 0.0, -5.0]), cov, 0, [np.pi])
    lms = {
        s: m.add_landmark(np.array([s, 0.0, -5.0]), np.diag([1.0, 1.0, 1e-4]), 0, int(s), s)
        for s in (20.0, 50.0, 80.0)
    }
    path = np.column_stack([np.linspace(0.0, 100.0, 201), np.zeros(201)])
    tunnel = m.connect(a, 0, b, 0, path, list(lms.values()))

    def match(s: float, from_node: int) -> None:
        p = nav.pose()
        ahead = 1.0 if from_node == a else -1.0
        centre = np.array([p.x - 2.5 * ahead, p.y, p.z])
        image = SimpleNamespace(centre_world=centre, stamp_ns=round(10e9))
        agent.landmarks.fix_from_match(image, tunnel, lms[s], 0.1)  # type: ignore[arg-type]

    for from_node, good, bad in ((a, 50.0, 80.0), (b, 50.0, 20.0)):
        agent.traversal = Traversal(from_node, 0, tunnel, b if from_node == a else a)
        agent.pilot.take(0.0, np.zeros(2))
        agent.pilot._leg.travelled_m = 40.0  # type: ignore[union-attr]
        agent.traversal.pushed_m = 12.5  # driven before a push on past rubble
        before = agent.counts["landmark_matches_off_track"]
        agent.landmarks.unconfirmed = []
        match(bad, from_node)
        assert agent.counts["landmark_matches_off_track"] == before + 1
        match(good, from_node)
        assert agent.counts["landmark_matches_off_track"] == before + 1
        assert agent.counts["landmark_fixes_unconfirmed"] + agent.counts["relocalisations"] > 0


def test_what_the_vehicle_senses_is_worked_out_again_only_when_something_changed() -> None:
    agent = agent_at_start()
    first = agent.sense()
    assert agent.sense() is first  # the pilot and then the controller, in one tick
    version = agent.navigator.nav.version
    stamp = agent.stamp_ns + 10_000_000
    agent.handle(ImuSample(stamp, np.array([0.0, 0.0, 9.81]), np.zeros(3)))
    assert agent.navigator.nav.version > version
    second = agent.sense()
    assert second is not first
    assert second.stamp_ns == stamp


def _put_estimate(agent: Agent, x_m: float, y_m: float) -> None:
    """The filter's estimate at (x, y) (a new state array: the filter never writes
    into the one it holds)."""
    x = agent.navigator.nav._kf.x.copy()
    x[0, 0], x[1, 0] = x_m, y_m
    agent.navigator.nav._kf.x = x


def _out_and_back_track() -> list[np.ndarray]:
    """East 60 m to a dead end, back west 30 m with the estimate 2.5 m further north
    than on the way out (relocalised between the passes), then 30 m north."""
    out = [np.array([float(x), 0.0]) for x in range(61)]
    back = [np.array([float(x), 2.5]) for x in range(60, 29, -1)]
    north = [np.array([30.0, 2.5 + float(y)]) for y in range(1, 31)]
    return out + back + north


def test_the_way_home_along_the_track_joins_passes_a_few_metres_apart() -> None:
    """Seed 117: the passes out and back along a drift were more than 1.5 m apart in
    the estimate, so the way home along the track went back out to the dead end and
    round: 745 m where about 430 m would do."""
    agent = agent_at_start()
    agent.track.crumbs = _out_and_back_track()
    _put_estimate(agent, 30.0, 32.5)
    found = agent.track.path_home()
    assert found is not None
    guide, length = found
    assert length == pytest.approx(62.5, abs=1.5)  # north 30, across 2.5, west 30
    assert float(np.max(guide[:, 0])) <= 31.0  # never back out toward the dead end


def test_a_retrace_that_stops_short_of_the_tether_starts_again_from_there() -> None:
    agent = agent_at_start()
    agent.track.crumbs = _out_and_back_track()
    _put_estimate(agent, 30.0, 32.5)
    tether = np.array([0.0, 0.0])
    assert RETRACE_RESTARTS >= 2
    assert agent.returning.begin_retrace() == Status.RUNNING
    outcomes = []
    for _ in range(RETRACE_RESTARTS + 1):
        agent.pilot.hold()  # the pilot stopped (a place, a stall)
        outcomes.append(agent.returning.retrace_step(tether))
    assert outcomes == [Status.RUNNING] * RETRACE_RESTARTS + [Status.FAILURE]
    kinds = [e.kind for e in agent.events]
    assert kinds.count("retrace_restart") == RETRACE_RESTARTS
    assert kinds[-1] == "retrace_failed"


def _arrival_across_the_tunnel(agent: Agent, walls: np.ndarray) -> Any:
    """A dead end's survey from 2 m short of the place at the origin (``walls``), with
    the estimate 7 m across the tunnel and 2.3 m of sigma across, set in the filter:
    coming along a tunnel from a junction at (-60, 7)."""
    from autonomy.pilot import Arrival
    from navigation.models import X, Y

    truth = np.array([-2.0, 0.0])
    estimate = np.array([-2.0, 7.0, 0.0])
    nav = agent.navigator.nav
    P = nav._kf.P.copy()
    P[X, X], P[Y, Y] = 0.6**2, 2.34**2
    nav._kf.P = P
    _put_estimate(agent, float(estimate[0]), float(estimate[1]))
    return Arrival(
        kind="dead_end",
        stamp_ns=20_000_000,
        xyz=np.array([estimate[0], estimate[1], -5.0]),
        covariance_xy_yaw=np.diag([0.36, 2.34**2, 1e-4]),
        headings_rad=[np.pi],
        arrived_heading_rad=np.pi,
        scan_points=walls - truth,
        scan_pose=estimate,
        path_xy=np.array([[-60.0, 7.0], [-2.0, 7.0]]),
    )


def test_the_tether_found_at_the_end_of_a_tunnel_taken_for_new_is_the_tether() -> None:
    """Seed 114: the vehicle came to the tether along a tunnel it had taken for a new
    one, with the estimate 17 m off; the tether's dead end went on the map as another
    place. Searched for over the estimate's uncertainty (as docking searches), the
    survey registers onto the tether's and the loop closes on the tether, with the
    true correction."""
    from autonomy.state import Traversal

    agent = agent_at_start()
    walls = _dead_end_walls()
    tether = _surveyed_place(agent, walls)
    start = agent.map.add_place(
        "junction", np.array([-60.0, 7.0, -5.0]), np.diag([0.5, 0.5, 1e-3]), 0, [0.0, np.pi]
    )
    seen = _arrival_across_the_tunnel(agent, walls)
    agent.traversal = Traversal(start, 0, None, None)
    at = agent.mapping.new_place(seen, agent.traversal)
    assert at == tether
    closure = agent.map.loop_closures[-1]
    assert closure.kept == tether
    assert closure.correction_xy_yaw[1] == pytest.approx(-7.0, abs=0.2)


def test_leaving_a_place_found_off_its_middle_goes_through_the_middle() -> None:
    """Seed 108: the junction expected was found with the vehicle 6 m east of its
    middle, in its east mouth. Off north from there it met the wall, surveyed where it
    stood, and mapped the junction a second time. It now steers through the middle
    and on along the branch; leaving by the mouth it is in, or from the middle, it
    goes straight off as before. Only where the place's survey registered the pose:
    seed 110 steered by an estimate 4 m off from the true middle into a wall."""
    agent = agent_at_start()
    east, north = 0.0, np.pi / 2
    place = agent.map.add_place(
        "junction", np.array([0.0, 0.0, -5.0]), np.diag([0.1, 0.1, 1e-3]), 0, [np.pi, east, north]
    )
    branch_north = agent.map.nodes[place].branch_towards(north, 0.3)
    branch_east = agent.map.nodes[place].branch_towards(east, 0.3)
    assert branch_north is not None
    assert branch_east is not None

    _put_estimate(agent, 6.0, 0.0)  # in the east mouth
    leave(agent.state, place, branch_north, None)
    assert agent.pilot._guide is None  # the place's survey did not register: not known
    agent.state.registered_at = place  # it did (a relocalisation the filter accepted)
    leave(agent.state, place, branch_north, None)
    guide = agent.pilot._guide
    assert guide is not None
    assert guide[0] == pytest.approx([6.0, 0.0])
    assert guide[1] == pytest.approx([0.0, 0.0])  # through the middle
    assert guide[-1][1] > 3.0
    assert abs(guide[-1][0]) < 0.5
    assert agent.pilot._quiet_m > agent.pilot.config.leave_m  # looks from past the middle

    leave(agent.state, place, branch_east, None)  # out by the mouth it is in
    assert agent.pilot._guide is None

    _put_estimate(agent, 1.0, 0.5)  # near the middle
    leave(agent.state, place, branch_north, None)
    assert agent.pilot._guide is None


def test_the_place_expected_is_searched_for_when_its_survey_does_not_register_near_it() -> None:
    """Seed 104: the junction expected, reached 5 m off its middle with the estimate
    5 m wrong across the tunnel, did not register from the estimate; the vehicle went
    on as if it were where the estimate had it and followed the wrong tunnel 320 m. The
    place expected (7 m from where the map has it, within the 8 m of the same place)
    is now searched for over the uncertainty, and the estimate is corrected."""
    from autonomy.mapping import SAME_PLACE_M
    from autonomy.state import Traversal
    from navigation.models import Y

    agent = agent_at_start()
    walls = _dead_end_walls()
    start = agent.map.add_place(
        "junction", np.array([-60.0, 7.0, -5.0]), np.diag([0.5, 0.5, 1e-3]), 0, [0.0, np.pi]
    )
    place = _surveyed_place(agent, walls, kind="dead_end")
    edge = agent.map.connect(start, 0, place, 0, np.array([[-60.0, 7.0], [0.0, 0.0]]), [])
    arrival = _arrival_across_the_tunnel(agent, walls)
    assert np.hypot(*arrival.xyz[:2]) < SAME_PLACE_M
    assert agent.localisation.relocalise_at(place, arrival) is None  # not from the estimate
    agent.traversal = Traversal(start, 0, edge, place)
    assert agent.mapping.arrive(arrival) == place
    x = agent.navigator.nav.x.reshape(-1)
    assert x[Y] == pytest.approx(0.0, abs=0.5)  # moved the 7 m across, onto the truth
    assert "place_found" in [e.kind for e in agent.events]


def test_a_dead_end_far_beyond_a_known_tunnels_length_is_not_pushed_past() -> None:
    """A dead end on a known 58 m tunnel, 30 m in, is rubble to push past; 320 m in
    (seed 104: the vehicle had left by the wrong mouth and followed another tunnel)
    the vehicle is not on that tunnel, and the dead end goes on the map."""
    from autonomy.pilot import Arrival, _Leg
    from autonomy.state import Traversal

    def arrive_after(driven_m: float) -> tuple[Agent, int]:
        agent = agent_at_start()
        a = agent.map.add_place(
            "junction", np.array([0.0, 0.0, -5.0]), np.diag([0.1, 0.1, 1e-3]), 0, [0.0, np.pi]
        )
        b = agent.map.add_place(
            "junction", np.array([58.0, 0.0, -5.0]), np.diag([0.1, 0.1, 1e-3]), 0, [np.pi, 0.0]
        )
        path = np.column_stack([np.linspace(0.0, 58.0, 30), np.zeros(30)])
        edge = agent.map.connect(a, 0, b, 0, path, [])
        agent.traversal = Traversal(a, 0, edge, b)
        agent.pilot.take(0.0, np.array([0.0, 0.0]))
        agent.pilot._leg = _Leg(np.zeros(2), [np.zeros(2)], travelled_m=driven_m)
        arrival = Arrival(
            kind="dead_end",
            stamp_ns=20_000_000,
            xyz=np.array([30.0, 0.0, -5.0]),
            covariance_xy_yaw=np.diag([0.1, 0.1, 1e-4]),
            headings_rad=[np.pi],
            arrived_heading_rad=np.pi,
            scan_points=_dead_end_walls(),
            scan_pose=np.array([30.0, 0.0, 0.0]),
            path_xy=path[:16],
        )
        return agent, agent.mapping.arrive(arrival)

    agent, at = arrive_after(30.0)
    assert at == -1  # still on the tunnel
    assert agent.events[-1].kind == "push_on"
    agent, at = arrive_after(320.0)
    assert at >= 0
    kinds = [e.kind for e in agent.events]
    assert "off_tunnel" in kinds
    assert "push_on" not in kinds
    assert agent.map.nodes[at].kind == "dead_end"
    tunnel = next(iter(agent.map.edges.values()))
    assert tunnel.failures == 0  # not on it: nothing held against it


def test_a_pose_fix_the_filter_takes_moves_the_sonar_picture_with_it() -> None:
    """The picture's returns stand where they stood relative to the vehicle after a
    pose fix moved the estimate 4 m; a fix the filter refuses moves nothing."""
    from minefish.vehicle.messages import HorizontalSonarBeam
    from navigation.models import YAW, X, Y

    agent = agent_at_start()
    for k in range(40):
        agent.sonar.add_beam(
            HorizontalSonarBeam(20_000_000 + k, -math.pi + 0.15 * k, 3.0, 1.0, 20.0),
            (3.0, -2.0, 0.0),
        )
    x = agent.navigator.nav.x.reshape(-1)
    pose = (float(x[X]), float(x[Y]), float(x[YAW]))
    seen = agent.sonar.points_body(pose, isolated_m=None)
    _add_xy_variance(agent.navigator.nav, 9.0)
    z = [pose[0] - 4.0, pose[1], pose[2]]
    assert agent.localisation.update_pose(z, np.diag([0.01, 0.01, 1e-4])) == "accepted"
    x = agent.navigator.nav.x.reshape(-1)
    moved = (float(x[X]), float(x[Y]), float(x[YAW]))
    assert moved[0] == pytest.approx(pose[0] - 4.0, abs=0.2)
    np.testing.assert_allclose(agent.sonar.points_body(moved, isolated_m=None), seen, atol=1e-9)
    far = [moved[0] + 500.0, moved[1], moved[2]]
    before = agent.sonar.points_world().copy()
    assert agent.localisation.update_pose(far, np.diag([0.01, 0.01, 1e-4])) != "accepted"
    np.testing.assert_array_equal(agent.sonar.points_world(), before)


def test_a_docking_survey_the_filter_refuses_is_not_the_tether_until_another_agrees() -> None:
    """The docking survey registers onto the tether's from the grid of guesses, 3 m
    across from an estimate that is sure to 0.1 m: the filter refuses the fix. Docking
    on that match has declared a vehicle home metres from its tether, so the attempt
    fails and the vehicle surveys again further on; a survey from the same spot
    confirms nothing, one from 1.5 m further along placing the tether at the same point
    (the estimate, not the match, was wrong) is believed, and the approach is servoed
    there in the estimate's frame."""
    from autonomy.control import Hold
    from autonomy.pilot import Arrival
    from navigation.models import X, Y

    agent = agent_at_start()
    walls = _dead_end_walls()
    _surveyed_place(agent, walls)
    nav = agent.navigator.nav
    docking = agent.docking
    taken: list[Any] = []
    pilot = agent.state.pilot
    pilot.tick = lambda sensed: Hold()  # type: ignore[method-assign,assignment]
    pilot.take = lambda *a, **k: taken.append(a)  # type: ignore[method-assign]
    docking._sensing.sense = lambda: None  # type: ignore[method-assign,assignment,return-value]

    def survey_from(truth_x: float) -> Status:
        x = nav._kf.x.copy()
        x[X, 0], x[Y, 0] = truth_x, 3.0  # the estimate: 3 m across the truth
        nav._kf.x = x
        estimate = np.array([truth_x, 3.0, 0.0])
        pilot.arrival = Arrival(
            kind="dead_end",
            stamp_ns=20_000_000,
            xyz=np.array([truth_x, 3.0, -5.0]),
            covariance_xy_yaw=np.diag([0.01, 0.01, 1e-4]),
            headings_rad=[np.pi],
            arrived_heading_rad=np.pi,
            scan_points=walls - np.array([truth_x, 0.0]),
            scan_pose=estimate,
            path_xy=np.zeros((0, 2)),
        )
        return docking.find(max_attempts=4)

    docking.begin()
    assert survey_from(-2.0) == Status.RUNNING
    assert docking.phase == "survey"
    assert len(taken) == 1  # on along the tunnel, again
    kinds = [e.kind for e in agent.state.events]
    assert "dock_failed" in kinds
    assert "dock_target" not in kinds
    assert survey_from(-2.0) == Status.RUNNING  # the same view twice: not a second look
    assert docking.phase == "survey"
    assert survey_from(-3.5) == Status.SUCCESS
    assert docking.phase == "approach"
    assert "dock_confirmed" in [e.kind for e in agent.state.events]
    # the tether where the estimate puts it: 3 m across, as the estimate is
    assert docking._target[0] == pytest.approx(0.0, abs=0.15)
    assert docking._target[1] == pytest.approx(3.0, abs=0.15)

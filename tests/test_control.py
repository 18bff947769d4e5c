"""The controller on synthetic sonar pictures: centring, steering round an obstacle,
slowing at a wall, turning and servoing; and the pilot's survey of a junction."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_openings import T_JUNCTION, TUNNEL, walls

from autonomy.control import Controller, Follow, GoTo, Hold, Turn, picture
from autonomy.pilot import Pilot, Sense
from hil.vehicle import VehicleConfig
from navigation.models import N_STATE, YAW, X, Y


def state(x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    s = np.zeros(N_STATE)
    s[X], s[Y], s[YAW] = x, y, yaw
    return s


def command(points_world: np.ndarray, goal: object, x: np.ndarray) -> tuple[Controller, object]:
    ctl = Controller(VehicleConfig())
    c, s = math.cos(x[YAW]), math.sin(x[YAW])
    d = points_world - x[[X, Y]]
    body = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])
    pic = picture(body, float(x[YAW]), ctl.config, 20.0)
    return ctl, ctl.command(goal, x, pic, body, 0)  # type: ignore[arg-type]


def test_following_a_tunnel_centres_and_goes_ahead() -> None:
    _, cmd = command(TUNNEL, Follow(0.0), state(y=1.0))  # 1 m left of the middle
    assert cmd.surge > 0.2
    assert cmd.sway < 0  # move right, toward the middle
    _, cmd = command(TUNNEL, Follow(0.0), state(y=-1.0))
    assert cmd.sway > 0


def test_an_obstacle_ahead_is_steered_round() -> None:
    rock = walls(((5.0, -0.5), (5.0, 0.5)), ((5.0, 0.5), (6.0, 0.5)), step=0.1)
    ctl, _ = command(np.vstack([TUNNEL, rock]), Follow(0.0), state())
    assert ctl.last_steer_rad is not None
    assert abs(ctl.last_steer_rad) > math.radians(5)


def test_it_slows_to_a_stop_at_a_wall() -> None:
    _, far = command(TUNNEL, Follow(0.0), state())
    _, closer = command(np.vstack([TUNNEL, walls(((4.0, -2.0), (4.0, 2.0)))]), Follow(0.0), state())
    _, near = command(np.vstack([TUNNEL, walls(((1.6, -2.0), (1.6, 2.0)))]), Follow(0.0), state())
    assert near.surge < 0.1 < closer.surge < far.surge


def test_turn_and_goto_and_hold() -> None:
    _, left = command(TUNNEL, Turn(math.pi / 2), state())
    _, right = command(TUNNEL, Turn(-math.pi / 2), state())
    assert left.yaw > 0 > right.yaw
    _, ahead = command(TUNNEL, GoTo(3.0, 0.0, 0.2), state())
    assert ahead.surge > 0
    _, hold = command(TUNNEL, Hold(), state())
    assert abs(hold.surge) < 0.05
    for cmd in (left, right, ahead, hold):
        for v in (cmd.surge, cmd.sway, cmd.heave, cmd.yaw):
            assert -1.0 <= v <= 1.0


def test_the_pilot_surveys_a_junction_into_three_branches() -> None:
    pilot = Pilot()
    ctl = Controller(VehicleConfig())
    x = state(x=2.0)  # in the middle of the T
    pilot.take(0.0, np.array([-20.0, 0.0]))
    pilot.survey_here(0)
    pilot._leg = None  # surveyed where it stands, not at the end of a tunnel
    body = T_JUNCTION - np.array([2.0, 0.0])
    pic = picture(body, 0.0, ctl.config, 20.0)
    sense = Sense(0, x, np.eye(3) * 0.01, pic, body)
    assert isinstance(pilot.tick(sense), Hold)
    sense.stamp_ns = round(10e9)
    pilot.tick(sense)
    arrival = pilot.arrival
    assert arrival is not None
    assert arrival.kind == "junction"
    got = sorted(round(math.degrees(h)) for h in arrival.headings_rad)
    assert len(got) == 3
    for want in (-90, 90):
        assert any(abs(g - want) <= 8 for g in got)
    assert any(abs(abs(g) - 180) <= 8 for g in got)
    assert arrival.xyz[0] == pytest.approx(2.0)

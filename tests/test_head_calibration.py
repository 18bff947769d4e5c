"""The horizontal head's mounting yaw, learnt from pairs of registrations."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from hil.log.mcap_log import read_messages, read_metadata
from hil.run_sim import simulate
from hil.simulator import SimulatorConfig
from hil.world.mine import MineSpec, build_mine
from minefish.vehicle.messages import GroundTruth
from minefish.vehicle.poses import euler_from_q_wxyz
from navigation.head_calibration import MIN_PAIRS, PAIR_GATE_RAD, HeadYawCalibration
from navigation.pipeline import SENSOR_TOPICS, run_navigation, turn_scan
from navigation.scan_matching.assembly import Scan

DEG = math.pi / 180.0


def _feed(cal: HeadYawCalibration, true_rad: float, n: int, response: float = 1.0) -> None:
    """Pairs whose difference answers the correction as the navigator's do: the angle
    left over, times ``response``, plus a little noise."""
    rng = np.random.default_rng(4)
    for _ in range(n):
        d = response * (true_rad - cal.estimate_rad) + rng.normal(0.0, 0.3 * DEG)
        cal.add_pair(d, 0.0)


def test_the_correction_waits_for_enough_pairs_then_settles_on_the_angle() -> None:
    cal = HeadYawCalibration(limit_rad=3.0 * DEG)
    _feed(cal, 0.6 * DEG, MIN_PAIRS - 1)
    assert cal.estimate_rad == 0.0
    _feed(cal, 0.6 * DEG, 150)
    assert cal.estimate_rad == pytest.approx(0.6 * DEG, abs=0.1 * DEG)
    # and with a difference that overshoots by half again (the filter's crab), too
    cal = HeadYawCalibration(limit_rad=3.0 * DEG)
    _feed(cal, -0.8 * DEG, 200, response=1.5)
    assert cal.estimate_rad == pytest.approx(-0.8 * DEG, abs=0.1 * DEG)


def test_failed_fits_are_counted_and_left_out_and_the_correction_is_bounded() -> None:
    cal = HeadYawCalibration(limit_rad=1.0 * DEG)
    cal.add_pair(PAIR_GATE_RAD * 1.5, 0.0)
    cal.add_pair(float("nan"), 0.0)
    assert (cal.rejected, cal.pairs) == (2, 0)
    _feed(cal, 2.5 * DEG, 100)
    assert cal.estimate_rad == pytest.approx(1.0 * DEG)
    assert not HeadYawCalibration(limit_rad=0.0).wants_pair()


def test_a_turned_scan_is_the_head_turned_on_its_mount() -> None:
    ang = np.array([0.0, 0.5, 2.0])
    r = np.array([3.0, 4.0, 5.0])
    scan = Scan(
        index=0,
        points=np.column_stack([r * np.cos(ang), r * np.sin(ang)]),
        point_stamps_ns=np.array([1, 2, 3], dtype=np.int64),
        ranges_m=r,
        head_angles_rad=ang,
        intensities=np.ones(3),
        start_ns=1,
        reference_ns=2,
        end_ns=3,
        pose_reference_world=np.zeros(3),
        n_beams=3,
        n_returns=3,
        n_no_echo=0,
        n_out_of_range=0,
        n_weak=0,
    )
    out = turn_scan(scan, 0.01)
    np.testing.assert_allclose(out.head_angles_rad, ang + 0.01)
    np.testing.assert_allclose(np.arctan2(out.points[:, 1], out.points[:, 0]), ang + 0.01)
    np.testing.assert_allclose(np.hypot(out.points[:, 0], out.points[:, 1]), r)
    np.testing.assert_allclose(turn_scan(out, -0.01).points, scan.points, atol=1e-12)


@pytest.fixture(scope="module")
def turned_head_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A mine run whose horizontal head sits 1.16 degrees off the hull's axis (seed 6 of
    a 1-degree spread), everything else as the ideal profile has it."""
    out = tmp_path_factory.mktemp("head") / "run.mcap"
    world = build_mine(MineSpec(seed=2, target_length_m=300.0, resolution_m=0.25))
    cfg = SimulatorConfig.model_validate(
        {
            "profile": "ideal",
            "sensors": {"horizontal_sonar": {"acoustics": {"head_offset_sigma_deg": 1.0}}},
        }
    )
    simulate(world, out, seed=6, route="auto", config=cfg, max_sim_time_s=420.0)
    return out


def _navigate(log: Path, sigma_rad: float | None) -> tuple[dict[str, object], float]:
    truth, sensors = [], []
    for m in read_messages(log, topics=[GroundTruth.topic, *SENSOR_TOPICS]):
        (truth if isinstance(m, GroundTruth) else sensors).append(m)
    p0 = truth[0].position_world
    start = (p0[0], p0[1], p0[2], euler_from_q_wxyz(truth[0].q_wxyz)[2])
    track = run_navigation(sensors, start, head_mounting_sigma_rad=sigma_rad)
    t, xyz, _, _ = track.arrays()
    gt_t = np.array([m.stamp_ns for m in truth])
    gt = np.array([m.position_world for m in truth])
    at = np.column_stack([np.interp(t, gt_t, gt[:, i]) for i in (0, 1)])
    err = np.hypot(*(xyz[:, :2] - at).T)
    return track.counts, float(np.sqrt(np.mean(err**2)))


def test_the_navigator_learns_the_heads_angle_and_navigates_better_for_it(
    turned_head_run: Path,
) -> None:
    true_deg = json.loads(read_metadata(turned_head_run)["minefish.sensor_truth"]["json"])[
        "horizontal_head_offset_deg"
    ]
    assert true_deg == pytest.approx(1.158, abs=1e-3)
    counts, ate = _navigate(turned_head_run, None)
    cal = counts["head_calibration"]
    assert isinstance(cal, dict)
    assert cal["pairs"] >= MIN_PAIRS
    assert cal["estimate_deg"] == pytest.approx(true_deg, abs=0.35)
    # the same run navigated as if the head sat on the axis (no calibration)
    off_counts, off_ate = _navigate(turned_head_run, 0.0)
    off = off_counts["head_calibration"]
    assert isinstance(off, dict)
    assert off["pairs"] == 0
    assert ate < off_ate

"""``minefish eval navigation`` end to end on a short simulated run in a mine."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hil.run_sim import simulate
from hil.world.mine import MineSpec, build_mine
from minefish.apps.navigation_eval import write_evaluation

KEYS = (
    "drift_percent_of_distance",
    "ate_rmse_m",
    "yaw_drift_deg_per_100m",
    "depth_rmse_m",
    "nees_within_bounds_fraction",
    "distance_travelled_m",
)


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, object]]:
    out = tmp_path_factory.mktemp("nav")
    world = build_mine(MineSpec(seed=2, target_length_m=300.0, resolution_m=0.25))
    simulate(world, out / "run.mcap", seed=2, route="auto", max_sim_time_s=240.0)
    return out, write_evaluation(out / "run.mcap", out / "eval")


def test_writes_the_figures_for_both_estimators(evaluated: tuple[Path, dict[str, object]]) -> None:
    out, _ = evaluated
    nav = json.loads((out / "eval" / "navigation.json").read_text())
    for name in ("filter", "dead_reckoning"):
        for k in KEYS:
            assert nav[name][k] is not None, (name, k)
    assert nav["filter"]["distance_travelled_m"] > 80.0
    # the head's calibration scored against the offset the log records (none: ideal)
    cal = nav["filter"]["head_calibration"]
    assert cal["truth_deg"] == 0.0
    assert abs(cal["error_deg"]) < 0.1
    for name in ("trajectory.png", "errors.png"):
        assert (out / "eval" / name).read_bytes()[:4] == b"\x89PNG"
    for name in ("filter.tum", "dead_reckoning.tum", "ground_truth.tum"):
        lines = (out / "eval" / name).read_text().splitlines()
        assert len(lines) > 100
        assert len(lines[0].split()) == 8


def test_scan_matching_holds_yaw_and_position_better_than_dead_reckoning(
    evaluated: tuple[Path, dict[str, object]],
) -> None:
    _, nav = evaluated
    f, d = nav["filter"], nav["dead_reckoning"]
    assert isinstance(f, dict)
    assert isinstance(d, dict)
    assert f["counts"]["filter"]["relative_pose"]["accepted"] > 10
    assert f["ate_rmse_m"] < d["ate_rmse_m"]
    assert f["yaw_drift_deg_per_100m"] < d["yaw_drift_deg_per_100m"]
    assert f["depth_rmse_m"] < 0.1


def test_sensor_faults_are_gated_counted_and_survived(tmp_path: Path) -> None:
    """The simulator's fault models (missions/sim/faulty_sensors.yaml: sonar dropouts,
    spurious echoes and a 30 s outage, IMU spikes, pressure spikes and NaNs) go through
    the pipeline: each is rejected and counted, nothing turns NaN, and the filter still
    beats dead reckoning by far once the sonar is back."""
    import numpy as np

    from hil.simulator import SimulatorConfig
    from minefish.core.yamlio import load_yaml_model

    repo = Path(__file__).resolve().parent.parent
    config = load_yaml_model(repo / "missions" / "sim" / "faulty_sensors.yaml", SimulatorConfig)
    world = build_mine(MineSpec(seed=2, target_length_m=300.0, resolution_m=0.25))
    simulate(
        world, tmp_path / "run.mcap", seed=5, route="auto", config=config, max_sim_time_s=220.0
    )
    from minefish.apps.navigation_eval import evaluate_log

    result = evaluate_log(tmp_path / "run.mcap")
    counts = result["filter"]["counts"]
    assert counts["filter"]["imu"]["rejected_gate"] > 0  # spikes
    assert counts["filter"]["depth"]["rejected_gate"] > 0  # pressure outliers
    assert counts["filter"]["depth"]["rejected_invalid"] > 0  # NaN readings
    assert counts["assembler"]["gaps"] >= 1  # the outage
    assert counts["assembler"]["no_echo"] > 0  # dropouts
    for track in result["_tracks"].values():
        _, xyz, yaw, cov = track.arrays()
        assert np.all(np.isfinite(xyz))
        assert np.all(np.isfinite(yaw))
        assert np.all(np.isfinite(cov))
    f, d = result["filter"], result["dead_reckoning"]
    assert f["ate_rmse_m"] < 0.5 * d["ate_rmse_m"]
    assert f["yaw_drift_deg_per_100m"] < 2.0
    assert f["depth_rmse_m"] < 0.1


def test_in_a_cave_the_profiling_sonar_holds_the_track_better_than_the_plane(
    tmp_path: Path,
) -> None:
    """A short descending cave: with the 3-D registration against the profiling sonar's
    swept surface (used where the planar fit's residuals show the slices differ) the
    filter's track is better than with planar scan matching alone."""
    from hil.log.mcap_log import read_messages
    from hil.world.cave import CaveSpec, build_cave
    from minefish.apps.navigation_eval import trajectory_metrics
    from minefish.vehicle.messages import GroundTruth
    from minefish.vehicle.poses import euler_from_q_wxyz
    from navigation.pipeline import SENSOR_TOPICS, run_navigation

    log = tmp_path / "cave.mcap"
    spec = CaveSpec(seed=1, target_length_m=250, branches=1, loops=0, chambers=0)
    simulate(build_cave(spec), log, seed=1, route="auto", max_sim_time_s=400)
    truth: list[GroundTruth] = []
    sensors: list[object] = []
    for m in read_messages(log, topics=[GroundTruth.topic, *SENSOR_TOPICS]):
        (truth.append(m) if isinstance(m, GroundTruth) else sensors.append(m))
    gt_t = np.array([m.stamp_ns for m in truth])
    gt_xyz = np.array([m.position_world for m in truth])
    gt_yaw = np.array([euler_from_q_wxyz(m.q_wxyz)[2] for m in truth])
    start = (*gt_xyz[0], gt_yaw[0])
    figures: dict[bool, dict[str, float]] = {}
    for profiles in (True, False):
        track = run_navigation(sensors, start, profile_matching=profiles)
        t, xyz, yaw, cov = track.arrays()
        scored = trajectory_metrics(t, xyz, yaw, gt_t, gt_xyz, gt_yaw, cov)
        figures[profiles] = {k: float(v) for k, v in scored.items() if v is not None}
        if profiles:
            assert track.counts["registrations"]["profile"] > 10
            assert track.counts["profiles"]["rings"] > 100
        else:
            assert track.counts["registrations"]["profile"] == 0
    assert figures[True]["ate_rmse_m"] < figures[False]["ate_rmse_m"]
    assert figures[True]["drift_percent_of_distance"] < figures[False]["drift_percent_of_distance"]
    assert figures[True]["nees_within_bounds_fraction"] > 0.7

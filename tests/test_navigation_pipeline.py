"""``minefish eval navigation`` end to end on a short simulated run in a mine."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.run_sim import simulate
from hil.world.mine import MineSpec, build_mine
from navigation.pipeline import write_evaluation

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

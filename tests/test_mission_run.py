"""One short mission end to end: undock, explore a small mine with a loop, close the
loop, come home and dock; the log, the summary and the map; and the same again
byte for byte."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from conftest import BackgroundRun
from mcap.reader import make_reader

from hil.log.mcap_log import read_messages
from minefish.apps.cli import main
from minefish.apps.mission import load_mission
from minefish.apps.run import OUTCOMES, run_mission
from minefish.vehicle.messages import GroundTruth, RadialSonarScan

MISSIONS = Path(__file__).resolve().parents[1] / "missions"
SUMMARY_KEYS = {
    "outcome",
    "docked",
    "final_distance_to_tether_m",
    "explored_length_m",
    "ground_truth_length_m",
    "loop_closures_true",
    "loop_closures_false",
    "map_matches_ground_truth",
    "sim_time_s",
    "wall_time_s",
    "seed",
    "mission",
}


@pytest.fixture(scope="module")
def short_run(short_loop_cli_run: BackgroundRun) -> tuple[Path, dict[str, Any]]:
    out = short_loop_cli_run.wait()  # `minefish run` in a process of its own (conftest.py)
    return out, json.loads((out / "summary.json").read_text())


def test_the_short_mission_explores_closes_its_loop_and_docks(
    short_run: tuple[Path, dict[str, Any]],
) -> None:
    _, s = short_run
    assert set(s) >= SUMMARY_KEYS
    assert s["outcome"] in OUTCOMES
    assert s["outcome"] == "docked"
    assert s["docked"] is True
    assert s["final_distance_to_tether_m"] <= 0.5
    assert s["explored_length_m"] >= 0.9 * s["ground_truth_length_m"]
    assert s["loop_closures_true"] >= 1
    assert s["loop_closures_false"] == 0
    assert s["map_matches_ground_truth"] is True, s["map_match_detail"]
    assert s["collisions"] == 0
    assert s["false_places"] == 0
    assert s["fixes_scored"] >= 1  # every accepted pose fix scored against the truth
    assert s["false_fixes"] == 0, s["false_fix_list"]
    assert s["final_speed_mps"] <= 0.1
    assert s["at_rest_s"] >= 3.0
    assert s["mission"]["name"] == "short-loop"
    assert s["sim_time_s"] < load_mission(MISSIONS / "short_loop.yaml").mission.limits.duration_s


def test_docked_is_strict_the_truth_at_rest_within_the_tolerance() -> None:
    """The agent's own flag is not enough: docked is the true distance, the true speed
    and a rest of 3 s at the end."""
    from types import SimpleNamespace

    import py_trees

    from minefish.apps.run import _outcome

    agent = SimpleNamespace(
        docked=True,
        collisions=0,
        mission_plan=SimpleNamespace(dock=SimpleNamespace(tolerance_m=0.5)),
    )
    ok = py_trees.common.Status.SUCCESS
    assert _outcome(agent, 0.3, ok, False, 0.02, 10.0) == "docked"  # type: ignore[arg-type]
    assert _outcome(agent, 0.6, ok, False, 0.02, 10.0) == "returned_not_docked"  # type: ignore[arg-type]
    assert _outcome(agent, 0.3, ok, False, 0.15, 10.0) == "returned_not_docked"  # type: ignore[arg-type]
    assert _outcome(agent, 0.3, ok, False, 0.02, 1.0) == "returned_not_docked"  # type: ignore[arg-type]
    agent.docked = False
    assert _outcome(agent, 0.3, ok, False, 0.0, 10.0) == "returned_not_docked"  # type: ignore[arg-type]


def test_the_log_holds_sensors_estimates_map_events_and_tree(
    short_run: tuple[Path, dict[str, Any]],
) -> None:
    out, _ = short_run
    with (out / "log.mcap").open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic for c in summary.channels.values()}
        meta = {m.name for m in reader.iter_metadata()}
    for topic in (
        "/sensors/imu",
        "/sensors/depth",
        "/sensors/horizontal_sonar",
        "/sensors/radial_sonar",
        "/commands/thrusters",
        "/ground_truth/state",
        "/navigation/estimate",
        "/estimate/pose",
        "/map/graph",
        "/map/scene",
        "/autonomy/events",
        "/autonomy/tree",
        "/log",
    ):
        assert topic in topics, topic
    assert {"minefish.run", "minefish.mission"} <= meta
    # the sensor messages replay through the project's own reader
    kinds = {
        type(m)
        for m in read_messages(
            out / "log.mcap", topics=["/sensors/radial_sonar", "/ground_truth/state"]
        )
    }
    assert kinds == {RadialSonarScan, GroundTruth}
    with (out / "log.mcap").open("rb") as f:
        events = [
            json.loads(m.data)
            for _, _, m in make_reader(f).iter_messages(topics=["/autonomy/events"])
        ]
    kinds_seen = {e["kind"] for e in events}
    assert {"place", "loop_closure", "docked"} <= kinds_seen
    closure = next(e for e in events if e["kind"] == "loop_closure")
    assert closure["data"]["true"] is True
    assert {"mahalanobis2", "rms_m"} <= set(closure["data"])
    assert (out / "map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_same_mission_and_seed_give_the_same_files(
    short_run: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    out, first = short_run
    again = tmp_path / "again"  # in this process, the first was `minefish run` in another
    run_mission(load_mission(MISSIONS / "short_loop.yaml"), again)
    assert (again / "log.mcap").read_bytes() == (out / "log.mcap").read_bytes()
    assert (again / "map.png").read_bytes() == (out / "map.png").read_bytes()
    second = json.loads((again / "summary.json").read_text())
    for s in (first, second):  # the only wall-clock figures
        s.pop("wall_time_s")
        s.pop("realtime_factor")
    assert second == first


def test_cli_mission_check_tree_and_bad_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["mission", "check", str(MISSIONS / "short_loop.yaml")]) == 0
    assert "short-loop" in capsys.readouterr().out
    assert main(["-q", "tree", str(MISSIONS / "short_loop.yaml")]) == 0
    assert "guard" in capsys.readouterr().out
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nworld: {file: worlds/mine_small.yaml}\nplan:\n  - dock\n  - undock\n")
    assert main(["mission", "check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml" in err
    assert "plan" in err
    assert main(["-q", "run", str(bad), "--out", str(tmp_path / "o")]) == 2

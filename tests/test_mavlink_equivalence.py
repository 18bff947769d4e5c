"""``missions/short_loop.yaml`` in process and over MAVLink in lockstep (the simulator
in a subprocess on 127.0.0.1): the same mission, the same decisions, the same map.

What float32 allows. MAVLink's HIL messages are float32: every IMU, tilt and sonar
value and every thruster demand is rounded to 2^-24 relative (6e-8): 1.2e-6 m on a
20 m range, 6e-10 rad/s on a 0.01 rad/s gyro reading, 4e-9 on a thruster demand
(sonar head angles and the pressure reading travel exactly, see hil/mavlink/codec.py).
The filter averages ranges (no growth) and integrates the gyro (6e-10 rad/s over
150 s: 1e-7 rad), and the vehicle, driven by commands that differ by as little, moves
apart by micrometres. So as long as both runs measure the same world up to float32,
their estimates agree to ~1e-5 m and ~1e-6 rad; the test allows 1e-4 m and 1e-5 rad,
ten times that and ten thousand times below what any wrong unit, frame or lost message
gives.

What it does not. The vehicle's pressure sensor quantises to 20 Pa (2 mm of water):
micrometres of depth difference eventually put one reading a quantum apart, the depth
estimate steps by a millimetre, and from there the runs take different (equally good)
discrete decisions - scan-matching correspondences, when a place is reached, whether a
place seen before is recognised - measured here: the first such step around 150 s of
sim time, places reached seconds apart later on, and in some builds of the autonomy one
run failing to recognise a junction it came back to (an ``unexpected_place``, added to
its map again). The float32 window is found from the logged depth readings themselves
and must last at least 60 s. After it the runs are two runs of the same mission:
compared by outcome, loop closures, the map (but for places one run did not
recognise), the true places found and the estimated tracks' geometry (the same tunnels
to within the estimation error), not step by step. That MAVLink itself adds nothing but
float32 is shown exactly in test_mavlink_link.py: over TCP is the in-process run through
the same codec, message for message.
"""

from __future__ import annotations

import collections
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import BackgroundRun
from mcap.reader import make_reader
from scipy.spatial import cKDTree

from minefish.apps.hil_run import run_hil_mission
from minefish.apps.mission import load_mission

MISSION = Path(__file__).resolve().parents[1] / "missions" / "short_loop.yaml"
XY_TOL_M, Z_TOL_M, YAW_TOL_RAD = 1e-4, 1e-4, 1e-5
MIN_WINDOW_S = 60.0
HALF_QUANTUM_PA = 10.0


def _topic(run: Path, topic: str) -> list[dict[str, Any]]:
    with (run / "log.mcap").open("rb") as f:
        return [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=[topic])]


@pytest.fixture(scope="module")
def runs(
    tmp_path_factory: pytest.TempPathFactory, short_loop_cli_run: BackgroundRun
) -> tuple[Path, Path, dict[str, Any]]:
    hil_dir = tmp_path_factory.mktemp("equivalence") / "mavlink"
    # the in-process reference (tests/conftest.py) runs in its own process, alongside
    _, figures = run_hil_mission(load_mission(MISSION), hil_dir, spawn=True)
    ref_dir = short_loop_cli_run.wait()
    return ref_dir, hil_dir, figures


def test_the_link_ran_the_whole_mission_in_lockstep(
    runs: tuple[Path, Path, dict[str, Any]],
) -> None:
    _, hil, figures = runs
    c = figures["link"]["counts"]
    s = json.loads((hil / "summary.json").read_text())
    assert c["steps"] == round(s["sim_time_s"] * 10)
    assert c.get("bad_crc", 0) == 0
    assert c.get("message_count_mismatch", 0) == 0
    assert figures["simulator"]["counts"]["steps"] == c["steps"]
    with (hil / "log.mcap").open("rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["minefish.link"]["mode"] == "lockstep"
    assert meta["minefish.link"]["sim_config_matches"] == "true"


def test_same_outcome_and_loop_closures(runs: tuple[Path, Path, dict[str, Any]]) -> None:
    ref, hil, _ = runs
    a, b = (json.loads((d / "summary.json").read_text()) for d in (ref, hil))
    assert a["outcome"] == b["outcome"] == "docked"
    for key in ("loop_closures_true", "loop_closures_false", "collisions"):
        assert a[key] == b[key], key
    # the sensors reached the filter at the same rates (none lost, none twice)
    for sensor in ("imu", "depth", "tilt", "command"):
        n, m = (s["navigation"]["filter"][sensor]["accepted"] / s["sim_time_s"] for s in (a, b))
        assert abs(n - m) <= 0.001 * n, sensor


def test_same_topological_map_but_for_places_not_recognised(
    runs: tuple[Path, Path, dict[str, Any]],
) -> None:
    """The same places of the same kinds and the same tunnels between them - except a
    place one run did not recognise when it came back to it: the agent then logs an
    ``unexpected_place`` and adds the place again (with its tunnel). Recognising a place
    is a threshold decision, one of those float32 can tip (module docstring); a place
    missing, or one of another kind, or found where the other run found none, fails."""
    ref, hil = runs[0], runs[1]
    summaries = [json.loads((r / "summary.json").read_text()) for r in (ref, hil)]
    unexpected = [s["counts"]["unexpected_places"] for s in summaries]
    maps = [_topic(r, "/map/graph")[-1] for r in (ref, hil)]
    kinds = [collections.Counter(n["kind"] for n in g["nodes"]) for g in maps]
    places = [{k: v for k, v in c.items() if k != "landmark"} for c in kinds]
    extra = collections.Counter(places[1])
    extra.subtract(places[0])
    assert sum(v for v in extra.values() if v > 0) <= unexpected[1], (places, unexpected)
    assert sum(-v for v in extra.values() if v < 0) <= unexpected[0], (places, unexpected)
    edges = [len(g["edges"]) for g in maps]
    assert edges[0] - unexpected[0] <= edges[1] <= edges[0] + unexpected[1], edges
    assert maps[0]["loop_closures"] == maps[1]["loop_closures"]
    # landmarks are slide images laid every 2 m of new tunnel: as many, give or take
    # the metres one run's path differs from the other's
    la, lb = kinds[0]["landmark"], kinds[1]["landmark"]
    assert abs(la - lb) <= max(3, 0.1 * la)

    # the same true places were found, in the same order of first discovery, and the
    # loop closed on the same one
    def found(run: Path) -> tuple[list[Any], list[Any]]:
        events = _topic(run, "/autonomy/events")
        places = [e["data"].get("true_node") for e in events if e["kind"] == "place"]
        closures = [e["data"].get("true") for e in events if e["kind"] == "loop_closure"]
        return list(dict.fromkeys(places)), closures

    assert found(ref) == found(hil)


def test_estimates_agree_within_float32_while_both_runs_measure_the_same_world(
    runs: tuple[Path, Path, dict[str, Any]],
) -> None:
    ref, hil = runs[0], runs[1]
    depth = [_topic(r, "/sensors/depth") for r in (ref, hil)]
    end_ns = next(
        (
            a["stamp_ns"]
            for a, b in zip(depth[0], depth[1], strict=False)
            if abs(a["pressure_pa"] - b["pressure_pa"]) >= HALF_QUANTUM_PA
        ),
        depth[0][-1]["stamp_ns"],
    )
    assert end_ns >= MIN_WINDOW_S * 1e9, (
        f"a pressure reading a quantum apart after only {end_ns / 1e9:.1f} s"
    )
    est = [
        [e for e in _topic(r, "/navigation/estimate") if e["stamp_ns"] < end_ns] for r in (ref, hil)
    ]
    assert len(est[0]) == len(est[1]) >= MIN_WINDOW_S * 10
    worst = dict.fromkeys(("x", "y", "z", "yaw"), 0.0)
    for a, b in zip(est[0], est[1], strict=True):
        assert a["stamp_ns"] == b["stamp_ns"]
        for k in worst:
            worst[k] = max(worst[k], abs(a[k] - b[k]))
    assert max(worst["x"], worst["y"]) <= XY_TOL_M, worst
    assert worst["z"] <= Z_TOL_M, worst
    assert worst["yaw"] <= YAW_TOL_RAD, worst


def test_estimated_tracks_follow_the_same_tunnels_all_mission(
    runs: tuple[Path, Path, dict[str, Any]],
) -> None:
    ref, hil = runs[0], runs[1]
    tracks = [
        np.array([[e["x"], e["y"], e["z"]] for e in _topic(r, "/navigation/estimate")])
        for r in (ref, hil)
    ]
    for a, b in (tracks, tracks[::-1]):
        d = cKDTree(b).query(a)[0]
        assert np.percentile(d, 95) <= 1.0, np.percentile(d, 95)
        assert d.max() <= 2.5, d.max()


TRUTH_KEYS = frozenset(
    {"true_node_distance_m", "fix_error_before_m", "fix_error_after_m", "fix_false"}
)
"""What the scoring adds to an event from the ground truth's position."""


def _without_truth(event: dict[str, Any]) -> dict[str, Any]:
    """An event without what the ground truth adds for scoring (the truth crosses
    MAVLink as HIL_STATE_QUATERNION, to a centimetre)."""
    data = {k: v for k, v in event["data"].items() if k not in TRUTH_KEYS}
    return {**event, "data": data}


def test_the_whole_mission_is_the_same_bit_for_bit(
    runs: tuple[Path, Path, dict[str, Any]],
) -> None:
    """The simulator reports, and the controller commands, at the precision MAVLink
    carries (float32 where MAVLink is; ``minefish.vehicle.messages.as_reported``), so the link loses
    nothing: every command, estimate, map update, event and tree status of the whole
    mission is the same in process and over MAVLink."""
    ref, hil = runs[0], runs[1]
    for topic in ("/commands/thrusters", "/navigation/estimate", "/map/graph", "/autonomy/tree"):
        a, b = _topic(ref, topic), _topic(hil, topic)
        assert len(a) == len(b), topic
        first = next((i for i, (x, y) in enumerate(zip(a, b, strict=True)) if x != y), None)
        assert first is None, (topic, a[first] if first is not None else None, b[first])
    ea = [_without_truth(e) for e in _topic(ref, "/autonomy/events")]
    eb = [_without_truth(e) for e in _topic(hil, "/autonomy/events")]
    assert ea == eb

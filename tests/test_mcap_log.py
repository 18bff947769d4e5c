"""MCAP recording and reading: round trips, determinism, Foxglove channels, crash safety."""

from __future__ import annotations

import base64
import dataclasses
import json
import math
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from hil.log.mcap_log import (
    RECORDER_METADATA_NAME,
    LogError,
    McapRecorder,
    read_messages,
    read_metadata,
    summary,
)
from minefish.core.errors import InvalidInputError
from minefish.core.numeric_env import NUMERIC_ENV_METADATA, numeric_environment
from minefish.vehicle.messages import (
    MESSAGE_TYPES,
    CollisionEvent,
    CurrentTruth,
    DepthSample,
    GroundTruth,
    HorizontalSonarBeam,
    ImuSample,
    Message,
    RadialSonarScan,
    SensorFault,
    ThrusterCommand,
    TiltSample,
)

S = 1_000_000_000


def one_of_each() -> list[Message]:
    """One message of every type, with awkward values (NaN, inf, -0.0, big ints)."""
    return [
        ImuSample(1, np.array([0.1, -0.0, 9.80665]), np.array([1e-300, -2.5, 3.0])),
        DepthSample(2, 101_325.0 + 1e-9, 12.345678901234567),
        TiltSample(3, -0.0, 1.5707963267948966),
        HorizontalSonarBeam(4, 0.25, math.nan, 0.0, 30.0),
        RadialSonarScan(
            5,
            np.array([2**62, 3, 4], dtype=np.int64),
            np.array([0.0, 2.0943951023931953, 4.1887902047863905]),
            np.array([1.25, math.nan, math.inf]),
            20.0,
        ),
        GroundTruth(
            6,
            np.array([1.0, 2.0, -3.5]),
            np.array([0.7071067811865476, 0.0, 0.0, 0.7071067811865475]),
            np.array([0.3, 0.0, -0.1]),
            np.array([0.0, 0.0, 0.05]),
            17.25,
        ),
        ThrusterCommand(7, 1.0, -1.0, 0.5, -0.125),
        CollisionEvent(8, np.array([4.0, 5.0, -6.0]), 0.42),
        SensorFault(9, "depth", "reading out of range", {"value": -math.inf, "limit": 300.0}),
        CurrentTruth(10, np.array([0.05, -0.0, 1e-3])),
    ]


def same_float(a: float, b: float) -> bool:
    return bool(np.float64(a).view(np.int64) == np.float64(b).view(np.int64)) or (
        math.isnan(a) and math.isnan(b)
    )


def assert_same_message(got: object, want: object) -> None:
    """Field by field: exact types, exact floats (sign of zero too), exact arrays."""
    assert type(got) is type(want)
    for f in dataclasses.fields(want):  # type: ignore[arg-type]
        g, w = getattr(got, f.name), getattr(want, f.name)
        where = f"{type(want).__name__}.{f.name}"
        if isinstance(w, np.ndarray):
            assert isinstance(g, np.ndarray), where
            expected_dtype = np.int64 if w.dtype.kind in "iu" else np.float64
            assert g.dtype == expected_dtype, where
            assert g.shape == w.shape, where
            assert np.array_equal(g, w, equal_nan=True), where
            if g.dtype.kind == "f":
                assert np.array_equal(np.signbit(g), np.signbit(w)), where
        elif isinstance(w, bool | int | str):
            assert type(g) is type(w), where
            assert g == w, where
        elif isinstance(w, float):
            assert type(g) is float, where
            assert same_float(g, w), where
        elif isinstance(w, dict):
            assert isinstance(g, dict), where
            assert g.keys() == w.keys(), where
            assert all(same_float(g[k], w[k]) for k in w), where
        else:
            raise AssertionError(f"{where}: unexpected field type {type(w)}")


def record(path: Path, messages: list[Message], **kwargs: Any) -> None:
    with McapRecorder(path, **kwargs) as rec:
        for m in messages:
            rec.write(m)


# --------------------------------------------------------------------------------------
# A tiny JSON Schema validator for the subset the log's schemas use
# --------------------------------------------------------------------------------------

KEYWORDS = {
    "$schema",
    "$comment",
    "title",
    "description",
    "type",
    "properties",
    "required",
    "additionalProperties",
    "items",
    "anyOf",
    "oneOf",
    "const",
    "enum",
    "minimum",
    "maximum",
    "contentEncoding",
}
JSON_TYPES = {"object", "array", "string", "number", "integer", "boolean", "null"}


def check_schema(schema: Any, at: str = "#") -> None:
    """The schema uses only known keywords, with values of the right shape."""
    assert isinstance(schema, dict), at
    assert set(schema) <= KEYWORDS, f"{at}: unknown keywords {set(schema) - KEYWORDS}"
    if "type" in schema:
        types = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
        assert set(types) <= JSON_TYPES, at
    for name, sub in schema.get("properties", {}).items():
        check_schema(sub, f"{at}/properties/{name}")
    if isinstance(schema.get("additionalProperties"), dict):
        check_schema(schema["additionalProperties"], f"{at}/additionalProperties")
    if "items" in schema:
        check_schema(schema["items"], f"{at}/items")
    for key in ("anyOf", "oneOf"):
        for i, sub in enumerate(schema.get(key, [])):
            check_schema(sub, f"{at}/{key}/{i}")
    if "required" in schema:
        assert set(schema["required"]) <= set(schema.get("properties", {})), at
    if "contentEncoding" in schema:
        assert schema["contentEncoding"] == "base64", at


def is_type(value: Any, t: str) -> bool:
    if t == "integer":
        return isinstance(value, int) and not isinstance(value, bool)
    if t == "number":
        return isinstance(value, int | float) and not isinstance(value, bool)
    return isinstance(
        value,
        {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None)}[t],
    )


def errors(value: Any, schema: dict[str, Any], at: str = "$") -> list[str]:
    out: list[str] = []
    if "type" in schema:
        types = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
        if not any(is_type(value, t) for t in types):
            return [f"{at}: {value!r:.40} is not of type {types}"]
    if "const" in schema and not (value == schema["const"] and type(value) is int):
        out.append(f"{at}: {value!r} != const {schema['const']!r}")
    if "enum" in schema and value not in schema["enum"]:
        out.append(f"{at}: {value!r} not in {schema['enum']}")
    if "minimum" in schema and is_type(value, "number") and value < schema["minimum"]:
        out.append(f"{at}: {value} < {schema['minimum']}")
    if "maximum" in schema and is_type(value, "number") and value > schema["maximum"]:
        out.append(f"{at}: {value} > {schema['maximum']}")
    if "anyOf" in schema and all(errors(value, s, at) for s in schema["anyOf"]):
        out.append(f"{at}: matches none of anyOf")
    if "oneOf" in schema and sum(not errors(value, s, at) for s in schema["oneOf"]) != 1:
        out.append(f"{at}: does not match exactly one of oneOf")
    if schema.get("contentEncoding") == "base64":
        try:
            base64.b64decode(value, validate=True)
        except ValueError:
            out.append(f"{at}: not base64")
    if isinstance(value, dict):
        props = schema.get("properties", {})
        out += [f"{at}: lacks {k!r}" for k in schema.get("required", []) if k not in value]
        for k, v in value.items():
            if k in props:
                out += errors(v, props[k], f"{at}.{k}")
            elif schema.get("additionalProperties") is False:
                out.append(f"{at}: unexpected property {k!r}")
            elif isinstance(schema.get("additionalProperties"), dict):
                out += errors(v, schema["additionalProperties"], f"{at}.{k}")
    if isinstance(value, list) and "items" in schema:
        for i, v in enumerate(value):
            out += errors(v, schema["items"], f"{at}[{i}]")
    return out


def channels_and_payloads(path: Path) -> dict[str, tuple[str, dict[str, Any], list[Any]]]:
    """topic -> (schema name, registered schema, decoded JSON payloads), checking encodings."""
    out: dict[str, tuple[str, dict[str, Any], list[Any]]] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            assert schema is not None
            assert schema.encoding == "jsonschema"
            assert channel.message_encoding == "json"
            entry = out.setdefault(channel.topic, (schema.name, json.loads(schema.data), []))
            assert entry[0] == schema.name
            assert message.log_time == message.publish_time
            entry[2].append(json.loads(message.data))
    return out


def test_validator_can_fail() -> None:
    schema = {
        "type": "object",
        "properties": {
            "a": {"type": "integer", "minimum": 0},
            "b": {"type": "array", "items": {"type": "number"}},
            "c": {"oneOf": [{"const": 0}, {"const": 1}]},
        },
        "required": ["a"],
        "additionalProperties": False,
    }
    check_schema(schema)
    assert errors({"a": 1, "b": [1.5, 2], "c": 1}, schema) == []
    assert errors({"b": []}, schema)  # lacks a
    assert errors({"a": -1}, schema)
    assert errors({"a": 1.5}, schema)
    assert errors({"a": True}, schema)
    assert errors({"a": 1, "b": ["x"]}, schema)
    assert errors({"a": 1, "c": 2}, schema)
    assert errors({"a": 1, "zzz": 0}, schema)
    with pytest.raises(AssertionError):
        check_schema({"type": "object", "propertees": {}})


# --------------------------------------------------------------------------------------
# Round trips and determinism
# --------------------------------------------------------------------------------------


def test_round_trip_one_of_every_message_type(tmp_path: Path) -> None:
    messages = one_of_each()
    assert {type(m) for m in messages} == set(MESSAGE_TYPES)
    path = tmp_path / "run.mcap"
    record(path, messages)
    got = list(read_messages(path))
    assert len(got) == len(messages)
    for g, w in zip(got, messages, strict=True):
        assert_same_message(g, w)
    assert not (tmp_path / "run.mcap.partial").exists()


def test_reading_only_some_topics(tmp_path: Path) -> None:
    messages = one_of_each()
    path = tmp_path / "run.mcap"
    record(path, messages)
    wanted = {RadialSonarScan.topic, DepthSample.topic}
    got = list(read_messages(path, topics=wanted))
    assert [type(m) for m in got] == [type(m) for m in messages if m.topic in wanted]
    assert list(read_messages(path, topics=[])) == []


def test_comparison_helper_notices_differences() -> None:
    a = one_of_each()[4]
    assert isinstance(a, RadialSonarScan)
    with pytest.raises(AssertionError):
        assert_same_message(dataclasses.replace(a, ranges_m=np.array([1.25, 0.0, math.inf])), a)
    with pytest.raises(AssertionError):
        assert_same_message(dataclasses.replace(a, max_range_m=20.000000000000004), a)
    with pytest.raises(AssertionError):
        assert_same_message(dataclasses.replace(a, stamp_ns=5.0), a)  # type: ignore[arg-type]


def test_messages_come_back_in_log_time_order_across_chunks(tmp_path: Path) -> None:
    stamps = [50, 10, 40, 10, 30, 20, 0]
    messages: list[Message] = [DepthSample(t, float(i), float(t)) for i, t in enumerate(stamps)]
    path = tmp_path / "order.mcap"
    record(path, messages, chunk_size=64)  # a chunk every message or two
    got = list(read_messages(path))
    assert [m.stamp_ns for m in got] == sorted(stamps)
    # equal stamps keep file order
    assert [m.pressure_pa for m in got if m.stamp_ns == 10] == [1.0, 3.0]  # type: ignore[union-attr]


def test_identical_recordings_are_byte_identical(tmp_path: Path) -> None:
    def run(path: Path, last_depth: float) -> bytes:
        with McapRecorder(path, metadata={"run": {"seed": "7"}}, chunk_size=256) as rec:
            for m in one_of_each():
                rec.write(m)
            rec.write_pose(10, [1.0, 2.0, 3.0], [1.0, 0.0, 0.0, 0.0])
            rec.write_point_cloud(11, np.arange(12.0).reshape(4, 3), "/sonar/points")
            rec.write_log(12, 2, "done", "test")
            rec.write(DepthSample(13, 1.0, last_depth))
        return path.read_bytes()

    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    first = run(tmp_path / "a" / "run.mcap", 1.0)
    assert first == run(tmp_path / "b" / "other_name.mcap", 1.0)
    assert first != run(tmp_path / "a" / "run.mcap", 1.5)


def test_metadata_round_trip_and_summary(tmp_path: Path) -> None:
    meta = {
        "run": {"seed": "42", "minefish_version": "0.1.0"},
        "world": {"spec": json.dumps({"tubes": [[0, 0, 0, 10, 0, 0]]}), "name": "straight"},
        "sensors": {},
    }
    path = tmp_path / "meta.mcap"
    with McapRecorder(path, metadata=meta) as rec:
        rec.add_metadata("late", {"note": "added after messages"})
        for m in one_of_each():
            rec.write(m)
        rec.write_log(20, 3, "warn", "nav")
    got = read_metadata(path)
    assert list(got) == [
        RECORDER_METADATA_NAME,
        NUMERIC_ENV_METADATA,
        "run",
        "world",
        "sensors",
        "late",
    ]
    assert got[RECORDER_METADATA_NAME]["minefish_version"] == "0.1.0"
    assert got[NUMERIC_ENV_METADATA] == numeric_environment()
    assert {"machine", "cpu_model", "numpy", "scipy", "numba", "blas", "python"} <= set(
        got[NUMERIC_ENV_METADATA]
    )
    assert {k: got[k] for k in meta} == meta
    assert got["late"] == {"note": "added after messages"}

    s = summary(path)
    assert s["complete"] is True
    assert s["library"] == "minefish/0.1.0"
    assert s["metadata"] == list(got)
    assert s["start_ns"] == 1
    assert s["end_ns"] == 20
    assert s["message_count"] == len(MESSAGE_TYPES) + 1
    assert s["message_counts"] == {**{c.topic: 1 for c in MESSAGE_TYPES}, "/log": 1}  # type: ignore[attr-defined]
    assert s["schemas"]["/sensors/imu"] == "minefish.ImuSample"
    assert s["schemas"]["/log"] == "foxglove.Log"


def test_bad_metadata_is_refused(tmp_path: Path) -> None:
    with pytest.raises(LogError, match="strings"):
        McapRecorder(tmp_path / "a.mcap", metadata={"run": {"seed": 1}})  # type: ignore[dict-item]
    with pytest.raises(LogError, match="reserved"):
        McapRecorder(tmp_path / "b.mcap", metadata={RECORDER_METADATA_NAME: {}})
    with (
        McapRecorder(tmp_path / "c.mcap", metadata={"run": {}}) as rec,
        pytest.raises(LogError, match="already written"),
    ):
        rec.add_metadata("run", {"seed": "1"})


# --------------------------------------------------------------------------------------
# Schemas: the minefish ones and the Foxglove ones
# --------------------------------------------------------------------------------------


def test_minefish_channels_carry_valid_schemas(tmp_path: Path) -> None:
    path = tmp_path / "schemas.mcap"
    record(path, one_of_each())
    found = channels_and_payloads(path)
    assert set(found) == {c.topic for c in MESSAGE_TYPES}  # type: ignore[attr-defined]
    for cls in MESSAGE_TYPES:
        name, schema, payloads = found[cls.topic]  # type: ignore[attr-defined]
        assert name == f"minefish.{cls.__name__}"
        assert schema["title"] == name
        check_schema(schema)
        assert list(schema["properties"]) == [f.name for f in dataclasses.fields(cls)]
        assert schema["properties"]["stamp_ns"]["type"] == "integer"
        for p in payloads:
            assert errors(p, schema) == [], (name, p)
        # the schema is strict enough to catch a broken payload
        assert errors({**payloads[0], "stamp_ns": 1.5}, schema)
        assert errors({k: v for k, v in payloads[0].items() if k != "stamp_ns"}, schema)
    scan = found["/sensors/radial_sonar"][2][0]
    assert scan["ranges_m"] == [1.25, None, "Infinity"]  # JSON has no NaN or infinity
    assert scan["beam_stamps_ns"][0] == 2**62


# Property names of Foxglove's published JSON schemas (github.com/foxglove/schemas,
# schemas/jsonschema/*.json), for the messages minefish writes.
TIME = {"sec", "nsec"}
VECTOR3 = {"x", "y", "z"}
QUATERNION = {"x", "y", "z", "w"}
POSE = {"position", "orientation"}
COLOR = {"r", "g", "b", "a"}
FOXGLOVE_PROPERTIES = {
    "foxglove.PoseInFrame": {"timestamp", "frame_id", "pose"},
    "foxglove.FrameTransform": {
        "timestamp",
        "parent_frame_id",
        "child_frame_id",
        "translation",
        "rotation",
    },
    "foxglove.PointCloud": {"timestamp", "frame_id", "pose", "point_stride", "fields", "data"},
    "foxglove.SceneUpdate": {"deletions", "entities"},
    "foxglove.Log": {"timestamp", "level", "message", "name", "file", "line"},
}
SCENE_ENTITY = {
    "timestamp",
    "frame_id",
    "id",
    "lifetime",
    "frame_locked",
    "metadata",
    "arrows",
    "cubes",
    "spheres",
    "cylinders",
    "lines",
    "triangles",
    "texts",
    "models",
}
LINE_PRIMITIVE = {
    "type",
    "pose",
    "thickness",
    "scale_invariant",
    "points",
    "color",
    "colors",
    "indices",
}


def write_foxglove_sample(path: Path, points: np.ndarray, polylines: list[np.ndarray]) -> None:
    with McapRecorder(path) as rec:
        rec.write(ImuSample(0, np.zeros(3), np.zeros(3)))
        rec.write_pose(1_500_000_000, [1.0, 2.0, -3.0], [0.9, 0.1, 0.2, 0.3])
        rec.write_transform(2 * S + 7, "world", "base_link", [4.0, 5.0, -6.0], [1.0, 0, 0, 0])
        rec.write_point_cloud(3 * S, points, "/sonar/points")
        rec.write_scene_lines(4 * S, "/world/tunnels", "graph", polylines, (1, 0.5, 0, 1), 0.2)
        rec.write_log(5 * S, 4, "collision", "sim", file="sim.py", line=12)


def test_foxglove_channels(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    points = rng.normal(size=(17, 3)) * 10.0
    polylines = [np.array([[0.0, 0.0, -1.0], [10.0, 0.0, -1.0]]), rng.normal(size=(5, 3))]
    path = tmp_path / "viz.mcap"
    write_foxglove_sample(path, points, polylines)
    found = channels_and_payloads(path)
    expected_topics = {
        "/ground_truth/pose": "foxglove.PoseInFrame",
        "/tf": "foxglove.FrameTransform",
        "/sonar/points": "foxglove.PointCloud",
        "/world/tunnels": "foxglove.SceneUpdate",
        "/log": "foxglove.Log",
    }
    for topic, name in expected_topics.items():
        got_name, schema, payloads = found[topic]
        assert got_name == name
        assert schema["title"] == name
        check_schema(schema)
        assert set(schema["properties"]) == FOXGLOVE_PROPERTIES[name]
        assert len(payloads) == 1
        assert set(payloads[0]) == FOXGLOVE_PROPERTIES[name]
        assert errors(payloads[0], schema) == [], (name, errors(payloads[0], schema))
        if "timestamp" in payloads[0]:
            assert set(payloads[0]["timestamp"]) == TIME

    pose = found["/ground_truth/pose"][2][0]
    assert pose["timestamp"] == {"sec": 1, "nsec": 500_000_000}
    assert pose["frame_id"] == "world"
    assert set(pose["pose"]) == POSE
    assert pose["pose"]["position"] == {"x": 1.0, "y": 2.0, "z": -3.0}
    assert pose["pose"]["orientation"] == {"x": 0.1, "y": 0.2, "z": 0.3, "w": 0.9}

    tf = found["/tf"][2][0]
    assert tf["timestamp"] == {"sec": 2, "nsec": 7}
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("world", "base_link")
    assert set(tf["translation"]) == VECTOR3
    assert set(tf["rotation"]) == QUATERNION
    assert tf["rotation"]["w"] == 1.0

    cloud = found["/sonar/points"][2][0]
    assert cloud["point_stride"] == 12
    assert cloud["fields"] == [
        {"name": "x", "offset": 0, "type": 7},
        {"name": "y", "offset": 4, "type": 7},
        {"name": "z", "offset": 8, "type": 7},
    ]
    assert found["/sonar/points"][1]["properties"]["data"]["contentEncoding"] == "base64"
    decoded = np.frombuffer(base64.b64decode(cloud["data"]), dtype="<f4").reshape(-1, 3)
    assert np.array_equal(decoded, points.astype(np.float32))

    scene = found["/world/tunnels"][2][0]
    assert scene["deletions"] == []
    (entity,) = scene["entities"]
    assert set(entity) == SCENE_ENTITY
    assert entity["id"] == "graph"
    assert entity["lifetime"] == {"sec": 0, "nsec": 0}
    assert len(entity["lines"]) == len(polylines)
    for line, want in zip(entity["lines"], polylines, strict=True):
        assert set(line) == LINE_PRIMITIVE
        assert line["type"] == 0  # LINE_STRIP
        assert line["thickness"] == 0.2
        assert line["color"] == {"r": 1.0, "g": 0.5, "b": 0.0, "a": 1.0}
        assert set(line["color"]) == COLOR
        pts = np.array([[p["x"], p["y"], p["z"]] for p in line["points"]])
        assert np.array_equal(pts, want)

    log = found["/log"][2][0]
    assert log == {
        "timestamp": {"sec": 5, "nsec": 0},
        "level": 4,
        "message": "collision",
        "name": "sim",
        "file": "sim.py",
        "line": 12,
    }

    # read_messages skips the foxglove channels
    assert [type(m) for m in read_messages(path)] == [ImuSample]


def test_foxglove_writers_refuse_bad_input(tmp_path: Path) -> None:
    with McapRecorder(tmp_path / "bad.mcap") as rec:
        with pytest.raises(LogError, match=r"shape \(N, 3\)"):
            rec.write_point_cloud(0, np.zeros((4, 2)), "/p")
        with pytest.raises(LogError, match="level"):
            rec.write_log(0, 6, "x", "y")
        with pytest.raises(LogError, match="q_wxyz"):
            rec.write_pose(0, [0, 0, 0], [1, 0, 0])
        with pytest.raises(LogError, match="JSON"):
            rec.write_pose(0, [math.nan, 0, 0], [1, 0, 0, 0])
        rec.write(ImuSample(0, np.zeros(3), np.zeros(3)))
        with pytest.raises(LogError, match="already carries"):
            rec.write_pose(1, [0, 0, 0], [1, 0, 0, 0], topic="/sensors/imu")


def test_write_refuses_bad_messages(tmp_path: Path) -> None:
    with McapRecorder(tmp_path / "bad.mcap") as rec:
        with pytest.raises(LogError, match="integer"):
            rec.write(DepthSample(1.5, 1.0, 1.0))  # type: ignore[arg-type]
        with pytest.raises(LogError, match=">= 0"):
            rec.write(DepthSample(-1, 1.0, 1.0))
        with pytest.raises(LogError, match="1-D"):
            rec.write(ImuSample(0, np.zeros((3, 1)), np.zeros(3)))
        with pytest.raises(LogError, match="not a message type"):
            rec.write(object())  # type: ignore[arg-type]
    with pytest.raises(LogError, match="closed"):
        rec.write(DepthSample(1, 1.0, 1.0))
    with pytest.raises(LogError, match="flush_every_ns"):
        McapRecorder(tmp_path / "x.mcap", flush_every_ns=0)


# --------------------------------------------------------------------------------------
# Crash safety and truncated files
# --------------------------------------------------------------------------------------


def depth_series(n: int, step_ns: int = S) -> list[Message]:
    return [DepthSample(i * step_ns, 1e5 + i, 0.5 * i) for i in range(n)]


def test_exception_in_with_block_keeps_only_the_partial_file(tmp_path: Path) -> None:
    path = tmp_path / "crash.mcap"
    path.write_bytes(b"an old complete-looking file from an earlier run")
    partial = tmp_path / "crash.mcap.partial"
    messages = depth_series(12)

    def crashing_run() -> None:
        with McapRecorder(path, flush_every_ns=5 * S) as rec:
            for m in messages:
                rec.write(m)
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        crashing_run()
    assert not path.exists()
    assert partial.exists()
    with pytest.raises(LogError, match="truncated") as info:
        list(read_messages(partial))
    assert str(partial) in str(info.value)
    got = list(read_messages(partial, allow_truncated=True))
    assert len(got) == len(messages)  # the open chunk was written out on the way down
    for g, w in zip(got, messages, strict=True):
        assert_same_message(g, w)
    assert read_metadata(partial, allow_truncated=True)[RECORDER_METADATA_NAME]


def test_periodic_flush_bounds_what_a_hard_crash_loses(tmp_path: Path) -> None:
    path = tmp_path / "live.mcap"
    partial = tmp_path / "live.mcap.partial"
    snapshot = tmp_path / "killed.mcap"
    messages = depth_series(8)  # 0 s .. 7 s
    with McapRecorder(path, flush_every_ns=5 * S, chunk_size=1 << 20) as rec:
        for m in messages:
            rec.write(m)
        # a process killed now leaves exactly what is on disk
        shutil.copyfile(partial, snapshot)
    got = list(read_messages(snapshot, allow_truncated=True))
    # sim time reached 5 s at the sixth message: that flush wrote 0 s .. 5 s; 6 s and 7 s
    # were still in the open chunk
    assert [m.stamp_ns for m in got] == [i * S for i in range(6)]
    s = summary(snapshot, allow_truncated=True)
    assert s["complete"] is False
    assert s["message_counts"] == {"/sensors/depth": 6}
    assert s["start_ns"] == 0
    assert s["end_ns"] == 5 * S
    assert len(list(read_messages(path))) == 8
    assert not partial.exists()


def test_file_cut_in_the_middle(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    messages = depth_series(200, step_ns=10_000_000)
    record(path, messages, chunk_size=1024, metadata={"run": {"seed": "1"}})
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])

    with pytest.raises(LogError, match=r"truncated at byte \d+ .*last complete record ends"):
        read_messages(cut)
    with pytest.raises(LogError, match="truncated"):
        summary(cut)
    got = list(read_messages(cut, allow_truncated=True))
    assert 0 < len(got) < len(messages)
    for g, w in zip(got, messages, strict=False):
        assert_same_message(g, w)
    assert read_metadata(cut, allow_truncated=True)["run"] == {"seed": "1"}
    assert summary(cut, allow_truncated=True)["message_count"] == len(got)

    # the complete file is fine, and cutting only its last byte already counts
    assert len(list(read_messages(path))) == len(messages)
    cut.write_bytes(data[:-1])
    with pytest.raises(LogError, match="truncated"):
        read_messages(cut)
    assert len(list(read_messages(cut, allow_truncated=True))) == len(messages)


# --------------------------------------------------------------------------------------
# Bad files
# --------------------------------------------------------------------------------------


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.mcap"
    for call in (read_messages, read_metadata, summary):
        with pytest.raises(LogError, match="no such file") as info:
            call(path)
        assert str(path) in str(info.value)
        assert isinstance(info.value, InvalidInputError)


@pytest.mark.parametrize("content", [b"", b"\x89MCA", b"PK\x03\x04 this is a zip, not a log"])
def test_not_mcap(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "notes.mcap"
    path.write_bytes(content)
    with pytest.raises(LogError, match="not an MCAP file") as info:
        read_messages(path)
    assert str(path) in str(info.value)


def raw_file(path: Path, schema_name: str, topic: str, payloads: list[bytes]) -> None:
    """An MCAP written with the plain mcap Writer, bypassing McapRecorder."""
    with open(path, "wb") as f:
        writer: Any = Writer(f, compression=CompressionType.NONE)
        writer.start()
        schema_id = writer.register_schema(schema_name, "jsonschema", b"{}")
        channel_id = writer.register_channel(topic, "json", schema_id)
        for i, data in enumerate(payloads):
            writer.add_message(channel_id, i, data, i)
        writer.finish()


def test_unknown_schema_name(tmp_path: Path) -> None:
    path = tmp_path / "odd.mcap"
    raw_file(path, "minefish.SubmarineSample", "/sensors/periscope", [b"{}"])
    with pytest.raises(LogError, match=r"unknown schema name 'minefish\.SubmarineSample'") as info:
        list(read_messages(path))
    assert "/sensors/periscope" in str(info.value)
    assert str(path) in str(info.value)
    raw_file(path, "geometry_msgs/Pose", "/pose", [b"{}"])
    with pytest.raises(LogError, match="unknown schema name"):
        list(read_messages(path))


def test_foxglove_channel_from_another_writer_is_skipped(tmp_path: Path) -> None:
    path = tmp_path / "fg.mcap"
    raw_file(path, "foxglove.Log", "/rosout", [b'{"message": "hi"}'])
    assert list(read_messages(path)) == []


@pytest.mark.parametrize(
    ("payload", "problem"),
    [
        (b'{"stamp_ns": 1, "pressure_pa": 1.0}', "lacks field 'depth_m'"),
        (b'{"stamp_ns": "1", "pressure_pa": 1.0, "depth_m": 2.0}', "expected an integer"),
        (b'{"stamp_ns": 1, "pressure_pa": 1.0, "depth_m": "deep"}', "expected a number"),
        (b'{"stamp_ns": 1, "pressure_pa": 1, "depth_m": 2, "temp": 4}', "unknown field"),
        (b'{"stamp_ns": 1, "pressure_pa": 1.0, ', "not valid JSON"),
        (b"[1, 2, 3]", "not a JSON object"),
    ],
)
def test_malformed_message(tmp_path: Path, payload: bytes, problem: str) -> None:
    path = tmp_path / "malformed.mcap"
    good = b'{"stamp_ns": 0, "pressure_pa": 1.0, "depth_m": 2}'
    raw_file(path, "minefish.DepthSample", "/sensors/depth", [good, payload])
    it = read_messages(path)
    first = next(it)
    assert first == DepthSample(0, 1.0, 2.0)
    assert type(first.depth_m) is float
    with pytest.raises(LogError, match=problem) as info:
        next(it)
    text = str(info.value)
    assert str(path) in text
    assert "/sensors/depth" in text
    assert "log time 1 ns" in text


def test_optional_field_may_be_absent(tmp_path: Path) -> None:
    path = tmp_path / "fault.mcap"
    raw_file(
        path,
        "minefish.SensorFault",
        "/events/sensor_fault",
        [b'{"stamp_ns": 3, "sensor": "imu", "reason": "nan"}'],
    )
    (fault,) = read_messages(path)
    assert fault == SensorFault(3, "imu", "nan", {})

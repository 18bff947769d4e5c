"""Two recordings of the same run, channel by channel: where do they first differ?

:func:`compare_logs` reads both files in file order and, for every topic, lines up the
messages of the comparison window one by one: equal means the same log time and the same
bytes (``tolerance == 0``) or the same JSON structure with every number within
``tolerance`` relative to ``max(1, |a|, |b|)`` (a log that crossed a float32 link). The
first divergence of a channel names the message, the field (a JSON path such as
``nodes[3].xyz[0]``) and both values; the first divergence of all is the earliest in sim
time (ties: the earlier in file order).

``original_end`` cuts the original at a file position (the part a replay actually
reproduced). Only digests of the messages are kept in exact mode, so comparing long logs
costs little memory; the two messages of a channel's first divergence are read again for
the field-level detail.
"""

from __future__ import annotations

import base64
import binascii
import dataclasses
import hashlib
import json
import math
import os
import struct
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Final, Literal

from hil.log.records import FileOrderReader

__all__ = ["ChannelComparison", "Comparison", "Divergence", "compare_logs", "first_difference"]

_MAX_SHOWN: Final = 200  # characters of a value shown in a report
MISSING: Final = "(no message)"


@dataclasses.dataclass(frozen=True)
class Divergence:
    """Where two channels first differ."""

    stamp_ns: int
    topic: str
    index: int
    """Number of the message on its channel (0: the first in the window)."""
    field: str
    """JSON path of the first differing value, ``log_time``, or ``(message)`` when a
    message is missing on one side."""
    logged: Any
    recomputed: Any
    position: int
    """File position (of the recomputed message if there is one), to order ties."""

    def as_dict(self) -> dict[str, Any]:
        return {
            "stamp_ns": self.stamp_ns,
            "sim_time_s": round(self.stamp_ns / 1e9, 9),
            "channel": self.topic,
            "message_index": self.index,
            "field": self.field,
            "logged": _shown(self.logged),
            "recomputed": _shown(self.recomputed),
        }

    def describe(self) -> str:
        return (
            f"t = {self.stamp_ns / 1e9:.3f} s, {self.topic} message {self.index}, {self.field}: "
            f"logged {_text(self.logged)}, recomputed {_text(self.recomputed)}"
        )


@dataclasses.dataclass(frozen=True)
class ChannelComparison:
    topic: str
    schema: str
    logged: int
    recomputed: int
    matching: int
    """Messages equal before the first divergence (all of them if none)."""
    schema_differs: bool
    first: Divergence | None

    def as_dict(self) -> dict[str, Any]:
        return {
            "channel": self.topic,
            "schema": self.schema,
            "logged": self.logged,
            "recomputed": self.recomputed,
            "matching": self.matching,
            "schema_differs": self.schema_differs,
            "first_divergence": None if self.first is None else self.first.as_dict(),
        }


@dataclasses.dataclass(frozen=True)
class Comparison:
    channels: list[ChannelComparison]
    first: Divergence | None
    """The first divergence inside the window."""
    earliest: Divergence | None
    """The first divergence from the start of the log up to the window's end (earlier
    than :attr:`first` when the runs already differed before the window)."""
    original_problem: str | None
    recomputed_problem: str | None

    @property
    def identical(self) -> bool:
        return self.first is None and not any(c.schema_differs for c in self.channels)


@dataclasses.dataclass
class _Channel:
    schema: str = ""
    schema_data: bytes = b""
    entries: list[tuple[int, bytes, int]] = dataclasses.field(default_factory=list)
    """(log_time, key, position): key is the data (tolerance mode) or its digest."""


def _collect(
    path: Path, end: int | None, until_ns: int | None, keep_data: bool
) -> tuple[dict[str, _Channel], str | None]:
    reader = FileOrderReader(path)
    channels: dict[str, _Channel] = {}
    for raw in reader:
        if end is not None and raw.position >= end:
            break
        if until_ns is not None and raw.log_time > until_ns:
            continue
        ch = channels.get(raw.topic)
        if ch is None:
            ch = channels[raw.topic] = _Channel()
            schema = reader.schemas.get(raw.topic)
            if schema is not None:
                ch.schema, ch.schema_data = schema[0], schema[2]
        key = raw.data if keep_data else hashlib.blake2b(raw.data, digest_size=16).digest()
        ch.entries.append((raw.log_time, key, raw.position))
    return channels, reader.problem


def _fetch(path: Path, wanted: dict[int, None]) -> dict[int, bytes]:
    """The data of the messages at the given file positions."""
    got: dict[int, bytes] = {}
    if not wanted:
        return got
    last = max(wanted)
    for raw in FileOrderReader(path):
        if raw.position in wanted:
            got[raw.position] = raw.data
        if raw.position >= last:
            break
    return got


def _close(a: float, b: float, tolerance: float) -> bool:
    if a == b or (math.isnan(a) and math.isnan(b)):
        return True
    return tolerance > 0 and abs(a - b) <= tolerance * max(1.0, abs(a), abs(b))


def first_difference(
    a: Any, b: Any, tolerance: float = 0.0, path: str = ""
) -> tuple[str, Any, Any] | None:
    """The first place two JSON values differ, as (path, a's value, b's value), or None.

    Objects are walked in ``a``'s key order (then ``b``'s extra keys), arrays by index
    (then their lengths); numbers are equal within ``tolerance`` (see the module doc),
    booleans and strings only when identical, except a ``data`` string of packed
    float32 values (a point cloud, base64), compared float by float.
    """
    if isinstance(a, dict) and isinstance(b, dict):
        for k in a:
            sub = f"{path}.{k}" if path else str(k)
            if k not in b:
                return sub, a[k], MISSING
            found = first_difference(a[k], b[k], tolerance, sub)
            if found is not None:
                return found
        for k in b:
            if k not in a:
                return (f"{path}.{k}" if path else str(k)), MISSING, b[k]
        return None
    if isinstance(a, list) and isinstance(b, list):
        for i, (x, y) in enumerate(zip(a, b, strict=False)):
            found = first_difference(x, y, tolerance, f"{path}[{i}]")
            if found is not None:
                return found
        if len(a) != len(b):
            return (f"{path} (length)" if path else "(length)"), len(a), len(b)
        return None
    numbers = (int, float)
    if (
        isinstance(a, numbers)
        and isinstance(b, numbers)
        and not isinstance(a, bool)
        and not isinstance(b, bool)
    ):
        if isinstance(a, int) and isinstance(b, int):
            return None if a == b else (path or "(value)", a, b)
        return None if _close(float(a), float(b), tolerance) else (path or "(value)", a, b)
    if type(a) is type(b) and a == b:
        return None
    if isinstance(a, str) and isinstance(b, str) and path.endswith("data"):
        packed = _packed_difference(a, b, tolerance, path)
        if packed is not False:
            return packed
    return path or "(value)", a, b


def _floats32(text: str) -> list[float] | None:
    try:
        raw = base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        return None
    if len(raw) % 4:
        return None
    return [float(v) for v in struct.unpack(f"<{len(raw) // 4}f", raw)]


def _packed_difference(
    a: str, b: str, tolerance: float, path: str
) -> tuple[str, Any, Any] | Literal[False] | None:
    """Packed float32 point data (``foxglove.PointCloud.data``, base64) compared float by
    float: None if equal (within ``tolerance``), the first differing float, or False
    when the strings are not such data."""
    fa, fb = _floats32(a), _floats32(b)
    if fa is None or fb is None or len(fa) != len(fb):
        return False
    for i, (x, y) in enumerate(zip(fa, fb, strict=True)):
        if not _close(x, y, tolerance):
            return f"{path} (float32 {i})", x, y
    return None


def _json(data: bytes) -> Any:
    try:
        return json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None


def _same(a: bytes, b: bytes, tolerance: float) -> bool:
    if a == b:
        return True
    if tolerance <= 0:
        return False
    ja, jb = _json(a), _json(b)
    if ja is None or jb is None:
        return False
    return first_difference(ja, jb, tolerance) is None


@dataclasses.dataclass(frozen=True)
class _Pending:
    """A channel's first divergence before its field-level detail is known."""

    topic: str
    index: int
    logged: tuple[int, bytes, int] | None
    recomputed: tuple[int, bytes, int] | None


def _first_mismatch(
    topic: str,
    logged: list[tuple[int, bytes, int]],
    recomputed: list[tuple[int, bytes, int]],
    tolerance: float,
) -> tuple[int, _Pending | None]:
    for i, (x, y) in enumerate(zip(logged, recomputed, strict=False)):
        if x[0] != y[0] or not (x[1] == y[1] or (tolerance > 0 and _same(x[1], y[1], tolerance))):
            return i, _Pending(topic, i, x, y)
    n = min(len(logged), len(recomputed))
    if len(logged) == len(recomputed):
        return n, None
    return n, _Pending(
        topic,
        n,
        logged[n] if n < len(logged) else None,
        recomputed[n] if n < len(recomputed) else None,
    )


def _stamp(p: _Pending) -> tuple[int, int]:
    stamps = [e[0] for e in (p.logged, p.recomputed) if e is not None]
    position = (p.recomputed or p.logged or (0, b"", 0))[2]
    return min(stamps), position


def _detail(
    p: _Pending, logged_data: dict[int, bytes], recomputed_data: dict[int, bytes], keep: bool
) -> Divergence:
    stamp, position = _stamp(p)
    if p.logged is None or p.recomputed is None:
        present = p.logged or p.recomputed
        assert present is not None
        data = present[1] if keep else (logged_data | recomputed_data).get(present[2], b"")
        value = _json(data)
        shown = value if value is not None else f"{len(data)} bytes"
        return Divergence(
            stamp,
            p.topic,
            p.index,
            "(message)",
            shown if p.logged is not None else MISSING,
            shown if p.recomputed is not None else MISSING,
            position,
        )
    if p.logged[0] != p.recomputed[0]:
        return Divergence(
            stamp, p.topic, p.index, "log_time", p.logged[0], p.recomputed[0], position
        )
    a = p.logged[1] if keep else logged_data.get(p.logged[2], b"")
    b = p.recomputed[1] if keep else recomputed_data.get(p.recomputed[2], b"")
    ja, jb = _json(a), _json(b)
    if ja is None or jb is None:
        return Divergence(stamp, p.topic, p.index, "(bytes)", a.hex()[:64], b.hex()[:64], position)
    found = first_difference(ja, jb)
    if found is None:  # same values, different bytes (key order, number formatting)
        return Divergence(
            stamp, p.topic, p.index, "(encoding)", a.decode()[:80], b.decode()[:80], position
        )
    return Divergence(stamp, p.topic, p.index, found[0], found[1], found[2], position)


def _window(entries: list[tuple[int, bytes, int]], from_ns: int) -> list[tuple[int, bytes, int]]:
    return [e for e in entries if e[0] >= from_ns]


def compare_logs(
    original: str | os.PathLike[str],
    recomputed: str | os.PathLike[str],
    *,
    original_end: int | None = None,
    from_ns: int = 0,
    until_ns: int | None = None,
    tolerance: float = 0.0,
    ignore_topics: Iterable[str] = (),
) -> Comparison:
    """Compare every channel of two recordings (module docstring)."""
    keep = tolerance > 0
    a, a_problem = _collect(Path(original), original_end, until_ns, keep)
    b, b_problem = _collect(Path(recomputed), None, until_ns, keep)
    ignored = set(ignore_topics)
    topics = [t for t in dict.fromkeys([*a, *b]) if t not in ignored]
    windowed: dict[str, tuple[int, _Pending | None]] = {}
    whole: list[_Pending] = []
    for topic in topics:
        la = a.get(topic, _Channel()).entries
        lb = b.get(topic, _Channel()).entries
        windowed[topic] = _first_mismatch(
            topic, _window(la, from_ns), _window(lb, from_ns), tolerance
        )
        if from_ns > 0:
            _, p = _first_mismatch(topic, la, lb, tolerance)
            if p is not None:
                whole.append(p)
    pendings = [p for _, p in windowed.values() if p is not None]
    first_p = min(pendings, key=_stamp, default=None)
    earliest_p = min([*whole, *pendings], key=_stamp, default=None)
    want_a: dict[int, None] = {}
    want_b: dict[int, None] = {}
    if not keep:
        for p in (*pendings, *([earliest_p] if earliest_p is not None else [])):
            if p.logged is not None:
                want_a[p.logged[2]] = None
            if p.recomputed is not None:
                want_b[p.recomputed[2]] = None
    data_a = _fetch(Path(original), want_a)
    data_b = _fetch(Path(recomputed), want_b)
    details = {id(p): _detail(p, data_a, data_b, keep) for p in pendings}
    channels = []
    for topic in topics:
        ca, cb = a.get(topic), b.get(topic)
        matching, p = windowed[topic]
        schema = (ca or cb or _Channel()).schema
        differs = (
            ca is not None
            and cb is not None
            and (ca.schema, ca.schema_data)
            != (
                cb.schema,
                cb.schema_data,
            )
        )
        channels.append(
            ChannelComparison(
                topic,
                schema,
                len(_window(ca.entries, from_ns)) if ca else 0,
                len(_window(cb.entries, from_ns)) if cb else 0,
                matching,
                differs,
                None if p is None else details[id(p)],
            )
        )
    first = None if first_p is None else details[id(first_p)]
    earliest = first
    if earliest_p is not None and earliest_p is not first_p:
        earliest = _detail(earliest_p, data_a, data_b, keep)
    return Comparison(channels, first, earliest, a_problem, b_problem)


def _shown(value: Any) -> Any:
    text = json.dumps(value, default=str)
    if len(text) <= _MAX_SHOWN:
        return value
    return text[: _MAX_SHOWN - 3] + "..."


def _text(value: Any) -> str:
    if value == MISSING:
        return "nothing"
    text = json.dumps(value, default=str)
    return text if len(text) <= 80 else text[:77] + "..."

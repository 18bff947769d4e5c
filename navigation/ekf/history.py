"""The out-of-sequence measurement history of the navigation filter: its event log.

Everything applied within the last ``history_s`` seconds is kept as an ordered log of
events (IMU steps, tilt and thruster inputs, measurements, clone operations), each
with a snapshot of the filter right after it. A measurement stamped in the past is
inserted at its own time: the filter goes back to the snapshot just before it and
replays every later event (:meth:`_EventLog._place`); one stamped after the latest
IMU sample waits in the pending list until the IMU catches up. What each event does
to the filter is :meth:`~navigation.ekf.filter.NavigationFilter._apply`.
"""

from __future__ import annotations

from bisect import bisect_right, insort
from dataclasses import dataclass, field
from typing import NamedTuple

from navigation.ekf.results import Outcome
from navigation.ekf.state import FloatArray, _container, _FilterState
from navigation.errors import NavigationError

_MAX_PENDING = 1000
_PRUNE_CHUNK = 64


# -- the event log ---------------------------------------------------------------------

EventKey = tuple[int, int, int]  # (stamp_ns, 0 for IMU steps else 1, arrival number)


class _Snapshot(NamedTuple):
    """The filter after an event. It holds the state's arrays themselves, not copies:
    every step makes new ones (nothing writes into ``x`` or ``P`` in place once the
    filter holds them), so a snapshot stays what it was when it was taken."""

    t_ns: int
    x: FloatArray
    P: FloatArray
    clones: tuple[tuple[int, int], ...]  # (clone id, stamp) in state order
    tilt: tuple[float, float]
    command: tuple[float, float, float]


@dataclass(slots=True, eq=False)
class _Event:
    key: EventKey
    snapshot: _Snapshot | None = field(default=None, init=False)


@dataclass(slots=True, eq=False)
class _Init(_Event):
    pass


@dataclass(slots=True, eq=False)
class _Imu(_Event):
    gyro: tuple[float, float, float]


@dataclass(slots=True, eq=False)
class _Tilt(_Event):
    roll: float
    pitch: float


@dataclass(slots=True, eq=False)
class _Command(_Event):
    demand: tuple[float, float, float]


@dataclass(slots=True, eq=False)
class _Depth(_Event):
    depth_m: float
    outcome: Outcome | None = field(default=None, init=False)


@dataclass(slots=True, eq=False)
class _Clone(_Event):
    clone_id: int


@dataclass(slots=True, eq=False)
class _Drop(_Event):
    clone_id: int


@dataclass(slots=True, eq=False)
class _RelPose(_Event):
    clone_a: int
    clone_b: int | None
    z: tuple[float, float, float]
    R: FloatArray  # (3, 3), symmetric
    outcome: Outcome | None = field(default=None, init=False)


@dataclass(slots=True, eq=False)
class _PoseFix(_Event):
    z: tuple[float, float, float]
    R: FloatArray  # (3, 3), symmetric
    anchor: int | None = None
    outcome: Outcome | None = field(default=None, init=False)


@dataclass(slots=True, eq=False)
class _Anchor(_Event):
    clone_id: int
    covariance: FloatArray  # (3, 3)


@dataclass(slots=True, eq=False)
class _Inflate(_Event):
    clone_id: int
    Q: FloatArray  # (3, 3), positive semi-definite


def _key_of(event: _Event) -> EventKey:
    return event.key


def _stamp_of(event: _Event) -> int:
    return event.key[0]


class _EventLog(_FilterState):
    """The event log of :class:`~navigation.ekf.filter.NavigationFilter`: appending,
    inserting late events, replaying, pruning, snapshots and the counts."""

    # -- the event log -----------------------------------------------------------------

    def history(self) -> list[tuple[int, FloatArray, FloatArray]]:
        """The out-of-sequence history as it stands: ``(stamp_ns, x, P)`` after each
        event it holds, oldest first. The arrays are the very ones a late measurement
        replays from (nothing writes into them once logged): read them, never write."""
        return [(e.key[0], e.snapshot.x, e.snapshot.P) for e in self._events if e.snapshot]

    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def _count(self, sensor: str, outcome: Outcome) -> Outcome:
        counts = self._counts[sensor]
        counts[outcome] = counts.get(outcome, 0) + 1
        return outcome

    def _set_outcome(
        self, event: _Depth | _RelPose | _PoseFix, sensor: str, outcome: Outcome
    ) -> None:
        """Record an event's outcome; on replay a changed decision moves the count."""
        if event.outcome == outcome:
            return
        counts = self._counts[sensor]
        if event.outcome is not None:
            counts[event.outcome] -= 1
        counts[outcome] = counts.get(outcome, 0) + 1
        event.outcome = outcome

    def _start(self, stamp: int) -> None:
        self._t = stamp
        init = _Init((stamp, -1, self._next_seq()))
        init.snapshot = self._snap()
        self._events = [init]
        ready: list[_Event] = []
        waiting: list[_Depth] = []
        for event in self._pending:
            if event.key[0] < stamp:
                self._count("depth", Outcome.REJECTED_TIME)
            elif event.key[0] == stamp:
                ready.append(event)
            else:
                waiting.append(event)
        self._pending = waiting
        if ready:
            self._events.extend(ready)
            self._run(1)

    def _defer(self, event: _Depth) -> Outcome:
        too_far = bool(self._events) and (event.key[0] > self._events[-1].key[0] + self._history_ns)
        if too_far or len(self._pending) >= _MAX_PENDING:
            return self._count("depth", Outcome.REJECTED_TIME)
        insort(self._pending, event, key=_key_of)
        return Outcome.DEFERRED

    def _append(self, event: _Event) -> None:
        """Apply an event stamped now (its key sorts after every logged one)."""
        self._events.append(event)
        self._run(len(self._events) - 1)
        self._prune()

    def _place(self, event: _Event) -> bool:
        """Apply an event at its place in the log, replaying what follows it.

        Returns False when it is older than the history (nothing is changed).
        """
        events = self._events
        if event.key > events[-1].key:
            self._append(event)
            return True
        i = bisect_right(events, event.key, key=_key_of)
        if i == 0:
            return False
        events.insert(i, event)
        previous = events[i - 1].snapshot
        if previous is None:
            raise NavigationError("event log without a snapshot")
        self._restore(previous)
        self._run(i)
        return True

    def _insert(self, event: _Depth, sensor: str) -> Outcome:
        if not self._place(event):
            return self._count(sensor, Outcome.REJECTED_TIME)
        assert event.outcome is not None
        return event.outcome

    def _prune(self) -> None:
        events = self._events
        if len(events) <= _PRUNE_CHUNK:
            return
        horizon = events[-1].key[0] - self._history_ns
        if events[_PRUNE_CHUNK].key[0] > horizon:
            return
        k = bisect_right(events, horizon, key=_stamp_of) - 1  # last event at or before it
        if k > 0:
            del events[:k]

    def _run(self, start: int) -> None:
        """Apply events[start:] in order to the current state, storing each result."""
        events = self._events
        for i in range(start, len(events)):
            event = events[i]
            self._apply(event, i)
            event.snapshot = self._snap()

    def _snap(self) -> _Snapshot:
        assert self._t is not None
        x: FloatArray = self._kf.x
        P: FloatArray = self._kf.P
        return _Snapshot(self._t, x, P, self._clones, self._tilt, self._command)

    def _restore(self, snapshot: _Snapshot) -> None:
        n = snapshot.x.shape[0]
        if self._kf.dim_x != n:
            self._kf = _container(snapshot.x, snapshot.P)
        else:
            self._kf.x = snapshot.x
            self._kf.P = snapshot.P
        self._t = snapshot.t_ns
        self._set_clones(snapshot.clones)
        self._tilt = snapshot.tilt
        self._command = snapshot.command

    def _gyro_after(self, index: int) -> tuple[float, float, float]:
        """The gyro reading of the IMU sample covering the stamp of events[index]."""
        events = self._events
        for j in range(index + 1, len(events)):
            event = events[j]
            if isinstance(event, _Imu):
                return event.gyro
        raise NavigationError("an event after the latest IMU sample reached the log")

"""Poses over time, and radial-sonar turns placed in the world with them.

A :class:`PoseHistory` collects timestamped poses (from ground truth, or later from
the navigation estimate) and interpolates them at any stamp it covers. Because the
profiling sonar's beams are taken one after another while the vehicle moves,
:func:`radial_scan_world_points` places every beam with the pose at its own stamp.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hil.messages import GroundTruth, RadialSonarScan
from hil.sensors.models import rotations

FloatArray = NDArray[np.float64]


def euler_from_q_wxyz(q: FloatArray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of a unit quaternion (body to world, ZYX convention)."""
    w, x, y, z = (float(v) for v in q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


@dataclass
class PoseHistory:
    """Poses in time order: stamp, position, roll, pitch, unwrapped yaw, path length."""

    max_samples: int = 0  # 0: keep everything

    def __post_init__(self) -> None:
        self._t: list[int] = []
        self._p: list[FloatArray] = []
        self._rpy: list[tuple[float, float, float]] = []
        self._s: list[float] = []
        self._arrays: tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None = None

    def __len__(self) -> int:
        return len(self._t)

    def add(
        self,
        stamp_ns: int,
        position_world: FloatArray,
        roll: float,
        pitch: float,
        yaw: float,
        path_m: float,
    ) -> None:
        if self._t and stamp_ns <= self._t[-1]:
            return  # duplicates and out-of-order samples add nothing
        if self._rpy:
            prev = self._rpy[-1][2]
            yaw = prev + math.atan2(math.sin(yaw - prev), math.cos(yaw - prev))
        self._arrays = None
        self._t.append(int(stamp_ns))
        self._p.append(np.asarray(position_world, dtype=np.float64))
        self._rpy.append((roll, pitch, yaw))
        self._s.append(float(path_m))
        if self.max_samples and len(self._t) > self.max_samples:
            drop = len(self._t) - self.max_samples
            del self._t[:drop], self._p[:drop], self._rpy[:drop], self._s[:drop]

    def add_ground_truth(self, gt: GroundTruth) -> None:
        roll, pitch, yaw = euler_from_q_wxyz(gt.q_wxyz)
        self.add(gt.stamp_ns, gt.position_world, roll, pitch, yaw, gt.path_m)

    def covers(self, stamp_ns: int) -> bool:
        return bool(self._t) and self._t[0] <= stamp_ns <= self._t[-1]

    def at(self, stamps_ns: NDArray[np.int64]) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(positions (n,3), rotations body->world (n,3,3), path_m (n,)) at the stamps."""
        if self._arrays is None:
            self._arrays = (
                np.asarray(self._t, dtype=np.float64),
                np.asarray(self._p),
                np.asarray(self._rpy),
                np.asarray(self._s),
            )
        t, p, rpy, s_arr = self._arrays
        q = np.asarray(stamps_ns, dtype=np.float64)
        pos = np.stack([np.interp(q, t, p[:, i]) for i in range(3)], axis=1)
        ang = [np.interp(q, t, rpy[:, i]) for i in range(3)]
        rot = rotations(ang[0], ang[1], ang[2])
        path = np.interp(q, t, s_arr)
        return pos, rot, path


def radial_scan_world_points(
    scan: RadialSonarScan, poses: PoseHistory
) -> tuple[FloatArray, FloatArray, FloatArray, float] | None:
    """(points (k,3), sensor origin, mean forward axis, path_m) of one radial turn.

    Beams without an echo are left out. None when the poses do not cover the turn.
    """
    if not (poses.covers(int(scan.beam_stamps_ns[0])) and poses.covers(int(scan.stamp_ns))):
        return None
    pos, rot, path = poses.at(scan.beam_stamps_ns)
    a = scan.beam_angles_rad
    d_body = np.stack([np.zeros_like(a), -np.sin(a), np.cos(a)], axis=1)
    d_world = np.einsum("nij,nj->ni", rot, d_body)
    ok = np.isfinite(scan.ranges_m)
    pts = pos[ok] + d_world[ok] * scan.ranges_m[ok][:, None]
    forward = rot[:, :, 0].mean(axis=0)
    forward /= np.linalg.norm(forward)
    return pts, pos.mean(axis=0), forward, float(path[-1])


@dataclass(frozen=True)
class PlacedTurn:
    """One radial-sonar turn placed in the world by ground truth."""

    stamp_ns: int
    path_m: float
    origin_world: FloatArray
    points_world: FloatArray
    axis_world: FloatArray


def placed_radial_turns(log: str | os.PathLike[str]) -> tuple[list[PlacedTurn], int]:
    """Every radial-sonar turn of a recorded run, each beam placed with the ground-truth
    pose at its own stamp (the paper's evaluation places scans by the navigation it
    trusts); and how many turns the poses did not cover."""
    from hil.log.mcap_log import read_messages

    poses = PoseHistory()
    scans: list[RadialSonarScan] = []
    for msg in read_messages(log, topics=[GroundTruth.topic, RadialSonarScan.topic]):
        if isinstance(msg, GroundTruth):
            poses.add_ground_truth(msg)
        elif isinstance(msg, RadialSonarScan):
            scans.append(msg)
    turns = []
    uncovered = 0
    for msg in scans:
        placed = radial_scan_world_points(msg, poses)
        if placed is None:
            uncovered += 1
            continue
        points, origin, axis, path_m = placed
        turns.append(PlacedTurn(int(msg.stamp_ns), path_m, origin, points, axis))
    return turns, uncovered

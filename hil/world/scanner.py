"""Wall points of a world as a terrestrial or diver-held scanner would record them.

Used to check the point-cloud source on worlds whose graph is known: rays are cast in
all directions from stations every metre along the tunnels (and a few inside each
room), the returns thinned to one point per ``cell_m`` cell - about the density of the
real mine scan in ``missions/data`` - with Gaussian range noise.
"""

from __future__ import annotations

from itertools import pairwise

import numpy as np
from numpy.typing import NDArray

from hil.world.grid_world import GridWorld
from hil.world.primitives import Room

FloatArray = NDArray[np.float64]


def _room_stations(room: Room) -> FloatArray:
    c, s = np.cos(room.yaw_rad), np.sin(room.yaw_rad)
    u, v, w = np.meshgrid([-0.3, 0.0, 0.3], [-0.3, 0.3], [-0.25, 0.25], indexing="ij")
    local = np.stack([u.ravel(), v.ravel(), w.ravel()], axis=1) * room.size_m
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out: FloatArray = room.centre + local @ rot.T
    return out


def scanner_points(
    world: GridWorld,
    rooms: list[Room] | tuple[Room, ...] = (),
    *,
    cell_m: float = 0.35,
    noise_m: float = 0.02,
    rays_per_station: int = 200,
    max_range_m: float = 40.0,
    seed: int = 0,
) -> FloatArray:
    """Scanned wall points of ``world`` (see the module docstring), deterministic in
    ``seed``."""
    rng = np.random.default_rng(seed)
    stations = []
    for e in world.graph.edges:
        for a, b in pairwise(e.polyline_world):
            n = max(2, int(np.linalg.norm(b - a)) + 1)
            stations.append(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))
    stations.extend(_room_stations(r) for r in rooms)
    o = np.concatenate(stations)
    o = o[world.in_water(o)]
    i = np.arange(rays_per_station) + 0.5
    zz = 1.0 - 2.0 * i / rays_per_station
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    ring = np.sqrt(1.0 - zz**2)
    dirs = np.stack([ring * np.cos(phi), ring * np.sin(phi), zz], axis=1)
    rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    starts = np.repeat(o, len(dirs), axis=0)
    rays = np.tile(dirs @ rot.T, (len(o), 1))
    t = world.cast_rays(starts, rays, max_range_m)
    ok = np.isfinite(t) & (t > 0)
    n_ok = int(ok.sum())
    pts = starts[ok] + t[ok, None] * rays[ok] + rng.normal(scale=noise_m, size=(n_ok, 3))
    perm = rng.permutation(len(pts))
    _, first = np.unique(np.floor(pts[perm] / cell_m).astype(np.int64), axis=0, return_index=True)
    out: FloatArray = pts[perm[np.sort(first)]]
    return out

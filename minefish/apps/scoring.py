"""Scoring a mission against the ground truth (never used by the autonomy itself).

* every place the vehicle put in its map is attributed to the true graph node nearest
  to where the vehicle truly was when it found it;
* a loop closure is true when the two places it merged are attributed to the same
  true node;
* the map matches the ground truth when the attribution is one-to-one and turns the
  built edges into exactly the true tunnels of the whole true graph the mission could
  reach (bends contracted; a tunnel more than half of which lies below the mission's
  depth limit is out of reach): a map of the tunnels the vehicle happened to drive,
  at 8 % explored, is not the mine's map. ``whole_graph=False`` asks only for the
  tunnels travelled (the true track passed within ``cover_m`` of at least
  ``min_cover`` of them).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from hil.world.graph import TunnelGraph
from navigation.topological_map import TopologicalMap, place_graph

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TrueTunnel:
    a: str
    b: str
    polyline_world: FloatArray

    @property
    def length_m(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.polyline_world, axis=0), axis=1)))


def contracted_tunnels(graph: TunnelGraph) -> list[TrueTunnel]:
    """The true tunnels between places: chains through degree-two bends joined."""
    adj: dict[str, list[tuple[str, int]]] = {n: [] for n in graph.nodes}
    for i, e in enumerate(graph.edges):
        adj[e.a].append((e.b, i))
        adj[e.b].append((e.a, i))
    keep = {n for n, node in graph.nodes.items() if not (node.kind == "bend" and len(adj[n]) == 2)}
    used: set[int] = set()
    out: list[TrueTunnel] = []
    for s in sorted(keep):
        for _, i in adj[s]:
            if i in used:
                continue
            used.add(i)
            e = graph.edges[i]
            poly = e.polyline_world if e.a == s else e.polyline_world[::-1]
            parts = [poly]
            cur = e.b if e.a == s else e.a
            while cur not in keep:
                nxt = [(m, j) for m, j in adj[cur] if j not in used]
                if not nxt:
                    break
                m, j = nxt[0]
                used.add(j)
                ej = graph.edges[j]
                parts.append(ej.polyline_world if ej.a == cur else ej.polyline_world[::-1])
                cur = m
            out.append(TrueTunnel(s, cur, np.vstack(parts)))
    return out


def nearest_true_place(graph: TunnelGraph, position: FloatArray) -> str:
    best = min(
        (n for n in graph.nodes.values() if n.kind != "bend"),
        key=lambda n: float(np.linalg.norm(n.position_world - position)),
    )
    return best.id


def travelled(
    tunnels: list[TrueTunnel], track_xyz: FloatArray, cover_m: float = 2.5, min_cover: float = 0.8
) -> list[bool]:
    if len(track_xyz) == 0:
        return [False] * len(tunnels)
    tree = cKDTree(track_xyz)
    out = []
    for t in tunnels:
        pts = _resample(t.polyline_world, 1.0)
        d, _ = tree.query(pts)
        out.append(bool(np.mean(d <= cover_m) >= min_cover))
    return out


def _resample(poly: FloatArray, step: float) -> FloatArray:
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return poly[:1]
    q = np.arange(0.0, s[-1] + 1e-9, step)
    return np.column_stack([np.interp(q, s, poly[:, k]) for k in range(poly.shape[1])])


def map_matches_ground_truth(
    tmap: TopologicalMap,
    truth_of: dict[int, str],
    graph: TunnelGraph,
    track_xyz: FloatArray,
    *,
    whole_graph: bool = True,
    max_depth_m: float | None = None,
) -> tuple[bool, str]:
    places, edges = place_graph(tmap)
    images = [truth_of.get(p) for p in places]
    if any(i is None for i in images):
        return False, "a place has no ground-truth counterpart"
    if len(set(images)) != len(images):
        dup = [k for k, v in Counter(images).items() if v > 1]
        return False, f"true node(s) {dup[:5]} found as more than one place"
    tunnels = contracted_tunnels(graph)
    if whole_graph:
        done = [
            max_depth_m is None
            or float(np.mean(_resample(t.polyline_world, 1.0)[:, 2] >= -max_depth_m)) >= 0.5
            for t in tunnels
        ]
    else:
        done = travelled(tunnels, track_xyz)
    want = Counter(tuple(sorted((t.a, t.b))) for t, d in zip(tunnels, done, strict=True) if d)
    have = Counter(tuple(sorted((truth_of[a], truth_of[b]))) for a, b in edges)
    if want == have:
        return True, "isomorphic"
    missing = sorted((want - have).elements())
    extra = sorted((have - want).elements())
    return False, f"tunnels missing from the map {missing[:5]}, in the map but not true {extra[:5]}"


def reachable_length_m(graph: TunnelGraph) -> float:
    return float(sum(e.length_m for e in graph.edges))


def explored_true_length_m(
    graph: TunnelGraph, track_xyz: FloatArray, cover_m: float = 2.5
) -> float:
    """Length of true tunnel the vehicle passed within ``cover_m`` of."""
    if len(track_xyz) == 0:
        return 0.0
    tree = cKDTree(track_xyz)
    total = 0.0
    for e in graph.edges:
        pts = _resample(e.polyline_world, 1.0)
        if len(pts) < 2:
            continue
        d, _ = tree.query(pts)
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        covered = (d[:-1] <= cover_m) & (d[1:] <= cover_m)
        total += float(np.sum(seg[covered]))
    return total

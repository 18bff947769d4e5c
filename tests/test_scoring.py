"""Strict scoring: the map against the whole true graph the mission could reach."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import minefish.apps.scoring as scoring
from hil.world.graph import GraphEdge, GraphNode, TunnelGraph


def _graph() -> TunnelGraph:
    """A tether, a junction and two dead ends; the second dead end 40 m down."""
    p = {"T": (0, 0, -2), "J": (20, 0, -2), "A": (40, 0, -2), "B": (20, 20, -40)}
    nodes = [
        GraphNode(k, np.array(v, dtype=float), kind)
        for (k, v), kind in zip(
            p.items(), ("tether", "junction", "dead_end", "dead_end"), strict=True
        )
    ]
    edges = [
        GraphEdge(a, b, np.array([p[a], p[b]], dtype=float))
        for a, b in (("T", "J"), ("J", "A"), ("J", "B"))
    ]
    return TunnelGraph(nodes, edges)


def _map(monkeypatch: pytest.MonkeyPatch, places: list[int], edges: list[tuple[int, int]]) -> Any:
    monkeypatch.setattr(scoring, "place_graph", lambda _m: (places, edges))
    return object()


def test_a_map_of_the_tunnels_driven_is_not_the_mines_map(monkeypatch: pytest.MonkeyPatch) -> None:
    graph = _graph()
    truth_of = {1: "T", 2: "J", 3: "A"}
    tmap = _map(monkeypatch, [1, 2, 3], [(1, 2), (2, 3)])
    track = np.array([[x, 0.0, -2.0] for x in np.arange(0.0, 40.5, 0.5)])  # T to A only
    # only the tunnels driven: it matches
    ok, _ = scoring.map_matches_ground_truth(tmap, truth_of, graph, track, whole_graph=False)
    assert ok
    # the whole graph: J-B is missing
    ok, detail = scoring.map_matches_ground_truth(tmap, truth_of, graph, track)
    assert not ok
    assert "('B', 'J')" in detail
    # with a 20 m depth limit the deep tunnel is out of the mission's reach
    ok, detail = scoring.map_matches_ground_truth(tmap, truth_of, graph, track, max_depth_m=20.0)
    assert ok, detail


def test_a_place_without_a_true_counterpart_fails_the_match(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    graph = _graph()
    tmap = _map(monkeypatch, [1, 2, 3], [(1, 2), (2, 3)])
    ok, detail = scoring.map_matches_ground_truth(tmap, {1: "T", 2: "J"}, graph, np.zeros((0, 3)))
    assert not ok
    assert "no ground-truth counterpart" in detail

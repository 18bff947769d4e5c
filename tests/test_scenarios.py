"""Choosing the two runs of the paper's experiment in any world's graph."""

from __future__ import annotations

import numpy as np
import pytest

from hil.errors import WorldError
from hil.scenarios import two_runs_goals
from hil.world.graph import GraphEdge, GraphNode, TunnelGraph


def _graph(points: dict[str, tuple[float, float]], edges: list[tuple[str, str]]) -> TunnelGraph:
    def node(name: str) -> GraphNode:
        degree = sum(name in e for e in edges)
        kind = "tether" if name == "t" else "junction" if degree >= 3 else "dead_end"
        p = np.array([*points[name], -20.0])
        return GraphNode(name, p, kind)  # type: ignore[arg-type]

    nodes = [node(n) for n in points]
    pos = {n.id: n.position_world for n in nodes}
    return TunnelGraph(nodes, [GraphEdge(a, b, np.stack([pos[a], pos[b]])) for a, b in edges])


def test_the_runs_share_the_trunk_and_take_the_two_long_branches() -> None:
    # tether -- 200 m -- fork; branches of 250 m (a), 150 m (b) and 20 m (c, a stub)
    g = _graph(
        {"t": (0, 0), "f": (200, 0), "a": (200, 250), "b": (200, -150), "c": (220, 0)},
        [("t", "f"), ("f", "a"), ("f", "b"), ("f", "c")],
    )
    ref, qry, shared = two_runs_goals(g)
    assert (ref, qry) == ("a", "b")  # the reference is the longer
    assert shared == pytest.approx(200.0)


def test_one_passage_has_no_two_runs_that_diverge() -> None:
    g = _graph({"t": (0, 0), "e": (300, 0)}, [("t", "e")])
    with pytest.raises(WorldError, match="diverge"):
        two_runs_goals(g)

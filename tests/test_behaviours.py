"""The mission tree, tick by tick, with a scripted stand-in for the agent."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import py_trees
import pytest
from py_trees.common import Status

from autonomy.behaviours import build_tree
from minefish.apps.mission import load_mission
from minefish.apps.tree_view import render_tree, tree_text

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


class ScriptedAgent:
    """Each task method answers from a script, tick by tick.

    ``script`` gives, per phase, how many ticks it runs before it succeeds: ``undock``;
    ``follow`` (each tunnel explored) and ``legs`` (tunnels explored before the budget
    is used up); ``home`` (each tunnel home) and ``home_legs``; ``retrace``; ``find``
    and ``settle`` (docking). ``no_route``: the map has no way home (the return
    retraces); ``stall``: the pilot stops on the way home; ``attempt_runs_out``: the
    first docking attempt runs past its deadline.
    """

    def __init__(
        self, script: dict[str, int], guard_at: int | None = None, reason: str = "time"
    ) -> None:
        self.script = {"legs": 1, "home_legs": 1, "retrace": 1, **script}
        self.guard_at = guard_at
        self.reason = reason
        self.tick = 0
        self.stamp_ns = 0
        self.calls: list[str] = []
        self.logs: list[tuple[str, str]] = []
        self.no_route = False
        self.stall = False
        self.attempt_runs_out = False
        self.dock_phase = "idle"
        self._left: dict[str, int] = {}

    def _count(self, name: str) -> Status:
        """RUNNING for the phase's ticks, then SUCCESS (and again from the start)."""
        self.calls.append(name)
        left = self._left.get(name, self.script[name]) - 1
        if left <= 0:
            self._left.pop(name, None)
            return Status.SUCCESS
        self._left[name] = left
        return Status.RUNNING

    def advance(self) -> None:
        self.tick += 1
        self.stamp_ns += 100_000_000

    def guard_reason(self) -> str | None:
        self.calls.append("guard")
        if self.guard_at is not None and self.tick >= self.guard_at:
            return self.reason
        return None

    def log(self, stamp_ns: int, kind: str, text: str, **data: Any) -> None:
        self.logs.append((kind, text))

    def begin_undock(self) -> None:
        self.calls.append("begin_undock")

    def undock_step(self, distance_m: float) -> Status:
        return self._count("undock")

    def begin_explore(self) -> None:
        self.calls.append("begin_explore")
        self.legs_left = self.script["legs"]

    def explore_traverse(self) -> Status:
        return self._count("follow")

    def explore_choose(self, *args: Any) -> Status:
        self.calls.append("choose")
        self.legs_left -= 1
        return Status.SUCCESS if self.legs_left <= 0 else Status.RUNNING

    def abandon_explore(self) -> None:
        self.calls.append("abandon_explore")

    def begin_return(self) -> None:
        self.calls.append("begin_return")
        self.home_left = self.script["home_legs"]
        self.returned_no_route = False

    def return_follow(self) -> Status:
        if self.stall:
            self.calls.append("home")
            return Status.FAILURE
        return self._count("home")

    def return_next_leg(self) -> Status:
        self.calls.append("next_leg")
        if self.no_route:
            self.returned_no_route = True
            return Status.FAILURE
        self.home_left -= 1
        return Status.SUCCESS if self.home_left <= 0 else Status.RUNNING

    def no_way_home_on_map(self) -> bool:
        return self.returned_no_route

    def retrace(self) -> Status:
        return self._count("retrace")

    def abort_return(self) -> None:
        self.calls.append("abort_return")

    def begin_dock(self) -> None:
        self.calls.append("begin_dock")
        self.dock_phase = "survey"

    def dock_find(self, max_attempts: int) -> Status:
        status = self._count("find")
        if status == Status.SUCCESS:
            self.dock_phase = "approach"
        return status

    def dock_settle(self, tolerance_m: float, max_attempts: int) -> Status:
        if self.attempt_runs_out:
            self.calls.append("settle")
            self.attempt_runs_out = False
            self.begin_dock()  # what the docking does past its deadline
            return Status.RUNNING
        return self._count("settle")

    def abort_dock(self) -> None:
        self.calls.append("abort_dock")
        self.dock_phase = "idle"


PLAIN = {"undock": 2, "follow": 2, "legs": 2, "home": 2, "find": 2, "settle": 2}


def start(agent: ScriptedAgent) -> py_trees.trees.BehaviourTree:
    mission = load_mission(MISSIONS / "explore_and_return.yaml").mission
    return build_tree(mission, agent)


def tick(tree: py_trees.trees.BehaviourTree, agent: ScriptedAgent) -> str:
    agent.advance()
    tree.tick()
    tip = tree.tip()
    return tip.name if tip is not None else ""


def run(
    agent: ScriptedAgent, max_ticks: int = 100
) -> tuple[py_trees.trees.BehaviourTree, list[str]]:
    tree = start(agent)
    tips: list[str] = []
    for _ in range(max_ticks):
        tips.append(tick(tree, agent))
        if tree.root.status != Status.RUNNING:
            break
    return tree, tips


def behaviour_logs(agent: ScriptedAgent) -> list[str]:
    return [text for kind, text in agent.logs if kind == "behaviour"]


def test_the_plan_runs_phase_by_phase_one_tick_at_a_time() -> None:
    agent = ScriptedAgent(PLAIN)
    tree, tips = run(agent)
    assert tree.root.status == Status.SUCCESS
    # a sequence goes straight on to the next child in the tick its child succeeds:
    # undock's second tick is explore's first; each arrival is chosen from at once
    assert tips == [
        "back off the tether",
        "follow the tunnel",
        "choose the next tunnel",  # arrived: set off along the next tunnel
        "follow the tunnel",  # the loop starts again at the next tick
        "follow the tunnel home",  # arrived, the budget used: the return's first tick
        "find the tether",  # home at the end of the tunnel: the dock's first tick
        "settle on the tether",
        "settle on the tether",
    ]
    begins = [c for c in agent.calls if c.startswith("begin_")]
    assert begins == ["begin_undock", "begin_explore", "begin_return", "begin_dock"]
    assert behaviour_logs(agent) == [
        "undock: start",
        "undock: SUCCESS",
        "explore: start",
        "explore: SUCCESS",
        "return to tether: start",
        "return to tether: SUCCESS",
        "dock: start",
        "dock: SUCCESS",
    ]
    # the guard is asked on every tick until the plan is on its way home, then not
    guard_ticks = [i for i, c in enumerate(agent.calls) if c == "guard"]
    assert len(guard_ticks) == 5  # ticks 1-5; return began in tick 5


def test_exploring_loops_follow_arrive_choose() -> None:
    agent = ScriptedAgent({**PLAIN, "follow": 3, "legs": 3})
    tree = start(agent)
    tips = [tick(tree, agent) for _ in range(12)]
    explore = tips[1 : 1 + 9]
    # three tunnels: followed for 3 ticks each, the arrival's tick choosing the next
    assert explore == ["follow the tunnel", "follow the tunnel", "choose the next tunnel"] * 2 + [
        "follow the tunnel",
        "follow the tunnel",
        "follow the tunnel home",  # the third arrival used the budget up: home
    ]
    assert agent.calls.count("choose") == 3


@pytest.mark.parametrize("at", ["follow the tunnel", "choose the next tunnel"])
def test_the_guard_pre_empts_exploration_in_either_phase(at: str) -> None:
    agent = ScriptedAgent({**PLAIN, "follow": 2, "legs": 100, "home": 3})
    tree = start(agent)
    tips = [tick(tree, agent) for _ in range(3)]  # undock, follow, choose
    assert tips[-1] == "choose the next tunnel"
    if at == "follow the tunnel":
        assert tick(tree, agent) == "follow the tunnel"
    agent.guard_at = agent.tick + 1
    assert tick(tree, agent) == "follow the tunnel home"
    assert ("guard", "heading home: time") in agent.logs
    assert behaviour_logs(agent)[-3:] == [
        "return to tether (guard): start",
        "undock: pre-empted",
        "explore: pre-empted",
    ]
    # explore cleaned up after itself, once the return had turned the vehicle back
    assert agent.calls.index("abandon_explore") > agent.calls.index("begin_return")
    _, more = run_on(tree, agent)
    assert tree.root.status == Status.SUCCESS
    assert more[-1] == "settle on the tether"
    assert "choose" not in agent.calls[agent.calls.index("begin_return") :]
    bb = py_trees.blackboard.Blackboard.storage
    assert bb["/mission/guard_reason"] == "time"


def run_on(
    tree: py_trees.trees.BehaviourTree, agent: ScriptedAgent, max_ticks: int = 100
) -> tuple[py_trees.trees.BehaviourTree, list[str]]:
    tips = []
    for _ in range(max_ticks):
        tips.append(tick(tree, agent))
        if tree.root.status != Status.RUNNING:
            break
    return tree, tips


def test_without_a_way_home_on_the_map_the_return_retraces_the_track() -> None:
    agent = ScriptedAgent({**PLAIN, "legs": 1, "retrace": 3})
    agent.no_route = True
    tree, tips = run(agent)
    assert tree.root.status == Status.SUCCESS
    i = tips.index("retrace the track")
    assert tips[i - 1 : i + 3] == [
        "follow the tunnel home",
        "retrace the track",  # no route from the place reached: retracing in that tick
        "retrace the track",
        "find the tether",  # the retrace ends near the tether: docking begins
    ]
    assert agent.calls.count("retrace") == 3


def test_a_return_whose_pilot_stalls_fails_without_retracing() -> None:
    agent = ScriptedAgent({**PLAIN, "legs": 1})
    agent.stall = True
    tree, _ = run(agent)
    assert tree.root.status == Status.FAILURE
    assert "retrace" not in agent.calls
    assert "return to tether: FAILURE" in behaviour_logs(agent)


def test_a_docking_attempt_that_runs_out_finds_the_tether_again() -> None:
    agent = ScriptedAgent({**PLAIN, "legs": 1, "find": 2, "settle": 2})
    agent.attempt_runs_out = True
    tree, tips = run(agent)
    assert tree.root.status == Status.SUCCESS
    i = tips.index("settle on the tether")
    # the attempt ran out in its first tick of settling: the next tick finds again
    assert tips[i:] == [
        "settle on the tether",
        "find the tether",
        "settle on the tether",
        "settle on the tether",
    ]
    assert agent.calls.count("begin_dock") == 2
    assert behaviour_logs(agent).count("dock: start") == 1  # one task, two attempts


@pytest.mark.parametrize(
    ("phase", "ticks"),
    [("find the tether", 1), ("settle on the tether", 2)],
)
def test_a_dock_pre_empted_in_each_phase_is_left_clean(phase: str, ticks: int) -> None:
    agent = ScriptedAgent({**PLAIN, "legs": 1, "home": 1, "find": 2, "settle": 5})
    tree = start(agent)
    while tick(tree, agent) != "find the tether":
        pass
    for _ in range(ticks - 1):
        assert tick(tree, agent) == phase
    assert agent.dock_phase != "idle"
    tree.root.stop(Status.INVALID)  # everything stops, as when the run is ended
    assert agent.calls[-1] == "abort_dock"
    assert agent.dock_phase == "idle"
    assert behaviour_logs(agent)[-1] == "dock: pre-empted"


def test_a_return_pre_empted_while_retracing_is_left_clean() -> None:
    agent = ScriptedAgent({**PLAIN, "legs": 1, "retrace": 10})
    agent.no_route = True
    tree = start(agent)
    while tick(tree, agent) != "retrace the track":
        pass
    tree.root.stop(Status.INVALID)
    assert "abort_return" in agent.calls
    assert "return to tether: pre-empted" in behaviour_logs(agent)


def test_the_guard_is_quiet_once_the_plan_is_already_going_home() -> None:
    agent = ScriptedAgent({**PLAIN, "legs": 1, "home": 5}, guard_at=4)
    tree, _ = run(agent)
    assert tree.root.status == Status.SUCCESS
    assert "return to tether (guard)" not in " ".join(behaviour_logs(agent))
    assert agent.calls.count("begin_return") == 1


def test_a_failed_return_after_the_guard_fails_the_mission_without_restarting_the_plan() -> None:
    agent = ScriptedAgent({**PLAIN, "legs": 100}, guard_at=3)
    agent.stall = True
    tree, _ = run(agent)
    assert tree.root.status == Status.FAILURE
    assert agent.calls.count("begin_undock") == 1  # the plan did not start over


@pytest.mark.parametrize("name", ["explore_and_return", "short_loop"])
def test_the_tree_prints_and_renders(name: str, tmp_path: Path) -> None:
    mission = load_mission(MISSIONS / f"{name}.yaml").mission
    text = tree_text(mission)
    for label in ("guard", "undock", "explore", "return to tether", "dock"):
        assert label in text
    dot, png = render_tree(mission, tmp_path)
    assert "digraph" in dot.read_text()
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_campaign_summary_and_table() -> None:
    from minefish.apps.campaign import format_table, parse_seeds, summarise

    assert parse_seeds("100-102,7") == [7, 100, 101, 102]
    runs = [
        {
            "seed": s,
            "world": "w",
            "outcome": "docked" if s else "lost",
            "docked": bool(s),
            "final_distance_to_tether_m": 0.1 if s else 50.0,
            "explored_fraction": 0.95 if s else 0.5,
            "loop_closures_true": 1,
            "loop_closures_false": 0,
            "map_matches_ground_truth": bool(s),
            "sim_time_s": 1000.0,
            "realtime_factor": 25.0,
            "guard_reason": None if s else "time",
        }
        for s in range(4)
    ]
    body = summarise(runs)
    f = body["figures"]
    assert f["docked_fraction"] == 0.75
    assert f["explored_fraction_mean"] == pytest.approx((3 * 0.95 + 0.5) / 4)
    assert f["outcomes"] == {"docked": 3, "lost": 1}
    assert body["met"]["docked_fraction"] is False
    assert body["met"]["false_loop_closures"] is True
    table = format_table(body)
    assert "docked 3 of 4, 75%" in table
    assert "MISSED" in table
    # the sample's figures: the interval, the percentiles, the causes
    lo, hi = f["docked_fraction_ci95"]
    assert 0.30 < lo < 0.75 < hi < 0.96
    assert f["final_distance_to_tether_m"]["p50"] == pytest.approx(0.1)
    assert f["final_distance_to_tether_m"]["max"] == pytest.approx(50.0)
    assert f["failure_causes"] == {"lost (time)": 1}
    assert f["seed_set"] == "development"
    assert "lost (time) x1" in table


def test_the_wilson_interval_is_honest_at_the_ends() -> None:
    from minefish.apps.campaign import wilson_interval

    # 20 of 20 docked does not mean 100 %: the lower bound is about 84 %
    lo, hi = wilson_interval(20, 20)
    assert lo == pytest.approx(0.8389, abs=1e-3)
    assert hi == 1.0
    lo, hi = wilson_interval(0, 40)
    assert lo == 0.0
    assert hi == pytest.approx(0.0876, abs=1e-3)
    # the textbook example: 38 of 40 (95 %) is 83.5-98.6 %
    lo, hi = wilson_interval(38, 40)
    assert lo == pytest.approx(0.835, abs=2e-3)
    assert hi == pytest.approx(0.986, abs=2e-3)


def test_a_campaign_plot_is_written(tmp_path: Path) -> None:
    from minefish.apps.campaign import plot_campaign, summarise

    runs = [
        {
            "seed": 100000 + s,
            "world": "w",
            "outcome": ["docked", "lost", "collided"][s % 3],
            "docked": s % 3 == 0,
            "final_distance_to_tether_m": [0.1, 40.0, 3.0][s % 3],
            "final_position_error_m": 2.0 * s,
            "distance_travelled_m": 1000.0,
            "explored_fraction": 0.9,
            "loop_closures_true": 1,
            "loop_closures_false": 0,
            "map_matches_ground_truth": True,
            "sim_time_s": 1000.0,
            "realtime_factor": 25.0,
            "guard_reason": [None, "time: 10 s left, 20 needed", "collision"][s % 3],
        }
        for s in range(6)
    ]
    body = summarise(runs)
    assert body["figures"]["seed_set"] == "held_out"
    assert body["figures"]["failure_causes"] == {"collided (collision)": 2, "lost (time)": 2}
    assert body["figures"]["drift_percent"]["max"] == pytest.approx(1.0)
    plot_campaign(body, tmp_path / "campaign.png")
    assert (tmp_path / "campaign.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_real_agent_leaves_no_half_state_when_its_tasks_are_pre_empted() -> None:
    from autonomy.agent import Agent

    loaded = load_mission(MISSIONS / "short_loop.yaml")
    agent = Agent(loaded.mission, loaded.description, (0.0, 0.0, -2.0, 0.0))
    agent.begin_dock()
    assert agent.dock_phase == "survey"
    agent.abort_dock()
    assert agent.dock_phase == "idle"
    agent.abort_dock()  # twice is harmless
    assert agent.dock_phase == "idle"
    agent.abort_return()
    assert not agent.no_way_home_on_map()
    agent.abandon_explore()
    assert agent.retrace() == Status.FAILURE  # no tether on the map: nowhere to retrace to

"""``minefish run``: one mission, in-process, against the simulator.

Each control period (0.1 s of sim time): the simulator steps under the last command;
every message it produced, except the ground truth, goes to the agent; the behaviour
tree ticks once; the agent turns the goal into the next command. The run ends when the
tree has finished (success or failure) or the mission's time limit has passed.

Written to ``out``:

* ``log.mcap`` - every sensor message and command, the ground truth, the estimate
  (``/navigation/estimate``, and ``/estimate/pose`` for Foxglove), map updates
  (``/map/graph`` as JSON, ``/map/scene`` for Foxglove), loop closures and every other
  autonomy event (``/autonomy/events``, and as log lines on ``/log``), and the tree's
  status whenever it changes (``/autonomy/tree``), Foxglove views (``/tf``, the sonars as
  point clouds, the tracks, loop closures: :mod:`hil.log.foxglove_views`); the metadata
  holds the effective mission, seed, version and the vehicle link (``minefish.link``);
* ``summary.json`` - the outcome and the figures (see :class:`MissionSummary`);
* ``map.png`` - true and estimated tracks, the topological map, loop closures, tether.

The ground truth is used here for the log and for scoring only.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import py_trees
from numpy.typing import NDArray

from autonomy.agent import Agent
from autonomy.behaviours import build_tree
from hil.errors import HilError
from hil.link import InProcessLink
from hil.log.foxglove_views import FoxgloveViews
from hil.log.mcap_log import McapRecorder
from hil.simulator import Simulator, default_start
from hil.world.grid_world import GridWorld
from hil.world.spec import build_world
from minefish import __version__
from minefish.apps.mission import LoadedMission
from minefish.apps.scoring import (
    explored_true_length_m,
    map_matches_ground_truth,
    nearest_true_place,
    reachable_length_m,
)
from minefish.core.progress import NULL_PROGRESS, ProgressSink
from minefish.vehicle.description import VEHICLE_DESCRIPTION_METADATA
from minefish.vehicle.link import VehicleLink
from minefish.vehicle.messages import (
    CurrentTruth,
    GroundTruth,
    HorizontalSonarBeam,
    Message,
    RadialSonarScan,
)
from minefish.vehicle.poses import euler_from_q_wxyz
from navigation.models import YAW, X, Y, Z
from navigation.topological_map import TopologicalMap

FloatArray = NDArray[np.float64]
NS = 1_000_000_000
OUTCOMES = ("docked", "returned_not_docked", "lost", "collided", "aborted")
NEAR_TETHER_M = 5.0
TRUE_PLACE_M = 3.0
"""A mapped place is a true node only if the vehicle truly was this close to the node
when it found it; farther, it is a false place (strict scoring)."""
FALSE_FIX_M = 2.0
FALSE_FIX_CHI2 = 11.829  # chi-square, 2 dof, at 99.73 % (3 sigma)
"""A pose fix is false when it moves the estimate away from the truth by more than
FALSE_FIX_M, or leaves the truth outside the estimate's 3-sigma ellipse."""
DOCKED_SPEED_MPS = 0.1
DOCKED_REST_S = 3.0
"""Docked: within the dock tolerance of the tether, truly slower than this, and that
slow for this long at the end (a vehicle drifting past the tether has not docked)."""
FLUSH_EVERY_NS = 2 * NS  # the log is flushed this often (sim time): a crash loses less

ESTIMATE_SCHEMA: dict[str, Any] = {
    "title": "minefish.Estimate",
    "type": "object",
    "properties": {
        "stamp_ns": {"type": "integer"},
        "x": {"type": "number"},
        "y": {"type": "number"},
        "z": {"type": "number"},
        "yaw": {"type": "number"},
        "sigma_x": {"type": "number"},
        "sigma_y": {"type": "number"},
        "sigma_yaw": {"type": "number"},
    },
}
EVENT_SCHEMA: dict[str, Any] = {
    "title": "minefish.AutonomyEvent",
    "type": "object",
    "properties": {
        "stamp_ns": {"type": "integer"},
        "kind": {"type": "string"},
        "text": {"type": "string"},
        "data": {"type": "object"},
    },
}
MAP_SCHEMA: dict[str, Any] = {
    "title": "minefish.TopologicalMap",
    "type": "object",
    "properties": {
        "stamp_ns": {"type": "integer"},
        "nodes": {"type": "array"},
        "edges": {"type": "array"},
        "loop_closures": {"type": "integer"},
    },
}
TREE_SCHEMA: dict[str, Any] = {
    "title": "minefish.TreeStatus",
    "type": "object",
    "properties": {
        "stamp_ns": {"type": "integer"},
        "tip": {"type": "string"},
        "status": {"type": "string"},
        "tree": {"type": "string"},
    },
}


@dataclass
class MissionSummary:
    outcome: str
    docked: bool
    final_distance_to_tether_m: float
    explored_length_m: float
    ground_truth_length_m: float
    explored_fraction: float
    loop_closures_true: int
    loop_closures_false: int
    false_places: int
    fixes_scored: int
    false_fixes: int
    false_fix_list: list[dict[str, Any]]
    map_matches_ground_truth: bool
    map_match_detail: str
    sim_time_s: float
    wall_time_s: float
    realtime_factor: float
    seed: int
    world: str
    guard_reason: str | None
    collisions: int
    distance_travelled_m: float
    places: int
    final_position_error_m: float
    final_speed_mps: float
    at_rest_s: float
    energy_used_wh: float
    counts: dict[str, int] = field(default_factory=dict)
    navigation: dict[str, Any] = field(default_factory=dict)
    mission: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class _Truth:
    """Ground truth kept aside for scoring (10 Hz), and the last sample."""

    def __init__(self) -> None:
        self.last: GroundTruth | None = None
        self.stamps: list[int] = []
        self.xyz: list[FloatArray] = []
        self.yaw: list[float] = []
        self.estimated: list[tuple[float, float]] = []
        self.moving_ns: int | None = None  # the last stamp at which it moved faster

    def add_estimate(self, x: float, y: float) -> None:
        self.estimated.append((x, y))

    def estimated_track(self) -> FloatArray:
        return np.asarray(self.estimated, dtype=np.float64).reshape(-1, 2)

    def add(self, gt: GroundTruth) -> None:
        self.last = gt
        if float(np.linalg.norm(gt.velocity_world)) > DOCKED_SPEED_MPS or self.moving_ns is None:
            self.moving_ns = int(gt.stamp_ns)
        if self.stamps and gt.stamp_ns - self.stamps[-1] < 100_000_000:
            return
        self.stamps.append(int(gt.stamp_ns))
        self.xyz.append(np.asarray(gt.position_world, dtype=np.float64).copy())
        self.yaw.append(euler_from_q_wxyz(gt.q_wxyz)[2])

    def at(self, stamp_ns: int) -> FloatArray:
        if not self.stamps:
            raise HilError("the vehicle sent no ground truth: places cannot be scored")
        k = int(np.searchsorted(np.asarray(self.stamps), stamp_ns))
        k = min(max(k, 0), len(self.stamps) - 1)
        return self.xyz[k]

    def track(self) -> FloatArray:
        return np.asarray(self.xyz).reshape(-1, 3)


FIX_EVENTS = {"relocalised": "outcome", "loop_closure": "pose_fix"}
"""The events of an accepted pose fix (relocalisations at places and landmarks, the
docking survey's, loop closures), and the data field that says it was accepted."""


class _FixScore:
    """Every accepted pose fix scored against the truth (strict scoring): the horizontal
    error of the estimate just before the control period that applied it and just
    after, and whether the truth is inside the 3-sigma ellipse after it."""

    def __init__(self) -> None:
        self.scored = 0
        self.false: list[dict[str, Any]] = []
        self._before: tuple[float, float, float, float] | None = None

    def before(self, agent: Agent, truth: _Truth) -> None:
        if truth.last is None:
            self._before = None
            return
        x = agent.navigator.nav.x.reshape(-1)
        p = truth.last.position_world
        self._before = (float(x[X]), float(x[Y]), float(p[0]), float(p[1]))

    def score(self, ev: Any, agent: Agent, truth: _Truth) -> None:
        if self._before is None or truth.last is None:
            return
        nav = agent.navigator.nav
        x = nav.x.reshape(-1)
        p = truth.last.position_world
        ex, ey, tx, ty = self._before
        err_before = math.hypot(ex - tx, ey - ty)
        d = np.array([float(x[X]) - float(p[0]), float(x[Y]) - float(p[1])])
        err_after = float(np.hypot(d[0], d[1]))
        P = nav.P[np.ix_([X, Y], [X, Y])]
        try:
            m2 = float(d @ np.linalg.solve(P, d))
        except np.linalg.LinAlgError:
            m2 = math.inf
        self.scored += 1
        away = err_after - err_before > FALSE_FIX_M
        outside = not m2 <= FALSE_FIX_CHI2
        ev.data["fix_error_before_m"] = round(err_before, 2)
        ev.data["fix_error_after_m"] = round(err_after, 2)
        ev.data["fix_false"] = bool(away or outside)
        if away or outside:
            self.false.append(
                {
                    "time_s": round(ev.stamp_ns / NS, 1),
                    "kind": ev.kind,
                    "text": ev.text,
                    "error_before_m": round(err_before, 2),
                    "error_after_m": round(err_after, 2),
                    "mahalanobis2": round(m2, 1) if math.isfinite(m2) else None,
                    "why": "moved away from the truth" if away else "truth outside 3 sigma",
                }
            )


Observer = Callable[[int, Agent, Any], None]
"""Called once per control period after the tree ticked: ``(now_ns, agent, tree)``."""


def run_mission(
    loaded: LoadedMission,
    out: Path,
    *,
    world: GridWorld | None = None,
    progress: ProgressSink = NULL_PROGRESS,
    link: VehicleLink | None = None,
    observers: Sequence[Observer] = (),
    extra_metadata: dict[str, dict[str, str]] | None = None,
) -> MissionSummary:
    """Run ``loaded`` (its seed is the run's) and write ``out``; returns the summary.

    ``link`` is the vehicle (default: the simulator in this process, built from the
    mission's world and seed); it is closed when the run ends. ``observers`` see every
    control period (the ground-station link is one).
    """
    wall0 = time.perf_counter()  # for the summary's wall_time_s only; the stack runs on sim time
    m = loaded.mission
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise HilError(f"{out}: cannot create the output directory ({exc.strerror})") from exc
    world = world or build_world(loaded.world_spec, loaded.world_base_dir)
    if link is None:
        link = InProcessLink(Simulator(world, loaded.simulator, m.seed))
    start = default_start(world)
    plan = m.stack_plan()  # the plan, not the simulator's settings that ride with it
    agent = Agent(plan, loaded.description, (start.x, start.y, start.z, start.yaw))
    tree = build_tree(plan, agent)
    truth = _Truth()
    truth_of: dict[int, str] = {}
    closures_true = closures_false = 0
    false_places: set[int] = set()
    fixes = _FixScore()
    limit_ns = round(m.limits.duration_s * NS)
    logging_on = m.logging.mcap
    metadata = {**_metadata(loaded, world, link), **(extra_metadata or {})}
    rec = (
        McapRecorder(out / "log.mcap", metadata=metadata, flush_every_ns=FLUSH_EVERY_NS)
        if logging_on
        else None
    )
    views = FoxgloveViews(rec) if rec is not None else None
    seen_events = 0
    map_version: tuple[int, int, int] = (-1, -1, -1)
    last_tip = ""
    next_estimate_ns = 0
    next_track_ns = 0
    progress.start(f"mission {m.name} in {world.name}", int(m.limits.duration_s))
    done_s = 0
    status = py_trees.common.Status.RUNNING
    clean = False  # a run that raises leaves its log as log.mcap.partial (no footer)
    try:
        if rec is not None:
            rec.__enter__()
            _write_world(rec, world)
        while link.now_ns < limit_ns:
            fixes.before(agent, truth)  # (a fix may come in a message or in the tick)
            command = agent.command()
            messages: list[Message] = [command, *link.step(command)]
            for msg in messages:
                if isinstance(msg, GroundTruth):
                    truth.add(msg)
                elif not isinstance(msg, CurrentTruth):  # the truth is never the stack's
                    agent.handle(msg)
                if rec is not None and _wanted(msg, m.logging.sonar, m.logging.ground_truth):
                    rec.write(msg)
            tree.tick()
            status = tree.root.status
            now = link.now_ns
            for observe in observers:
                observe(now, agent, tree)
            # scoring: attribute each new place to the true node where it was found
            for ev in agent.events[seen_events:]:
                if ev.kind == "place":
                    node = int(ev.data["node"])
                    true_xyz = truth.at(ev.stamp_ns)
                    nearest = nearest_true_place(world.graph, true_xyz)
                    dist = float(
                        np.linalg.norm(world.graph.nodes[nearest].position_world - true_xyz)
                    )
                    ev.data["true_node"] = nearest
                    ev.data["true_node_distance_m"] = round(dist, 2)
                    if dist <= TRUE_PLACE_M:
                        truth_of[node] = nearest
                    else:  # nowhere near a true place: a false one
                        false_places.add(node)
                        ev.data["false_place"] = True
                if ev.kind in FIX_EVENTS and ev.data.get(FIX_EVENTS[ev.kind]) == "accepted":
                    fixes.score(ev, agent, truth)
                if ev.kind == "loop_closure":
                    kept = truth_of.get(int(ev.data["kept"]))
                    ok = kept is not None and kept == truth_of.get(int(ev.data["merged"]))
                    closures_true += ok
                    closures_false += not ok
                    ev.data["true"] = bool(ok)
                if rec is not None:
                    _write_event(rec, ev)
            seen_events = len(agent.events)
            if now >= next_track_ns:
                xe = agent.navigator.nav.x.reshape(-1)
                truth.add_estimate(float(xe[X]), float(xe[Y]))
                next_track_ns = now + NS
            if rec is not None:
                if now >= next_estimate_ns:
                    _write_estimate(rec, agent, now)
                    next_estimate_ns = now + 100_000_000
                version = (len(agent.map.nodes), len(agent.map.edges), len(agent.map.loop_closures))
                if version != map_version:
                    _write_map(rec, agent.map, now)
                    map_version = version
                tip = tree.tip()
                tip_name = tip.name if tip is not None else ""
                if tip_name != last_tip:
                    rec.write_record(
                        "/autonomy/tree",
                        "minefish.TreeStatus",
                        TREE_SCHEMA,
                        now,
                        {
                            "stamp_ns": now,
                            "tip": tip_name,
                            "status": str(status.value),
                            "tree": py_trees.display.unicode_tree(tree.root, show_status=True),
                        },
                    )
                    last_tip = tip_name
            if views is not None:
                views.period(now, messages, _pose(agent), truth.last)
            s = int(now // NS)
            if s > done_s:
                progress.advance(s - done_s)
                done_s = s
            if status != py_trees.common.Status.RUNNING:
                break
        if views is not None:
            views.finish(link.now_ns)
        clean = True
    except OSError as exc:
        raise HilError(f"{out}: cannot write the log ({exc.strerror})") from exc
    finally:
        link.close()
        if rec is not None and clean:
            rec.close()
        elif rec is not None:
            rec.abort()
        progress.done()
    summary = _summarise(
        loaded,
        world,
        link.now_ns,
        agent,
        truth,
        truth_of,
        closures_true,
        closures_false,
        status,
        wall0,
        len(false_places),
        fixes,
    )
    body = summary.as_dict()
    (out / "summary.json").write_text(
        json.dumps(body, indent=2, sort_keys=True, default=str) + "\n"
    )
    if m.logging.plots:
        plot_map(out / "map.png", world, agent, truth, summary)
    return summary


def _wanted(msg: Message, sonar: bool, ground_truth: bool) -> bool:
    if not sonar and isinstance(msg, HorizontalSonarBeam | RadialSonarScan):
        return False
    return ground_truth or not isinstance(msg, GroundTruth | CurrentTruth)


def _metadata(
    loaded: LoadedMission, world: GridWorld, link: VehicleLink
) -> dict[str, dict[str, str]]:
    return {
        "minefish.run": {
            "version": __version__,
            "seed": str(loaded.mission.seed),
            "world_name": world.name,
            "kind": "mission",
        },
        "minefish.mission": {
            "json": json.dumps(loaded.effective_mission_dict(), sort_keys=True, default=str)
        },
        "minefish.world_spec": {"json": json.dumps(world.spec, sort_keys=True)},
        "minefish.simulator_config": {"json": loaded.simulator.model_dump_json()},
        # what the autonomy was told about its vehicle (not what was simulated)
        VEHICLE_DESCRIPTION_METADATA: {"json": loaded.description.model_dump_json()},
        # the vehicle the simulator simulated, drawn around the nominal one (ground
        # truth, like the trajectory: for scoring and analysis, never for the stack)
        **(
            {"minefish.vehicle_truth": {"json": link.sim.true_vehicle.model_dump_json()}}
            if isinstance(link, InProcessLink)
            else {}
        ),
        # the water's current the simulator simulated (hil.world.current; ground truth)
        **(
            {"minefish.current": link.sim.current.metadata()}
            if isinstance(link, InProcessLink)
            else {}
        ),
        # the vehicle interface; a link may name itself (``kind``) and its MAVLink dialect
        "minefish.link": {
            "kind": str(getattr(link, "kind", "in_process")),
            "dialect_hash": str(getattr(link, "dialect_hash", "")),
        },
    }


def _pose(agent: Agent) -> tuple[float, float, float, float, float, float]:
    p = agent.navigator.nav.pose()
    return (p.x, p.y, p.z, p.roll, p.pitch, p.yaw)


def _write_world(rec: McapRecorder, world: GridWorld) -> None:
    from hil.run_sim import write_world_scene

    write_world_scene(rec, world)


def _write_estimate(rec: McapRecorder, agent: Agent, now: int) -> None:
    nav = agent.navigator.nav
    x = nav.x.reshape(-1)
    P = nav.P
    yaw = float(x[YAW])
    rec.write_record(
        "/navigation/estimate",
        "minefish.Estimate",
        ESTIMATE_SCHEMA,
        now,
        {
            "stamp_ns": now,
            "x": float(x[X]),
            "y": float(x[Y]),
            "z": float(x[Z]),
            "yaw": yaw,
            "sigma_x": math.sqrt(max(float(P[X, X]), 0.0)),
            "sigma_y": math.sqrt(max(float(P[Y, Y]), 0.0)),
            "sigma_yaw": math.sqrt(max(float(P[YAW, YAW]), 0.0)),
        },
    )
    q = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    rec.write_pose(now, np.array([x[X], x[Y], x[Z]]), q, topic="/estimate/pose")


def _write_event(rec: McapRecorder, ev: Any) -> None:
    data = json.loads(json.dumps(ev.data, default=str))
    rec.write_record(
        "/autonomy/events",
        "minefish.AutonomyEvent",
        EVENT_SCHEMA,
        ev.stamp_ns,
        {"stamp_ns": ev.stamp_ns, "kind": ev.kind, "text": ev.text, "data": data},
    )
    level = (
        3
        if ev.kind
        in ("guard", "collision", "loop_rejected", "unexpected_place", "dock_failed", "no_way_home")
        else 2
    )
    rec.write_log(ev.stamp_ns, level, f"{ev.kind}: {ev.text}", "autonomy")


def _write_map(rec: McapRecorder, tmap: TopologicalMap, now: int) -> None:
    body = tmap.to_dict()
    rec.write_record(
        "/map/graph", "minefish.TopologicalMap", MAP_SCHEMA, now, {"stamp_ns": now, **body}
    )
    lines = []
    for e in tmap.edges.values():
        za = float(tmap.nodes[e.a].xyz[2]) if e.a in tmap.nodes else 0.0
        if len(e.path_xy) >= 2:
            lines.append(np.column_stack([e.path_xy, np.full(len(e.path_xy), za)]))
    if lines:
        rec.write_scene_lines(
            now, "/map/scene", "topological_map", lines, (0.1, 0.9, 0.3, 1.0), 0.25
        )
    marks = [np.array([n.xyz, n.xyz + np.array([0.0, 0.0, 2.0])]) for n in tmap.places()]
    if marks:
        rec.write_scene_lines(now, "/map/places", "places", marks, (1.0, 0.2, 0.2, 1.0), 0.4)
    kept = [tmap.nodes[lc.kept].xyz for lc in tmap.loop_closures if lc.kept in tmap.nodes]
    if kept:
        rings = [
            np.array([p + np.array([0.0, 0.0, 2.5]), p + np.array([0.0, 0.0, 4.0])]) for p in kept
        ]
        rec.write_scene_lines(
            now, "/map/loop_closures", "loop_closures", rings, (1.0, 0.85, 0.0, 1.0), 0.8
        )


def _outcome(
    agent: Agent,
    final_dist: float,
    status: py_trees.common.Status,
    timed_out: bool,
    speed_mps: float,
    rest_s: float,
) -> str:
    """The mission's outcome by the truth. Docked is strict: the agent says so, and the
    vehicle is truly within the dock tolerance of the tether, slower than
    :data:`DOCKED_SPEED_MPS` and has been for :data:`DOCKED_REST_S`."""
    if (
        agent.docked
        and final_dist <= _dock_tolerance(agent)
        and speed_mps <= DOCKED_SPEED_MPS
        and rest_s >= DOCKED_REST_S
    ):
        return "docked"
    if final_dist <= NEAR_TETHER_M:
        return "returned_not_docked"
    if agent.collisions and not timed_out:
        return "collided"
    if status == py_trees.common.Status.FAILURE and not timed_out:
        return "aborted"
    return "lost"


def _dock_tolerance(agent: Agent) -> float:
    dock = agent.mission_plan.dock
    return dock.tolerance_m if dock is not None else 0.5


def _summarise(
    loaded: LoadedMission,
    world: GridWorld,
    now_ns: int,
    agent: Agent,
    truth: _Truth,
    truth_of: dict[int, str],
    closures_true: int,
    closures_false: int,
    status: py_trees.common.Status,
    wall0: float,
    false_places: int,
    fixes: _FixScore,
) -> MissionSummary:
    if truth.last is None:
        raise HilError("the vehicle sent no ground truth: the run cannot be scored")
    final_xyz = np.asarray(truth.last.position_world, dtype=np.float64)
    sim_s = now_ns / NS
    tether = np.asarray(world.tether_world)
    final_dist = float(np.linalg.norm(final_xyz - tether))
    timed_out = status == py_trees.common.Status.RUNNING
    speed = float(np.linalg.norm(truth.last.velocity_world))
    rest_s = (truth.last.stamp_ns - (truth.moving_ns or truth.last.stamp_ns)) / NS
    outcome = _outcome(agent, final_dist, status, timed_out, speed, rest_s)
    track = truth.track()
    explored = explored_true_length_m(world.graph, track)
    total = reachable_length_m(world.graph)
    matches, detail = map_matches_ground_truth(
        agent.map, truth_of, world.graph, track, max_depth_m=loaded.mission.limits.max_depth_m
    )
    x = agent.navigator.nav.x.reshape(-1)
    err = float(np.linalg.norm(np.array([x[X], x[Y]]) - final_xyz[:2]))
    wall = time.perf_counter() - wall0
    reason = agent.operator.status().guard_reason
    nav_counts = agent.navigator.counts()
    return MissionSummary(
        outcome=outcome,
        docked=outcome == "docked",
        final_distance_to_tether_m=round(final_dist, 3),
        explored_length_m=round(explored, 1),
        ground_truth_length_m=round(total, 1),
        explored_fraction=round(explored / total, 4) if total > 0 else 0.0,
        loop_closures_true=closures_true,
        loop_closures_false=closures_false,
        false_places=false_places,
        fixes_scored=fixes.scored,
        false_fixes=len(fixes.false),
        false_fix_list=list(fixes.false),
        map_matches_ground_truth=matches,
        map_match_detail=detail,
        sim_time_s=round(sim_s, 1),
        wall_time_s=round(wall, 1),
        realtime_factor=round(sim_s / wall, 1) if wall > 0 else 0.0,
        seed=loaded.mission.seed,
        world=world.name,
        guard_reason=reason if isinstance(reason, str) else None,
        collisions=agent.collisions,
        distance_travelled_m=round(float(truth.last.path_m), 1),
        places=len(agent.map.places()),
        final_position_error_m=round(err, 3),
        final_speed_mps=round(speed, 3),
        at_rest_s=round(rest_s, 1),
        energy_used_wh=round(agent.energy_used_wh, 2),
        counts=dict(agent.counts),
        navigation={"filter": nav_counts["filter"], "matcher": nav_counts["matcher"]},
        mission=loaded.effective_mission_dict(),
    )


def plot_map(
    path: Path, world: GridWorld, agent: Agent, truth: _Truth, summary: MissionSummary
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 8))
    for i, e in enumerate(world.graph.edges):
        p = e.polyline_world
        ax.plot(
            p[:, 0],
            p[:, 1],
            "-",
            color="0.85",
            lw=6,
            solid_capstyle="round",
            label="true tunnels" if i == 0 else None,
            zorder=1,
        )
    track = truth.track()
    if len(track):
        ax.plot(track[:, 0], track[:, 1], "-", color="0.25", lw=1.0, label="true track", zorder=2)
    est = truth.estimated_track()
    if len(est):
        ax.plot(est[:, 0], est[:, 1], "-", color="tab:blue", lw=1.0, alpha=0.8)
        ax.plot([], [], "-", color="tab:blue", label="estimated track")
    tmap = agent.map
    for i, edge in enumerate(tmap.edges.values()):
        ax.plot(
            edge.path_xy[:, 0],
            edge.path_xy[:, 1],
            "-",
            color="tab:green",
            lw=1.5,
            alpha=0.9,
            label="map tunnels (estimated)" if i == 0 else None,
            zorder=3,
        )
    colours = {
        "tether": "tab:orange",
        "junction": "tab:red",
        "dead_end": "tab:purple",
        "room": "tab:brown",
    }
    shown: set[str] = set()
    for n in tmap.places():
        kind = "room" if n.room else n.kind
        ax.plot(
            n.xyz[0],
            n.xyz[1],
            "o" if kind != "tether" else "*",
            color=colours.get(kind, "k"),
            ms=8 if kind != "tether" else 14,
            label=("room off a tunnel" if n.room else kind.replace("_", " "))
            if kind not in shown
            else None,
            zorder=5,
        )
        shown.add(kind)
    lms = [n.xyz for n in tmap.nodes.values() if n.kind == "landmark"]
    if lms:
        a = np.array(lms)
        ax.plot(
            a[:, 0], a[:, 1], ".", color="tab:cyan", ms=2, label="slide-image landmarks", zorder=4
        )
    for k, lc in enumerate(tmap.loop_closures):
        kept = tmap.nodes.get(lc.kept)
        if kept is not None:
            ax.plot(
                kept.xyz[0],
                kept.xyz[1],
                "s",
                mfc="none",
                mec="gold",
                mew=2.5,
                ms=14,
                label="loop closure" if k == 0 else None,
                zorder=6,
            )
    t = world.tether_world
    ax.plot(t[0], t[1], "k^", ms=10, label="tether (true)", zorder=6)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(
        f"{summary.world} seed {summary.seed}: {summary.outcome}, explored"
        f" {summary.explored_length_m:.0f}/{summary.ground_truth_length_m:.0f} m,"
        f" loop closures {summary.loop_closures_true} true, {summary.loop_closures_false} false",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100, metadata={"Software": None})
    plt.close(fig)

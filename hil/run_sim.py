"""``minefish simulate``: drive a route through a world and record every message to MCAP.

The steps: build the world, plan the route, then step the simulator under the
ground-truth path follower until the route is done (or the time limit), writing
every sensor message, the commands and the ground truth, plus Foxglove views (the
pose, the radial sonar as point clouds, the tunnel graph as a scene, events as log
lines). The file's metadata holds what reproduces it: seed, world spec, simulator
and sensor configuration, route and version.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hil.errors import HilError
from hil.log.mcap_log import McapRecorder
from hil.route import DiveLine, Route, RouteFollower, make_route
from hil.simulator import Simulator, SimulatorConfig
from hil.world.grid_world import GridWorld
from minefish import __version__
from minefish.core.progress import NULL_PROGRESS, ProgressSink
from minefish.vehicle.messages import CollisionEvent, GroundTruth, Message, RadialSonarScan
from minefish.vehicle.poses import PoseHistory, radial_scan_world_points

log = logging.getLogger(__name__)

POSE_PERIOD_NS = 100_000_000  # Foxglove pose at 10 Hz
STUCK_AFTER_S = 300.0  # no progress along the route for this long: give up


@dataclass
class SimulationSummary:
    out: str
    world: str
    seed: int
    completed: bool
    stopped: str  # "route complete", "time limit reached" or "stuck"
    sim_time_s: float
    distance_m: float
    route_length_m: float
    route_nodes: list[str]
    collisions: int
    final_distance_to_tether_m: float
    message_counts: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def run_metadata(
    world: GridWorld,
    config: SimulatorConfig,
    seed: int,
    route: Route | None,
    sim: Simulator | None = None,
) -> dict[str, dict[str, str]]:
    """The log's metadata records; with ``sim``, also what it simulated (the true
    vehicle and the water's current: ground truth, as ``minefish run`` records them)."""
    truth = (
        {
            "minefish.vehicle_truth": {"json": sim.true_vehicle.model_dump_json()},
            "minefish.current": sim.current.metadata(),
            "minefish.sensor_truth": {"json": json.dumps(sim.sensor_truth(), sort_keys=True)},
        }
        if sim is not None
        else {}
    )
    return {
        "minefish.run": {
            "version": __version__,
            "seed": str(seed),
            "world_name": world.name,
            "world_seed": str(world.seed),
            "route": json.dumps(route.nodes if route else []),
        },
        "minefish.world_spec": {"json": json.dumps(world.spec, sort_keys=True)},
        "minefish.simulator_config": {"json": config.model_dump_json()},
        **truth,
    }


def write_world_scene(rec: McapRecorder, world: GridWorld, stamp_ns: int = 0) -> None:
    graph = world.graph
    rec.write_scene_lines(
        stamp_ns,
        "/world/graph",
        "tunnels",
        [e.polyline_world for e in graph.edges],
        (0.2, 0.6, 1.0, 1.0),
        0.3,
    )
    rec.write_scene_lines(
        stamp_ns,
        "/world/tether",
        "tether",
        [np.array([world.tether_world, world.tether_world + np.array([0.0, 0.0, 3.0])])],
        (1.0, 0.5, 0.0, 1.0),
        0.4,
    )


def simulate(
    world: GridWorld,
    out: Path,
    *,
    seed: int,
    route: str | Sequence[str] = "auto",
    config: SimulatorConfig | None = None,
    cruise_mps: float = 0.5,
    max_sim_time_s: float | None = None,
    line: DiveLine | None = None,
    progress: ProgressSink = NULL_PROGRESS,
) -> SimulationSummary:
    """Drive ``route`` through ``world``, recording to ``out``; returns the summary.
    ``line``: fly this dive's own line off the centre line (seeded by ``seed``)."""
    cfg = config or SimulatorConfig()
    plan = make_route(world.graph, route)
    sim = Simulator(world, cfg, seed)
    own_line = None
    if line is not None:
        own_line = (line, np.random.default_rng(np.random.SeedSequence(seed).spawn(13)[12]))
    follower = RouteFollower(plan, cfg.vehicle, cruise_mps, world, line=own_line)
    limit_s = (
        max_sim_time_s if max_sim_time_s is not None else (60.0 + 3.0 * plan.length_m / cruise_mps)
    )
    poses = PoseHistory(max_samples=2000)
    counts: dict[str, int] = {}
    next_pose_ns = 0
    done_m = 0
    progress.start(f"simulate {world.name}", max(1, int(plan.length_m)))
    try:
        with McapRecorder(out, metadata=run_metadata(world, cfg, seed, plan, sim)) as rec:
            write_world_scene(rec, world)
            rec.write_log(0, 2, f"start at the tether; route {plan.length_m:.0f} m", "simulate")
            best_m, best_s = 0.0, 0.0
            stuck = False
            while not follower.done and sim.clock.now_s < limit_s:
                command = follower.command(sim.vehicle.state, sim.clock.now_ns)
                messages: list[Message] = [command, *sim.step(command)]
                for msg in messages:
                    rec.write(msg)
                    name = type(msg).__name__
                    counts[name] = counts.get(name, 0) + 1
                    if isinstance(msg, GroundTruth):
                        poses.add_ground_truth(msg)
                        if msg.stamp_ns >= next_pose_ns:
                            rec.write_pose(msg.stamp_ns, msg.position_world, msg.q_wxyz)
                            rec.write_transform(
                                msg.stamp_ns, "world", "base_link", msg.position_world, msg.q_wxyz
                            )
                            next_pose_ns = msg.stamp_ns + POSE_PERIOD_NS
                    elif isinstance(msg, CollisionEvent):
                        rec.write_log(msg.stamp_ns, 4, "collision with the wall", "vehicle")
                # Radial turns are placed once the step's ground truth is in the history.
                for msg in messages:
                    if isinstance(msg, RadialSonarScan):
                        placed = radial_scan_world_points(msg, poses)
                        if placed is not None and len(placed[0]):
                            rec.write_point_cloud(msg.stamp_ns, placed[0], "/radial_sonar/points")
                now_m = int(follower.progress_m)
                if now_m > done_m:
                    progress.advance(now_m - done_m)
                    done_m = now_m
                if follower.progress_m > best_m + 0.5:
                    best_m, best_s = follower.progress_m, sim.clock.now_s
                elif sim.clock.now_s - best_s > STUCK_AFTER_S:
                    stuck = True
                    break
            completed = follower.done
            stopped = "route complete" if completed else "stuck" if stuck else "time limit reached"
            rec.write_log(sim.clock.now_ns, 2 if completed else 3, stopped, "simulate")
    except OSError as exc:
        raise HilError(f"{out}: cannot write the recording ({exc.strerror})") from exc
    finally:
        progress.done()
    state = sim.vehicle.state
    return SimulationSummary(
        out=str(out),
        world=world.name,
        seed=seed,
        completed=completed,
        stopped=stopped,
        sim_time_s=sim.clock.now_s,
        distance_m=float(state.path_m),
        route_length_m=plan.length_m,
        route_nodes=plan.nodes,
        collisions=sim.vehicle.collisions,
        final_distance_to_tether_m=float(np.linalg.norm(state.position - world.tether_world)),
        message_counts=dict(sorted(counts.items())),
    )

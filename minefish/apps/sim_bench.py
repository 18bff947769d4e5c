"""``minefish bench sim``: how fast and how big the simulator is.

Figures, all measured in one run:

* ``world_build_s`` - building a 2 km two-level procedural mine from its spec;
* ``rays_per_second`` - one batch of rays cast from points along the tunnels, all
  cores; ``rays_per_second_single_core`` the same on one thread; and the same per
  world source (``rays_per_second_by_world``: mine, real survey, real point cloud,
  procedural cave - whichever sources this build has);
* ``realtime_factor`` - sim time over wall time driving the mine's route with every
  sensor at its default rate and everything recorded to MCAP, on one thread;
* ``peak_memory_mb`` - the process's peak resident memory.

Wall-clock timing is what a benchmark is for; nothing here feeds the stack.
"""

from __future__ import annotations

import resource
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from hil.run_sim import simulate
from hil.world.grid_world import GridWorld
from hil.world.mine import MineSpec, build_mine
from hil.world.sdf_grid import PARALLEL_MIN
from minefish.core.progress import NULL_PROGRESS, ProgressSink

TARGET_REALTIME = 50.0
TARGET_BUILD_S = 10.0
TARGET_MEMORY_MB = 2048.0
REPO_WORLDS = Path(__file__).resolve().parents[2] / "missions" / "worlds"


def _ray_batch(world: GridWorld, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    pts = np.concatenate([e.polyline_world for e in world.graph.edges])
    # points along the tunnels: interpolate between consecutive polyline vertices
    k = rng.integers(0, len(pts) - 1, n)
    f = rng.random(n)[:, None]
    origins = pts[k] + f * (pts[k + 1] - pts[k])
    wet = world.in_water(origins)
    origins = origins[wet]
    dirs = rng.normal(size=origins.shape)
    return origins, dirs


def rays_per_second(
    world: GridWorld, n: int = 400_000, seed: int = 0, threads: int | None = None
) -> float:
    import numba

    origins, dirs = _ray_batch(world, n, seed)
    previous = numba.get_num_threads()
    try:
        if threads is not None:
            numba.set_num_threads(threads)
        # compile / warm both the serial and the parallel kernels before timing
        warm = min(len(origins), PARALLEL_MIN + 1)
        world.cast_rays(origins[:warm], dirs[:warm], 20.0)
        world.cast_rays(origins[:100], dirs[:100], 20.0)
        t0 = time.perf_counter()
        world.cast_rays(origins, dirs, 20.0)
        return len(origins) / (time.perf_counter() - t0)
    finally:
        numba.set_num_threads(previous)


def _other_worlds(quick: bool) -> dict[str, GridWorld]:
    from hil.world.spec import REGISTRY, load_world

    out: dict[str, GridWorld] = {}
    candidates = {
        "survey": "cave_suhadolca.yaml",
        "point_cloud": "mine_pcr.yaml",
        "cave": "cave_procedural.yaml",
    }
    for kind, name in candidates.items():
        path = REPO_WORLDS / name
        if kind in REGISTRY and path.exists() and not quick:
            out[kind] = load_world(path)
    return out


def run_sim_bench(
    *, quick: bool = False, profile: str | None = None, progress: ProgressSink = NULL_PROGRESS
) -> dict[str, Any]:
    """The figures of the module docstring; the run under simulator profile ``profile``
    (default: the commands' default, realistic)."""
    import numba

    from hil.profiles import COMMAND_PROFILE
    from hil.simulator import SimulatorConfig

    config = SimulatorConfig(profile=profile or COMMAND_PROFILE)

    spec = MineSpec(
        name="bench-mine",
        seed=11,
        target_length_m=400 if quick else 2000,
        levels=1 if quick else 2,
        loops=1 if quick else 3,
        dead_end_headings=2 if quick else 4,
        stopes=1 if quick else 2,
    )
    progress.start("bench sim", 4)
    t0 = time.perf_counter()
    world = build_mine(spec)
    build_s = time.perf_counter() - t0
    progress.advance()
    n_rays = 50_000 if quick else 400_000
    rps = rays_per_second(world, n_rays)
    rps_single = rays_per_second(world, n_rays // 4, threads=1)
    by_world = {"mine": rps_single}
    for kind, w in _other_worlds(quick).items():
        by_world[kind] = rays_per_second(w, n_rays // 4, threads=1)
    progress.advance()
    sim_seconds = 60.0 if quick else 600.0
    previous = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            summary = simulate(
                world, Path(tmp) / "bench.mcap", seed=1, config=config, max_sim_time_s=sim_seconds
            )
            wall = time.perf_counter() - t0
            mcap_mb = (Path(tmp) / "bench.mcap").stat().st_size / 1e6
    finally:
        numba.set_num_threads(previous)
    progress.advance()
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    progress.advance()
    progress.done()
    return {
        "world": {
            "name": spec.name,
            "length_m": world.graph.total_length_m,
            "junctions": len(world.graph.junctions),
            "grid_mb": world.grid.memory_bytes / 1e6,
            "resolution_m": world.grid.resolution_m,
        },
        "profile": config.profile,
        "world_build_s": build_s,
        "rays_per_second": rps,
        "rays_per_second_single_core": rps_single,
        "rays_per_second_by_world": by_world,
        "realtime_factor": summary.sim_time_s / wall,
        "sim_time_s": summary.sim_time_s,
        "wall_time_s": wall,
        "messages": sum(summary.message_counts.values()),
        "mcap_mb": mcap_mb,
        "peak_memory_mb": peak_mb,
        "targets": {
            "realtime_factor": {
                "target": f">= {TARGET_REALTIME}",
                "met": summary.sim_time_s / wall >= TARGET_REALTIME,
            },
            "world_build_s": {"target": f"< {TARGET_BUILD_S}", "met": build_s < TARGET_BUILD_S},
            "peak_memory_mb": {
                "target": f"< {TARGET_MEMORY_MB}",
                "met": peak_mb < TARGET_MEMORY_MB,
            },
        },
        "quick": quick,
    }


def format_sim_table(r: dict[str, Any]) -> str:
    w = r["world"]
    lines = [
        f"world: {w['name']}, {w['length_m']:.0f} m of tunnel, {w['junctions']} junctions, "
        f"grid {w['grid_mb']:.0f} MB at {w['resolution_m']} m",
        f"world build:            {r['world_build_s']:8.2f} s",
        f"rays per second:        {r['rays_per_second']:12,.0f} (all cores)",
        f"rays per second:        {r['rays_per_second_single_core']:12,.0f} (one core)",
    ]
    for kind, v in r["rays_per_second_by_world"].items():
        lines.append(f"  {kind:<21} {v:12,.0f} (one core)")
    lines += [
        f"sim time / wall time:   {r['realtime_factor']:8.1f} x  "
        f"({r['sim_time_s']:.0f} s simulated in {r['wall_time_s']:.1f} s, one core, "
        f"{r['messages']:,} messages, {r['mcap_mb']:.1f} MB MCAP)",
        f"peak memory:            {r['peak_memory_mb']:8.0f} MB",
    ]
    for name, t in r["targets"].items():
        lines.append(f"target {name} {t['target']}: {'met' if t['met'] else 'MISSED'}")
    return "\n".join(lines)

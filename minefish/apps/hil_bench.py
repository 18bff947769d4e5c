"""``minefish bench hil``: what the MAVLink bridge costs.

Figures, measured in one run:

* ``codec`` - the codec alone on real control periods (the simulator's own messages
  from the first minute of the mission): encode (messages to packet bytes) and decode
  (bytes through pymavlink's parser back to messages), in microseconds per period and
  messages per second, on one core;
* ``lockstep`` - the whole mission in lockstep over TCP on 127.0.0.1 (the simulator
  spawned in its own process): sim time over wall time, packets and bytes per second
  each way, round-trip latency per step (command sent to step complete: median, p95),
  the same less the simulator's stepping (what the link itself adds), and the share of
  each process's CPU time spent encoding and decoding;
* ``in_process`` - the same mission in one process, for comparison (its sim time over
  wall time, and the MAVLink run's extra wall time).

Wall-clock timing is what a benchmark is for; nothing here feeds the stack.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path
from typing import Any

from hil.mavlink.protocol import pack_all
from minefish.core.progress import NULL_PROGRESS, ProgressSink
from minefish.vehicle.mavlink.codec import Encoder
from minefish.vehicle.mavlink.dialect import load_dialect
from minefish.vehicle.mavlink.step_decoder import Decoder

TARGET_REALTIME = 10.0
QUICK_SIM_S = 60.0
CODEC_STEPS = 600


def _mission(path: Path | None, quick: bool) -> Any:
    from minefish.apps.mission import MISSIONS_DIR, load_mission

    loaded = load_mission(path if path is not None else MISSIONS_DIR / "short_loop.yaml")
    if quick:
        m = loaded.mission
        limits = m.limits.model_copy(update={"duration_s": QUICK_SIM_S})
        loaded = dataclasses.replace(loaded, mission=m.model_copy(update={"limits": limits}))
    return loaded


def codec_figures(loaded: Any, steps: int = CODEC_STEPS) -> dict[str, Any]:
    """Encode and decode the simulator's messages of ``steps`` control periods."""
    from hil.simulator import Simulator
    from hil.world.spec import build_world
    from minefish.vehicle.messages import ThrusterCommand

    world = build_world(loaded.world_spec, loaded.world_base_dir)
    sim = Simulator(world, loaded.simulator, loaded.mission.seed)
    batches = [
        sim.step(ThrusterCommand(sim.clock.now_ns, 0.3, 0.0, 0.0, 0.05)) for _ in range(steps)
    ]
    d = load_dialect()
    mav = d.MAVLink(None, 1, 1)
    encoder = Encoder(mav)
    t0 = time.perf_counter()
    blobs = [b"".join(pack_all(mav, encoder.encode(b))) for b in batches]
    encode_s = time.perf_counter() - t0
    rx = d.MAVLink(None, 1, 2)
    rx.robust_parsing = True
    decoder = Decoder(d)
    t0 = time.perf_counter()
    decoded = 0
    for blob in blobs:
        packets = [p for p in rx.parse_buffer(blob) or [] if p.get_msgId() >= 0]
        decoded += len(decoder.decode(packets))
    decode_s = time.perf_counter() - t0
    messages = sum(len(b) for b in batches)
    return {
        "steps": steps,
        "messages_per_step": messages / steps,
        "bytes_per_step": sum(len(b) for b in blobs) / steps,
        "encode_us_per_step": encode_s / steps * 1e6,
        "decode_us_per_step": decode_s / steps * 1e6,
        "encode_messages_per_s": messages / encode_s,
        "decode_messages_per_s": decoded / decode_s,
        "round_trip_exact_count": decoded == messages,
    }


def lockstep_figures(loaded: Any, out: Path, progress: ProgressSink) -> dict[str, Any]:
    """The mission over MAVLink in lockstep on loopback, simulator spawned."""
    from minefish.apps.hil_run import run_hil_mission

    cpu0 = time.process_time()
    wall0 = time.perf_counter()
    summary, figures = run_hil_mission(loaded, out, spawn=True, progress=progress)
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    link = figures["link"]
    c = link["counts"]
    timers = link["timers_s"]
    lat = link["latency_ms"]
    sim = figures.get("simulator", {})
    sc = sim.get("counts", {})
    sim_s = float(summary.sim_time_s)
    autonomy_codec = timers["parse_s"] + timers["decode_s"] + timers["encode_s"]
    return {
        "outcome": summary.outcome,
        "sim_time_s": sim_s,
        "wall_s": wall,
        "realtime_factor": sim_s / wall if wall > 0 else 0.0,
        "steps": c.get("steps", 0),
        "sim_to_autonomy_packets_per_s": c.get("packets_in", 0) / wall,
        "sim_to_autonomy_bytes_per_s": c.get("bytes_in", 0) / wall,
        "sim_to_autonomy_messages_per_s": sc.get("vehicle_messages_out", 0) / wall,
        "autonomy_to_sim_packets_per_s": sc.get("packets_in", 0) / wall,
        "autonomy_to_sim_bytes_per_s": c.get("bytes_out", 0) / wall,
        "step_latency_ms_median": lat["step_median"],
        "step_latency_ms_p95": lat["step_p95"],
        "link_latency_ms_median": lat["link_median"],
        "link_latency_ms_p95": lat["link_p95"],
        "autonomy_cpu_s": cpu,
        "autonomy_codec_cpu_share": autonomy_codec / cpu if cpu > 0 else 0.0,
        "simulator_cpu_s": sim.get("cpu_s", 0.0),
        "simulator_codec_cpu_share": (
            sim.get("encode_s", 0.0) / sim["cpu_s"] if sim.get("cpu_s") else 0.0
        ),
        "simulator_step_cpu_share": (
            sim.get("step_s", 0.0) / sim["cpu_s"] if sim.get("cpu_s") else 0.0
        ),
        "resends": sc.get("resends", 0),
    }


def in_process_figures(loaded: Any, out: Path, progress: ProgressSink) -> dict[str, Any]:
    from minefish.apps.run import run_mission

    wall0 = time.perf_counter()
    summary = run_mission(loaded, out, progress=progress)
    wall = time.perf_counter() - wall0
    return {
        "outcome": summary.outcome,
        "sim_time_s": float(summary.sim_time_s),
        "wall_s": wall,
        "realtime_factor": float(summary.sim_time_s) / wall if wall > 0 else 0.0,
    }


def run_hil_bench(
    *,
    mission: Path | None = None,
    quick: bool = False,
    profile: str | None = None,
    progress: ProgressSink = NULL_PROGRESS,
) -> dict[str, Any]:
    """The bridge's figures on ``mission`` (default short_loop) under simulator profile
    ``profile`` (default: the mission's own, else the commands' default, realistic)."""
    loaded = _mission(mission, quick).with_command_profile(profile)
    with tempfile.TemporaryDirectory(prefix="minefish-bench-hil-") as tmp:
        codec = codec_figures(loaded, 100 if quick else CODEC_STEPS)
        lockstep = lockstep_figures(loaded, Path(tmp) / "mavlink", progress)
        local = in_process_figures(loaded, Path(tmp) / "in_process", progress)
    local["mavlink_extra_wall"] = (
        lockstep["wall_s"] / local["wall_s"] - 1.0 if local["wall_s"] else 0.0
    )
    return {
        "mission": loaded.mission.name,
        "profile": loaded.simulator.profile,
        "quick": quick,
        "target_realtime_factor": TARGET_REALTIME,
        "meets_target": lockstep["realtime_factor"] >= TARGET_REALTIME,
        "codec": codec,
        "lockstep": lockstep,
        "in_process": local,
    }


def format_hil_table(r: dict[str, Any]) -> str:
    c, ls, ip = r["codec"], r["lockstep"], r["in_process"]
    rows = [
        f"minefish bench hil - mission {r['mission']}{' (quick)' if r['quick'] else ''}",
        "codec (one core, real control periods):",
        f"  {c['messages_per_step']:.1f} messages, {c['bytes_per_step']:.0f} bytes a step;"
        f" encode {c['encode_us_per_step']:.0f} us/step ({c['encode_messages_per_s']:,.0f} msg/s),"
        f" decode {c['decode_us_per_step']:.0f} us/step ({c['decode_messages_per_s']:,.0f} msg/s)",
        "lockstep over TCP loopback (simulator in its own process):",
        f"  {ls['outcome']}: {ls['sim_time_s']:.0f} s of sim time in {ls['wall_s']:.1f} s:"
        f" {ls['realtime_factor']:.1f}x real time (target {r['target_realtime_factor']:.0f}x:"
        f" {'met' if r['meets_target'] else 'NOT met'})",
        f"  simulator -> autonomy: {ls['sim_to_autonomy_packets_per_s']:,.0f} packets/s,"
        f" {ls['sim_to_autonomy_messages_per_s']:,.0f} messages/s,"
        f" {ls['sim_to_autonomy_bytes_per_s'] / 1e3:,.0f} kB/s",
        f"  autonomy -> simulator: {ls['autonomy_to_sim_packets_per_s']:,.0f} packets/s,"
        f" {ls['autonomy_to_sim_bytes_per_s'] / 1e3:,.1f} kB/s",
        f"  step round trip: median {ls['step_latency_ms_median']:.2f} ms, p95"
        f" {ls['step_latency_ms_p95']:.2f} ms; of which the link (less stepping): median"
        f" {ls['link_latency_ms_median']:.2f} ms, p95 {ls['link_latency_ms_p95']:.2f} ms",
        f"  codec share of CPU: autonomy {ls['autonomy_codec_cpu_share']:.1%} of"
        f" {ls['autonomy_cpu_s']:.0f} s, simulator {ls['simulator_codec_cpu_share']:.1%} of"
        f" {ls['simulator_cpu_s']:.0f} s (stepping {ls['simulator_step_cpu_share']:.1%})",
        f"in process: {ip['realtime_factor']:.1f}x real time ({ip['wall_s']:.1f} s);"
        f" MAVLink adds {ip['mavlink_extra_wall']:.0%} wall time",
    ]
    return "\n".join(rows)

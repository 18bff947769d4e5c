"""``minefish bench replay``: how fast a log replays, how big logs get, what a crash loses.

Three measurements on one mission (default: the default mission; ``quick``: the short
mission cut to 120 s):

1. **Log size**: the mission run in-process; bytes of ``log.mcap`` per hour of sim time,
   and the largest channels (uncompressed JSON bytes).
2. **Replay speed**: ``minefish replay`` of that log; sim time over wall time, and whether
   the replay was identical (it must be).
3. **A run killed mid-write**: the same mission in a child process, paused by an observer
   at a known sim time and killed there with SIGKILL by this process (no clean-up runs);
   the ``.partial`` it leaves is read back and compared with the complete log of step 1
   (the runs are deterministic, so that log says what the killed run had written): sim
   time and messages lost after the last readable one, the unreadable bytes at the tail,
   against the flush interval; then the partial is replayed. A second child, a plain
   ``minefish run``, is killed as soon as its log passes a size, to show that an
   unprepared kill leaves a readable, replayable log too.

Wall time is measured here, outside the stack, and only reported.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any, Final

from hil.errors import HilError
from hil.log.records import FileOrderReader, scan_log
from hil.log.replay_link import COMMAND_TOPIC, is_vehicle_message
from minefish.apps.mission import LoadedMission, default_mission_path, load_mission
from minefish.apps.replay import replay_log
from minefish.apps.run import FLUSH_EVERY_NS, run_mission
from minefish.core.progress import NULL_PROGRESS, ProgressSink

__all__ = ["cut_mission", "format_bench", "run_replay_bench"]

NS: Final = 1_000_000_000
QUICK_DURATION_S: Final = 120.0
SHORT_MISSION: Final = "short_loop.yaml"

_CHILD: Final = """
import sys, time
from pathlib import Path
from minefish.apps.mission import load_mission
from minefish.apps.replay_bench import cut_mission
from minefish.apps.run import run_mission
mission, out, kill_ns, duration, profile = sys.argv[1:6]
out, kill_ns = Path(out), int(kill_ns)
loaded = cut_mission(load_mission(mission), float(duration) if duration else None)
loaded = loaded.with_profile(profile or None)
def pause(now, agent, tree):
    if now >= kill_ns:
        print(now, flush=True)
        time.sleep(3600)
run_mission(loaded, out, observers=[pause])
"""


def cut_mission(loaded: LoadedMission, duration_s: float | None) -> LoadedMission:
    """``loaded`` with its time limit (and its exploration's) at most ``duration_s``."""
    if duration_s is None:
        return loaded
    m = loaded.mission
    plan = []
    for entry in m.plan:
        ex = entry.explore
        if ex is not None and ex.max_time_s is not None and ex.max_time_s > duration_s:
            entry = entry.model_copy(
                update={"explore": ex.model_copy(update={"max_time_s": duration_s})}
            )
        plan.append(entry)
    limits = m.limits.model_copy(update={"duration_s": duration_s})
    return dataclasses.replace(
        loaded, mission=m.model_copy(update={"limits": limits, "plan": plan})
    )


def _channel_bytes(log: Path) -> dict[str, int]:
    sizes: Counter[str] = Counter()
    for raw in FileOrderReader(log):
        sizes[raw.topic] += len(raw.data)
    return dict(sizes.most_common())


def _written_before_pause(reference: Path, kill_ns: int, step_ns: int) -> tuple[int, int]:
    """(messages, JSON bytes) the killed run had handed to its recorder when it paused:
    everything up to the vehicle messages of the period ending at ``kill_ns``."""
    period = kill_ns // step_ns - 1  # the period whose end is kill_ns
    commands = -1
    count = size = 0
    for raw in FileOrderReader(reference):
        if raw.topic == COMMAND_TOPIC:
            commands += 1
        elif commands == period and not is_vehicle_message(raw):
            break
        count += 1
        size += len(raw.data)
    return count, size


def _read_back(partial: Path) -> dict[str, Any]:
    scan = scan_log(partial)
    reader = FileOrderReader(partial)
    last = -1
    count = size = 0
    for raw in reader:
        last = max(last, raw.log_time)
        count += 1
        size += len(raw.data)
    return {
        "file_bytes": scan.size,
        "readable_to_byte": scan.end,
        "unreadable_tail_bytes": scan.size - scan.end,
        "readable_messages": count,
        "readable_json_bytes": size,
        "last_readable_s": last / NS if last >= 0 else None,
        "problem": scan.problem,
    }


def _replay_partial(partial: Path, out: Path) -> dict[str, Any]:
    report = replay_log(partial, out)
    return {
        "replayed_s": report["replay"]["sim_time_s"],
        "stopped": report["replay"]["stopped"],
        "identical": report["identical"],
    }


def _kill_at(
    mission: Path, duration_s: float | None, out: Path, kill_ns: int, profile: str | None = None
) -> Path:
    """Run ``mission`` in a child (under ``profile``; None: as the file says) and kill it
    once it has paused at ``kill_ns``; returns its partial log."""
    cmd = [sys.executable, "-c", _CHILD, str(mission), str(out), str(kill_ns)]
    cmd += ["" if duration_s is None else repr(duration_s), profile or ""]
    child = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None
        line = child.stdout.readline()
        if not line.strip():
            raise HilError(f"the child run ended before {kill_ns / NS:g} s (exit {child.wait()})")
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()
    return out / "log.mcap.partial"


def _kill_cli(mission: Path, profile: str, out: Path, kill_bytes: int) -> tuple[Path, float]:
    cmd = [sys.executable, "-m", "minefish", "-q", "run", str(mission), "--out", str(out)]
    cmd += ["--profile", profile]
    child = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    partial = out / "log.mcap.partial"
    t0 = time.perf_counter()
    try:
        while child.poll() is None:
            if partial.exists() and partial.stat().st_size >= kill_bytes:
                break
            time.sleep(0.05)
        else:
            raise HilError(f"`minefish run` ended (exit {child.returncode}) before it was killed")
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()
    return partial, time.perf_counter() - t0


def run_replay_bench(
    *,
    mission: Path | None = None,
    quick: bool = False,
    out: Path | None = None,
    profile: str | None = None,
    progress: ProgressSink = NULL_PROGRESS,
) -> dict[str, Any]:
    """The figures of the module docstring, under simulator profile ``profile``
    (default: the mission's own, else the commands' default, realistic)."""
    path = mission or (
        default_mission_path().with_name(SHORT_MISSION) if quick else default_mission_path()
    )
    duration = QUICK_DURATION_S if quick and mission is None else None
    if out is None:
        with tempfile.TemporaryDirectory(prefix="minefish-bench-replay-") as tmp:
            return _bench(path, duration, profile, Path(tmp), progress)
    return _bench(path, duration, profile, out, progress)


def _bench(
    path: Path, duration: float | None, profile: str | None, out: Path, progress: ProgressSink
) -> dict[str, Any]:
    loaded = cut_mission(load_mission(path), duration).with_command_profile(profile)
    sim = loaded.simulator
    profile = sim.profile
    step_ns = round(sim.substep_s * 1e9) * sim.substeps_per_step

    t0 = time.perf_counter()
    summary = run_mission(loaded, out / "run", progress=progress)
    run_wall = time.perf_counter() - t0
    log = out / "run" / "log.mcap"
    size = log.stat().st_size
    sim_s = summary.sim_time_s
    channels = _channel_bytes(log)

    t0 = time.perf_counter()
    report = replay_log(log, out / "replay", progress=progress)
    replay_wall = time.perf_counter() - t0
    replay_sim = float(report["replay"]["sim_time_s"])

    # halfway, and just before the next flush would have happened: the worst case
    kill_ns = round(sim_s * 0.5 * 10) * NS // 10 + FLUSH_EVERY_NS - step_ns
    partial = _kill_at(path, duration, out / "killed", kill_ns, profile)
    written, written_bytes = _written_before_pause(log, kill_ns, step_ns)
    back = _read_back(partial)
    last = back["last_readable_s"]
    killed = {
        "killed_at_s": kill_ns / NS,
        **back,
        "messages_written_at_kill": written,
        "messages_lost": written - back["readable_messages"],
        "json_bytes_lost": written_bytes - back["readable_json_bytes"],
        "sim_time_lost_s": round(kill_ns / NS - last, 3) if last is not None else None,
        "flush_interval_s": FLUSH_EVERY_NS / NS,
        "replay": _replay_partial(partial, out / "killed-replay"),
    }
    killed["within_one_flush"] = (
        killed["sim_time_lost_s"] is not None
        and killed["sim_time_lost_s"] <= FLUSH_EVERY_NS / NS + step_ns / NS
    )
    cli_partial, waited = _kill_cli(path, profile, out / "killed-cli", max(size * 2 // 5, 1 << 20))
    cli = {"wall_s_before_kill": round(waited, 1), **_read_back(cli_partial)}
    cli["replay"] = _replay_partial(cli_partial, out / "killed-cli-replay")

    return {
        "mission": str(path),
        "profile": profile,
        "duration_limit_s": duration,
        "log": {
            "sim_time_s": sim_s,
            "bytes": size,
            "mb_per_hour": round(size / 1e6 / (sim_s / 3600.0), 1) if sim_s > 0 else None,
            "run_wall_s": round(run_wall, 1),
            "run_realtime_factor": round(sim_s / run_wall, 1) if run_wall > 0 else None,
            "largest_channels_json_mb": {
                k: round(v / 1e6, 2) for k, v in list(channels.items())[:8]
            },
        },
        "replay": {
            "sim_time_s": replay_sim,
            "wall_s": round(replay_wall, 1),
            "speed": round(replay_sim / replay_wall, 1) if replay_wall > 0 else None,
            "identical": report["identical"],
        },
        "killed": killed,
        "killed_cli": cli,
        "cpu_count": os.cpu_count(),
    }


def format_bench(r: dict[str, Any]) -> str:
    log, rp, k, c = r["log"], r["replay"], r["killed"], r["killed_cli"]
    lines = [
        f"mission {r['mission']}"
        + (f" cut to {r['duration_limit_s']:g} s" if r["duration_limit_s"] else ""),
        f"log: {log['bytes'] / 1e6:.1f} MB for {log['sim_time_s']:.0f} s of sim time ="
        f" {log['mb_per_hour']} MB per hour (run {log['run_realtime_factor']}x real time)",
        "  largest channels (JSON MB): "
        + ", ".join(f"{t} {v}" for t, v in log["largest_channels_json_mb"].items()),
        f"replay: {rp['sim_time_s']:.0f} s of sim time in {rp['wall_s']} s = {rp['speed']}x"
        f" real time, {'identical' if rp['identical'] else 'DIVERGED'}",
        f"killed (SIGKILL at {k['killed_at_s']:g} s of sim time): readable up to"
        f" {k['last_readable_s']} s; lost {k['sim_time_lost_s']} s of sim time,"
        f" {k['messages_lost']} messages ({k['json_bytes_lost'] / 1e3:.0f} kB of JSON),"
        f" {k['unreadable_tail_bytes']} unreadable bytes at the tail; flush every"
        f" {k['flush_interval_s']:g} s: {'within' if k['within_one_flush'] else 'NOT within'}"
        " one chunk",
        f"  replay of the partial: {k['replay']['replayed_s']:.1f} s,"
        f" {'identical' if k['replay']['identical'] else 'DIVERGED'} ({k['replay']['stopped']})",
        f"killed `minefish run` after {c['wall_s_before_kill']} s: {c['file_bytes'] / 1e6:.1f} MB,"
        f" readable up to {c['last_readable_s']} s, {c['unreadable_tail_bytes']} unreadable"
        f" bytes; replay {c['replay']['replayed_s']:.1f} s,"
        f" {'identical' if c['replay']['identical'] else 'DIVERGED'}",
    ]
    return "\n".join(lines)

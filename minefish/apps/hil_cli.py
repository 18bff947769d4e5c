"""The ``minefish hil`` commands and ``minefish bench hil``.

:func:`add_hil_commands` registers them on ``minefish``'s parsers; each handler parses,
calls one use case (:mod:`hil.mavlink.server`, :mod:`minefish.apps.hil_run`,
:mod:`minefish.apps.hil_bench`) and prints; errors are the library's (bad input exits 2).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from hil.mavlink.errors import LinkInputError
from minefish.core.progress import ProgressSink

DEFAULT_SIM_URL = "tcp:127.0.0.1:4560"


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"a probability in [0, 1), got {value}")
    return value


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {value}")
    return value


def _add_fault_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("link faults (seeded; in the simulator's sending path)")
    g.add_argument("--faults", type=Path, help="a fault file (YAML, see hil/mavlink/faults.py)")
    g.add_argument("--loss", type=_probability, help="probability a packet is dropped")
    g.add_argument("--duplicate", type=_probability, help="probability a packet is sent twice")
    g.add_argument("--reorder", type=_probability, help="probability a packet is moved later")
    g.add_argument("--corrupt", type=_probability, help="probability a byte of a packet is hit")
    g.add_argument("--command-loss", type=_probability, help="probability a command is dropped")
    g.add_argument(
        "--stall",
        action="append",
        default=[],
        metavar="AT_S:DURATION_S",
        help="go silent at this sim time for this many wall seconds (repeatable)",
    )
    g.add_argument("--fault-seed", type=int, help="seed of the fault stream (default 0)")


def add_hil_commands(sub: Any, bench_sub: Any) -> None:
    """Register ``hil sim``, ``hil run`` and ``bench hil`` on minefish's subparsers."""
    from minefish.apps.cli import add_profile_option

    hil = sub.add_parser("hil", help="hardware in the loop: simulator and autonomy over MAVLink")
    hil_sub = hil.add_subparsers(dest="hil_cmd", metavar="ACTION", required=True)

    sim = hil_sub.add_parser(
        "sim",
        help="run the simulator behind a MAVLink TCP port (PX4-style, lockstep)",
        description=(
            "Build the world and run the simulator in this process, listening on --listen "
            "(loopback only). When the autonomy connects, step in lockstep: each control "
            "period waits for its HIL_ACTUATOR_CONTROLS, then the period's sensor packets "
            "and a step marker go back. --realtime paces to the wall clock instead. Ends "
            "when the autonomy disconnects. Give --mission to simulate exactly what "
            "'minefish run MISSION' / 'hil run MISSION' expect (world, simulator config, seed)."
        ),
    )
    sim.add_argument("world", type=Path, nargs="?", help="world spec (YAML)")
    sim.add_argument("--mission", type=Path, help="take world, simulator config and seed from it")
    sim.add_argument("--listen", default=DEFAULT_SIM_URL, help="tcp:HOST:PORT (port 0: any free)")
    sim.add_argument("--seed", type=int, help="override the seed (noise, and the world's)")
    sim.add_argument("--config", type=Path, help="simulator settings (YAML), with WORLD.yaml")
    sim.add_argument("--realtime", action="store_true", help="pace to the wall clock")
    sim.add_argument("--accept-timeout", type=_seconds, help="give up waiting for the autonomy")
    sim.add_argument("--stats", type=Path, help="write the session's figures here (JSON)")
    _add_fault_options(sim)
    add_profile_option(sim)
    sim.set_defaults(func=_cmd_hil_sim)

    run = hil_sub.add_parser(
        "run",
        help="run a mission with the vehicle over MAVLink (a 'hil sim' or one spawned here)",
        description=(
            "Run MISSION.yaml like 'minefish run', but with the vehicle behind a MAVLink "
            "link to 'minefish hil sim' at --sim (or one started here with --spawn-sim, on "
            "a free loopback port, stopped at the end). Writes DIR/log.mcap, "
            "DIR/summary.json, DIR/map.png and DIR/link.json."
        ),
    )
    run.add_argument("mission", type=Path, nargs="?", help="mission file (YAML)")
    run.add_argument("--sim", default=None, help=f"the simulator (default {DEFAULT_SIM_URL})")
    run.add_argument(
        "--spawn-sim", action="store_true", help="start the simulator here, on a free port"
    )
    run.add_argument("--out", type=Path, default=Path("hil-out"), help="output directory")
    run.add_argument("--seed", type=int, help="override the mission's seed (as minefish run)")
    run.add_argument("--gcs", help="also talk to a ground station, e.g. udpout:127.0.0.1:14550")
    run.add_argument("--gcs-signing-key", help="MAVLink 2 signing key for the GCS (64 hex digits)")
    run.add_argument("--gcs-tlog", type=Path, help="record the GCS link to this .tlog")
    run.add_argument(
        "--silence-after", type=_seconds, default=3.0, help="wall seconds of nothing = silent"
    )
    run.add_argument(
        "--give-up-after", type=_seconds, default=60.0, help="wall seconds of silence = failed"
    )
    run.add_argument("--realtime", action="store_true", help="with --spawn-sim: pace to the clock")
    _add_fault_options(run)
    add_profile_option(run)
    run.set_defaults(func=_cmd_hil_run)

    bench = bench_sub.add_parser(
        "hil",
        help="the MAVLink bridge: messages/s, lockstep speed, step latency, codec CPU share",
    )
    bench.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    bench.add_argument("--mission", type=Path, help="the mission to run (default short_loop)")
    bench.add_argument("--quick", action="store_true", help="one minute of sim time (a smoke test)")
    add_profile_option(bench)
    bench.set_defaults(func=_cmd_bench_hil)


def _faults(args: argparse.Namespace) -> Any:
    from hil.mavlink.faults import LinkFaults, load_faults, parse_stall

    base = load_faults(args.faults) if args.faults is not None else LinkFaults()
    update: dict[str, Any] = {}
    for name in ("loss", "duplicate", "reorder", "corrupt", "command_loss"):
        value = getattr(args, name)
        if value is not None:
            update[name] = value
    if args.stall:
        update["stalls"] = [*base.stalls, *(parse_stall(s) for s in args.stall)]
    if args.fault_seed is not None:
        if args.fault_seed < 0:
            raise LinkInputError("must be >= 0", field="--fault-seed", value=args.fault_seed)
        update["seed"] = args.fault_seed
    faults = LinkFaults.model_validate({**base.model_dump(), **update})
    return faults if faults.active else None


def _cmd_hil_sim(args: argparse.Namespace, progress: ProgressSink) -> int:
    from hil.mavlink.server import ServeOptions, serve_once, setup_from_mission, setup_from_world
    from hil.mavlink.transport import TcpAddress, parse_tcp_url

    if args.mission is not None:
        if args.world is not None:
            raise LinkInputError("give WORLD.yaml or --mission, not both", field="world")
        if args.config is not None:
            raise LinkInputError("the mission has its simulator settings", field="--config")
        from minefish.apps.mission import load_mission

        loaded = load_mission(args.mission).with_command_profile(args.profile)
        setup = setup_from_mission(loaded.with_seed(args.seed, world=True))
    elif args.world is not None:
        from minefish.apps.mission import command_simulator_config

        setup = setup_from_world(
            args.world, args.seed, command_simulator_config(args.config, args.profile)
        )
    else:
        raise LinkInputError("give a world spec (WORLD.yaml) or --mission", field="world")
    address = parse_tcp_url(args.listen, field="--listen", allow_port_zero=True)
    options = ServeOptions(
        realtime=args.realtime, faults=_faults(args), accept_timeout_s=args.accept_timeout
    )
    mode = "paced to the wall clock" if args.realtime else "lockstep"

    def announce(where: TcpAddress) -> None:
        print(
            f"minefish hil sim: listening on {where.url} ({mode}); world {setup.world.name}, "
            f"seed {setup.seed}",
            flush=True,
        )

    stats = serve_once(setup, address, options, announce)
    if args.stats is not None:
        _write_json(args.stats, stats)
    c = stats["counts"]
    print(
        f"minefish hil sim: {c.get('steps', 0)} steps, {stats['sim_time_s']:.1f} s of sim time "
        f"in {stats['wall_s']:.1f} s; {c.get('packets_out', 0)} packets out, "
        f"{c.get('resends', 0)} steps resent",
        flush=True,
    )
    return 0


def _signing_key(args: argparse.Namespace) -> bytes | None:
    if args.gcs_signing_key is None:
        return None
    if args.gcs is None:
        raise LinkInputError("a signing key needs --gcs", field="--gcs-signing-key")
    try:
        key = bytes.fromhex(args.gcs_signing_key)
    except ValueError:
        raise LinkInputError("not hexadecimal", field="--gcs-signing-key") from None
    if len(key) != 32:
        raise LinkInputError(
            f"a MAVLink 2 signing key is 32 bytes (64 hex digits), got {len(key)}",
            field="--gcs-signing-key",
        )
    return key


def _cmd_hil_run(args: argparse.Namespace, progress: ProgressSink) -> int:
    from hil.mavlink.link import LinkTiming
    from minefish.apps.hil_run import run_hil_mission
    from minefish.apps.mission import default_mission_path, load_mission

    loaded = load_mission(args.mission if args.mission is not None else default_mission_path())
    loaded = loaded.with_command_profile(args.profile)
    if args.seed is not None:
        loaded = loaded.with_seed(args.seed, world=True)
    if args.spawn_sim and args.sim is not None:
        raise LinkInputError("give --sim or --spawn-sim, not both", field="--sim")
    faults = _faults(args)
    if not args.spawn_sim and (faults is not None or args.realtime):
        raise LinkInputError(
            "faults and --realtime are the simulator's: give them to 'hil sim' (or use "
            "--spawn-sim)",
            field="--faults",
        )
    if args.give_up_after <= args.silence_after:
        raise LinkInputError("must be longer than --silence-after", field="--give-up-after")
    key = _signing_key(args)
    timing = LinkTiming(silence_after_s=args.silence_after, give_up_after_s=args.give_up_after)
    summary, figures = run_hil_mission(
        loaded,
        args.out,
        sim_url=None if args.spawn_sim else (args.sim or DEFAULT_SIM_URL),
        spawn=args.spawn_sim,
        realtime=args.realtime,
        faults=faults,
        timing=timing,
        gcs_url=args.gcs,
        gcs_signing_key=key,
        gcs_tlog=args.gcs_tlog,
        progress=progress,
    )
    c = figures["link"]["counts"]
    print(
        f"{args.out}: {summary.outcome} in {summary.world} (seed {summary.seed}) over MAVLink: "
        f"{summary.final_distance_to_tether_m:.2f} m from the tether; loop closures "
        f"{summary.loop_closures_true} true, {summary.loop_closures_false} false; "
        f"{summary.sim_time_s:.0f} s of sim time, {summary.realtime_factor:.0f}x real time; "
        f"{c.get('steps', 0)} steps, {c.get('packets_in', 0)} packets in, "
        f"{c.get('resends_incomplete', 0) + c.get('resends_timeout', 0)} steps asked again, "
        f"{c.get('bad_crc', 0)} bad CRC"
    )
    return 0 if summary.docked else 1


def _cmd_bench_hil(args: argparse.Namespace, progress: ProgressSink) -> int:
    from minefish.apps.hil_bench import format_hil_table, run_hil_bench

    result = run_hil_bench(
        mission=args.mission, quick=args.quick, profile=args.profile, progress=progress
    )
    print(format_hil_table(result))
    if args.json is not None:
        _write_json(args.json, result)
    return 0


def _write_json(path: Path, payload: object) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(payload, indent=2, sort_keys=True, default=str) + "\n")
    except OSError as exc:
        raise LinkInputError(f"cannot write ({exc.strerror})", source=str(path)) from exc

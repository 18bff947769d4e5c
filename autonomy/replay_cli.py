"""The ``minefish replay`` and ``minefish bench replay`` commands (parsing and printing).

:func:`add_replay_commands` registers both on the parsers of :mod:`minefish.cli`; the
work is done by :mod:`autonomy.replay` and :mod:`autonomy.replay_bench`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from minefish.errors import InvalidInputError
from minefish.progress import Progress


def add_replay_commands(sub: Any, bench_sub: Any) -> None:
    """Add ``replay`` to ``sub`` and ``replay`` to ``bench_sub`` (argparse sub-parsers)."""
    replay = sub.add_parser(
        "replay",
        help="run the autonomy again over a mission log and compare the logs channel by channel",
        description=(
            "Rebuild the mission, world and simulator settings from LOG.mcap's metadata, run "
            "the same autonomy against the logged vehicle messages (replay is one more "
            "vehicle interface: the recomputed commands are compared, not sent), write "
            "DIR/log.mcap and compare it with LOG.mcap channel by channel: estimates, map "
            "updates, events, tree statuses, commands. A log of the in-process simulator must "
            "be identical bit for bit; a MAVLink (HIL) log within a float tolerance. Writes "
            "DIR/replay.json and prints the first divergence. The replay always starts at "
            "the beginning (the stack's state depends on everything before): --until stops "
            "it, --from only narrows what is compared."
        ),
    )
    replay.add_argument("log", type=Path, help="a log of `minefish run` (or its .partial)")
    replay.add_argument("--out", type=Path, required=True, help="output directory")
    replay.add_argument(
        "--check", action="store_true", help="exit 1 when the replay diverges from the log"
    )
    replay.add_argument(
        "--from",
        dest="from_s",
        type=float,
        default=0.0,
        metavar="T",
        help="compare only what was logged at T seconds of sim time or later",
    )
    replay.add_argument(
        "--until",
        dest="until_s",
        type=float,
        metavar="T",
        help="stop after the last control period ending at or before T seconds",
    )
    replay.add_argument(
        "--force",
        action="store_true",
        help="replay a log of another minefish version (or configuration) and report",
    )
    replay.add_argument(
        "--tolerance",
        type=float,
        help="relative float tolerance (default: 0, exact, for in-process logs; 1e-6 for HIL)",
    )
    replay.set_defaults(func=_cmd_replay)

    bench = bench_sub.add_parser(
        "replay",
        help="replay speed, log size per hour, and what a run killed mid-write loses",
    )
    bench.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    bench.add_argument(
        "--mission", type=Path, help="the long mission to log and replay (default: the default)"
    )
    bench.add_argument(
        "--quick", action="store_true", help="the short mission throughout, for a smoke test"
    )
    bench.add_argument(
        "--out", type=Path, help="keep the logs here (default: a temporary directory)"
    )
    bench.set_defaults(func=_cmd_bench_replay)


def _cmd_replay(args: argparse.Namespace, progress: Progress) -> int:
    from autonomy.replay import format_report, replay_log

    report = replay_log(
        args.log,
        args.out,
        from_s=args.from_s,
        until_s=args.until_s,
        force=args.force,
        tolerance=args.tolerance,
        progress=progress,
    )
    progress.close()
    print(format_report(report))
    if args.check and not report["identical"]:
        return 1
    return 0


def _cmd_bench_replay(args: argparse.Namespace, progress: Progress) -> int:
    from autonomy.replay_bench import format_bench, run_replay_bench

    result = run_replay_bench(
        mission=args.mission, quick=args.quick, out=args.out, progress=progress
    )
    progress.close()
    print(format_bench(result))
    if args.json:
        try:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(result, indent=2, sort_keys=True) + "\n")
        except OSError as exc:
            raise InvalidInputError(
                f"cannot write ({exc.strerror})", source=str(args.json)
            ) from exc
    return 0

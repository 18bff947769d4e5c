"""The ``minefish replay`` and ``minefish bench replay`` commands (parsing and printing).

:func:`add_replay_commands` registers both on the parsers of :mod:`minefish.apps.cli`; the
work is done by :mod:`minefish.apps.replay` and :mod:`minefish.apps.replay_bench`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from minefish.core.errors import InvalidInputError
from minefish.core.progress import Progress


def add_replay_commands(sub: Any, bench_sub: Any) -> None:
    """Add ``replay`` to ``sub`` and ``replay`` to ``bench_sub`` (argparse sub-parsers)."""
    from minefish.apps.cli import add_profile_option

    replay = sub.add_parser(
        "replay",
        help="run the autonomy again over a mission log and compare the logs channel by channel",
        description=(
            "Rebuild the mission, world and simulator settings from LOG.mcap's metadata, run "
            "the same autonomy against the logged vehicle messages (replay is one more "
            "vehicle interface: the recomputed commands are compared, not sent), write "
            "DIR/log.mcap and compare it with LOG.mcap channel by channel: estimates, map "
            "updates, events, tree statuses, commands. Discrete content (events, places, the "
            "map, tree statuses, integers, strings, counts, stamps) must be identical; floats "
            "bit for bit when the log is from the in-process simulator and the numeric "
            "environment (CPU, BLAS kernel, library builds) is the recording's, else within a "
            "relative tolerance (1e-9 from another machine, 1e-6 over MAVLink). Writes "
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
        help=(
            "relative float tolerance (default: bit for bit for an in-process log replayed in"
            " the numeric environment that recorded it, 1e-9 in another, 1e-6 for a MAVLink"
            " log; 0 demands the same bytes); discrete content is always compared exactly"
        ),
    )
    replay.add_argument(
        "--absolute",
        type=float,
        metavar="A",
        help="absolute floor under --tolerance for values near zero (default: the tolerance)",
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
    add_profile_option(bench)
    bench.set_defaults(func=_cmd_bench_replay)

    decisions = bench_sub.add_parser(
        "decisions",
        help="how many discrete decisions change when the estimate moves by 1e-12",
        description=(
            "Record a mission (default: the default mission), replay it as it is and again"
            " with the navigation filter's state and covariance moved by one part in 10^12"
            " every control period, and count the discrete decisions that change (events,"
            " accepted and rejected measurements, places, loop closures, tree and pilot"
            " transitions): a decision that flips on such a change sits on a knife edge and"
            " will flip between machines."
        ),
    )
    decisions.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    decisions.add_argument(
        "--mission", type=Path, help="the mission to record (default: the default)"
    )
    decisions.add_argument("--log", type=Path, help="replay this mission log instead of recording")
    decisions.add_argument(
        "--quick", action="store_true", help="the short mission cut to 300 s, for a smoke test"
    )
    decisions.add_argument("--seed", type=int, default=0, help="seed of the perturbation's signs")
    decisions.add_argument(
        "--relative", type=float, default=1e-12, help="the perturbation, relative (default 1e-12)"
    )
    decisions.add_argument("--out", type=Path, help="keep the logs here (default: temporary)")
    add_profile_option(decisions)
    decisions.set_defaults(func=_cmd_bench_decisions)


def _cmd_replay(args: argparse.Namespace, progress: Progress) -> int:
    from minefish.apps.replay import format_report, replay_log

    report = replay_log(
        args.log,
        args.out,
        from_s=args.from_s,
        until_s=args.until_s,
        force=args.force,
        tolerance=args.tolerance,
        absolute=args.absolute,
        progress=progress,
    )
    progress.close()
    print(format_report(report))
    if args.check and not report["identical"]:
        return 1
    return 0


def _cmd_bench_replay(args: argparse.Namespace, progress: Progress) -> int:
    from minefish.apps.replay_bench import format_bench, run_replay_bench

    result = run_replay_bench(
        mission=args.mission,
        quick=args.quick,
        out=args.out,
        profile=args.profile,
        progress=progress,
    )
    progress.close()
    print(format_bench(result))
    _write_json(args.json, result)
    return 0


def _cmd_bench_decisions(args: argparse.Namespace, progress: Progress) -> int:
    from minefish.apps.decisions_bench import format_decisions, run_decisions_bench

    if not (args.relative > 0 and args.relative < 1e-3):
        raise InvalidInputError("must be in (0, 1e-3)", field="--relative", value=args.relative)
    result = run_decisions_bench(
        mission=args.mission,
        log=args.log,
        quick=args.quick,
        seed=args.seed,
        relative=args.relative,
        out=args.out,
        profile=args.profile,
        progress=progress,
    )
    progress.close()
    print(format_decisions(result))
    _write_json(args.json, result)
    return 0


def _write_json(path: Path | None, result: dict[str, Any]) -> None:
    if path is None:
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=2, sort_keys=True) + "\n")
    except OSError as exc:
        raise InvalidInputError(f"cannot write ({exc.strerror})", source=str(path)) from exc

"""The ``minefish`` command: parse, set up logging, call one use case, report.

This is the only place that configures logging, prints for humans, or exits.
Known errors (:class:`minefish.core.errors.MinefishError`) become one line on stderr and
exit code 2 (bad input) or 1 (other known failures); anything else is a bug and
shows its traceback. ``--debug`` shows the traceback for known errors too.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hil.profiles import COMMAND_PROFILE, PROFILES
from minefish import __version__

if TYPE_CHECKING:
    from minefish.apps.mission import LoadedMission
from minefish.core.errors import InvalidInputError, MinefishError
from minefish.core.progress import Progress

log = logging.getLogger("minefish")


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="minefish",
        description="Autonomy for small untethered AUVs that map flooded mines and caves.",
    )
    parser.add_argument("--version", action="version", version=f"minefish {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logs")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress display")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    demo = sub.add_parser(
        "demo",
        help="a simulated dive in a built-in cave: out and back, recognised with slide images",
        description=(
            "Simulate the vehicle with every sensor in a built-in flooded cave, driving out "
            "210 m and back to its tether; build a slide-image library on the way out and "
            "recognise the places on the way back (driven the other way). Writes run.mcap "
            "(open it in Foxglove), summary.json, library.npz and demo.png to --out."
        ),
    )
    demo.add_argument("--out", type=Path, default=Path("demo-out"), help="output directory")
    demo.add_argument("--seed", type=int, default=7, help="seed of the world and the noise")
    demo.add_argument(
        "--metric", default="kl", help="distance: sad, ssd, correlation or kl (default kl)"
    )
    demo.set_defaults(func=_cmd_demo)

    bench = sub.add_parser("bench", help="benchmarks that print figures")
    bench_sub = bench.add_subparsers(dest="bench", metavar="BENCH", required=True)
    perc = bench_sub.add_parser(
        "perception",
        help="slide-image distance metrics at the paper's scale and at 100k references",
    )
    perc.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    perc.add_argument("--seed", type=int, default=0)
    perc.add_argument(
        "--quick",
        action="store_true",
        help="small sizes, for a smoke test (figures not comparable)",
    )
    perc.set_defaults(func=_cmd_bench_perception)

    simulate = sub.add_parser(
        "simulate",
        help="drive a route through a world with every sensor, recorded to MCAP",
        description=(
            "Build the world of WORLD.yaml, drive a route through its ground-truth tunnel "
            "graph with a path follower that uses ground truth (data generation, not "
            "autonomy) and record every sensor message and the ground truth to MCAP."
        ),
    )
    simulate.add_argument("world", type=Path, nargs="?", help="world spec (YAML)")
    simulate.add_argument(
        "--route",
        default="auto",
        help="'auto' (every tunnel, out and back) or comma-separated node ids",
    )
    simulate.add_argument(
        "--out", type=Path, required=True, help="output .mcap (a directory for --scenario)"
    )
    simulate.add_argument("--seed", type=int, help="override the spec's seed (world and noise)")
    simulate.add_argument(
        "--scenario",
        choices=["two-runs"],
        help=(
            "the paper's experiment: two runs sharing a stretch, then diverging (through "
            "WORLD.yaml if given, else the built-in forked cave)"
        ),
    )
    simulate.add_argument(
        "--world",
        dest="world_option",
        type=Path,
        help="the world spec, as an option (with --scenario two-runs: the world to run it in)",
    )
    simulate.add_argument("--max-sim-time", type=float, help="stop after this much sim time [s]")
    simulate.add_argument(
        "--config",
        type=Path,
        help="vehicle and sensor settings (YAML: substep_s, vehicle, sensors)",
    )
    add_profile_option(simulate)
    simulate.set_defaults(func=_cmd_simulate)

    world = sub.add_parser("world", help="world specs")
    world_sub = world.add_subparsers(dest="world_cmd", metavar="ACTION", required=True)
    show = world_sub.add_parser("show", help="plan and elevation views of a world (PNG)")
    show.add_argument("spec", type=Path)
    show.add_argument("--out", type=Path, required=True)
    show.add_argument("--seed", type=int)
    show.set_defaults(func=_cmd_world_show)

    sim_bench = bench_sub.add_parser(
        "sim", help="rays per second and sim-time/wall-time for a 2 km mine, all sensors"
    )
    sim_bench.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    sim_bench.add_argument("--quick", action="store_true", help="a small world, for a smoke test")
    add_profile_option(sim_bench)
    sim_bench.set_defaults(func=_cmd_bench_sim)

    ext_bench = bench_sub.add_parser(
        "extraction",
        help="graph extraction from scanned procedural mines and caves against their truth",
    )
    ext_bench.add_argument("--mines", type=int, default=50, help="mine seeds (from 0)")
    ext_bench.add_argument("--caves", type=int, default=20, help="cave seeds (from 0)")
    ext_bench.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    ext_bench.set_defaults(func=_cmd_bench_extraction)

    index_bench = bench_sub.add_parser(
        "index",
        help="the KL index for 10^4-10^6 slide images against exhaustive search",
    )
    index_bench.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    index_bench.add_argument("--quick", action="store_true", help="small sizes, for a smoke test")
    index_bench.add_argument(
        "--cache", type=Path, help="keep the generated descriptors here between runs"
    )
    index_bench.set_defaults(func=_cmd_bench_index)

    nav_bench = bench_sub.add_parser(
        "navigation",
        help="EKF step and scan registration cost, and drift over seeded 500 m runs",
    )
    nav_bench.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    nav_bench.add_argument("--quick", action="store_true", help="one short run, for a smoke test")
    add_profile_option(nav_bench)
    nav_bench.add_argument(
        "--seed-base",
        type=int,
        default=0,
        help="first world and run seed (0: the development seeds; 1000: held out)",
    )
    nav_bench.set_defaults(func=_cmd_bench_navigation)

    experiment = sub.add_parser("experiment", help="evaluations that write figures and JSON")
    exp_sub = experiment.add_subparsers(dest="experiment", metavar="EXPERIMENT", required=True)
    slide = exp_sub.add_parser(
        "slide-images",
        help="the paper's evaluation (ROC, metrics, depth gates) with a Scan Context baseline",
        description=(
            "Make slide images from the radial sonar of a reference and a query run "
            "(placed by ground truth, as in the paper, or by each run's own navigation "
            "filter: --placement), build the library from the "
            "reference, query it with the other run and write DIR/results.json and one "
            "PNG per figure. With no recordings, first simulate the two-runs scenario "
            "(through WORLD.yaml if --world is given)."
        ),
    )
    slide.add_argument("--reference", type=Path, help="reference run (.mcap)")
    slide.add_argument("--query", type=Path, help="query run (.mcap)")
    slide.add_argument("--world", type=Path, help="world spec for the two-runs scenario")
    slide.add_argument("--seed", type=int, default=0, help="scenario seed (world and noise)")
    slide.add_argument("--max-sim-time", type=float, help="cut each simulated run [s]")
    slide.add_argument("--out", type=Path, required=True, help="output directory")
    slide.add_argument(
        "--placement",
        choices=["truth", "filter", "both"],
        default="truth",
        help=(
            "place the turns by ground truth (the paper's, default), by each run's "
            "navigation filter (what the vehicle has), or both side by side "
            "(results.json placement.<name>; the filter's PNGs in DIR/filter)"
        ),
    )
    add_profile_option(slide)
    slide.set_defaults(func=_cmd_experiment_slide_images)

    ev = sub.add_parser("eval", help="score a component over a recorded run")
    ev_sub = ev.add_subparsers(dest="eval", metavar="COMPONENT", required=True)
    nav_eval = ev_sub.add_parser(
        "navigation",
        help="run the EKF (and dead reckoning alone) over RUN.mcap and score both",
        description=(
            "Feed the recorded sensors (IMU, depth, tilt, thruster commands, horizontal "
            "sonar) through the navigation filter, and the same filter without scan "
            "matching; score both against the recording's ground truth. Writes "
            "DIR/navigation.json, trajectory.png, errors.png and TUM trajectory files."
        ),
    )
    nav_eval.add_argument("run", type=Path, help="a recorded run (.mcap)")
    nav_eval.add_argument("--out", type=Path, required=True, help="output directory")
    nav_eval.add_argument(
        "--no-thruster-model",
        action="store_true",
        help="predict velocity by a damped random walk instead of the thruster commands",
    )
    nav_eval.set_defaults(func=_cmd_eval_navigation)

    run = sub.add_parser(
        "run",
        help="run a mission in-process against the simulator (the default mission if no file)",
        description=(
            "Run MISSION.yaml (default: the built-in explore-and-return mission in a small "
            "flooded mine): undock, explore with the behaviour tree, recognise places, "
            "return along the topological map and dock. Writes DIR/log.mcap (open it in "
            "Foxglove), DIR/summary.json and DIR/map.png."
        ),
    )
    run.add_argument("mission", type=Path, nargs="?", help="mission file (YAML)")
    run.add_argument("--out", type=Path, default=Path("run-out"), help="output directory")
    run.add_argument(
        "--seed", type=int, help="override the mission's seed (the run's noise and the world's)"
    )
    add_profile_option(run)
    run.set_defaults(func=_cmd_run)

    campaign = sub.add_parser(
        "campaign",
        help="one mission per seed (each a new procedural world), with the figures over all",
    )
    campaign.add_argument("mission", type=Path, nargs="?", help="mission file (YAML)")
    campaign.add_argument(
        "--seeds",
        default="held-out:20",
        help=(
            "held-out[:N] (100000-100999, to report), dev[:N] (0-4999, to tune on) "
            "or explicit seeds, e.g. 100000-100039 or 1,4,7-9 (default: held-out:20)"
        ),
    )
    campaign.add_argument("--out", type=Path, required=True, help="output directory")
    campaign.add_argument("--jobs", type=_positive_int, default=1, help="worker processes")
    add_profile_option(campaign)
    campaign.set_defaults(func=_cmd_campaign)

    tree = sub.add_parser("tree", help="print a mission's behaviour tree (and render it)")
    tree.add_argument("mission", type=Path, nargs="?", help="mission file (YAML)")
    tree.add_argument("--out", type=Path, help="also write tree.dot and tree.png here")
    tree.set_defaults(func=_cmd_tree)

    mission = sub.add_parser("mission", help="mission files")
    mission_sub = mission.add_subparsers(dest="mission_cmd", metavar="ACTION", required=True)
    check = mission_sub.add_parser("check", help="validate a mission file without running it")
    check.add_argument("file", type=Path)
    check.set_defaults(func=_cmd_mission_check)

    lib = sub.add_parser("library", help="descriptor library files")
    lib_sub = lib.add_subparsers(dest="library", metavar="ACTION", required=True)
    info = lib_sub.add_parser("info", help="summarise a descriptor library (.npz)")
    info.add_argument("path", type=Path)
    info.set_defaults(func=_cmd_library_info)

    from minefish.apps.replay_cli import add_replay_commands

    add_replay_commands(sub, bench_sub)
    from minefish.apps.hil_cli import add_hil_commands

    add_hil_commands(sub, bench_sub)
    return parser


def add_profile_option(parser: argparse.ArgumentParser) -> None:
    """``--profile NAME`` on a command that simulates (its handler applies the default)."""
    parser.add_argument(
        "--profile",
        choices=PROFILES,
        help=(
            "simulator profile: how far the simulated vehicle and its sensors are from "
            "the ideal (default: the mission's or simulator file's, else realistic; "
            "ideal is the first release's, kept for regression)"
        ),
    )


def _cmd_demo(args: argparse.Namespace, progress: Progress) -> int:
    from minefish.apps.demo import DemoConfig, run_demo

    summary = run_demo(DemoConfig(seed=args.seed, metric=args.metric), args.out, progress)
    rec = summary["recognition"]
    print(
        f"minefish demo: {summary['descriptors']['outbound_stored']} landmarks stored on the way "
        f"out, {rec['queries_with_true_match']} return queries with a true match; "
        f"top-1 correct {rec['top1_correct_rate']:.1%}, direction recognised "
        f"{rec['reversed_flag_rate']:.1%} ({summary['metric']})"
    )
    print(f"depth gate spared {summary['library']['gate_saving']:.1%} of comparisons")
    run = summary["run"]
    print(
        f"the vehicle drove {run['distance_m']:.0f} m in {run['sim_time_s']:.0f} s of sim time "
        f"with {run['collisions']} collisions and ended "
        f"{run['final_distance_to_tether_m']:.1f} m from its tether"
    )
    names = ", ".join(
        str(args.out / n) for n in ("run.mcap", "summary.json", "library.npz", "demo.png")
    )
    print(f"wrote {names}")
    return 0


def _cmd_bench_perception(args: argparse.Namespace, progress: Progress) -> int:
    from minefish.apps.perception_bench import BenchSizes, format_table, run_perception_bench

    sizes = BenchSizes.quick() if args.quick else BenchSizes()
    return _report(
        args, run_perception_bench(sizes, seed=args.seed, progress=progress), format_table
    )


def _cmd_simulate(args: argparse.Namespace, progress: Progress) -> int:
    if args.world_option is not None:
        if args.world is not None and args.world != args.world_option:
            raise InvalidInputError("give the world once (WORLD.yaml or --world)", field="world")
        args.world = args.world_option
    if args.scenario == "two-runs":
        from hil.scenarios import two_runs

        scenario_world = None
        if args.world is not None:
            from hil.world.spec import load_world

            scenario_world = load_world(args.world, args.seed)
        result = two_runs(
            args.out,
            seed=args.seed if args.seed is not None else 0,
            world=scenario_world,
            max_sim_time_s=args.max_sim_time,
            profile=args.profile or COMMAND_PROFILE,
            progress=progress,
        )
        for name, run in result.items():
            print(
                f"{name}: {run['out']} to {run['goal']} ({run['distance_m']:.0f} m, "
                f"{run['sim_time_s']:.0f} s; first {run['shared_m']:.0f} m shared)"
            )
        return 0
    if args.world is None:
        raise InvalidInputError("give a world spec (WORLD.yaml) or --scenario", field="world")
    from hil.run_sim import STUCK_AFTER_S, simulate
    from hil.world.spec import load_world
    from minefish.apps.mission import command_simulator_config

    config = command_simulator_config(args.config, args.profile)
    world = load_world(args.world, args.seed)
    route: str | list[str] = (
        "auto" if args.route == "auto" else [r.strip() for r in args.route.split(",") if r.strip()]
    )
    summary = simulate(
        world,
        args.out,
        seed=world.seed if world.seed is not None else 0,
        route=route,
        config=config,
        max_sim_time_s=args.max_sim_time,
        progress=progress,
    )
    state = summary.stopped
    print(
        f"{summary.out}: {state}; {summary.distance_m:.0f} m in {summary.sim_time_s:.0f} s "
        f"of sim time, {summary.collisions} collisions, "
        f"{sum(summary.message_counts.values())} messages"
    )
    if summary.stopped == "stuck":
        print(
            f"minefish: the vehicle made no progress along the route for "
            f"{STUCK_AFTER_S:.0f} s of sim time; the recording up to there is complete",
            file=sys.stderr,
        )
        return 1
    return 0


def _cmd_world_show(args: argparse.Namespace, progress: Progress) -> int:
    from hil.world.spec import load_world
    from minefish.apps.world_show import render_world

    world = load_world(args.spec, args.seed)
    render_world(world, args.out)
    g = world.graph
    print(
        f"{args.out}: {world.name}, {g.total_length_m:.0f} m, {len(g.junctions)} junctions, "
        f"{len(g.dead_ends)} dead ends, {g.loop_count()} loops"
    )
    return 0


def _cmd_bench_sim(args: argparse.Namespace, progress: Progress) -> int:
    from minefish.apps.sim_bench import format_sim_table, run_sim_bench

    result = run_sim_bench(quick=args.quick, profile=args.profile, progress=progress)
    return _report(args, result, format_sim_table)


def _cmd_bench_extraction(args: argparse.Namespace, progress: Progress) -> int:
    from minefish.apps.extraction_bench import format_extraction_table, run_extraction_bench

    return _report(
        args,
        run_extraction_bench(mines=args.mines, caves=args.caves, progress=progress),
        format_extraction_table,
    )


def _cmd_bench_index(args: argparse.Namespace, progress: Progress) -> int:
    from minefish.apps.index_bench import format_index_table, run_index_bench

    return _report(
        args,
        run_index_bench(quick=args.quick, cache_dir=args.cache, progress=progress),
        format_index_table,
    )


def _cmd_experiment_slide_images(args: argparse.Namespace, progress: Progress) -> int:
    from minefish.apps.experiment import format_results, run_experiment

    world = None
    if args.world is not None:
        from hil.world.spec import load_world

        world = load_world(args.world, args.seed)
    results = run_experiment(
        args.out,
        reference=args.reference,
        query=args.query,
        world=world,
        seed=args.seed,
        max_sim_time_s=args.max_sim_time,
        profile=args.profile or COMMAND_PROFILE,
        placement=args.placement,
        progress=progress,
    )
    print(format_results(results))
    return 0


def _cmd_bench_navigation(args: argparse.Namespace, progress: Progress) -> int:
    from minefish.apps.navigation_bench import format_navigation_table, run_navigation_bench

    figures = run_navigation_bench(
        quick=args.quick,
        profile=args.profile or COMMAND_PROFILE,
        seed_base=args.seed_base,
        progress=progress,
    )
    return _report(args, figures, format_navigation_table)


def _cmd_eval_navigation(args: argparse.Namespace, progress: Progress) -> int:
    from minefish.apps.navigation_eval import summary, write_evaluation

    result = write_evaluation(args.run, args.out, thruster_model=not args.no_thruster_model)
    for name in ("filter", "dead_reckoning"):
        print(f"{name:<15} {summary(result[name])}")
    return 0


def _mission(path: Path | None) -> LoadedMission:
    """The mission file given, or the built-in default one."""
    from minefish.apps.mission import default_mission_path, load_mission

    return load_mission(path if path is not None else default_mission_path())


def _cmd_run(args: argparse.Namespace, progress: Progress) -> int:
    from minefish.apps.run import run_mission

    loaded = _mission(args.mission).with_command_profile(args.profile)
    if args.seed is not None:
        loaded = loaded.with_seed(args.seed, world=True)
    summary = run_mission(loaded, args.out, progress=progress)
    print(
        f"{args.out}: {summary.outcome} in {summary.world} (seed {summary.seed}): "
        f"{summary.final_distance_to_tether_m:.2f} m from the tether; explored "
        f"{summary.explored_length_m:.0f} of {summary.ground_truth_length_m:.0f} m; loop closures "
        f"{summary.loop_closures_true} true, {summary.loop_closures_false} false; map "
        f"{'matches' if summary.map_matches_ground_truth else 'does not match'} the truth; "
        f"{summary.sim_time_s:.0f} s of sim time, {summary.realtime_factor:.0f}x real time"
    )
    return 0 if summary.docked else 1


def _cmd_campaign(args: argparse.Namespace, progress: Progress) -> int:
    from minefish.apps.campaign import format_table, parse_seeds, run_campaign

    loaded = _mission(args.mission).with_command_profile(args.profile)
    seeds = parse_seeds(args.seeds)
    body = run_campaign(loaded, seeds, args.out, jobs=args.jobs, progress=progress)
    print(format_table(body))
    print(f"{args.out / 'campaign.json'}")
    return 0


def _cmd_tree(args: argparse.Namespace, progress: Progress) -> int:
    from minefish.apps.tree_view import render_tree, tree_text

    loaded = _mission(args.mission)
    print(tree_text(loaded.mission))
    if args.out is not None:
        for path in render_tree(loaded.mission, args.out):
            print(path)
    return 0


def _cmd_mission_check(args: argparse.Namespace, progress: Progress) -> int:
    from minefish.apps.mission import check_mission

    print(check_mission(args.file))
    return 0


def _cmd_library_info(args: argparse.Namespace, progress: Progress) -> int:
    from perception.library import DescriptorLibrary

    lib = DescriptorLibrary.load(args.path)
    depth = lib.depth_m
    summary: dict[str, Any] = {
        "path": str(args.path),
        "descriptors": len(lib),
        "shape": list(lib.shape),
        "config": lib.config.model_dump(),
    }
    if len(lib):
        summary["depth_m"] = {"min": float(depth.min()), "max": float(depth.max())}
        summary["path_m"] = {"min": float(lib.path_m.min()), "max": float(lib.path_m.max())}
    print(json.dumps(summary, indent=2, sort_keys=True))
    return 0


def _report(
    args: argparse.Namespace,
    result: dict[str, Any],
    table: Callable[[dict[str, Any]], str],
) -> int:
    """Print a benchmark's table, and write its figures to ``--json`` when given."""
    print(table(result))
    if args.json:
        _write_json(args.json, result)
    return 0


def _write_json(path: Path, payload: object) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(payload, indent=2, sort_keys=True) + "\n")
    except OSError as exc:
        raise InvalidInputError(f"cannot write ({exc.strerror})", source=str(path)) from exc


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.debug else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    func: Callable[[argparse.Namespace, Progress], int] | None = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    progress = Progress(enabled=not args.quiet)
    try:
        return func(args, progress)
    except MinefishError as exc:
        progress.close()
        if args.debug:
            traceback.print_exc()
        print(f"minefish: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        progress.close()
        print("minefish: interrupted", file=sys.stderr)
        return 130
    finally:
        progress.close()

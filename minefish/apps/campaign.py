"""``minefish campaign``: one mission per seed, and the figures over all of them.

Each seed reseeds the run *and* the world (a procedural world is generated anew), so
a campaign over 20 seeds is a campaign over 20 worlds. Seed ``N``'s run goes to
``DIR/seed-N/`` (its own ``log.mcap``, ``summary.json``, ``map.png``); the table over
seeds is printed and written to ``DIR/campaign.json`` and drawn in
``DIR/campaign.png``. Missions run in ``jobs`` worker processes; the results do not
depend on how many.

The figures are those of a sample: the docked fraction comes with its 95 % Wilson
score interval (20 of 20 docked is a lower bound of 84 %, not 100 %), and the final
distance to the tether, the drift (the final position error as a percentage of the
distance travelled) and the explored fraction with their percentiles; every run that
did not dock is given a cause (its outcome and the guard that sent it home), counted.
Which seeds were run, development or held out (:mod:`minefish.core.seeds`), is
recorded beside them.
"""

from __future__ import annotations

import json
import math
import multiprocessing
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from minefish.apps.mission import LoadedMission
from minefish.core.progress import NULL_PROGRESS, ProgressSink
from minefish.core.seeds import parse_seeds, seed_set

__all__ = ["format_table", "parse_seeds", "run_campaign", "summarise", "wilson_interval"]

TARGETS = {
    "docked_fraction": 0.95,
    "false_loop_closures": 0,
    "explored_fraction_mean": 0.90,
    "map_match_fraction": 0.90,
    "realtime_factor_min": 20.0,
}


def _one(args: tuple[LoadedMission, int, Path]) -> dict[str, Any]:
    from minefish.apps.run import run_mission

    loaded, seed, out = args
    run = loaded.with_seed(seed, world=True)
    summary = run_mission(run, out / f"seed-{seed}").as_dict()
    summary.pop("mission", None)
    return summary


def run_campaign(
    loaded: LoadedMission,
    seeds: Sequence[int],
    out: Path,
    *,
    jobs: int = 1,
    progress: ProgressSink = NULL_PROGRESS,
) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    tasks = [(loaded, s, out) for s in seeds]
    results: list[dict[str, Any]] = []
    progress.start(f"campaign over {len(seeds)} seeds", len(seeds))
    try:
        if jobs <= 1:
            for t in tasks:
                results.append(_one(t))
                progress.advance()
        else:
            ctx = multiprocessing.get_context("spawn")
            with ctx.Pool(jobs) as pool:
                for r in pool.imap(_one, tasks):
                    results.append(r)
                    progress.advance()
    finally:
        progress.done()
    body = summarise(results)
    body["mission"] = loaded.effective_mission_dict()
    (out / "campaign.json").write_text(
        json.dumps(body, indent=2, sort_keys=True, default=str) + "\n"
    )
    if results:
        plot_campaign(body, out / "campaign.png")
    return body


def wilson_interval(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval of a proportion ``k / n`` (95 % by default): unlike
    the normal approximation it stays inside [0, 1] and is honest at 0 and n."""
    if n <= 0:
        return (0.0, 1.0)
    p = k / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


PERCENTILES = (5, 25, 50, 75, 95)


def _percentiles(values: list[float]) -> dict[str, float]:
    """Percentiles (linear interpolation between order statistics) and the extremes."""
    v = np.asarray(values, dtype=np.float64)
    out = {f"p{q}": float(np.percentile(v, q)) for q in PERCENTILES}
    out["min"], out["max"] = float(v.min()), float(v.max())
    return out


def drift_percent(run: dict[str, Any]) -> float:
    """The final position error as a percentage of the distance travelled."""
    d = float(run.get("distance_travelled_m") or 0.0)
    e = float(run.get("final_position_error_m") or 0.0)
    return 100.0 * e / d if d > 0 else 0.0


def failure_cause(run: dict[str, Any]) -> str | None:
    """Why a run did not dock, as a short key (None when it docked): its outcome and,
    when a guard sent it home, the guard (``lost (time)``, ``collided (collision)``)."""
    if run.get("docked"):
        return None
    guard = run.get("guard_reason")
    reason = str(guard).split(":", 1)[0].strip() if guard else ""
    return f"{run['outcome']} ({reason})" if reason else str(run["outcome"])


def summarise(results: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(results)
    if n == 0:
        return {"missions": 0}
    docked = sum(r["docked"] for r in results)
    false_lc = sum(r["loop_closures_false"] for r in results)
    true_lc = sum(r["loop_closures_true"] for r in results)
    matched = sum(r["map_matches_ground_truth"] for r in results)
    explored = sorted(r["explored_fraction"] for r in results)
    rtf = [r["realtime_factor"] for r in results]
    outcomes: dict[str, int] = {}
    causes: dict[str, int] = {}
    for r in results:
        outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
        cause = failure_cause(r)
        if cause is not None:
            causes[cause] = causes.get(cause, 0) + 1
    low, high = wilson_interval(docked, n)
    seeds = [int(r["seed"]) for r in results]
    figures = {
        "missions": n,
        "seed_set": seed_set(seeds),
        "docked": docked,
        "docked_fraction": docked / n,
        "docked_fraction_ci95": [low, high],
        "final_distance_to_tether_m": _percentiles(
            [float(r["final_distance_to_tether_m"]) for r in results]
        ),
        "drift_percent": _percentiles([drift_percent(r) for r in results]),
        "explored_fraction": _percentiles(explored),
        "false_loop_closures": false_lc,
        "true_loop_closures": true_lc,
        "false_places": sum(int(r.get("false_places", 0)) for r in results),
        "false_fixes": sum(int(r.get("false_fixes", 0)) for r in results),
        "fixes_scored": sum(int(r.get("fixes_scored", 0)) for r in results),
        "explored_fraction_mean": sum(explored) / n,
        "explored_fraction_min": explored[0],
        "map_match_fraction": matched / n,
        "realtime_factor_min": min(rtf),
        "realtime_factor_median": sorted(rtf)[n // 2],
        "outcomes": dict(sorted(outcomes.items())),
        "failure_causes": dict(sorted(causes.items(), key=lambda kv: (-kv[1], kv[0]))),
    }
    met = {
        "docked_fraction": figures["docked_fraction"] >= TARGETS["docked_fraction"],
        "false_loop_closures": false_lc == 0,
        "explored_fraction_mean": figures["explored_fraction_mean"]
        >= TARGETS["explored_fraction_mean"],
        "map_match_fraction": figures["map_match_fraction"] >= TARGETS["map_match_fraction"],
        "realtime_factor_min": figures["realtime_factor_min"] >= TARGETS["realtime_factor_min"],
    }
    return {"figures": figures, "targets": TARGETS, "met": met, "runs": results}


def format_table(body: dict[str, Any]) -> str:
    rows = body.get("runs", [])
    lines = [
        f"{'seed':>5} {'world':<18} {'outcome':<20} {'dock m':>7} {'explored':>9} {'loops t/f':>9}"
        f" {'map':>4} {'sim s':>7} {'x RT':>6}  guard",
    ]
    for r in rows:
        loops = f"{r['loop_closures_true']}/{r['loop_closures_false']}"
        lines.append(
            f"{r['seed']:>5} {r['world'][:18]:<18} {r['outcome']:<20}"
            f" {r['final_distance_to_tether_m']:>7.2f} {100 * r['explored_fraction']:>8.0f}%"
            f" {loops:>9} {'yes' if r['map_matches_ground_truth'] else 'no':>4}"
            f" {r['sim_time_s']:>7.0f} {r['realtime_factor']:>6.1f}  {r.get('guard_reason') or ''}"
        )
    f = body.get("figures", {})
    if f:
        met = body["met"]

        def mark(k: str) -> str:
            return "met" if met[k] else "MISSED"

        lo, hi = f["docked_fraction_ci95"]
        dist, drift, expl = (
            f["final_distance_to_tether_m"],
            f["drift_percent"],
            f["explored_fraction"],
        )
        lines += [
            "",
            f"seeds: {f['seed_set'].replace('_', ' ')} ({f['missions']} missions)",
            f"docked {f['docked']} of {f['missions']}, {100 * f['docked_fraction']:.0f}%"
            f" (95% CI {100 * lo:.0f}-{100 * hi:.0f}%; target 95%: {mark('docked_fraction')});"
            f" false loop closures {f['false_loop_closures']}"
            f" (target 0: {mark('false_loop_closures')}); true {f['true_loop_closures']};"
            f" false places {f['false_places']}; false fixes {f['false_fixes']}"
            f" of {f['fixes_scored']} scored",
            f"explored mean {100 * f['explored_fraction_mean']:.0f}%,"
            f" min {100 * f['explored_fraction_min']:.0f}%"
            f" (target 90%: {mark('explored_fraction_mean')});"
            f" map matches truth in {100 * f['map_match_fraction']:.0f}%"
            f" (target 90%: {mark('map_match_fraction')})",
            f"real-time factor min {f['realtime_factor_min']:.1f}x"
            f" (target 20x: {mark('realtime_factor_min')})",
            "percentiles      p5     p25     p50     p75     p95     max",
            _row("tether m", dist),
            _row("drift %", drift),
            _row("explored %", {k: 100 * v for k, v in expl.items()}),
        ]
        causes = f.get("failure_causes") or {}
        if causes:
            lines.append(
                "failures: " + ", ".join(f"{cause} x{count}" for cause, count in causes.items())
            )
    return "\n".join(lines)


def _row(name: str, p: dict[str, float]) -> str:
    keys = ("p5", "p25", "p50", "p75", "p95", "max")
    return f"{name:<12}" + "".join(f"{p[k]:>8.2f}" for k in keys)


def plot_campaign(body: dict[str, Any], path: Path) -> None:
    """``campaign.png``: the outcomes with the docked fraction's interval, and per seed
    the final distance to the tether, the drift and the explored fraction."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = body.get("runs", [])
    f = body["figures"]
    seeds = [int(r["seed"]) for r in runs]
    docked = [bool(r["docked"]) for r in runs]
    colour = ["tab:green" if d else "tab:red" for d in docked]
    idx = np.arange(len(runs))
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5))
    ax = axes[0, 0]
    names = list(f["outcomes"])
    ax.bar(names, [f["outcomes"][k] for k in names], color="tab:blue")
    lo, hi = f["docked_fraction_ci95"]
    ax.set_title(
        f"docked {f['docked']}/{f['missions']} ({100 * f['docked_fraction']:.0f}%,"
        f" 95% CI {100 * lo:.0f}-{100 * hi:.0f}%)"
    )
    ax.set_ylabel("missions")
    ax.tick_params(axis="x", labelrotation=20)
    for ax, key, label, scale in (
        (axes[0, 1], "final_distance_to_tether_m", "final distance to tether [m]", 1.0),
        (axes[1, 0], None, "drift [% of distance travelled]", 1.0),
        (axes[1, 1], "explored_fraction", "explored [%]", 100.0),
    ):
        if key is None:
            values = [drift_percent(r) for r in runs]
        else:
            values = [scale * float(r[key]) for r in runs]
        ax.scatter(idx, values, c=colour, s=18)
        p50 = float(np.median(values)) if values else 0.0
        ax.axhline(p50, color="grey", lw=0.8, ls="--", label=f"median {p50:.2f}")
        ax.set_ylabel(label)
        ax.set_xlabel("run (green: docked, red: not)")
        ax.legend(loc="best", fontsize=8)
        if key == "final_distance_to_tether_m" and values and max(values) > 0:
            ax.set_yscale("symlog", linthresh=0.5)
            ax.set_ylim(bottom=0.0)
    if len(seeds) <= 20:
        for ax in (axes[0, 1], axes[1, 0], axes[1, 1]):
            ax.set_xticks(idx, [str(s) for s in seeds], rotation=60, fontsize=7)
    fig.suptitle(f"campaign over {len(runs)} seeds ({f['seed_set'].replace('_', ' ')})")
    fig.tight_layout()
    fig.savefig(path, dpi=100, metadata={"Software": None})
    plt.close(fig)

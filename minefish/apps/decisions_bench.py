"""``minefish bench decisions``: do the mission's decisions sit on a knife edge?

A log replayed on another machine has floats that differ from the recording's in their
last bits (about one part in 10^15). That is harmless if no decision of the stack
depends on those bits: a gate compared at exactly its bound, a sort without a tie rule,
a threshold the estimate sits on. This bench finds the decisions that do.

It records a mission in-process (default: the default mission; ``quick``: the short
mission cut to 300 s), then replays the log twice against the logged vehicle messages:
once as it is, and once with the navigation filter's state and covariance moved by one
part in 10^12 (``relative``: a random sign per element, seeded) at the end of every
control period (:meth:`navigation.ekf.filter.NavigationFilter.perturb`). Both replays record
the stack's discrete decisions, period by period:

* ``event``: every event the agent logs (its kind and its discrete data: node ids,
  counts, names; not its floats or its text);
* ``nav``: each measurement the filter accepted or rejected, by sensor and outcome;
* ``tree``: the behaviour tree's running leaf and status; ``pilot``: the pilot's state;
  ``dock``: the docking phase;
* ``map``: the topological map's places, tunnels and loop closures (counts and ends).

The two streams are lined up (:class:`difflib.SequenceMatcher`); a decision that
changes, or is taken in another control period, counts as changed. The unperturbed
replay must match the log (it is the control: zero changes). The first changes are
listed with their time, for the analysis a flipped decision needs.
"""

from __future__ import annotations

import difflib
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any, Final

import numpy as np

from autonomy.agent import Agent
from minefish.apps.mission import default_mission_path, load_mission
from minefish.apps.replay import replay_log
from minefish.apps.replay_bench import cut_mission
from minefish.apps.run import run_mission
from minefish.core.progress import NULL_PROGRESS, ProgressSink

__all__ = ["DecisionRecorder", "format_decisions", "run_decisions_bench"]

NS: Final = 1_000_000_000
QUICK_DURATION_S: Final = 300.0
SHORT_MISSION: Final = "short_loop.yaml"
RELATIVE: Final = 1e-12
SHOWN: Final = 8

Decision = tuple[int, tuple[Any, ...]]
"""(control period, what was decided)."""


def _discrete(data: dict[str, Any]) -> tuple[Any, ...]:
    """The discrete part of an event's data: integers, strings, booleans and lists of
    them (the floats are measurements, not decisions; ``true_*`` is the scoring's)."""
    out: list[tuple[str, Any]] = []
    for key in sorted(data):
        if key.startswith("true"):
            continue
        value = data[key]
        if isinstance(value, bool | int | str):
            out.append((key, value))
        elif isinstance(value, list | tuple) and all(
            isinstance(v, bool | int | str) for v in value
        ):
            out.append((key, tuple(value)))
    return tuple(out)


class DecisionRecorder:
    """An observer of :func:`minefish.apps.run.run_mission` that records the decisions of
    each control period (module docstring); ``perturb`` (optional) then moves the
    filter's estimate for the next one."""

    def __init__(self, perturb: Callable[[Agent], None] | None = None) -> None:
        self.decisions: list[Decision] = []
        self.perturb = perturb
        self._period = 0
        self._events = 0
        self._nav: dict[tuple[str, str], int] = {}
        self._last: dict[str, tuple[Any, ...]] = {}

    def _changed(self, what: str, value: tuple[Any, ...]) -> None:
        if self._last.get(what) != value:
            self._last[what] = value
            self.decisions.append((self._period, (what, *value)))

    def __call__(self, now_ns: int, agent: Agent, tree: Any) -> None:
        add = self.decisions.append
        for ev in agent.events[self._events :]:
            add((self._period, ("event", ev.kind, _discrete(ev.data))))
        self._events = len(agent.events)
        for sensor, stats in sorted(agent.navigator.nav.stats.items()):
            for outcome in ("accepted", "rejected_gate", "rejected_invalid", "rejected_time"):
                n = int(getattr(stats, outcome))
                before = self._nav.get((sensor, outcome), 0)
                if n != before:
                    add((self._period, ("nav", sensor, outcome, n - before)))
                    self._nav[(sensor, outcome)] = n
        tip = tree.tip()
        self._changed("tree", (tip.name if tip is not None else "", str(tree.root.status.value)))
        self._changed("pilot", (str(agent.pilot.state),))
        self._changed("dock", (agent.docking.phase,))
        m = agent.map
        ends = tuple((int(e.a), int(e.b), bool(e.blocked)) for e in m.edges.values())
        branches = tuple(
            (nid, tuple(str(b.status) for b in node.branches)) for nid, node in m.nodes.items()
        )
        self._changed("map", (len(m.nodes), ends, branches, len(m.loop_closures)))
        self._period += 1
        if self.perturb is not None:
            self.perturb(agent)


def perturber(seed: int, relative: float = RELATIVE) -> Callable[[Agent], None]:
    """Moves the filter's state and covariance by ``relative`` (a random sign per element,
    the covariance's symmetric) each time it is called."""
    rng = np.random.default_rng(seed)

    def perturb(agent: Agent) -> None:
        nav = agent.navigator.nav
        n = nav.x.shape[0]
        fx = 1.0 + relative * rng.choice((-1.0, 1.0), size=n)
        signs = np.triu(rng.choice((-1.0, 1.0), size=(n, n)))
        signs = signs + np.triu(signs, 1).T
        nav.perturb(fx, 1.0 + relative * signs)

    return perturb


def _category(d: tuple[Any, ...]) -> str:
    return str(d[0]) if d[0] != "event" else f"event:{d[1]}"


def compare_decisions(a: list[Decision], b: list[Decision]) -> dict[str, Any]:
    """How many decisions of ``a`` changed in ``b`` (changed, added, dropped or taken in
    another period), by category, and the first changes."""
    sm = difflib.SequenceMatcher(None, a, b, autojunk=False)
    changed = 0
    by: Counter[str] = Counter()
    first: list[dict[str, Any]] = []
    for tag, i1, i2, j1, j2 in sm.get_opcodes():
        if tag == "equal":
            continue
        changed += max(i2 - i1, j2 - j1)
        for d in (*a[i1:i2], *b[j1:j2]):
            by[_category(d[1])] += 1
        if len(first) < SHOWN:
            first.append(
                {
                    "period": (a[i1] if i1 < i2 else b[j1])[0],
                    "logged": [list(d[1]) for d in a[i1 : min(i2, i1 + 3)]],
                    "perturbed": [list(d[1]) for d in b[j1 : min(j2, j1 + 3)]],
                }
            )
    return {"changed": changed, "by_category": dict(sorted(by.items())), "first": first}


def run_decisions_bench(
    *,
    mission: Path | None = None,
    log: Path | None = None,
    quick: bool = False,
    seed: int = 0,
    relative: float = RELATIVE,
    out: Path | None = None,
    profile: str | None = None,
    progress: ProgressSink = NULL_PROGRESS,
) -> dict[str, Any]:
    """Record (unless ``log`` is given; under simulator profile ``profile``, default the
    mission's own, else the commands' default), replay twice, compare (module docstring)."""
    with tempfile.TemporaryDirectory(prefix="minefish-decisions-") as tmp:
        work = out if out is not None else Path(tmp)
        if log is None:
            path = mission or (
                default_mission_path().parent / SHORT_MISSION if quick else default_mission_path()
            )
            loaded = cut_mission(load_mission(path), QUICK_DURATION_S if quick else None)
            loaded = loaded.with_command_profile(profile)
            t0 = time.perf_counter()
            run_mission(loaded, work / "recorded", progress=progress)
            record_s = time.perf_counter() - t0
            log = work / "recorded" / "log.mcap"
            source = str(path)
        else:
            record_s = 0.0
            source = str(log)
        control = DecisionRecorder()
        plain = replay_log(log, work / "replay", observers=[control], progress=progress)
        probe = DecisionRecorder(perturber(seed, relative))
        t0 = time.perf_counter()
        shaken = replay_log(log, work / "perturbed", observers=[probe], progress=progress)
        replay_s = time.perf_counter() - t0
        periods = plain["replay"]["periods"]
        cats = Counter(_category(d[1]) for d in control.decisions)
        return {
            "source": source,
            "seed": seed,
            "relative_perturbation": relative,
            "periods": periods,
            "sim_time_s": plain["replay"]["sim_time_s"],
            "decisions": len(control.decisions),
            "decisions_by_category": dict(sorted(cats.items())),
            "control": {
                "replay_status": plain["status"],
                **compare_decisions(control.decisions, control.decisions),
            },
            "perturbed": {
                "replay_status": shaken["status"],
                "outcome": shaken["replay"]["outcome"],
                "logged_outcome": plain["replay"]["outcome"],
                **compare_decisions(control.decisions, probe.decisions),
            },
            "wall_s": {"record": round(record_s, 1), "replay": round(replay_s, 1)},
        }


def format_decisions(result: dict[str, Any]) -> str:
    p = result["perturbed"]
    lines = [
        f"{result['source']}: {result['periods']} control periods"
        f" ({result['sim_time_s']:.0f} s of sim time), {result['decisions']} discrete decisions",
        f"  control replay: {result['control']['replay_status']},"
        f" {result['control']['changed']} decisions changed",
        f"  estimate moved by {result['relative_perturbation']:g} each period:"
        f" {p['changed']} decisions changed (outcome {p['outcome']}, logged"
        f" {p['logged_outcome']})",
    ]
    for cat, n in p["by_category"].items():
        lines.append(f"    {cat}: {n}")
    for f in p["first"]:
        lines.append(
            f"    period {f['period']}: logged {f['logged']} -> perturbed {f['perturbed']}"
        )
    return "\n".join(lines)

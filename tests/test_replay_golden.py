"""The golden logs (tests/golden/README.md) replay identically, bit for bit.

A change of behaviour anywhere in the stack (navigation, perception, the tree, the
controller, scoring, what is logged) fails here until the logs are regenerated on
purpose: ``python tests/golden/regenerate.py``; the diff of each ``summary.json`` then
shows what the change changed.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from autonomy.replay import format_report, replay_log

GOLDEN = Path(__file__).resolve().parent / "golden"
NAMES = sorted(p.parent.name for p in GOLDEN.glob("*/log.mcap"))
WALL_CLOCK_KEYS = ("wall_time_s", "realtime_factor")
REGENERATE = "python tests/golden/regenerate.py"


def test_the_golden_logs_are_there_and_small() -> None:
    assert {"procedural", "point_cloud", "sensor_faults"} <= set(NAMES)
    total = sum((GOLDEN / n / "log.mcap").stat().st_size for n in NAMES)
    assert total < 11_000_000, f"golden logs take {total / 1e6:.1f} MB"
    for n in NAMES:
        assert (GOLDEN / n / "summary.json").is_file(), n


def _stable(summary: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in summary.items() if k not in WALL_CLOCK_KEYS}


@pytest.mark.parametrize("name", NAMES)
def test_golden_log_replays_identically(name: str, tmp_path: Path) -> None:
    report = replay_log(GOLDEN / name / "log.mcap", tmp_path / name)
    assert report["identical"], (
        f"golden log {name!r} no longer replays identically; if the behaviour change is"
        f" intended, regenerate the golden logs ({REGENERATE}) and review the diff of their"
        f" summary.json.\n{format_report(report)}"
    )
    assert report["replay"]["finished"]
    replayed = json.loads((tmp_path / name / "summary.json").read_text())
    committed = json.loads((GOLDEN / name / "summary.json").read_text())
    assert _stable(replayed) == committed, f"summary changed; regenerate with {REGENERATE}"

"""``minefish hil sim``, ``hil run`` and ``bench hil`` from the command line: bad input
exits 2 naming the option; a spawned run writes the usual files; the benchmark prints."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from minefish.apps.cli import main

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


def _short_mission(tmp_path: Path, duration_s: float) -> Path:
    body = yaml.safe_load((MISSIONS / "short_loop.yaml").read_text())
    body["limits"]["duration_s"] = duration_s
    body["plan"] = [s for s in body["plan"] if "explore" not in s]
    path = tmp_path / "short.yaml"
    path.write_text(yaml.safe_dump(body))
    return path


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["hil", "sim", "--listen", "tcp:10.0.0.7:4560", "W.yaml"], "--listen"),
        (["hil", "sim", "--listen", "udp:127.0.0.1:4560", "W.yaml"], "--listen"),
        (["hil", "sim"], "world"),
        (["hil", "sim", "W.yaml", "--mission", "M.yaml"], "world"),
        (["hil", "sim", "--mission", "nope.yaml"], "nope.yaml"),
        (["hil", "sim", "--mission", "M", "--stall", "30"], "--stall"),
        (["hil", "run", "M", "--loss", "0.1"], "--faults"),
        (["hil", "run", "M", "--sim", "tcp:127.0.0.1:1", "--spawn-sim"], "--sim"),
        (["hil", "run", "M", "--gcs-signing-key", "00" * 32], "--gcs-signing-key"),
        (["hil", "run", "M", "--gcs", "udpout:127.0.0.1:14550", "--gcs-signing-key", "zz"], "hex"),
        (["hil", "run", "M", "--gcs", "udpout:127.0.0.1:1", "--gcs-signing-key", "00"], "32 bytes"),
        (["hil", "run", "M", "--sim", "tcp:192.168.1.2:4560"], "loopback"),
        (["hil", "run", "M", "--silence-after", "5", "--give-up-after", "4"], "--give-up-after"),
    ],
)
def test_bad_input_exits_2_and_names_it(
    argv: list[str], needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mission = str(_short_mission(tmp_path, 5.0))
    world = str(MISSIONS / "worlds" / "mine_small.yaml")
    argv = [mission if a == "M" else world if a == "W.yaml" else a for a in argv]
    if "M.yaml" in argv:
        argv[argv.index("M.yaml")] = mission
    assert main(["-q", *argv]) == 2
    assert needle in capsys.readouterr().err


def test_probabilities_out_of_range_are_refused_by_the_parser() -> None:
    with pytest.raises(SystemExit) as info:
        main(["-q", "hil", "sim", "--loss", "1.5"])
    assert info.value.code == 2


def test_hil_run_with_a_spawned_simulator_writes_the_usual_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    code = main(
        ["-q", "hil", "run", str(_short_mission(tmp_path, 20.0)), "--spawn-sim", "--out", str(out)]
    )
    assert code in (0, 1)  # docked or not: twenty seconds may not be enough
    for name in ("log.mcap", "summary.json", "map.png", "link.json", "sim.log"):
        assert (out / name).is_file(), name
    link = json.loads((out / "link.json").read_text())
    assert link["link"]["counts"]["steps"] == link["simulator"]["counts"]["steps"] >= 100
    assert "over MAVLink" in capsys.readouterr().out


def test_bench_hil_quick_prints_and_writes_its_figures(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bench.json"
    assert main(["-q", "bench", "hil", "--quick", "--json", str(path)]) == 0
    text = capsys.readouterr().out
    assert "real time" in text
    assert "p95" in text
    r = json.loads(path.read_text())
    assert r["profile"] == "realistic"  # the benchmarks' default, as every command's
    ls = r["lockstep"]
    assert ls["steps"] == 600
    assert ls["realtime_factor"] > 1.0
    assert 0.0 < ls["autonomy_codec_cpu_share"] < 0.5
    assert ls["step_latency_ms_p95"] >= ls["step_latency_ms_median"] > 0.0
    assert r["codec"]["round_trip_exact_count"] is True

"""``minefish experiment slide-images`` end to end on a short two-runs scenario."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from minefish.apps.experiment import (
    PLACEMENTS,
    ExperimentConfig,
    _load_run,
    format_results,
    run_experiment,
)
from minefish.apps.navigation_eval import evaluate_log
from minefish.apps.perception_eval import pair_labels, placed_radial_turns, read_recording
from minefish.core.errors import InvalidInputError
from minefish.core.progress import NULL_PROGRESS

KEYS = (
    "recall_at_zero_false_positives",
    "auc",
    "localization_at_zero_false_positive_queries",
    "recall_at_100_precision",
    "f1_max",
    "recall_at_1",
)


@pytest.fixture(scope="module")
def short_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, object]]:
    out = tmp_path_factory.mktemp("experiment")
    results = run_experiment(out, seed=1, max_sim_time_s=160.0)
    return out, results


def test_writes_results_and_every_figure(short_run: tuple[Path, dict[str, object]]) -> None:
    out, _results = short_run
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk["schema"] == "minefish.experiment.slide_images/1"
    for name in (
        "fig5_roc.png",
        "fig6_roc_zoom.png",
        "fig7_metrics.png",
        "fig8_depth_gate.png",
        "stability.png",
        "scan_context.png",
    ):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert set(on_disk["binnings"]) == {"10x10x1", "20x20x1", "30x30x1", "20x20x5"}
    for per in on_disk["binnings"].values():
        assert set(per) == {"sad", "ssd", "correlation", "kl"}
        for figures in per.values():
            for k in KEYS:
                assert 0.0 <= figures[k] <= 1.0, k
    for k in KEYS:
        assert 0.0 <= on_disk["scan_context"][k] <= 1.0
    for k in ("queries", "queries_with_match", "references", "possible_matches"):
        assert on_disk[k] > 0, k
    assert 0.0 < on_disk["stability_filter_kept_fraction"] <= 1.0
    assert 0.0 <= on_disk["depth_gate_comparison_reduction"] < 1.0
    assert set(on_disk["depth_gates"]) == {"1", "3.5", "1000"}
    # Both runs start together: on the shared stretch the library must recognise most
    # places (a broken pipeline scores near zero).
    assert on_disk["binnings"]["20x20x1"]["kl"]["recall_at_1"] > 0.5


def test_same_recordings_give_identical_results(
    short_run: tuple[Path, dict[str, object]], tmp_path: Path
) -> None:
    out, _ = short_run
    again = run_experiment(
        tmp_path, reference=out / "reference.mcap", query=out / "query.mcap", seed=1
    )
    first = json.loads((out / "results.json").read_text())
    for r in (first, again):
        r.pop("recordings")
    assert json.loads(json.dumps(again, sort_keys=True)) == first


def test_cli_needs_both_recordings_or_neither(tmp_path: Path) -> None:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "minefish",
            "experiment",
            "slide-images",
            "--reference",
            str(tmp_path / "r.mcap"),
            "--out",
            str(tmp_path / "out"),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2, proc.stderr
    assert "query" in proc.stderr


# -- placement by the vehicle's own navigation filter --------------------------------


@pytest.fixture(scope="module")
def both_placements(
    short_run: tuple[Path, dict[str, object]], tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, dict[str, Any]]:
    rec, _ = short_run
    out = tmp_path_factory.mktemp("both")
    results = run_experiment(
        out,
        reference=rec / "reference.mcap",
        query=rec / "query.mcap",
        seed=1,
        placement="both",
    )
    return out, results


def test_both_placements_side_by_side(
    short_run: tuple[Path, dict[str, object]], both_placements: tuple[Path, dict[str, Any]]
) -> None:
    rec, truth_only = short_run
    out, _ = both_placements
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk["primary_placement"] == "truth"
    assert set(on_disk["placement"]) == {"truth", "filter"}
    # The top level is still the truth placement's, figure for figure.
    truth = json.loads((rec / "results.json").read_text())
    for k in ("binnings", "scan_context", "counts_by_binning", "depth_gates", "turns"):
        assert on_disk[k] == truth[k] == on_disk["placement"]["truth"][k], k
    assert "navigation" not in on_disk["placement"]["truth"]
    assert truth_only["placement"] == {"truth": truth["placement"]["truth"]}
    filt = on_disk["placement"]["filter"]
    assert set(filt["binnings"]) == set(on_disk["binnings"])
    for per in filt["binnings"].values():
        for figures in per.values():
            for k in KEYS:
                assert 0.0 <= figures[k] <= 1.0, k
    assert filt["turns"]["uncovered_by_filter"] == 0
    assert filt["binnings"] != on_disk["binnings"]  # the images moved with the poses
    # Each run's own filter, drifting on its own; the figures eval navigation gives.
    nav = filt["navigation"]
    assert set(nav) == {"reference", "query"}
    assert nav["reference"]["final_error_m"] != nav["query"]["final_error_m"]
    for m in nav.values():
        assert 0.0 < m["final_error_m"] < 0.05 * m["distance_travelled_m"]
        assert m["drift_percent_of_distance"] == pytest.approx(
            100.0 * m["final_error_m"] / m["distance_travelled_m"]
        )
    evaluated = evaluate_log(rec / "reference.mcap")["filter"]
    for k, v in evaluated.items():
        if k not in ("counts", "head_calibration"):  # the figures, not the counters
            assert nav["reference"][k] == v, k
    for name in ("fig5_roc.png", "fig7_metrics.png", "scan_context.png"):
        assert (out / "filter" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    text = format_results(on_disk)
    assert any(line.startswith("truth (primary)") for line in text.splitlines())
    assert any(line.startswith("filter ") and "drift" in line for line in text.splitlines())


def test_filter_placement_moves_the_images_not_the_labels(
    short_run: tuple[Path, dict[str, object]],
) -> None:
    rec, _ = short_run
    cfg = ExperimentConfig(binnings=((20, 20, 1),), metrics=("kl",))
    recording = read_recording(rec / "reference.mcap", sensors=True)
    truth = placed_radial_turns(recording)
    by = {p: _load_run(recording, truth, p, cfg, NULL_PROGRESS, "reference") for p in PLACEMENTS}
    t, f = by["truth"], by["filter"]
    assert len(f.turns) == len(t.turns)
    # Same turns, same travel: the same descriptors, each with the same true centre.
    t_img = {
        im.stamp_ns: (im, c)
        for im, c in zip(t.images["20x20x1"], t.image_truth["20x20x1"], strict=True)
    }
    common = 0
    moved = 0
    differ = 0
    for im, centre in zip(f.images["20x20x1"], f.image_truth["20x20x1"], strict=True):
        if im.stamp_ns not in t_img:
            continue
        common += 1
        ref_im, ref_centre = t_img[im.stamp_ns]
        assert np.array_equal(ref_im.centre_world, ref_centre)
        assert np.array_equal(centre, ref_centre)  # the label comes from ground truth
        assert im.n_scans == ref_im.n_scans
        moved += float(np.linalg.norm(im.centre_world - ref_im.centre_world)) > 0.05
        differ += not np.array_equal(im.bins, ref_im.bins)
    assert common >= 0.95 * len(t.images["20x20x1"])
    assert moved > 0.5 * common
    assert differ > 0.5 * common
    t_sc = {s.stamp_ns: c for s, c in zip(t.contexts, t.context_truth, strict=True)}
    for s, c in zip(f.contexts, f.context_truth, strict=True):
        if s.stamp_ns in t_sc:
            assert np.array_equal(c, t_sc[s.stamp_ns])
    # So the pairs' labels are those of the truth placement.
    stamps = sorted(set(t_img) & {im.stamp_ns for im in f.images["20x20x1"]})
    f_truth = {
        im.stamp_ns: c for im, c in zip(f.images["20x20x1"], f.image_truth["20x20x1"], strict=True)
    }
    half = len(stamps) // 2
    qs, rs = stamps[:half], stamps[half:]
    assert np.array_equal(
        pair_labels([f_truth[s] for s in qs], [f_truth[s] for s in rs]),
        pair_labels([t_img[s][0].centre_world for s in qs], [t_img[s][0].centre_world for s in rs]),
    )


def test_filter_placement_alone(
    short_run: tuple[Path, dict[str, object]],
    both_placements: tuple[Path, dict[str, Any]],
    tmp_path: Path,
) -> None:
    rec, _ = short_run
    _, both = both_placements
    cfg = ExperimentConfig(binnings=((20, 20, 1),), metrics=("kl",))
    r = run_experiment(
        tmp_path,
        reference=rec / "reference.mcap",
        query=rec / "query.mcap",
        seed=1,
        placement="filter",
        config=cfg,
    )
    assert r["primary_placement"] == "filter"
    assert set(r["placement"]) == {"filter"}
    assert (tmp_path / "fig5_roc.png").exists()
    assert not (tmp_path / "filter").exists()
    f = both["placement"]["filter"]
    assert r["binnings"]["20x20x1"]["kl"] == f["binnings"]["20x20x1"]["kl"]
    assert r["scan_context"] == f["scan_context"]
    assert r["navigation"] == f["navigation"]


def test_cli_refuses_an_unknown_placement(tmp_path: Path) -> None:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "minefish",
            "experiment",
            "slide-images",
            "--placement",
            "dead-reckoning",
            "--out",
            str(tmp_path / "out"),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2, proc.stderr
    assert "--placement" in proc.stderr
    assert "invalid choice" in proc.stderr
    assert not (tmp_path / "out").exists()


def test_run_experiment_refuses_an_unknown_placement(tmp_path: Path) -> None:
    with pytest.raises(InvalidInputError, match="placement"):
        run_experiment(tmp_path, placement="odometry")

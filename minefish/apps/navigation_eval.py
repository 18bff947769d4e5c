"""Scoring an estimated trajectory against ground truth (ground truth is used only here).

Both trajectories are in the world frame the vehicle starts in: it knows its tether, so
no alignment is fitted (an aligned ATE would hide the drift the figures are about).
Ground truth is interpolated at the estimate's stamps (yaw on the circle).

Figures (:func:`trajectory_metrics`):

* ``distance_travelled_m`` - ground-truth path length over the scored stretch;
* ``ate_rmse_m`` - rms horizontal position error;
* ``max_error_m``, ``final_error_m`` - the largest and the last horizontal error;
* ``drift_percent_of_distance`` - the final horizontal error over the distance travelled,
  in percent (the usual figure for dead-reckoning drift);
* ``max_window_error_m`` - the largest horizontal error accumulated over any ``window_m``
  (default 100 m) of travel: over every pair of scored samples i < j whose true
  travelled distance (the cumulative ground-truth path length of
  ``distance_travelled_m``, in 3-D) differs by at most the window (plus
  ``WINDOW_SLACK_M`` = 1e-9 m for rounding in the summed length), the norm of the relative
  displacement error in the horizontal plane, ``|(est_j - est_i) - (truth_j - truth_i)|``
  (the relative pose error over a distance of KITTI and evo, translation only, no
  alignment), and its maximum over those pairs (:func:`max_window_error`). Unlike the
  final error it does not depend on where the run ends, and a jump of the estimate shows
  at its full size. ``window_m`` reports the window used: the distance travelled when the
  whole stretch is no longer than the window (then every pair counts);
* ``yaw_drift_deg_per_100m`` - the final yaw error per 100 m travelled;
* ``depth_rmse_m`` - rms depth error;
* ``nees_within_bounds_fraction`` - the share of samples whose normalised estimation
  error squared over (x, y, yaw) lies inside the two-sided 95 % chi-square bounds for 3
  degrees of freedom (only when covariances are given); ``nees_below_bounds_fraction``
  (covariance larger than the error: pessimistic) and ``nees_above_bounds_fraction``
  (optimistic) say which way the rest fell.

:func:`average_nees` is the Monte Carlo test over several runs.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from minefish.core.errors import InvalidInputError
from minefish.vehicle.geometry import wrap_angles
from minefish.vehicle.messages import GroundTruth
from navigation.ekf.config import FilterConfig
from navigation.pipeline import (
    AT_REST_MPS,
    SENSOR_TOPICS,
    NavigationTrack,
    evaluation_config,
    run_navigation,
)

FloatArray = NDArray[np.float64]


def _column(values: ArrayLike, n: int, name: str, width: int | None = None) -> FloatArray:
    a = np.asarray(values, dtype=np.float64)
    expect = (n,) if width is None else (n, width)
    if a.shape != expect:
        raise InvalidInputError(f"{name} must have shape {expect}, not {a.shape}", field=name)
    return a


def interpolate_truth(
    stamps_ns: ArrayLike,
    truth_stamps_ns: ArrayLike,
    truth_xyz: ArrayLike,
    truth_yaw: ArrayLike,
) -> tuple[FloatArray, FloatArray]:
    """Ground-truth position and yaw at ``stamps_ns`` (linear; yaw unwrapped first)."""
    ts = np.asarray(truth_stamps_ns, dtype=np.float64)
    if ts.ndim != 1 or ts.size < 2 or np.any(np.diff(ts) <= 0):
        raise InvalidInputError("ground truth stamps must increase", field="truth_stamps_ns")
    xyz = _column(truth_xyz, ts.size, "truth_xyz", 3)
    yaw = np.unwrap(_column(truth_yaw, ts.size, "truth_yaw"))
    t = np.asarray(stamps_ns, dtype=np.float64)
    pos = np.stack([np.interp(t, ts, xyz[:, k]) for k in range(3)], axis=1)
    return pos, wrap_angles(np.interp(t, ts, yaw))


def _aligned(
    stamps_ns: ArrayLike,
    est_xyz: ArrayLike,
    est_yaw: ArrayLike,
    truth_stamps_ns: ArrayLike,
    truth_xyz: ArrayLike,
    truth_yaw: ArrayLike,
    covariance_xy_yaw: ArrayLike | None,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray | None]:
    """The estimates inside the ground truth's span: their positions, the true ones,
    the (x, y, yaw) errors (yaw on the circle) and the covariances (or None)."""
    t = np.asarray(stamps_ns, dtype=np.float64)
    if t.ndim != 1 or t.size < 2:
        raise InvalidInputError("need at least two estimates", field="stamps_ns")
    n = t.size
    xyz = _column(est_xyz, n, "est_xyz", 3)
    yaw = _column(est_yaw, n, "est_yaw")
    cov = None
    if covariance_xy_yaw is not None:
        cov = np.asarray(covariance_xy_yaw, dtype=np.float64)
        if cov.shape != (n, 3, 3):
            raise InvalidInputError("covariance must be (N, 3, 3)", field="covariance_xy_yaw")
    ts = np.asarray(truth_stamps_ns, dtype=np.float64)
    inside = (t >= ts[0]) & (t <= ts[-1])
    if np.count_nonzero(inside) < 2:
        raise InvalidInputError("the estimate does not overlap ground truth", field="stamps_ns")
    xyz = xyz[inside]
    g_xyz, g_yaw = interpolate_truth(t[inside], truth_stamps_ns, truth_xyz, truth_yaw)
    e = np.stack(
        [xyz[:, 0] - g_xyz[:, 0], xyz[:, 1] - g_xyz[:, 1], wrap_angles(yaw[inside] - g_yaw)], axis=1
    )
    return t[inside], xyz, g_xyz, e, (None if cov is None else cov[inside])


def trajectory_metrics(
    stamps_ns: ArrayLike,
    est_xyz: ArrayLike,
    est_yaw: ArrayLike,
    truth_stamps_ns: ArrayLike,
    truth_xyz: ArrayLike,
    truth_yaw: ArrayLike,
    covariance_xy_yaw: ArrayLike | None = None,
    *,
    window_m: float = 100.0,
) -> dict[str, float | None]:
    """The figures of the module docstring for one estimated trajectory
    (``max_window_error_m`` over ``window_m`` of travel)."""
    _check_window(window_m)
    t, xyz, g_xyz, e, cov = _aligned(
        stamps_ns, est_xyz, est_yaw, truth_stamps_ns, truth_xyz, truth_yaw, covariance_xy_yaw
    )
    err_xy = np.linalg.norm(e[:, :2], axis=1)
    err_yaw = e[:, 2]
    steps = np.linalg.norm(np.diff(g_xyz, axis=0), axis=1)
    dist = float(np.sum(steps))
    whole = dist <= window_m
    window_error, _, _ = max_window_error(
        np.concatenate([[0.0], np.cumsum(steps)]), e[:, :2], math.inf if whole else window_m
    )
    out: dict[str, float | None] = {
        "distance_travelled_m": dist,
        "ate_rmse_m": float(np.sqrt(np.mean(err_xy**2))),
        "max_error_m": float(err_xy.max()),
        "final_error_m": float(err_xy[-1]),
        "drift_percent_of_distance": 100.0 * float(err_xy[-1]) / dist if dist > 0 else None,
        "max_window_error_m": window_error,
        "window_m": dist if whole else float(window_m),
        "yaw_drift_deg_per_100m": (
            math.degrees(abs(float(err_yaw[-1]))) * 100.0 / dist if dist > 0 else None
        ),
        "depth_rmse_m": float(np.sqrt(np.mean((xyz[:, 2] - g_xyz[:, 2]) ** 2))),
        "nees_within_bounds_fraction": None,
        "samples": float(t.size),
    }
    if cov is not None:
        v = nees(e, cov)
        lo, hi = nees_bounds(3)
        out["nees_within_bounds_fraction"] = _share(np.isfinite(v) & (v >= lo) & (v <= hi))
        out["nees_below_bounds_fraction"] = _share(v < lo)
        out["nees_above_bounds_fraction"] = _share(v > hi)
    return out


# Pairs whose travelled distance exceeds the window by at most this much still count, so
# that rounding in the summed path length does not drop a pair exactly a window apart.
WINDOW_SLACK_M = 1e-9
_BLOCK = 64  # samples per block of the pruned search
_CHUNK = 32  # block pairs evaluated at once


def _check_window(window_m: float) -> None:
    if not window_m > 0.0:  # also NaN
        raise InvalidInputError(
            f"the window must be a positive length, not {window_m}", field="window_m"
        )


def max_window_error(
    travelled_m: ArrayLike, error_xy: ArrayLike, window_m: float = 100.0
) -> tuple[float, int, int]:
    """The largest ``|error_xy[j] - error_xy[i]|`` over the pairs i <= j with
    ``travelled_m[j] - travelled_m[i] <= window_m`` (+ :data:`WINDOW_SLACK_M`), and that
    pair (i, j); ``window_m`` may be infinite (every pair). ``travelled_m`` is the
    cumulative path length at each sample (non-decreasing), ``error_xy`` the (N, 2)
    horizontal errors, estimate minus truth: ``error_j - error_i`` is the relative
    displacement error ``(est_j - est_i) - (truth_j - truth_i)``.

    Exact, not sampled: the samples are cut into blocks of 64, each pair of blocks
    within reach of each other gets an upper bound on its largest difference (from the
    blocks' bounding boxes and circles), and the pairs of blocks are searched in
    decreasing order of that bound, exhaustively within each, until the bound is no
    larger than the best found. Ties go to the pair found first (deterministically).
    NaN if an error is not finite."""
    s = np.asarray(travelled_m, dtype=np.float64)
    if s.ndim != 1 or s.size < 1:
        raise InvalidInputError("travelled distance must be a non-empty 1-D array")
    n = s.size
    e = _column(error_xy, n, "error_xy", 2)
    _check_window(window_m)
    if not (np.all(np.isfinite(s)) and np.all(np.diff(s) >= 0.0)):
        raise InvalidInputError("travelled distance must be finite and non-decreasing")
    if not np.all(np.isfinite(e)):
        return math.nan, 0, 0
    if n < 2:
        return 0.0, 0, 0
    reach = s + (window_m + WINDOW_SLACK_M)
    starts = np.arange(0, n, _BLOCK)
    ends = np.minimum(starts + _BLOCK, n) - 1
    nb = starts.size
    lo = np.minimum.reduceat(e, starts, axis=0)
    hi = np.maximum.reduceat(e, starts, axis=0)
    centre = 0.5 * (lo + hi)
    sizes = ends - starts + 1
    spread = np.linalg.norm(e - np.repeat(centre, sizes, axis=0), axis=1)
    radius = np.maximum.reduceat(spread, starts)
    # block b > a holds a pair within reach of block a iff its first sample is within
    # reach of a's last one
    last = np.maximum(np.searchsorted(s[starts], reach[ends], side="right") - 1, np.arange(nb))
    count = last - np.arange(nb) + 1
    a = np.repeat(np.arange(nb), count)
    b = a + np.arange(a.size) - np.repeat(np.cumsum(count) - count, count)
    box = np.hypot(*np.maximum(hi[b] - lo[a], hi[a] - lo[b]).T)
    ball = np.linalg.norm(centre[b] - centre[a], axis=1) + radius[a] + radius[b]
    bound = np.minimum(box, ball) * (1.0 + 1e-12) + 1e-12  # rounding in the bound
    order = np.argsort(-bound, kind="stable")
    offs = np.arange(_BLOCK)
    best, best_i, best_j = -1.0, 0, 0
    for k in range(0, order.size, _CHUNK):
        pick = order[k : k + _CHUNK]
        pick = pick[bound[pick] > best]
        if pick.size == 0:
            break
        ia = starts[a[pick]][:, None] + offs  # (m, B)
        ib = starts[b[pick]][:, None] + offs
        ok_a, ok_b = ia <= ends[a[pick]][:, None], ib <= ends[b[pick]][:, None]
        ia, ib = np.minimum(ia, n - 1), np.minimum(ib, n - 1)
        d = e[ib][:, None, :, :] - e[ia][:, :, None, :]  # (m, B_i, B_j, 2)
        dist = np.hypot(d[..., 0], d[..., 1])
        valid = (
            ok_a[:, :, None]
            & ok_b[:, None, :]
            & (ib[:, None, :] >= ia[:, :, None])
            & (s[ib][:, None, :] <= reach[ia][:, :, None])
        )
        dist = np.where(valid, dist, -1.0)
        flat = int(np.argmax(dist))
        if dist.flat[flat] > best:
            m, p, q = np.unravel_index(flat, dist.shape)
            best, best_i, best_j = float(dist.flat[flat]), int(ia[m, p]), int(ib[m, q])
    return max(best, 0.0), best_i, best_j


def nees_series(
    stamps_ns: ArrayLike,
    est_xyz: ArrayLike,
    est_yaw: ArrayLike,
    covariance_xy_yaw: ArrayLike,
    truth_stamps_ns: ArrayLike,
    truth_xyz: ArrayLike,
    truth_yaw: ArrayLike,
) -> FloatArray:
    """The NEES over (x, y, yaw) at each estimate inside the ground truth's span."""
    _, _, _, e, cov = _aligned(
        stamps_ns, est_xyz, est_yaw, truth_stamps_ns, truth_xyz, truth_yaw, covariance_xy_yaw
    )
    assert cov is not None
    return nees(e, cov)


def nees_bounds(dof: int, level: float = 0.95, runs: int = 1) -> tuple[float, float]:
    """Two-sided chi-square ``level`` bounds of the NEES averaged over ``runs``
    independent runs (``runs`` = 1: of one run's NEES)."""
    from scipy.stats import chi2

    k = dof * runs
    a = (1.0 - level) / 2.0
    return float(chi2.ppf(a, k) / runs), float(chi2.ppf(1.0 - a, k) / runs)


def average_nees(series: list[FloatArray], level: float = 0.95, dof: int = 3) -> dict[str, float]:
    """The textbook Monte Carlo consistency test: the NEES averaged over independent
    runs, sample by sample (truncated to the shortest run), against the bounds of
    :func:`nees_bounds` for that many runs. Unlike one run's share inside its bounds,
    which a slowly varying error crossing zero can pull down for minutes, the average
    is a sharp test: a filter that is pessimistic or optimistic on the whole fails it."""
    n = min(s.size for s in series)
    avg = np.mean(np.stack([s[:n] for s in series]), axis=0)
    lo, hi = nees_bounds(dof, level, len(series))
    return {
        "runs": float(len(series)),
        "samples": float(n),
        "lower_bound": lo,
        "upper_bound": hi,
        "mean": float(np.nanmean(avg)),
        "within_bounds_fraction": _share(np.isfinite(avg) & (avg >= lo) & (avg <= hi)),
        "below_bounds_fraction": _share(avg < lo),
        "above_bounds_fraction": _share(avg > hi),
    }


def _share(mask: NDArray[np.bool_]) -> float:
    return float(np.count_nonzero(mask) / max(1, mask.size))


def nees(errors: ArrayLike, covariances: ArrayLike) -> FloatArray:
    """e^T P^-1 e per sample (NaN where P is not positive definite)."""
    e = np.asarray(errors, dtype=np.float64)
    p = np.asarray(covariances, dtype=np.float64)
    out = np.full(e.shape[0], np.nan)
    for i in range(e.shape[0]):
        try:
            c = np.linalg.cholesky(p[i])
        except np.linalg.LinAlgError:
            continue
        y = np.linalg.solve(c, e[i])
        out[i] = float(y @ y)
    return out


def nees_within_bounds(errors: ArrayLike, covariances: ArrayLike, level: float = 0.95) -> float:
    """Share of samples with NEES inside the two-sided chi-square ``level`` bounds."""
    e = np.asarray(errors, dtype=np.float64)
    lo, hi = nees_bounds(e.shape[1], level)
    v = nees(e, covariances)
    return _share(np.isfinite(v) & (v >= lo) & (v <= hi))


def write_tum(path: Path, stamps_ns: ArrayLike, xyz: ArrayLike, yaw: ArrayLike) -> None:
    """A TUM trajectory file (``t x y z qx qy qz qw``, one pose per line, t in seconds):
    what evo and most SLAM tools read. Roll and pitch are written as zero (the planar
    estimate); byte-identical for identical input."""
    t = np.asarray(stamps_ns, dtype=np.int64)
    p = _column(xyz, t.size, "xyz", 3)
    y = _column(yaw, t.size, "yaw")
    lines = []
    for k in range(t.size):
        half = 0.5 * float(y[k])
        sec = f"{int(t[k]) // 1_000_000_000}.{int(t[k]) % 1_000_000_000:09d}"
        lines.append(
            f"{sec} {p[k, 0]:.6f} {p[k, 1]:.6f} {p[k, 2]:.6f} 0.000000 0.000000 "
            f"{math.sin(half):.9f} {math.cos(half):.9f}"
        )
    path.write_text("\n".join(lines) + ("\n" if lines else ""))


def summary(metrics: dict[str, Any]) -> str:
    """One line of the headline figures."""
    drift = metrics.get("drift_percent_of_distance")
    yaw = metrics.get("yaw_drift_deg_per_100m")
    nees_f = metrics.get("nees_within_bounds_fraction")
    window = metrics.get("max_window_error_m")
    return (
        f"drift {drift:.2f} % of {metrics['distance_travelled_m']:.0f} m, "
        f"ATE {metrics['ate_rmse_m']:.2f} m, "
        + (
            f"{window:.2f} m drift over the worst {metrics['window_m']:.0f} m, "
            if window is not None
            else ""
        )
        + f"yaw {yaw:.2f} deg/100 m, "
        f"depth RMSE {metrics['depth_rmse_m']:.3f} m"
        + (f", NEES in bounds {nees_f:.0%}" if nees_f is not None else "")
    )


# -- a mission log evaluated against its ground truth ------------------------------


def evaluate_log(log: Path, *, filter_config: FilterConfig | None = None) -> dict[str, Any]:
    """Run the full filter and dead reckoning over a recorded run and score both
    against its ground truth (keys ``filter`` and ``dead_reckoning``); also returns the
    tracks and the ground truth for plots and TUM files (``_tracks``, ``_truth``).

    Both start at the recording's first true pose, with the prior of
    :func:`evaluation_config` (``filter_config``'s, the start known exactly)."""
    from hil.log.mcap_log import read_messages
    from minefish.vehicle.poses import euler_from_q_wxyz

    # One pass over the recording: ground truth aside for scoring, the sensors kept
    # (in log-time order) for both estimators.
    truth: list[GroundTruth] = []
    sensors: list[object] = []
    for m in read_messages(log, topics=[GroundTruth.topic, *SENSOR_TOPICS]):
        if isinstance(m, GroundTruth):
            truth.append(m)
        else:
            sensors.append(m)
    if len(truth) < 2:
        raise InvalidInputError(
            "the recording has no ground truth to score against", source=str(log)
        )
    gt_t = np.array([m.stamp_ns for m in truth], dtype=np.int64)
    gt_xyz = np.array([m.position_world for m in truth])
    gt_yaw = np.array([euler_from_q_wxyz(m.q_wxyz)[2] for m in truth])
    start = (float(gt_xyz[0, 0]), float(gt_xyz[0, 1]), float(gt_xyz[0, 2]), float(gt_yaw[0]))
    at_rest = float(np.linalg.norm(truth[0].velocity_world)) <= AT_REST_MPS
    cfg = evaluation_config(filter_config, at_rest=at_rest)
    result: dict[str, Any] = {
        "_tracks": {},
        "_truth": (gt_t, gt_xyz, gt_yaw),
        "started_at_rest": at_rest,
        "config": cfg.model_dump(mode="json"),
    }
    for name, matching in (("filter", True), ("dead_reckoning", False)):
        track = run_navigation(
            sensors,
            start,
            scan_matching=matching,
            filter_config=cfg,
        )
        t, xyz, yaw, cov = track.arrays()
        metrics = trajectory_metrics(t, xyz, yaw, gt_t, gt_xyz, gt_yaw, cov)
        result[name] = {**metrics, "counts": track.counts}
        result["_tracks"][name] = track
    result["filter"]["head_calibration"] = _head_calibration_score(
        log, result["filter"]["counts"].get("head_calibration")
    )
    return result


def _head_calibration_score(log: Path, counts: dict[str, Any] | None) -> dict[str, Any] | None:
    """The horizontal head's mounting yaw as the navigator learnt it beside the one the
    simulator drew (the log's ``minefish.sensor_truth``; None for a log without it)."""
    import json

    from hil.log.mcap_log import read_metadata

    if counts is None:
        return None
    truth = read_metadata(log).get("minefish.sensor_truth")
    out: dict[str, Any] = {"estimate_deg": counts["estimate_deg"], "pairs": counts["pairs"]}
    if truth is not None:
        true_deg = float(json.loads(truth["json"])["horizontal_head_offset_deg"])
        out["truth_deg"] = true_deg
        out["error_deg"] = counts["estimate_deg"] - true_deg
    return out


def write_evaluation(log: Path, out_dir: Path, *, thruster_model: bool = True) -> dict[str, Any]:
    """``minefish eval navigation``: ``navigation.json``, plots and TUM files in
    ``out_dir``; returns what ``navigation.json`` holds."""
    import json

    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InvalidInputError(
            f"cannot create output directory ({exc.strerror})", source=str(out_dir)
        ) from exc
    result = evaluate_log(log, filter_config=FilterConfig(thruster_model=thruster_model))
    tracks = result.pop("_tracks")
    gt_t, gt_xyz, gt_yaw = result.pop("_truth")
    f, d = result["filter"], result["dead_reckoning"]
    result["improvement_over_dead_reckoning"] = {
        k: (d[k] / f[k] if f[k] else None)
        for k in (
            "ate_rmse_m",
            "drift_percent_of_distance",
            "max_window_error_m",
            "yaw_drift_deg_per_100m",
        )
    }
    result["recording"] = log.name
    (out_dir / "navigation.json").write_text(
        json.dumps(result, indent=2, sort_keys=True, default=str) + "\n"
    )
    write_tum(out_dir / "ground_truth.tum", gt_t, gt_xyz, gt_yaw)
    for name, track in tracks.items():
        t, xyz, yaw, _ = track.arrays()
        write_tum(out_dir / f"{name}.tum", t, xyz, yaw)
    _plot(out_dir, tracks, (gt_t, gt_xyz, gt_yaw), result)
    return result


def _plot(
    out: Path, tracks: dict[str, NavigationTrack], truth: Any, result: dict[str, Any]
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gt_t, gt_xyz, gt_yaw = truth
    meta = {"Software": None}
    fig, ax = plt.subplots(figsize=(8, 7))
    ax.plot(gt_xyz[:, 0], gt_xyz[:, 1], "-", color="0.3", lw=2.5, label="ground truth")
    colours = {"filter": "tab:blue", "dead_reckoning": "tab:red"}
    for name, track in tracks.items():
        _, xyz, _, _ = track.arrays()
        m = result[name]
        ax.plot(
            xyz[:, 0],
            xyz[:, 1],
            "-",
            color=colours.get(name),
            lw=1.2,
            label=f"{name.replace('_', ' ')}: drift {m['drift_percent_of_distance']:.2f} %",
        )
    ax.plot(gt_xyz[0, 0], gt_xyz[0, 1], "k^", ms=9, label="tether")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title("Plan view: estimated against true trajectory")
    fig.tight_layout()
    fig.savefig(out / "trajectory.png", dpi=100, metadata=meta)
    plt.close(fig)

    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    for name, track in tracks.items():
        t, xyz, yaw, cov = track.arrays()
        g_xyz, g_yaw = interpolate_truth(t, gt_t, gt_xyz, gt_yaw)
        sec = (t - t[0]) / 1e9
        errs = (
            xyz[:, 0] - g_xyz[:, 0],
            xyz[:, 1] - g_xyz[:, 1],
            np.degrees(wrap_angles(yaw - g_yaw)),
        )
        sig = (
            np.sqrt(cov[:, 0, 0]),
            np.sqrt(cov[:, 1, 1]),
            np.degrees(np.sqrt(cov[:, 2, 2])),
        )
        for k, axk in enumerate(axes):
            c = colours.get(name)
            axk.plot(sec, errs[k], "-", color=c, lw=1.0, label=f"{name.replace('_', ' ')} error")
            axk.fill_between(sec, -3 * sig[k], 3 * sig[k], color=c, alpha=0.12, lw=0)
    for axk, lab in zip(axes, ("x error [m]", "y error [m]", "yaw error [deg]"), strict=True):
        axk.set_ylabel(lab)
        axk.grid(alpha=0.3)
    axes[0].legend(loc="upper left", fontsize=8)
    axes[0].set_title("Error and its 3-sigma bound (shaded)")
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(out / "errors.png", dpi=100, metadata=meta)
    plt.close(fig)

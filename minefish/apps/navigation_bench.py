"""``minefish bench navigation``: per-step cost of the filter and the scan matcher, and
the drift campaign over seeded runs in procedural mines and caves.

Figures, measured in one run:

* ``ekf_predict_us``, ``ekf_update_depth_us``, ``ekf_update_relative_pose_us`` - median
  wall time of one filter step through the public methods, validation, gate and
  late-measurement log included (targets: updates at most 50 us), and
  ``ekf_kalman_update_relative_pose_us``, the Kalman update proper of the relative pose
  (gate, gain, state, covariance) without them;
* ``filterpy_update_depth_us``, ``filterpy_update_relative_pose_us`` and
  ``ekf_update_vs_filterpy`` - the same-run baseline: filterpy's bare textbook update
  on the same state sizes, and the filter's cost as a ratio of it (absolute times vary
  two- to three-fold between these shared machines; the ratio much less);
* ``scan_registration_ms`` - median wall time of one registration of a
  horizontal-sonar turn against the local map of the turns before it, as the pipeline
  makes it, from a simulated run (target at most 100 ms);
* ``profile_registration_ms`` - the same for the 3-D registration of a turn onto the
  profiling sonar's swept surface (:mod:`navigation.profile_map`), from a simulated
  cave (the pipeline makes it where the planar one does not fit);
* ``campaign`` - for each seeded run (default: three mines and four caves, 500 m each,
  default sensor noise, the thruster model on) the figures of
  :func:`minefish.apps.navigation_eval.trajectory_metrics` for the filter and for dead
  reckoning, and the worst over the runs against the issue's targets: drift at most 2 %
  of distance, yaw within 2 deg per 100 m, depth RMSE at most 0.10 m, NEES inside its
  95 % bounds at least 90 % of the time; the worst ``max_window_error_m`` (the largest
  horizontal error accumulated over any 100 m of travel) is reported beside them, with
  no target;
* ``average_nees`` - the NEES averaged over the runs, sample by sample, against the
  bounds for that many runs (:func:`minefish.apps.navigation_eval.average_nees`).

Wall-clock timing is what a benchmark is for; nothing here feeds the stack.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from minefish.core.progress import NULL_PROGRESS, ProgressSink
from minefish.vehicle.geometry import relative_pose
from minefish.vehicle.messages import DepthSample, GroundTruth, HorizontalSonarBeam, ImuSample
from navigation.ekf.config import FilterConfig
from navigation.ekf.filter import NavigationFilter
from navigation.models import N_STATE, relative_pose_linearised
from navigation.scan_matching.assembly import ScanAssembler
from navigation.scan_matching.local_map import LocalMap, register_to_map

TARGETS = {
    "drift_percent_of_distance": 2.0,
    "yaw_drift_deg_per_100m": 2.0,
    "depth_rmse_m": 0.10,
    "nees_within_bounds_fraction": 0.90,
    "ekf_update_us": 50.0,
    "scan_registration_ms": 100.0,
}
RUN_M = 500.0
SIM_TIME_MARGIN = 1.05
"""Each run is given 5 % more sim time than RUN_M at 0.5 m/s: the follower slows in
bends, and a run that is to cover 500 m must not stop at 496."""


def _median_us(fn: Any, n: int, before: Any = None) -> float:
    """Median wall time of ``fn`` over ``n`` calls; ``before`` (untimed) runs ahead of
    each, as the IMU steps between a filter's updates do."""
    times = []
    for _ in range(n):
        if before is not None:
            before()
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e6)


def ekf_step_costs(n: int = 2000) -> dict[str, float]:
    """Each update timed as a dive makes it: after an IMU step (a new state and a new
    event in the log), not over and over at one stamp."""
    nav = NavigationFilter(FilterConfig(), x0=np.zeros(N_STATE))
    stamp = [0]

    def imu() -> None:
        stamp[0] += 10_000_000
        nav.predict_imu(ImuSample(stamp[0], np.array([0.0, 0.0, 9.81]), np.zeros(3)))

    def depth() -> None:
        nav.update_depth(DepthSample(stamp[0], 101_325.0, 0.0))

    predict = _median_us(imu, n)
    upd = _median_us(depth, n, before=imu)
    a = nav.clone_pose()
    for _ in range(50):
        imu()
    b = nav.clone_pose()
    z = np.array([0.0, 0.0, 0.0])
    R = np.diag([0.01, 0.01, 1e-4])
    rel = _median_us(lambda: nav.update_relative_pose(a, b, z, R), n, before=imu)
    # the Kalman update proper of that relative pose (gate, gain, state and covariance),
    # without the validation, the late-measurement log and its snapshots
    cols = [9, 10, 11, 12, 13, 14]  # the two clones' (x, y, yaw)
    flat = nav.x.reshape(-1)
    _, J = relative_pose_linearised(tuple(flat[9:12].tolist()), tuple(flat[12:15].tolist()))
    H = np.array(J)
    gate = nav._gate_rel
    proper = _median_us(
        lambda: nav._kalman_update((0.0, 0.0, 0.0), H, R, gate, cols), n, before=imu
    )
    return {
        "ekf_predict_us": predict,
        "ekf_update_depth_us": upd,
        "ekf_update_relative_pose_us": rel,
        "ekf_kalman_update_relative_pose_us": proper,
    }


def filterpy_update_costs(n: int = 2000) -> dict[str, float]:
    """The same-run baseline: filterpy's own ``ExtendedKalmanFilter.update`` (its
    textbook Joseph form on the full state, no gate, no late-measurement log) for a
    depth on the core state (N_STATE entries) and a relative pose on a state with two
    clones (N_STATE + 6), the
    sizes :func:`ekf_step_costs` times. Absolute microseconds vary with the machine;
    the ratio of the two does much less."""
    from filterpy.kalman import ExtendedKalmanFilter

    from navigation.models import depth_jacobian, relative_pose_jacobians

    def timed(dim_x: int, H: np.ndarray, R: np.ndarray) -> float:
        kf = ExtendedKalmanFilter(dim_x=dim_x, dim_z=H.shape[0])
        kf.P = np.eye(dim_x)
        z = np.zeros((H.shape[0], 1))
        hx = np.zeros((H.shape[0], 1))
        return _median_us(lambda: kf.update(z, lambda _x: H, lambda _x: hx, R=R), n)

    n = N_STATE
    depth_us = timed(n, depth_jacobian(), np.array([[1e-4]]))
    H_rel = np.zeros((3, n + 6))
    Ja, Jb = relative_pose_jacobians(np.zeros(3), np.array([1.0, 0.2, 0.1]))
    H_rel[:, n : n + 3], H_rel[:, n + 3 : n + 6] = Ja, Jb
    rel_us = timed(n + 6, H_rel, np.diag([0.01, 0.01, 1e-4]))
    return {"filterpy_update_depth_us": depth_us, "filterpy_update_relative_pose_us": rel_us}


def registration_cost(log: Path, pairs: int = 40) -> float:
    """Median ms of registering each turn of a recorded run against the local map of
    the turns before it (as many as the pipeline uses; placed by ground truth, so only
    the registration is timed)."""
    from hil.log.mcap_log import read_messages
    from minefish.vehicle.poses import euler_from_q_wxyz
    from navigation.pipeline import LOCAL_MAP_TURNS

    assembler = ScanAssembler()
    scans = []
    pose = None
    for msg in read_messages(log, topics=[GroundTruth.topic, HorizontalSonarBeam.topic]):
        if isinstance(msg, GroundTruth):
            pose = (msg.position_world[0], msg.position_world[1], euler_from_q_wxyz(msg.q_wxyz)[2])
        elif isinstance(msg, HorizontalSonarBeam) and pose is not None:
            scan = assembler.add_beam(msg, pose)
            if scan is not None:
                scans.append(scan)
        if len(scans) > pairs:
            break
    times = []
    for k in range(1, len(scans)):
        window = scans[max(0, k - LOCAL_MAP_TURNS) : k]
        anchor = window[-1].pose_reference_world
        placements = [relative_pose(anchor, s.pose_reference_world) for s in window]
        placements[-1] = np.zeros(3)
        t0 = time.perf_counter()
        local_map = LocalMap.build(window, placements)
        register_to_map(scans[k], local_map, relative_pose(anchor, scans[k].pose_reference_world))
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3) if times else float("nan")


def profile_registration_cost(log: Path, turns: int = 40) -> float:
    """Median ms of registering a horizontal turn in 3-D onto the rings of the last
    ``window_s`` seconds (placed with ground truth: only the registration is timed)."""
    from hil.log.mcap_log import read_messages
    from minefish.vehicle.messages import RadialSonarScan
    from minefish.vehicle.poses import PoseHistory, euler_from_q_wxyz
    from navigation.profile_map import ProfileMap, register_to_profiles, scan_candidates

    trail = PoseHistory(keep_s=80.0)
    profiles = ProfileMap()
    assembler = ScanAssembler()
    pose = None
    times: list[float] = []
    pending: list[RadialSonarScan] = []
    topics = [GroundTruth.topic, HorizontalSonarBeam.topic, RadialSonarScan.topic]
    for msg in read_messages(log, topics=topics):
        if isinstance(msg, GroundTruth):
            roll, pitch, yaw = euler_from_q_wxyz(msg.q_wxyz)
            p = msg.position_world
            pose = (p[0], p[1], yaw)
            trail.add(msg.stamp_ns, (p[0], p[1], p[2]), roll, pitch, yaw)
            while pending and pending[0].stamp_ns <= msg.stamp_ns:
                profiles.add_ring(pending.pop(0), trail)
        elif isinstance(msg, RadialSonarScan):
            pending.append(msg)  # placed once the trail covers its last beam
        elif isinstance(msg, HorizontalSonarBeam) and pose is not None:
            scan = assembler.add_beam(msg, pose)
            if scan is None or len(profiles) < 5:
                continue
            t0 = time.perf_counter()
            cand = scan_candidates(scan, trail)
            if cand is not None:
                register_to_profiles(cand, profiles, scan.pose_reference_world)
                times.append(time.perf_counter() - t0)
            if len(times) >= turns:
                break
    return float(np.median(times) * 1e3) if times else float("nan")


def _worlds(quick: bool, seed_base: int = 0) -> list[tuple[str, Any]]:
    from hil.world.cave import CaveSpec, build_cave
    from hil.world.mine import MineSpec, build_mine

    b = seed_base
    if quick:
        return [(f"mine seed {b}", lambda: build_mine(MineSpec(seed=b, target_length_m=300)))]
    out: list[tuple[str, Any]] = []
    for seed in range(b, b + 3):
        out.append(
            (f"mine seed {seed}", lambda s=seed: build_mine(MineSpec(seed=s, target_length_m=700)))
        )
    for seed in range(b, b + 4):
        out.append(
            (f"cave seed {seed}", lambda s=seed: build_cave(CaveSpec(seed=s, target_length_m=700)))
        )
    return out


def run_navigation_bench(
    *,
    quick: bool = False,
    profile: str = "ideal",
    seed_base: int = 0,
    progress: ProgressSink = NULL_PROGRESS,
) -> dict[str, Any]:
    """The filter's costs and its drift over seeded runs: three mines and four caves of
    world seeds ``seed_base`` on (run seeds from ``seed_base`` too), simulated under
    simulator profile ``profile``. Seeds from 0 are the development seeds the filter's
    settings were chosen on; held-out figures take another base (1000)."""
    from hil.run_sim import simulate
    from hil.simulator import SimulatorConfig
    from minefish.apps.navigation_eval import average_nees, evaluate_log, nees_series

    sim_config = SimulatorConfig.model_validate({"profile": profile})
    worlds = _worlds(quick, seed_base)
    run_m = 120.0 if quick else RUN_M
    steps = 500 if quick else 2000
    result: dict[str, Any] = {
        **ekf_step_costs(steps),
        **filterpy_update_costs(steps),
        "campaign": {},
    }
    result["ekf_update_vs_filterpy"] = {
        kind: result[f"ekf_update_{kind}_us"] / result[f"filterpy_update_{kind}_us"]
        for kind in ("depth", "relative_pose")
    }
    series: list[np.ndarray] = []
    progress.start("navigation campaign", len(worlds))
    with tempfile.TemporaryDirectory() as tmp:
        for k, (name, build) in enumerate(worlds):
            world = build()
            log = Path(tmp) / f"run{k}.mcap"
            simulate(
                world,
                log,
                seed=seed_base + k,
                route="auto",
                config=sim_config,
                max_sim_time_s=SIM_TIME_MARGIN * run_m / 0.5,
            )
            if k == 0:
                result["scan_registration_ms"] = registration_cost(log)
            if name.startswith("cave") and "profile_registration_ms" not in result:
                result["profile_registration_ms"] = profile_registration_cost(log)
            r = evaluate_log(log, filter_config=FilterConfig(thruster_model=True))
            t, xyz, yaw, cov = r["_tracks"]["filter"].arrays()
            series.append(nees_series(t, xyz, yaw, cov, *r["_truth"]))
            result["campaign"][name] = {
                est: {kk: v for kk, v in r[est].items() if kk != "counts"}
                for est in ("filter", "dead_reckoning")
            }
            result["campaign"][name]["relative_pose"] = r["filter"]["counts"]["filter"][
                "relative_pose"
            ]
            progress.advance()
    progress.done()
    result["average_nees"] = average_nees(series)
    result["worst"] = worst_figures(result["campaign"])
    w = result["worst"]
    result["targets"] = {
        "drift_percent_of_distance <= 2": w["drift_percent_of_distance"] <= 2.0,
        "yaw_drift_deg_per_100m <= 2": w["yaw_drift_deg_per_100m"] <= 2.0,
        "depth_rmse_m <= 0.10": w["depth_rmse_m"] <= 0.10,
        "nees_within_bounds_fraction >= 0.90": w["nees_within_bounds_fraction"] >= 0.90,
        "ekf updates <= 50 us": max(
            result["ekf_update_depth_us"], result["ekf_update_relative_pose_us"]
        )
        <= 50.0,
        "scan_registration_ms <= 100": result.get("scan_registration_ms", np.inf) <= 100.0,
        "profile_registration_ms <= 100": result.get("profile_registration_ms", 0.0) <= 100.0,
    }
    result["quick"] = quick
    result["profile"] = profile
    result["seed_base"] = seed_base
    return result


def worst_figures(campaign: dict[str, Any]) -> dict[str, float]:
    """The filter's worst figures over the campaign's runs (the largest, or the smallest
    NEES share) and dead reckoning's best drift."""
    runs = list(campaign.values())

    def worst(key: str, est: str = "filter", low: bool = False) -> float:
        vals = [float(r[est][key]) for r in runs if r[est].get(key) is not None]
        return (min(vals) if low else max(vals)) if vals else float("nan")

    return {
        "drift_percent_of_distance": worst("drift_percent_of_distance"),
        "max_window_error_m": worst("max_window_error_m"),
        "yaw_drift_deg_per_100m": worst("yaw_drift_deg_per_100m"),
        "depth_rmse_m": worst("depth_rmse_m"),
        "nees_within_bounds_fraction": worst("nees_within_bounds_fraction", low=True),
        "dead_reckoning_drift_percent_of_distance": worst(
            "drift_percent_of_distance", "dead_reckoning", low=True
        ),
    }


def format_navigation_table(r: dict[str, Any]) -> str:
    lines = [
        f"simulator profile {r.get('profile', 'ideal')}, seeds from {r.get('seed_base', 0)}",
        f"EKF predict {r['ekf_predict_us']:.1f} us, depth update {r['ekf_update_depth_us']:.1f} "
        f"us, relative-pose update {r['ekf_update_relative_pose_us']:.1f} us (the Kalman "
        f"update proper {r.get('ekf_kalman_update_relative_pose_us', float('nan')):.1f} us; "
        f"filterpy's bare "
        f"update in this run: {r['filterpy_update_depth_us']:.1f} and "
        f"{r['filterpy_update_relative_pose_us']:.1f} us); scan "
        f"registration {r.get('scan_registration_ms', float('nan')):.1f} ms, 3-D registration "
        f"onto the profiles {r.get('profile_registration_ms', float('nan')):.1f} ms",
        f"{'run':<16}{'estimator':<16}{'distance m':>11}{'drift %':>9}{'ATE m':>8}"
        f"{'max/100m m':>12}{'yaw deg/100m':>14}{'depth RMSE m':>14}{'NEES in':>9}",
    ]
    for name, run in r["campaign"].items():
        for est in ("filter", "dead_reckoning"):
            m = run[est]
            nees = m["nees_within_bounds_fraction"]
            window = m.get("max_window_error_m")
            lines.append(
                f"{name:<16}{est:<16}{m['distance_travelled_m']:>11.0f}"
                f"{m['drift_percent_of_distance']:>9.2f}{m['ate_rmse_m']:>8.2f}"
                f"{(window if window is not None else float('nan')):>12.2f}"
                f"{m['yaw_drift_deg_per_100m']:>14.2f}{m['depth_rmse_m']:>14.4f}"
                f"{(nees if nees is not None else float('nan')):>9.0%}"
            )
    a = r.get("average_nees")
    if a:
        lines.append(
            f"NEES averaged over the {a['runs']:.0f} runs: mean {a['mean']:.2f} (3 if "
            f"consistent), inside its 95 % bounds [{a['lower_bound']:.2f}, "
            f"{a['upper_bound']:.2f}] {a['within_bounds_fraction']:.0%} of the time, below "
            f"{a['below_bounds_fraction']:.0%}, above {a['above_bounds_fraction']:.0%}"
        )
    w = r.get("worst")
    if w and "max_window_error_m" in w:
        lines.append(
            f"worst over the runs (filter): drift {w['drift_percent_of_distance']:.2f} %, "
            f"{w['max_window_error_m']:.2f} m over the worst 100 m of travel"
        )
    for name, ok in r["targets"].items():
        lines.append(f"target {name}: {'met' if ok else 'MISSED'}")
    return "\n".join(lines)

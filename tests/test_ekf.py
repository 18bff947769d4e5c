"""The navigation EKF: model Jacobians, gates, late measurements, stochastic cloning."""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partial

import numpy as np
import pydantic
import pytest

from minefish.vehicle.description import (
    NominalDynamics,
    PressureSpec,
    SensorSpecs,
    depth_sigma_m,
)
from minefish.vehicle.geometry import relative_pose, wrap_angle
from minefish.vehicle.messages import DepthSample, ImuSample, ThrusterCommand, TiltSample
from navigation.ekf.config import FilterConfig, GateConfig, InitialUncertainty
from navigation.ekf.filter import NavigationFilter
from navigation.ekf.results import Outcome
from navigation.ekf.update import _covariance3, _whitening3
from navigation.errors import NavigationInputError
from navigation.models import (
    BG,
    KU,
    KV,
    N_STATE,
    YAW,
    MotionInputs,
    MotionParams,
    ProcessNoise,
    U,
    V,
    W,
    X,
    Y,
    Z,
    depth_jacobian,
    depth_model,
    process_jacobian,
    process_model,
    process_noise,
    relative_pose_jacobians,
    relative_pose_linearised,
)

MS = 1_000_000
S = 1_000_000_000
ZEROS = np.zeros(3)


def imu(stamp_ns: int, gz: float = 0.0, gx: float = 0.0, gy: float = 0.0) -> ImuSample:
    return ImuSample(stamp_ns, ZEROS, np.array([gx, gy, gz]))


def depth(stamp_ns: int, depth_m: float) -> DepthSample:
    return DepthSample(stamp_ns, 101_325.0 + 9777.2 * depth_m, depth_m)


def central_jacobian(
    fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray, angle_rows: tuple[int, ...] = ()
) -> np.ndarray:
    h = 1e-6
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        diff = fun(x + e) - fun(x - e)
        for r in angle_rows:
            diff[r] = wrap_angle(float(diff[r]))
        cols.append(diff / (2 * h))
    return np.stack(cols, axis=1)


def random_state(rng: np.random.Generator) -> np.ndarray:
    x = np.zeros(N_STATE)
    x[:3] = rng.uniform(-50, 50, 3)
    x[YAW] = rng.uniform(-3.0, 3.0)
    x[U : W + 1] = rng.uniform(-0.8, 0.8, 3)
    x[7] = rng.uniform(-0.5, 0.5)
    x[BG] = rng.uniform(-0.01, 0.01)
    x[KU : KV + 1] = rng.uniform(-0.2, 0.2, 2)
    return x


# -- models --------------------------------------------------------------------------


@pytest.mark.parametrize("velocity_model", ["random_walk", "thruster"])
@pytest.mark.parametrize("frame", ["level", "body"])
@pytest.mark.parametrize("dt", [0.001, 0.01, 0.1, 0.5])
def test_process_jacobian_matches_central_differences(
    velocity_model: str, frame: str, dt: float
) -> None:
    rng = np.random.default_rng(11)
    params = MotionParams.from_vehicle(
        NominalDynamics(),
        velocity_model=velocity_model,  # type: ignore[arg-type]
        velocity_frame=frame,  # type: ignore[arg-type]
    )
    for _ in range(25):
        x = random_state(rng)
        gx, gy, gz = (float(g) for g in rng.uniform(-0.5, 0.5, 3))
        inputs = MotionInputs(
            gx,
            gy,
            gz,
            roll=rng.uniform(-0.3, 0.3),
            pitch=rng.uniform(-0.3, 0.3),
            surge=rng.uniform(-1, 1),
            sway=rng.uniform(-1, 1),
            heave=rng.uniform(-1, 1),
        )
        F = process_jacobian(x, inputs, dt, params)
        model = partial(process_model, inputs=inputs, dt=dt, params=params)
        numeric = central_jacobian(model, x, (YAW,))
        np.testing.assert_allclose(F, numeric, rtol=1e-6, atol=1e-7)


def test_relative_pose_jacobians_match_central_differences() -> None:
    rng = np.random.default_rng(12)
    for _ in range(50):
        a = np.array([*rng.uniform(-20, 20, 2), rng.uniform(-3.1, 3.1)])
        b = np.array([*rng.uniform(-20, 20, 2), rng.uniform(-3.1, 3.1)])
        Ja, Jb = relative_pose_jacobians(a, b)
        np.testing.assert_allclose(
            Ja, central_jacobian(partial(relative_pose, pose_b=b), a, (2,)), atol=1e-7
        )
        np.testing.assert_allclose(
            Jb, central_jacobian(partial(relative_pose, a), b, (2,)), atol=1e-7
        )


def test_the_plain_float_linearisation_is_the_array_functions() -> None:
    rng = np.random.default_rng(14)
    for _ in range(50):
        a = (*rng.uniform(-20, 20, 2).tolist(), float(rng.uniform(-3.1, 3.1)))
        b = (*rng.uniform(-20, 20, 2).tolist(), float(rng.uniform(-3.1, 3.1)))
        h, J = relative_pose_linearised(a, b)
        Ja, Jb = relative_pose_jacobians(np.array(a), np.array(b))
        np.testing.assert_array_equal(h, relative_pose(np.array(a), np.array(b)))
        np.testing.assert_array_equal(np.array(J), np.concatenate([Ja, Jb], axis=1))


def test_the_plain_float_cholesky_whitens_and_refuses_what_is_not_positive_definite() -> None:
    rng = np.random.default_rng(15)
    for _ in range(30):
        A = rng.normal(size=(3, 3))
        S = A @ A.T + 1e-3 * np.eye(3)
        W = _whitening3(S.tolist())
        assert W is not None
        w00, w10, w11, w20, w21, w22 = W
        W_arr = np.array([[w00, 0.0, 0.0], [w10, w11, 0.0], [w20, w21, w22]])  # lower
        np.testing.assert_allclose(W_arr @ S @ W_arr.T, np.eye(3), atol=1e-9)
    for bad in (
        [[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]],  # indefinite
        [[1.0, 0.0, 0.0], [0.0, 1.0, 1.0], [0.0, 1.0, 1.0]],  # singular
        [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, math.nan]],
        [[math.inf, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        [[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
    ):
        assert _whitening3(bad) is None, bad
        assert _covariance3(np.array(bad), symmetric=False) is None
    tilted = np.array([[2e-3, 4e-4, 1e-5], [4e-4 + 1e-10, 1e-3, -2e-5], [1e-5, -2e-5, 3e-5]])
    assert _covariance3(tilted, symmetric=True) is None  # asymmetric beyond 1e-9
    fixed = _covariance3(tilted, symmetric=False)
    assert fixed is not None
    np.testing.assert_array_equal(fixed, fixed.T)


def test_depth_jacobian_matches_central_differences() -> None:
    x = random_state(np.random.default_rng(13))
    np.testing.assert_allclose(depth_jacobian(), central_jacobian(depth_model, x), atol=1e-9)
    assert depth_model(x)[0] == -x[Z]


def test_relative_pose_is_pose_b_in_the_frame_of_pose_a() -> None:
    a = np.array([1.0, 2.0, math.pi / 2])  # facing +y
    b = np.array([1.0, 5.0, math.pi - 0.1])
    np.testing.assert_allclose(relative_pose(a, b), [3.0, 0.0, math.pi / 2 - 0.1], atol=1e-12)
    # across the wrap: yaw from 179 deg to -179 deg is +2 deg
    a2, b2 = np.array([0, 0, math.radians(179)]), np.array([0, 0, math.radians(-179)])
    assert relative_pose(a2, b2)[2] == pytest.approx(math.radians(2))


@pytest.mark.parametrize("velocity_model", ["random_walk", "thruster"])
def test_process_noise_is_a_covariance_growing_with_dt(velocity_model: str) -> None:
    params = MotionParams(velocity_model=velocity_model)  # type: ignore[arg-type]
    noise = ProcessNoise()
    for dt in (0.001, 0.01, 0.1):
        Q = process_noise(dt, noise, params)
        assert Q.shape == (N_STATE, N_STATE)
        np.testing.assert_array_equal(Q, Q.T)
        assert np.linalg.eigvalsh(Q).min() > -1e-18
    q1, q2 = process_noise(0.01, noise, params), process_noise(0.02, noise, params)
    assert q2[YAW, YAW] == pytest.approx(2 * q1[YAW, YAW])
    assert q2[BG, BG] == pytest.approx(2 * q1[BG, BG])
    assert q2[U, U] > q1[U, U]
    with pytest.raises(ValueError, match="positive"):
        process_noise(0.0, noise, params)


def test_yaw_rate_uses_roll_and_pitch() -> None:
    # Pitched up 30 deg, a yaw turn shows on the body z gyro as r cos(pitch).
    x = np.zeros(N_STATE)
    pitch = math.radians(30)
    inputs = MotionInputs(0.0, 0.0, 0.2 * math.cos(pitch), pitch=pitch)
    out = process_model(x, inputs, 0.1, MotionParams())
    assert out[YAW] == pytest.approx(0.02)
    # rolled 90 deg, the body y gyro carries the yaw rate
    inputs = MotionInputs(0.0, 0.2, 0.0, roll=math.pi / 2)
    assert process_model(x, inputs, 0.1, MotionParams())[YAW] == pytest.approx(0.02)


# -- filter basics -------------------------------------------------------------------


def test_state_layout_and_shapes_at_construction() -> None:
    f = NavigationFilter(FilterConfig())
    assert f.x.shape == (N_STATE,)
    assert f.P.shape == (N_STATE, N_STATE)
    before = f.stamp_ns
    assert before is None
    assert f.predict_imu(imu(5 * MS)) is Outcome.ACCEPTED  # starts the clock
    after = f.stamp_ns
    assert after == 5 * MS
    with pytest.raises(NavigationInputError):
        NavigationFilter(FilterConfig(), x0=np.zeros(8))
    with pytest.raises(NavigationInputError):
        NavigationFilter(FilterConfig(), x0=np.full(N_STATE, np.nan))


def test_config_is_strict_and_follows_the_sensors() -> None:
    with pytest.raises(pydantic.ValidationError):
        FilterConfig(no_such_field=1)  # type: ignore[call-arg]
    with pytest.raises(pydantic.ValidationError):
        FilterConfig(gates=GateConfig(depth=1.5))
    assert FilterConfig().depth_noise_m == pytest.approx(depth_sigma_m(PressureSpec()))
    assert 0.002 < FilterConfig().depth_noise_m < 0.0025
    noisy = SensorSpecs(pressure=PressureSpec(noise_pa=200.0))
    assert FilterConfig.from_sensors(noisy).depth_noise_m > 9 * FilterConfig().depth_noise_m
    assert FilterConfig.from_sensors(noisy, history_s=3.0).history_s == 3.0


def test_a_one_dimensional_z_is_reshaped_never_a_matrix_state() -> None:
    results = []
    for z in (
        [0.05, 0.01, 0.006],
        np.array([0.05, 0.01, 0.006]),
        np.array([[0.05], [0.01], [0.006]]),
    ):
        f = NavigationFilter(FilterConfig(), stamp_ns=0)
        a = f.clone_pose()
        for k in range(1, 51):
            f.predict_imu(imu(k * 10 * MS, 0.01))
        assert f.update_relative_pose(a, None, z, np.diag([1e-4, 1e-4, 1e-5])) is Outcome.ACCEPTED
        assert f.x.shape == (N_STATE + 3,)
        assert f.P.shape == (N_STATE + 3, N_STATE + 3)
        assert f._kf.x.shape == (N_STATE + 3, 1)  # the filterpy container stays a column
        results.append(f.x)
    np.testing.assert_array_equal(results[0], results[1])
    np.testing.assert_array_equal(results[0], results[2])
    for bad_z in (np.zeros(2), np.zeros((1, 3)), np.zeros((3, 3))):
        with pytest.raises(NavigationInputError):
            f.update_relative_pose(a, None, bad_z, np.eye(3))
    with pytest.raises(NavigationInputError):
        f.update_relative_pose(a, None, np.zeros(3), np.ones(3))


def test_yaw_stays_wrapped() -> None:
    f = NavigationFilter(FilterConfig(), stamp_ns=0)
    for k in range(1, 3001):  # 0.5 rad/s for 30 s: 15 rad
        f.predict_imu(imu(k * 10 * MS, 0.5))
        assert -math.pi <= f.x[YAW] < math.pi
    assert f.x[YAW] == pytest.approx(wrap_angle(15.0), abs=1e-9)
    assert f.pose().yaw == f.x[YAW]


def test_relative_pose_across_the_wrap_is_a_small_correction() -> None:
    x0 = np.zeros(N_STATE)
    x0[YAW] = math.pi - 0.005
    f = NavigationFilter(FilterConfig(), x0=x0, stamp_ns=0)
    a = f.clone_pose()
    for k in range(1, 101):
        f.predict_imu(imu(k * 10 * MS, 0.01))  # crosses +pi after 0.5 s
    assert f.x[YAW] < 0
    before = f.x[YAW]
    assert f.update_relative_pose(a, None, [0, 0, 0.0101], np.diag([1e-4, 1e-4, 1e-6])) == (
        Outcome.ACCEPTED
    )
    assert abs(f.x[YAW] - before) < 1e-3
    assert -math.pi <= f.x[YAW] < math.pi
    assert -math.pi <= f.clone_estimate(a)[0][2] < math.pi


def test_depth_updates_drive_z_and_its_variance() -> None:
    config = FilterConfig()
    f = NavigationFilter(config, stamp_ns=0)
    rng = np.random.default_rng(3)
    sigma = config.depth_noise_m
    variances = []
    for k in range(1, 501):
        f.predict_imu(imu(k * 10 * MS))
        if k % 10 == 0:
            assert f.update_depth(depth(k * 10 * MS, 7.0 + rng.normal(0, sigma))) == (
                Outcome.ACCEPTED
            )
            variances.append(f.P[Z, Z])
    assert variances[0] == pytest.approx(sigma**2, rel=1e-3)  # the prior was 100 m
    # it settles where the heave random walk between readings balances them
    assert variances[-1] < 0.8 * variances[0]
    assert variances[-1] == pytest.approx(variances[-2], rel=1e-3)
    assert f.P[W, W] < 0.1 * 0.2**2  # the heave rate is observed through the depth
    assert f.x[Z] == pytest.approx(-7.0, abs=3 * math.sqrt(f.P[Z, Z]) + 1e-4)
    assert f.pose().z == f.x[Z]
    assert f.stats["depth"].accepted == 50


def test_gate_rejects_a_depth_spike_and_counts_it() -> None:
    rng = np.random.default_rng(4)
    results = {}
    for gated in (True, False):
        gates = GateConfig() if gated else GateConfig(depth=None)
        f = NavigationFilter(FilterConfig(gates=gates), stamp_ns=0)
        for k in range(1, 301):
            f.predict_imu(imu(k * 10 * MS))
            if k % 10 == 0:
                d = 5.0 + rng.normal(0, 0.002) + (5.0 if k == 200 else 0.0)
                f.update_depth(depth(k * 10 * MS, d))
                if k == 200:
                    results[gated] = (f.x[Z], f.stats["depth"])
    z_gated, stats_gated = results[True]
    assert z_gated == pytest.approx(-5.0, abs=0.01)
    assert stats_gated.rejected_gate == 1
    assert stats_gated.accepted == 19
    z_open, stats_open = results[False]
    assert z_open < -5.5  # without a gate the spike drags the depth away
    assert stats_open.rejected_gate == 0


def test_nan_and_inf_inputs_are_counted_and_leave_the_state_alone() -> None:
    def run(dirty: bool) -> NavigationFilter:
        f = NavigationFilter(FilterConfig(), stamp_ns=0)
        a = f.clone_pose()
        for k in range(1, 201):
            f.predict_imu(imu(k * 10 * MS, 0.02, 0.01))
            if dirty and k % 50 == 0:
                f.predict_imu(ImuSample(k * 10 * MS + 5 * MS, ZEROS, np.array([0, np.nan, 0])))
                f.predict_imu(imu(k * 10 * MS + 6 * MS, np.inf))
                f.predict_imu(imu(k * 10 * MS + 7 * MS, 1e6))
                f.update_depth(depth(k * 10 * MS, math.nan))
                f.set_tilt(TiltSample(k * 10 * MS, math.inf, 0.0))
                f.set_command(ThrusterCommand(k * 10 * MS, math.nan, 0, 0, 0))
                f.update_relative_pose(a, None, [np.nan, 0, 0], np.eye(3))
                f.update_relative_pose(a, None, [0, 0, 0], np.full((3, 3), np.nan))
                f.update_relative_pose(a, None, [0, 0, 0], -np.eye(3))
            if k % 10 == 0:
                f.update_depth(depth(k * 10 * MS, 3.0))
                f.set_tilt(TiltSample(k * 10 * MS, 0.01, -0.02))
        f.update_relative_pose(a, None, [0.0, 0.0, 0.04], np.diag([1e-2, 1e-2, 1e-4]))
        return f

    clean, dirty = run(False), run(True)
    assert np.isfinite(dirty.x).all()
    assert np.isfinite(dirty.P).all()
    np.testing.assert_array_equal(clean.x, dirty.x)
    np.testing.assert_array_equal(clean.P, dirty.P)
    stats = dirty.stats
    assert stats["imu"].rejected_invalid == 12
    assert stats["depth"].rejected_invalid == 4
    assert stats["tilt"].rejected_invalid == 4
    assert stats["command"].rejected_invalid == 4
    assert stats["relative_pose"].rejected_invalid == 12
    assert stats["relative_pose"].accepted == 1
    assert stats["imu"].accepted == clean.stats["imu"].accepted
    assert dirty.numerical_faults == 0


def test_out_of_order_imu_and_stale_or_far_future_depth_are_rejected() -> None:
    f = NavigationFilter(FilterConfig(history_s=1.0), stamp_ns=0)
    for k in range(1, 301):
        f.predict_imu(imu(k * 10 * MS))
    assert f.predict_imu(imu(3 * S)) is Outcome.REJECTED_TIME  # a duplicate stamp
    assert f.predict_imu(imu(2 * S)) is Outcome.REJECTED_TIME
    assert f.update_depth(depth(1 * S, 2.0)) is Outcome.REJECTED_TIME  # 2 s old, history 1 s
    assert f.update_depth(depth(60 * S, 2.0)) is Outcome.REJECTED_TIME  # a minute ahead
    start = f.history_start_ns
    assert start is not None
    assert start <= 2 * S
    assert f.update_depth(depth(2 * S + 500 * MS, 2.0)) is Outcome.ACCEPTED  # 0.5 s late
    assert f.stats["imu"].rejected_time == 2
    assert f.stats["depth"].rejected_time == 2


def test_an_early_depth_waits_for_the_imu() -> None:
    f = NavigationFilter(FilterConfig(), stamp_ns=0)
    f.predict_imu(imu(10 * MS))
    assert f.update_depth(depth(15 * MS, 4.0)) is Outcome.DEFERRED
    assert f.pending == 1
    assert f.stats["depth"].accepted == 0
    f.predict_imu(imu(20 * MS))
    assert f.pending == 0
    assert f.stats["depth"].accepted == 1
    assert f.x[Z] == pytest.approx(-4.0, abs=0.01)


# -- late measurements ---------------------------------------------------------------


def _dive(late: dict[int, list[Callable[[NavigationFilter], object]]]) -> NavigationFilter:
    """A scripted 4 s dive: turning, descending 5 cm/s, tilt at 20 Hz, depth at 10 Hz for
    the first second (then the pressure sensor is out, so one reading matters).

    ``late[k]`` are extra calls made right after IMU sample k.
    """
    f = NavigationFilter(FilterConfig(), stamp_ns=0)
    for k in range(1, 401):
        t = k * 10 * MS
        f.predict_imu(imu(t, 0.1 * math.sin(0.01 * k), 0.01, -0.02))
        if k % 5 == 0:
            f.set_tilt(TiltSample(t, 0.02 * math.cos(0.02 * k), 0.03))
        if k % 10 == 0 and k <= 100:
            f.update_depth(depth(t, 2.0 + 0.05 * k / 100))
        for call in late.get(k, []):
            call(f)
    return f


@pytest.mark.parametrize("offset_ns", [0, 4 * MS], ids=["on-an-imu-stamp", "between-samples"])
def test_a_late_depth_equals_the_same_depth_on_time(offset_ns: int) -> None:
    stamp = 1500 * MS + offset_ns
    reading = depth(stamp, 2.075 + 0.005)
    on_time = _dive({150: [lambda f: f.update_depth(reading)]})
    late = _dive({350: [lambda f: f.update_depth(reading)]})  # 2 s late
    without = _dive({})
    assert abs(on_time.x[Z] - without.x[Z]) > 0.01  # the reading matters
    np.testing.assert_allclose(late.x, on_time.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(late.P, on_time.P, rtol=0, atol=1e-15)
    assert late.stats == on_time.stats
    assert late.stats["depth"].accepted == 11
    # Applied as if it were current, the 2 s old reading pulls the depth towards where
    # the vehicle was, not where it is.
    as_now = _dive({350: [lambda f: f.update_depth(depth(3500 * MS, reading.depth_m))]})
    assert abs(as_now.x[Z] - on_time.x[Z]) > 0.02


def test_a_late_clone_equals_the_same_clone_on_time() -> None:
    on_time = _dive({120: [lambda f: f.clone_pose()]})
    late = _dive({330: [lambda f: f.clone_pose(1200 * MS)]})
    assert on_time.clone_ids == late.clone_ids == (1,)
    np.testing.assert_allclose(late.x, on_time.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(late.P, on_time.P, rtol=0, atol=1e-15)


def test_a_late_depth_replays_later_clones_and_relative_poses() -> None:
    def script(depth_at: int) -> NavigationFilter:
        state: dict[str, int] = {}
        reading = depth(1000 * MS, 2.4)
        calls: dict[int, list[Callable[[NavigationFilter], object]]] = {
            150: [lambda f: state.setdefault("a", f.clone_pose())],
            300: [
                lambda f: f.update_relative_pose(
                    state["a"], None, [0.01, 0.0, 0.03], np.diag([1e-4, 1e-4, 1e-5])
                )
            ],
        }
        calls.setdefault(depth_at, []).insert(0, lambda f: f.update_depth(reading))
        return _dive(calls)

    on_time, late = script(100), script(380)
    np.testing.assert_allclose(late.x, on_time.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(late.P, on_time.P, rtol=0, atol=1e-15)
    assert late.stats == on_time.stats


def test_the_history_keeps_the_states_arrays_and_no_step_writes_into_them() -> None:
    """The out-of-sequence history keeps the filter's own arrays, not copies; every step
    must make new ones, or a replay would start from a state that was changed after it
    was logged. Each state is copied when it first shows in the history and compared
    with what the history holds at the end and after every later step."""
    taken: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}

    def record(f: NavigationFilter) -> None:
        for _, x, P in f.history():
            if id(x) not in taken:
                taken[id(x)] = (x, P, x.copy(), P.copy())  # holding x keeps its id unique
        for x, P, x0, P0 in taken.values():
            np.testing.assert_array_equal(x, x0)
            np.testing.assert_array_equal(P, P0)

    state: dict[str, int] = {}
    scripted: dict[int, list[Callable[[NavigationFilter], object]]] = {
        50: [lambda f: state.setdefault("a", f.clone_pose())],
        120: [lambda f: state.setdefault("anchor", f.add_anchor(np.eye(3)))],
        200: [
            lambda f: f.update_relative_pose(
                state["a"], None, [0.4, 0.1, 0.03], np.diag([1e-3, 1e-3, 1e-4])
            ),
            lambda f: f.update_pose([0.5, 0.0, 0.0], np.eye(3), anchor=state["anchor"]),
            lambda f: f.inflate_anchor(state["anchor"], 0.1 * np.eye(3)),
            lambda f: f.update_depth(depth(1000 * MS, 2.3)),  # late: a replay
        ],
        300: [lambda f: f.drop_clone(state["a"])],
    }
    f = _dive({k: [*scripted.get(k, []), record] for k in range(1, 401)})
    record(f)
    assert len(taken) > 300
    stamps = [t for t, _, _ in f.history()]
    assert stamps == sorted(stamps)


# -- stochastic cloning --------------------------------------------------------------


def test_clone_bookkeeping() -> None:
    f = NavigationFilter(FilterConfig(max_clones=2), stamp_ns=0)
    with pytest.raises(NavigationInputError):
        f.clone_pose(10 * MS)  # in the future
    a = f.clone_pose()
    for k in range(1, 11):
        f.predict_imu(imu(k * 10 * MS))
    b = f.clone_pose(50 * MS)
    ids = f.clone_ids
    assert ids == (a, b)
    assert f.x.shape == (N_STATE + 6,)
    with pytest.raises(NavigationInputError, match="max_clones"):
        f.clone_pose()
    with pytest.raises(NavigationInputError):
        f.update_relative_pose(a, 99, np.zeros(3), np.eye(3))
    with pytest.raises(NavigationInputError):
        f.update_relative_pose(a, a, np.zeros(3), np.eye(3))
    mean, cov = f.clone_estimate(a)
    np.testing.assert_array_equal(mean, f.x[N_STATE : N_STATE + 3])
    np.testing.assert_array_equal(cov, f.P[N_STATE : N_STATE + 3, N_STATE : N_STATE + 3])
    f.drop_clone(a)
    ids = f.clone_ids
    assert ids == (b,)
    assert f.x.shape == (N_STATE + 3,)
    with pytest.raises(NavigationInputError):
        f.drop_clone(a)
    c = f.clone_pose()
    assert c not in (a, b)
    f2 = NavigationFilter(FilterConfig(history_s=0.5), stamp_ns=0)
    for k in range(1, 201):
        f2.predict_imu(imu(k * 10 * MS))
    with pytest.raises(NavigationInputError, match="history"):
        f2.clone_pose(100 * MS)


def test_a_relative_pose_between_two_clones_shrinks_the_current_pose_covariance() -> None:
    f = NavigationFilter(FilterConfig(), stamp_ns=0)
    a = f.clone_pose()
    for k in range(1, 301):
        f.predict_imu(imu(k * 10 * MS, 0.05))
    b = f.clone_pose(2 * S)
    pose = [X, Y, YAW]
    before = f.P[np.ix_(pose, pose)]
    assert f.update_relative_pose(a, b, [0.0, 0.0, 0.1], np.diag([1e-4, 1e-4, 1e-6])) == (
        Outcome.ACCEPTED
    )
    after = f.P[np.ix_(pose, pose)]
    assert np.trace(after) < np.trace(before)
    assert np.linalg.eigvalsh(before - after).min() > -1e-15  # never grows in any direction
    # Relative poses only see the motion since a: the yaw cannot become better known
    # than it was at a (the initial 0.01 rad).
    assert after[2, 2] < before[2, 2]
    assert after[2, 2] >= 0.01**2 * (1 - 1e-9)
    assert f.clone_estimate(a)[1][2, 2] == pytest.approx(0.01**2, rel=1e-6)


def test_updates_equal_the_textbook_joseph_form_on_the_full_state() -> None:
    """The update forms the Joseph form from the columns a measurement touches; it must
    be the dense textbook one, ``(I - KH) P (I - KH)' + K R K'``, to rounding, for a
    relative pose between clones, a pose fix and a depth."""
    f = NavigationFilter(FilterConfig(), stamp_ns=0)
    a = f.clone_pose()
    for k in range(1, 201):
        f.predict_imu(imu(k * 10 * MS, 0.05))
    b = f.clone_pose(int(1.5 * S))
    for k in range(201, 301):
        f.predict_imu(imu(k * 10 * MS, 0.05))
    n = f.x.shape[0]
    ia = [N_STATE + 0, N_STATE + 1, N_STATE + 2]
    ib = [N_STATE + 3, N_STATE + 4, N_STATE + 5]
    R3 = np.array([[2e-3, 4e-4, 1e-5], [4e-4, 1e-3, -2e-5], [1e-5, -2e-5, 3e-5]])
    for kind in ("relative", "fix", "depth"):
        x0, P0 = f.x.reshape(-1).copy(), f.P.copy()
        H = np.zeros((3, n))
        if kind == "relative":
            pa, pb = x0[ia], x0[ib]
            hx = relative_pose(pa, pb)
            H[:, ia], H[:, ib] = relative_pose_jacobians(pa, pb)
            z, R = hx + np.array([0.03, -0.01, 0.004]), R3
            assert f.update_relative_pose(a, b, z, R) == Outcome.ACCEPTED
        elif kind == "fix":
            hx = x0[[X, Y, YAW]]
            H[0, X] = H[1, Y] = H[2, YAW] = 1.0
            z, R = hx + np.array([0.1, -0.05, 0.002]), 0.01 * np.eye(3)
            assert f.update_pose(z, R) == Outcome.ACCEPTED
        else:
            hx = np.array([-x0[Z]])
            H = depth_jacobian(n)
            z, R = hx + 0.004, np.array([[f.config.depth_noise_m**2]])
            assert f._update_depth(float(z[0])) == Outcome.ACCEPTED
        y = z - hx
        K = P0 @ H.T @ np.linalg.inv(H @ P0 @ H.T + R)
        IKH = np.eye(n) - K @ H
        P_expect = IKH @ P0 @ IKH.T + K @ R @ K.T
        # (atol: the depth prior is 100 m, so its update cancels 1e4 to a few 1e-6)
        assert np.allclose(f.P, P_expect, rtol=1e-9, atol=1e-11), kind
        assert np.allclose(f.x.reshape(-1), x0 + K @ y, rtol=1e-9, atol=1e-12), kind


def test_cloning_equals_the_batch_solution_on_a_linear_case() -> None:
    # Yaw known exactly (no gyro noise, no yaw or bias uncertainty): the model is linear.
    config = FilterConfig(
        gyro_noise_density=0.0,
        gyro_bias_walk=0.0,
        position_noise_density=0.02,
        initial=InitialUncertainty(
            position_m=0.3, depth_m=1.0, yaw_rad=0.0, yaw_rate_radps=0.0, gyro_bias_radps=0.0
        ),
        gates=GateConfig(depth=None, relative_pose=None),
    )
    x0 = np.array([1.0, -2.0, -3.0, 0.0, 0.3, -0.1, 0.05, 0.0, 0.0, 0.0, 0.0])
    f = NavigationFilter(config, x0=x0, stamp_ns=0)
    k_a, k_b, dt = 50, 200, 0.01
    for k in range(1, k_a + 1):
        f.predict_imu(imu(k * 10 * MS))
    a = f.clone_pose()
    for k in range(k_a + 1, k_b + 1):
        f.predict_imu(imu(k * 10 * MS))
    P_prior = f.P
    z = np.array([0.55, -0.2, 0.0])
    R = np.diag([0.01**2, 0.02**2, 0.001**2])
    assert f.update_relative_pose(a, None, z, R) is Outcome.ACCEPTED

    # Batch: the joint Gaussian of the states at t_a and t_b, conditioned on z.
    params, noise = config.motion_params(), config.process_noise()
    A = process_jacobian(x0, MotionInputs(0.0, 0.0, 0.0), dt, params)
    Q = process_noise(dt, noise, params)

    def propagate(m: np.ndarray, P: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
        for _ in range(steps):
            m, P = A @ m, A @ P @ A.T + Q
        return m, P

    m_a, P_a = propagate(x0, config.initial_covariance(), k_a)
    m_b, P_b = propagate(m_a, P_a, k_b - k_a)
    Ak = np.linalg.matrix_power(A, k_b - k_a)
    mean = np.concatenate([m_a, m_b])
    cov = np.block([[P_a, P_a @ Ak.T], [Ak @ P_a, P_b]])
    H = np.zeros((3, 2 * N_STATE))
    for row, i in enumerate((X, Y, YAW)):
        H[row, i] = -1.0
        H[row, N_STATE + i] = 1.0
    Sz = H @ cov @ H.T + R
    K = cov @ H.T @ np.linalg.inv(Sz)
    mean_post = mean + K @ (z - H @ mean)
    cov_post = cov - K @ Sz @ K.T

    np.testing.assert_allclose(f.x[:N_STATE], mean_post[N_STATE:], atol=1e-10)
    np.testing.assert_allclose(f.P[:N_STATE, :N_STATE], cov_post[N_STATE:, N_STATE:], atol=1e-12)
    clone_mean, clone_cov = f.clone_estimate(a)
    np.testing.assert_allclose(clone_mean, mean_post[[X, Y, YAW]], atol=1e-10)
    np.testing.assert_allclose(clone_cov, cov_post[np.ix_([X, Y, YAW], [X, Y, YAW])], atol=1e-12)
    # The current pose is better known than before ...
    assert f.P[X, X] < P_prior[X, X]
    assert f.P[Y, Y] < P_prior[Y, Y]
    # ... but not as well as an absolute fix of the same size would claim.
    Hb = np.zeros((3, N_STATE))
    Hb[[0, 1, 2], [X, Y, YAW]] = 1.0
    Pb = P_prior[:N_STATE, :N_STATE]
    naive = Pb - Pb @ Hb.T @ np.linalg.inv(Hb @ Pb @ Hb.T + R) @ Hb @ Pb
    assert naive[X, X] < 0.5 * f.P[X, X]


def _bias_run(seed: int, seconds: int = 60) -> tuple[NavigationFilter, float]:
    """A synthetic planar drive at 0.3 m/s with a biased gyro and relative-pose fixes."""
    rng = np.random.default_rng(seed)
    bias = 0.004
    config = FilterConfig(initial=InitialUncertainty(gyro_bias_radps=0.005))
    f = NavigationFilter(config, stamp_ns=0)
    dt = 0.01
    sigma_gyro = config.gyro_noise_density / math.sqrt(dt)
    R = np.diag([0.02**2, 0.02**2, 0.003**2])
    px = py = psi = 0.0
    speed = 0.3
    previous, previous_pose = f.clone_pose(), np.zeros(3)
    for k in range(1, seconds * 100 + 1):
        rate = 0.05 * math.sin(0.3 * k * dt) + 0.02
        mid = psi + 0.5 * rate * dt
        px += dt * speed * math.cos(mid)
        py += dt * speed * math.sin(mid)
        psi += rate * dt
        f.predict_imu(imu(k * 10 * MS, rate + bias + rng.normal(0, sigma_gyro)))
        if k % 200 == 0:
            pose = np.array([px, py, psi])
            current = f.clone_pose()
            z = relative_pose(previous_pose, pose) + rng.multivariate_normal(np.zeros(3), R)
            f.update_relative_pose(previous, current, z, R)
            f.drop_clone(previous)
            previous, previous_pose = current, pose
    return f, bias


def test_the_gyro_bias_converges_when_yaw_is_observed_by_relative_poses() -> None:
    f, bias = _bias_run(seed=5)
    sigma = math.sqrt(f.P[BG, BG])
    assert sigma < 0.15 * 0.005
    assert abs(f.x[BG] - bias) < max(3 * sigma, 2e-4)
    assert abs(f.x[BG] - bias) < 5e-4
    assert f.x[U] == pytest.approx(0.3, abs=0.05)
    assert abs(f.x[V]) < 0.05
    assert f.stats["relative_pose"].accepted == 30
    assert f.stats["relative_pose"].rejected == 0
    assert f.numerical_faults == 0


def test_runs_are_deterministic() -> None:
    a, _ = _bias_run(seed=9, seconds=10)
    b, _ = _bias_run(seed=9, seconds=10)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.P, b.P)
    assert a.stats == b.stats


# -- velocity models and helpers -----------------------------------------------------


def test_the_thruster_model_reaches_the_vehicle_terminal_speed() -> None:
    vehicle = NominalDynamics()
    f = NavigationFilter(FilterConfig(thruster_model=True, vehicle=vehicle), stamp_ns=0)
    f.set_command(ThrusterCommand(0, 1.0, 0.0, 0.0, 0.0))
    for k in range(1, 3001):
        f.predict_imu(imu(k * 10 * MS))
    # thrust = linear + quadratic drag at the terminal speed
    d1, d2, t = vehicle.drag_linear[0], vehicle.drag_quadratic[0], vehicle.max_thrust[0]
    u_terminal = (-d1 + math.sqrt(d1 * d1 + 4 * d2 * t)) / (2 * d2)
    assert f.x[U] == pytest.approx(u_terminal, rel=1e-3)
    w1, w2, b = vehicle.drag_linear[2], vehicle.drag_quadratic[2], vehicle.net_buoyancy_n
    assert f.x[W] == pytest.approx((-w1 + math.sqrt(w1 * w1 + 4 * w2 * b)) / (2 * w2), rel=1e-3)
    assert f.x[X] > 20.0
    # the random walk instead decays towards zero
    g = NavigationFilter(FilterConfig(), x0=f.x, stamp_ns=0)
    for k in range(1, 1001):
        g.predict_imu(imu(k * 10 * MS))
    assert g.x[U] == pytest.approx(f.x[U] * math.exp(-1.0), rel=1e-6)


def test_a_long_imu_gap_is_integrated_in_steps() -> None:
    config = FilterConfig(max_step_s=0.05)
    x0 = np.zeros(N_STATE)
    x0[U] = 0.5
    one = NavigationFilter(config, x0=x0, stamp_ns=0)
    one.predict_imu(imu(1 * S, 0.3))  # a 1 s gap
    many = NavigationFilter(config, x0=x0, stamp_ns=0)
    for k in range(1, 21):
        many.predict_imu(imu(k * 50 * MS, 0.3))
    np.testing.assert_allclose(one.x, many.x, atol=1e-12)
    np.testing.assert_allclose(one.P, many.P, atol=1e-14)


def test_nees_of_the_estimate() -> None:
    f = NavigationFilter(FilterConfig(), stamp_ns=0)
    truth = f.x
    assert f.nees(truth) == 0.0
    truth[X] += 0.2
    assert f.nees(truth) == pytest.approx(0.2**2 / f.P[X, X])
    assert f.nees(truth, indices=[Y, Z]) == 0.0
    truth[YAW] += 2 * math.pi  # wrapped
    assert f.nees(truth) == pytest.approx(0.2**2 / f.P[X, X])
    with pytest.raises(NavigationInputError):
        f.nees(np.zeros(4))
    with pytest.raises(NavigationInputError):
        f.nees(truth, indices=[42])


def test_a_gyro_spike_is_held_out_and_counted() -> None:
    def run(spike: bool) -> tuple[NavigationFilter, list[Outcome]]:
        nav = NavigationFilter(FilterConfig(), x0=np.zeros(N_STATE))
        outcomes = []
        for k in range(200):
            gz = 0.05 + (5.0 if spike and k == 100 else 0.0)
            g = np.array([0.0, 0.0, gz])
            outcomes.append(nav.predict_imu(ImuSample(k * 10_000_000, np.zeros(3), g)))
        return nav, outcomes

    clean, _ = run(False)
    spiked, outcomes = run(True)
    assert outcomes.count(Outcome.REJECTED_GATE) == 1
    assert spiked.stats["imu"].rejected_gate == 1
    # The held reading equals the true one here, so the estimate is unaffected.
    assert spiked.pose().yaw == pytest.approx(clean.pose().yaw, abs=1e-12)


def test_a_real_step_of_the_rate_is_taken_after_one_held_sample() -> None:
    """A vehicle spinning at 0.56 rad/s stopped dead by a wall: the rate drops by more
    than the spike gate in one sample. One sample is held (it could have been a
    spike); the next confirms the new level and is taken, so the estimate stops
    turning instead of integrating the old rate for as long as the vehicle is still."""
    nav = NavigationFilter(FilterConfig(), x0=np.zeros(N_STATE))
    outcomes = []
    for k in range(300):
        gz = 0.56 if k < 100 else 0.0
        g = np.array([0.0, 0.0, gz])
        outcomes.append(nav.predict_imu(ImuSample(k * 10_000_000, np.zeros(3), g)))
        if k == 99:
            yaw_at_stop = nav.pose().yaw
    assert outcomes.count(Outcome.REJECTED_GATE) == 1
    assert outcomes[100] == Outcome.REJECTED_GATE
    assert outcomes[101] == Outcome.ACCEPTED
    # one held sample: 10 ms of the old rate, 5.6 mrad (and the yaw-rate state's lag)
    assert abs(nav.pose().yaw - yaw_at_stop) < 0.02


def test_a_pose_fix_pulls_the_pose_gates_outliers_and_counts() -> None:
    f = NavigationFilter(FilterConfig(), stamp_ns=0)
    for k in range(1, 201):
        f.predict_imu(imu(k * 10_000_000))
    p_before = f.P[np.ix_([X, Y, YAW], [X, Y, YAW])].copy()
    x_before = f.pose()
    R = np.diag([0.05**2, 0.05**2, 0.01**2])
    # within the gate: the pose moves toward the fix and its covariance shrinks
    z = np.array([x_before.x + 0.1, x_before.y - 0.1, x_before.yaw + 0.01])
    assert f.update_pose(z, R) == "accepted"
    after = f.pose()
    assert after.x > x_before.x
    assert after.y < x_before.y
    p_after = f.P[np.ix_([X, Y, YAW], [X, Y, YAW])]
    assert np.all(np.diag(p_after) < np.diag(p_before))
    # a fix 100 m away fails the gate, a NaN is invalid; neither moves the state
    x_mid = f.x.copy()
    assert f.update_pose(z + np.array([100.0, 0.0, 0.0]), R) == "rejected_gate"
    assert f.update_pose(np.array([np.nan, 0.0, 0.0]), R) == "rejected_invalid"
    assert f.update_pose(z, -R) == "rejected_invalid"
    np.testing.assert_array_equal(f.x, x_mid)
    stats = f.stats["pose_fix"]
    assert (stats.accepted, stats.rejected_gate, stats.rejected_invalid) == (1, 1, 2)
    with pytest.raises(NavigationInputError):
        f.update_pose(np.zeros(2), R)


def _drifted(k_end: int = 200) -> NavigationFilter:
    """A filter 2 s into a dive, its planar pose uncertain to about a metre."""
    config = FilterConfig(initial=InitialUncertainty(position_m=1.0))
    f = NavigationFilter(config, stamp_ns=0)
    for k in range(1, k_end + 1):
        f.predict_imu(imu(k * 10 * MS))
    return f


def test_a_first_fix_against_an_anchor_is_the_plain_fix_with_the_stored_covariance() -> None:
    stored = np.diag([0.8**2, 0.5**2, 0.02**2])
    offset = np.diag([0.3**2, 0.3**2, 0.01**2])
    z = np.array([0.6, -0.4, 0.01])
    plain, anchored = _drifted(), _drifted()
    assert plain.update_pose(z, stored + offset) == "accepted"
    a = anchored.add_anchor(stored)
    assert anchored.anchor_ids == (a,)
    assert anchored.clone_ids == (a,)
    assert anchored.update_pose(z, offset, anchor=a) == "accepted"
    np.testing.assert_allclose(anchored.x[:N_STATE], plain.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(anchored.P[:N_STATE, :N_STATE], plain.P, rtol=1e-9, atol=1e-15)
    anchored.drop_clone(a)
    assert anchored.clone_ids == ()
    np.testing.assert_allclose(anchored.P, plain.P, rtol=1e-9, atol=1e-15)


def test_repeated_fixes_against_one_anchor_count_its_error_once() -> None:
    """Twenty fixes against poses stored with one shared 2 m error: as independent
    fixes they end certain of the wrong place; against an anchor the pose's variance
    stays about the stored one, so the error stays inside its bounds."""
    stored = np.diag([1.5**2, 1.5**2, 0.02**2])
    offset = np.diag([0.3**2, 0.3**2, 1e4])  # position only, as slide images give
    shared = np.array([2.0, 0.0, 0.0])  # where the stored poses are wrong
    rng = np.random.default_rng(3)
    plain, anchored = _drifted(), _drifted()
    a = anchored.add_anchor(stored)
    for _ in range(20):
        noise = np.array([*rng.normal(0.0, 0.3, 2), 0.0])
        plain.update_pose(shared + noise, stored + offset)
        anchored.update_pose(shared + noise, offset, anchor=a)
    # the truth is the origin
    var_plain = plain.P[X, X]
    var_anchor = anchored.P[X, X]
    assert var_plain < 0.35**2  # (1/1 + 20/2.34)^-1 = 0.32^2: sure of it
    assert plain.x[X] ** 2 / var_plain > 9.0  # and wrong by over 3 sigma
    assert var_anchor > 0.7**2  # the shared error is still unknown
    assert anchored.x[X] ** 2 / var_anchor < 9.0
    stats = anchored.stats["pose_fix"]
    assert stats.accepted + stats.rejected_gate == 20
    assert stats.accepted >= 18


def test_anchors_inflate_replay_and_do_not_count_as_clones() -> None:
    f = NavigationFilter(FilterConfig(max_clones=1), stamp_ns=0)
    for k in range(1, 101):
        f.predict_imu(imu(k * 10 * MS))
    c = f.clone_pose()
    a = f.add_anchor(np.eye(3) * 0.25)
    b = f.add_anchor(np.eye(3) * 0.25)
    assert f.clone_ids == (c, a, b)
    assert f.anchor_ids == (a, b)
    with pytest.raises(NavigationInputError):
        f.clone_pose()  # the one clone allowed is taken; the anchors do not count
    before = f.P[-3:, -3:].copy()
    f.inflate_anchor(b, np.diag([0.1, 0.2, 0.0]))
    np.testing.assert_allclose(f.P[-3:, -3:] - before, np.diag([0.1, 0.2, 0.0]), atol=1e-15)
    with pytest.raises(NavigationInputError):
        f.inflate_anchor(c, np.eye(3))  # a pose clone is not an anchor
    with pytest.raises(NavigationInputError):
        f.inflate_anchor(b, -np.eye(3))
    with pytest.raises(NavigationInputError):
        f.update_pose(np.zeros(3), np.eye(3), anchor=c)
    with pytest.raises(NavigationInputError):
        f.add_anchor(-np.eye(3))
    # a late depth replays the anchor operations after it, to the same result
    on_time = _drifted(100)
    late = _drifted(100)
    reading = depth(950 * MS, 2.0)
    on_time.update_depth(reading)
    for g in (on_time, late):
        for k in range(101, 151):
            g.predict_imu(imu(k * 10 * MS))
        g_a = g.add_anchor(np.eye(3))
        g.update_pose(np.array([0.3, 0.1, 0.0]), 0.04 * np.eye(3), anchor=g_a)
        g.inflate_anchor(g_a, 0.1 * np.eye(3))
    late.update_depth(reading)
    np.testing.assert_allclose(late.x, on_time.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(late.P, on_time.P, rtol=0, atol=1e-14)


def test_the_step_cost_benchmark_times_every_step_and_its_baseline() -> None:
    from minefish.apps.navigation_bench import ekf_step_costs, filterpy_update_costs

    costs = {**ekf_step_costs(20), **filterpy_update_costs(20)}
    assert set(costs) == {
        "ekf_predict_us",
        "ekf_update_depth_us",
        "ekf_update_relative_pose_us",
        "ekf_kalman_update_relative_pose_us",
        "filterpy_update_depth_us",
        "filterpy_update_relative_pose_us",
    }
    assert all(math.isfinite(v) and v > 0 for v in costs.values())


def test_the_thrust_gains_are_learnt_from_relative_poses_and_hold_the_velocity() -> None:
    # The true vehicle gives 15 % less surge thrust than its description says. Driven
    # straight at a constant demand with a scan-matching-like relative pose every 6 s,
    # the filter's KU settles near the true -0.15 and its speed on the truth's; with KU
    # pinned to zero (no prior) the speed stays the nominal model's, 8 % too high.
    from navigation.models import KU, KV, propagate

    nominal = NominalDynamics()
    true_params = MotionParams.from_vehicle(
        nominal.model_copy(update={"max_thrust": (34.0, 12.0, 12.0, 4.0)})
    )
    demand = ThrusterCommand(0, 0.45, 0.0, 0.0, 0.0)
    dt = 0.01
    truth = [np.zeros(N_STATE)]
    for _ in range(12_000):  # 120 s
        truth.append(propagate(truth[-1], MotionInputs(0, 0, 0, surge=0.45), dt, true_params)[0])
    rng = np.random.default_rng(3)

    def run(gain_sigma: float | None, command: ThrusterCommand = demand) -> NavigationFilter:
        config = FilterConfig(
            thruster_model=True,
            initial=InitialUncertainty(thrust_gain=gain_sigma, velocity_mps=0.01),
        )
        f = NavigationFilter(config, x0=np.zeros(N_STATE), stamp_ns=0)
        f.set_command(command)
        last: tuple[int, int] | None = None
        for k in range(1, 12_001):
            f.predict_imu(imu(k * 10 * MS))
            if k % 600 == 0:
                c = f.clone_pose()
                if last is not None:
                    a, ka = last
                    z = relative_pose(truth[ka][[X, Y, YAW]], truth[k][[X, Y, YAW]])
                    z[:2] += rng.normal(0.0, 0.01, 2)
                    f.update_relative_pose(a, c, z, np.diag([1e-4, 1e-4, 1e-6]))
                    f.drop_clone(a)
                last = (c, k)
        return f

    # the prior: the description's thrust and drag tolerances (10 % and 30 %)
    p0 = FilterConfig(thruster_model=True).initial_covariance()
    assert p0[KU, KU] == pytest.approx(0.1**2 + 0.3**2)
    learnt, pinned = run(None), run(0.0)
    true_u = float(truth[-1][U])
    assert learnt.x[KU] == pytest.approx(-0.15, abs=0.03)
    assert learnt.x[U] == pytest.approx(true_u, rel=0.01)
    assert pinned.x[KU] == 0.0
    assert pinned.x[U] > 1.05 * true_u

    # A sway demand of 3 % inside the ESC's dead band: the vehicle does not crab, the
    # nominal model says 1.7 cm/s; KV learns that the sway gives less than it says.
    crab = ThrusterCommand(0, 0.45, 0.03, 0.0, 0.0)
    learnt, pinned = run(None, crab), run(0.0, crab)
    assert learnt.x[KV] < -0.25  # on its way from the nominal 0 (the prior holds it)
    assert abs(learnt.x[V]) < 0.004 < 0.012 < pinned.x[V]
    assert abs(learnt.x[Y]) < 0.1 * abs(pinned.x[Y])

"""The state the pieces of the filter share: filterpy's container and the attributes.

:class:`_StateContainer` is filterpy's ``ExtendedKalmanFilter`` holding x and P, with
the nonlinear prediction installed. :class:`_FilterState` is the common base of the
pieces of :class:`~navigation.ekf.filter.NavigationFilter` (:mod:`navigation.ekf.history`,
:mod:`navigation.ekf.predict`, :mod:`navigation.ekf.update`,
:mod:`navigation.ekf.cloning`): it declares the attributes the filter's constructor
sets and the methods one piece calls on another, so that each piece type-checks on
its own. It defines nothing at run time; every method lives in the piece that holds
it, and ``NavigationFilter`` combines them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numpy.typing import NDArray

from navigation.models import POSE_INDICES, MotionParams, ProcessNoise

if TYPE_CHECKING:
    from navigation.ekf.config import FilterConfig
    from navigation.ekf.history import _Depth, _Event
    from navigation.ekf.results import Outcome

FloatArray = NDArray[np.float64]

_POSE = list(POSE_INDICES)


def _given(_x: object, value: FloatArray) -> FloatArray:
    """filterpy's HJacobian / Hx callback: the value computed beforehand."""
    return value


class _StateContainer(ExtendedKalmanFilter):  # type: ignore[misc]
    """filterpy's EKF with the nonlinear prediction installed by ``predict_x``.

    ``predict(u=x_next)`` sets x to the model's prediction and P to F P F' + Q with
    the F and Q set just before.
    """

    def predict_x(self, u: Any = 0) -> None:
        self.x = u


def _container(x: FloatArray, P: FloatArray) -> _StateContainer:
    kf = _StateContainer(dim_x=x.shape[0], dim_z=1)
    kf.x = x
    kf.P = P
    return kf


class _FilterState:
    """The attributes of :class:`~navigation.ekf.filter.NavigationFilter` (set by its
    constructor) and the methods its pieces call on one another, declared."""

    config: FilterConfig
    _params: MotionParams
    _noise: ProcessNoise
    _gate_depth: float | None
    _gate_rel: float | None
    _gate_fix: float | None
    _depth_R: FloatArray  # noqa: N815 - the textbook symbol
    _history_ns: int
    _max_step_s: float
    _kf: _StateContainer
    _t: int | None
    # pose clones and anchors, in state order, and the state columns of each
    _clones: tuple[tuple[int, int], ...]
    _columns: dict[int, list[int]]
    _anchor_ids: set[int]
    _tilt: tuple[float, float]
    _last_gyro: tuple[float, float, float] | None
    _gyro_jump: tuple[float, float, float] | None  # a rejected jump the next sample may confirm
    _command: tuple[float, float, float]
    _events: list[_Event]
    _pending: list[_Depth]
    _seq: int
    _next_clone_id: int
    _counts: dict[str, dict[Outcome, int]]
    _numerical_faults: int
    _eye: dict[int, FloatArray]
    _depth_H: FloatArray  # noqa: N815 - the textbook symbol
    _q_cache: tuple[float, int, FloatArray] | None

    if TYPE_CHECKING:
        # held by navigation.ekf.filter (what each event does)
        def _apply(self, event: _Event, index: int) -> None: ...

        # held by navigation.ekf.cloning
        def _pose_columns(self, clone_id: int | None) -> list[int] | None: ...

        def _set_clones(self, clones: tuple[tuple[int, int], ...]) -> None: ...

"""The measurement updates of the navigation filter: validation, gates, the update.

Relative poses between clones (:meth:`_Updates.update_relative_pose`) and absolute
pose fixes (:meth:`_Updates.update_pose`, optionally against an anchor) are checked
(finite ``z``, a positive-definite ``R``) and applied; each measurement is gated on
its squared Mahalanobis distance and applied by the Joseph-form update reduced to the
columns it touches (:meth:`_Updates._kalman_update`). The depth update is here too;
depth readings enter through :meth:`~navigation.ekf.filter.NavigationFilter.update_depth`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from minefish.vehicle.geometry import wrap_angle
from navigation.ekf.history import _EventLog, _PoseFix, _RelPose
from navigation.ekf.results import Outcome
from navigation.ekf.state import _POSE, FloatArray
from navigation.errors import NavigationError, NavigationInputError
from navigation.models import N_STATE, YAW, Z, relative_pose_linearised

_DEPTH_COLS = [Z]  # the only column of the state a depth reading depends on
_EYE3 = np.eye(3)
_FIX_ANCHOR_H = np.hstack([_EYE3, _EYE3])  # a fix against an anchor: the pose plus it


def _finite_triple(z: FloatArray) -> tuple[float, float, float] | None:
    """A (3,) or (3, 1) vector as three floats, or None when one is not finite."""
    a, b, c = z.reshape(-1).tolist()
    if math.isfinite(a) and math.isfinite(b) and math.isfinite(c):
        return (a, b, c)
    return None


def _covariance3(R: FloatArray, *, symmetric: bool) -> FloatArray | None:
    """``R`` symmetrised if it is a finite positive-definite 3x3 covariance, else None.

    With ``symmetric`` it must already be symmetric to 1e-9 of its largest entry
    (otherwise the lower triangle is what counts). Positive definiteness is checked by
    a Cholesky factorisation, in plain floats.
    """
    (a, b, c), (d, e, f), (g, h, i) = R.tolist()
    exact = b == d and c == g and f == h
    if not exact:
        if not math.isfinite(a + b + c + d + e + f + g + h + i):
            return None
        if symmetric and max(abs(b - d), abs(c - g), abs(f - h)) > 1e-9 * max(
            abs(a), abs(b), abs(c), abs(d), abs(e), abs(f), abs(g), abs(h), abs(i)
        ):
            return None
        b = d = 0.5 * (b + d)
        c = g = 0.5 * (c + g)
        f = h = 0.5 * (f + h)
    # positive definite (Sylvester: the leading minors; NaN and infinity fail)
    minor2 = a * e - b * b
    det = a * (e * i - f * f) - b * (b * i - f * c) + c * (b * f - e * c)
    if not (0.0 < a < math.inf and 0.0 < minor2 < math.inf and 0.0 < det < math.inf):
        return None
    if not math.isfinite(i):
        return None
    return R.copy() if exact else np.array([[a, b, c], [d, e, f], [g, h, i]])


def _whitening3(S: list[list[float]]) -> tuple[float, float, float, float, float, float] | None:
    """``W = L^-1`` for the Cholesky factor ``S = L L'`` of a symmetric 3x3 matrix, as its
    lower triangle row by row (w00, w10, w11, w20, w21, w22); None when ``S`` is not
    positive definite. Plain floats: numpy's per-call overhead is most of the cost at
    this size. ``W`` whitens: ``W y`` has unit covariance when ``y``'s is ``S``, so
    ``|W y|^2`` is ``y' S^-1 y``. Only the lower triangle of ``S`` is read.
    """
    (a, _, _), (b, e, _), (c, f, i) = S
    if not 0.0 < a < math.inf:
        return None
    l00 = math.sqrt(a)
    l10, l20 = b / l00, c / l00
    d11 = e - l10 * l10
    if not 0.0 < d11 < math.inf:
        return None
    l11 = math.sqrt(d11)
    l21 = (f - l20 * l10) / l11
    d22 = i - l20 * l20 - l21 * l21
    if not 0.0 < d22 < math.inf:
        return None
    m00, m11, m22 = 1.0 / l00, 1.0 / l11, 1.0 / math.sqrt(d22)
    m10 = -l10 * m00 * m11
    m21 = -l21 * m11 * m22
    m20 = -(l20 * m00 + l21 * m10) * m22
    return (m00, m10, m11, m20, m21, m22)


class _Updates(_EventLog):
    """The measurement updates of :class:`~navigation.ekf.filter.NavigationFilter`."""

    # -- measurements ------------------------------------------------------------------

    def update_relative_pose(
        self, clone_a: int, clone_b: int | None, z: ArrayLike, R: ArrayLike
    ) -> Outcome:
        """Apply a relative pose between two cloned poses (or a clone and the current one).

        ``z`` = (dx, dy, dyaw): pose b in the frame of pose a (see
        :func:`navigation.models.relative_pose`), ``R`` its 3x3 covariance. ``clone_b``
        ``None`` means the current pose. The update is applied now: the clones are
        static states, so nothing is gained by applying it earlier.

        Why cloning is consistent. Scan matching measures the motion between the two
        reference times only. Both poses carry the drift accumulated up to time a,
        and the current state is correlated with both. Applying the measurement as an
        absolute fix, ``pose_b = pose_a_estimate (+) z`` with covariance ``R``, ignores
        pose a's own uncertainty and its correlation with pose b: the filter would
        claim to know pose b to within ``R`` although nothing has observed the drift up
        to a; consecutive fixes would reuse the same information again and again, and
        the covariance ends up far below the real error (the NEES grows).
        With pose a kept in the state together with its cross-covariances, the
        measurement is an ordinary EKF update of the joint Gaussian: the innovation
        covariance ``Ja Paa Ja' + Jb Pbb Jb' + Ja Pab Jb' + Jb Pba Ja' + R`` only
        contains the uncertainty of the motion between a and b, and the correction
        reaches the velocity, the bias and the current pose through the correlations.
        For a linear model this is exactly the batch (least-squares) solution over the
        states at both times.
        """
        if not self._events:
            raise NavigationInputError("the filter has not started (no IMU sample yet)")
        zz = np.asarray(z, dtype=np.float64)
        RR = np.asarray(R, dtype=np.float64)
        if zz.shape not in ((3,), (3, 1)):
            raise NavigationInputError("z must be (3,) or (3, 1)", field="z", value=zz.shape)
        if RR.shape != (3, 3):
            raise NavigationInputError("R must be 3x3", field="R", value=RR.shape)
        for clone in (clone_a, clone_b):
            if clone is not None and self._pose_columns(clone) is None:
                raise NavigationInputError("no such clone", field="clone", value=clone)
        if clone_a == clone_b:
            raise NavigationInputError("a relative pose needs two different poses")
        z3 = _finite_triple(zz)
        R3 = _covariance3(RR, symmetric=True)
        if z3 is None or R3 is None:
            return self._count("relative_pose", Outcome.REJECTED_INVALID)
        event = _RelPose((self._events[-1].key[0], 1, self._next_seq()), clone_a, clone_b, z3, R3)
        self._append(event)
        assert event.outcome is not None
        return event.outcome

    def update_pose(self, z: ArrayLike, R: ArrayLike, anchor: int | None = None) -> Outcome:
        """Apply an absolute planar pose fix ``z`` = (x, y, yaw) with covariance ``R``, now.

        This is how a recognised place corrects the estimate: the place's stored pose
        composed with the measured offset to it. ``R`` must carry the stored pose's
        own uncertainty as well as the offset's (the filter keeps no cross-covariance
        with poses it no longer holds, so an ``R`` of the offset alone would claim the
        place is known exactly). Gated like every other update (``gates.pose_fix``).

        With ``anchor`` (:meth:`add_anchor`) the stored pose's error is that anchor's
        state instead: ``z`` measures the pose plus the anchor, and ``R`` is the
        offset's alone.
        """
        if not self._events:
            raise NavigationInputError("the filter has not started (no IMU sample yet)")
        zz = np.asarray(z, dtype=np.float64)
        RR = np.asarray(R, dtype=np.float64)
        if zz.shape not in ((3,), (3, 1)):
            raise NavigationInputError("z must be (3,) or (3, 1)", field="z", value=zz.shape)
        if RR.shape != (3, 3):
            raise NavigationInputError("R must be 3x3", field="R", value=RR.shape)
        if anchor is not None and (
            anchor not in self._anchor_ids or self._pose_columns(anchor) is None
        ):
            raise NavigationInputError("no such anchor", field="anchor", value=anchor)
        z3 = _finite_triple(zz)
        R3 = _covariance3(RR, symmetric=False)
        if z3 is None or R3 is None:
            return self._count("pose_fix", Outcome.REJECTED_INVALID)
        event = _PoseFix((self._events[-1].key[0], 1, self._next_seq()), z3, R3, anchor)
        self._append(event)
        assert event.outcome is not None
        return event.outcome

    # -- updates -----------------------------------------------------------------------

    def _kalman_update(
        self,
        y: Sequence[float],
        H: FloatArray,
        R: FloatArray,
        threshold: float | None,
        cols: list[int],
    ) -> Outcome:
        """Gate, then update with the innovation ``y`` (m floats, angles wrapped).

        ``H`` holds the measurement Jacobian's columns ``cols`` (m, len(cols)); the
        others are zero (a relative pose touches 6 of the state's columns, a depth 1).
        With the optimal gain ``K = P H' S^-1`` the Joseph form
        ``(I - KH) P (I - KH)' + K R K'`` equals ``P - K S K'`` exactly: with
        ``S = L L'`` that is ``P - G G'``, ``G = P H' L^-T``, a product of rank m formed
        from the touched columns alone; it is symmetrised, and the test suite checks it
        against the dense textbook form. ``S`` (1x1 or 3x3) is factored in plain
        floats: at these sizes an update is the overhead of its numpy calls, not
        arithmetic, so there are few of them.
        """
        kf = self._kf
        m = len(y)
        P_old: FloatArray = kf.P
        if H.shape[0] != m:
            raise NavigationError(f"update shapes y {m}, H {H.shape}")
        if m == 1 and len(cols) == 1:  # one column: P H' is a column of P, scaled
            c = cols[0]
            h = float(H[0, 0])
            s = h * h * float(P_old[c, c]) + float(R[0, 0])
            if not 0.0 < s < math.inf:
                self._numerical_faults += 1
                return Outcome.REJECTED_INVALID
            root = math.sqrt(s)
            u0 = y[0] / root
            if threshold is not None and not u0 * u0 <= threshold:  # NaN fails too
                return Outcome.REJECTED_GATE
            G = P_old[:, c : c + 1] * (h / root)
            if not math.isfinite(float(G.sum()) * u0):
                self._numerical_faults += 1
                return Outcome.REJECTED_INVALID
            x_new: FloatArray = kf.x + G * u0
        else:
            if m != 3:
                raise NavigationError(f"no update for {m} rows")
            PHt = P_old.take(cols, axis=1).dot(H.T)  # (take: a third of fancy indexing's cost)
            S = (H.dot(PHt.take(cols, axis=0)) + R).tolist()
            W = _whitening3(S)  # S = L L', W = L^-1 (lower triangle, row by row)
            if W is None:
                self._numerical_faults += 1
                return Outcome.REJECTED_INVALID
            w00, w10, w11, w20, w21, w22 = W
            y0, y1, y2 = y
            u0 = w00 * y0  # u = W y: the whitened innovation, |u|^2 = y' S^-1 y
            u1 = w10 * y0 + w11 * y1
            u2 = w20 * y0 + w21 * y1 + w22 * y2
            if threshold is not None and not u0 * u0 + u1 * u1 + u2 * u2 <= threshold:
                return Outcome.REJECTED_GATE  # (NaN fails too)
            # K = P H' S^-1 = G W with G = P H' W', so K y = G u and K S K' = G G'. The
            # rows of [G | K y]' in one product: [W | W' u]' (P H')'.
            v0 = w00 * u0 + w10 * u1 + w20 * u2  # W' u = S^-1 y
            v1 = w11 * u1 + w21 * u2
            v2 = w22 * u2
            if not math.isfinite(v0 + v1 + v2):
                self._numerical_faults += 1
                return Outcome.REJECTED_INVALID
            WV = np.array([[w00, 0.0, 0.0], [w10, w11, 0.0], [w20, w21, w22], [v0, v1, v2]])
            GKt = WV.dot(PHt.T)
            G = GKt[:3].T
            x_new = kf.x + GKt[3].reshape(-1, 1)
        # finite: x and P were, and G G' <= P (the posterior is positive semi-definite)
        P_new = P_old - G.dot(G.T)
        P_sym = P_new + P_new.T
        P_sym *= 0.5
        flat = x_new.reshape(-1)
        v = float(flat[YAW])
        if not -math.pi <= v < math.pi:
            flat[YAW] = wrap_angle(v)
        if flat.shape[0] > N_STATE:  # the clones' yaws
            for j, v in enumerate(flat[N_STATE + 2 :: 3].tolist()):
                if not -math.pi <= v < math.pi:
                    flat[N_STATE + 2 + 3 * j] = wrap_angle(v)
        # the state stays in filterpy's container
        kf.x = x_new
        kf.P = P_sym
        return Outcome.ACCEPTED

    def _update_depth(self, depth_m: float) -> Outcome:
        x: FloatArray = self._kf.x
        y = (depth_m + float(x[Z, 0]),)  # h(x) = -z
        return self._kalman_update(y, self._depth_H, self._depth_R, self._gate_depth, _DEPTH_COLS)

    def _update_relative(self, event: _RelPose) -> Outcome:
        ia = self._pose_columns(event.clone_a)
        ib = _POSE if event.clone_b is None else self._pose_columns(event.clone_b)
        if ia is None or ib is None:
            return Outcome.REJECTED_INVALID
        flat: FloatArray = self._kf.x.reshape(-1)
        pa = (float(flat[ia[0]]), float(flat[ia[1]]), float(flat[ia[2]]))
        pb = (float(flat[ib[0]]), float(flat[ib[1]]), float(flat[ib[2]]))
        h, J = relative_pose_linearised(pa, pb)  # J: the columns of pose a, then pose b
        z = event.z
        y = (z[0] - h[0], z[1] - h[1], wrap_angle(z[2] - h[2]))
        return self._kalman_update(y, np.array(J), event.R, self._gate_rel, ia + ib)

    def _update_fix(self, event: _PoseFix) -> Outcome:
        flat: FloatArray = self._kf.x.reshape(-1)
        z = event.z
        y = (
            z[0] - float(flat[_POSE[0]]),
            z[1] - float(flat[_POSE[1]]),
            wrap_angle(z[2] - float(flat[_POSE[2]])),
        )
        if event.anchor is None:
            return self._kalman_update(y, _EYE3, event.R, self._gate_fix, _POSE)
        ic = self._pose_columns(event.anchor)
        if ic is None:
            return Outcome.REJECTED_INVALID
        # h(x) = pose + anchor error
        y = (
            y[0] - float(flat[ic[0]]),
            y[1] - float(flat[ic[1]]),
            wrap_angle(y[2] - float(flat[ic[2]])),
        )
        return self._kalman_update(y, _FIX_ANCHOR_H, event.R, self._gate_fix, _POSE + ic)

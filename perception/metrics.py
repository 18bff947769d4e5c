"""Distances between slide images (paper eq. 4-7), vectorised, with plain references.

Descriptors are uint8 vectors (flattened bins). Each metric has

* :func:`reference_distance` - one pair, written straight from the equation; the
  slow, obviously-correct version every fast path is tested against;
* :func:`prepare` - per-descriptor features computed once (a library keeps them);
* :func:`distances` - many-against-many between two prepared sets (one-against-many
  is the one-row case), as matrix products where the algebra allows.

The metrics:

``sad``          sum |a - b|                              (eq. 4; a compiled kernel)
``ssd``          sum (a - b)^2 = |a|^2 + |b|^2 - 2 a.b    (eq. 5; exact in float64)
``correlation``  1 - r(a, b), r the correlation coefficient (eq. 6); 1 when either
                 descriptor has zero variance (no information to correlate)
``kl``           symmetric Kullback-Leibler divergence (eq. 7) between the
                 descriptors read as distributions: ``p = (a + eps) / sum(a + eps)``
                 with ``eps = KL_EPSILON = 0.5`` (half of one 8-bit count) so empty
                 bins have a finite logarithm; then
                 ``KL = sum (p - q)(ln p - ln q) = H(p) + H(q) - p.ln q - q.ln p``
                 with ``H(p) = sum p ln p``, one matrix product.

All distances are >= 0, zero for identical descriptors, and symmetric.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from perception.errors import PerceptionInputError

MetricName = Literal["sad", "ssd", "correlation", "kl"]
METRICS: tuple[MetricName, ...] = ("sad", "ssd", "correlation", "kl")
KL_EPSILON = 0.5

FloatArray = NDArray[np.float64]
U8Array = NDArray[np.uint8]


def check_metric(name: str) -> MetricName:
    """Validate a metric name given by a user."""
    if name not in METRICS:
        raise PerceptionInputError(
            f"unknown metric; choose one of {', '.join(METRICS)}", field="metric", value=name
        )
    return name


def as_descriptors(values: ArrayLike, name: str = "descriptors") -> U8Array:
    """A 2-D C-contiguous uint8 array of descriptors, one per row."""
    arr = np.asarray(values)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2:
        raise PerceptionInputError("expected one descriptor per row", field=name, value=arr.shape)
    if arr.dtype != np.uint8:
        if not np.issubdtype(arr.dtype, np.number) or not np.all(np.isfinite(arr)):
            raise PerceptionInputError("descriptors must be finite numbers", field=name)
        if arr.size and (arr.min() < 0 or arr.max() > 255 or np.any(arr != np.rint(arr))):
            raise PerceptionInputError("descriptor values must be integers 0..255", field=name)
        arr = arr.astype(np.uint8)
    return np.ascontiguousarray(arr)


# --- reference implementations: one pair, straight from the equations --------------


def reference_distance(metric: MetricName, a: ArrayLike, b: ArrayLike) -> float:
    """Distance between two descriptors, computed directly from the paper's equations."""
    x = np.asarray(a, dtype=np.float64).reshape(-1)
    y = np.asarray(b, dtype=np.float64).reshape(-1)
    if x.shape != y.shape:
        raise PerceptionInputError("descriptors differ in length", value=(x.size, y.size))
    if metric == "sad":
        return float(np.sum(np.abs(x - y)))
    if metric == "ssd":
        return float(np.sum((x - y) ** 2))
    if metric == "correlation":
        xm = x - x.mean()
        ym = y - y.mean()
        denom = np.sqrt(np.sum(xm**2) * np.sum(ym**2))
        if denom == 0.0:
            return 1.0
        return float(1.0 - np.sum(xm * ym) / denom)
    if metric == "kl":
        p = (x + KL_EPSILON) / np.sum(x + KL_EPSILON)
        q = (y + KL_EPSILON) / np.sum(y + KL_EPSILON)
        return float(np.sum((p - q) * np.log(p / q)))
    raise PerceptionInputError("unknown metric", field="metric", value=metric)


# --- prepared features ---------------------------------------------------------------


@dataclass(frozen=True)
class Prepared:
    """Per-descriptor features of one metric for a set of descriptors (one row each).

    ``left`` multiplies ``right.T`` of the other set; ``bias`` is added per row.
    For SAD, ``left`` is the raw uint8 matrix and the other fields are empty.
    """

    metric: MetricName
    left: NDArray[Any]
    right: NDArray[Any]
    bias: FloatArray

    def __len__(self) -> int:
        return int(self.left.shape[0])

    def take(self, rows: NDArray[np.intp]) -> Prepared:
        """The features of a subset of rows."""
        return Prepared(
            self.metric,
            self.left[rows],
            self.right[rows] if self.right.size else self.right,
            self.bias[rows] if self.bias.size else self.bias,
        )


_EMPTY = np.empty((0,), dtype=np.float64)


def prepare(metric: MetricName, descriptors: ArrayLike) -> Prepared:
    """Compute a metric's per-descriptor features once."""
    d = as_descriptors(descriptors)
    if metric == "sad":
        return Prepared(metric, d, _EMPTY, _EMPTY)
    x = d.astype(np.float64)
    if metric == "ssd":
        sq = np.einsum("ij,ij->i", x, x)
        return Prepared(metric, x, x, sq)
    if metric == "correlation":
        xm = x - x.mean(axis=1, keepdims=True)
        norm = np.sqrt(np.einsum("ij,ij->i", xm, xm))
        safe = np.where(norm > 0.0, norm, 1.0)
        z = xm / safe[:, None]
        # Zero-variance rows become zero vectors: r = 0, distance 1, as in the reference.
        return Prepared(metric, z, z, _EMPTY)
    if metric == "kl":
        shifted = x + KL_EPSILON
        p = shifted / shifted.sum(axis=1, keepdims=True)
        logp = np.log(p)
        entropy_term = np.einsum("ij,ij->i", p, logp)
        # [p, ln p] . [ln q, q] = p.ln q + ln p.q
        return Prepared(
            metric,
            np.ascontiguousarray(np.hstack([p, logp])),
            np.ascontiguousarray(np.hstack([logp, p])),
            entropy_term,
        )
    raise PerceptionInputError("unknown metric", field="metric", value=metric)


def distances(query: Prepared, reference: Prepared) -> FloatArray:
    """Distance matrix, shape (len(query), len(reference)), float64."""
    if query.metric != reference.metric:
        raise PerceptionInputError(
            "prepared sets use different metrics", value=(query.metric, reference.metric)
        )
    if query.left.shape[1] != reference.left.shape[1]:
        raise PerceptionInputError(
            "descriptors differ in length", value=(query.left.shape[1], reference.left.shape[1])
        )
    metric = query.metric
    if len(query) == 0 or len(reference) == 0:
        return np.zeros((len(query), len(reference)))
    if metric == "sad":
        from perception._kernels import sad_matrix

        out: FloatArray = sad_matrix(query.left, reference.left).astype(np.float64)
        return np.asarray(out, dtype=np.float64)
    if metric == "ssd":
        out = query.bias[:, None] + reference.bias[None, :] - 2.0 * (query.left @ reference.left.T)
        np.maximum(out, 0.0, out=out)
        return np.asarray(out, dtype=np.float64)
    if metric == "correlation":
        out = 1.0 - query.left @ reference.right.T
        np.clip(out, 0.0, 2.0, out=out)
        return np.asarray(out, dtype=np.float64)
    # KL: query.left = [p, ln p] against reference.right = [ln q, q] gives p.ln q + ln p.q.
    out = query.bias[:, None] + reference.bias[None, :] - query.left @ reference.right.T
    np.maximum(out, 0.0, out=out)
    return np.asarray(out, dtype=np.float64)


def pairwise(metric: MetricName, queries: ArrayLike, references: ArrayLike) -> FloatArray:
    """Many-against-many distances between raw uint8 descriptors."""
    return distances(prepare(metric, queries), prepare(metric, references))


def one_to_many(metric: MetricName, query: ArrayLike, references: ArrayLike) -> FloatArray:
    """Distances from one descriptor to each of many."""
    q = as_descriptors(query, "query")
    if q.shape[0] != 1:
        raise PerceptionInputError("expected a single query descriptor", value=q.shape)
    row: FloatArray = pairwise(metric, q, references)[0]
    return row

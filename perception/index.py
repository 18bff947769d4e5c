"""Nearest slide images among 10^5-10^6 references under the symmetric KL divergence.

The exhaustive search (:func:`exhaustive_kl_topk`) compares a query with every
reference by the matrix-product form of :mod:`perception.metrics`. :class:`KLIndex`
answers the same question much faster by ruling most references out with a cheap
lower bound first.

The bound. With ``p = (a + eps) / sum(a + eps)`` the smoothed histogram of
:mod:`perception.metrics` (``eps = KL_EPSILON``), write ``x = sqrt(p)`` and
``y = sqrt(q)`` bin by bin. For one bin, ``(p - q)(ln p - ln q) =
2 (x - y)^2 (x + y) (ln x - ln y) / (x - y)``, and the logarithmic mean of ``x`` and
``y`` never exceeds their arithmetic mean, so ``(ln x - ln y) / (x - y) >=
2 / (x + y)``. Summed over the bins::

    KL_sym(p, q) >= 4 |sqrt(p) - sqrt(q)|^2

(twice the often-quoted ``2 |.|^2``, and tight to first order for close pairs). The
square-root embedding is then compressed: ``z = P (x - mu)`` with ``P`` the ``dim``
leading principal directions (orthonormal rows) of a seeded sample, and ``r`` the
length of what ``P`` leaves out. ``x - y`` splits into the orthogonal parts
``P^T (z_x - z_y)`` and the difference of the residuals, whose length is at least
``|r_x - r_y|``, so::

    KL_sym(p, q) >= 4 (|z_x - z_y|^2 + (r_x - r_y)^2)

``z`` and ``r`` are stored as float32; the bound used for pruning subtracts
:data:`BOUND_SLACK` (far above float32 rounding of values of size <= 2) from both
lengths first, so it stays a true lower bound of the value computed here.

The index. The compressed embeddings are grouped by an IVF coarse quantiser
(seeded k-means on a sample, about ``list_factor * sqrt(N)`` lists). A query scans
the ``nprobe`` lists whose centroids are nearest (and further lists, nearest first,
until at least ``candidates`` references have passed the depth gate), keeps the
``candidates`` smallest bounds and computes their exact KL from the stored uint8
bins, in increasing order of the bound and only until the bound exceeds the current
k-th exact distance (the rest cannot enter), and returns the best ``k``.

With ``exact=True`` every list is visited in increasing order of a list-level bound
(centroid distance minus the list's radius, and the list's residual range) and the
search stops only when that bound exceeds the current k-th exact distance; inside a
list, references whose own bound exceeds it are skipped. That answer is the
exhaustive one, indices and distances.

Exact distances here are computed one pair at a time in a fixed order (bins through a
256-entry table of ``ln(count + eps)``), so the value of a pair does not depend on
which batch it was computed in; they agree with :func:`perception.metrics.one_to_many`
to rounding (about 1e-15). Ties are broken by reference index everywhere. The
optional depth gate keeps references with ``|depth - query depth| <= gate``, as
:class:`perception.library.DescriptorLibrary` does.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from perception.errors import PerceptionInputError
from perception.metrics import KL_EPSILON, distances, prepare

FloatArray = NDArray[np.float64]
U8Array = NDArray[np.uint8]
IntpArray = NDArray[np.intp]

DEFAULT_DIM = 32
DEFAULT_LIST_FACTOR = 1.0
DEFAULT_NPROBE = 16
DEFAULT_CANDIDATES = 1024
DEFAULT_KMEANS_ITERATIONS = 12
DEFAULT_TRAIN_PER_LIST = 96
DEFAULT_MAX_TRAIN = 150_000
DEFAULT_PCA_SAMPLE = 60_000
DEFAULT_EXHAUSTIVE_CHUNK = 8192
BOUND_SLACK = 1e-6
BOUND_FACTOR = 4.0
# Candidates of the exhaustive search within this of the running k-th distance are
# kept for the final pairwise re-computation (matrix-product rounding is ~1e-12).
_EXHAUSTIVE_MARGIN = 1e-8
_BUILD_CHUNK = 32_768


# --- validation ----------------------------------------------------------------------


def _as_u8_rows(values: ArrayLike, name: str, width: int | None = None) -> U8Array:
    arr = np.asarray(values)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2:
        raise PerceptionInputError(
            "expected one descriptor per row (2-D)", field=name, value=arr.shape
        )
    if arr.dtype != np.uint8:
        raise PerceptionInputError("descriptors must be uint8 bins", field=name, value=arr.dtype)
    if arr.shape[1] == 0:
        raise PerceptionInputError("descriptors have no bins", field=name, value=arr.shape)
    if width is not None and arr.shape[1] != width:
        raise PerceptionInputError(
            f"expected {width} bins per descriptor", field=name, value=arr.shape
        )
    return np.ascontiguousarray(arr)


def _as_depths(values: ArrayLike | None, n: int, name: str) -> FloatArray | None:
    if values is None:
        return None
    arr = np.asarray(values)
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise PerceptionInputError("depths must be real numbers", field=name, value=arr.dtype)
    arr = arr.astype(np.float64)
    if arr.shape != (n,):
        raise PerceptionInputError(f"expected {n} depths", field=name, value=arr.shape)
    if not np.all(np.isfinite(arr)):
        raise PerceptionInputError("depths must be finite (no NaN)", field=name)
    return np.ascontiguousarray(arr)


def _check_gate(gate: float | None) -> float | None:
    if gate is None:
        return None
    if isinstance(gate, bool) or not isinstance(gate, int | float | np.floating | np.integer):
        raise PerceptionInputError("depth gate must be a number or None", field="depth_gate_m")
    g = float(gate)
    if math.isnan(g) or g <= 0:
        raise PerceptionInputError("depth gate must be positive", field="depth_gate_m", value=g)
    return None if math.isinf(g) else g


def _positive_int(value: object, name: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or int(value) < minimum:
        raise PerceptionInputError(f"must be an integer >= {minimum}", field=name, value=value)
    return int(value)


# --- embedding -----------------------------------------------------------------------


def kl_distributions(descriptors: U8Array) -> FloatArray:
    """The smoothed histograms ``(a + eps) / sum(a + eps)`` the symmetric KL compares."""
    shifted = descriptors.astype(np.float64) + KL_EPSILON
    out: FloatArray = shifted / shifted.sum(axis=1, keepdims=True)
    return out


def sqrt_embedding(descriptors: ArrayLike) -> FloatArray:
    """``sqrt(p)`` per descriptor: ``4 |e(a) - e(b)|^2 <= KL_sym(a, b)``."""
    d = _as_u8_rows(descriptors, "descriptors")
    out: FloatArray = np.sqrt(kl_distributions(d))
    return out


def _log_table() -> FloatArray:
    table: FloatArray = np.log(np.arange(256, dtype=np.float64) + KL_EPSILON)
    return table


# --- compiled kernels ----------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def _kl_params(row: Any, table: Any, eps: Any, p: Any, lp: Any) -> None:
    n = row.shape[0]
    s = 0
    for t in range(n):
        s += row[t]
    total = float(s) + n * eps
    ln_total = math.log(total)
    for t in range(n):
        p[t] = (row[t] + eps) / total
        lp[t] = table[row[t]] - ln_total


@numba.njit(cache=True, nogil=True)
def _kl_pair(qp: Any, qlp: Any, row: Any, table: Any, eps: Any) -> Any:
    n = row.shape[0]
    s = 0
    for t in range(n):
        s += row[t]
    total = float(s) + n * eps
    ln_total = math.log(total)
    acc = 0.0
    for t in range(n):
        pt = (row[t] + eps) / total
        acc += (qp[t] - pt) * (qlp[t] - (table[row[t]] - ln_total))
    return acc if acc > 0.0 else 0.0


@numba.njit(cache=True, nogil=True)
def _kl_rows(query: Any, bins: Any, rows: Any, table: Any, eps: Any, out: Any) -> None:
    n = query.shape[0]
    qp = np.empty(n)
    qlp = np.empty(n)
    _kl_params(query, table, eps, qp, qlp)
    for i in range(rows.shape[0]):
        out[i] = _kl_pair(qp, qlp, bins[rows[i]], table, eps)


@numba.njit(cache=True, nogil=True)
def _sq_dist(zq: Any, Z: Any, j: Any) -> Any:
    acc = 0.0
    for t in range(zq.shape[0]):
        d = zq[t] - Z[j, t]
        acc += d * d
    return acc


@numba.njit(cache=True, nogil=True)
def _take_smallest(values: Any, m: Any, c: Any) -> Any:
    """Positions of the ``c`` smallest of ``values[:m]``, ties in scan order."""
    if m <= c:
        return np.arange(m)
    thr = np.partition(values[:m].copy(), c - 1)[c - 1]
    out = np.empty(c, dtype=np.int64)
    n = 0
    for i in range(m):
        if values[i] < thr:
            out[n] = i
            n += 1
    for i in range(m):
        if n >= c:
            break
        if values[i] == thr:
            out[n] = i
            n += 1
    return out


@numba.njit(cache=True, nogil=True)
def _safe_bound(zq: Any, rq: Any, Z: Any, R: Any, j: Any, slack: Any, factor: Any) -> Any:
    """The pruning bound for stored row ``j``: lengths shortened by ``slack`` first."""
    a = math.sqrt(_sq_dist(zq, Z, j)) - slack
    a = a if a > 0.0 else 0.0
    b = abs(rq - R[j]) - slack
    b = b if b > 0.0 else 0.0
    return factor * (a * a + b * b)


@numba.njit(cache=True, nogil=True)
def _insert(top_d: Any, top_i: Any, count: Any, d: Any, ref: Any) -> Any:
    """Put (d, ref) into the ascending top list if it belongs there; the new count."""
    k = top_d.shape[0]
    if count == k and (d > top_d[k - 1] or (d == top_d[k - 1] and ref > top_i[k - 1])):
        return count
    slot = count if count < k else k - 1
    while slot > 0 and (top_d[slot - 1] > d or (top_d[slot - 1] == d and top_i[slot - 1] > ref)):
        top_d[slot] = top_d[slot - 1]
        top_i[slot] = top_i[slot - 1]
        slot -= 1
    top_d[slot] = d
    top_i[slot] = ref
    return count + 1 if count < k else count


@numba.njit(cache=True, nogil=True)
def _approx_one(
    query: Any,
    zq: Any,
    rq: Any,
    qdepth: Any,
    gate: Any,
    centroids: Any,
    offsets: Any,
    Z: Any,
    R: Any,
    ids: Any,
    depth: Any,
    bins: Any,
    table: Any,
    eps: Any,
    slack: Any,
    factor: Any,
    nprobe: Any,
    cands: Any,
    k: Any,
    out_ids: Any,
    out_d: Any,
) -> Any:
    n_lists = centroids.shape[0]
    cd = np.empty(n_lists)
    for lst in range(n_lists):
        acc = 0.0
        for t in range(zq.shape[0]):
            d = zq[t] - centroids[lst, t]
            acc += d * d
        cd[lst] = acc
    order = np.argsort(cd, kind="mergesort")
    probe = min(nprobe, n_lists)
    total = 0
    for i in range(probe):
        lst = order[i]
        total += offsets[lst + 1] - offsets[lst]
    bounds = np.empty(max(total, cands, 1))
    pos = np.empty(bounds.shape[0], dtype=np.int64)
    m = 0
    gated = gate > 0.0
    for i in range(n_lists):
        # At least nprobe lists, and on until cands references passed the gate.
        if i >= probe and m >= cands:
            break
        lst = order[i]
        size = offsets[lst + 1] - offsets[lst]
        if m + size > bounds.shape[0]:
            grown = max(2 * bounds.shape[0], m + size)
            nb = np.empty(grown)
            npos = np.empty(grown, dtype=np.int64)
            nb[:m] = bounds[:m]
            npos[:m] = pos[:m]
            bounds = nb
            pos = npos
        for j in range(offsets[lst], offsets[lst + 1]):
            if gated and abs(depth[j] - qdepth) > gate:
                continue
            dr = rq - R[j]
            bounds[m] = _sq_dist(zq, Z, j) + dr * dr
            pos[m] = j
            m += 1
    if m == 0:
        return 0, 0, 0
    picked = _take_smallest(bounds, m, cands)
    c = picked.shape[0]
    # Re-rank in increasing order of the safe bound; stop once it passes the k-th
    # exact distance (what remains cannot enter: the answer is that of all c).
    safe = np.empty(c)
    for i in range(c):
        safe[i] = _safe_bound(zq, rq, Z, R, pos[picked[i]], slack, factor)
    order_c = np.argsort(safe, kind="mergesort")
    n = query.shape[0]
    qp = np.empty(n)
    qlp = np.empty(n)
    _kl_params(query, table, eps, qp, qlp)
    top_d = np.full(k, np.inf)
    top_i = np.full(k, -1, dtype=np.int64)
    count = 0
    computed = 0
    for oi in range(c):
        i = order_c[oi]
        if count == k and safe[i] > top_d[k - 1]:
            break
        ref = ids[pos[picked[i]]]
        d = _kl_pair(qp, qlp, bins[ref], table, eps)
        computed += 1
        count = _insert(top_d, top_i, count, d, ref)
    for i in range(count):
        out_ids[i] = top_i[i]
        out_d[i] = top_d[i]
    return count, m, computed


@numba.njit(cache=True, nogil=True)
def _exact_one(
    query: Any,
    zq: Any,
    rq: Any,
    qdepth: Any,
    gate: Any,
    centroids: Any,
    radius: Any,
    rmin: Any,
    rmax: Any,
    offsets: Any,
    Z: Any,
    R: Any,
    ids: Any,
    depth: Any,
    bins: Any,
    table: Any,
    eps: Any,
    slack: Any,
    factor: Any,
    k: Any,
    out_ids: Any,
    out_d: Any,
) -> Any:
    n_lists = centroids.shape[0]
    lb = np.empty(n_lists)
    for lst in range(n_lists):
        acc = 0.0
        for t in range(zq.shape[0]):
            d = zq[t] - centroids[lst, t]
            acc += d * d
        a = math.sqrt(acc) - radius[lst] - slack
        a = a if a > 0.0 else 0.0
        b = max(rmin[lst] - rq, rq - rmax[lst]) - slack
        b = b if b > 0.0 else 0.0
        lb[lst] = factor * (a * a + b * b)
    order = np.argsort(lb, kind="mergesort")
    n = query.shape[0]
    qp = np.empty(n)
    qlp = np.empty(n)
    _kl_params(query, table, eps, qp, qlp)
    top_d = np.full(k, np.inf)
    top_i = np.full(k, -1, dtype=np.int64)
    count = 0
    scanned = 0
    computed = 0
    gated = gate > 0.0
    for oi in range(n_lists):
        lst = order[oi]
        if count == k and lb[lst] > top_d[k - 1]:
            break
        for j in range(offsets[lst], offsets[lst + 1]):
            if gated and abs(depth[j] - qdepth) > gate:
                continue
            scanned += 1
            if count == k and _safe_bound(zq, rq, Z, R, j, slack, factor) > top_d[k - 1]:
                continue
            ref = ids[j]
            d = _kl_pair(qp, qlp, bins[ref], table, eps)
            computed += 1
            count = _insert(top_d, top_i, count, d, ref)
    for i in range(count):
        out_ids[i] = top_i[i]
        out_d[i] = top_d[i]
    return count, scanned, computed


@numba.njit(cache=True, parallel=True)
def _many(
    queries: Any,
    zqs: Any,
    rqs: Any,
    qdepths: Any,
    gate: Any,
    exact: Any,
    centroids: Any,
    radius: Any,
    rmin: Any,
    rmax: Any,
    offsets: Any,
    Z: Any,
    R: Any,
    ids: Any,
    depth: Any,
    bins: Any,
    table: Any,
    eps: Any,
    slack: Any,
    factor: Any,
    nprobe: Any,
    cands: Any,
    k: Any,
    out_ids: Any,
    out_d: Any,
    stats: Any,
) -> None:
    for qi in numba.prange(queries.shape[0]):
        if exact:
            f, s, c = _exact_one(
                queries[qi],
                zqs[qi],
                rqs[qi],
                qdepths[qi],
                gate,
                centroids,
                radius,
                rmin,
                rmax,
                offsets,
                Z,
                R,
                ids,
                depth,
                bins,
                table,
                eps,
                slack,
                factor,
                k,
                out_ids[qi],
                out_d[qi],
            )
        else:
            f, s, c = _approx_one(
                queries[qi],
                zqs[qi],
                rqs[qi],
                qdepths[qi],
                gate,
                centroids,
                offsets,
                Z,
                R,
                ids,
                depth,
                bins,
                table,
                eps,
                slack,
                factor,
                nprobe,
                cands,
                k,
                out_ids[qi],
                out_d[qi],
            )
        stats[qi, 0] = f
        stats[qi, 1] = s
        stats[qi, 2] = c


def kl_to_rows(
    query: ArrayLike, references: ArrayLike, rows: ArrayLike | None = None
) -> FloatArray:
    """Exact symmetric KL from one descriptor to some rows of ``references``.

    Computed pair by pair in a fixed order (the values :class:`KLIndex` and
    :func:`exhaustive_kl_topk` return); equal to :func:`perception.metrics.one_to_many`
    up to rounding.
    """
    refs = _as_u8_rows(references, "references")
    q = _as_u8_rows(query, "query", refs.shape[1])
    if q.shape[0] != 1:
        raise PerceptionInputError("expected a single query descriptor", field="query")
    idx = (
        np.arange(refs.shape[0], dtype=np.int64)
        if rows is None
        else np.ascontiguousarray(np.asarray(rows, dtype=np.int64).reshape(-1))
    )
    if idx.size and (idx.min() < 0 or idx.max() >= refs.shape[0]):
        raise PerceptionInputError("row index out of range", field="rows")
    out = np.empty(idx.size)
    _kl_rows(q[0], refs, idx, _log_table(), KL_EPSILON, out)
    return out


# --- the exhaustive baseline ---------------------------------------------------------


def exhaustive_kl_topk(
    queries: ArrayLike,
    references: ArrayLike,
    k: int = 10,
    *,
    chunk: int = DEFAULT_EXHAUSTIVE_CHUNK,
    depths: ArrayLike | None = None,
    query_depths: ArrayLike | None = None,
    depth_gate_m: float | None = None,
) -> tuple[IntpArray, FloatArray]:
    """The exact top ``k`` references per query by symmetric KL, by brute force.

    References are compared ``chunk`` rows at a time with the matrix-product form of
    :func:`perception.metrics.distances` (float64 features of one chunk at a time, so
    memory stays bounded however many references there are). Everything within a
    hair (1e-8) of the running k-th distance is kept and re-computed pairwise at the
    end, so the result is the same ranking and the same values as :class:`KLIndex`
    (ties by index). Returns ``(indices, distances)``, each (queries, k); rows are
    padded with -1 and ``inf`` when the depth gate leaves fewer than ``k``.
    """
    refs = _as_u8_rows(references, "references")
    qs = _as_u8_rows(queries, "queries", refs.shape[1])
    k = _positive_int(k, "k")
    chunk = _positive_int(chunk, "chunk")
    gate = _check_gate(depth_gate_m)
    ref_depth = _as_depths(depths, refs.shape[0], "depths")
    q_depth = _as_depths(query_depths, qs.shape[0], "query_depths")
    if gate is not None and (ref_depth is None or q_depth is None):
        raise PerceptionInputError(
            "a depth gate needs depths and query_depths", field="depth_gate_m"
        )
    n_q, n_ref = qs.shape[0], refs.shape[0]
    q_feat = prepare("kl", qs)
    pool_ids: list[NDArray[np.int64]] = [np.empty(0, dtype=np.int64) for _ in range(n_q)]
    pool_d: list[FloatArray] = [np.empty(0) for _ in range(n_q)]
    kth = np.full(n_q, np.inf)
    for j0 in range(0, n_ref, chunk):
        j1 = min(j0 + chunk, n_ref)
        dist = distances(q_feat, prepare("kl", refs[j0:j1]))
        if gate is not None:
            assert ref_depth is not None
            assert q_depth is not None
            far = np.abs(ref_depth[None, j0:j1] - q_depth[:, None]) > gate
            dist[far] = np.inf
        if dist.shape[1] >= k:
            chunk_kth = np.partition(dist, k - 1, axis=1)[:, k - 1]
        else:
            chunk_kth = np.full(n_q, np.inf)
        cut = np.minimum(kth, chunk_kth) + _EXHAUSTIVE_MARGIN
        rows, cols = np.nonzero((dist <= cut[:, None]) & np.isfinite(dist))
        if rows.size == 0:
            continue
        starts = np.searchsorted(rows, np.arange(n_q + 1))
        for qi in range(n_q):
            a, b = starts[qi], starts[qi + 1]
            if a == b:
                continue
            ids_q = np.concatenate([pool_ids[qi], cols[a:b].astype(np.int64) + j0])
            d_q = np.concatenate([pool_d[qi], dist[qi, cols[a:b]]])
            if d_q.size >= k:
                kth[qi] = np.partition(d_q, k - 1)[k - 1]
                keep = d_q <= kth[qi] + _EXHAUSTIVE_MARGIN
                ids_q, d_q = ids_q[keep], d_q[keep]
            pool_ids[qi], pool_d[qi] = ids_q, d_q
    out_i = np.full((n_q, k), -1, dtype=np.intp)
    out_d = np.full((n_q, k), np.inf)
    for qi in range(n_q):
        cand = np.sort(pool_ids[qi])
        if cand.size == 0:
            continue
        exact = kl_to_rows(qs[qi], refs, cand)
        order = np.argsort(exact, kind="stable")[:k]
        out_i[qi, : order.size] = cand[order]
        out_d[qi, : order.size] = exact[order]
    return out_i, out_d


# --- the index -----------------------------------------------------------------------


@dataclass(frozen=True)
class IndexSettings:
    """How a :class:`KLIndex` is built and, by default, queried."""

    dim: int = DEFAULT_DIM
    lists: int | None = None  # None: round(list_factor * sqrt(N))
    list_factor: float = DEFAULT_LIST_FACTOR
    nprobe: int = DEFAULT_NPROBE
    candidates: int = DEFAULT_CANDIDATES
    kmeans_iterations: int = DEFAULT_KMEANS_ITERATIONS
    train_per_list: int = DEFAULT_TRAIN_PER_LIST
    max_train: int = DEFAULT_MAX_TRAIN
    pca_sample: int = DEFAULT_PCA_SAMPLE
    seed: int = 0

    def __post_init__(self) -> None:
        _positive_int(self.dim, "dim")
        if self.lists is not None:
            _positive_int(self.lists, "lists")
        if not (isinstance(self.list_factor, int | float) and self.list_factor > 0):
            raise PerceptionInputError("must be positive", field="list_factor")
        if not math.isfinite(float(self.list_factor)):
            raise PerceptionInputError("must be finite", field="list_factor")
        _positive_int(self.nprobe, "nprobe")
        _positive_int(self.candidates, "candidates")
        _positive_int(self.kmeans_iterations, "kmeans_iterations", 0)
        _positive_int(self.train_per_list, "train_per_list")
        _positive_int(self.max_train, "max_train")
        _positive_int(self.pca_sample, "pca_sample", 2)
        _positive_int(self.seed, "seed", 0)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Neighbours:
    """Answer to one query: reference indices and exact KL distances, best first.

    Fewer than ``k`` when the depth gate (or a tiny library) leaves fewer. ``scanned``
    counts compressed bounds evaluated, ``reranked`` exact distances computed.
    """

    indices: IntpArray
    distances: FloatArray
    scanned: int
    reranked: int


@dataclass(frozen=True)
class NeighbourBatch:
    """Answers to many queries, one row each, padded with -1 / ``inf`` past ``counts``."""

    indices: IntpArray
    distances: FloatArray
    counts: NDArray[np.int64]
    scanned: NDArray[np.int64]
    reranked: NDArray[np.int64]


def _kmeans_assign(
    X: NDArray[np.float32], C: NDArray[np.float32], chunk: int = 16_384
) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
    """Nearest centroid of each row (float32, ties to the lower centroid)."""
    c_sq = np.einsum("ij,ij->i", C, C)
    labels = np.empty(X.shape[0], dtype=np.int64)
    best = np.empty(X.shape[0], dtype=np.float32)
    for a in range(0, X.shape[0], chunk):
        x = X[a : a + chunk]
        d2 = c_sq[None, :] - 2.0 * (x @ C.T)
        lab = np.argmin(d2, axis=1)
        labels[a : a + chunk] = lab
        x_sq = np.einsum("ij,ij->i", x, x)
        best[a : a + chunk] = np.maximum(d2[np.arange(x.shape[0]), lab] + x_sq, 0.0)
    return labels, best


def _kmeans(
    X: NDArray[np.float32], k: int, iterations: int, rng: np.random.Generator
) -> NDArray[np.float32]:
    """Lloyd's k-means with k-means++ seeding; deterministic for a given generator."""
    n, dim = X.shape
    C = np.empty((k, dim), dtype=np.float32)
    first = int(rng.integers(n))
    C[0] = X[first]
    d2 = np.einsum("ij,ij->i", X - C[0], X - C[0]).astype(np.float64)
    for i in range(1, k):
        total = float(d2.sum())
        if total > 0.0:
            cum = np.cumsum(d2)
            pick = int(np.searchsorted(cum, rng.random() * total, side="right"))
            pick = min(pick, n - 1)
        else:
            pick = int(rng.integers(n))
        C[i] = X[pick]
        diff = X - C[i]
        np.minimum(d2, np.einsum("ij,ij->i", diff, diff), out=d2)
    for _ in range(iterations):
        labels, dist = _kmeans_assign(X, C)
        counts = np.bincount(labels, minlength=k)
        sums = np.stack(
            [np.bincount(labels, weights=X[:, t], minlength=k) for t in range(dim)], axis=1
        )
        filled = counts > 0
        C[filled] = (sums[filled] / counts[filled, None]).astype(np.float32)
        empty = np.flatnonzero(~filled)
        if empty.size:
            # Re-seed empty lists at the points worst served, farthest first.
            far = np.argsort(-dist.astype(np.float64), kind="stable")[: empty.size]
            C[empty] = X[far]
    return C


class KLIndex:
    """Approximate (and, on request, exact) top-k search under symmetric KL.

    ``descriptors`` are uint8 bins, one per row (a copy is kept for the exact
    re-ranking); ``depths`` (one per row, finite) enable the depth gate. See the
    module docstring for how it works and :class:`IndexSettings` for the knobs.
    """

    def __init__(
        self,
        descriptors: ArrayLike,
        depths: ArrayLike | None = None,
        *,
        dim: int = DEFAULT_DIM,
        lists: int | None = None,
        list_factor: float = DEFAULT_LIST_FACTOR,
        nprobe: int = DEFAULT_NPROBE,
        candidates: int = DEFAULT_CANDIDATES,
        kmeans_iterations: int = DEFAULT_KMEANS_ITERATIONS,
        train_per_list: int = DEFAULT_TRAIN_PER_LIST,
        max_train: int = DEFAULT_MAX_TRAIN,
        pca_sample: int = DEFAULT_PCA_SAMPLE,
        seed: int = 0,
    ) -> None:
        self.settings = IndexSettings(
            dim=dim,
            lists=lists,
            list_factor=list_factor,
            nprobe=nprobe,
            candidates=candidates,
            kmeans_iterations=kmeans_iterations,
            train_per_list=train_per_list,
            max_train=max_train,
            pca_sample=pca_sample,
            seed=seed,
        )
        bins = _as_u8_rows(descriptors, "descriptors")
        n, width = bins.shape
        depth = _as_depths(depths, n, "depths")
        self._bins: U8Array = bins.copy()
        self._bins.flags.writeable = False
        self.width = width
        self.dim = min(dim, width)
        s = self.settings
        self.n_lists = min(
            n, s.lists if s.lists is not None else max(1, round(s.list_factor * math.sqrt(n)))
        )
        rng = np.random.default_rng(s.seed)
        self._table = _log_table()

        # PCA of the square-root embedding on a seeded sample.
        sample = np.sort(rng.choice(n, size=min(n, s.pca_sample), replace=False))
        e = np.sqrt(kl_distributions(self._bins[sample]))
        self._mean: FloatArray = e.mean(axis=0)
        centred = e - self._mean
        cov = centred.T @ centred / max(1, e.shape[0])
        vals, vecs = np.linalg.eigh(cov)
        top = vecs[:, np.argsort(vals, kind="stable")[::-1][: self.dim]].T
        signs = np.sign(top[np.arange(self.dim), np.argmax(np.abs(top), axis=1)])
        signs[signs == 0] = 1.0
        self._proj: FloatArray = np.ascontiguousarray(top * signs[:, None])
        self.explained_variance = float(vals[::-1][: self.dim].sum() / max(vals.sum(), 1e-300))

        # Compress every descriptor: z = P (e - mu) and the residual length r.
        Z = np.empty((n, self.dim), dtype=np.float32)
        R = np.empty(n, dtype=np.float32)
        for a in range(0, n, _BUILD_CHUNK):
            z, r = self._compress(self._bins[a : a + _BUILD_CHUNK])
            Z[a : a + _BUILD_CHUNK] = z
            R[a : a + _BUILD_CHUNK] = r

        # Coarse quantiser: k-means on a seeded sample, then every row to its list.
        n_train = min(n, max(self.n_lists, min(s.max_train, s.train_per_list * self.n_lists)))
        train = np.sort(rng.choice(n, size=n_train, replace=False))
        C = _kmeans(Z[train], self.n_lists, s.kmeans_iterations, rng)
        labels, _ = _kmeans_assign(Z, C)
        perm = np.argsort(labels, kind="stable")
        counts = np.bincount(labels, minlength=self.n_lists)
        self._offsets = np.zeros(self.n_lists + 1, dtype=np.int64)
        np.cumsum(counts, out=self._offsets[1:])
        self._ids = perm.astype(np.int64)
        self._Z = np.ascontiguousarray(Z[perm])
        self._R = np.ascontiguousarray(R[perm])
        del Z, R
        self._depth: FloatArray = (
            np.ascontiguousarray(depth[perm]) if depth is not None else np.zeros(n)
        )
        self.has_depths = depth is not None
        self._centroids: FloatArray = C.astype(np.float64)
        # List radius and residual range, from the stored float32 values.
        self._radius = np.zeros(self.n_lists)
        self._rmin = np.zeros(self.n_lists)
        self._rmax = np.zeros(self.n_lists)
        sorted_labels = labels[perm]
        for a in range(0, n, _BUILD_CHUNK):
            lab = sorted_labels[a : a + _BUILD_CHUNK]
            diff = self._Z[a : a + _BUILD_CHUNK].astype(np.float64) - self._centroids[lab]
            rad = np.sqrt(np.einsum("ij,ij->i", diff, diff))
            np.maximum.at(self._radius, lab, rad)
        nonempty = counts > 0
        starts = self._offsets[:-1][nonempty]
        r64 = self._R.astype(np.float64)
        self._rmin[nonempty] = np.minimum.reduceat(r64, starts)
        self._rmax[nonempty] = np.maximum.reduceat(r64, starts)
        self.list_sizes = counts

    # --- properties -----------------------------------------------------------------

    def __len__(self) -> int:
        return int(self._bins.shape[0])

    @property
    def bins(self) -> U8Array:
        """The stored descriptors, in their original order (read-only)."""
        return self._bins

    @property
    def memory_bytes(self) -> int:
        """Bytes held by the index's arrays (descriptors included)."""
        arrays: list[NDArray[Any]] = [
            self._bins,
            self._Z,
            self._R,
            self._ids,
            self._offsets,
            self._centroids,
            self._radius,
            self._rmin,
            self._rmax,
            self._mean,
            self._proj,
            self._table,
        ]
        if self.has_depths:
            arrays.append(self._depth)
        return int(sum(a.nbytes for a in arrays))

    def describe(self) -> dict[str, Any]:
        """Settings and shape of this index (JSON-ready)."""
        return {
            **self.settings.as_dict(),
            "n": len(self),
            "bins": self.width,
            "dim_used": self.dim,
            "n_lists": self.n_lists,
            "largest_list": int(self.list_sizes.max()) if self.list_sizes.size else 0,
            "explained_variance": self.explained_variance,
            "memory_bytes": self.memory_bytes,
        }

    # --- embedding ------------------------------------------------------------------

    def _compress(self, rows: U8Array) -> tuple[FloatArray, FloatArray]:
        centred = np.sqrt(kl_distributions(rows)) - self._mean
        z = centred @ self._proj.T
        resid = centred - z @ self._proj
        r = np.sqrt(np.einsum("ij,ij->i", resid, resid))
        return z, r

    def lower_bounds(self, query: ArrayLike, rows: ArrayLike | None = None) -> FloatArray:
        """The pruning bound of :meth:`query` with ``exact=True`` for reference rows.

        Never above the exact symmetric KL of the pair (see the module docstring).
        """
        q = _as_u8_rows(query, "query", self.width)
        if q.shape[0] != 1:
            raise PerceptionInputError("expected a single query descriptor", field="query")
        idx = np.arange(len(self)) if rows is None else np.asarray(rows, dtype=np.int64).reshape(-1)
        if idx.size and (idx.min() < 0 or idx.max() >= len(self)):
            raise PerceptionInputError("row index out of range", field="rows")
        zq, rq = self._compress(q)
        where = np.empty(len(self), dtype=np.int64)
        where[self._ids] = np.arange(len(self))
        pos = where[idx]
        diff = self._Z[pos].astype(np.float64) - zq[0]
        a = np.maximum(np.sqrt(np.einsum("ij,ij->i", diff, diff)) - BOUND_SLACK, 0.0)
        b = np.maximum(np.abs(self._R[pos].astype(np.float64) - rq[0]) - BOUND_SLACK, 0.0)
        out: FloatArray = BOUND_FACTOR * (a * a + b * b)
        return out

    # --- queries --------------------------------------------------------------------

    def _query_args(
        self,
        k: int,
        nprobe: int | None,
        candidates: int | None,
        depth_gate_m: float | None,
    ) -> tuple[int, int, int, float]:
        k = _positive_int(k, "k")
        probe = self.settings.nprobe if nprobe is None else _positive_int(nprobe, "nprobe")
        cands = (
            self.settings.candidates
            if candidates is None
            else _positive_int(candidates, "candidates")
        )
        if cands < k:
            raise PerceptionInputError(
                "candidates must be at least k", field="candidates", value=(cands, k)
            )
        gate = _check_gate(depth_gate_m)
        if gate is not None and not self.has_depths:
            raise PerceptionInputError(
                "the index was built without depths; no depth gate", field="depth_gate_m"
            )
        return k, min(probe, self.n_lists), cands, -1.0 if gate is None else gate

    def query(
        self,
        query: ArrayLike,
        k: int = 10,
        *,
        nprobe: int | None = None,
        candidates: int | None = None,
        exact: bool = False,
        depth_m: float | None = None,
        depth_gate_m: float | None = None,
    ) -> Neighbours:
        """The ``k`` nearest references of one descriptor, best first (ties by index).

        ``nprobe`` and ``candidates`` default to the index's settings. With
        ``exact=True`` they are ignored and the answer is the exhaustive one. With
        ``depth_gate_m`` only references with ``|depth - depth_m| <= depth_gate_m``
        are considered (the index needs depths, the query a finite ``depth_m``).
        Distances are the exact symmetric KL of :mod:`perception.metrics`.
        """
        q = _as_u8_rows(query, "query", self.width)
        if q.shape[0] != 1:
            raise PerceptionInputError("expected a single query descriptor", field="query")
        k, probe, cands, gate = self._query_args(k, nprobe, candidates, depth_gate_m)
        qdepth = 0.0
        if gate > 0:
            if depth_m is None or not math.isfinite(float(depth_m)):
                raise PerceptionInputError(
                    "a depth gate needs a finite query depth", field="depth_m", value=depth_m
                )
            qdepth = float(depth_m)
        zq, rq = self._compress(q)
        out_i = np.full(k, -1, dtype=np.int64)
        out_d = np.full(k, np.inf)
        if exact:
            found, scanned, reranked = _exact_one(
                q[0],
                zq[0],
                float(rq[0]),
                qdepth,
                gate,
                self._centroids,
                self._radius,
                self._rmin,
                self._rmax,
                self._offsets,
                self._Z,
                self._R,
                self._ids,
                self._depth,
                self._bins,
                self._table,
                KL_EPSILON,
                BOUND_SLACK,
                BOUND_FACTOR,
                k,
                out_i,
                out_d,
            )
        else:
            found, scanned, reranked = _approx_one(
                q[0],
                zq[0],
                float(rq[0]),
                qdepth,
                gate,
                self._centroids,
                self._offsets,
                self._Z,
                self._R,
                self._ids,
                self._depth,
                self._bins,
                self._table,
                KL_EPSILON,
                BOUND_SLACK,
                BOUND_FACTOR,
                probe,
                cands,
                k,
                out_i,
                out_d,
            )
        return Neighbours(out_i[:found].astype(np.intp), out_d[:found], int(scanned), int(reranked))

    def query_many(
        self,
        queries: ArrayLike,
        k: int = 10,
        *,
        nprobe: int | None = None,
        candidates: int | None = None,
        exact: bool = False,
        depths_m: ArrayLike | None = None,
        depth_gate_m: float | None = None,
    ) -> NeighbourBatch:
        """:meth:`query` for each row of ``queries``, in parallel; the same answers.

        ``depths_m`` (one per query) is needed with a depth gate. Rows are padded
        with -1 / ``inf`` past ``counts``.
        """
        qs = _as_u8_rows(queries, "queries", self.width)
        k, probe, cands, gate = self._query_args(k, nprobe, candidates, depth_gate_m)
        n_q = qs.shape[0]
        qd = _as_depths(depths_m, n_q, "depths_m")
        if gate > 0 and qd is None:
            raise PerceptionInputError("a depth gate needs query depths", field="depths_m")
        qdepths = qd if qd is not None else np.zeros(n_q)
        zq, rq = self._compress(qs)
        out_i = np.full((n_q, k), -1, dtype=np.int64)
        out_d = np.full((n_q, k), np.inf)
        stats = np.zeros((n_q, 3), dtype=np.int64)
        if n_q:
            _many(
                qs,
                np.ascontiguousarray(zq),
                np.ascontiguousarray(rq),
                qdepths,
                gate,
                bool(exact),
                self._centroids,
                self._radius,
                self._rmin,
                self._rmax,
                self._offsets,
                self._Z,
                self._R,
                self._ids,
                self._depth,
                self._bins,
                self._table,
                KL_EPSILON,
                BOUND_SLACK,
                BOUND_FACTOR,
                probe,
                cands,
                k,
                out_i,
                out_d,
                stats,
            )
        return NeighbourBatch(
            out_i.astype(np.intp), out_d, stats[:, 0].copy(), stats[:, 1].copy(), stats[:, 2].copy()
        )

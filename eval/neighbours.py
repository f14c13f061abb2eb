"""Exact fixed-radius neighbour counts (Eq. 11) and "any point within r" tests (Eq. 13), with no per-point Python
loop.

A point q counts a data point p when ||p - q||^2 <= r^2, the squared distance summed in x, y, z order in float64:
the sum and the test scipy's cKDTree makes, so both implementations below give the same integers.

- With numba installed: a cell list (cells of side r, so every neighbour of a point lies in the 27 cells around
  its own), compiled once and cached, run over the cells in parallel: about 2 ns per candidate pair, 4-5 times
  faster than cKDTree on a dense cloud (a few hundred points within r). Finer cells with bounding-box shortcuts
  (cells wholly inside or outside the ball) measured no faster: the 125 cells around a point cost more to
  visit than the pairs they save.
- Without numba: cKDTree, queried in the tree's own order (neighbouring queries share cache lines: 3-4 times
  faster than in file order). `query_ball_point(..., return_length=True)` for counts; for "any", the nearest
  data point within the radius and its exact squared distance.

Both work in metres of whatever frame the points share.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from limrsf.errors import EvalError

_REACH = 1  # cells of side r: the ball around a point lies in the 3 x 3 x 3 cells around its own
_OFFSETS = np.stack(np.meshgrid(*[np.arange(-_REACH, _REACH + 1)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
_CHUNK_CELLS = 200_000  # query cells per kernel call: bounds the (cells, 27) neighbour table
_MAX_KEY = 2**62


def _numba_kernel():
    """The compiled cell-list kernel (limrsf.eval._cell_kernel), or None without numba."""
    global _KERNEL
    if _KERNEL is False:
        try:
            from limrsf.eval._cell_kernel import count_within
        except ImportError:
            count_within = None
        _KERNEL = count_within
    return _KERNEL


_KERNEL: object = False  # not looked up yet


def backend() -> str:
    """Which implementation runs: "numba cell list" or "scipy cKDTree"."""
    return "numba cell list" if _numba_kernel() is not None else "scipy cKDTree"


def _check(points: np.ndarray, what: str) -> np.ndarray:
    p = np.ascontiguousarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise EvalError(f"{what}: expected (N, 3) coordinates, got shape {p.shape}")
    return p


class _Grid:
    """Cells of side `cell_m` over the bounding box of both point sets, padded by `_REACH` cells on every side so
    that a neighbour offset never wraps onto another row (keys are exact)."""

    def __init__(self, a: np.ndarray, b: np.ndarray, cell_m: float) -> None:
        both = np.concatenate([a.min(axis=0, keepdims=True), b.min(axis=0, keepdims=True),
                               a.max(axis=0, keepdims=True), b.max(axis=0, keepdims=True)])
        self.origin, self.cell = both.min(axis=0), float(cell_m)
        top = np.floor((both.max(axis=0) - self.origin) / self.cell).astype(np.int64) + _REACH
        self.dims = top + _REACH + 1
        if float(np.prod(self.dims.astype(np.float64))) >= _MAX_KEY:
            raise EvalError(f"radius {cell_m} m is too small for a cloud {np.ptp(both, axis=0).max():.1f} m wide "
                            "(cell keys would overflow)")
        self.offset_keys = self._key(_OFFSETS)

    def _key(self, ijk: np.ndarray) -> np.ndarray:
        return (ijk[:, 0] * self.dims[1] + ijk[:, 1]) * self.dims[2] + ijk[:, 2]

    def keys(self, p: np.ndarray) -> np.ndarray:
        return self._key(np.floor((p - self.origin) / self.cell).astype(np.int64) + _REACH)


def _sorted_cells(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(order that sorts by cell, unique cell keys, start and end of each cell in sorted order)."""
    order = np.argsort(keys, kind="stable")
    uk, start, count = np.unique(keys[order], return_index=True, return_counts=True)
    return order, uk, start, start + count


def _cell_list(queries: np.ndarray, data: np.ndarray, radius_m: float, stop_at: int) -> np.ndarray:
    kernel = _numba_kernel()
    grid = _Grid(queries, data, radius_m)
    q_order, q_keys, q_start, q_end = _sorted_cells(grid.keys(queries))
    d_order, d_keys, d_start, d_end = _sorted_cells(grid.keys(data))
    q, d = np.ascontiguousarray(queries[q_order]), np.ascontiguousarray(data[d_order])
    out = np.empty(len(q), np.int32)
    r2 = radius_m * radius_m
    for c0 in range(0, len(q_keys), _CHUNK_CELLS):
        c1 = min(c0 + _CHUNK_CELLS, len(q_keys))
        nkey = q_keys[c0:c1, None] + grid.offset_keys[None, :]
        pos = np.minimum(np.searchsorted(d_keys, nkey), len(d_keys) - 1)
        neigh = np.where(d_keys[pos] == nkey, pos, -1).astype(np.int64)
        s, e = q_start[c0:c1], q_end[c0:c1]
        lo, hi = s[0], e[-1]
        out[lo:hi] = kernel(q[lo:hi], s - lo, e - lo, d, d_start, d_end, neigh, r2, stop_at)
    result = np.empty(len(q), np.int32)
    result[q_order] = out
    return result


def radius_counts(points: np.ndarray, radius_m: float) -> np.ndarray:
    """(N,) int32: for each point, how many points of the same cloud lie within `radius_m`, itself included
    (Eq. 11's sum runs over every p_j in P, p_i too)."""
    p = _check(points, "cloud")
    if len(p) == 0:
        return np.zeros(0, np.int32)
    if _numba_kernel() is not None:
        return _cell_list(p, p, radius_m, 0)
    tree = cKDTree(p)
    order = tree.indices  # the tree's leaf order: spatially coherent queries
    out = np.empty(len(p), np.int32)
    out[order] = tree.query_ball_point(p[order], radius_m, return_length=True, workers=-1)
    return out


def any_within(queries: np.ndarray, data: np.ndarray, radius_m: float) -> np.ndarray:
    """(Q,) bool: whether some data point lies within `radius_m` of each query point (Eq. 13's union)."""
    q, d = _check(queries, "queries"), _check(data, "data")
    if len(q) == 0 or len(d) == 0:
        return np.zeros(len(q), bool)
    if _numba_kernel() is not None:
        return _cell_list(q, d, radius_m, 1) > 0
    # The nearest data point within a hair more than the radius, then the exact squared-distance test on it.
    dist, idx = cKDTree(d).query(q, k=1, distance_upper_bound=np.nextafter(radius_m, np.inf) * (1 + 1e-9),
                                 workers=-1)
    hit = np.isfinite(dist)
    diff = d[idx[hit]] - q[hit]
    out = np.zeros(len(q), bool)
    out[np.flatnonzero(hit)] = (diff[:, 0] * diff[:, 0] + diff[:, 1] * diff[:, 1] + diff[:, 2] * diff[:, 2]
                                <= radius_m * radius_m)
    return out

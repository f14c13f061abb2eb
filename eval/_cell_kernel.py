"""The numba kernel of limrsf.eval.neighbours (imported only when numba is installed; compiled once, cached)."""

from __future__ import annotations

import numba
import numpy as np

# OpenMP (or numba's own work queue): probing the TBB layer first warns on stderr when the TBB found is too old.
numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]


@numba.njit(parallel=True, cache=True)
def count_within(q, q_start, q_end, d, d_start, d_end, neigh, r2, stop_at):  # pragma: no cover (compiled)
    """(Q,) int32 counts of data points d within sqrt(r2) of each query q (both sorted by cell).

    Query cell a holds q[q_start[a]:q_end[a]]; neigh[a] lists the data cells around it (-1: none), data cell b
    holds d[d_start[b]:d_end[b]]. With stop_at > 0 a query stops counting once it reaches stop_at."""
    out = np.zeros(q.shape[0], np.int32)
    for a in numba.prange(neigh.shape[0]):
        for i in range(q_start[a], q_end[a]):
            x, y, z = q[i, 0], q[i, 1], q[i, 2]
            c = 0
            for k in range(neigh.shape[1]):
                b = neigh[a, k]
                if b < 0:
                    continue
                for j in range(d_start[b], d_end[b]):
                    dx, dy, dz = d[j, 0] - x, d[j, 1] - y, d[j, 2] - z
                    if dx * dx + dy * dy + dz * dz <= r2:
                        c += 1
                if stop_at > 0 and c >= stop_at:
                    break
            out[i] = c
    return out

"""Normals for Poisson (Eq. 3) and which way they face.

Eq. 3: the normal of a point is the eigenvector of the smallest eigenvalue of its neighbours' covariance (Open3D's
`estimate_normals`, neighbours within a radius, at most `max_nn` of them). An eigenvector has no sign; Poisson
needs normals that point out of the solid, i.e. towards where the sensor was. Each point looks at its
`VOTES` nearest viewpoints and faces the side they lie on (votes weighted by the cosine to the normal, so grazing
views count little). Where the viewpoints lie on both sides (a pillar walked around, a face seen at a grazing
angle), only the viewpoints it can see vote: the segment to the viewpoint must not cross another point of the
cloud (a 5 cm occupancy grid, from 15 cm off the point).

- With the sensor's trajectory, the viewpoints are the sensor's positions every 0.2 m of path.
- Without it, for an indoor room scanned from inside, they are the room's free space: a 10 cm grid over the
  cloud's bounding box, kept where no point is nearer than 0.4 m (the operator walks in open space); of its
  connected regions, the one most points face is the room. Both sides of a thin wall (a partition, a door)
  face the same free space, so a wall with open space behind it may face the wrong way: give the trajectory.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
from scipy import ndimage
from scipy.spatial import cKDTree

from limrsf.mesh.outliers import to_open3d

TRAJECTORY_STEP_M = 0.5
VOTES = 24
CLEAR_COS = 0.15  # a viewpoint this far off the surface's plane (cosine) is a clear vote for its side
OCCUPANCY_CELL_M = 0.05
OCCLUSION_SKIP_M = 0.15  # the point's own surface (noise, voxels) is not an occluder
FREE_CELL_M = 0.1
FREE_CLEARANCE_M = 0.4
# A grid over a huge extent (a cloud not in metres, a warehouse) gets coarser cells, not gigabytes or minutes:
MAX_OCCUPANCY_CELLS = 1e8  # bools (100 MB); the 12 x 10 x 3 m lab at 5 cm: 2.9e6
MAX_FREE_CELLS = 2e6  # each a nearest-point query; the lab at 10 cm: 3.6e5


def estimate_normals(points: np.ndarray, radius_m: float, max_nn: int) -> np.ndarray:
    """(N, 3) unit normals by Eq. 3 (unoriented)."""
    pcd = to_open3d(points)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=float(radius_m), max_nn=int(max_nn)))
    return np.asarray(pcd.normals)


def _grid_cell(points: np.ndarray, cell_m: float, max_cells: float) -> float:
    """`cell_m`, or the coarser cell that keeps a grid over the points' bounding box within `max_cells`."""
    span = np.ptp(points, axis=0) + 2 * cell_m
    return max(cell_m, float(np.cbrt(np.prod(span) / max_cells)))


class _Occupancy:
    """Cells of a regular grid holding at least one point of the cloud."""

    def __init__(self, points: np.ndarray, cell_m: float) -> None:
        cell_m = _grid_cell(points, cell_m, MAX_OCCUPANCY_CELLS)
        self.lo, self.cell = points.min(axis=0) - cell_m, cell_m
        ijk = self._ijk(points)
        self.grid = np.zeros(ijk.max(axis=0) + 2, bool)
        self.grid[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True

    def _ijk(self, x: np.ndarray) -> np.ndarray:
        return np.floor((x - self.lo) / self.cell).astype(np.int64)

    def sees(self, p: np.ndarray, s: np.ndarray) -> np.ndarray:
        """(M,) whether the segments p -> s (M, 3) cross no occupied cell, the first and last 15 cm left out."""
        d = s - p
        length = np.linalg.norm(d, axis=1)
        u = d / np.maximum(length, 1e-12)[:, None]
        clear = np.ones(len(p), bool)
        shape = np.array(self.grid.shape)
        step = self.cell
        for k in range(int(np.ceil(max(length.max(initial=0.0) - 2 * OCCLUSION_SKIP_M, 0.0) / step)) + 1):
            t = OCCLUSION_SKIP_M + k * step
            active = np.flatnonzero(clear & (t < length - OCCLUSION_SKIP_M))
            if not len(active):
                break
            ijk = self._ijk(p[active] + u[active] * t)
            inside = np.all((ijk >= 0) & (ijk < shape), axis=1)
            hit = np.zeros(len(active), bool)
            hit[inside] = self.grid[ijk[inside, 0], ijk[inside, 1], ijk[inside, 2]]
            clear[active[hit]] = False
        return clear


def orient_normals_towards_viewpoints(points: np.ndarray, normals: np.ndarray, viewpoints: np.ndarray) -> np.ndarray:
    """Normals facing the viewpoints (M, 3) they can see, by the vote of the module docstring."""
    k = min(VOTES, len(viewpoints))
    _, idx = cKDTree(viewpoints).query(points, k=k, workers=-1)
    idx = idx.reshape(len(points), k)
    vote = np.zeros(len(points))
    front = np.zeros(len(points), bool)
    back = np.zeros(len(points), bool)
    for j in range(k):  # k passes over (N, 3) arrays, not an (N, k, 3) temporary
        cos = _cosines(points, normals, viewpoints[idx[:, j]])
        vote += cos
        front |= cos > CLEAR_COS
        back |= cos < -CLEAR_COS
    both = np.flatnonzero(front == back)  # viewpoints clearly on both sides (or on neither)
    if len(both):
        occupancy = _Occupancy(points, OCCUPANCY_CELL_M)
        seen_vote = np.zeros(len(both))
        for j in range(k):
            s = viewpoints[idx[both, j]]
            cos = _cosines(points[both], normals[both], s)
            seen_vote += np.where(occupancy.sees(points[both], s), cos, 0.0)
        vote[both] = np.where(seen_vote != 0, seen_vote, vote[both])
    return np.where((vote < 0)[:, None], -normals, normals)


def _cosines(p: np.ndarray, n: np.ndarray, s: np.ndarray) -> np.ndarray:
    d = s - p
    return np.einsum("ij,ij->i", d, n) / np.maximum(np.linalg.norm(d, axis=1), 1e-12)


def path_samples(positions: np.ndarray, step_m: float = TRAJECTORY_STEP_M) -> np.ndarray:
    """Positions along a polyline every `step_m` metres of path (the sensor stands still: one sample)."""
    p = np.asarray(positions, np.float64)
    if len(p) < 2:
        return p
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return p[:1]
    t = np.arange(0.0, s[-1] + step_m / 2, step_m)
    return np.stack([np.interp(t, s, p[:, j]) for j in range(3)], axis=1)


def orient_normals_towards_trajectory(points: np.ndarray, normals: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Normals facing the sensor positions `positions` (M, 3) of the scan."""
    s = path_samples(positions)
    # One sample per cell of the step's size: a loop walked four times must not fill the votes with one stretch.
    _, first = np.unique(np.floor(s / TRAJECTORY_STEP_M).astype(np.int64), axis=0, return_index=True)
    return orient_normals_towards_viewpoints(points, normals, s[np.sort(first)])


def free_space_samples(points: np.ndarray, cell_m: float = FREE_CELL_M,
                       clearance_m: float = FREE_CLEARANCE_M) -> np.ndarray:
    """Centres of grid cells inside the bounding box with no point nearer than `clearance_m`, of the connected
    free region that the most points face (the room the scan was made in). Empty if there is no free space."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    cell_m = _grid_cell(points, cell_m, MAX_FREE_CELLS)
    dims = np.maximum(np.ceil((hi - lo) / cell_m).astype(int), 1)
    axes = [lo[j] + (np.arange(dims[j]) + 0.5) * cell_m for j in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    d, _ = cKDTree(points).query(grid, k=1, distance_upper_bound=clearance_m, workers=-1)
    labels, n = ndimage.label(np.isinf(d).reshape(dims))
    if n == 0:
        return np.zeros((0, 3))
    flat = labels.reshape(-1)
    samples, sample_label = grid[flat > 0], flat[flat > 0]
    _, nearest = cKDTree(samples).query(points, k=1, workers=-1)
    room = np.bincount(sample_label[nearest], minlength=n + 1).argmax()
    return samples[sample_label == room]


def orient_normals_towards_free_space(points: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, bool]:
    """Normals facing the room's free space (module docstring); (normals, False) unchanged if there is none."""
    free = free_space_samples(points)
    if len(free) == 0:
        return normals, False
    return orient_normals_towards_viewpoints(points, normals, free), True

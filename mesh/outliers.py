"""Cleaning the input cloud: the paper's statistical outlier removal (Eq. 1-2) and fast mode's voxel filter."""

from __future__ import annotations

import numpy as np
import open3d as o3d

from limrsf.errors import MeshError
from limrsf.mesh.types import Cloud


def to_open3d(points: np.ndarray) -> o3d.geometry.PointCloud:
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, np.float64)))


def remove_statistical_outlier(cloud: Cloud, k: int, std_ratio: float) -> tuple[Cloud, int]:
    """Eq. 1-2: drop points whose mean distance to their k nearest neighbours exceeds mu + std_ratio * sigma of
    those means (Open3D's `remove_statistical_outlier`). Returns the kept cloud and the number removed."""
    if len(cloud) <= k:
        raise MeshError(f"the cloud has {len(cloud)} points, too few for outlier removal with {k} neighbours "
                        "(mesh.outlier_k)")
    _, kept = to_open3d(cloud.points).remove_statistical_outlier(int(k), float(std_ratio))
    kept = np.asarray(kept, np.int64)
    return cloud.select(kept), len(cloud) - len(kept)


def _voxel_groups(points: np.ndarray, voxel_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each point's voxel (0..M-1, numbered in key order), the points' order sorted by voxel, and where each
    voxel's run starts in that order. Keys count from the cloud's own minimum corner, so any extent packs into one
    int64 per point (fusion's absolute keys stop at 26 km)."""
    ijk = np.floor((points - points.min(axis=0)) / voxel_m).astype(np.int64)
    dims = ijk.max(axis=0) + 1
    if np.prod(dims.astype(float)) < 2.0**62:
        key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    else:  # a huge extent for this voxel size: rank the rows instead
        key = np.unique(ijk, axis=0, return_inverse=True)[1].reshape(-1)
    order = np.argsort(key)
    k = key[order]
    new = np.empty(len(k), bool)
    new[:1], new[1:] = True, k[1:] != k[:-1]
    group = np.empty(len(k), np.int64)
    group[order] = np.cumsum(new) - 1
    return group, order, np.flatnonzero(new)


def voxel_down_sample(cloud: Cloud, voxel_m: float) -> Cloud:
    """One point per occupied voxel (`voxel_m` on a side): the mean position, colour and normal of its points,
    the largest `view_count`, and `point_count` summed (a point without `point_count` counts as one return)."""
    group, order, starts = _voxel_groups(cloud.points, voxel_m)
    m = len(starts)
    n = np.bincount(group, minlength=m).astype(np.float64)

    def mean(a: np.ndarray) -> np.ndarray:  # per voxel, column by column: bincount is several times reduceat's speed
        return np.stack([np.bincount(group, a[:, j], m) for j in range(a.shape[1])], axis=1) / n[:, None]

    points = mean(cloud.points)
    colors = None if cloud.colors is None else np.clip(np.rint(mean(cloud.colors)), 0, 255).astype(np.uint8)
    normals = None
    if cloud.normals is not None:
        s = mean(cloud.normals)
        normals = s / np.maximum(np.linalg.norm(s, axis=1, keepdims=True), 1e-12)
    views = None if cloud.view_count is None else np.maximum.reduceat(cloud.view_count[order], starts)
    returns = n.astype(np.int64) if cloud.point_count is None else \
        np.bincount(group, cloud.point_count.astype(np.float64), m).astype(np.int64)
    return Cloud(points, colors, normals, views, returns)

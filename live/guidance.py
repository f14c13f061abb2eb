"""Guidance for the operator: the largest connected blind regions of the mesh, and where each lies from the rig.

A region is a connected set of blind vertices (edges of the mesh between two blind vertices); its size is the
surface its vertices stand for (`Mesh.vertex_areas`, m^2). Its position is its area-weighted centroid in the
LiDAR frame at the current pose (x forward, y left, z up: the way the operator carries the rig), said in words:
"2.3 m behind you, left, low".
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from limrsf.mesh.types import Mesh
from limrsf.transforms import invert

SIDE_SHARE = 0.38  # sin(22.5 deg): a direction within 22.5 deg of straight ahead is not also "left" or "right"
LEVEL_M = 0.5  # a region within this height of the sensor is "level", below "low", above "high"


@dataclass(frozen=True)
class BlindRegion:
    """One connected blind region: area (m^2), centroid (map frame, m), the same in the LiDAR frame at the pose,
    horizontal distance from the rig (m), its size along its longest side (m), and the words for the operator."""

    area_m2: float
    vertices: int
    centroid_map: tuple[float, float, float]
    offset_lidar: tuple[float, float, float]
    distance_m: float
    extent_m: float
    text: str

    def to_json(self) -> dict:
        return asdict(self)


def describe(offset_lidar: np.ndarray) -> str:
    """Words for a position in the LiDAR frame (x forward, y left, z up): "2.3 m behind you, left, low"."""
    x, y, z = (float(v) for v in offset_lidar)
    d = float(np.hypot(x, y))
    along = "ahead of you" if x > SIDE_SHARE * d else "behind you" if x < -SIDE_SHARE * d else ""
    side = "left" if y > SIDE_SHARE * d else "right" if y < -SIDE_SHARE * d else ""
    height = "low" if z < -LEVEL_M else "high" if z > LEVEL_M else "level"
    if not along:
        along, side = f"to your {side or 'side'}", ""
    return ", ".join(p for p in (f"{d:.1f} m {along}", side, height) if p)


def blind_regions(mesh: Mesh, T_map_lidar: np.ndarray, blind: np.ndarray | None = None, n: int = 3,
                  min_area_m2: float = 0.0) -> list[BlindRegion]:
    """The `n` largest connected blind regions of `mesh` (its `blind` property unless given), largest first."""
    flags = mesh.properties.get("blind") if blind is None else blind
    if flags is None or mesh.n_triangles == 0 or n <= 0:
        return []
    flags = np.asarray(flags).astype(bool)
    if not flags.any():
        return []
    edges, _ = mesh.edges()
    edges = edges[flags[edges[:, 0]] & flags[edges[:, 1]]]
    V = mesh.n_vertices
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(V, V))
    _, label = connected_components(graph, directed=False)
    label = np.where(flags, label, -1)
    area = mesh.vertex_areas()
    ids = np.flatnonzero(flags)
    lab = label[ids]
    size = np.bincount(lab, weights=area[ids], minlength=V)
    order = [int(r) for r in np.argsort(-size) if size[r] > 0 and size[r] >= min_area_m2][:n]
    T_lidar_map = invert(np.asarray(T_map_lidar, float))
    out = []
    for r in order:  # n regions, each a vectorised reduction
        sel = ids[lab == r]
        w = area[sel]
        c = (mesh.vertices[sel] * w[:, None]).sum(axis=0) / max(w.sum(), 1e-12)
        local = T_lidar_map[:3, :3] @ c + T_lidar_map[:3, 3]
        extent = float(np.ptp(mesh.vertices[sel], axis=0).max())
        out.append(BlindRegion(float(size[r]), len(sel), tuple(map(float, c)), tuple(map(float, local)),
                               float(np.hypot(local[0], local[1])), extent, describe(local)))
    return out

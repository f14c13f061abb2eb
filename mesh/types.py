"""The two kinds of data the mesh stage passes between its steps: an input point cloud and a triangle mesh.

Both live in the map frame of the cloud (metres, Z up, as limrsf's colourised maps are). Columns that a cloud or
mesh may lack are None.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class Cloud:
    """A point cloud: (N, 3) float64 points; optional (N, 3) uint8 colours, (N, 3) unit normals, (N,) per-point
    `view_count` (camera frames that coloured it) and `point_count` (LiDAR returns merged into it)."""

    points: np.ndarray
    colors: np.ndarray | None = None
    normals: np.ndarray | None = None
    view_count: np.ndarray | None = None
    point_count: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.points)

    def select(self, index: np.ndarray) -> Cloud:
        """The points at `index` (a boolean mask or integer indices), every column kept."""
        def take(a):
            return None if a is None else a[index]

        return Cloud(self.points[index], take(self.colors), take(self.normals), take(self.view_count),
                     take(self.point_count))

    def with_normals(self, normals: np.ndarray) -> Cloud:
        return replace(self, normals=normals)

    @cached_property
    def extent_m(self) -> float:
        """Longest side of the axis-aligned bounding box (once per cloud: the mesh stage asks four times, 0.1 s of
        a live version over the lab's map)."""
        return float((self.points.max(axis=0) - self.points.min(axis=0)).max()) if len(self.points) else 0.0


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh: (V, 3) float64 vertices, (F, 3) int64 triangles, optional (V, 3) uint8 colours and named
    (V,) per-vertex properties (`density`, `blind`, one per blind-spot rule)."""

    vertices: np.ndarray
    triangles: np.ndarray
    colors: np.ndarray | None = None
    properties: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @property
    def n_triangles(self) -> int:
        return len(self.triangles)

    def face_areas(self) -> np.ndarray:
        a, b, c = (self.vertices[self.triangles[:, k]] for k in range(3))
        return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)

    def vertex_areas(self) -> np.ndarray:
        """(V,) the surface each vertex stands for: a third of the area of every triangle around it (m^2)."""
        return np.bincount(self.triangles.ravel(), weights=np.repeat(self.face_areas() / 3.0, 3),
                           minlength=self.n_vertices)

    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        """The distinct edges (E, 2) (lower vertex first) and how many triangles use each (E,)."""
        t = self.triangles
        e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
        n = max(self.n_vertices, 1)
        keys, counts = np.unique(e[:, 0] * n + e[:, 1], return_counts=True)  # 1-D keys sort far faster than rows
        return np.stack([keys // n, keys % n], axis=1), counts

    def with_properties(self, **props: np.ndarray) -> Mesh:
        return replace(self, properties={**self.properties, **props})

    def keep_vertices(self, keep: np.ndarray) -> Mesh:
        """The mesh on the vertices where `keep` (V,) is True: triangles touching a dropped vertex go too."""
        keep = np.asarray(keep, bool)
        new_index = np.cumsum(keep) - 1
        tri = self.triangles[keep[self.triangles].all(axis=1)]
        return Mesh(self.vertices[keep], new_index[tri], None if self.colors is None else self.colors[keep],
                    {k: v[keep] for k, v in self.properties.items()})

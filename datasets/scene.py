"""Triangle-mesh scenes with per-face material, surface coordinates and surface elements, built from quads.

Map frame: x, y on the floor, z up, metres. Every face knows its material and object, a planar (u, v) basis for
its texture, and the surface element (one grid cell of a tessellated quad) whose LiDAR coverage it shares.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import open3d as o3d

from limrsf.datasets.textures import REFLECTIVITY, Material, surface_albedo


@dataclass
class Scene:
    vertices: np.ndarray  # (V, 3) float64, map frame
    triangles: np.ndarray  # (F, 3) int32
    face_material: np.ndarray  # (F,) int16 (Material)
    face_object: np.ndarray  # (F,) int32, index into object_names
    face_element: np.ndarray  # (F,) int32, surface element id
    face_origin: np.ndarray  # (F, 3) texture origin
    face_u: np.ndarray  # (F, 3) unit texture axes in the face plane
    face_v: np.ndarray  # (F, 3)
    object_names: list[str] = field(default_factory=list)
    board_images: dict[int, tuple[np.ndarray, float, float]] = field(default_factory=dict)

    @property
    def n_faces(self) -> int:
        return len(self.triangles)

    @property
    def n_elements(self) -> int:
        return int(self.face_element.max()) + 1 if len(self.face_element) else 0

    def face_areas(self) -> np.ndarray:
        a, b, c = (self.vertices[self.triangles[:, k]] for k in range(3))
        return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)

    def face_normals(self) -> np.ndarray:
        a, b, c = (self.vertices[self.triangles[:, k]] for k in range(3))
        n = np.cross(b - a, c - a)
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def element_areas(self) -> np.ndarray:
        return np.bincount(self.face_element, weights=self.face_areas(), minlength=self.n_elements)

    def uv_affine(self) -> np.ndarray:
        """(F, 2, 4) float32: texture coordinates of a point p on face f are uv_affine[f] @ (p, 1)."""
        A = np.empty((self.n_faces, 2, 4), np.float32)
        A[:, 0, :3], A[:, 1, :3] = self.face_u, self.face_v
        A[:, 0, 3] = -np.einsum("ij,ij->i", self.face_u, self.face_origin)
        A[:, 1, 3] = -np.einsum("ij,ij->i", self.face_v, self.face_origin)
        return A

    def albedo(self, face_ids: np.ndarray, points: np.ndarray, uv_affine: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) float32 true RGB in [0, 1] of surface points lying on faces `face_ids`.

        Pass `uv_affine()` when calling repeatedly, to build it once.
        """
        A = (self.uv_affine() if uv_affine is None else uv_affine)[face_ids]
        p = np.asarray(points, np.float32)
        uv = A[:, :, 3] + A[:, :, 0] * p[:, 0:1] + A[:, :, 1] * p[:, 1:2] + A[:, :, 2] * p[:, 2:3]
        return surface_albedo(self.face_material[face_ids], self.face_object[face_ids], uv[:, 0], uv[:, 1], self.board_images)

    def face_colors(self) -> np.ndarray:
        """(F, 3) uint8 colour of each face: the texture at its centroid."""
        centroids = self.vertices[self.triangles].mean(axis=1)
        return np.round(self.albedo(np.arange(self.n_faces), centroids) * 255).astype(np.uint8)

    def face_reflectivity(self) -> np.ndarray:
        return REFLECTIVITY[self.face_material]

    def raycasting_scene(self) -> o3d.t.geometry.RaycastingScene:
        rs = o3d.t.geometry.RaycastingScene()
        rs.add_triangles(
            o3d.core.Tensor(self.vertices.astype(np.float32)), o3d.core.Tensor(self.triangles.astype(np.uint32))
        )
        return rs


class SceneBuilder:
    """Accumulates tessellated quads and boxes into a Scene."""

    def __init__(self, element_size_m: float) -> None:
        self.element_size = element_size_m
        self._verts: list[np.ndarray] = []
        self._tris: list[np.ndarray] = []
        self._attrs: list[tuple[np.ndarray, ...]] = []
        self._nv = 0
        self._ne = 0
        self.object_names: list[str] = []
        self.board_images: dict[int, tuple[np.ndarray, float, float]] = {}

    def new_object(self, name: str) -> int:
        self.object_names.append(name)
        return len(self.object_names) - 1

    def quad(self, origin, edge_u, edge_v, material: Material, obj: int, tex_origin=None, element_size=None) -> None:
        """Add the parallelogram origin + s*edge_u + t*edge_v (s, t in [0, 1]), front face along edge_u x edge_v.

        Texture axes are edge_u and edge_v (normalised), measured from `tex_origin` (default `origin`).
        """
        o, eu, ev = (np.asarray(x, dtype=float) for x in (origin, edge_u, edge_v))
        lu, lv = np.linalg.norm(eu), np.linalg.norm(ev)
        es = element_size or self.element_size
        nu, nv = max(1, int(np.ceil(lu / es - 1e-9))), max(1, int(np.ceil(lv / es - 1e-9)))
        s = np.linspace(0, 1, nu + 1)
        t = np.linspace(0, 1, nv + 1)
        S, T = np.meshgrid(s, t, indexing="ij")
        verts = o + S.reshape(-1, 1) * eu + T.reshape(-1, 1) * ev
        idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
        a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
        tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]) + self._nv
        n_cells = nu * nv
        elem = np.tile(np.arange(n_cells), 2) + self._ne
        F = len(tris)
        to = np.asarray(origin if tex_origin is None else tex_origin, dtype=float)
        self._verts.append(verts)
        self._tris.append(tris)
        self._attrs.append(
            (
                np.full(F, int(material), np.int16),
                np.full(F, obj, np.int32),
                elem.astype(np.int32),
                np.tile(to, (F, 1)),
                np.tile(eu / lu, (F, 1)),
                np.tile(ev / lv, (F, 1)),
            )
        )
        self._nv += len(verts)
        self._ne += n_cells

    def box(
        self,
        center,
        size,
        yaw_deg: float,
        material: Material,
        obj: int,
        skip: tuple[str, ...] = (),
        materials: dict[str, Material] | None = None,
    ) -> None:
        """Add an outward-facing box of `size` (dx, dy, dz) centred at `center`, rotated by yaw about z.

        `skip` names sides left out ('bottom', 'top', '+x', '-x', '+y', '-y'), e.g. a bottom resting on the floor.
        """
        c = np.asarray(center, dtype=float)
        hx, hy, hz = (np.asarray(size, dtype=float) / 2).tolist()
        yaw = np.radians(yaw_deg)
        R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        X, Y, Z = R[:, 0], R[:, 1], R[:, 2]
        sides = {
            # name: (origin, edge_u, edge_v) with edge_u x edge_v pointing outwards; v runs upwards on the sides
            "+x": (c + hx * X - hy * Y - hz * Z, 2 * hy * Y, 2 * hz * Z),
            "-x": (c - hx * X + hy * Y - hz * Z, -2 * hy * Y, 2 * hz * Z),
            "+y": (c + hy * Y + hx * X - hz * Z, -2 * hx * X, 2 * hz * Z),
            "-y": (c - hy * Y - hx * X - hz * Z, 2 * hx * X, 2 * hz * Z),
            "top": (c + hz * Z - hx * X - hy * Y, 2 * hx * X, 2 * hy * Y),
            "bottom": (c - hz * Z - hx * X + hy * Y, 2 * hx * X, -2 * hy * Y),
        }
        for name, (o, eu, ev) in sides.items():
            if name in skip:
                continue
            self.quad(o, eu, ev, (materials or {}).get(name, material), obj)

    def build(self) -> Scene:
        attrs = [np.concatenate(col) for col in zip(*self._attrs)]
        return Scene(
            np.concatenate(self._verts),
            np.concatenate(self._tris).astype(np.int32),
            *attrs,
            object_names=list(self.object_names),
            board_images=dict(self.board_images),
        )


def merge(a: Scene, b: Scene) -> Scene:
    """One scene holding both; b's objects and elements are renumbered after a's."""
    names = a.object_names + b.object_names
    boards = dict(a.board_images)
    boards.update({k + len(a.object_names): v for k, v in b.board_images.items()})
    return Scene(
        np.concatenate([a.vertices, b.vertices]),
        np.concatenate([a.triangles, b.triangles + len(a.vertices)]).astype(np.int32),
        np.concatenate([a.face_material, b.face_material]),
        np.concatenate([a.face_object, b.face_object + len(a.object_names)]),
        np.concatenate([a.face_element, b.face_element + a.n_elements]),
        np.concatenate([a.face_origin, b.face_origin]),
        np.concatenate([a.face_u, b.face_u]),
        np.concatenate([a.face_v, b.face_v]),
        object_names=names,
        board_images=boards,
    )

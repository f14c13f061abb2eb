"""Ground-truth LiDAR coverage of the scene's surface elements, and the blind-spot labels derived from it.

Rule: a surface element (one grid cell, `SimConfig.element_size_m` on a side, of a tessellated surface) is
**blind** when the LiDAR returns that landed on it over the whole session, divided by its area, fall below
`SimConfig.blind_min_returns_per_m2`. Faces take their element's label; a point on the surface takes its face's.
Elements never hit at all are blind under any threshold.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from limrsf.datasets.scene import Scene
from limrsf.fileio import atomic_path
from limrsf.ply import write_ply


@dataclass(frozen=True)
class Coverage:
    face_returns: np.ndarray  # (F,) int64: returns that hit each face
    element_returns: np.ndarray  # (E,) int64
    element_area_m2: np.ndarray  # (E,)
    min_returns_per_m2: float

    @property
    def element_density(self) -> np.ndarray:
        """Returns per square metre of each element over the session."""
        return self.element_returns / np.maximum(self.element_area_m2, 1e-12)

    @property
    def element_blind(self) -> np.ndarray:
        return self.element_density < self.min_returns_per_m2


def coverage_from_face_returns(scene: Scene, face_returns: np.ndarray, min_returns_per_m2: float) -> Coverage:
    fr = np.asarray(face_returns, dtype=np.int64)
    er = np.bincount(scene.face_element, weights=fr, minlength=scene.n_elements).astype(np.int64)
    return Coverage(fr, er, scene.element_areas(), float(min_returns_per_m2))


def face_blind(scene: Scene, cov: Coverage) -> np.ndarray:
    """(F,) bool blind label per face."""
    return cov.element_blind[scene.face_element]


def save_coverage(path: str | Path, scene: Scene, cov: Coverage) -> None:
    """Write `coverage.npz`: per-face and per-element returns, areas, densities and blind labels, and the rule."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(
                fh,
                face_returns=cov.face_returns,
                face_element=scene.face_element,
                face_blind=face_blind(scene, cov),
                element_returns=cov.element_returns,
                element_area_m2=cov.element_area_m2,
                element_density=cov.element_density,
                element_blind=cov.element_blind,
                min_returns_per_m2=np.float64(cov.min_returns_per_m2),
                rule=np.array(__doc__.split("Rule: ")[1].split("\n\n")[0].replace("\n", " ")),
            )


def sample_surface(scene: Scene, points_per_m2: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Uniform random points on the scene surface: (N, 3) points and (N,) face ids."""
    rng = np.random.default_rng(seed)
    areas = scene.face_areas()
    counts = rng.poisson(areas * points_per_m2)
    face = np.repeat(np.arange(scene.n_faces), counts)
    r1, r2 = rng.random(len(face)), rng.random(len(face))
    s = np.sqrt(r1)
    a, b, c = (scene.vertices[scene.triangles[face, k]] for k in range(3))
    pts = (1 - s)[:, None] * a + (s * (1 - r2))[:, None] * b + (s * r2)[:, None] * c
    return pts, face


def write_labelled_points(path: str | Path, scene: Scene, cov: Coverage, points_per_m2: float, seed: int) -> int:
    """Write a PLY of surface points with true colour, `blind` label and coverage `density`; returns the count."""
    pts, face = sample_surface(scene, points_per_m2, seed)
    rgb = np.round(scene.albedo(face, pts) * 255).astype(np.uint8)
    elem = scene.face_element[face]
    write_ply(
        path,
        {
            "x": pts[:, 0].astype(np.float32), "y": pts[:, 1].astype(np.float32), "z": pts[:, 2].astype(np.float32),
            "red": rgb[:, 0], "green": rgb[:, 1], "blue": rgb[:, 2],
            "blind": cov.element_blind[elem].astype(np.uint8),
            "density": cov.element_density[elem].astype(np.float32),
            "face": face.astype(np.int32),
        },
        comments=("limrsf ground truth: surface samples, blind = coverage below threshold",),
    )
    return len(pts)


def write_scene_ply(path: str | Path, scene: Scene, cov: Coverage | None = None) -> None:
    """The scene mesh with unshared vertices (so each face shows its own colour in CloudCompare and Open3D).

    Vertex and face properties: colour, `blind` and `returns` (when coverage is given), `object`, `element`.
    """
    F = scene.n_faces
    verts = scene.vertices[scene.triangles].reshape(-1, 3)
    col = np.repeat(scene.face_colors(), 3, axis=0)
    vprops: dict[str, np.ndarray] = {
        "x": verts[:, 0].astype(np.float32), "y": verts[:, 1].astype(np.float32), "z": verts[:, 2].astype(np.float32),
        "red": col[:, 0], "green": col[:, 1], "blue": col[:, 2],
    }
    fprops: dict[str, np.ndarray] = {"object": scene.face_object, "element": scene.face_element}
    if cov is not None:
        blind = face_blind(scene, cov).astype(np.uint8)
        vprops["blind"] = np.repeat(blind, 3)
        fprops["blind"] = blind
        fprops["returns"] = cov.face_returns.astype(np.int32)
    write_ply(path, vprops, np.arange(3 * F).reshape(F, 3), fprops, comments=("limrsf ground-truth scene",))

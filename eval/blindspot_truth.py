"""Blind-spot flags of a mesh scored against the ground truth of a synthetic session.

Rule (the one the mesh bench, the mesh tests and the eval stage all use):
- The truth is the scene's surface elements (10 cm cells, `gt/scene.ply` faces with their `element` id) and their
  labels (`gt/coverage.npz`: `element_blind`, `element_area_m2`): an element is blind when the LiDAR returns
  that landed on it over the whole session fall below the simulator's returns per m^2.
- An element is **flagged** when a blind vertex of the mesh lies within `radius_m` (0.25 m) of it, distance
  measured to the nearest point of the element's triangles.
- **recall** = flagged blind area / blind area (area-weighted over elements).
- **precision** = blind vertices within `radius_m` of a truly blind element / blind vertices within `radius_m`
  of any true surface (blind vertices farther than that from every element, e.g. on a surface Poisson invented
  outside the room, count for neither).
- F1 = 2 P R / (P + R). A ratio whose denominator is zero is 0 (no blind vertex near the surface: precision 0;
  no blind area: recall 0), as scikit-learn's `zero_division=0`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from limrsf.errors import InputError, require_file
from limrsf.ply import read_ply

TRUTH_RADIUS_M = 0.25
_CHUNK = 20_000  # blind vertices per batch of candidate (vertex, face) pairs: bounds memory


@dataclass(frozen=True)
class BlindSpotTruth:
    """True surface elements: triangles (F, 3, 3) in the map frame (metres), each face's element, and per element
    its area (m^2) and blind label."""

    triangles: np.ndarray
    face_element: np.ndarray
    element_area_m2: np.ndarray
    element_blind: np.ndarray

    @property
    def blind_area_m2(self) -> float:
        return float(self.element_area_m2[self.element_blind].sum())

    @property
    def blind_fraction(self) -> float:
        """Blind share of the true surface area."""
        return self.blind_area_m2 / max(float(self.element_area_m2.sum()), 1e-12)


@dataclass(frozen=True)
class BlindSpotScore:
    precision: float
    recall: float
    f1: float
    blind_vertices: int  # vertices flagged blind
    blind_vertices_near_surface: int  # ... within radius_m of any true element
    blind_vertices_near_blind: int  # ... within radius_m of a truly blind element
    blind_area_m2: float
    flagged_blind_area_m2: float
    radius_m: float

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self)


def read_blindspot_truth(path: str | Path) -> BlindSpotTruth:
    """The truth of a synthetic session: `path` is the session folder or its `gt/` folder."""
    p = Path(path)
    gt = p / "gt" if (p / "gt").is_dir() else p
    scene_ply = require_file(gt / "scene.ply", "ground-truth scene")
    vert, faces, face_cols = read_ply(scene_ply)
    if faces is None or "element" not in face_cols or not {"x", "y", "z"} <= vert.keys():
        raise InputError("not a limrsf ground-truth scene: needs x, y, z and faces with an 'element' property",
                         scene_ply)
    cov_npz = require_file(gt / "coverage.npz", "ground-truth coverage")
    try:
        with np.load(cov_npz) as cov:
            area, blind = np.asarray(cov["element_area_m2"], float), np.asarray(cov["element_blind"], bool)
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"not a limrsf coverage file (element_area_m2, element_blind): {exc}", cov_npz) from exc
    elem = face_cols["element"].astype(np.int64)
    if len(elem) and (elem.min() < 0 or elem.max() >= len(area) or len(area) != len(blind)):
        raise InputError(f"scene elements (0..{elem.max()}) do not match the coverage's {len(area)} elements",
                         cov_npz)
    xyz = np.stack([vert["x"], vert["y"], vert["z"]], axis=1).astype(np.float64)
    return BlindSpotTruth(xyz[faces], elem, area, blind)


def point_triangle_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(N,) Euclidean distance from points p to triangles (a, b, c), all (N, 3): the nearest point of each
    triangle by its Voronoi regions (vertex, edge, face; Ericson, Real-Time Collision Detection 5.1.5)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    bp = p - b
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    cp = p - c
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    denom = va + vb + vc
    safe = np.where(np.abs(denom) > 1e-300, denom, 1.0)
    v, w = vb / safe, vc / safe  # inside the face: barycentric
    q = a + ab * v[:, None] + ac * w[:, None]

    def on_edge(mask, s, t, t_num, t_den):
        # Nearest point on segment s..t at parameter t_num / t_den
        den = np.where(np.abs(t_den) > 1e-300, t_den, 1.0)
        return np.where(mask[:, None], s + (t - s) * np.clip(t_num / den, 0.0, 1.0)[:, None], q)

    q = on_edge((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), b, c, d4 - d3, (d4 - d3) + (d5 - d6))
    q = on_edge((vb <= 0) & (d2 >= 0) & (d6 <= 0), a, c, d2, d2 - d6)
    q = on_edge((vc <= 0) & (d1 >= 0) & (d3 <= 0), a, b, d1, d1 - d3)
    q = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, q)
    q = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, q)
    q = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, q)
    return np.linalg.norm(p - q, axis=1)


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", u, v)


def _near_pairs(points: np.ndarray, truth: BlindSpotTruth, radius_m: float):
    """Yield (point index, face index) pairs whose point-to-triangle distance is <= radius_m."""
    tri = truth.triangles
    centroid = tri.mean(axis=1)
    reach = float(np.linalg.norm(tri - centroid[:, None, :], axis=2).max()) if len(tri) else 0.0
    faces = cKDTree(centroid)
    for start in range(0, len(points), _CHUNK):
        chunk = points[start : start + _CHUNK]
        # Candidates by centroid distance (radius + the largest face's reach), then the exact distance.
        pairs = cKDTree(chunk).sparse_distance_matrix(faces, radius_m + reach, output_type="ndarray")
        i, f = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
        d = point_triangle_distance(chunk[i], tri[f, 0], tri[f, 1], tri[f, 2])
        keep = d <= radius_m
        yield i[keep] + start, f[keep]


def score_blind_vertices(vertices: np.ndarray, blind: np.ndarray, truth: BlindSpotTruth,
                         radius_m: float = TRUTH_RADIUS_M) -> BlindSpotScore:
    """Score a mesh's blind vertices (`vertices` (V, 3) map frame, metres; `blind` (V,) bool) by the rule of the
    module docstring."""
    return score_flag_sets(vertices, [blind], truth, radius_m)[0]


def score_flag_sets(points: np.ndarray, flag_sets: list[np.ndarray], truth: BlindSpotTruth,
                    radius_m: float = TRUTH_RADIUS_M) -> list[BlindSpotScore]:
    """`score_blind_vertices` of several (N,) bool flag sets over the same (N, 3) points (a sweep, or the sets of
    Eq. 12-13 of a cloud): the point-to-element pairs are found once, for the union of the sets."""
    masks = [np.asarray(f, bool) for f in flag_sets]
    union = np.flatnonzero(np.logical_or.reduce(masks)) if masks else np.zeros(0, np.int64)
    pts = np.asarray(points, np.float64)[union]
    pairs_i, pairs_e = [], []
    if len(pts) and len(truth.triangles):
        for i, f in _near_pairs(pts, truth, radius_m):
            pairs_i.append(i)
            pairs_e.append(truth.face_element[f])
    pi = np.concatenate(pairs_i) if pairs_i else np.zeros(0, np.int64)
    pe = np.concatenate(pairs_e) if pairs_e else np.zeros(0, np.int64)
    near_any = np.zeros(len(pts), bool)
    near_any[pi] = True
    near_blind = np.zeros(len(pts), bool)
    near_blind[pi[truth.element_blind[pe]]] = True
    blind_area = truth.blind_area_m2
    out = []
    for m in masks:
        chosen = m[union]  # this set's points among the union's
        flagged = np.zeros(len(truth.element_area_m2), bool)
        flagged[pe[chosen[pi]]] = True
        flagged_area = float(truth.element_area_m2[flagged & truth.element_blind].sum())
        n_any, n_blind = int(near_any[chosen].sum()), int(near_blind[chosen].sum())
        precision, recall = _ratio(n_blind, n_any), _ratio(flagged_area, blind_area)
        out.append(BlindSpotScore(precision, recall, _ratio(2 * precision * recall, precision + recall),
                                  int(chosen.sum()), n_any, n_blind, blind_area, flagged_area, float(radius_m)))
    return out


def _ratio(num: float, den: float) -> float:
    return float(num / den) if den > 0 else 0.0

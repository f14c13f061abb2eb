"""The paper's blind-spot evaluation, Eq. 11-15 (Sec. 3.4), exactly as written.

- Eq. 11, density: rho(p_i) = sum over p_j in P of I(||p_j - p_i|| <= r). The sum runs over every point of P,
  p_i included, so an isolated point has rho = 1.
- Eq. 12, threshold: T = the P-th percentile of {rho(p_i)} (numpy's default linear interpolation between the
  order statistics); G, the low-density points, are those with rho(p_i) < T (strictly: points at T are not in G).
- Eq. 13, mapping: M = the union over blind mesh vertices m_j of {p_i : ||m_j - p_i|| <= r_m}.
- Eq. 14: TP = |M & G|, FP = |M - G|, FN = |G - M|.
- Eq. 15: P = TP / (TP + FP), R = TP / (TP + FN), F1 = 2 P R / (P + R), IoU = TP / (TP + FP + FN). A ratio whose
  denominator is zero is 0 (as limrsf.eval.blindspot_truth and scikit-learn's zero_division=0).

The density radius r: the paper does not give it. Ours is `eval.density_radius_m` = 0.1 m, twice the map's
voxel (`fusion.voxel_size_m` = 5 cm, one point per voxel and surface side). A fully seen flat surface then has
about pi (r / s)^2 ~ 13 points in the ball, so a surface seen half as densely (~6) is told apart from it, while the
ball stays five times smaller than the mapping radius r_m = 0.5 m: density is measured locally, the mapping is
coarse ("relatively large to detect significantly large blind spots", Sec. 4.4). For denser clouds, r of about
two to three point spacings keeps the same meaning (--radius).

Frames: the cloud and the mesh in the same map frame, metres.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from limrsf.eval.neighbours import any_within, radius_counts


def point_density(points: np.ndarray, radius_m: float) -> np.ndarray:
    """Eq. 11: (N,) int32 rho, the points within `radius_m` of each point, itself included."""
    return radius_counts(points, radius_m)


def density_threshold(density: np.ndarray, percentile: float) -> float:
    """Eq. 12: T, the `percentile`-th percentile of the densities (linear interpolation)."""
    return float(np.percentile(density, percentile))


def low_density(density: np.ndarray, threshold: float) -> np.ndarray:
    """G: (N,) bool, rho < T."""
    return np.asarray(density) < threshold


def map_blind_vertices(points: np.ndarray, blind_vertices: np.ndarray, mapping_radius_m: float) -> np.ndarray:
    """Eq. 13: M as an (N,) bool mask of the cloud, the points within `mapping_radius_m` of some blind vertex."""
    return any_within(points, blind_vertices, mapping_radius_m)


def confusion(mapped: np.ndarray, low: np.ndarray) -> tuple[int, int, int]:
    """Eq. 14: (TP, FP, FN) = (|M & G|, |M - G|, |G - M|)."""
    m, g = np.asarray(mapped, bool), np.asarray(low, bool)
    return int(np.count_nonzero(m & g)), int(np.count_nonzero(m & ~g)), int(np.count_nonzero(g & ~m))


def _ratio(num: float, den: float) -> float:
    return float(num / den) if den > 0 else 0.0


def scores(tp: int, fp: int, fn: int) -> tuple[float, float, float, float]:
    """Eq. 15: (precision, recall, F1, IoU)."""
    p, r = _ratio(tp, tp + fp), _ratio(tp, tp + fn)
    return p, r, _ratio(2 * p * r, p + r), _ratio(tp, tp + fp + fn)


@dataclass(frozen=True)
class BlindSpotMetrics:
    """Eq. 11-15 of one cloud and one mesh: the counts, the scores and the parameters (metres, percent)."""

    tp: int
    fp: int
    fn: int
    precision: float
    recall: float
    f1: float
    iou: float
    radius: float  # r of Eq. 11, m
    percentile: float  # P of Eq. 12
    mapping_radius: float  # r_m of Eq. 13, m
    threshold: float  # T of Eq. 12 (points)
    points: int  # |P|
    blind_vertices: int  # |M_blind|
    low_density_points: int  # |G|
    mapped_points: int  # |M|

    def as_dict(self) -> dict[str, float | int]:
        return asdict(self)


@dataclass(frozen=True)
class ProxySets:
    """The per-point sets behind the metrics: rho (Eq. 11), T (Eq. 12), G and M as (N,) masks."""

    density: np.ndarray
    threshold: float
    low: np.ndarray
    mapped: np.ndarray


def metrics_from_sets(sets: ProxySets, radius_m: float, percentile: float, mapping_radius_m: float,
                      blind_vertices: int) -> BlindSpotMetrics:
    """Eq. 14-15 on given G and M."""
    tp, fp, fn = confusion(sets.mapped, sets.low)
    return BlindSpotMetrics(tp, fp, fn, *scores(tp, fp, fn), float(radius_m), float(percentile),
                            float(mapping_radius_m), sets.threshold, len(sets.density), int(blind_vertices),
                            int(np.count_nonzero(sets.low)), int(np.count_nonzero(sets.mapped)))


def evaluate_blindspots(points: np.ndarray, vertices: np.ndarray, blind: np.ndarray, radius_m: float,
                        percentile: float, mapping_radius_m: float, density: np.ndarray | None = None,
                        ) -> tuple[BlindSpotMetrics, ProxySets]:
    """Eq. 11-15 for a cloud (N, 3) and a mesh's vertices (V, 3) with their (V,) blind flags; pass `density`
    (Eq. 11 at `radius_m`) when already computed."""
    rho = point_density(points, radius_m) if density is None else np.asarray(density)
    t = density_threshold(rho, percentile) if len(rho) else float("nan")
    blind_v = np.asarray(vertices, np.float64)[np.asarray(blind, bool)]
    sets = ProxySets(rho, t, low_density(rho, t), map_blind_vertices(points, blind_v, mapping_radius_m))
    return metrics_from_sets(sets, radius_m, percentile, mapping_radius_m, len(blind_v)), sets

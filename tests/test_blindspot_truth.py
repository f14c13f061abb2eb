"""The truth-scoring rule of limrsf.eval.blindspot_truth on hand-made surfaces, and on a real session's truth."""

from __future__ import annotations

import numpy as np
import pytest

from limrsf.errors import InputError
from limrsf.eval.blindspot_truth import (
    BlindSpotTruth, point_triangle_distance, read_blindspot_truth, score_blind_vertices, score_flag_sets,
)
from limrsf.ply import read_ply


def square(x0: float, y0: float, size: float) -> np.ndarray:
    """Two triangles (2, 3, 3) of the square [x0, x0+size] x [y0, y0+size] on z = 0."""
    a, b, c, d = ([x0, y0, 0], [x0 + size, y0, 0], [x0 + size, y0 + size, 0], [x0, y0 + size, 0])
    return np.array([[a, b, c], [a, c, d]], float)


def truth_of(squares: list[tuple[float, float, float, bool]]) -> BlindSpotTruth:
    """One element per square (x0, y0, size, blind)."""
    tri = np.concatenate([square(x, y, s) for x, y, s, _ in squares])
    return BlindSpotTruth(tri, np.repeat(np.arange(len(squares)), 2),
                          np.array([s * s for _, _, s, _ in squares]), np.array([b for *_, b in squares]))


def test_point_triangle_distance_matches_dense_sampling():
    rng = np.random.default_rng(3)
    a, b, c = rng.normal(size=(3, 200, 3))
    p = rng.normal(size=(200, 3)) * 2
    d = point_triangle_distance(p, a, b, c)
    # Dense barycentric samples of each triangle: the exact distance is a lower bound within the sampling step.
    s = np.linspace(0, 1, 121)
    u, v = np.meshgrid(s, s)
    keep = u + v <= 1
    u, v = u[keep], v[keep]
    samples = a[:, None] + (b - a)[:, None] * u[None, :, None] + (c - a)[:, None] * v[None, :, None]
    brute = np.linalg.norm(samples - p[:, None], axis=2).min(axis=1)
    assert np.all(d <= brute + 1e-9)
    assert np.max(brute - d) < 0.05  # sampling step of the largest triangle


def test_vertex_within_radius_of_the_element_edge_flags_it():
    # The element is 10 cm; the vertex is 0.24 m from its nearest edge but 0.29 m from its centre.
    truth = truth_of([(0.0, 0.0, 0.1, True), (5.0, 0.0, 0.1, False)])
    s = score_blind_vertices(np.array([[0.34, 0.05, 0.0]]), np.array([True]), truth)
    assert (s.precision, s.recall, s.f1) == (1.0, 1.0, 1.0)
    s = score_blind_vertices(np.array([[0.36, 0.05, 0.0]]), np.array([True]), truth)
    assert (s.precision, s.recall, s.f1, s.blind_vertices_near_surface) == (0.0, 0.0, 0.0, 0)


def test_height_above_the_surface_counts():
    truth = truth_of([(0.0, 0.0, 0.1, True)])
    assert score_blind_vertices(np.array([[0.05, 0.05, 0.249]]), np.array([True]), truth).recall == 1.0
    assert score_blind_vertices(np.array([[0.05, 0.05, 0.251]]), np.array([True]), truth).recall == 0.0


def test_recall_is_area_weighted():
    truth = truth_of([(0.0, 0.0, 1.0, True), (10.0, 0.0, np.sqrt(3.0), True)])  # 1 m^2 and 3 m^2, both blind
    s = score_blind_vertices(np.array([[10.5, 0.5, 0.1]]), np.array([True]), truth)
    assert s.recall == pytest.approx(0.75)
    assert s.blind_area_m2 == pytest.approx(4.0) and s.flagged_blind_area_m2 == pytest.approx(3.0)


def test_precision_counts_only_vertices_near_the_surface():
    truth = truth_of([(0.0, 0.0, 0.1, True), (5.0, 0.0, 0.1, False)])
    v = np.array([[0.05, 0.05, 0.1],  # near the blind element: true positive
                  [5.05, 0.05, 0.1],  # near the seen element: false positive
                  [2.5, 0.0, 3.0],  # far from every surface: neither
                  [2.5, 0.0, 0.0]])  # not blind: ignored
    s = score_blind_vertices(v, np.array([True, True, True, False]), truth)
    assert s.precision == pytest.approx(0.5) and s.recall == 1.0
    assert (s.blind_vertices, s.blind_vertices_near_surface, s.blind_vertices_near_blind) == (3, 2, 1)
    assert s.f1 == pytest.approx(2 * 0.5 / 1.5)


def test_a_vertex_near_blind_and_seen_elements_is_a_true_positive():
    truth = truth_of([(0.0, 0.0, 0.1, True), (0.1, 0.0, 0.1, False)])
    s = score_blind_vertices(np.array([[0.1, 0.05, 0.0]]), np.array([True]), truth)
    assert s.precision == 1.0 and s.recall == 1.0


def test_no_blind_vertex_scores_zero():
    truth = truth_of([(0.0, 0.0, 0.1, True)])
    s = score_blind_vertices(np.zeros((3, 3)), np.zeros(3, bool), truth)
    assert (s.precision, s.recall, s.f1, s.blind_vertices) == (0.0, 0.0, 0.0, 0)


def test_many_vertices_are_scored_in_batches():
    # More blind vertices than one batch: every batch must count, not only the first.
    truth = truth_of([(0.0, 0.0, 0.1, True), (100.0, 0.0, 0.1, True)])
    v = np.zeros((45_000, 3))
    v[:, 2] = 5.0  # far from everything
    v[-1] = [100.05, 0.05, 0.0]  # the last batch holds the only hit
    s = score_blind_vertices(v, np.ones(len(v), bool), truth)
    assert s.recall == pytest.approx(0.5) and s.blind_vertices_near_blind == 1


def test_flag_sets_score_as_each_set_alone():
    # Overlapping sets over the same points, one empty: each must score exactly as alone, not as the union.
    truth = truth_of([(0.0, 0.0, 0.1, True), (5.0, 0.0, 0.1, False), (10.0, 0.0, 0.2, True)])
    v = np.array([[0.05, 0.05, 0.1], [5.05, 0.05, 0.0], [10.1, 0.1, 0.0], [2.5, 0.0, 3.0]])
    sets = [np.array([True, False, False, False]), np.array([True, True, False, True]),
            np.array([False, True, True, False]), np.zeros(4, bool)]
    got = score_flag_sets(v, sets, truth)
    assert got == [score_blind_vertices(v, s, truth) for s in sets]
    assert [g.recall for g in got] == [pytest.approx(0.2), pytest.approx(0.2), pytest.approx(0.8), 0.0]


def test_session_truth_scores_its_own_blind_samples(small_session):
    truth = read_blindspot_truth(small_session)
    assert read_blindspot_truth(small_session / "gt").triangles.shape == truth.triangles.shape
    assert 0.0 < truth.blind_fraction < 1.0
    pts, _, _ = read_ply(small_session / "gt" / "coverage_points.ply")
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], axis=1)
    s = score_blind_vertices(xyz, pts["blind"] == 1, truth)
    # Samples lie on their elements (400 per m^2, ~4 per element): every blind element has one within 0.25 m.
    assert s.precision == 1.0
    assert s.recall > 0.999


def test_missing_truth_is_named(tmp_path):
    (tmp_path / "gt").mkdir()
    with pytest.raises(InputError, match=r"gt/scene.ply: no such ground-truth scene$"):
        read_blindspot_truth(tmp_path)
    (tmp_path / "gt" / "scene.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")
    with pytest.raises(InputError, match=r"gt/scene.ply: not a limrsf ground-truth scene"):
        read_blindspot_truth(tmp_path)

"""Sweeps of the blind-spot evaluation (limrsf.eval.sweeps) on a hand-made plane: each point equal to Eq. 11-15
computed directly, the truth scores of the set each parameter moves, and the best setting."""

from __future__ import annotations

import numpy as np
import pytest

from limrsf.eval.blindspot_metrics import evaluate_blindspots
from limrsf.eval.blindspot_truth import BlindSpotTruth, score_blind_vertices
from limrsf.eval.sweeps import best, sweep_blindspots
from limrsf.mesh.blindspots import density_rule
from limrsf.mesh.types import Mesh


def square(x0: float, y0: float, size: float) -> np.ndarray:
    a, b, c, d = ([x0, y0, 0], [x0 + size, y0, 0], [x0 + size, y0 + size, 0], [x0, y0 + size, 0])
    return np.array([[a, b, c], [a, c, d]], float)


@pytest.fixture(scope="module")
def plane():
    """A 4 x 2 m floor in 0.5 m elements, the right half truly blind: the cloud is dense on the left (1 point
    per 2 cm) and sparse on the right (1 per 8 cm); the mesh is a 10 cm grid whose `density` falls to the right."""
    g = np.arange(0, 2, 0.02)
    left = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    h = np.arange(0, 2, 0.08)
    right = np.stack(np.meshgrid(h + 2.0, h), -1).reshape(-1, 2)
    pts = np.concatenate([left, right])
    pts = np.concatenate([pts, np.zeros((len(pts), 1))], axis=1)
    gx, gy = np.meshgrid(np.arange(0, 4.0, 0.1) + 0.05, np.arange(0, 2.0, 0.1) + 0.05)
    v = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    density = 10.0 - 2.0 * v[:, 0] + np.random.default_rng(0).normal(0, 0.3, len(v))
    mesh = Mesh(v, np.zeros((0, 3), np.int64), None, {"blind": v[:, 0] > 2.5, "density": density})
    corners = [(x, y) for x in np.arange(0, 4, 0.5) for y in np.arange(0, 2, 0.5)]
    truth = BlindSpotTruth(np.concatenate([square(x, y, 0.5) for x, y in corners]),
                           np.repeat(np.arange(len(corners)), 2), np.full(len(corners), 0.25),
                           np.array([x >= 2.0 for x, _ in corners]))
    return pts, mesh, truth


def test_each_point_is_eq_11_15_of_its_setting(plane):
    pts, mesh, truth = plane
    sweep = sweep_blindspots(pts, mesh, truth=truth, percentiles=(40, 60), mapping_radii=(0.25, 1.0),
                             density_thresholds=(0.2, 0.5))
    assert [(s.parameter, s.value) for s in sweep] == [
        ("percentile", 40), ("percentile", 60), ("mapping_radius", 0.25), ("mapping_radius", 1.0),
        ("density_threshold", 0.2), ("density_threshold", 0.5)]
    blind = mesh.properties["blind"]
    for s in sweep:
        p = s.value if s.parameter == "percentile" else 60.0
        rm = s.value if s.parameter == "mapping_radius" else 0.5
        b = density_rule(mesh.properties["density"], s.value, "minmax") if s.parameter == "density_threshold" else blind
        m, sets = evaluate_blindspots(pts, mesh.vertices, b, 0.1, p, rm)
        assert s.proxy == m
        flags = {"percentile": (pts, sets.low), "mapping_radius": (pts, sets.mapped),
                 "density_threshold": (mesh.vertices, b)}[s.parameter]
        assert s.truth == score_blind_vertices(*flags, truth)


def test_the_sweeps_move_what_they_should(plane):
    pts, mesh, truth = plane
    sweep = sweep_blindspots(pts, mesh, truth=truth)
    by = lambda name: [s for s in sweep if s.parameter == name]
    g = [s.proxy.low_density_points for s in by("percentile")]
    assert g == sorted(g) and g[0] < g[-1]
    assert len({s.proxy.mapped_points for s in by("percentile")}) == 1  # P moves G only
    mapped = [s.proxy.mapped_points for s in by("mapping_radius")]
    assert mapped == sorted(mapped) and mapped[0] < mapped[-1]
    blind = [s.proxy.blind_vertices for s in by("density_threshold")]
    assert blind == sorted(blind) and blind[0] < blind[-1]
    # The sparse half is the truly blind one: every sparse point is in G, so G recalls all the blind area at
    # every P, and G grows into the dense half as P grows (its precision falls); M's precision falls as r_m
    # reaches into the seen half; the detector's recall grows with its threshold (the precision-recall curve).
    assert all(s.truth.recall == 1.0 for s in by("percentile"))
    prec = [s.truth.precision for s in by("percentile")]
    assert prec == sorted(prec, reverse=True) and prec[0] > prec[-1]
    prec = [s.truth.precision for s in by("mapping_radius")]
    assert prec == sorted(prec, reverse=True) and prec[0] > prec[-1]
    rec = [s.truth.recall for s in by("density_threshold")]
    assert rec == sorted(rec) and rec[0] < rec[-1]
    b = best(sweep, "density_threshold")
    assert b.truth.f1 == max(s.truth.f1 for s in by("density_threshold"))
    assert best(sweep, "percentile", "proxy").proxy.f1 == max(s.proxy.f1 for s in by("percentile"))

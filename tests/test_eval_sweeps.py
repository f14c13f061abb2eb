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


# ---- the Poisson-depth sweep (limrsf.eval.depth_sweep) and the choice over seeds ----------------------------------

def box_cloud(dense_m: float = 0.02, sparse_m: float = 0.08, size=(2.0, 1.5, 1.0)) -> np.ndarray:
    """A closed 2 x 1.5 x 1 m box sampled on a grid (2 mm noise): the x = 0 wall every `sparse_m`, the rest every
    `dense_m`."""
    rng = np.random.default_rng(0)
    out = []
    for axis in range(3):
        for val in (0.0, size[axis]):
            step = sparse_m if (axis, val) == (0, 0.0) else dense_m
            a, b = [k for k in range(3) if k != axis]
            u, v = np.meshgrid(np.arange(0, size[a], step) + step / 2, np.arange(0, size[b], step) + step / 2)
            p = np.zeros((u.size, 3))
            p[:, a], p[:, b], p[:, axis] = u.ravel(), v.ravel(), val
            out.append(p + rng.normal(0, 0.002, p.shape))
    return np.concatenate(out)


def box_truth(size=(2.0, 1.5, 1.0)) -> BlindSpotTruth:
    """The box's six faces, one element each (two triangles), the x = 0 wall truly blind."""
    tris, blind, area = [], [], []
    for axis in range(3):
        for val in (0.0, size[axis]):
            a, b = [k for k in range(3) if k != axis]
            c = np.zeros((4, 3))
            c[:, a] = [0, size[a], size[a], 0]
            c[:, b] = [0, 0, size[b], size[b]]
            c[:, axis] = val
            tris += [c[[0, 1, 2]], c[[0, 2, 3]]]
            blind.append((axis, val) == (0, 0.0))
            area.append(size[a] * size[b])
    return BlindSpotTruth(np.array(tris), np.repeat(np.arange(6), 2), np.array(area), np.array(blind))


SENSOR = np.array([[0.8, 0.75, 0.5], [1.2, 0.75, 0.5]])  # inside the box: normals face inwards


@pytest.fixture(scope="module")
def box_sweep():
    from limrsf.eval.depth_sweep import sweep_poisson_depth
    from limrsf.mesh.types import Cloud

    pts, truth = box_cloud(), box_truth()
    seen = []
    res = sweep_poisson_depth(Cloud(pts), (5, 6), truth=truth, sensor_path=SENSOR, percentiles=(40, 60),
                              mapping_radii=(0.25, 0.5), density_thresholds=(0.3, 0.8), keep_meshes=True,
                              on_depth=seen.append)
    return pts, truth, res, seen


def test_depth_sweep_meshes_each_depth(box_sweep):
    pts, truth, res, seen = box_sweep
    assert [p.depth for p in res] == [5, 6] and seen == res
    assert all(p.mesh.n_vertices == p.vertices and p.mesh.n_triangles == p.triangles for p in res)
    # One octree level finer: the closed box's surface is cut into cells half as wide, about 4 x the vertices
    assert res[1].vertices > 2 * res[0].vertices
    assert res[1].memory_estimate_gb > res[0].memory_estimate_gb > 0


def test_each_depth_is_eq_6_and_eq_11_15_of_its_own_mesh(box_sweep):
    from limrsf.config import Config
    from limrsf.eval.depth_sweep import fast_detector, prepare_cloud
    from limrsf.mesh.types import Cloud

    pts, truth, res, _ = box_sweep
    m = Config().mesh
    prepared = prepare_cloud(Cloud(pts), m, True, SENSOR)
    for p in res:
        mesh = p.mesh
        blind = density_rule(mesh.properties["density"], 0.3, "minmax")
        assert np.array_equal(mesh.properties["blind"], blind) and blind.any()
        assert (p.paper.parameter, p.paper.value) == ("poisson_depth", p.depth)
        assert p.paper.proxy == evaluate_blindspots(pts, mesh.vertices, blind, 0.1, 60.0, 0.5)[0]
        assert p.paper.truth == score_blind_vertices(mesh.vertices, blind, truth)
        at_03 = next(s for s in p.sweep if s.parameter == "density_threshold" and s.value == 0.3)
        assert (at_03.proxy, at_03.truth) == (p.paper.proxy, p.paper.truth)
        fm = fast_detector(mesh, prepared, m)
        assert p.fast.proxy == evaluate_blindspots(pts, fm.vertices, fm.properties["blind"], 0.1, 60.0, 0.5)[0]
        assert p.fast.truth == score_blind_vertices(fm.vertices, fm.properties["blind"], truth)
        for s in [p.paper, p.fast, *p.sweep]:
            for x in (s.proxy.precision, s.proxy.recall, s.proxy.f1, s.proxy.iou, s.truth.precision,
                      s.truth.recall, s.truth.f1):
                assert 0.0 <= x <= 1.0
    # G (the P sweep) is the cloud's alone: the same at every depth
    g = [[(s.proxy.low_density_points, s.truth) for s in p.sweep if s.parameter == "percentile"] for p in res]
    assert g[0] == g[1] and len(g[0]) == 2


def test_the_density_rule_flags_the_sparse_wall(box_sweep):
    """Poisson's octree is shallowest where the samples are sparsest: every blind vertex is on the x = 0 wall,
    the truly blind one, so the detector's truth precision is 1."""
    _, _, res, _ = box_sweep
    for p in res:
        b = p.mesh.properties["blind"]
        assert np.all(p.mesh.vertices[b, 0] < 0.1)
        assert p.paper.truth.precision == 1.0 and 0.0 < p.paper.truth.recall <= 1.0


def test_depth_sweep_refuses_a_depth_over_the_memory_cap():
    import dataclasses

    from limrsf.config import Config
    from limrsf.errors import MeshError
    from limrsf.eval.depth_sweep import sweep_poisson_depth
    from limrsf.mesh.types import Cloud

    cfg = Config()
    cfg = dataclasses.replace(cfg, mesh=dataclasses.replace(cfg.mesh, max_memory_gb=0.6))
    seen = []
    with pytest.raises(MeshError, match="Poisson depth 12"):  # 5 is under 0.6 GB, 12 over: refused before either runs
        sweep_poisson_depth(Cloud(box_cloud()), (5, 12), cfg, sensor_path=SENSOR, on_depth=seen.append)
    assert seen == []


def _point(value: float, proxy_f1: float, truth_f1: float):
    from limrsf.eval.blindspot_metrics import BlindSpotMetrics
    from limrsf.eval.blindspot_truth import BlindSpotScore
    from limrsf.eval.sweeps import SweepPoint

    m = BlindSpotMetrics(0, 0, 0, proxy_f1, proxy_f1, proxy_f1, 0.0, 0.1, 60.0, 0.5, 1.0, 1, 1, 0, 0)
    s = BlindSpotScore(truth_f1, truth_f1, truth_f1, 0, 0, 0, 1.0, 0.0, 0.25)
    return SweepPoint("density_threshold", value, m, s)


def test_choose_setting_by_the_mean_over_seeds():
    from limrsf.eval.sweeps import choose_setting, mean_scores

    seeds = [{0.3: _point(0.3, 0.9, 0.2), 0.6: _point(0.6, 0.1, 0.6), 0.9: _point(0.9, 0.5, 0.5)},
             {0.3: _point(0.3, 0.7, 0.4), 0.6: _point(0.6, 0.3, 0.2), 0.9: _point(0.9, 0.5, 0.5), 1.0: _point(1, 1, 1)}]
    t = mean_scores(seeds, "truth")
    assert list(t) == [0.3, 0.6, 0.9]  # 1.0 is not scored on every seed
    assert t[0.3] == pytest.approx((0.3, 0.3, 0.3)) and t[0.6] == pytest.approx((0.4, 0.4, 0.4))
    assert choose_setting(seeds, "truth") == 0.9  # means 0.3, 0.4, 0.5
    assert choose_setting(seeds, "proxy") == 0.3  # means 0.8, 0.2, 0.5
    tie = [{"a": _point(0, 0.5, 0.5), "b": _point(1, 0.5, 0.5)}]
    assert choose_setting(tie, "truth") == "a"


def test_fast_detector_is_the_mesh_stages_prune_and_label(box_sweep):
    """fast_detector on a Poisson mesh gives the blind vertices limrsf mesh's fast mode gives on it."""
    from limrsf.config import Config
    from limrsf.eval.depth_sweep import fast_detector, prepare_cloud
    from limrsf.mesh import pipeline
    from limrsf.mesh.blindspots import parse_rules
    from limrsf.mesh.types import Cloud

    pts, _, res, _ = box_sweep
    m = Config().mesh
    prepared = prepare_cloud(Cloud(pts), m, True, SENSOR)
    mesh = res[1].mesh
    steps = pipeline._Steps(False)
    pruned, support = pipeline._prune(mesh, prepared, m, steps)
    full, _ = pipeline._label(pruned, prepared, m, parse_rules(m.rules), False, steps, [], support)
    fm = fast_detector(mesh, prepared, m)
    assert np.array_equal(fm.vertices, full.vertices)
    assert np.array_equal(fm.properties["blind"], full.properties["blind"]) and full.properties["blind"].any()

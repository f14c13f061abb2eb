"""Eq. 11-15 of the paper (limrsf.eval.blindspot_metrics) on hand-checked tiny clouds and Table 4.4.1's counts, the
two neighbour backends against brute force, and the truth table of `run_blindspots` on a simulated session."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

import limrsf.eval.neighbours as nb
from limrsf.config import Config, apply_overrides
from limrsf.errors import EvalError
from limrsf.eval.blindspot_eval import run_blindspots
from limrsf.eval.blindspot_metrics import (
    confusion, density_threshold, evaluate_blindspots, low_density, map_blind_vertices, point_density, scores,
)
from limrsf.mesh.io import write_mesh_ply
from limrsf.mesh.types import Mesh
from limrsf.ply import read_ply, write_ply
from limrsf.provenance import write_provenance

BACKENDS = ["numba", "ckdtree"]


@pytest.fixture(params=BACKENDS)
def backend(request, monkeypatch):
    """Run a test with the compiled cell list and with the cKDTree fallback."""
    if request.param == "numba":
        pytest.importorskip("numba")
        monkeypatch.setattr(nb, "_KERNEL", False)  # looked up again
        assert nb.backend() == "numba cell list"
    else:
        monkeypatch.setattr(nb, "_KERNEL", None)
        assert nb.backend() == "scipy cKDTree"
    return request.param


# ---- Eq. 15 against Table 4.4.1 ------------------------------------------------------------------------------------

def test_table_4_4_1_from_its_counts():
    p, r, f1, iou = scores(1_333_390, 701_158, 152_182)
    # The table's four decimals; 0.7576 (not the text's 0.7556) is what its P and R give.
    assert (round(iou, 4), round(p, 4), round(r, 4), round(f1, 4)) == (0.6098, 0.6554, 0.8976, 0.7576)


def test_scores_by_hand_and_zero_denominators():
    assert scores(2, 2, 6) == (0.5, 0.25, pytest.approx(1 / 3), 0.2)
    assert scores(0, 0, 5) == (0.0, 0.0, 0.0, 0.0)  # no blind vertex: M empty
    assert scores(0, 0, 0) == (0.0, 0.0, 0.0, 0.0)


# ---- Eq. 11: the count includes the point itself ----------------------------------------------------------------

def test_density_counts_the_point_itself_and_the_radius_is_inclusive(backend):
    # Points on a line 0.5 m apart (exact in binary): at r = 0.5 the neighbours at exactly r count.
    line = np.array([[0.0, 0, 0], [0.5, 0, 0], [1.0, 0, 0], [3.0, 0, 0]])
    assert point_density(line, 0.5).tolist() == [2, 3, 2, 1]
    assert point_density(line, 0.499).tolist() == [1, 1, 1, 1]
    assert point_density(line, 1.0).tolist() == [3, 3, 3, 1]


def test_duplicate_points_count_each(backend):
    pts = np.array([[1.0, 2, 3]] * 4 + [[9.0, 9, 9]])
    assert point_density(pts, 0.1).tolist() == [4, 4, 4, 4, 1]


def test_density_matches_brute_force(backend):
    # A lattice with spacing equal to the radius (distances exactly r) plus jittered points, over many cells.
    rng = np.random.default_rng(11)
    g = np.stack(np.meshgrid(*[np.arange(6) * 0.25] * 3, indexing="ij"), -1).reshape(-1, 3)
    pts = np.concatenate([g, rng.uniform(-0.2, 1.5, (1500, 3))])
    r = 0.25
    d = pts[:, None, :] - pts[None, :, :]
    brute = ((d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2]) <= r * r).sum(axis=1)
    assert np.array_equal(point_density(pts, r), brute)


def test_any_within_matches_brute_force(backend):
    rng = np.random.default_rng(12)
    data = rng.integers(0, 16, (300, 3)) * 0.25  # exact in binary: data + 0.5 is exactly r_m away
    q = np.concatenate([rng.uniform(-1, 5, (3000, 3)), data + [0.5, 0, 0]])
    r = 0.5
    d = q[:, None, :] - data[None, :, :]
    brute = ((d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2]) <= r * r).any(axis=1)
    got = map_blind_vertices(q, data, r)
    assert np.array_equal(got, brute)
    assert got[-len(data):].all() and 0.05 < got.mean() < 0.95


# ---- Eq. 12: percentile with ties, strict "<" ---------------------------------------------------------------------

def test_threshold_is_numpy_linear_percentile_by_hand():
    # 60th percentile of 5 values: position 0.6 * 4 = 2.4 between the sorted 3rd and 4th.
    assert density_threshold(np.array([5, 1, 4, 2, 3]), 60) == pytest.approx(3.4)
    assert low_density(np.array([5, 1, 4, 2, 3]), 3.4).tolist() == [False, True, False, True, True]


def test_ties_at_the_percentile_are_not_low_density():
    # Sorted 1, 2, 2, 2, 5: position 2.4 lies between two 2s, so T = 2 and only the 1 is below it.
    rho = np.array([2, 1, 5, 2, 2])
    t = density_threshold(rho, 60)
    assert t == 2.0
    assert low_density(rho, t).tolist() == [False, True, False, False, False]
    # Sorted 1, 1, 3, 3, 3: T = 3 (a tie), G the two 1s; at P = 40 (position 1.6) T = 1 + 0.6 * 2 = 2.2.
    rho = np.array([3, 1, 3, 1, 3])
    assert density_threshold(rho, 60) == 3.0 and low_density(rho, 3.0).sum() == 2
    assert density_threshold(rho, 40) == pytest.approx(2.2)


# ---- Eq. 13-14 on a tiny cloud ------------------------------------------------------------------------------------

def tiny_cloud() -> np.ndarray:
    """A cluster of 4 coincident points at the origin (rho 4), a pair 0.05 m apart at x = 2 (rho 2), and three
    lone points at x = 4, 6, 8 (rho 1) for r = 0.1."""
    return np.array([[0.0, 0, 0]] * 4 + [[2.0, 0, 0], [2.05, 0, 0], [4.0, 0, 0], [6.0, 0, 0], [8.0, 0, 0]])


def test_each_equation_on_a_tiny_cloud(backend):
    pts = tiny_cloud()
    verts = np.array([[0.0, 0, 0.5], [4.0, 0.3, 0.0], [7.0, 0, 0], [2.0, 0, 0]])
    blind = np.array([True, True, True, False])  # the vertex at the pair is not blind
    m, sets = evaluate_blindspots(pts, verts, blind, radius_m=0.1, percentile=60, mapping_radius_m=0.5)
    assert sets.density.tolist() == [4, 4, 4, 4, 2, 2, 1, 1, 1]
    # Sorted 1 1 1 2 2 4 4 4 4: position 0.6 * 8 = 4.8 between 2 and 4: T = 2 + 0.8 * 2 = 3.6.
    assert m.threshold == pytest.approx(3.6)
    assert sets.low.tolist() == [False] * 4 + [True] * 5
    # M: the cluster (0.5 m below a blind vertex, at exactly r_m) and x = 4 (0.3 m); x = 6 and 8 are 1 m away.
    assert sets.mapped.tolist() == [True] * 4 + [False, False, True, False, False]
    assert (m.tp, m.fp, m.fn) == (1, 4, 4)
    assert (m.precision, m.recall, m.iou) == (0.2, 0.2, pytest.approx(1 / 9))
    assert m.f1 == pytest.approx(0.2)
    assert (m.points, m.blind_vertices, m.low_density_points, m.mapped_points) == (9, 3, 5, 5)


def test_confusion_by_hand():
    mapped = np.array([1, 1, 0, 0, 1], bool)
    low = np.array([1, 0, 1, 0, 1], bool)
    assert confusion(mapped, low) == (2, 1, 1)


def test_no_blind_vertex_gives_zero_scores_and_a_warning(tmp_path):
    cloud, mesh = files(tmp_path, tiny_cloud(), np.array([[0.0, 0, 0], [8.0, 0, 0], [4.0, 1.0, 0]]),
                        np.zeros(3, bool))
    res = run_blindspots(cloud, mesh)
    m = res.metrics
    assert (m.tp, m.fp, m.fn, m.mapped_points) == (0, 0, 5, 0)
    assert (m.precision, m.recall, m.f1, m.iou) == (0.0, 0.0, 0.0, 0.0)
    assert any("no blind vertex" in w for w in res.warnings)


# ---- reading files and bad input ------------------------------------------------------------------------------------

def files(tmp_path, points: np.ndarray, vertices: np.ndarray, blind: np.ndarray | None, name: str = "m"):
    cloud = tmp_path / f"{name}_cloud.ply"
    write_ply(cloud, {k: points[:, i].astype(np.float32) for i, k in enumerate("xyz")})
    tri = np.arange(len(vertices) - len(vertices) % 3).reshape(-1, 3)
    props = {} if blind is None else {"blind": blind}
    mesh = tmp_path / f"{name}_mesh.ply"
    write_mesh_ply(mesh, Mesh(vertices, tri, None, props))
    return cloud, mesh


def test_files_give_the_arrays_result_and_json_keys(tmp_path):
    pts = tiny_cloud()
    verts = np.array([[0.0, 0, 0.5], [4.0, 0.3, 0.0], [7.0, 0, 0], [2.0, 0, 0], [8, 0, 0], [8, 1, 0]])
    blind = np.array([True, True, True, False, False, False])
    cloud, mesh = files(tmp_path, pts, verts, blind)
    res = run_blindspots(cloud, mesh, Config(), json_path=tmp_path / "m.json")
    assert (res.metrics.tp, res.metrics.fp, res.metrics.fn) == (1, 4, 4)
    data = json.loads((tmp_path / "m.json").read_text())
    for k in ("tp", "fp", "fn", "precision", "recall", "f1", "iou", "radius", "percentile", "mapping_radius",
              "threshold"):
        assert k in data
    assert (data["radius"], data["percentile"], data["mapping_radius"]) == (0.1, 60.0, 0.5)
    assert (tmp_path / "m.json.provenance.toml").is_file() or any(tmp_path.glob("m*.provenance.toml"))


def test_bad_input_is_an_eval_error_naming_the_file(tmp_path):
    pts = tiny_cloud()
    verts = np.array([[0.0, 0, 0.5], [4.0, 0.3, 0.0], [7.0, 0, 0]])
    cloud, mesh = files(tmp_path, pts, verts, None, "noblind")
    with pytest.raises(EvalError, match="no 'blind' vertex property") as e:
        run_blindspots(cloud, mesh)
    assert str(mesh) in str(e.value)
    cloud, mesh = files(tmp_path, pts, verts + 100.0, np.ones(3, bool), "apart")
    with pytest.raises(EvalError, match=r"do not overlap .*cloud box \[.*mesh .* box \["):
        run_blindspots(cloud, mesh)
    cloud, mesh = files(tmp_path, pts, verts * 1000.0, np.ones(3, bool), "mm")
    with pytest.raises(EvalError, match=r"differ 875 times in size .*cloud box \[0..8, 0..0, 0..0\] m"):
        run_blindspots(cloud, mesh)
    nan = pts.copy()
    nan[2, 1] = np.nan
    cloud, mesh = files(tmp_path, nan, verts, np.ones(3, bool), "nan")
    with pytest.raises(EvalError, match="1 of 9 points have NaN"):
        run_blindspots(cloud, mesh)
    cloud, mesh = files(tmp_path, np.zeros((0, 3)), verts, np.ones(3, bool), "empty")
    with pytest.raises(EvalError, match="the cloud has no points"):
        run_blindspots(cloud, mesh)


# ---- item 2: against the truth of a simulated session ------------------------------------------------------------

@pytest.fixture(scope="module")
def truth_case(small_session, tmp_path_factory):
    """A cloud that is sparse exactly where the session is truly blind (all seen truth samples, a fifth of the
    blind ones) and a mesh whose blind vertices are the truly blind samples of one half of the room."""
    tmp = tmp_path_factory.mktemp("truth")
    v, _, _ = read_ply(small_session / "gt" / "coverage_points.ply")
    xyz = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)
    truly = v["blind"] == 1
    rng = np.random.default_rng(5)
    keep = ~truly | (rng.random(len(xyz)) < 0.2)
    pts = xyz[keep]
    half = xyz[:, 0] < np.median(xyz[:, 0])
    blind = truly & half
    cloud, mesh = files(tmp, pts, xyz, blind, "truth")
    write_provenance(cloud, Config(), [small_session], stage="test")
    return cloud, mesh, small_session, truly, half


def test_truth_table_scores_detector_and_the_papers_yardstick(truth_case):
    cloud, mesh, session, truly, half = truth_case
    # P = 5: the cloud's blind samples are about 6 % of it, so G should be about them.
    cfg = apply_overrides(Config(), {"eval": {"percentile": 5.0}}, "test")
    res = run_blindspots(cloud, mesh, cfg, truth=session / "gt")
    rows = {r.name: r for r in res.truth_rows}
    assert list(rows) == ["detector", "low_density", "mapped"]
    det = rows["detector"].score
    # Blind vertices are truly blind samples: precision 1; they cover about half the blind area.
    assert det.precision == 1.0
    assert 0.3 < det.recall < 0.7
    assert rows["detector"].flagged == int((truly & half).sum())
    # G (rho < T) of a cloud sparse where blind holds mostly truly blind points.
    g = rows["low_density"].score
    assert g.precision > 0.7 and g.recall > 0.85  # measured 0.815 and 0.946 (seed 101)
    assert rows["low_density"].flagged == res.metrics.low_density_points
    assert rows["mapped"].flagged == res.metrics.mapped_points
    rep = res.report()
    assert rep["truth_precision"] == det.precision and set(rep["truth"]) == set(rows)
    text = "\n".join(res.summary_lines())
    assert "against the truth" in text and "G: sparse cloud points" in text


def test_truth_of_another_session_is_refused(truth_case, tmp_path):
    cloud, mesh, session, *_ = truth_case
    other = tmp_path / "other"
    shutil.copytree(session / "gt", other / "gt")
    shutil.copy(session / "session.yaml", other / "session.yaml")
    (other / "session.yaml").write_text((other / "session.yaml").read_text().replace("seed: 101", "seed: 102"))
    with pytest.raises(EvalError, match="is the truth of another session"):
        run_blindspots(cloud, mesh, truth=other / "gt")

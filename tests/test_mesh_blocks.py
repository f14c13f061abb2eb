"""mesh.blocks: the map re-meshed by columns, only where it changed, on the small room colourised with its true
poses (the map `limrsf live` keeps, 0.05 m voxels), against the whole-map mesh stage and the blind-spot truth."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from limrsf.config import Config, apply_overrides
from limrsf.mesh.types import Cloud, Mesh

LIVE = {"mesh": {"fast_cell_m": 0.12}}  # the live versions' cell (live.fast_cell_m)


def _cfg() -> Config:
    return apply_overrides(Config(), LIVE, "test")


@pytest.fixture(scope="module")
def room(small_session, tmp_path_factory):
    """(cloud, trajectory, truth) of the small room's map, map frame = the truth's."""
    from limrsf.eval.blindspot_truth import read_blindspot_truth
    from limrsf.fusion import colorize_session
    from limrsf.mesh.io import read_cloud
    from limrsf.trajectory import read_tum

    gt = small_session / "gt"
    out = tmp_path_factory.mktemp("blocks") / "colored.ply"
    traj = read_tum(gt / "trajectory.tum")
    colorize_session(small_session, gt / "camera.yaml", gt / "extrinsics.yaml", poses=traj, out=out, cfg=Config(),
                     show_progress=False)
    return read_cloud(out), traj, read_blindspot_truth(small_session), out


def _blind_f1(a: Mesh, b: Mesh, radius_m: float = 0.15) -> float:
    """F1 of a's blind vertices against b's, a vertex matching when the other's nearest vertex within radius_m
    has the same flag."""
    d, i = cKDTree(b.vertices).query(a.vertices, distance_upper_bound=radius_m)
    ok = np.isfinite(d)
    pa, pb = a.properties["blind"][ok] > 0, b.properties["blind"][i[ok]] > 0
    tp, fp, fn = np.sum(pa & pb), np.sum(pa & ~pb), np.sum(~pa & pb)
    return float(2 * tp / max(2 * tp + fp + fn, 1))


def _area(mesh: Mesh) -> float:
    return float(mesh.face_areas().sum())


def test_one_update_is_the_whole_map_mesh(room, tmp_path):
    """Everything new: every column meshed in one region, each keeping its own triangles. The union has the
    whole-map mesh's surface (area within 3 %) and blind spots (F1 >= 0.9 both ways; measured 0.97 / 0.97), and
    scores against the truth as it does (within 0.03 F1)."""
    from limrsf.eval.blindspot_truth import score_blind_vertices
    from limrsf.mesh.blocks import BlockMesher
    from limrsf.mesh.io import read_mesh_ply
    from limrsf.mesh.pipeline import mesh_cloud

    cloud, traj, truth, path = room
    cfg = _cfg()
    union, upd = BlockMesher(cfg).update(cloud, traj)
    assert upd.remeshed >= 6 and upd.kept == upd.relabelled == 0
    res = mesh_cloud(path, tmp_path / "whole", cfg, trajectory=traj, show_progress=False)
    whole = read_mesh_ply(res.files["mesh_full.ply"])
    assert abs(_area(union) / _area(whole) - 1) < 0.03, (_area(union), _area(whole))
    f1 = (_blind_f1(union, whole), _blind_f1(whole, union))
    print(f"union vs whole: area {_area(union):.1f} / {_area(whole):.1f} m^2, blind F1 {f1[0]:.3f} / {f1[1]:.3f}")
    assert min(f1) >= 0.9, f1
    su = score_blind_vertices(union.vertices, union.properties["blind"] > 0, truth)
    sw = score_blind_vertices(whole.vertices, whole.properties["blind"] > 0, truth)
    assert abs(su.f1 - sw.f1) <= 0.03, (su, sw)


def _column_of(cloud: Cloud, block_m: float) -> tuple[np.ndarray, tuple[int, int]]:
    """(N, 2) each point's column, and the column holding the most points."""
    keys = np.floor(cloud.points[:, :2] / block_m).astype(np.int64)
    uniq, count = np.unique(keys, axis=0, return_counts=True)
    return keys, tuple(int(v) for v in uniq[np.argmax(count)])


def test_only_the_column_with_new_surface_is_remeshed(room):
    """The map without one column's points, then with them (the operator walks round a corner): the second
    update re-meshes that column and its neighbours (their hole rims along its edge are seams now) and keeps
    every other column's mesh as it was. The result matches the map meshed in one go: blind F1 0.90 / 0.91
    measured, the difference Poisson's (a smaller region, another depth: a few per cent of vertices flip the
    support and sampling rules near their thresholds); against the truth within 0.02 F1."""
    from limrsf.eval.blindspot_truth import score_blind_vertices
    from limrsf.mesh.blocks import BlockMesher

    cloud, traj, truth, _ = room
    cfg = _cfg()
    bm = BlockMesher(cfg)
    keys, busiest = _column_of(cloud, bm.block_m)
    hidden = (keys[:, 0] == busiest[0]) & (keys[:, 1] == busiest[1])
    bm.update(cloud.select(np.flatnonzero(~hidden)), traj)
    before = {k: c.mesh for k, c in bm.columns.items()}
    union, upd = bm.update(cloud, traj)
    near = {k for k in before if max(abs(k[0] - busiest[0]), abs(k[1] - busiest[1])) == 1}
    assert (upd.remeshed, upd.relabelled) == (1 + len(near), 0), upd
    assert busiest not in before and bm.columns[busiest].mesh.n_triangles > 0
    assert len(before) > len(near) and all(bm.columns[k].mesh is m for k, m in before.items() if k not in near)
    one_go, _ = BlockMesher(cfg).update(cloud, traj)
    assert min(_blind_f1(union, one_go), _blind_f1(one_go, union)) >= 0.85
    su, so = (score_blind_vertices(m.vertices, m.properties["blind"] > 0, truth) for m in (union, one_go))
    print(f"incremental vs one go against the truth: F1 {su.f1:.3f} / {so.f1:.3f}")
    assert abs(su.f1 - so.f1) <= 0.02, (su, so)


def test_a_rescanned_column_is_relabelled_not_remeshed(room):
    """Four times the returns in one column (the operator scans it again, nothing new): that column is re-labelled
    with its mesh kept, and fewer of its vertices are blind; the others are kept."""
    from limrsf.mesh.blocks import BlockMesher

    cloud, traj, _, _ = room
    bm = BlockMesher(_cfg())
    bm.update(cloud, traj)
    keys, busiest = _column_of(cloud, bm.block_m)
    col = bm.columns[busiest]
    mesh_before, blind_before = col.mesh, col.mesh.properties["blind"].mean()
    others = {k: c.mesh for k, c in bm.columns.items() if k != busiest}
    inside = (keys[:, 0] == busiest[0]) & (keys[:, 1] == busiest[1])
    counts = np.where(inside, cloud.point_count * 4, cloud.point_count)
    _, upd = bm.update(dataclasses.replace(cloud, point_count=counts), traj)
    assert (upd.remeshed, upd.relabelled) == (0, 1), upd
    after = bm.columns[busiest].mesh
    assert np.array_equal(after.vertices, mesh_before.vertices)
    assert after.properties["blind"].mean() < blind_before, (after.properties["blind"].mean(), blind_before)
    assert all(bm.columns[k].mesh is m for k, m in others.items())

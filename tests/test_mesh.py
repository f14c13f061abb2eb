"""limrsf.mesh: each step on hand-made input with a known answer, then both modes on the tests' small room (seed
101) against its ground truth, and the bad inputs of issue 10 at the API level."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from limrsf.config import Config
from limrsf.errors import MeshError
from limrsf.eval.blindspot_truth import read_blindspot_truth, score_blind_vertices
from limrsf.mesh.blindspots import density_rule, grow, mean_view_count, returns_per_m2
from limrsf.mesh.glb import R_GLTF_MAP, glb_bytes
from limrsf.mesh.holes import boundary_loops, hole_rims
from limrsf.mesh.io import read_cloud, read_mesh_ply
from limrsf.mesh.normals import estimate_normals, orient_normals_towards_free_space, orient_normals_towards_trajectory
from limrsf.mesh.outliers import remove_statistical_outlier, voxel_down_sample
from limrsf.mesh.pipeline import OUTPUTS, mesh_cloud
from limrsf.mesh.poisson import check_memory, create_from_point_cloud_poisson, depth_for_cell
from limrsf.mesh.simplify import simplify_to_vertices, transfer_attributes
from limrsf.mesh.types import Cloud, Mesh
from limrsf.ply import read_ply, write_ply
from limrsf.trajectory import read_tum

FAST_TARGET = 2000  # vertices of the simplified mesh in the pipeline tests (the headset's 10,000 is for the lab)


def with_mesh(cfg: Config, **changes) -> Config:
    return dataclasses.replace(cfg, mesh=dataclasses.replace(cfg.mesh, **changes))


def grid_mesh(n: int, size: float, hole: tuple[int, int] | None = None) -> Mesh:
    """A flat n x n-cell square grid on z = 0, `size` metres wide; `hole` (i0, i1) leaves cells i0..i1-1 of both
    axes out."""
    s = np.linspace(0.0, size, n + 1)
    X, Y = np.meshgrid(s, s, indexing="ij")
    v = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    tris = []
    for i in range(n):
        for j in range(n):
            if hole and hole[0] <= i < hole[1] and hole[0] <= j < hole[1]:
                continue
            a, b, c, d = idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]
            tris += [(a, b, c), (a, c, d)]
    return Mesh(v, np.array(tris, np.int64))


def write_cloud(path: Path, xyz: np.ndarray, **cols: np.ndarray) -> Path:
    write_ply(path, {"x": xyz[:, 0].astype(np.float32), "y": xyz[:, 1].astype(np.float32),
                     "z": xyz[:, 2].astype(np.float32), **cols})
    return path


# ---- the cloud the pipeline tests mesh: the small room colourised with its true poses ------------------------

@pytest.fixture(scope="module")
def room_cloud(small_session, tmp_path_factory) -> Path:
    from limrsf.fusion import colorize_session

    cfg = Config()
    cfg = dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, voxel_size_m=0.02))
    out = tmp_path_factory.mktemp("mesh") / "colored.ply"
    gt = small_session / "gt"
    colorize_session(small_session, gt / "camera.yaml", gt / "extrinsics.yaml", poses=read_tum(gt / "trajectory.tum"),
                     out=out, cfg=cfg, show_progress=False)
    return out


@pytest.fixture(scope="module")
def fast_run(room_cloud, tmp_path_factory):
    out = tmp_path_factory.mktemp("fast")
    return mesh_cloud(room_cloud, out, Config(), target_vertices=FAST_TARGET, show_progress=False), out


def scene_normals(small_session: Path, points: np.ndarray) -> np.ndarray:
    """The true (front-face) normal of the scene face nearest each point."""
    truth = read_blindspot_truth(small_session)
    tri = truth.triangles.reshape(-1, 3).astype(np.float32)
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(o3d.core.Tensor(tri), o3d.core.Tensor(np.arange(len(tri), dtype=np.uint32).reshape(-1, 3)))
    face = rs.compute_closest_points(o3d.core.Tensor(points.astype(np.float32)))["primitive_ids"].numpy()
    t = truth.triangles[face.astype(np.int64)]
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


# ---- poses.tum beside a colourised cloud ---------------------------------------------------------------------

def test_colorize_writes_the_trajectory_it_used(room_cloud, small_session):
    used = read_tum(room_cloud.with_name("poses.tum"))
    truth = read_tum(small_session / "gt" / "trajectory.tum")
    np.testing.assert_array_equal(used.stamps_ns, truth.stamps_ns)
    np.testing.assert_allclose(used.poses, truth.poses, atol=1e-9)


# ---- reading and cleaning --------------------------------------------------------------------------------------

def test_read_cloud_keeps_the_columns_it_uses(tmp_path):
    xyz = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    p = write_cloud(tmp_path / "c.ply", xyz, red=np.array([10, 20, 30], np.uint8), green=np.zeros(3, np.uint8),
                    blue=np.full(3, 255, np.uint8), view_count=np.array([0, 1, 2], np.uint32),
                    point_count=np.array([5, 6, 7], np.uint32))
    warnings: list[str] = []
    c = read_cloud(p, warnings)
    assert warnings == []
    np.testing.assert_array_equal(c.colors[:, 0], [10, 20, 30])
    np.testing.assert_array_equal(c.view_count, [0, 1, 2])
    np.testing.assert_array_equal(c.point_count, [5, 6, 7])
    assert c.normals is None


def test_voxel_filter_averages_and_sums():
    pts = np.array([[0.01, 0.01, 0.01], [0.03, 0.03, 0.03], [0.21, 0.0, 0.0]])
    c = Cloud(pts, np.array([[0, 0, 0], [100, 200, 50], [7, 7, 7]], np.uint8), np.eye(3), np.array([1, 3, 2]),
              np.array([4, 5, 6]))
    v = voxel_down_sample(c, 0.1)
    order = np.argsort(v.points[:, 0])
    np.testing.assert_allclose(v.normals[order], [[0.5**0.5, 0.5**0.5, 0.0], [0.0, 0.0, 1.0]])  # mean, unit
    np.testing.assert_allclose(v.points[order], [[0.02, 0.02, 0.02], [0.21, 0.0, 0.0]])
    np.testing.assert_array_equal(v.colors[order], [[50, 100, 25], [7, 7, 7]])
    np.testing.assert_array_equal(v.view_count[order], [3, 2])  # the most frames any of its points was seen in
    np.testing.assert_array_equal(v.point_count[order], [9, 6])  # returns add up
    bare = voxel_down_sample(Cloud(pts), 0.1)
    np.testing.assert_array_equal(np.sort(bare.point_count), [1, 2])  # a point without point_count is one return


def test_statistical_outlier_removal_drops_far_points():
    rng = np.random.default_rng(1)
    plane = np.c_[rng.uniform(0, 1, (2000, 2)), rng.normal(0, 0.002, 2000)]
    far = np.array([[0.5, 0.5, 0.5], [2.0, 2.0, 0.0], [0.5, -1.0, 0.3]])
    kept, removed = remove_statistical_outlier(Cloud(np.vstack([plane, far])), 20, 2.0)
    assert not np.isin(far[:, 0] * 10 + far[:, 2], kept.points[:, 0] * 10 + kept.points[:, 2]).any()
    assert removed == 3 and len(kept) == 2000  # measured: the plane stays whole


def test_the_filter_step_without_outlier_removal_keeps_every_voxel():
    """mesh.outlier_k 0 (the live versions' default): the filter step is the voxel filter alone."""
    from dataclasses import replace

    from limrsf.mesh.pipeline import _filter, _Steps

    rng = np.random.default_rng(1)
    plane = np.c_[rng.uniform(0, 1, (2000, 2)), rng.normal(0, 0.002, 2000)]
    cloud = Cloud(np.vstack([plane, [[0.5, 0.5, 0.5], [2.0, 2.0, 0.0]]]))
    m = Config().mesh
    voxels = len(voxel_down_sample(cloud, m.fast_voxel_size_m))
    kept, removed = _filter(cloud, m, False, _Steps(False))
    assert removed >= 2 and len(kept) == voxels - removed
    kept, removed = _filter(cloud, replace(m, outlier_k=0), False, _Steps(False))
    assert removed == 0 and len(kept) == voxels


# ---- normals ---------------------------------------------------------------------------------------------------

def test_trajectory_orients_the_rooms_normals(room_cloud, small_session):
    c = voxel_down_sample(read_cloud(room_cloud), 0.05)
    n = estimate_normals(c.points, 0.15, 30)
    traj = read_tum(small_session / "gt" / "trajectory.tum")
    oriented = orient_normals_towards_trajectory(c.points, n, traj.poses[:, :3, 3])
    agree = np.mean(np.einsum("ij,ij->i", oriented, scene_normals(small_session, c.points)) > 0)
    # Measured 0.997 (seed 101); without the occlusion test, 0.984 (the pillar's far faces inside out).
    assert agree > 0.99


def test_repeated_loops_do_not_crowd_out_the_votes():
    # A 0.5 m pillar walked around four times, the loop's west leg 0.8 m from it: the east face's nearest stretch of
    # path (one per loop) lies behind the pillar. One vote per 0.5 m cell of path lets the legs that see the east
    # face vote too (with every sample, the 24 votes all come from the west leg and the east face turns inwards).
    rng = np.random.default_rng(5)
    s = np.arange(-0.24, 0.25, 0.02)
    z = np.arange(0.0, 2.0, 0.05)
    faces = []
    for axis, sign in ((0, 1), (0, -1), (1, 1), (1, -1)):
        u, h = np.meshgrid(s, z, indexing="ij")
        p = np.zeros((u.size, 3))
        p[:, axis], p[:, 1 - axis], p[:, 2] = 0.25 * sign, u.ravel(), h.ravel()
        n = np.zeros_like(p)
        n[:, axis] = sign
        faces.append((p, n))
    points = np.concatenate([f[0] for f in faces])
    outward = np.concatenate([f[1] for f in faces])
    unoriented = outward * rng.choice([-1.0, 1.0], (len(points), 1))
    corners = np.array([[-1.05, -2.0], [3.0, -2.0], [3.0, 2.0], [-1.05, 2.0], [-1.05, -2.0]])
    loop = np.concatenate([np.linspace(corners[k], corners[k + 1], 200, endpoint=False) for k in range(4)])
    path = np.c_[np.tile(loop, (4, 1)), np.full(4 * len(loop), 1.0)]
    oriented = orient_normals_towards_trajectory(points, unoriented, path)
    # Measured 0.996 (a few points at the edges of the west face); every path sample voting: 0.74.
    assert np.mean(np.einsum("ij,ij->i", oriented, outward) > 0) > 0.98


def test_free_space_orients_the_rooms_normals(room_cloud, small_session):
    c = voxel_down_sample(read_cloud(room_cloud), 0.05)
    n = estimate_normals(c.points, 0.15, 30)
    oriented, ok = orient_normals_towards_free_space(c.points, n)
    agree = np.mean(np.einsum("ij,ij->i", oriented, scene_normals(small_session, c.points)) > 0)
    # Measured 0.969 (seed 101): the nook's partition faces the free space on both its sides. Towards the
    # bounding box's centre instead: 0.949 (the pillar's far faces inside out).
    assert ok and agree > 0.96


# ---- Poisson ---------------------------------------------------------------------------------------------------

def sphere_cloud(n: int, radius: float, seed: int = 0) -> Cloud:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return Cloud(d * radius, np.full((n, 3), 200, np.uint8), d)


def test_poisson_on_one_thread_gives_the_same_mesh_every_run():
    """`mesh.poisson_threads` 1: PoissonRecon's result is the same to the bit on every run (on its thread pool, the
    vertices of three runs of this sphere differed in the 5th decimal of their sum, every time tried)."""
    c = sphere_cloud(30_000, 1.0)
    a, b = (create_from_point_cloud_poisson(c, 6, threads=1) for _ in range(2))
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.triangles, b.triangles)
    assert np.array_equal(a.properties["density"], b.properties["density"])


def test_poisson_recovers_a_sphere_with_densities():
    mesh = create_from_point_cloud_poisson(sphere_cloud(20_000, 1.0), depth=7)
    r = np.linalg.norm(mesh.vertices, axis=1)
    assert abs(np.median(r) - 1.0) < 0.01 and np.percentile(np.abs(r - 1.0), 99) < 0.03
    d = mesh.properties["density"]
    assert 4.0 <= d.min() and d.max() <= 7.0 + 1e-9  # octree depths (Open3D's densities)
    assert mesh.colors is not None and np.all(np.abs(mesh.colors.astype(int) - 200) <= 2)


def test_fast_depth_follows_the_extent():
    assert depth_for_cell(12.2, 0.06, 1.1, 6, 11) == 8  # the lab: 5.2 cm cells
    assert depth_for_cell(6.1, 0.06, 1.1, 6, 11) == 7  # the small room
    assert depth_for_cell(5000.0, 0.06, 1.1, 6, 11) == 11  # a cloud in millimetres stays bounded


def test_poisson_that_would_not_fit_is_refused():
    with pytest.raises(MeshError) as err:
        check_memory(2_000_000, 13, 12.2, 1.1, max_memory_gb=4.0)
    assert str(err.value) == ("Poisson depth 13 on 2,000,000 points needs about 8.6 GB, only 4.0 GB allowed "
                              "(mesh.max_memory_gb): use fast mode (no --paper) or a lower mesh.poisson_depth")


# ---- blind-spot rules ------------------------------------------------------------------------------------------

def test_density_rule_readings():
    d = np.array([4.0, 6.0, 8.0, 8.0, 9.0])  # octree depths as Open3D gives them
    assert not density_rule(d, 0.3, "literal").any()  # 0.3 x mean = 2.1: below every depth
    np.testing.assert_array_equal(density_rule(d, 0.3, "minmax"), [True, False, False, False, False])


def test_support_and_sampling_rules_on_a_half_scanned_plane():
    mesh = grid_mesh(40, 2.0)  # 2 x 2 m, 5 cm spacing
    rng = np.random.default_rng(2)
    xy = rng.uniform([0, 0], [1.0, 2.0], (4000, 2))  # only the x < 1 m half was scanned
    cloud = Cloud(np.c_[xy, np.zeros(len(xy))], point_count=np.full(len(xy), 3))  # 12,000 returns on 2 m^2
    from limrsf.mesh.blindspots import support_distance

    sup = support_distance(mesh.vertices, cloud.points)
    x = mesh.vertices[:, 0]
    assert np.all(sup[x > 1.1] > 0.09) and np.all(sup[x < 0.9] < 0.05)
    density = returns_per_m2(mesh, cloud, 0.1)
    inner = (x > 0.2) & (x < 0.8) & (mesh.vertices[:, 1] > 0.2) & (mesh.vertices[:, 1] < 1.8)
    assert np.median(density[inner]) == pytest.approx(6000.0, rel=0.05)
    assert np.all(density[x > 1.2] == 0)


def test_view_rule_averages_the_points_near_each_vertex():
    mesh = grid_mesh(20, 1.0)
    pts = np.c_[np.random.default_rng(3).uniform(0, 1, (3000, 2)), np.zeros(3000)]
    views = np.where(pts[:, 0] < 0.5, 4, 0)
    mv = mean_view_count(mesh, Cloud(pts, view_count=views), 0.05)
    x = mesh.vertices[:, 0]
    assert np.all(mv[x < 0.35] == 4) and np.all(mv[x > 0.65] == 0)


def test_holes_are_boundary_loops_with_their_rims():
    mesh = grid_mesh(20, 2.0, hole=(8, 12))  # a 0.4 x 0.4 m hole in a 2 x 2 m plate
    loops = boundary_loops(mesh)
    assert loops.n_loops == 2
    np.testing.assert_allclose(np.sort(loops.perimeter_m), [1.6, 8.0])
    used = np.zeros(mesh.n_vertices, bool)
    used[mesh.triangles.ravel()] = True  # the vertices inside the hole belong to no triangle
    cheb = np.max(np.abs(mesh.vertices[:, :2] - 1.0), axis=1)  # Chebyshev distance from the plate's centre
    near_hole, near_edge = used & (cheb <= 0.2 + 0.1 + 1e-9), cheb >= 1.0 - 0.1 - 1e-9  # one grid step (0.1 m)
    rim = hole_rims(mesh, 0.15, min_perimeter_m=1.0)
    np.testing.assert_array_equal(rim[used], (near_hole | near_edge)[used])
    only_edge = hole_rims(mesh, 0.15, min_perimeter_m=2.0)  # the hole's 1.6 m loop is too small: the edge alone
    np.testing.assert_array_equal(only_edge, near_edge)


def test_grow_adds_a_margin():
    mesh = grid_mesh(20, 1.0)
    flags = np.linalg.norm(mesh.vertices - [0.5, 0.5, 0.0], axis=1) < 0.01
    grown = grow(mesh.vertices, flags, 0.205)  # grid spacing 0.05 m: no vertex lies 0.2-0.21 m from the centre
    np.testing.assert_array_equal(grown, np.linalg.norm(mesh.vertices - [0.5, 0.5, 0.0], axis=1) <= 0.205)


# ---- simplification and labels ---------------------------------------------------------------------------------

@pytest.mark.parametrize("simplifier", ["fast-simplification", "open3d"])
def test_simplify_hits_the_vertex_target(simplifier):
    sphere = o3d.geometry.TriangleMesh.create_sphere(1.0, resolution=120)
    mesh = Mesh(np.asarray(sphere.vertices), np.asarray(sphere.triangles).astype(np.int64))
    v, t = simplify_to_vertices(mesh, 1000, 0.02, simplifier)
    assert abs(len(v) - 1000) <= 20
    assert np.all(np.abs(np.linalg.norm(v, axis=1) - 1.0) < 0.02)


def test_a_simplified_vertex_is_blind_by_the_share_of_its_area():
    full = grid_mesh(40, 2.0)  # 5 cm grid on [0, 2]^2
    x, y = full.vertices[:, 0], full.vertices[:, 1]
    # One simplified vertex per 0.5 m cell, at its centre: the full vertices nearest it are its cell.
    c = np.arange(0.25, 2.0, 0.5)
    cx, cy = np.meshgrid(c, c, indexing="ij")
    coarse = np.c_[cx.ravel(), cy.ravel(), np.zeros(cx.size)]
    # Blind: the east 40 % of cell (0.25, 0.25) (its centre vertex not among them), the east 10 % of (1.25, 0.25)
    blind = ((x > 0.31) & (x < 0.5) & (y < 0.5)) | ((x > 1.45) & (x < 1.5) & (y < 0.5))
    s = transfer_attributes(full.with_properties(blind=blind), coarse, np.zeros((0, 3), np.int64), 0.25)
    flagged = {tuple(v[:2]) for v in s.vertices[s.properties["blind"]]}
    assert flagged == {(0.25, 0.25)}  # 40 % >= 0.25; 10 % < 0.25; by the nearest full vertex neither


def test_labels_and_colours_are_carried_by_area():
    mesh = grid_mesh(60, 3.0)
    left = mesh.vertices[:, 0] < 1.0
    colors = np.where(left[:, None], [[255, 0, 0]], [[0, 0, 255]]).astype(np.uint8)
    full = Mesh(mesh.vertices, mesh.triangles, colors, {"blind": left, "density": mesh.vertices[:, 0].copy()})
    v, t = simplify_to_vertices(full, 400, 0.02, "fast-simplification")
    s = transfer_attributes(full, v, t, 0.5)
    x = s.vertices[:, 0]
    assert np.all(s.properties["blind"][x < 0.9]) and not np.any(s.properties["blind"][x > 1.1])
    assert np.all(s.colors[x > 1.1] == [0, 0, 255])
    np.testing.assert_allclose(s.properties["density"], x, atol=0.15)  # the mean of the x it stands for


# ---- GLB -------------------------------------------------------------------------------------------------------

def _glb_attribute(data: bytes, name: str) -> tuple[dict, np.ndarray]:
    """The glTF JSON of a GLB and the array of attribute `name` of its first primitive (read by hand, so that the
    test does not trust the writer's own reader)."""
    assert data[:4] == b"glTF"
    n_json = int.from_bytes(data[12:16], "little")
    tree = json.loads(data[20:20 + n_json])
    binary = data[20 + n_json + 8:]
    acc = tree["accessors"][tree["meshes"][0]["primitives"][0]["attributes"][name]]
    view = tree["bufferViews"][acc["bufferView"]]
    dtype = {5121: np.uint8, 5126: np.float32}[acc["componentType"]]
    width = {"VEC3": 3, "VEC4": 4}[acc["type"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    return tree, np.frombuffer(binary, dtype, acc["count"] * width, start).reshape(-1, width)


def test_glb_is_y_up_semi_transparent_and_says_so():
    mesh = Mesh(np.array([[1.0, 2.0, 3.0], [2.0, 2.0, 3.0], [1.0, 3.0, 3.0]]), np.array([[0, 1, 2]]),
                np.full((3, 3), 100, np.uint8))
    data = glb_bytes(mesh, np.array([True, False, False]), 0.7, 0.5)
    tree, xyz = _glb_attribute(data, "POSITION")
    assert "Y up" in tree["asset"]["extras"]["frame"] and tree["asset"]["version"] == "2.0"
    material = tree["materials"][tree["meshes"][0]["primitives"][0]["material"]]
    assert material["alphaMode"] == "BLEND" and material["doubleSided"]
    np.testing.assert_allclose(xyz[0], [1.0, 3.0, -2.0])  # map (x, y, z) -> glTF (x, z, -y)
    np.testing.assert_allclose(R_GLTF_MAP @ [0, 0, 1], [0, 1, 0])
    _, rgba = _glb_attribute(data, "COLOR_0")
    np.testing.assert_array_equal(rgba[0], [255, 0, 0, 128])  # blind: red, more transparent
    np.testing.assert_array_equal(rgba[1], [32, 32, 32, 178])  # COLOR_0 is linear: sRGB 100 is 32 (alpha kept)


# ---- the pipeline on the small room ----------------------------------------------------------------------------

def test_fast_mode_writes_every_output(fast_run):
    res, out = fast_run
    for name in OUTPUTS:
        assert (out / name).is_file(), name
    assert (out / "provenance.toml").is_file()
    vert, faces, _ = read_ply(out / "mesh_full.ply")
    for prop in ("red", "density", "blind", "blind_support", "blind_sampling", "blind_holes", "blind_density"):
        assert prop in vert, prop
    assert faces is not None and len(faces) == res.counts["triangles_full"]
    report = json.loads((out / "mesh_report.json").read_text())
    for key in ("timings_s", "vertices_full", "vertices_simplified", "blind_fraction", "parameters",
                "blind_fraction_per_rule"):
        assert key in report, key
    assert report["input"]["digest"].startswith("sha256:")
    assert abs(res.counts["vertices_simplified"] - FAST_TARGET) <= 0.02 * FAST_TARGET
    assert res.normals_from.endswith("poses.tum (beside the cloud)")
    highlighted = read_mesh_ply(out / "mesh_highlighted.ply")
    blind = highlighted.properties["blind"] > 0
    assert blind.any() and np.all(highlighted.colors[blind] == [255, 0, 0])


def test_a_cloud_in_memory_meshes_as_its_file(fast_run, room_cloud, tmp_path):
    """`limrsf live`'s mesher hands the map to mesh_cloud as a Cloud: the same mesh as from the PLY it would be
    written to (Poisson on one thread is deterministic), no input file in the report, the trajectory given."""
    res, out = fast_run
    mem = mesh_cloud(read_cloud(room_cloud), tmp_path, Config(), target_vertices=FAST_TARGET, show_progress=False,
                     trajectory=room_cloud.with_name("poses.tum"))
    a, b = read_mesh_ply(out / "mesh_full.ply"), read_mesh_ply(tmp_path / "mesh_full.ply")
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.properties["blind"], b.properties["blind"])
    # the simplified mesh handed back is the one written (in float32 there)
    np.testing.assert_allclose(mem.simplified.vertices, read_mesh_ply(tmp_path / "mesh_simplified.ply").vertices,
                               atol=1e-5)
    assert mem.simplified.n_vertices == res.counts["vertices_simplified"]
    report = json.loads((tmp_path / "mesh_report.json").read_text())
    assert report["input"] == {"path": None, "digest": None}


def test_fast_mode_finds_the_true_blind_spots(fast_run, small_session):
    _, out = fast_run
    truth = read_blindspot_truth(small_session)
    m = read_mesh_ply(out / "mesh_simplified.ply")
    s = score_blind_vertices(m.vertices, m.properties["blind"] > 0, truth)
    # Measured on seed 101 (6 s walk, 22 % of the surface blind): P 0.97, R 0.56, F1 0.71. Blind from the
    # paper's density rule alone: P 1.0, R 0.05.
    assert s.precision > 0.9 and s.recall > 0.5 and s.f1 > 0.67


def test_paper_mode_reads_eq6_and_hits_the_vertex_target(room_cloud, tmp_path):
    # A tenth of the room's points at depth 8, so that the test stays quick; the paper's parameters otherwise.
    vert, _, _ = read_ply(room_cloud)
    small = write_cloud(tmp_path / "c.ply", np.stack([vert[k][::10] for k in "xyz"], axis=1),
                        red=vert["red"][::10], green=vert["green"][::10], blue=vert["blue"][::10])
    traj = read_tum(room_cloud.with_name("poses.tum"))
    res = mesh_cloud(small, tmp_path / "paper", with_mesh(Config(), poisson_depth=8), paper=True,
                     target_vertices=1500, trajectory=traj, show_progress=False)
    assert res.mode == "paper" and res.parameters["blind_rules"] == ["density"]
    assert abs(res.counts["vertices_simplified"] - 1500) <= 30
    full = read_mesh_ply(tmp_path / "paper" / "mesh_full.ply")
    expected = density_rule(full.properties["density"], 0.3, "minmax")
    np.testing.assert_array_equal(full.properties["blind"] > 0, expected)
    assert 0 < expected.mean() < 0.2


# ---- bad input (issue 10): one-line messages -----------------------------------------------------------------

def test_empty_cloud(tmp_path):
    p = write_cloud(tmp_path / "empty.ply", np.zeros((0, 3)))
    with pytest.raises(MeshError) as err:
        mesh_cloud(p, tmp_path / "out", show_progress=False)
    assert str(err.value) == f"{p}: the cloud has no points"


def test_fewer_points_than_k(tmp_path):
    p = write_cloud(tmp_path / "few.ply", np.random.default_rng(0).uniform(0, 1, (12, 3)))
    with pytest.raises(MeshError) as err:
        mesh_cloud(p, tmp_path / "out", paper=True, show_progress=False)
    assert str(err.value) == (f"{p}: the cloud has 12 points, too few for outlier removal with 20 neighbours "
                              "(mesh.outlier_k)")


def test_non_finite_points(tmp_path, room_cloud):
    p = write_cloud(tmp_path / "nan.ply", np.array([[np.nan, 0, 0], [0, np.inf, 0]]))
    with pytest.raises(MeshError) as err:
        mesh_cloud(p, tmp_path / "out", show_progress=False)
    assert str(err.value) == f"{p}: all 2 points have NaN or infinite coordinates"
    vert, _, _ = read_ply(room_cloud)
    vert["x"][:5] = np.nan
    some = tmp_path / "some_nan.ply"
    write_ply(some, vert)
    warnings: list[str] = []
    assert len(read_cloud(some, warnings)) == len(vert["x"]) - 5
    assert warnings == [f"dropped 5 of {len(vert['x'])} points with NaN or infinite coordinates"]


def test_cloud_without_colours_gives_a_grey_mesh(tmp_path):
    cloud = sphere_cloud(5000, 1.0)
    p = write_cloud(tmp_path / "grey.ply", cloud.points)
    res = mesh_cloud(p, tmp_path / "out", target_vertices=500, show_progress=False)
    assert "the cloud has no colours (red, green, blue): the mesh is grey" in res.warnings
    full = read_mesh_ply(tmp_path / "out" / "mesh_full.ply")
    assert np.all(full.colors[full.properties["blind"] == 0] == 128)


def test_vertex_target_above_the_mesh_keeps_it(tmp_path):
    p = write_cloud(tmp_path / "s.ply", sphere_cloud(5000, 1.0).points)
    res = mesh_cloud(p, tmp_path / "out", target_vertices=10_000_000, show_progress=False)
    n = res.counts["vertices_full"]
    assert res.counts["vertices_simplified"] == n
    assert f"the mesh has {n:,} vertices, not more than the target 10,000,000: kept as it is" in res.warnings


def test_cloud_in_millimetres_is_warned_about(tmp_path):
    xyz = np.random.default_rng(4).uniform(0, 4000.0, (300, 3))
    xyz[0], xyz[1] = 0.0, 4000.0  # a 4 x 4 x 4 m room written in millimetres
    p = write_cloud(tmp_path / "mm.ply", xyz)
    warnings: list[str] = []
    read_cloud(p, warnings)
    assert warnings[-1] == "the cloud spans 4,000 m: is it in millimetres? limrsf works in metres (scale it by 0.001)"


def test_poisson_out_of_memory_is_one_line(tmp_path):
    p = write_cloud(tmp_path / "s.ply", sphere_cloud(5000, 1.0).points)
    with pytest.raises(MeshError) as err:
        mesh_cloud(p, tmp_path / "out", with_mesh(Config(), max_memory_gb=0.1), show_progress=False)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(f"{p}: Poisson depth ") and msg.endswith(
        "only 0.1 GB allowed (mesh.max_memory_gb): use fast mode (no --paper) or a lower mesh.poisson_depth")

"""`limrsf mesh` as a user runs it: a subprocess on small clouds (fast mode), its outputs, and bad input as one line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from limrsf.mesh.io import read_mesh_ply
from limrsf.mesh.pipeline import OUTPUTS, mesh_cloud
from limrsf.ply import write_ply

ROOM = np.array([4.0, 3.0, 2.5])  # a box room, metres
HOLE = (1.0, 1.8, 1.0, 1.8)  # x0, x1, y0, y1 of the floor patch no return hit
STEPS = ("read", "filter", "normals", "poisson", "prune", "blind spots", "simplify", "write")
TARGET = 1500


def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "limrsf", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=300)


def write_cloud(path: Path, xyz: np.ndarray, **cols: np.ndarray) -> Path:
    write_ply(path, {"x": xyz[:, 0].astype(np.float32), "y": xyz[:, 1].astype(np.float32),
                     "z": xyz[:, 2].astype(np.float32), **cols})
    return path


def sphere(n: int, radius: float) -> np.ndarray:
    d = np.random.default_rng(0).normal(size=(n, 3))
    return radius * d / np.linalg.norm(d, axis=1, keepdims=True)


def box_room(spacing: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Points on the inside of the box [0, ROOM] (1 cm noise) without the floor's HOLE, and a colour per face."""
    rng = np.random.default_rng(7)
    pts, rgb = [], []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        gu, gv = np.meshgrid(np.arange(0, ROOM[u], spacing), np.arange(0, ROOM[v], spacing), indexing="ij")
        for side in (0.0, ROOM[axis]):
            p = np.zeros((gu.size, 3))
            p[:, u], p[:, v], p[:, axis] = gu.ravel(), gv.ravel(), side
            if axis == 2 and side == 0.0:
                x0, x1, y0, y1 = HOLE
                p = p[~((p[:, 0] > x0) & (p[:, 0] < x1) & (p[:, 1] > y0) & (p[:, 1] < y1))]
            pts.append(p + rng.normal(0, 0.01, p.shape))
            rgb.append(np.tile(rng.integers(40, 220, 3), (len(p), 1)))
    return np.concatenate(pts), np.concatenate(rgb).astype(np.uint8)


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> tuple[Path, Path]:
    """(cloud, trajectory): the box room with colours, view and return counts, and a walk along its middle."""
    d = tmp_path_factory.mktemp("room")
    xyz, rgb = box_room()
    n = len(xyz)
    cloud = write_cloud(d / "room.ply", xyz, red=rgb[:, 0], green=rgb[:, 1], blue=rgb[:, 2],
                        view_count=np.full(n, 3, np.uint16), point_count=np.full(n, 6, np.uint16))
    x = np.linspace(0.5, 3.5, 40)
    traj = d / "walk.tum"
    traj.write_text("".join(f"{k * 0.1:.1f} {xi:.3f} 1.500 1.200 0 0 0 1\n" for k, xi in enumerate(x)))
    return cloud, traj


@pytest.fixture(scope="module")
def room_run(room, tmp_path_factory):
    cloud, traj = room
    out = tmp_path_factory.mktemp("cli") / "mesh"
    report = out.parent / "report.json"
    r = run("mesh", str(cloud), "--out", str(out), "--target-vertices", str(TARGET), "--trajectory", str(traj),
            "--json", str(report))
    return r, out, report


def test_mesh_command_writes_every_output(room_run, room):
    r, out, report = room_run
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr and "warning" not in r.stderr, r.stderr
    err = r.stderr.splitlines()
    assert err[0] == f"mesh: fast mode, {room[0]} -> {out}"
    for step in STEPS:  # progress, one line or more per step
        assert any(line.startswith(f"  {step}") for line in err), (step, r.stderr)
    rep = json.loads(report.read_text())
    assert rep == json.loads((out / "mesh_report.json").read_text())
    assert rep["mode"] == "fast" and rep["normals_from"] == f"towards the trajectory {room[1]}"
    assert r.stdout.splitlines()[0].startswith(f"{out}: fast mode, {rep['vertices_full']:,} vertices")
    for name in (*OUTPUTS, "provenance.toml"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    simp = read_mesh_ply(out / "mesh_simplified.ply")
    assert abs(simp.n_vertices - TARGET) <= 0.02 * TARGET
    assert {"density", "blind"} <= simp.properties.keys()
    glb = trimesh.load(out / "mesh_simplified.glb", file_type="glb", force="mesh", process=False)
    assert len(glb.vertices) == simp.n_vertices
    # glTF is Y up: our Z (the room's height) is its Y.
    assert np.ptp(glb.vertices[:, 1]) == pytest.approx(np.ptp(simp.vertices[:, 2]), abs=1e-4)


def test_mesh_command_finds_the_rooms_surface_and_hole(room_run):
    _, out, _ = room_run
    x0, x1, y0, y1 = HOLE
    for name in ("mesh_full.ply", "mesh_simplified.ply"):
        m = read_mesh_ply(out / name)
        v = m.vertices
        to_wall = np.minimum(v, ROOM - v).min(axis=1)  # distance to the nearest face of the box
        assert np.mean(to_wall < 0.03) > 0.99, name  # measured: all within 3 cm
    full = read_mesh_ply(out / "mesh_full.ply")
    v, blind = full.vertices, full.properties["blind"] > 0
    over = (v[:, 0] > x0 + 0.1) & (v[:, 0] < x1 - 0.1) & (v[:, 1] > y0 + 0.1) & (v[:, 1] < y1 - 0.1) & (v[:, 2] < 0.3)
    # Poisson closes the unscanned floor patch (64 vertices over it, measured) and every one of them is blind.
    assert over.sum() > 20 and blind[over].all()
    # The simplified mesh keeps the highlight there (measured: 16 blind vertices within 0.5 m of the patch).
    s = read_mesh_ply(out / "mesh_simplified.ply")
    v, blind = s.vertices, s.properties["blind"] > 0
    near = (v[:, 0] > x0 - 0.5) & (v[:, 0] < x1 + 0.5) & (v[:, 1] > y0 - 0.5) & (v[:, 1] < y1 + 0.5) & (v[:, 2] < 0.5)
    assert (blind & near).sum() >= 5


def test_quiet_keeps_warnings_and_drops_progress(room, tmp_path):
    r = run("--quiet", "mesh", str(room[0]), "--out", str(tmp_path / "m"), "--target-vertices", "100000")
    assert r.returncode == 0, r.stderr
    n = read_mesh_ply(tmp_path / "m" / "mesh_full.ply").n_vertices
    assert r.stderr.splitlines() == [f"limrsf: warning: the mesh has {n:,} vertices, not more than the target "
                                     "100,000: kept as it is"]


def one_error(r: subprocess.CompletedProcess, message: str) -> None:
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.splitlines()[-1] == f"limrsf: error: {message}"


def test_empty_cloud_fewer_than_k_and_non_finite_are_one_line(tmp_path):
    empty = write_cloud(tmp_path / "empty.ply", np.zeros((0, 3)))
    r = run("--quiet", "mesh", str(empty), "--out", str(tmp_path / "o1"))
    one_error(r, f"{empty}: the cloud has no points")
    assert r.stderr.count("\n") == 1
    few = write_cloud(tmp_path / "few.ply", np.random.default_rng(0).uniform(0, 1, (12, 3)))
    r = run("--quiet", "mesh", str(few), "--out", str(tmp_path / "o2"), "--paper")
    one_error(r, f"{few}: the cloud has 12 points, too few for outlier removal with 20 neighbours (mesh.outlier_k)")
    assert r.stderr.count("\n") == 2  # after the warning that it has no colours
    bad = write_cloud(tmp_path / "nan.ply", np.array([[np.nan, 0, 0], [0, np.inf, 0]]))
    r = run("--quiet", "mesh", str(bad), "--out", str(tmp_path / "o3"))
    one_error(r, f"{bad}: all 2 points have NaN or infinite coordinates")
    assert r.stderr.count("\n") == 1
    assert not any((tmp_path / f"o{k}").exists() for k in (1, 2, 3))


def test_grey_cloud_with_some_nan_points_meshes_with_warnings(tmp_path):
    xyz = sphere(5000, 1.0)
    xyz[:3] = np.nan
    p = write_cloud(tmp_path / "grey.ply", xyz)
    r = run("--quiet", "mesh", str(p), "--out", str(tmp_path / "m"), "--target-vertices", "500")
    assert r.returncode == 0, r.stderr
    assert r.stderr.splitlines() == [
        "limrsf: warning: dropped 3 of 5000 points with NaN or infinite coordinates",
        "limrsf: warning: the cloud has no colours (red, green, blue): the mesh is grey",
        "limrsf: warning: blind-spot rule views: the cloud has no view_count",
    ]
    full = read_mesh_ply(tmp_path / "m" / "mesh_full.ply")
    assert full.n_vertices > 1000 and np.all(full.colors == 128)  # the highlight is only in mesh_highlighted.ply


def test_millimetre_cloud_is_warned_about_before_it_fails(tmp_path):
    p = write_cloud(tmp_path / "mm.ply", sphere(3000, 1000.0))  # a 2 m ball written in millimetres
    r = run("--quiet", "mesh", str(p), "--out", str(tmp_path / "m"))
    assert ("limrsf: warning: the cloud spans 2,000 m: is it in millimetres? limrsf works in metres (scale it by "
            "0.001)") in r.stderr.splitlines()
    one_error(r, f"{p}: no Poisson surface lies within 0.5 m of the cloud's points (mesh.prune_distance_m)")


def test_poisson_over_the_memory_cap_and_a_tiny_target_are_one_line(room, tmp_path):
    r = run("--quiet", "--set", "mesh.max_memory_gb=0.1", "mesh", str(room[0]), "--out", str(tmp_path / "m"))
    assert r.stderr.count("\n") == 1
    msg = r.stderr.strip()
    assert r.returncode == 2 and msg.startswith(f"limrsf: error: {room[0]}: Poisson depth ") and msg.endswith(
        "only 0.1 GB allowed (mesh.max_memory_gb): use fast mode (no --paper) or a lower mesh.poisson_depth")
    r = run("--quiet", "mesh", str(room[0]), "--out", str(tmp_path / "m"), "--target-vertices", "3")
    one_error(r, "target vertices 3: must be at least 4")
    assert r.stderr.count("\n") == 1 and not (tmp_path / "m").exists()


def test_the_command_and_the_function_agree(room, room_run, tmp_path):
    """The handler adds nothing: the Python call with the same arguments makes the same mesh."""
    _, out, _ = room_run
    res = mesh_cloud(room[0], tmp_path / "py", target_vertices=TARGET, trajectory=room[1], show_progress=False)
    rep = json.loads((out / "mesh_report.json").read_text())
    blind = "blind_vertices_simplified"  # Open3D's threads move a few vertices: measured 352 to 368 in 6 runs
    assert {k: v for k, v in res.counts.items() if k != blind} == {k: v for k, v in rep["counts"].items() if k != blind}
    assert abs(res.counts[blind] - rep["counts"][blind]) <= 0.1 * rep["counts"][blind]
    assert res.normals_from == rep["normals_from"] and res.parameters == rep["parameters"]


def test_peak_memory_is_the_commands_own(room, tmp_path):
    # 1 GB held here while the command runs: Linux carries ru_maxrss across exec, so a child reading it reports at
    # least this process's size. The command's own peak on the box room: measured 0.4 GB.
    ballast = np.ones(1 << 30, np.uint8)
    r = run("--quiet", "mesh", str(room[0]), "--out", str(tmp_path / "m"), "--json", str(tmp_path / "r.json"))
    assert r.returncode == 0 and ballast[-1] == 1, r.stderr
    del ballast
    assert json.loads((tmp_path / "r.json").read_text())["peak_memory_gb"] < 0.9

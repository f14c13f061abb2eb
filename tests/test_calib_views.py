"""Board views from files (`calib extrinsics --views DIR`): point-cloud formats, the pairing rule, accuracy on
views folders exported from simulated rigs (`sim room --views`), and bad input at the CLI.

Seeds 103-106 were not used for tuning (the finder was tuned on seeds 0-19). A views folder carries one LiDAR
frame per pose (as acfr's cam_lidar_calibration saves them), so the tests use the large board the extrinsics
test uses (1.4 x 1.1 m) and the simulator's boards held for one frame.
"""

from __future__ import annotations

import json
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from limrsf.config import load_config
from limrsf.drivers.pcd import read_pcd, write_pcd
from limrsf.drivers.views_folder import find_view_files, pairing_key, read_cloud
from limrsf.rig import read_extrinsics_yaml
from limrsf.transforms import rotation_angle_deg

BIG_BOARD = "chessboard:11x8:0.1"


def views_config(n_views: int):
    return load_config(None, [f"sim.chessboard_board={BIG_BOARD}", "sim.calib_hold_frames=1",
                              f"sim.small_calib_views={n_views}"])


def simulated_views(out: Path, seed: int, n_views: int, lidar: str = "os0-32", camera: str = "blackfly-s") -> Path:
    """A views folder of the big chessboard from `sim room --views`'s code: out/chessboard."""
    from limrsf.datasets.sim_room import simulate_views

    simulate_views(out, views_config(n_views), seed, small=True, show_progress=False, lidar=lidar, camera=camera,
                   boards=("chessboard",))
    return out / "chessboard"


def errors(folder: Path, extrinsics: Path) -> tuple[float, float]:
    """(rotation error deg, translation error m) of `extrinsics` against the folder's gt/extrinsics.yaml."""
    T, T_true = read_extrinsics_yaml(extrinsics), read_extrinsics_yaml(folder / "gt" / "extrinsics.yaml")
    return rotation_angle_deg(T, T_true), float(np.linalg.norm(T[:3, 3] - T_true[:3, 3]))


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "limrsf", "--quiet", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=600)


@pytest.fixture(scope="module")
def os0_views(tmp_path_factory) -> Path:
    return simulated_views(tmp_path_factory.mktemp("views"), 103, 16)


# ---- point clouds ---------------------------------------------------------------------------------------------

_PCD_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("ring", "<u2"),
                       ("t", "<u4")])


def _cloud(shape) -> np.ndarray:
    """Points on a plane with full-precision float32 coordinates; LZF compresses them (pypcd4 writes random data,
    which LZF cannot shrink, as binary instead)."""
    rng = np.random.default_rng(0)
    a = np.zeros(shape, _PCD_DTYPE)
    n = int(np.prod(shape))
    a["x"] = (np.arange(n) * 0.0137 - 3.0).reshape(shape)
    a["y"] = np.float32(1.0) / np.float32(3.0)
    a["z"] = rng.uniform(-5, 5, shape).astype(np.float32) * (np.arange(n) % 8 == 0).reshape(shape)
    a["intensity"] = (np.arange(n) % 17).reshape(shape)
    a["ring"] = (np.arange(n) // 25).reshape(shape)
    a["t"] = (np.arange(n) % 25 * 48828).reshape(shape)
    return a


_HEADER = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z intensity ring t\n"
           "SIZE 4 4 4 4 2 4\nTYPE F F F F U U\nCOUNT 1 1 1 1 1 1\nWIDTH {w}\nHEIGHT {h}\n"
           "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {enc}\n")


def _hand_written(path: Path, a: np.ndarray, encoding: str) -> None:
    """A PCD file written from the format's description (not by pypcd4): ascii or binary."""
    h, w = (a.shape if a.ndim == 2 else (1, len(a)))
    flat = a.reshape(-1)
    head = _HEADER.format(w=w, h=h, n=flat.size, enc=encoding).encode()
    if encoding == "ascii":
        body = "".join(" ".join(map(repr, r)) + "\n" for r in flat.tolist()).encode()
    else:
        body = b"".join(struct.pack("<ffffHI", *r) for r in flat.tolist())
    path.write_bytes(head + body)


@pytest.mark.parametrize("encoding", ["ascii", "binary", "binary_compressed"])
@pytest.mark.parametrize("organised", [False, True])
def test_pcd_encodings_keep_every_field(tmp_path: Path, encoding: str, organised: bool):
    a = _cloud((4, 25) if organised else (100,))
    write_pcd(tmp_path / "w.pcd", a, encoding)
    files = [tmp_path / "w.pcd"]
    if encoding != "binary_compressed":
        _hand_written(tmp_path / "h.pcd", a, encoding)
        files.append(tmp_path / "h.pcd")
    for f in files:
        back = read_pcd(f)
        assert back.encoding == encoding and back.points.shape == a.shape and back.organised == organised
        for k in _PCD_DTYPE.names:
            assert back.points.dtype[k] == _PCD_DTYPE[k], (f, k)
            # pypcd4 writes ascii floats with 10 decimals (%.10f): small values lose their last digits
            exact = encoding != "ascii" or f.name == "h.pcd" or a.dtype[k].kind != "f"
            assert np.array_equal(back.points[k], a[k]) if exact else np.allclose(back.points[k], a[k], rtol=0,
                                                                                 atol=1e-10), (f, k)


def test_every_cloud_format_gives_the_same_returns(tmp_path: Path, os0_views: Path):
    """One organised Ouster view as PCD (as exported), then its returns as an unorganised PCD with a ring field,
    a PLY and a KITTI .bin: the same returns (set of points) every time, the ring cloud on the same grid."""
    from limrsf.ply import write_ply

    src = sorted((os0_views / "pcd").glob("*.pcd"))[0]
    ref, _ = read_cloud(src)
    pts_ref = ref.points()
    a = read_pcd(src).points.reshape(-1)
    a = a[np.any(np.stack([a["x"], a["y"], a["z"]]) != 0, axis=0)]
    rng = np.random.default_rng(1)
    a = a[rng.permutation(len(a))]  # unorganised clouds come in any order
    write_pcd(tmp_path / "u.pcd", a, "binary_compressed")
    write_ply(tmp_path / "u.ply", {k: a[k] for k in ("x", "y", "z", "intensity")})
    np.column_stack([a["x"], a["y"], a["z"], a["intensity"] / 255.0]).astype("<f4").tofile(tmp_path / "u.bin")
    key = lambda p: np.unique(np.round(p, 4), axis=0)  # noqa: E731
    for f in ("u.pcd", "u.ply", "u.bin"):
        frame, _ = read_cloud(tmp_path / f)
        assert np.array_equal(key(frame.points()), key(pts_ref)), f
    ring, _ = read_cloud(tmp_path / "u.pcd")
    assert ring.shape[0] == ref.shape[0]  # organised by its ring field: one row a beam


def test_pairing_rule(tmp_path: Path):
    for name in ("images/pose1.png", "images/pose2.png", "images/pose3.jpg", "pcd/pose1_full.pcd",
                 "pcd/pose1_target.pcd", "pcd/pose2_target.pcd", "pcd/extra.pcd"):
        (tmp_path / name).parent.mkdir(exist_ok=True)
        (tmp_path / name).write_bytes(b"")
    vf = find_view_files(tmp_path)
    assert [(i.name, c.name) for i, c in vf.pairs] == [("pose1.png", "pose1_full.pcd"), ("pose2.png", "pose2_target.pcd")]
    assert [p.name for p in vf.unpaired_images] == ["pose3.jpg"]
    assert sorted(p.name for p in vf.unpaired_clouds) == ["extra.pcd", "pose1_target.pcd"]
    assert pairing_key("000012") == pairing_key("12_cloud")[:1] + (0,) and pairing_key("a-img")[1] == 1


# ---- accuracy ---------------------------------------------------------------------------------------------------

def test_views_folder_calibrates_to_the_truth(os0_views: Path, tmp_path: Path):
    """`calib extrinsics --views` on a `sim room --views` export (OS0-32, 16 poses, one frame each): within the
    OS0-32's limits; the JSON lists the views and their pairs."""
    out = tmp_path / "e.yaml"
    r = _cli("calib", "extrinsics", "--camera", str(os0_views / "gt" / "camera.yaml"), "--views", str(os0_views),
             "--board", BIG_BOARD, "--out", str(out), "--json", str(tmp_path / "e.json"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    rot, trans = errors(os0_views, out)
    rep = json.loads((tmp_path / "e.json").read_text())
    print(f"OS0-32 views: rotation {rot:.4f} deg, translation {1000 * trans:.2f} mm, sigma "
          f"{rep['sigma_rotation_deg']:.4f} deg {1000 * rep['sigma_translation_m']:.2f} mm")
    assert rot <= 0.05 and trans <= 0.003
    assert rep["n_views"] == 16 and rep["n_views_used"] == 16 and rep["rejected_views"] == []
    assert len(rep["pairs"]) == 16 and rep["unpaired"] == []
    # The constraints it used, and what the edges moved (the planes-only solve beside it).
    from limrsf.calib.extrinsics_session import ExtrinsicsReport

    assert rep["n_plane_views"] == 16 and rep["n_plane_points"] > 0 and rep["edges"] == "used"
    assert rep["n_edge_crossings"] >= 16 and rep["reflectivity_pattern"].startswith("not used: ")
    assert 0 < rep["edges_moved_translation_mm"] < 3 and rep["edges_moved_rotation_deg"] < 0.05
    assert rep["sigma_weakest_planes_only_m"] > rep["sigma_weakest_m"]
    line = next(x for x in ExtrinsicsReport(rep).summary_lines() if x.startswith("  constraints:"))
    assert f"edges {rep['n_edge_crossings']} crossings" in line and "reflectivity pattern not used" in line
    assert all(Path(c).name == Path(i).stem + "_full.pcd" for i, c in rep["pairs"].items())


def test_views_bag_calibrates_as_the_folder_it_was_written_from(os0_views: Path, tmp_path: Path):
    """`calib extrinsics --views BAG`: a ROS1 bag written with rosbags from the first 8 poses of an exported views
    folder, as a camera streaming while the board is held still: each pose's image at 10 Hz for half a second
    (rgb8 Images), its cloud as an organised PointCloud2 in the middle, poses 2 s apart. The held-still stretches
    are the 8 poses, and the extrinsic is the folder's (same images, same returns)."""
    from limrsf.drivers.bag import write_bag
    from limrsf.frames import CameraFrame
    from limrsf.session import read_image

    folder = _copy_views(os0_views, tmp_path / "views8", 8)
    pairs = find_view_files(folder).pairs
    period, held = 100_000_000, 5

    def camera():
        for k, (img, _) in enumerate(pairs):
            image = read_image(img)
            for j in range(held):
                t = (k + 1) * 2_000_000_000 + j * period
                yield CameraFrame(held * k + j, image, t, t, 0.0, 0.0)

    lidar = [read_cloud(c, k, (k + 1) * 2_000_000_000 + 2 * period)[0] for k, (_, c) in enumerate(pairs)]
    written = write_bag(tmp_path / "views.bag", lidar, camera(), fmt="ros1")
    assert (written.lidar, written.camera) == (8, 8 * held)
    reps = {}
    for name, src in (("bag", tmp_path / "views.bag"), ("folder", folder)):
        r = _cli("calib", "extrinsics", "--camera", str(os0_views / "gt" / "camera.yaml"), "--views", str(src),
                 "--board", BIG_BOARD, "--out", str(tmp_path / f"{name}.yaml"), "--json", str(tmp_path / f"{name}.json"),
                 cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        reps[name] = json.loads((tmp_path / f"{name}.json").read_text())
    bag, ref = reps["bag"], reps["folder"]
    T_bag, T_ref = read_extrinsics_yaml(tmp_path / "bag.yaml"), read_extrinsics_yaml(tmp_path / "folder.yaml")
    print(f"bag against folder: {rotation_angle_deg(T_bag, T_ref):.2e} deg, "
          f"{np.linalg.norm(T_bag[:3, 3] - T_ref[:3, 3]):.2e} m; truth {errors(os0_views, tmp_path / 'bag.yaml')}")
    assert bag["n_views"] == bag["n_views_used"] == ref["n_views_used"] == 8 and bag["rejected_views"] == []
    assert bag["n_plane_points"] == ref["n_plane_points"] and bag["n_edge_crossings"] == ref["n_edge_crossings"]
    # The same returns and images; the grey images the corners are found in are made differently (a file read as
    # grey, a bag's RGB converted), measured 1.2e-4 deg and 2.4e-6 m apart: under 1 % of the reported 1-sigma.
    assert rotation_angle_deg(T_bag, T_ref) < 5e-4 and np.linalg.norm(T_bag[:3, 3] - T_ref[:3, 3]) < 2e-5


# ---- bad input at the CLI ---------------------------------------------------------------------------------------

def _copy_views(src: Path, dst: Path, n: int) -> Path:
    for sub in ("images", "pcd"):
        (dst / sub).mkdir(parents=True)
        for f in sorted((src / sub).iterdir())[:n]:
            shutil.copy(f, dst / sub / f.name)
    return dst


@pytest.mark.parametrize("case, needle, blamed", [
    ("no_pairs", "no board views", "bad"),
    ("images_only", "images without clouds: images/a.png, images/b.png", "bad"),
    ("mixed", "another sensor", "_full.pcd"),
    ("board_size", "smaller than its pattern", None),
    ("camera_size", "wrong camera.yaml", "camera.yaml"),
    ("pcd_type", "unknown type", "_full.pcd"),
    ("pcd_truncated", "truncated", "_full.pcd"),
])
def test_views_bad_input_is_one_line_naming_the_file(os0_views: Path, tmp_path: Path, case: str, needle: str,
                                                       blamed: str | None):
    from limrsf.camera import read_camera_yaml, write_camera_yaml
    from limrsf.session import write_image

    bad, board, camera = tmp_path / "bad", BIG_BOARD, os0_views / "gt" / "camera.yaml"
    if case == "no_pairs":
        write_image(bad / "images" / "a.png", np.zeros((8, 8, 3), np.uint8))
        (bad / "pcd").mkdir()
        shutil.copy(sorted((os0_views / "pcd").iterdir())[0], bad / "pcd" / "b.pcd")
    elif case == "images_only":
        for n in ("a", "b"):
            write_image(bad / "images" / f"{n}.png", np.zeros((8, 8, 3), np.uint8))
        (bad / "pcd").mkdir()
        (bad / "pcd" / "c.pcd").write_bytes(b"")
    else:
        _copy_views(os0_views, bad, 2)
    last = sorted((bad / "pcd").glob("*.pcd"))[-1] if (bad / "pcd").is_dir() else None
    if case == "mixed":  # the second cloud from another sensor: a 16-beam LiDAR's unorganised cloud
        a = read_pcd(last).points.reshape(-1)
        write_pcd(last, a[a["ring"] < 16][["x", "y", "z", "ring"]], "binary")
    elif case == "board_size":
        board = BIG_BOARD + ":size=1.0x1.0"
    elif case == "camera_size":
        import dataclasses

        camera = tmp_path / "camera.yaml"
        write_camera_yaml(camera, dataclasses.replace(read_camera_yaml(os0_views / "gt" / "camera.yaml"), width=1280,
                                                      height=1024))
    elif case == "pcd_type":
        raw = last.read_bytes()
        last.write_bytes(raw.replace(b"\nTYPE F", b"\nTYPE X", 1))
    elif case == "pcd_truncated":
        last.write_bytes(last.read_bytes()[:-1000])
    r = _cli("calib", "extrinsics", "--camera", str(camera), "--views", str(bad), "--board", board,
             "--out", str(tmp_path / "e.yaml"), cwd=tmp_path)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert needle in lines[0], lines[0]
    if blamed is not None:
        assert blamed in lines[0], lines[0]
    assert "Traceback" not in r.stderr and not (tmp_path / "e.yaml").exists()


# ---- other sensors ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("model", ["os0-128", "os1-64"])
def test_beam_tables_written_into_metadata_by_our_writer(tmp_path: Path, model: str):
    from limrsf.drivers.ouster_meta import load_meta, model_intrinsics, simulated_meta, write_meta

    meta = simulated_meta(model, 2048, 10)
    write_meta(tmp_path / "m.json", meta)
    back, src = load_meta(tmp_path / "m.json"), model_intrinsics(model)
    assert back.columns == 2048 and back.pixels_per_column == len(src["beam_altitude_angles"])
    assert np.allclose(back.beam_altitude_deg, src["beam_altitude_angles"])
    assert np.allclose(back.beam_azimuth_deg, src["beam_azimuth_angles"])
    assert np.array_equal(back.pixel_shift_by_row, 2 * np.asarray(src["pixel_shift_by_row"]))  # 1024 -> 2048
    from ouster.sdk.core import SensorInfo  # and Ouster's own parser reads the same table

    info = SensorInfo((tmp_path / "m.json").read_text())
    assert info.format.columns_per_frame == 2048 and np.allclose(info.beam_altitude_angles, src["beam_altitude_angles"])


def _calibrate(folder: Path, tmp_path: Path) -> tuple[float, float, dict]:
    from limrsf.calib.extrinsics_session import run_extrinsics

    spec = (folder / "gt" / "board.txt").read_text().splitlines()[0]
    rep = run_extrinsics(folder / "gt" / "camera.yaml", tmp_path / "e.yaml", views_config(1), views=folder, board=spec)
    return (*errors(folder, tmp_path / "e.yaml"), rep)


@pytest.mark.parametrize("model, seed", [("os0-128", 104), ("os1-64", 105)])
def test_denser_ouster_sensors_within_the_os0_32_limits(tmp_path: Path, model: str, seed: int):
    """OS0-128 and OS1-64 at 2048 x 10 (8 poses, one frame each): within the OS0-32's limits."""
    folder = simulated_views(tmp_path / "v", seed, 8, lidar=model)
    rot, trans, rep = _calibrate(folder, tmp_path)
    print(f"{model}: rotation {rot:.4f} deg, translation {1000 * trans:.2f} mm, views {rep['n_views_used']}/8")
    assert rot <= 0.05 and trans <= 0.003
    assert rep["n_views_used"] >= 6


# ---- the weakest direction ---------------------------------------------------------------------------------------

def test_weakest_direction_of_a_covariance():
    from limrsf.calib.extrinsics_session import WEAK_DIRECTION_WARN_M, weakest_direction

    d = np.array([0.2, -0.9, 0.3]) / np.linalg.norm([0.2, -0.9, 0.3])
    for sigma in (0.5 * WEAK_DIRECTION_WARN_M, 2 * WEAK_DIRECTION_WARN_M):
        cov = np.diag([1e-8] * 3 + [1e-6] * 3)
        cov[3:, 3:] += (sigma**2 - 1e-6) * np.outer(d, d)
        w = weakest_direction(cov)
        assert abs(abs(np.dot(w["weakest_direction"], d)) - 1) < 1e-9 and np.isclose(w["sigma_weakest_m"], sigma)
        assert len(w["warnings"]) == (sigma > WEAK_DIRECTION_WARN_M)


def test_boards_tilted_alike_leave_a_weak_direction_and_say_so():
    """Boards all facing the rig (tilts within 2 degrees) against boards tilted up to 40 degrees, same seed, board
    planes only (the edges that fix it are tests/test_calib_edges.py's): the reported weakest direction's sigma is
    several times larger, and the error along it stays within 3 sigma."""
    from limrsf.boards import parse_board
    from limrsf.calib.board_planes import solve_board_views
    from limrsf.calib.extrinsics_session import board_views, weakest_direction
    from limrsf.config import Config
    from limrsf.datasets.calib_capture import extrinsics_capture
    from limrsf.datasets.camera_sim import blackfly_s_model
    from limrsf.datasets.room import build_room
    from limrsf.datasets.sim_room import calibration_rig_pose, rig_extrinsic

    cfg = Config()
    room, cam, T_true, spec = build_room(cfg.sim, small=True, seed=0), blackfly_s_model(cfg.camera), rig_extrinsic(cfg), \
        parse_board(BIG_BOARD)
    out = {}
    for tilt in (2.0, 40.0):
        cap = extrinsics_capture(room.scene, spec, cam, T_true, calibration_rig_pose(room, cfg), 10, 106, cfg.lidar,
                                 distance_m=(1.2, 3.0), max_tilt_deg=tilt)
        views = board_views(cap.view_captures(0.3, np.random.default_rng(106)), cam, cap.meta, cfg.extrinsics).views
        r = solve_board_views(cam, views, cfg.extrinsics, use_edges=False)
        w = weakest_direction(r.uncertainty.covariance)
        err = float(abs((r.T_camera_lidar[:3, 3] - T_true[:3, 3]) @ w["weakest_direction"]))
        out[tilt] = (w["sigma_weakest_m"], err, w["weakest_direction"])
        print(f"tilt {tilt:g}: weakest {np.round(w['weakest_direction'], 2)} sigma {1000 * w['sigma_weakest_m']:.2f} mm, "
              f"error along it {1000 * err:.2f} mm")
        assert err <= 3 * w["sigma_weakest_m"]
    assert out[2.0][0] >= 4 * out[40.0][0]
    assert abs(out[2.0][2][1]) > 0.7  # boards facing a camera at about their height: the vertical is weakest


# Measured on held-out seeds, 12 poses, one frame each (bench/bench_rigs.py seeds 120-122, and seeds 102, 107, 108):
# the 16-beam LiDAR 0.016-0.032 deg and 0.5-1.2 mm (reported 1-sigma ~0.02 deg, 0.6 mm; 12-16 rings on the board),
# the fisheye 0.012-0.047 deg and 0.2-0.8 mm (2-5 of 12 views lost, most not detected near the rim). The limits: about the
# worst seen plus the reported 1-sigma, so that a real regression (a factor of two) fails.
SPARSE_LIMITS = {("vlp16", "blackfly-s"): (0.06, 0.0025), ("os0-32", "fisheye190"): (0.08, 0.002)}


@pytest.mark.parametrize("lidar, camera, seed", [("vlp16", "blackfly-s", 107), ("os0-32", "fisheye190", 108)])
def test_sixteen_beam_pcd_views_and_the_fisheye(tmp_path: Path, lidar: str, camera: str, seed: int):
    """The 16-beam LiDAR's unorganised PCD views (ring field, binary_compressed) and the 190-degree equidistant
    fisheye, through the whole path (detection on the distorted image, PnP and the joint solve through the
    fisheye model, the overlay): within the limits measured for them."""
    from limrsf.camera import read_camera_yaml

    folder = simulated_views(tmp_path / "v", seed, 12, lidar=lidar, camera=camera)
    cloud = read_pcd(sorted((folder / "pcd").glob("*.pcd"))[0])
    if lidar == "vlp16":
        assert not cloud.organised and "ring" in cloud.fields and cloud.encoding == "binary_compressed"
        assert int(cloud.points["ring"].max()) == 15
    else:
        assert read_camera_yaml(folder / "gt" / "camera.yaml").distortion_model == "equidistant"
    rot, trans, rep = _calibrate(folder, tmp_path)
    print(f"{lidar} {camera}: rotation {rot:.4f} deg, translation {1000 * trans:.2f} mm, views "
          f"{rep['n_views_used']}/12, rejected {rep['rejected_why']}")
    rot_max, trans_max = SPARSE_LIMITS[(lidar, camera)]
    assert rot <= rot_max and trans <= trans_max
    assert rep["n_views_used"] >= 7 and Path(rep["overlay"]).is_file()

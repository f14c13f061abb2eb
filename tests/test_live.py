"""`limrsf live --replay`: the small synthetic session replayed on its sensor clock, served to a fake Unity client."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from limrsf.config import Config, apply_overrides
from limrsf.mesh.io import read_mesh_ply
from limrsf.mesh.types import Mesh

# Poisson's finest cell 0.12 m (depth 7 in the small room) keeps a mesh version near 5 s on 2 busy cores; the batch
# side of the comparison uses the same mesh configuration.
FAST = {"mesh": {"fast_cell_m": 0.12}, "serve": {"port": 0}}
BLIND_TOPIC = "/limrsf/blind_regions"


def _cfg(**sections) -> Config:
    values = {k: dict(v) for k, v in FAST.items()}
    for name, kv in sections.items():
        values.setdefault(name, {}).update(kv)
    return apply_overrides(Config(), values, "test")


def _gt(session: Path) -> tuple[Path, Path]:
    return session / "gt" / "camera.yaml", session / "gt" / "extrinsics.yaml"


def _frame_stamps(session: Path) -> list[int]:
    from limrsf.drivers.sources import open_source
    from limrsf.fusion.deskew import frame_span_ns

    return [frame_span_ns(f)[1] for f in open_source(session).lidar_frames()]


@pytest.fixture(scope="module")
def live_run(small_session, tmp_path_factory):
    """One replay at real speed with a fake Unity client (MeshReceiver + a String subscriber) connected as soon
    as the server listens."""
    from limrsf.live import run_live
    from limrsf.mr_client.fake_unity import FakeUnityConnection, MeshReceiver
    from limrsf.mr_client.messages import STRING

    out = tmp_path_factory.mktemp("live") / "out"
    texts: list[str] = []
    clients: list[tuple[FakeUnityConnection, MeshReceiver]] = []

    def serving(info) -> None:
        conn = FakeUnityConnection(info.host, info.port)
        receiver = MeshReceiver(conn, info.topic)
        conn.subscribe(BLIND_TOPIC, STRING, texts.append)
        conn.connect()
        conn.wait_messages(info.topic, 1, 20)  # the first version, before the loop goes on
        clients.append((conn, receiver))

    camera, extrinsics = _gt(small_session)
    # A queue that never fills: on a machine busy with other tests the loop falls behind, and would shed its
    # refinement or drop frames; the comparisons with batch below are of the same odometry.
    res = run_live(small_session, camera, extrinsics, _cfg(live={"queue_frames": 1000}), out=out, speed=1.0,
                   serve=True, on_serving=serving, show_status=False)
    conn, receiver = clients[0]
    conn.wait_messages("/limrsf/mesh", res.report["updates"], 20)
    meshes = [r for r in conn.received if r.topic == "/limrsf/mesh"]
    conn.close()
    return res, out, meshes, receiver, texts


def test_meshes_reach_the_client_stamped_with_their_newest_frame(live_run, small_session):
    res, _, meshes, receiver, _ = live_run
    stamps = [m.message.header.stamp_ns for m in meshes]
    frames = _frame_stamps(small_session)
    assert len(meshes) >= 2 and receiver.meshes_received == len(meshes)
    # The last version is the whole map again with the mesh section's settings: the same newest frame as the one before
    assert all(b > a for a, b in zip(stamps[:-1], stamps[1:-1])) and stamps[-1] == stamps[-2], stamps
    assert set(stamps) <= set(frames), "a header stamp that is no LiDAR frame's sensor time"
    assert stamps[-1] == frames[-1], "the last version does not hold the last frame"
    assert stamps == res.report["stamps_ns"]
    assert len(receiver.mesh.vertices) == len(meshes[-1].message.positions) > 0


def test_report_and_outputs(live_run, small_session):
    from limrsf.ply import read_ply
    from limrsf.trajectory import read_tum

    res, out, meshes, _, _ = live_run
    r = json.loads((out / "live_report.json").read_text())
    n = len(_frame_stamps(small_session))
    assert r["frames_in"] == n and r["frames_mapped"] == n
    assert r["frames_dropped"] == 0, "frames dropped at real speed"
    assert r["updates"] == len(meshes) == r["serve"]["versions"]
    lat = r["latency_s"]
    assert lat["n"] == n  # every frame reached a published mesh
    assert 0 < lat["p50"] <= lat["p95"] <= lat["max"] < r["duration_s"]
    assert r["latency_to"] == "published" and r["stop_reason"] == "end of replay"
    assert 50 < r["peak_rss_mb"] < 4000
    vert, _, _ = read_ply(out / "colored.ply")
    assert len(vert["x"]) == r["map_voxels"] > 10_000
    assert {"view_count", "point_count"} <= vert.keys()
    traj = read_tum(out / "poses.tum")
    assert len(traj) >= n and traj.span_ns[1] == _frame_stamps(small_session)[-1]
    mesh = read_mesh_ply(out / "mesh" / "mesh_full.ply")
    assert "blind" in mesh.properties and (out / "mesh" / "mesh_simplified.glb").is_file()
    assert not (out / ".live-updates").exists()


def test_blind_regions_published_as_json(live_run):
    res, _, _, _, texts = live_run
    assert texts, "nothing received on the blind regions topic"
    last = json.loads(texts[-1])
    assert last["stamp_ns"] == res.report["stamps_ns"][-1]
    assert [g["text"] for g in last["regions"]] == [g["text"] for g in res.report["blind_regions"]]
    areas = [g["area_m2"] for g in last["regions"]]
    assert areas == sorted(areas, reverse=True) and areas[0] > 0


def _blind_f1(test: Mesh, reference: Mesh) -> float:
    """Area-weighted F1 of `test`'s blind vertices against the label of the nearest `reference` vertex."""
    _, j = cKDTree(reference.vertices).query(test.vertices)
    ref = reference.properties["blind"][j] != 0
    got = test.properties["blind"] != 0
    w = test.vertex_areas()
    tp, fp, fn = w[got & ref].sum(), w[got & ~ref].sum(), w[~got & ref].sum()
    return float(2 * tp / max(2 * tp + fp + fn, 1e-12))


def test_final_blind_set_agrees_with_the_batch_pipeline(live_run, small_session, tmp_path):
    """Batch on the same data with the same odometry: `limrsf colorize --odometry` with the passes the loop's
    odometry makes (fusion.kiss_refine_passes 1: the loop's plain kiss-icp refined at the end, or online frame by
    frame), then `limrsf mesh`, same config. Measured F1 1.000 both ways (the live loop maps each frame with the
    poses bracketing it, as the batch does). Against the batch's default two passes the live set scores lower
    (bench/bench_live.py); against the truth the two are within 0.05 F1 (the next test)."""
    from limrsf.fusion.pipeline import colorize_session
    from limrsf.mesh.pipeline import mesh_cloud

    _, out, _, _, _ = live_run
    cfg = _cfg()
    cfg = _cfg(fusion={"kiss_refine_passes": int(cfg.live.refine_odometry or cfg.live.refine_at_end)})
    camera, extrinsics = _gt(small_session)
    colorize_session(small_session, camera, extrinsics, odometry=True, out=tmp_path / "colored.ply", cfg=cfg,
                     show_progress=False)
    mesh_cloud(tmp_path / "colored.ply", tmp_path / "mesh", cfg, show_progress=False)
    live = read_mesh_ply(out / "mesh" / "mesh_full.ply")
    batch = read_mesh_ply(tmp_path / "mesh" / "mesh_full.ply")
    f1 = min(_blind_f1(live, batch), _blind_f1(batch, live))
    assert f1 >= 0.99, f"live against batch blind-set F1 {f1:.3f}"


def test_versions_held_to_the_time_budget():
    """live.version_budget_s: a version over it makes the next a level coarser, but not coarser than
    live.coarsest_cell_m over the map (depth 5 in the 7 m room); one whose Poisson time x LEVEL_COST would still fit
    makes the next a level finer; one the cell kept below the cap, or no budget, lifts the cap."""
    from limrsf.live.loop import LEVEL_COST, next_depth
    from limrsf.live.mesher import MeshDone

    live = Config().live  # budget 0.7 s, coarsest cell 0.3 m
    def done(depth: int, mesher_s: float, poisson_s: float, extent_m: float = 7.0) -> MeshDone:
        return MeshDone(1, Path("."), None, mesh_s=mesher_s, depth=depth, poisson_s=poisson_s, extent_m=extent_m)

    assert next_depth(live, 1.1, done(6, 1.0, 0.6), None) == 5  # over: coarser
    assert next_depth(live, 1.1, done(5, 0.9, 0.3), 5) == 5  # over, but 0.25 m is depth 5 over 7.7 m: stays
    assert next_depth(live, 1.1, done(6, 0.9, 0.3, 13.0), None) == 6  # the lab's 13 m: depth 6 is its coarsest
    assert next_depth(live, 1.1, done(7, 0.9, 0.3, 13.0), None) == 6
    assert next_depth(live, 1.1, done(7, 0.9, 0.3, 15.2), None) == 6  # the lab's map spans 15.2 m: still 6
    fits = 0.7 - (LEVEL_COST - 1.0) * 0.1
    assert next_depth(live, 1.1, done(5, fits - 0.01, 0.1), 5) == 6  # a level finer would fit: finer
    assert next_depth(live, 1.1, done(5, fits + 0.01, 0.1), 5) == 5  # would not: stays
    assert next_depth(live, 1.1, done(4, 0.2, 0.1), 5) is None  # the cell chose below the cap: no cap
    unlimited = apply_overrides(Config(), {"live": {"version_budget_s": 0}}, "test").live
    assert next_depth(unlimited, 1.1, done(6, 5.0, 4.0), None) is None  # no budget


def test_odometry_while_scanning_takes_its_voxel_from_the_scene(small_session):
    """kiss-icp while scanning (live.kiss_voxel_m 0): the first frame's 90th-percentile range / 15, between the
    fusion section's voxel and 3x it: the small room's 3.7 m keeps the fusion's 0.35 m, a frame of twice the
    ranges (a room twice the size) gets 2 x 3.7 / 15 = 0.49 m; a voxel given is taken as it is. The refinement at
    the end registers with the fusion section itself, as the batch does."""
    from dataclasses import replace

    from limrsf.drivers.sources import open_source
    from limrsf.fusion.odometry import kiss_config
    from limrsf.live.loop import scanning_fusion

    cfg = Config()
    base = kiss_config(cfg.fusion).mapping.voxel_size  # max range / 100
    first = next(iter(open_source(small_session).lidar_frames()))
    p90 = np.percentile(first.range_mm[first.returns], 90) * 1e-3
    assert 3.0 < p90 < 0.35 * 15  # the small room
    voxel = lambda c, f=None: kiss_config(scanning_fusion(c, f)).mapping.voxel_size  # noqa: E731
    assert voxel(cfg, first) == pytest.approx(base)
    assert voxel(cfg) == pytest.approx(base)  # before a frame: the fusion section's
    wide = replace(first, range_mm=first.range_mm * 2)
    assert voxel(cfg, wide) == pytest.approx(2 * p90 / 15, rel=1e-3)
    far = replace(first, range_mm=first.range_mm * 20)
    assert voxel(cfg, far) == pytest.approx(3 * base)  # at most 3x
    given = apply_overrides(cfg, {"live": {"kiss_voxel_m": 0.5}}, "test")
    assert voxel(given, first) == pytest.approx(0.5)
    assert scanning_fusion(cfg, first).merge_rows == cfg.live.merge_rows


def test_guidance_words_and_regions():
    """Two blind squares on a grid: the larger first, each said from the pose (x forward, y left, z up)."""
    from limrsf.live import blind_regions, describe

    n = 41  # a 4 m x 4 m floor of 0.1 m cells at z = -1.2 m (below the sensor)
    g = np.arange(n) * 0.1 - 2.0
    X, Y = np.meshgrid(g, g, indexing="ij")
    v = np.stack([X.ravel(), Y.ravel(), np.full(X.size, -1.2)], axis=1)
    k = np.arange(n * n).reshape(n, n)
    a, b, c, d = k[:-1, :-1].ravel(), k[1:, :-1].ravel(), k[1:, 1:].ravel(), k[:-1, 1:].ravel()
    tri = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    blind = ((X < -1.0) & (Y > 1.0)).ravel() | ((X > 1.5) & (Y < -1.5)).ravel()  # behind-left (larger), ahead-right
    mesh = Mesh(v, tri, properties={"blind": blind})
    regions = blind_regions(mesh, np.eye(4), n=3)
    assert len(regions) == 2 and regions[0].area_m2 > regions[1].area_m2 > 0
    assert regions[0].text.endswith("behind you, left, low") and regions[1].text.endswith("ahead of you, right, low")
    assert regions[0].area_m2 == pytest.approx(1.0 * 0.95, rel=0.15)  # 1.0 m x 0.95 m of grid, +- half a cell
    # The same region seen after turning the rig round (yaw 180 degrees) is ahead and to the right.
    T = np.diag([-1.0, -1.0, 1.0, 1.0])
    assert blind_regions(mesh, T, n=1)[0].text.endswith("ahead of you, right, low")
    assert describe(np.array([0.0, -2.0, 1.0])) == "2.0 m to your right, high"
    assert blind_regions(mesh, np.eye(4), n=3, min_area_m2=0.5)[0].area_m2 == regions[0].area_m2
    assert len(blind_regions(mesh, np.eye(4), n=3, min_area_m2=0.5)) == 1


def test_truncated_replay_keeps_what_came_and_counts_drops(small_session, tmp_path):
    """A pcap cut off mid-packet: no crash, the frames before the cut mapped and written; at 20x speed with a
    one-frame queue the loop cannot keep up, and every frame is either mapped or counted as dropped."""
    from limrsf.live import run_live

    session = tmp_path / "session"
    shutil.copytree(small_session, session, ignore=shutil.ignore_patterns("calib"))
    pcap = session / "lidar.pcap"
    data = pcap.read_bytes()
    pcap.write_bytes(data[: int(len(data) * 0.6) + 7])
    camera, extrinsics = _gt(session)
    cfg = _cfg(live={"queue_frames": 1, "update_period_s": 1000.0})
    res = run_live(session, camera, extrinsics, cfg, out=tmp_path / "out", speed=20.0, show_status=False)
    r = json.loads((tmp_path / "out" / "live_report.json").read_text())
    n_full = len(_frame_stamps(small_session))
    assert r["stop_reason"] == "replay ended early"
    assert any("lidar.pcap" in w for w in r["warnings"]), r["warnings"]
    assert 0 < r["frames_in"] < n_full
    assert r["frames_dropped"] > 0
    assert r["frames_mapped"] + r["frames_dropped"] + r["frames_skipped"] + len(r["frames_jumped"]) == r["frames_in"]
    # The first frame goes out at once, the rest as a version made while scanning at the end, then the whole map
    # with the mesh section's settings
    assert r["updates"] == 3 and (tmp_path / "out" / "mesh" / "mesh_full.ply").is_file()
    assert (tmp_path / "out" / "colored.ply").is_file() and res.report["frames_in"] == r["frames_in"]


def test_missing_calibration_file_is_one_line(small_session, tmp_path, capsys):
    from limrsf.cli import main

    _, extrinsics = _gt(small_session)
    missing = tmp_path / "nope.yaml"
    code = main(["live", "--replay", str(small_session), "--camera-calib", str(missing), "--extrinsics",
                 str(extrinsics), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and str(missing) in err[0], err
    assert not (tmp_path / "out").exists()


def test_port_taken_is_one_line_and_the_map_is_kept(small_session, tmp_path, capsys):
    """The server starts with the first mesh: a port already taken then ends the run with one line, exit 2, and
    what was mapped is written (the report says why it stopped)."""
    import socket

    from limrsf.cli import main

    camera, extrinsics = _gt(small_session)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        code = main(["--quiet", "--set", "mesh.fast_cell_m=0.12", "--set", "live.update_period_s=1000", "live",
                     "--replay", str(small_session), "--camera-calib", str(camera), "--extrinsics", str(extrinsics),
                     "--serve", "--port", str(port), "--speed", "20", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and str(port) in err[0], err
    r = json.loads((tmp_path / "out" / "live_report.json").read_text())
    assert r["stop_reason"].startswith("stopped by an error") and r["frames_mapped"] > 0
    assert (tmp_path / "out" / "colored.ply").is_file() and (tmp_path / "out" / "poses.tum").is_file()


def test_ctrl_c_writes_what_it_has(small_session, tmp_path):
    """`limrsf live` as a process, SIGINT once the first mesh is served (the replay at a quarter speed still
    running): exit 0, the map, trajectory, last mesh and report written, the stop said."""
    import signal
    import subprocess
    import sys

    camera, extrinsics = _gt(small_session)
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "limrsf", "--quiet", "--set", "mesh.fast_cell_m=0.12", "--set", "live.update_period_s=1",
         "live", "--replay", str(small_session), "--camera-calib", str(camera), "--extrinsics", str(extrinsics),
         "--serve", "--port", "0", "--speed", "0.25", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stdout.readline()  # "serving ...": the first version is out
        assert first.startswith("serving"), first + proc.stderr.read()
        proc.send_signal(signal.SIGINT)
        rest, err = proc.communicate(timeout=300)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    r = json.loads((out / "live_report.json").read_text())
    assert r["stop_reason"] == "interrupted (Ctrl-C)" and r["updates"] >= 1
    assert r["frames_in"] < len(_frame_stamps(small_session))  # stopped before the replay's end
    assert (out / "colored.ply").is_file() and (out / "poses.tum").is_file() and (out / "mesh" / "mesh_full.ply").is_file()
    assert "interrupted" in rest


class _Edited:
    """A recorded session whose LiDAR stream is edited on the way out (frames left out, frames turned), all else
    the session's: a replay with a silent stretch and a pose jump, through the real reader."""

    def __init__(self, source, skip: range, turn_from: int, turn_deg: float) -> None:
        self._source, self.skip, self.turn_from = source, skip, turn_from
        c, s = np.cos(np.radians(turn_deg)), np.sin(np.radians(turn_deg))
        self.R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def __getattr__(self, name):
        return getattr(self._source, name)

    def lidar_frames(self):
        from dataclasses import replace

        for k, f in enumerate(self._source.lidar_frames()):
            if k in self.skip:
                continue
            # The rig turned 90 deg within one frame: no carried rig does that, so odometry must not follow it.
            yield replace(f, xyz=f.xyz @ self.R.T) if k >= self.turn_from else f


def test_guarded_odometry_no_false_jumps_refines_and_catches_a_turn(small_session):
    """On the real walk the guard flags nothing: unrefined it leaves kiss-icp's poses as they are, refined online
    it comes closer to the truth (ATE 5.1 -> 4.3 cm measured; batch's two passes 4.1). A 90-degree turn within one
    frame is flagged at that frame, and the poses after it go on from where the motion before led."""
    from limrsf.drivers.sources import open_source
    from limrsf.eval.map_accuracy import absolute_trajectory_error
    from limrsf.fusion.odometry import GuardedOdometry, Odometry
    from limrsf.trajectory import read_tum
    from limrsf.transforms import rotation_angle_deg

    cfg = Config()
    limits = (cfg.live.max_speed_m_s, cfg.live.max_turn_deg_s)
    frames = list(open_source(small_session).lidar_frames())
    plain, guarded = Odometry(cfg.fusion), GuardedOdometry(cfg.fusion, *limits, refine=False)
    refined = GuardedOdometry(cfg.fusion, *limits, refine=True)
    shed = GuardedOdometry(cfg.fusion, *limits, refine=True)  # refinement dropped half-way (the loop behind)
    for k, f in enumerate(frames):
        plain.step(f)
        guarded.step(f)
        refined.step(f)
        if k == 30:
            shed.stop_refining()
        shed.step(f)
    assert guarded.jumps == [] and refined.jumps == [] and shed.jumps == [] and not shed.refine
    np.testing.assert_allclose(shed.trajectory().poses[:31], refined.trajectory().poses[:31], atol=1e-9)
    step = np.linalg.norm(np.diff(shed.trajectory().poses[:, :3, 3], axis=0), axis=1)
    assert step[29:33].max() < 2 * np.median(step), step[29:33]  # carried on without a step
    np.testing.assert_allclose(guarded.trajectory().poses, plain.trajectory().poses, atol=1e-9)
    gt = read_tum(small_session / "gt" / "trajectory.tum")
    ate_plain = absolute_trajectory_error(plain.trajectory(), gt)[0]
    ate_refined = absolute_trajectory_error(refined.trajectory(), gt)[0]
    assert ate_refined < 0.93 * ate_plain, (ate_refined, ate_plain)  # measured 0.83

    edited = list(_Edited(open_source(small_session), range(0), 30, 90.0).lidar_frames())
    g = GuardedOdometry(cfg.fusion, *limits)
    jumped = [k for k, f in enumerate(edited) if (s := g.step(f)) is not None and s[2]]
    assert jumped == [30], g.jumps

    def steps(P):
        return np.array([rotation_angle_deg(P[k], P[k + 1]) for k in range(len(P) - 1)])

    # No 90-degree step left in the trajectory: the largest is the walk's own (kiss-icp's first frames turn most).
    assert steps(g.trajectory().poses).max() <= steps(refined.trajectory().poses).max() + 1.0


def test_silent_lidar_and_lost_track_are_said_and_the_map_kept(small_session, tmp_path):
    """Frames 25-49 never come (2.5 s of silence) and the rig 'turns' 90 deg at frame 12: the loop says both,
    keeps serving, maps the frames around them, and leaves the jumped frame out of the map."""
    from limrsf.drivers.sources import open_source
    from limrsf.live import run_live

    camera, extrinsics = _gt(small_session)
    source = _Edited(open_source(small_session), range(25, 50), 12, 90.0)
    res = run_live(source, camera, extrinsics, _cfg(live={"update_period_s": 1000.0}), out=tmp_path / "out",
                   speed=1.0, show_status=False)
    r = json.loads((tmp_path / "out" / "live_report.json").read_text())
    # Frames are numbered as they came (the left-out ones not counted). kiss-icp may lose track again just after
    # the silence (its constant-velocity guess spans one frame, not the gap): the guard catches that too.
    assert r["frames_jumped"][0] == 12 and all(k >= 25 for k in r["frames_jumped"][1:]), r["warnings"]
    assert any("lost track at frame 12" in w for w in r["warnings"])
    assert len(r["silences"]) == 1 and r["silences"][0]["after_frame"] == 24
    assert 2.0 < r["silences"][0]["duration_s"] < 4.0
    assert any("went silent after frame 24" in w for w in r["warnings"])
    assert r["frames_mapped"] == 60 - 25 - len(r["frames_jumped"]) - r["frames_skipped"] and r["frames_dropped"] == 0
    assert r["updates"] >= 1 and res.report["frames_in"] == 35


def _need_aravis() -> None:
    pytest.importorskip("limrsf.drivers.aravis_camera")
    try:
        import gi

        gi.require_version("Aravis", "0.8")
        from gi.repository import Aravis  # noqa: F401
    except (ImportError, ValueError) as exc:
        pytest.skip(f"Aravis 0.8 typelib / PyGObject not importable: {exc}")


def _rig(small_session: Path, tmp_path: Path, delay_s: float, rate: float = 1.0, **live) -> tuple[int, Path, Config]:
    """A free UDP port for the capture sent as the OS0-32 sends it, the fake camera's calibration (512 x 512) and
    the loop's configuration, the camera's clock offset set for a capture sent from `delay_s` after now at `rate`."""
    import socket
    import time

    from limrsf.camera import CameraModel, write_camera_yaml
    from limrsf.drivers.ouster import read_frames
    from limrsf.fusion.deskew import frame_span_ns

    _need_aravis()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    camera_yaml = tmp_path / "fake.yaml"
    write_camera_yaml(camera_yaml, CameraModel(512, 512, 400.0, 400.0, 256.0, 256.0, name="fake"))
    first_ns = frame_span_ns(next(iter(read_frames(small_session / "lidar.pcap"))))[0]
    offset_ms = (first_ns - (time.time_ns() + delay_s * 1e9)) / 1e6  # camera (wall) clock -> the capture's clock
    cfg = _cfg(lidar={"udp_port": port}, live={"update_period_s": 1000.0, "lidar_gone_s": 2.0, **live},
               fusion={"camera_offset_ms": offset_ms if rate == 1.0 else 0.0, "max_time_gap_ms": 400.0})
    return port, camera_yaml, cfg


def _recorded_payloads(session: Path) -> list[bytes]:
    from limrsf.drivers.pcap_io import read_udp

    return [p for _, _, p in read_udp(session / "lidar.pcap")]


def _assert_session_of_the_run(session: Path, r: dict, sent: list[bytes]) -> None:
    """The session the live loop recorded: every packet sent, in order and byte for byte; replayed, as many LiDAR
    frames as the loop was given (mapped or dropped); every camera frame the loop got written (or counted as
    dropped by the image writers); session.yaml saying why the loop stopped. (The packets' host stamps are not
    compared with the sending pace: the SDK's receive thread stamps a burst alike when it ran late.)"""
    from limrsf.drivers.sources import open_source
    from limrsf.session import read_image

    assert r["session"] == str(session)
    assert _recorded_payloads(session) == sent, "the recorded pcap is not the stream sent"
    src = open_source(session)
    info = src.session.info
    assert info["created_by"] == "limrsf live" and info["stop_reason"] == r["stop_reason"]
    assert sum(1 for _ in src.lidar_frames()) == info["lidar"]["frames"] == r["frames_in"]
    assert info["lidar"]["packets"] == len(sent) and info["lidar"]["socket_dropped"] == 0
    recs = src.session.camera_records()
    assert len(recs) > 10 and len(recs) + info["camera"]["dropped"] == r["camera_frames_in"], (len(recs), info)
    assert [x.index for x in recs] == list(range(len(recs))) and read_image(recs[-1].path).shape == (512, 512, 3)
    assert (session / "provenance.toml").is_file()


def test_live_rig_a_pcap_over_udp_and_the_aravis_fake_camera(small_session, tmp_path):
    """`limrsf live` on live sensors: the session's capture sent over UDP on loopback as the OS0-32 sends it, and
    Aravis's fake camera. Both streams are read as they come, the LiDAR frames mapped and meshed, and images paired
    with them once the camera's clock offset is given (the fake camera stamps wall time, the capture its own); both
    streams recorded into out/session as `limrsf record` records them."""
    from limrsf.drivers.ouster_replay import PcapReplayer
    from limrsf.live import run_live

    delay_s = 3.0  # the replayer starts sending this long after now, the loop ready by then
    port, camera_yaml, cfg = _rig(small_session, tmp_path, delay_s)
    with PcapReplayer(small_session / "lidar.pcap", port=port, rate=1.0, start_delay_s=delay_s) as rep:
        res = run_live(None, camera_yaml, small_session / "gt" / "extrinsics.yaml", cfg, out=tmp_path / "out",
                       show_status=False, lidar="127.0.0.1", camera_id="fake",
                       lidar_meta=small_session / "lidar.json")
    r = res.report
    n = len(_frame_stamps(small_session))
    assert rep.sent > 0 and r["stop_reason"].startswith("the LiDAR went silent"), r["stop_reason"]
    assert r["frames_in"] >= n - 2 and r["frames_dropped"] == 0 and r["frames_mapped"] >= n - 4
    assert r["camera_frames_in"] > 10 and r["frames_colored"] > 0.5 * r["frames_mapped"], r
    assert r["updates"] >= 1 and (tmp_path / "out" / "mesh" / "mesh_simplified.glb").is_file()
    _assert_session_of_the_run(tmp_path / "out" / "session", r, [p for _, p in rep.packets[:rep.sent]])
    assert f"session recorded in {tmp_path / 'out' / 'session'}" in "\n".join(res.summary_lines())


def test_live_rig_records_the_frames_its_queue_drops(small_session, tmp_path):
    """The capture, cut mid-frame, sent at 4x the sensor's rate to a loop with a one-frame queue: frames are
    dropped before mapping, yet the session holds every packet sent (the last ones too), and `limrsf live --replay` of it is given as many frames as
    the live loop was (packets are recorded where the sensor's reader receives them, before frame assembly)."""
    from limrsf.cli import main
    from limrsf.drivers.ouster_replay import PcapReplayer
    from limrsf.drivers.recorder import LIDAR_WRITE_BATCH
    from limrsf.live import run_live

    delay_s = 3.0
    port, camera_yaml, cfg = _rig(small_session, tmp_path, delay_s, rate=4.0, queue_frames=1)
    extrinsics = small_session / "gt" / "extrinsics.yaml"
    rep = PcapReplayer(small_session / "lidar.pcap", port=port, rate=4.0, start_delay_s=delay_s)
    del rep.packets[-(LIDAR_WRITE_BATCH // 2 + 5):]  # the capture cut mid-frame, its last packets written at the end
    with rep:
        res = run_live(None, camera_yaml, extrinsics, cfg, out=tmp_path / "out", show_status=False,
                       lidar="127.0.0.1", camera_id="fake", lidar_meta=small_session / "lidar.json")
    r = res.report
    assert r["frames_dropped"] > 0, "nothing dropped: the test would not show that dropped frames are recorded"
    session = tmp_path / "out" / "session"
    _assert_session_of_the_run(session, r, [p for _, p in rep.packets[:rep.sent]])
    rc = main(["--quiet", "--set", "mesh.fast_cell_m=0.12", "--set", "live.update_period_s=1000", "live", "--replay",
               str(session), "--camera-calib", str(camera_yaml), "--extrinsics", str(extrinsics), "--speed", "4",
               "--out", str(tmp_path / "replayed")])
    replayed = json.loads((tmp_path / "replayed" / "live_report.json").read_text())
    assert rc == 0 and replayed["frames_in"] == r["frames_in"] and replayed["session"] is None


def test_live_rig_ctrl_c_leaves_a_readable_session(small_session, tmp_path):
    """`limrsf live --lidar ... --camera fake --out DIR` as a process, SIGINT while the capture is still being sent:
    exit 0, and DIR/session holds a pcap readable to its end with every packet received up to the stop (a prefix
    of what was sent), as many frames as session.yaml says, and session.yaml saying it was interrupted."""
    import re
    import signal
    import subprocess
    import sys
    import time

    from limrsf.drivers.ouster import read_frames
    from limrsf.drivers.ouster_replay import PcapReplayer
    from limrsf.fileio import read_yaml
    from limrsf.session import open_session

    port, camera_yaml, _ = _rig(small_session, tmp_path, 0.0)
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "limrsf", "--set", "mesh.fast_cell_m=0.12", "--set", "live.update_period_s=1000",
         "--set", f"lidar.udp_port={port}", "live", "--lidar", "127.0.0.1", "--lidar-meta",
         str(small_session / "lidar.json"), "--camera", "fake", "--camera-calib", str(camera_yaml), "--extrinsics",
         str(small_session / "gt" / "extrinsics.yaml"), "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rep = PcapReplayer(small_session / "lidar.pcap", port=port, rate=1.0)
    try:
        deadline = time.monotonic() + 120
        while not (out / "session" / "camera" / "000003.png").exists() and time.monotonic() < deadline:
            time.sleep(0.1)  # the loop is reading the camera: the LiDAR socket is open
        rep.start()
        seen = []
        for line in proc.stderr:  # the status line, once a second
            seen.append(line)
            m = re.search(r"frames (\d+) in", line)
            if m and int(m.group(1)) >= 10:
                break
        proc.send_signal(signal.SIGINT)
        stdout, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
        rep.stop()
    assert proc.returncode == 0, "".join(seen) + err
    r = json.loads((out / "live_report.json").read_text())
    session = out / "session"
    info = read_yaml(session / "session.yaml")
    assert r["stop_reason"] == info["stop_reason"] == "interrupted (Ctrl-C)" and r["session"] == str(session)
    got = _recorded_payloads(session)
    assert 0 < len(got) == info["lidar"]["packets"] < len(rep.packets), "not stopped mid-capture, or packets lost"
    assert got == [p for _, p in rep.packets[:len(got)]]
    frames = sum(1 for _ in read_frames(session / "lidar.pcap"))  # readable to the end
    assert frames == info["lidar"]["frames"] and r["frames_in"] <= frames <= r["frames_in"] + 2, (frames, r)
    assert len(open_session(session).camera_records()) > 0 and f"session recorded in {session}" in stdout


def test_live_session_says_the_frames_its_pcap_holds(small_session, tmp_path):
    """The recording's frame count is of what lidar.pcap holds, packets read or not into frames: a stream stopped
    40 packets into its third frame, with a late packet of the first among them, is 3 frames, as its reader says
    (the live loop stops its reader between frames, the packets after the last frame it took still recorded)."""
    import socket

    from limrsf.drivers.ouster import open_meta_for, read_frames
    from limrsf.drivers.ouster_live import LiveSettings, OusterLive
    from limrsf.drivers.pcap_io import read_udp
    from limrsf.drivers.recorder import SessionWriter
    from limrsf.session import open_session

    packets = [(t, p) for t, _, p in read_udp(small_session / "lidar.pcap")][: 2 * 64 + 40]
    packets.insert(2 * 64 + 10, packets[5])  # a late packet of frame 0: discarded by the reader, no new frame
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    meta = open_meta_for(small_session / "lidar.pcap")
    with OusterLive("127.0.0.1", LiveSettings(lidar_port=port, imu_port=port + 1), meta=meta) as live:
        writer = SessionWriter(tmp_path / "session", live, None, "test", "test")
        for t, p in packets:
            writer.packet(t, p)
        writer.finish("stopped mid-frame")
    info = open_session(tmp_path / "session").info
    assert info["lidar"]["packets"] == len(packets) and info["stop_reason"] == "stopped mid-frame"
    assert info["lidar"]["frames"] == sum(1 for _ in read_frames(tmp_path / "session" / "lidar.pcap")) == 3


def test_live_blind_spots_score_against_the_truth_as_the_batch_does(live_run, small_session, tmp_path):
    """Scored against the session's blind-spot truth (limrsf.eval.blindspot_truth), the live loop's last mesh is
    within 0.05 F1 of the batch pipeline's as a user runs it (`limrsf colorize --odometry`, kiss-icp with its
    default refinement passes, then `limrsf mesh`, same mesh configuration). Both maps are in their odometry frame:
    each is put in the truth's by its trajectory's rigid alignment to the true one (as ATE is taken)."""
    from limrsf.eval.blindspot_truth import read_blindspot_truth, score_blind_vertices
    from limrsf.eval.map_accuracy import absolute_trajectory_error
    from limrsf.fusion.pipeline import colorize_session
    from limrsf.mesh.pipeline import mesh_cloud
    from limrsf.trajectory import read_tum

    _, out, _, _, _ = live_run
    cfg = _cfg()
    camera, extrinsics = _gt(small_session)
    colorize_session(small_session, camera, extrinsics, odometry=True, out=tmp_path / "colored.ply", cfg=cfg,
                     show_progress=False)
    mesh_cloud(tmp_path / "colored.ply", tmp_path / "mesh", cfg, show_progress=False)
    truth = read_blindspot_truth(small_session)

    gt = read_tum(small_session / "gt" / "trajectory.tum")

    def score(folder: Path):
        m = read_mesh_ply(folder / "mesh" / "mesh_simplified.ply")
        _, T = absolute_trajectory_error(read_tum(folder / "poses.tum"), gt)
        return score_blind_vertices(m.vertices @ T[:3, :3].T + T[:3, 3], m.properties["blind"] > 0, truth)

    live, batch = score(out), score(tmp_path)
    print(f"truth F1 live {live.f1:.3f} (P {live.precision:.2f} R {live.recall:.2f}), batch {batch.f1:.3f} "
          f"(P {batch.precision:.2f} R {batch.recall:.2f})")
    assert abs(live.f1 - batch.f1) <= 0.05, (live, batch)


def test_versions_while_scanning_score_against_the_truth_as_the_last_does(live_run, small_session):
    """The versions made while scanning are cheaper (the map's own normals, `live.fast_cell_m` 0.15, `live.fast_voxel_m`
    0.08: a third of the last version's time) and, as the client decodes them, score against the truth within 0.05
    F1 of the last version (the whole map as `limrsf mesh` meshes it). Blind vertices are those sent red at the
    blind alpha. Measured 0.65 against 0.62 (the settings were tuned on this seed and seed 0; held-out seeds in
    docs/benchmarks.md)."""
    from limrsf.eval.blindspot_truth import read_blindspot_truth, score_blind_vertices
    from limrsf.eval.map_accuracy import absolute_trajectory_error
    from limrsf.mesh.glb import BLIND_RGB
    from limrsf.trajectory import read_tum

    _, out, meshes, _, _ = live_run
    truth = read_blindspot_truth(small_session)
    _, T = absolute_trajectory_error(read_tum(out / "poses.tum"), read_tum(small_session / "gt" / "trajectory.tum"))
    blind_alpha = round(_cfg().mesh.glb_blind_alpha * 255)

    def score(msg):
        p = msg.positions.reshape(-1, 3).astype(np.float64)
        rgba = msg.colors.reshape(-1, 4)
        blind = np.all(rgba[:, :3] == BLIND_RGB, axis=1) & (rgba[:, 3] == blind_alpha)
        return score_blind_vertices(p @ T[:3, :3].T + T[:3, 3], blind, truth)

    scanning, last = score(meshes[-2].message), score(meshes[-1].message)
    print(f"truth F1 of the last version made while scanning {scanning.f1:.3f}, of the last {last.f1:.3f}")
    assert scanning.f1 >= last.f1 - 0.05, (scanning, last)


def test_a_mesher_that_dies_is_restarted_and_the_map_kept(small_session, tmp_path, monkeypatch):
    """The mesher process killed while it makes the first version (as the OOM killer, or one of PoissonRecon's
    random crashes, would end it): said, a new one started, that version's frames go in the next; the run ends
    as any other, every frame reaching a mesh."""
    import multiprocessing
    import signal

    from limrsf.live import run_live
    from limrsf.live.mesher import Mesher

    submit, killed = Mesher.submit, []

    def submit_then_kill(self, job):
        future = submit(self, job)
        if not killed:
            for child in multiprocessing.active_children():
                os.kill(child.pid, signal.SIGKILL)
                killed.append(child.pid)
        return future

    monkeypatch.setattr(Mesher, "submit", submit_then_kill)
    camera, extrinsics = _gt(small_session)
    res = run_live(small_session, camera, extrinsics, _cfg(live={"update_period_s": 1.0, "queue_frames": 1000}),
                   out=tmp_path / "out", speed=4.0, show_status=False)
    r = res.report
    assert killed and r["mesher_restarts"] == 1
    assert any("mesher process died making mesh version 1" in w for w in r["warnings"]), r["warnings"]
    assert r["updates"] >= 2 and r["latency_s"]["n"] == r["frames_mapped"] == r["frames_in"]
    assert (tmp_path / "out" / "mesh" / "mesh_simplified.ply").is_file() and (tmp_path / "out" / "colored.ply").is_file()


def test_a_bare_pcap_replays_uncoloured(small_session, tmp_path, capsys):
    """`limrsf live --replay lidar.pcap` (no camera in it): mapped, meshed and its blind spots found, uncoloured,
    and said so."""
    from limrsf.cli import main

    camera, extrinsics = _gt(small_session)
    # A queue that never fills: at 4x on a busy machine frames would be dropped, and this is about the colours
    rc = main(["--quiet", "--set", "mesh.fast_cell_m=0.12", "--set", "live.update_period_s=1000", "--set",
               "live.queue_frames=1000", "live", "--replay", str(small_session / "lidar.pcap"), "--camera-calib",
               str(camera), "--extrinsics", str(extrinsics), "--speed", "4", "--out", str(tmp_path / "out")])
    out = capsys.readouterr().out
    assert rc == 0, out
    r = json.loads((tmp_path / "out" / "live_report.json").read_text())
    assert r["frames_mapped"] >= 55 and r["frames_colored"] == 0 and r["updates"] >= 1
    assert any("holds no camera frames" in w for w in r["warnings"]) and "holds no camera frames" in out
    m = read_mesh_ply(tmp_path / "out" / "mesh" / "mesh_simplified.ply")
    assert m.n_vertices > 1000 and 0 < (m.properties["blind"] > 0).mean() < 1

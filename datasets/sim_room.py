"""`limrsf sim room`: a whole synthetic session folder with ground truth, in the real rig's file formats.

Writes the session layout of design.md: the LiDAR walk as an Ouster pcap + metadata JSON, camera PNGs with
`frames.csv`, calibration captures under `calib/`, and the truth under `gt/` (scene mesh, camera.yaml,
extrinsics.yaml, trajectory.tum, coverage and blind-spot labels, calibration-board truth).
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from limrsf.boards import BoardSpec, parse_board
from limrsf.camera import CameraModel, write_camera_yaml
from limrsf.config import Config
from limrsf.datasets.calib_capture import board_texture, render_board_view, sample_board_poses, scene_with_board, view_truth
from limrsf.datasets.camera_sim import camera_model, camera_rays, render, render_albedo
from limrsf.datasets.coverage import coverage_from_face_returns, save_coverage, write_labelled_points, write_scene_ply
from limrsf.datasets.handheld import handheld_trajectory
from limrsf.datasets.lidar_sim import simulate_frames
from limrsf.datasets.room import Room, build_room
from limrsf.datasets.scene import Scene
from limrsf.datasets.views_export import write_truth, write_view
from limrsf.drivers.ouster import write_frames
from limrsf.drivers.ouster_meta import OusterMeta, os0_32_meta, simulated_meta
from limrsf.fileio import atomic_path, make_dir
from limrsf.frames import half_exposure_ns
from limrsf.progress import Progress
from limrsf.provenance import write_provenance
from limrsf.rig import write_extrinsics_yaml
from limrsf.session import image_name, write_frames_csv, write_image, write_session_yaml
from limrsf.trajectory import Trajectory, write_tum
from limrsf.transforms import R_CAMERA_LIDAR_NOMINAL, euler_deg, invert, make_transform

if TYPE_CHECKING:
    import open3d as o3d

CALIB_VIEW_SPACING_S = 2.0  # the board is moved between views
CALIB_LEAD_S = 600.0  # calibration captured ten minutes before the walk
GT_POINTS_PER_M2 = 400.0  # density of the labelled ground-truth surface samples
TRAJECTORY_RATE_HZ = 200.0
RENDER_THREADS = 2  # ray casting is threaded already; a second frame in flight keeps both cores busy in numpy
PIXEL_RAY_GRID_STEP = 4  # exact ray every 4 px, interpolated between (error < 0.001 px)
OTHER_MODELS_MODE = (2048, 10)  # OS0-128 and OS1-64 are simulated at 2048 x 10
FISHEYE_BOARD_DISTANCE_M = (0.5, 1.3)  # a fisheye sees a board at a third of the pinhole's pixels per metre


@dataclass
class SimResult:
    out: Path
    lidar_frames: int
    camera_frames: int
    calib_views: dict[str, int]
    blind_area_fraction: float
    scene_faces: int
    timings_s: dict[str, float] = field(default_factory=dict)
    views: Path | None = None  # the views folders written (one subfolder per board)
    views_only: bool = False  # a LiDAR without a pcap: the views folders are all that was written

    def summary_lines(self) -> list[str]:
        if self.views_only:
            return [f"views {self.out}: calibration views {self.calib_views} (one folder per board: images/ and "
                    f"pcd/, truth in gt/), {self.timings_s['total']:.1f} s"]
        return [f"session {self.out}: {self.lidar_frames} LiDAR frames, {self.camera_frames} camera frames, "
                f"calibration views {self.calib_views}, {self.scene_faces} scene faces, "
                f"blind area {100 * self.blind_area_fraction:.1f}%, {self.timings_s['total']:.1f} s"]


def rig_extrinsic(cfg: Config) -> np.ndarray:
    """The simulated rig's true T_camera_lidar: nominal axes, a small mount error, the camera offset."""
    R = euler_deg(*cfg.sim.camera_mount_rpy_deg) @ R_CAMERA_LIDAR_NOMINAL
    c = np.asarray(cfg.sim.camera_mount_xyz_m, dtype=float)
    return make_transform(R, -R @ c)


def _static(T: np.ndarray, t0: int, t1: int) -> Trajectory:
    return Trajectory(np.array([t0, t1], dtype=np.int64), np.stack([T, T]))


@dataclass(frozen=True)
class SimWorld:
    """The simulated lab and rig of one run: the room, its ray-casting scene, the sensors and the walk."""

    room: Room
    rc: o3d.t.geometry.RaycastingScene  # of room.scene
    meta: OusterMeta
    cam: CameraModel
    rays: np.ndarray  # (H, W, 3) unit rays of the camera's pixels (camera frame)
    T_camera_lidar: np.ndarray  # the rig's true extrinsic
    traj: Trajectory  # the LiDAR's pose in the map frame along the walk

    @property
    def scene(self) -> Scene:
        return self.room.scene


def simulate_room(out: str | Path, cfg: Config, seed: int = 0, small: bool = False, show_progress: bool = True,
                  lidar: str = "os0-32", camera: str = "blackfly-s", views: str | Path | None = None) -> SimResult:
    """Simulate the rig walking through the lab and write a session folder to `out`.

    The steps: build the world (room, sensors, walk), then write the LiDAR walk, the camera walk, the calibration
    captures, the ground truth and session.yaml; each step's seconds are in the result's timings. `lidar` and
    `camera` pick the sensors (ouster_meta.LIDAR_MODELS, camera_sim.CAMERA_MODELS); `views` also writes the
    calibration captures as a folder of board views (`datasets.views_export`; one subfolder per board). The
    16-beam LiDAR ("vlp16") is no Ouster and has no pcap: its run writes the views folder only, at `out`.
    """
    if lidar == "vlp16":
        return simulate_views(out, cfg, seed, small, show_progress, lidar, camera)
    out = make_dir(out)
    timings: dict[str, float] = {}
    t_start = time.monotonic()
    world = build_world(cfg, seed, small, lidar, camera)
    timings["build"] = time.monotonic() - t_start
    t = time.monotonic()
    n_frames, face_returns = _write_lidar_walk(out, world, cfg, seed, show_progress)
    timings["lidar"] = time.monotonic() - t
    t = time.monotonic()
    n_cam = _render_walk(out / "camera", world, cfg, seed, small, show_progress)
    timings["camera"] = time.monotonic() - t
    t = time.monotonic()
    calib_counts = _calibration_captures(out, world, cfg, seed, small, show_progress,
                                         None if views is None else Path(views))
    timings["calibration"] = time.monotonic() - t
    t = time.monotonic()
    blind_area, n_gt_points = _write_ground_truth(out / "gt", world, face_returns, cfg, seed)
    timings["ground_truth"] = time.monotonic() - t
    _write_session_yaml(out, world, seed, small, n_frames, n_cam, calib_counts, blind_area, n_gt_points)
    params = {"seed": int(seed), "small": bool(small)}
    if lidar != "os0-32":
        params["lidar"] = lidar
    if camera != "blackfly-s":
        params["camera"] = camera
    if views is not None:
        params["views"] = str(views)
    write_provenance(out, cfg, stage="sim room", parameters=params)
    timings["total"] = time.monotonic() - t_start
    return SimResult(out, n_frames, n_cam, {k: v[1] for k, v in calib_counts.items()}, blind_area, world.scene.n_faces,
                     timings, None if views is None else Path(views))


def simulated_lidar(model: str, cfg: Config) -> OusterMeta:
    """The metadata of a simulated LiDAR: the OS0-32 in the mode of `cfg.lidar`, the other Ouster models at
    OTHER_MODELS_MODE, the 16-beam LiDAR at its own."""
    if model == "os0-32":
        return os0_32_meta(cfg.lidar.columns, cfg.lidar.rate_hz, cfg.lidar.udp_profile)
    cols, rate = OTHER_MODELS_MODE
    return simulated_meta(model, cols, rate, cfg.lidar.udp_profile)


def build_world(cfg: Config, seed: int, small: bool, lidar: str = "os0-32", camera: str = "blackfly-s") -> SimWorld:
    """The room of `seed` (the small one if `small`), the LiDAR and camera models named (default: the OS0-32 and
    Blackfly S of `cfg`), and the handheld walk."""
    room = build_room(cfg.sim, small=small, seed=seed)
    meta = simulated_lidar(lidar, cfg)
    cam = camera_model(camera, cfg.camera)
    duration = cfg.sim.small_duration_s if small else cfg.sim.duration_s
    traj = handheld_trajectory(room.waypoints_xy, duration, cfg.sim.walk_speed_mps, cfg.sim.carry_height_m,
                               cfg.sim.start_time_ns, seed, TRAJECTORY_RATE_HZ, closed=cfg.sim.walk_shape == "closed")
    return SimWorld(room, room.scene.raycasting_scene(), meta, cam, camera_rays(cam, step=PIXEL_RAY_GRID_STEP),
                    rig_extrinsic(cfg), traj)


def _write_lidar_walk(out: Path, world: SimWorld, cfg: Config, seed: int, show_progress: bool) -> tuple[int, np.ndarray]:
    """The walk's LiDAR frames streamed into lidar.pcap + lidar.json; (frames, (F,) returns counted per scene face)."""
    scene, meta, traj = world.scene, world.meta, world.traj
    t0 = cfg.sim.start_time_ns
    period_ns = int(round(1e9 / meta.rate_hz))
    n_frames = int((traj.stamps_ns[-1] - t0) // period_ns)
    starts = t0 + np.arange(n_frames, dtype=np.int64) * period_ns
    face_returns = np.zeros(scene.n_faces, np.int64)

    def lidar_frames():
        with Progress("lidar frames", n_frames, show_progress) as prog:
            for sf in simulate_frames(scene, meta, traj, starts, cfg.lidar, seed + 1, world.rc):
                hit = sf.hit_face[sf.hit_face >= 0]
                face_returns[:] += np.bincount(hit, minlength=scene.n_faces)
                prog.update()
                yield sf.frame

    write_frames(out / "lidar.pcap", out / "lidar.json", lidar_frames(), meta)
    return n_frames, face_returns


def _write_ground_truth(gt: Path, world: SimWorld, face_returns: np.ndarray, cfg: Config, seed: int) -> tuple[float, int]:
    """gt/: coverage and blind-spot labels from the returns per face, scene, camera, extrinsic, trajectory.
    Returns (blind fraction of the surface area, labelled ground-truth points written)."""
    scene = world.scene
    cov = coverage_from_face_returns(scene, face_returns, cfg.sim.blind_min_returns_per_m2)
    save_coverage(gt / "coverage.npz", scene, cov)
    write_scene_ply(gt / "scene.ply", scene, cov)
    n_gt_points = write_labelled_points(gt / "coverage_points.ply", scene, cov, GT_POINTS_PER_M2, seed + 3)
    write_camera_yaml(gt / "camera.yaml", world.cam)
    write_extrinsics_yaml(gt / "extrinsics.yaml", world.T_camera_lidar, 0.0, 0.0, 0.0, None, "ground truth of the simulated rig")
    write_tum(gt / "trajectory.tum", world.traj)
    blind_area = float(cov.element_area_m2[cov.element_blind].sum() / cov.element_area_m2.sum())
    return blind_area, n_gt_points


def _write_session_yaml(out: Path, world: SimWorld, seed: int, small: bool, n_frames: int, n_cam: int,
                        calib_counts: dict[str, tuple[str, int]], blind_area: float, n_gt_points: int) -> None:
    room, scene, meta, cam = world.room, world.scene, world.meta, world.cam
    write_session_yaml(
        out,
        {
            "created_by": "limrsf sim room",
            "seed": int(seed),
            "small": bool(small),
            "lidar": {
                "pcap": "lidar.pcap", "meta": "lidar.json", "frames": int(n_frames),
                "lidar_mode": meta.lidar_mode, "udp_profile": meta.udp_profile_lidar, "sensor": meta.prod_line,
            },
            "camera": {
                "folder": "camera", "frames": int(n_cam), "width": cam.width, "height": cam.height,
                "model": "FLIR Blackfly S (simulated)", "time_base": "PTP (shared with the LiDAR)",
            },
            "calibration": {
                "lidar": {"pcap": "calib/lidar.pcap", "meta": "calib/lidar.json"},
                "boards": [
                    {"spec": spec, "folder": f"calib/{name}", "views": n, "truth": f"gt/calib_{name}.npz"}
                    for name, (spec, n) in calib_counts.items()
                ],
            },
            "ground_truth": {
                "scene": "gt/scene.ply", "camera": "gt/camera.yaml", "extrinsics": "gt/extrinsics.yaml",
                "trajectory": "gt/trajectory.tum", "coverage": "gt/coverage.npz",
                "coverage_points": "gt/coverage_points.ply",
            },
            "stats": {
                "scene_faces": int(scene.n_faces), "surface_elements": int(scene.n_elements),
                "blind_area_fraction": round(blind_area, 4), "gt_points": int(n_gt_points),
                "room_m": [room.length_m, room.width_m, room.height_m],
            },
        },
    )


def _render_walk(folder: Path, world: SimWorld, cfg: Config, seed: int, small: bool, show_progress: bool) -> int:
    """Render the camera along the walk: device stamp = exposure start, pose at mid-exposure."""
    traj = world.traj
    half_exp_ns = half_exposure_ns(cfg.camera.exposure_us)
    step_ns = int(round(1e9 / (cfg.sim.small_camera_rate_hz if small else cfg.sim.camera_rate_hz)))
    first = traj.stamps_ns[0] + step_ns // 2
    stamps = np.arange(first, traj.stamps_ns[-1] - 2 * half_exp_ns, step_ns, dtype=np.int64)
    T_lidar_camera = invert(world.T_camera_lidar)
    latency = int(round(cfg.camera.host_latency_ms * 1e6))
    jitter = np.random.default_rng(seed + 2).integers(0, 500_000, len(stamps))

    def frame(k: int) -> None:
        # Each frame has its own noise stream, so the images do not depend on thread scheduling.
        T_map_camera = traj.interpolate([stamps[k] + half_exp_ns])[0] @ T_lidar_camera
        rng = np.random.default_rng([seed, 2, k])
        write_image(folder / image_name(k), render(world.scene, world.rc, world.rays, T_map_camera, rng, cfg.camera.noise_sigma_dn))

    with ThreadPoolExecutor(max_workers=RENDER_THREADS) as pool, Progress("camera frames", len(stamps), show_progress) as prog:
        for _ in pool.map(frame, range(len(stamps))):
            prog.update()
    records = [
        {"index": k, "device_stamp_ns": int(s), "host_stamp_ns": int(s) + latency + int(jitter[k]),
         "exposure_us": cfg.camera.exposure_us, "gain_db": cfg.camera.gain_db}
        for k, s in enumerate(stamps)
    ]
    write_frames_csv(folder / "frames.csv", records)
    return len(records)


def calibration_rig_pose(room: Room, cfg: Config) -> np.ndarray:
    """Where the rig stands for calibration: on the walk's first waypoint, level, facing the room centre."""
    p = room.waypoints_xy[0]
    centre = np.array([room.length_m / 2, room.width_m / 2])
    yaw = np.degrees(np.arctan2(*(centre - p)[::-1]))
    return make_transform(euler_deg(0, 0, yaw), [p[0], p[1], cfg.sim.carry_height_m])


def _calibration_captures(out: Path, world: SimWorld, cfg: Config, seed: int, small: bool,
                          show_progress: bool, views: Path | None = None,
                          session: bool = True, only: tuple[str, ...] | None = None) -> dict[str, tuple[str, int]]:
    """Board views for both target types: images, the LiDAR frames of the board held still, and their truth;
    with `views` also written as views folders (`views/<board>`, the middle frame of each hold); without
    `session` only those; `only` names the boards rendered (default both)."""
    room, meta, cam, rays, T_camera_lidar, traj = world.room, world.meta, world.cam, world.rays, world.T_camera_lidar, world.traj
    rng = np.random.default_rng(seed + 4)
    n_views = cfg.sim.small_calib_views if small else cfg.sim.calib_views
    T_map_lidar = calibration_rig_pose(room, cfg)
    T_map_camera = T_map_lidar @ invert(T_camera_lidar)
    period_ns = int(round(1e9 / meta.rate_hz))
    t_calib = int(traj.stamps_ns[0] - CALIB_LEAD_S * 1e9)
    boards: list[tuple[str, BoardSpec]] = [
        ("charuco", parse_board(cfg.sim.charuco_board)),
        ("chessboard", parse_board(cfg.sim.chessboard_board)),
    ]
    boards = [b for b in boards if only is None or b[0] in only]
    # The rig stands still while the board moves: the room behind the board is rendered once.
    background = render_albedo(room.scene, room.scene.raycasting_scene(), rays, T_map_camera)[0]
    frames = []
    counts: dict[str, tuple[str, int]] = {}
    first_id = 0
    with ThreadPoolExecutor(max_workers=RENDER_THREADS) as pool, Progress("calibration views", n_views * len(boards), show_progress) as prog:
        for name, spec in boards:
            poses = (sample_board_poses(spec, cam, T_map_camera, room.scene, n_views, rng)
                     if cam.distortion_model != "equidistant" else  # a fisheye's boards are held closer
                     sample_board_poses(spec, cam, T_map_camera, room.scene, n_views, rng, FISHEYE_BOARD_DISTANCE_M))
            texture = board_texture(spec)

            def view(k: int, spec=spec, texture=texture, poses=poses, name=name, first_id=first_id):
                frame_id = first_id + k
                stamp = t_calib + frame_id * int(CALIB_VIEW_SPACING_S * 1e9)
                T_camera_board = poses[k]
                view_rng = np.random.default_rng([seed, 4, frame_id])  # independent of thread scheduling
                img = render_board_view(spec, texture, cam, rays, T_camera_board, background, view_rng,
                                        cfg.camera.noise_sigma_dn, cfg.sim.calib_supersample)
                if session:
                    write_image(out / "calib" / name / image_name(k), img)
                world = scene_with_board(room.scene, spec, texture, T_map_camera @ T_camera_board, cfg.sim.element_size_m)
                # The board is held still for a moment: several LiDAR frames around the image.
                hold = cfg.sim.calib_hold_frames
                starts = stamp + (np.arange(hold, dtype=np.int64) - hold // 2) * period_ns
                sims = list(simulate_frames(world, meta, _static(T_map_lidar, starts[0] - period_ns, starts[-1] + 2 * period_ns),
                                            starts, cfg.lidar, seed + 5 + frame_id, first_frame_id=frame_id * hold,
                                            static=True))
                if views is not None:
                    write_view(views / name, f"{name}_{k:06d}", img, sims[hold // 2].frame, meta)
                record = {"index": k, "device_stamp_ns": stamp, "host_stamp_ns": stamp + int(cfg.camera.host_latency_ms * 1e6),
                          "exposure_us": cfg.camera.exposure_us, "gain_db": cfg.camera.gain_db,
                          "lidar_frame_id": (frame_id * hold + hold // 2) % 65536}
                return [sf.frame for sf in sims], record, view_truth(spec, cam, T_camera_lidar, T_camera_board)

            records, truths = [], []
            for view_frames, record, truth in pool.map(view, range(len(poses))):
                frames.extend(view_frames)
                records.append(record)
                truths.append(truth)
                prog.update()
            first_id += len(poses)
            counts[name] = (str(spec), len(poses))
            if views is not None:
                write_truth(views / name, cam, T_camera_lidar, spec, meta)
            if not session:
                continue
            write_frames_csv(out / "calib" / name / "frames.csv", records, ("lidar_frame_id",))
            with atomic_path(out / "gt" / f"calib_{name}.npz") as tmp, open(tmp, "wb") as fh:
                np.savez_compressed(
                    fh,
                    spec=np.array(str(spec)),
                    T_camera_board=np.stack([v.T_camera_board for v in truths]),
                    T_lidar_board=np.stack([v.T_lidar_board for v in truths]),
                    corners_board=truths[0].corners_board,
                    corners_lidar=np.stack([v.corners_lidar for v in truths]),
                    corners_px=np.stack([v.corners_px for v in truths]),
                    outer_lidar=np.stack([v.outer_lidar for v in truths]),
                    T_map_lidar=T_map_lidar,
                )
    if session:
        write_frames(out / "calib" / "lidar.pcap", out / "calib" / "lidar.json", frames, meta)
    return counts


def simulate_views(out: str | Path, cfg: Config, seed: int = 0, small: bool = False, show_progress: bool = True,
                   lidar: str = "os0-32", camera: str = "blackfly-s",
                   boards: tuple[str, ...] | None = None) -> SimResult:
    """The calibration captures of `seed`'s room as views folders in `out` (`out/<board>`: images/, pcd/, gt/),
    nothing else (no walk, no pcap): the run of a LiDAR without a pcap ("vlp16"), and the quick way to views of
    any rig. `boards` names the boards ("charuco", "chessboard"; default both)."""
    out = make_dir(out)
    t_start = time.monotonic()
    world = build_world(cfg, seed, small, lidar, camera)
    counts = _calibration_captures(out, world, cfg, seed, small, show_progress, out, session=False, only=boards)
    write_provenance(out, cfg, stage="sim room", parameters={"seed": int(seed), "small": bool(small),
                                                             "lidar": lidar, "camera": camera, "views": str(out)})
    return SimResult(out, 0, 0, {k: v[1] for k, v in counts.items()}, 0.0, world.scene.n_faces,
                     {"total": time.monotonic() - t_start}, out, views_only=True)

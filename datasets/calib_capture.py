"""Synthetic calibration captures: a chessboard or ChArUco board held at varied poses in front of the static rig.

For each view the camera image (board edges anti-aliased) and the LiDAR frame are simulated in the same room,
and the truth is kept: the board pose and its corners in the board, LiDAR and pixel frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from limrsf.board_capture import ViewCapture
from limrsf.boards import BoardSpec
from limrsf.camera import CameraModel
from scipy.ndimage import binary_dilation

from limrsf.datasets.camera_sim import expose, subpixel_rays
from limrsf.datasets.scene import Scene, SceneBuilder, merge
from limrsf.datasets.textures import Material, board_albedo
from limrsf.transforms import apply, euler_deg, invert, make_transform

BOARD_TEXELS_PER_M = 4000.0  # board image resolution: a quarter millimetre per texel
BOARD_THICKNESS_M = 0.006
EDGE_CONTRAST = 0.08  # albedo step between neighbours that marks a pixel for supersampling


@dataclass(frozen=True)
class BoardView:
    """The truth of one calibration view."""

    T_camera_board: np.ndarray
    T_lidar_board: np.ndarray
    corners_board: np.ndarray  # (N, 3) in OpenCV id order
    corners_lidar: np.ndarray  # (N, 3)
    corners_px: np.ndarray  # (N, 2) true (distorted) pixel positions
    outer_lidar: np.ndarray  # (4, 3) the plate's outer corners in the LiDAR frame


def board_texels_per_m(spec: BoardSpec) -> float:
    """Texel density near BOARD_TEXELS_PER_M giving whole texels per square."""
    return round(spec.square_m * BOARD_TEXELS_PER_M) / spec.square_m


def board_scene(spec: BoardSpec, texture, T_map_board: np.ndarray, element_size_m: float) -> Scene:
    """The board as a thin plate: printed face at board z = 0, backed by a plain plate."""
    b = SceneBuilder(element_size_m)
    obj = b.new_object(f"board_{spec.kind}")
    b.board_images[obj] = texture
    oc = apply(T_map_board, spec.outer_corners())
    ex, ey = oc[1] - oc[0], oc[3] - oc[0]
    ez = T_map_board[:3, 2] * BOARD_THICKNESS_M
    origin = T_map_board[:3, 3]
    b.quad(oc[0], ex, ey, Material.BOARD, obj, tex_origin=origin)
    back = b.new_object(f"board_{spec.kind}_back")
    b.quad(oc[0] + ez, ey, ex, Material.BOARD_BACK, back)
    for p, e in ((oc[0], ex), (oc[1], ey), (oc[2], -ex), (oc[3], -ey)):
        b.quad(p, e, ez, Material.BOARD_BACK, back)
    return b.build()


FISHEYE_MAX_FIELD_DEG = 75.0  # boards on a fisheye are kept within this angle of the axis (x/z stays finite)


def field_limit(cam: CameraModel) -> float:
    """The widest tan(angle off the axis) a board point may have: what the image corners see, and for a fisheye
    (whose image corners may lie outside its image circle) at most FISHEYE_MAX_FIELD_DEG."""
    img_corners = np.array([[0, 0], [cam.width - 1, 0], [0, cam.height - 1], [cam.width - 1, cam.height - 1]], float)
    if cam.distortion_model == "equidistant":
        return float(np.tan(np.radians(FISHEYE_MAX_FIELD_DEG)))
    return float(np.max(np.linalg.norm(cam.undistort_points(img_corners), axis=1)))


def sample_board_poses(
    spec: BoardSpec,
    cam: CameraModel,
    T_map_camera: np.ndarray,
    room: Scene | None,
    n: int,
    rng: np.random.Generator,
    distance_m: tuple[float, float] = (0.9, 2.6),
    max_tilt_deg: float | tuple[float, float] = 35.0,
    margin_px: float = 25.0,
    max_tries: int = 20000,
) -> list[np.ndarray]:
    """`n` poses T_camera_board: the whole board inside the image, clear of the room and not hidden by it.

    `max_tilt_deg` bounds the board's tilt about the camera's x (up/down) and y (left/right) axes, one limit for
    both or a pair: (1, 15) gives boards tilted alike, all facing the rig and turned a little left or right, as
    users often hold them. The roll about the board's normal is within 20 degrees either way.
    With `room` None the board floats in empty space (no collision or occlusion checks).
    """
    import open3d as o3d

    rc = room.raycasting_scene() if room is not None else None

    w, h = spec.outer_size_m
    x0, y0 = spec.outer_corners()[0, :2]  # the board's top-left outer corner (-margin, -margin for a print)
    centre = spec.board_centre
    probe = np.array([[x, y, 0.0] for x in np.linspace(x0, w + x0, 5) for y in np.linspace(y0, h + y0, 5)])
    # No part of the board may lie beyond the field of view: a lens polynomial folds such points back into the
    # image. The limit is the widest angle the image corners see.
    r_limit = field_limit(cam)
    dense = np.array([[x, y, 0.0] for x in np.linspace(x0, w + x0, 15) for y in np.linspace(y0, h + y0, 15)])
    poses: list[np.ndarray] = []
    for _ in range(max_tries):
        if len(poses) == n:
            break
        depth = rng.uniform(*distance_m)
        u, v = rng.uniform(0, cam.width), rng.uniform(0, cam.height)
        ray = np.append(cam.undistort_points(np.array([[u, v]]))[0], 1.0)
        tilt = np.broadcast_to(np.asarray(max_tilt_deg, float), (2,))
        R = euler_deg(*rng.uniform(-tilt, tilt, 2), rng.uniform(-20, 20))
        T = make_transform(R, ray * depth - R @ centre)
        uv, front = cam.project(apply(T, spec.outer_corners()))
        if not front.all() or np.any(uv < margin_px) or np.any(uv[:, 0] > cam.width - margin_px) or np.any(uv[:, 1] > cam.height - margin_px):
            continue
        # Facing the camera: the printed face (-z of the board) points towards it.
        if np.dot(T[:3, 2], T[:3, 3]) <= 0:
            continue
        pc = apply(T, dense)
        if np.any(pc[:, 2] <= 0) or np.max(np.linalg.norm(pc[:, :2] / pc[:, 2:3], axis=1)) > r_limit:
            continue
        if rc is None:
            poses.append(T)
            continue
        pts_map = apply(T_map_camera @ T, probe)
        if np.min(rc.compute_distance(o3d.core.Tensor(pts_map.astype(np.float32))).numpy()) < 0.08:
            continue
        o = T_map_camera[:3, 3]
        d = pts_map - o
        dist = np.linalg.norm(d, axis=1)
        rays = np.hstack([np.tile(o, (len(d), 1)), d / dist[:, None]]).astype(np.float32)
        t_hit = rc.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        if np.any(t_hit < dist + 0.02):
            continue
        poses.append(T)
    if len(poses) < n:
        raise RuntimeError(f"could place only {len(poses)} of {n} board views in the room")
    return poses


def view_truth(spec: BoardSpec, cam: CameraModel, T_camera_lidar: np.ndarray, T_camera_board: np.ndarray) -> BoardView:
    T_lidar_board = invert(T_camera_lidar) @ T_camera_board
    cb = spec.corner_points()
    uv, _ = cam.project(apply(T_camera_board, cb))
    return BoardView(
        T_camera_board, T_lidar_board, cb, apply(T_lidar_board, cb), uv, apply(T_lidar_board, spec.outer_corners())
    )


def scene_with_board(room: Scene, spec: BoardSpec, texture, T_map_board: np.ndarray, element_size_m: float) -> Scene:
    return merge(room, board_scene(spec, texture, T_map_board, element_size_m))


def board_mask(spec: BoardSpec, cam: CameraModel, T_camera_board: np.ndarray, pad_px: int = 4) -> np.ndarray:
    """(H, W) bool: the pixels the board can cover (its outline projected densely, filled, padded)."""
    import cv2

    oc = spec.outer_corners()
    t = np.linspace(0.0, 1.0, 60, endpoint=False)[:, None]
    outline = np.concatenate([oc[k] + t * (oc[(k + 1) % 4] - oc[k]) for k in range(4)])
    uv, _ = cam.project(apply(T_camera_board, outline))
    mask = np.zeros((cam.height, cam.width), np.uint8)
    cv2.fillPoly(mask, [np.round(uv).astype(np.int32)], 1)
    return binary_dilation(mask.astype(bool), iterations=pad_px)


def _board_samples(spec: BoardSpec, texture: tuple[np.ndarray, float, float], T_camera_board: np.ndarray,
                   rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Albedo where camera-frame unit rays meet the board's printed face, and whether they do (ray-plane maths)."""
    R, p0 = T_camera_board[:3, :3], T_camera_board[:3, 3]
    n = R[:, 2]
    denom = rays @ n
    t = (p0 @ n) / np.where(np.abs(denom) < 1e-12, 1e-12, denom)
    local = (rays * t[:, None] - p0) @ R  # board frame
    oc = spec.outer_corners()
    inside = (t > 0) & (local[:, 0] >= oc[0, 0]) & (local[:, 0] < oc[2, 0]) & (local[:, 1] >= oc[0, 1]) & (local[:, 1] < oc[2, 1])
    img, ppm, margin = texture
    col = np.clip(np.floor((local[:, 0] + margin) * ppm).astype(np.int64), 0, img.shape[1] - 1)
    row = np.clip(np.floor((local[:, 1] + margin) * ppm).astype(np.int64), 0, img.shape[0] - 1)
    return board_albedo(img[row, col]), inside


def board_texture(spec: BoardSpec) -> tuple[np.ndarray, float, float]:
    """(grey image, texels per metre, margin) of the board's print, as the renderer looks it up."""
    ppm = board_texels_per_m(spec)
    return spec.image(ppm), ppm, spec.margin


def render_board_view(
    spec: BoardSpec,
    texture: tuple[np.ndarray, float, float],
    cam: CameraModel,
    pixel_rays: np.ndarray,
    T_camera_board: np.ndarray,
    background: np.ndarray,
    rng: np.random.Generator,
    noise_sigma_dn: float,
    supersample: int,
) -> np.ndarray:
    """Image of one view: the static rig's background albedo with the board drawn in front of it.

    The board is a plane, so its pixels are found by exact ray-plane intersection (no ray casting); pixels on an
    edge of the print or of the board are supersampled with s x s rays. The pose sampler guarantees the room
    hides no part of the board.
    """
    mask = board_mask(spec, cam, T_camera_board)
    H, W = mask.shape
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    # Work in the board's bounding box only.
    sub_mask = mask[r0:r1, c0:c1]
    box = background[r0:r1, c0:c1].copy()
    box_rays = pixel_rays[r0:r1, c0:c1]
    val, inside = _board_samples(spec, texture, T_camera_board, box_rays[sub_mask])
    box[sub_mask] = np.where(inside[:, None], val[:, None], box[sub_mask])
    if supersample > 1:
        lum = box.mean(axis=2)
        dx = np.abs(np.diff(lum, axis=1)) > EDGE_CONTRAST
        dy = np.abs(np.diff(lum, axis=0)) > EDGE_CONTRAST
        step = np.zeros(lum.shape, bool)
        step[:, 1:] |= dx
        step[:, :-1] |= dx
        step[1:, :] |= dy
        step[:-1, :] |= dy
        er, ec = np.nonzero(binary_dilation(step, iterations=1) & sub_mask)
        if len(er):
            s = supersample
            offs = (np.arange(s) + 0.5) / s - 0.5
            ou, ov = np.meshgrid(offs, offs)
            flat = (er + r0) * W + (ec + c0)
            sub_rays = subpixel_rays(pixel_rays, flat, np.column_stack([ou.ravel(), ov.ravel()]))
            sval, sin = _board_samples(spec, texture, T_camera_board, sub_rays)
            bg = np.repeat(background[er + r0, ec + c0], s * s, axis=0)
            sub = np.where(sin[:, None], sval[:, None], bg)
            box[er, ec] = sub.reshape(len(er), s * s, 3).mean(axis=1)
    img = background.copy()
    img[r0:r1, c0:c1] = box
    return expose(img, rng, noise_sigma_dn)


@dataclass(frozen=True)
class IntrinsicsCapture:
    """Board images for intrinsic calibration with their truth (no LiDAR, plain background)."""

    images: list[np.ndarray]  # RGB uint8
    views: list[BoardView]


def intrinsics_capture(
    spec: BoardSpec,
    cam: CameraModel,
    n_views: int,
    seed: int,
    noise_sigma_dn: float = 2.0,
    distance_m: tuple[float, float] = (0.7, 2.2),
    max_tilt_deg: float = 40.0,
    supersample: int = 4,
    background_grey: float = 0.45,
    max_field_radius: float | None = None,
) -> IntrinsicsCapture:
    """`n_views` images of the board held at random poses filling the frame, as for an intrinsics calibration.

    The board is drawn by exact ray-plane intersection through `cam` (with its distortion), edges anti-aliased;
    the background is a plain grey wall with sensor noise. Deterministic by `seed`. With `max_field_radius`,
    only poses whose board corners lie within that radius of the optical axis on the normalised image plane
    (x/z, y/z) are kept: beyond the image a lens polynomial can fold back, and a board there would render
    partly wrapped into the image.
    """
    rng = np.random.default_rng(seed)
    if max_field_radius is None:
        poses = sample_board_poses(spec, cam, np.eye(4), None, n_views, rng, distance_m, max_tilt_deg)
    else:
        poses = []
        for T in sample_board_poses(spec, cam, np.eye(4), None, 3 * n_views, rng, distance_m, max_tilt_deg):
            p = apply(T, spec.outer_corners())
            if np.hypot(p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]).max() < max_field_radius:
                poses.append(T)
        poses = poses[:n_views]
    rays = cam.pixel_rays(step=4)
    texture = board_texture(spec)
    background = np.full((cam.height, cam.width, 3), background_grey, np.float32)
    images, views = [], []
    for k, T in enumerate(poses):
        images.append(render_board_view(spec, texture, cam, rays, T, background, np.random.default_rng([seed, k]),
                                        noise_sigma_dn, supersample))
        views.append(view_truth(spec, cam, np.eye(4), T))
    return IntrinsicsCapture(images, views)


@dataclass(frozen=True)
class ExtrinsicsCapture:
    """Board views seen by the static rig in the room: truth and one simulated LiDAR frame per view."""

    spec: BoardSpec
    views: list[BoardView]
    lidar_frames: list  # per view, a list of LidarFrames (the board held still for a moment)
    meta: object  # OusterMeta of the frames
    T_camera_lidar: np.ndarray
    T_map_lidar: np.ndarray

    def view_captures(self, noise_px: float, rng: np.random.Generator) -> list[ViewCapture]:
        """Per view, the truth's pixel corners plus Gaussian noise (px) with the view's LiDAR frames, as the
        extrinsic calibration takes them."""
        return [ViewCapture(f"view {k}", self.spec, np.arange(len(t.corners_px)),
                            t.corners_px + rng.normal(0.0, noise_px, t.corners_px.shape), frames)
                for k, (t, frames) in enumerate(zip(self.views, self.lidar_frames))]


def extrinsics_capture(
    room: Scene,
    spec: BoardSpec,
    cam: CameraModel,
    T_camera_lidar: np.ndarray,
    T_map_lidar: np.ndarray,
    n_views: int,
    seed: int,
    lidar_cfg,
    distance_m: tuple[float, float] = (0.8, 2.2),
    max_tilt_deg: float | tuple[float, float] = 40.0,
    frames_per_view: int = 1,
) -> ExtrinsicsCapture:
    """Board poses around the rig standing at `T_map_lidar`, with the LiDAR frame of each (no images rendered:
    the truth's pixel corners stand in for detections, to which a test adds its own noise)."""
    from limrsf.datasets.lidar_sim import simulate_frames
    from limrsf.drivers.ouster_meta import os0_32_meta
    from limrsf.trajectory import Trajectory

    rng = np.random.default_rng(seed)
    T_map_camera = T_map_lidar @ invert(T_camera_lidar)
    poses = sample_board_poses(spec, cam, T_map_camera, room, n_views, rng, distance_m, max_tilt_deg)
    meta = os0_32_meta(lidar_cfg.columns, lidar_cfg.rate_hz, lidar_cfg.udp_profile)
    texture = board_texture(spec)
    period = int(round(1e9 / meta.rate_hz))
    static = Trajectory(np.array([0, (frames_per_view + 2) * period], np.int64), np.stack([T_map_lidar, T_map_lidar]))
    starts = period * (1 + np.arange(frames_per_view, dtype=np.int64))
    frames = []
    for k, T in enumerate(poses):
        world = scene_with_board(room, spec, texture, T_map_camera @ T, 0.1)
        frames.append([s.frame for s in simulate_frames(world, meta, static, starts, lidar_cfg, seed * 1000 + k, static=True)])
    return ExtrinsicsCapture(spec, [view_truth(spec, cam, T_camera_lidar, T) for T in poses], frames, meta,
                             T_camera_lidar, T_map_lidar)

"""Simulated cameras: the FLIR Blackfly S (a distorted pinhole) and a 190-degree equidistant fisheye on its sensor,
rendering the textured scene by ray casting.

The scene is lit uniformly, so a pixel's colour is the albedo of the surface it sees, plus sensor noise.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
from limrsf.camera import CameraModel
from limrsf.config import CameraConfig
from limrsf.errors import ConfigError
from limrsf.datasets.scene import Scene


def blackfly_s_model(cfg: CameraConfig) -> CameraModel:
    """The simulated camera's intrinsics: square pixels, the principal point a little off centre."""
    fx = (cfg.width / 2.0) / np.tan(np.radians(cfg.hfov_deg) / 2.0)
    return CameraModel(
        width=cfg.width,
        height=cfg.height,
        fx=fx,
        fy=fx,
        cx=(cfg.width - 1) / 2.0 + 6.5,
        cy=(cfg.height - 1) / 2.0 - 4.0,
        distortion_model=cfg.distortion_model,
        distortion=tuple(cfg.distortion),
        name="blackfly_s_sim",
    )


CAMERA_MODELS = ("blackfly-s", "fisheye190")  # what the simulator's camera can be: limrsf sim room --camera
# The fisheye: the Blackfly S sensor behind an equidistant lens of about 190 degrees across the image height
# (theta = 95 degrees at the top and bottom edges), with a mild polynomial (OpenCV fisheye k1..k4).
FISHEYE_FOV_DEG = 190.0
FISHEYE_DISTORTION = (0.021, -0.006, 0.0011, -0.0001)


def camera_model(name: str, cfg: CameraConfig) -> CameraModel:
    """The simulated camera `name` (CAMERA_MODELS) on the sensor of `cfg` (size)."""
    if name == "blackfly-s":
        return blackfly_s_model(cfg)
    if name != "fisheye190":
        raise ConfigError(f"no simulated camera {name!r} (one of {', '.join(CAMERA_MODELS)})")
    th = np.radians(FISHEYE_FOV_DEG / 2)
    k1, k2, k3, k4 = FISHEYE_DISTORTION
    th_d = th * (1 + k1 * th**2 + k2 * th**4 + k3 * th**6 + k4 * th**8)
    f = float((cfg.height / 2.0) / th_d)
    return CameraModel(width=cfg.width, height=cfg.height, fx=f, fy=f, cx=(cfg.width - 1) / 2.0 + 3.5,
                       cy=(cfg.height - 1) / 2.0 - 2.0, distortion_model="equidistant",
                       distortion=FISHEYE_DISTORTION, name="fisheye190_sim")


def camera_rays(cam: CameraModel, step: int = 4) -> np.ndarray:
    """(H, W, 3) float32 unit rays (camera frame) through every pixel centre: `cam.pixel_rays(step)`, except for an
    equidistant fisheye, whose rays beyond 90 degrees off the axis have no x/z: those come from the angle itself
    (theta_d = theta (1 + k1 theta^2 + ... + k4 theta^8) solved by Newton's method), for every pixel."""
    if cam.distortion_model != "equidistant":
        return cam.pixel_rays(step=step)
    v, u = np.mgrid[0: cam.height, 0: cam.width]
    xd, yd = (u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy
    th_d = np.hypot(xd, yd)
    k1, k2, k3, k4 = cam.distortion
    th = th_d.copy()
    for _ in range(20):
        t2 = th * th
        f = th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - th_d
        df = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
        th = th - f / df
    s = np.where(th_d > 1e-12, np.sin(th) / np.maximum(th_d, 1e-12), 1.0)
    rays = np.stack([xd * s, yd * s, np.cos(th)], axis=2)
    return (rays / np.linalg.norm(rays, axis=2, keepdims=True)).astype(np.float32)


def cast_albedo(scene: Scene, rc, origin: np.ndarray, dirs_map: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Albedo (N, 3) float32 and face id (N,) seen along unit rays from `origin`; misses are black, face -1."""
    rays = np.empty((len(dirs_map), 6), np.float32)
    rays[:, :3] = origin
    rays[:, 3:] = dirs_map
    hit = rc.cast_rays(o3d.core.Tensor(rays))
    t = hit["t_hit"].numpy()
    face = hit["primitive_ids"].numpy().astype(np.int64)
    ok = np.isfinite(t)
    if ok.all():  # the usual case indoors: skip the masking copies
        return scene.albedo(face, origin + dirs_map * t[:, None]).astype(np.float32), face
    col = np.zeros((len(dirs_map), 3), np.float32)
    if ok.any():
        pts = origin + dirs_map[ok] * t[ok, None]
        col[ok] = scene.albedo(face[ok], pts)
    face[~ok] = -1
    return col, face


def render_albedo(
    scene: Scene, rc, pixel_rays: np.ndarray, T_map_camera: np.ndarray, mask: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free (H, W, 3) float32 albedo image and (H, W) face ids; with `mask`, only those pixels (rest 0, -1)."""
    H, W = pixel_rays.shape[:2]
    R, origin = T_map_camera[:3, :3].astype(np.float32), T_map_camera[:3, 3].astype(np.float32)
    if mask is None:
        c, f = cast_albedo(scene, rc, origin, pixel_rays.reshape(-1, 3) @ R.T)
        return c.reshape(H, W, 3), f.reshape(H, W)
    col = np.zeros((H * W, 3), np.float32)
    face = np.full(H * W, -1, np.int64)
    idx = np.flatnonzero(mask)
    col[idx], face[idx] = cast_albedo(scene, rc, origin, pixel_rays.reshape(-1, 3)[idx] @ R.T)
    return col.reshape(H, W, 3), face.reshape(H, W)


def subpixel_rays(pixel_rays: np.ndarray, pixels: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Unit rays at `pixels` (M,) flat indices shifted by `offsets` (S, 2) in pixels (|offset| < 1): (M * S, 3).

    The ray map is smooth, so each pixel's rays come from its centre ray and central differences to its
    neighbours (first order; the error is far below a thousandth of a pixel for sub-pixel offsets).
    """
    H, W = pixel_rays.shape[:2]
    v, u = np.divmod(pixels, W)
    r = pixel_rays.reshape(-1, 3)
    up, um = np.minimum(u + 1, W - 1), np.maximum(u - 1, 0)
    vp, vm = np.minimum(v + 1, H - 1), np.maximum(v - 1, 0)
    du = (r[v * W + up] - r[v * W + um]) / (up - um)[:, None]
    dv = (r[vp * W + u] - r[vm * W + u]) / (vp - vm)[:, None]
    o = offsets.astype(np.float32)
    rays = r[pixels][:, None, :] + o[None, :, 0:1] * du[:, None, :] + o[None, :, 1:2] * dv[:, None, :]
    rays = rays.reshape(-1, 3)
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def expose(albedo: np.ndarray, rng: np.random.Generator, noise_sigma_dn: float) -> np.ndarray:
    """8-bit RGB image from an albedo image: scale to digital numbers, add Gaussian sensor noise, quantise."""
    img = albedo * np.float32(255.0)
    if noise_sigma_dn > 0:
        img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(noise_sigma_dn)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def render(
    scene: Scene,
    rc: o3d.t.geometry.RaycastingScene,
    pixel_rays: np.ndarray,
    T_map_camera: np.ndarray,
    rng: np.random.Generator,
    noise_sigma_dn: float,
) -> np.ndarray:
    """RGB uint8 (H, W, 3) image seen from `T_map_camera`; `pixel_rays` is `cam.pixel_rays()` (camera frame)."""
    col, _ = render_albedo(scene, rc, pixel_rays, T_map_camera)
    return expose(col, rng, noise_sigma_dn)

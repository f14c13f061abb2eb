"""Simulated Ouster OS0-32: the real sensor's beam geometry cast against a scene along a moving trajectory.

Each column is fired at its own timestamp from the pose the trajectory has then (so frames carry real motion
skew), from each beam's own origin on the rotating optics, along the direction the firmware's XYZ formula gives.
Ranges get Gaussian noise, are quantised to millimetres and clipped to the sensor's range limits.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from limrsf.config import LidarConfig
from limrsf.datasets.scene import Scene
from limrsf.drivers.ouster_geometry import beam_origins, xyz_lut
from limrsf.drivers.ouster_meta import OusterMeta
from limrsf.frames import LidarFrame
from limrsf.trajectory import Trajectory


@dataclass
class SimulatedFrame:
    frame: LidarFrame
    hit_face: np.ndarray  # (H, W) int64 face of the true hit, -1 where there is no return


def column_stamps(meta: OusterMeta, frame_start_ns: int) -> np.ndarray:
    """(W,) start time of each column's measurement, ns."""
    period_ns = 1e9 / meta.rate_hz
    return frame_start_ns + np.round(np.arange(meta.columns) * period_ns / meta.columns).astype(np.int64)


def simulate_frames(
    scene: Scene,
    meta: OusterMeta,
    trajectory: Trajectory,
    frame_starts_ns: np.ndarray,
    cfg: LidarConfig,
    seed: int,
    raycaster: o3d.t.geometry.RaycastingScene | None = None,
    first_frame_id: int = 0,
    static: bool = False,
) -> Iterator[SimulatedFrame]:
    """Yield one simulated frame per start stamp; every column's stamp must lie inside the trajectory.

    With `static` the rig is taken not to move (the trajectory's first pose): the rays are cast once and every
    frame is a new measurement of the same hits, with its own noise.
    """
    rng = np.random.default_rng(seed)
    rc = raycaster if raycaster is not None else scene.raycasting_scene()
    direction, offset = xyz_lut(meta)
    origin = beam_origins(meta)
    n_m = meta.lidar_origin_to_beam_origin_mm / 1000.0
    H, W = meta.pixels_per_column, meta.columns
    origin_w, direction_w = np.swapaxes(origin, 0, 1).copy(), np.swapaxes(direction, 0, 1).copy()
    face_refl = scene.face_reflectivity().astype(np.float64)
    face_lum = scene.face_colors().astype(np.float64).mean(axis=1) / 255.0
    normals = scene.face_normals()
    cast = None
    for k, start in enumerate(frame_starts_ns):
        stamps = column_stamps(meta, int(start))
        if cast is None or not static:
            T = trajectory.interpolate(stamps if not static else stamps[:1].repeat(W))  # (W, 4, 4) per column
            R, t = T[:, :3, :3], T[:, :3, 3]
            Rt = np.swapaxes(R, 1, 2)  # batched (W, H, 3) @ (W, 3, 3): one rotation per column
            o_map = np.swapaxes(np.matmul(origin_w, Rt) + t[:, None, :], 0, 1)
            d_map = np.swapaxes(np.matmul(direction_w, Rt), 0, 1)
            rays = np.concatenate([o_map, d_map], axis=2).reshape(-1, 6).astype(np.float32)
            hit = rc.cast_rays(o3d.core.Tensor(rays))
            t_hit = hit["t_hit"].numpy().astype(np.float64).reshape(H, W)
            hit_face = hit["primitive_ids"].numpy().astype(np.int64).reshape(H, W)
            hit_ok = np.isfinite(t_hit)
            hit_face = np.where(hit_ok, hit_face, -1)  # a miss carries Open3D's invalid id (2**32 - 1)
            true_range = np.where(hit_ok, t_hit + n_m, 0.0)
            fs = np.maximum(hit_face, 0)
            cos_inc = np.abs(np.einsum("hwi,hwi->hw", normals[fs], d_map))
            cast = (hit_ok, true_range, hit_face, cos_inc)
        hit_ok, true_range, hit_face, cos_inc = cast
        measured = true_range + rng.normal(0.0, cfg.range_noise_m, size=(H, W))
        ok = hit_ok & (measured >= cfg.min_range_m) & (measured <= cfg.max_range_m)
        ok &= rng.random((H, W)) >= cfg.dropout_probability
        range_mm = np.where(ok, np.round(measured * 1000.0), 0).astype(np.uint32)
        face = np.where(ok, hit_face, -1)
        fsafe = np.maximum(face, 0)
        refl = np.where(ok, face_refl[fsafe] * (0.75 + 0.5 * face_lum[fsafe]), 0.0)
        r_m = np.maximum(range_mm / 1000.0, 0.5)
        signal = np.where(ok, np.clip(refl * 40.0 * cos_inc / r_m**2 + rng.normal(0, 2, (H, W)), 1, 65535), 0)
        near_ir = np.clip(250.0 + 400.0 * face_lum[fsafe] + rng.normal(0, 15, (H, W)), 0, 65535)
        xyz = direction * (range_mm / 1000.0)[:, :, None] + offset
        xyz[range_mm == 0] = 0.0
        frame = LidarFrame(
            frame_id=(first_frame_id + k) % 65536,
            timestamps_ns=stamps,
            range_mm=range_mm,
            reflectivity=np.clip(np.round(refl), 0, 255).astype(np.uint16),
            signal=np.round(signal).astype(np.uint16),
            near_ir=np.round(near_ir).astype(np.uint16),
            valid_columns=np.ones(W, bool),
            xyz=xyz,
        )
        yield SimulatedFrame(frame, face)


def simulate_nonrepetitive(scene: Scene, T_map_lidar: np.ndarray, n_points: int, half_fov_deg: float,
                           range_noise_m: float, seed: int) -> np.ndarray:
    """(N, 3) returns, LiDAR frame (x forward), of a non-repetitive scanner (as Livox's): `n_points` rays in
    directions uniform over a cone of `half_fov_deg` about +x, from one origin, with Gaussian range noise. Its
    clouds show no beams or columns: no ring field, no organised grid, no elevation clusters."""
    rng = np.random.default_rng(seed)
    cos_t = rng.uniform(np.cos(np.radians(half_fov_deg)), 1.0, n_points)
    phi = rng.uniform(0.0, 2 * np.pi, n_points)
    sin_t = np.sqrt(1.0 - cos_t**2)
    d = np.column_stack([cos_t, sin_t * np.cos(phi), sin_t * np.sin(phi)])
    d_map = d @ T_map_lidar[:3, :3].T
    rays = np.hstack([np.broadcast_to(T_map_lidar[:3, 3], d.shape), d_map]).astype(np.float32)
    t = scene.raycasting_scene().cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(np.float64)
    ok = np.isfinite(t)
    return d[ok] * (t[ok] + rng.normal(0.0, range_noise_m, int(ok.sum())))[:, None]

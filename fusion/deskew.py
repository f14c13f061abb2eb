"""Motion compensation of LiDAR frames: every column (or pixel) moved with the pose the trajectory has at its stamp.

A revolution takes 100 ms at 10 Hz; walking at 1 m/s and panning at 45 deg/s, a frame's last column was measured
10 cm and 4.5 degrees away from its first. `to_map` puts each point where it was in the map frame using the
pose at its own timestamp; `deskew` expresses the same points in the sensor frame at one reference time.
"""

from __future__ import annotations

import numpy as np

from limrsf.frames import LidarFrame
from limrsf.trajectory import Trajectory
from limrsf.transforms import invert


def pixel_stamps(frame: LidarFrame) -> np.ndarray:
    """(H, W) int64 stamp of every pixel: the column's, or the per-pixel stamps a destaggered bag cloud carries."""
    t = frame.extra.get("t_ns")
    if t is not None and np.shape(t) == frame.shape:
        return np.asarray(t, np.int64)
    H, W = frame.shape
    return np.broadcast_to(np.asarray(frame.timestamps_ns, np.int64)[None, :], (H, W))


def frame_span_ns(frame: LidarFrame) -> tuple[int, int]:
    """(first, last) stamp of the frame's pixels with a return (its valid columns if it has none)."""
    ret = frame.returns
    if ret.any():
        s = pixel_stamps(frame)[ret]
    else:
        s = np.asarray(frame.timestamps_ns)[frame.valid_columns]
    if len(s) == 0:
        s = np.asarray(frame.timestamps_ns)
    return int(s.min()), int(s.max())


def _per_column(frame: LidarFrame) -> bool:
    t = frame.extra.get("t_ns")
    return t is None or np.shape(t) != frame.shape


def _transform_grid(frame: LidarFrame, T: np.ndarray, per_column: bool, inverse_index: np.ndarray | None) -> np.ndarray:
    """Apply (W, 4, 4) column poses, or (K, 4, 4) poses indexed per pixel, to the frame's (H, W, 3) xyz."""
    if per_column:
        xyz_w = np.swapaxes(frame.xyz, 0, 1)  # (W, H, 3): one batched 3x3 product per column
        out = np.matmul(xyz_w, np.swapaxes(T[:, :3, :3], 1, 2)) + T[:, None, :3, 3]
        return np.ascontiguousarray(np.swapaxes(out, 0, 1))
    Tp = T[inverse_index]  # (H * W, 4, 4)
    p = frame.xyz.reshape(-1, 3)
    return (np.einsum("nij,nj->ni", Tp[:, :3, :3], p) + Tp[:, :3, 3]).reshape(frame.xyz.shape)


def pixel_poses(frame: LidarFrame, traj: Trajectory) -> tuple[np.ndarray, bool, np.ndarray | None]:
    """Poses `T_map_lidar` at the frame's column stamps (W, 4, 4), or at its distinct pixel stamps with an index."""
    # Stamps clipped to the span of the frame's returns: a column that never arrived (packet loss, a truncated
    # capture) is stamped 0, and only pixels with a return need their own pose.
    t0, t1 = frame_span_ns(frame)
    if _per_column(frame):
        return traj.interpolate(np.clip(frame.timestamps_ns, t0, t1)), True, None
    stamps, inverse = np.unique(np.clip(pixel_stamps(frame), t0, t1).ravel(), return_inverse=True)
    return traj.interpolate(stamps), False, inverse


def to_map(frame: LidarFrame, traj: Trajectory) -> np.ndarray:
    """(H, W, 3) map-frame coordinates of every pixel (meaningless where there is no return).

    Every stamp must lie inside the trajectory (`traj.covers`); Trajectory.interpolate raises otherwise.
    """
    T, per_col, inv = pixel_poses(frame, traj)
    return _transform_grid(frame, T, per_col, inv)


def deskew(frame: LidarFrame, traj: Trajectory, reference_ns: int | None = None) -> np.ndarray:
    """(H, W, 3) motion-compensated xyz in the sensor frame at `reference_ns` (default: the frame's last stamp)."""
    ref = frame_span_ns(frame)[1] if reference_ns is None else int(reference_ns)
    T, per_col, inv = pixel_poses(frame, traj)
    T_ref_lidar = invert(traj.interpolate([ref])[0])
    return _transform_grid(frame, np.einsum("ij,njk->nik", T_ref_lidar, T), per_col, inv)


def grid_normals(points: np.ndarray, valid: np.ndarray, viewpoint: np.ndarray) -> np.ndarray:
    """(N, 3) float32 unit normals of the `valid` pixels of an organised (H, W, 3) grid (in `points[valid]` order),
    oriented towards `viewpoint`.

    From the cross product of the horizontal (columns wrap round: a revolution) and vertical neighbour
    differences; where a neighbour is missing the one-sided difference is used, and where neither gives a
    normal, the direction back to the viewpoint stands in.
    """
    H, W = valid.shape
    idx = np.flatnonzero(valid)
    h, w = np.divmod(idx, W)
    P = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
    vf = valid.ravel()
    pc = np.take(P, idx, axis=0)

    def diff(a: np.ndarray, b: np.ndarray, va: np.ndarray, vb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pa, pb = np.take(P, a, axis=0), np.take(P, b, axis=0)
        pa[~va] = pc[~va]  # one-sided where a neighbour is missing
        pb[~vb] = pc[~vb]
        return pa - pb, va | vb

    r, l_ = h * W + (w + 1) % W, h * W + (w - 1) % W
    dh, ok_h = diff(r, l_, vf[r], vf[l_])
    d, u = np.minimum(h + 1, H - 1) * W + w, np.maximum(h - 1, 0) * W + w
    dv, ok_v = diff(d, u, vf[d] & (h + 1 < H), vf[u] & (h > 0))
    n = np.cross(dh, dv)
    norm = np.sqrt(np.einsum("ij,ij->i", n, n))
    view = np.asarray(viewpoint, np.float32).reshape(1, 3) - pc
    view /= np.maximum(np.sqrt(np.einsum("ij,ij->i", view, view)), np.float32(1e-9))[:, None]
    ok = (norm > 1e-12) & ok_h & ok_v
    n /= np.maximum(norm, np.float32(1e-12))[:, None]
    n[~ok] = view[~ok]
    n[np.einsum("ij,ij->i", n, view) < 0] *= -1.0
    return n

"""Where each LiDAR ring leaves the board, against the board's outline that the camera sees: a constraint on the
board's position within its plane, which board planes alone do not fix.

Board planes fix the extrinsic's translation only along the normals the views span. Boards tilted alike (all
facing the rig, a little left or right) leave the directions along the boards weakly fixed. A ring crossing the
board ends at the board's edge: its last return on the board, `p_on`, lies within one return spacing of the
outline, and the next return along the ring is off the board. The edge crossing is taken halfway to where the
next return would have hit the board plane, `p_on + (p_on - p_prev) / 2` (p_prev the return before p_on along
the ring): it lies within half a spacing of the true crossing, either way, so its error is uniform with sigma
spacing / sqrt(12) across the outline side (at least EDGE_SIGMA_MIN_M). Only real returns on the board are used
(a return off the board, on whatever is behind, would carry the beam origin's parallax), and they are moved
along their rays onto the board plane, so that the range noise drops out.

The residual of an edge: its crossing's signed distance from the outline side nearest to it at the start (board
frame, metres); crossings near a corner, where the side is ambiguous, are left out.
"""

from __future__ import annotations

import numpy as np


EDGE_SIGMA_MIN_M = 0.002  # a crossing's error across its side is at least this (beam footprint, quantisation)
CORNER_CLEARANCE_M = 0.04  # crossings nearer than this to another side are ambiguous: left out
MIN_RUN = 3  # returns a ring needs on the board for its ends to count as edges
ON_PLANE_M = 0.05  # a pixel whose return is this close to the board plane belongs to the board run


def ring_edges(xyz: np.ndarray, returns: np.ndarray, board_points: np.ndarray) -> np.ndarray:
    """(E, 2, 3) pairs (p_on, p_prev) at both ends of every ring's run of board returns, in a destaggered
    (H, W, 3) image whose pixels with a return are `returns`; `board_points` are the board's returns (the
    finder's). A run must be bounded by a pixel with a return off the board's plane (by more than ON_PLANE_M)
    and not nearer (an occluder is no edge, so is dropped), not by a missing return (a dropout hides where the
    edge is) nor by a return on the plane that the finder left out (the run goes on past it)."""
    from scipy.spatial import cKDTree

    H, W = returns.shape
    flat = xyz.reshape(-1, 3)
    ret = returns.reshape(-1) & np.any(flat != 0, axis=1)
    on = np.zeros(H * W, bool)
    idx = np.flatnonzero(ret)
    d, _ = cKDTree(board_points).query(flat[idx], distance_upper_bound=1e-6)
    on[idx[np.isfinite(d)]] = True
    on, ret = on.reshape(H, W), ret.reshape(H, W)
    r = np.linalg.norm(xyz, axis=2)
    # A return on the board's plane that the finder left out (a noise tail it trimmed) splits a ring's run
    # inside the board: its ends there are no edges. Off the plane, the next return is off the board.
    c = board_points.mean(axis=0)
    normal = np.linalg.svd(board_points - c, full_matrices=False)[2][2]
    off_plane = np.abs((xyz - c) @ normal) > ON_PLANE_M
    out = []
    for row in np.flatnonzero(on.sum(axis=1) >= MIN_RUN):  # rows hold tens of board returns: a loop over rings
        cols = np.flatnonzero(on[row])
        runs = np.split(cols, np.flatnonzero(np.diff(cols) > 1) + 1)
        for run in runs:
            if len(run) < MIN_RUN:
                continue
            for end, prev, out_col in ((run[0], run[1], run[0] - 1), (run[-1], run[-2], run[-1] + 1)):
                out_col %= W
                if not ret[row, out_col] or r[row, out_col] < r[row, end] - ON_PLANE_M \
                        or not off_plane[row, out_col]:
                    continue  # a dropout, an occluder or more of the board's plane beside the run: no edge there
                out.append((xyz[row, end], xyz[row, prev]))
    return np.asarray(out, float).reshape(-1, 2, 3)


def _on_plane(T: np.ndarray, T_cb: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """(N, 2) board-frame x, y where the rays from the LiDAR origin through `pts` (LiDAR frame) meet the board
    plane of T_camera_board, with T = T_camera_lidar."""
    n, c = T_cb[:3, 2], T_cb[:3, 3]
    dirs = pts @ T[:3, :3].T
    o = T[:3, 3]
    lam = ((c - o) @ n) / np.where(np.abs(dirs @ n) < 1e-9, 1e-9, dirs @ n)
    q = o + lam[:, None] * dirs
    return ((q - c) @ T_cb[:3, :3])[:, :2]


def crossings(T: np.ndarray, T_cb: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((E, 2) the edge crossings in the board frame, (E, 2) the return spacing there)."""
    q_on = _on_plane(T, T_cb, edges[:, 0])
    q_prev = _on_plane(T, T_cb, edges[:, 1])
    step = q_on - q_prev
    return q_on + 0.5 * step, step


def _sides(outline: np.ndarray) -> np.ndarray:
    """The outline's sides as lines of the board frame: x = left, x = right, y = top, y = bottom (metres), from
    its (4, 3) outer corners (top-left, top-right, bottom-right, bottom-left)."""
    return np.array([outline[0, 0], outline[2, 0], outline[0, 1], outline[2, 1]])


def assign_sides(outline: np.ndarray, xy: np.ndarray, step: np.ndarray,
                 sensor_xy: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For crossings `xy` (board frame) of a board with `outline` (4, 3): (kept (E,) bool, side (E,) 0-3 of left,
    right, top, bottom, sigma (E,) metres: spacing across the side / sqrt(12), at least EDGE_SIGMA_MIN_M).

    With `sensor_xy`, the LiDAR's position in the board frame (x, y), crossings on a side whose face (the board's
    thickness) the LiDAR sees are left out: rays that just miss the printed face hit that face, behind it, and
    moved along their rays onto the board plane they land outside the outline (by thickness x tan(incidence),
    millimetres: a board that looks larger). A side the LiDAR sees edge-on or from behind has no such hits."""
    lines = _sides(outline)
    dist = np.abs(np.stack([xy[:, 0] - lines[0], xy[:, 0] - lines[1], xy[:, 1] - lines[2], xy[:, 1] - lines[3]], 1))
    order = np.argsort(dist, axis=1)
    side = order[:, 0]
    second = np.take_along_axis(dist, order[:, 1:2], axis=1)[:, 0]
    kept = second > CORNER_CLEARANCE_M
    if sensor_xy is not None:  # the sensor beyond a side's line sees that side's face
        seen = np.array([sensor_xy[0] < lines[0], sensor_xy[0] > lines[1], sensor_xy[1] < lines[2],
                         sensor_xy[1] > lines[3]])
        kept &= ~seen[side]
    across = np.abs(step[np.arange(len(step)), np.where(side < 2, 0, 1)])
    return kept, side, np.maximum(across / np.sqrt(12.0), EDGE_SIGMA_MIN_M)


def edge_residuals(outline: np.ndarray, T: np.ndarray, T_cb: np.ndarray, edges: np.ndarray,
                   side: np.ndarray) -> np.ndarray:
    """(E,) signed distances (metres) of the edge crossings from their assigned sides of `outline`, with
    T = T_camera_lidar and T_cb = T_camera_board."""
    lines = _sides(outline)
    xy, _ = crossings(T, T_cb, edges)
    coord = np.where(side < 2, xy[:, 0], xy[:, 1])
    return coord - lines[side]


def edges_of_board(frame, meta, board_points: np.ndarray) -> np.ndarray:
    """`ring_edges` of an organised LidarFrame (staggered as read; destaggered here as the board finder does);
    none for a 1 x N frame, which has no rings."""
    from limrsf.calib.lidar_board import destaggered

    if frame.shape[0] == 1:
        return np.zeros((0, 2, 3))
    xyz, ret = destaggered(frame, meta)
    return ring_edges(xyz, ret, board_points)


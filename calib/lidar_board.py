"""Find a calibration board in one LiDAR frame: its plane, its points, and the known rectangle fitted to them.

The board is found as a planar patch of the board's size. In an organised frame (H x W range image) the image is
cut at depth jumps into connected segments, and each segment is a candidate: a board held in the air is bounded
by jumps to what lies behind it. An unorganised cloud that shows no beams (a 1 x N frame: a non-repetitive
scanner's, a filtered one) is cut into connected pieces (DBSCAN) within the range the camera sees the board at,
tried as segments are, and only then peeled by RANSAC planes, each plane's inliers clustered. The candidate
whose extent in its plane matches the board's outer rectangle wins; with the camera's view of the board, only
candidates at its range and incidence (the angle between the line of sight and the normal, the same in both
sensors' frames) compete. The plane is then refined by least
squares; the rectangle's in-plane pose comes from the minimum-area rectangle around the points, which is good to
a centimetre or two: enough to start PnP, not enough to finish it (the plane itself is what the joint
refinement uses). A rectangle is symmetric under a half turn about its normal, so both poses are returned.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d

from limrsf.boards import BoardSpec
from limrsf.errors import CalibrationError

MAX_RANGE_M = 6.0  # boards further away get too few rings to fit (OS0-32: 4 rings on a 1.1 m side at 5.5 m) ...
MAX_RANGE_CAP_M = 20.0  # ... a denser sensor looks further, until MIN_RINGS_ON_BOARD rings span the short side
MIN_RINGS_ON_BOARD = 4.0
PLANE_THRESHOLD_M = 0.03  # RANSAC inlier distance (3 sigma of the OS0-32's range noise)
RING_GAP_RAD = np.radians(2.9)  # OS0-32: 90 degrees over 32 rings; for clouds that show no beams
CLUSTER_EPS_RING_GAPS = 1.5
CLUSTER_EPS_MIN_M = 0.05
CLUSTER_EPS_NEIGHBOUR_GAPS = 3.0  # a cloud without beams: DBSCAN radius in median neighbour spacings
COLUMN_GAP_RAD = 2 * np.pi / 1024  # 1024 columns; at 512 the radius below still spans two columns
ISOLATION_COLUMN_GAPS = 4.0
ISOLATION_MIN_NEIGHBOURS = 2  # fewer neighbours (itself not counted) within that radius: an isolated point
MIN_POINTS = 40
MAX_PLANES = 12
RANSAC_ITERATIONS = 300
RANSAC_SCORE_SAMPLE = 2000
PLANES_PER_SEGMENT = 4
SIZE_TOLERANCE = (0.2, 0.45)  # relative width / height mismatch allowed (height: sparse rings) ...
SIZE_TOLERANCE_RING_GAPS = 1.5  # ... or this many ring gaps at the board's range, for sparser sensors
OVERSIZE = (1.05, 0.05)  # at most this factor plus this many metres larger: range noise along tilted rays
# spreads a board's returns over its edges by a centimetre or two on each side
RANGE_GATE_M = 0.5  # a candidate further than this from the range the camera sees the board at is another thing
INCIDENCE_GATE_DEG = 15.0  # ... and one seen at an incidence further than this from the camera's (the rig's
# baseline changes the angle between the line of sight and the board's normal by a few degrees at 1 m)
JUMP_M = 0.05  # neighbouring pixels further apart in range than this (+ a fraction of the range) are cut apart
JUMP_FRACTION = 0.05  # a board tilted 40 degrees at 3 m steps ~10 cm between rings
GUIDED_OUTLINE_M = 0.02  # a predicted board's outline is grown by this much (the size check allows 5 %)
GUIDED_BAND_M = 0.05  # ... and returns this far off its plane are kept (then the RANSAC band applies)


@dataclass(frozen=True)
class ScanPattern:
    """How densely a LiDAR samples, which the board finder's radii and tolerances follow: the angle between
    neighbouring beams (rings) and between neighbouring columns, radians. `from_beams` False: an unorganised
    cloud without beams, whose spacing comes from its points."""

    ring_gap_rad: float = float(RING_GAP_RAD)
    column_gap_rad: float = float(COLUMN_GAP_RAD)
    from_beams: bool = True

    @classmethod
    def of_frame(cls, frame, meta=None) -> ScanPattern:
        """The pattern of a frame: from the Ouster metadata (beam altitudes, columns), else from an organised
        frame's own rows (the median elevation of each row's returns) and width; a 1 x N frame has none."""
        H, W = frame.shape
        if meta is not None:
            alt = meta.altitude_rad
            return cls(float(np.ptp(alt)) / max(len(alt) - 1, 1), 2 * np.pi / meta.columns)
        if H == 1:
            return cls(from_beams=False)
        ret = frame.returns
        el = np.arctan2(frame.xyz[..., 2], np.hypot(frame.xyz[..., 0], frame.xyz[..., 1]))
        rows = np.flatnonzero(ret.sum(axis=1) >= 3)
        if len(rows) < 2:
            return cls(column_gap_rad=2 * np.pi / W)
        med = np.array([np.median(el[r][ret[r]]) for r in rows])  # one median per row: H is at most a few hundred
        return cls(float(abs(med[-1] - med[0])) / float(rows[-1] - rows[0]), 2 * np.pi / W)

    def max_range_m(self, spec: BoardSpec) -> float:
        """How far a board can be and still show MIN_RINGS_ON_BOARD rings along its short side (at least
        MAX_RANGE_M, at most MAX_RANGE_CAP_M)."""
        reach = min(spec.outer_size_m) / (MIN_RINGS_ON_BOARD * self.ring_gap_rad)
        return float(np.clip(reach, MAX_RANGE_M, MAX_RANGE_CAP_M))


DEFAULT_PATTERN = ScanPattern()


@dataclass(frozen=True)
class LidarBoard:
    points: np.ndarray  # (N, 3) board returns, LiDAR frame
    normal: np.ndarray  # (3,) unit plane normal, pointing towards the sensor
    distance_m: float  # plane: normal . p + distance_m = 0
    rms_m: float  # RMS point-to-plane distance of the inliers
    T_lidar_board: np.ndarray  # (4, 4) rectangle fit (board frame of limrsf.boards)
    T_lidar_board_flipped: np.ndarray  # the same rectangle turned half a turn about its normal

    def candidates(self) -> tuple[np.ndarray, np.ndarray]:
        return self.T_lidar_board, self.T_lidar_board_flipped


def fit_plane(pts: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Least-squares plane of (N, 3) points: (unit normal towards the origin, d with n . p + d = 0, RMS distance)."""
    c = pts.mean(axis=0)
    _, s, vt = np.linalg.svd(pts - c, full_matrices=False)
    n = vt[2]
    if np.dot(n, c) > 0:  # point the normal back at the sensor (origin)
        n = -n
    d = -float(np.dot(n, c))
    rms = float(np.sqrt(np.mean((pts @ n + d) ** 2)))
    return n, d, rms


def _plane_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two in-plane unit axes; the first as horizontal as the plane allows (LiDAR z is up)."""
    up = np.array([0.0, 0.0, 1.0])
    a = np.cross(up, n)
    if np.linalg.norm(a) < 1e-6:
        a = np.cross(np.array([1.0, 0.0, 0.0]), n)
    a /= np.linalg.norm(a)
    return a, np.cross(n, a)


def _rectangle(pts: np.ndarray, n: np.ndarray, d: float, spec: BoardSpec) -> tuple[np.ndarray, float, float, np.ndarray]:
    """(centre (3,), extent along the long side, along the short side, unit long-side axis (3,))."""
    a, b = _plane_basis(n)
    c0 = pts.mean(axis=0)
    uv = np.stack([(pts - c0) @ a, (pts - c0) @ b], axis=1).astype(np.float32)
    (cu, cv), (w, h), ang = cv2.minAreaRect(uv)
    th = np.radians(ang)
    e1 = np.cos(th) * a + np.sin(th) * b
    e2 = -np.sin(th) * a + np.cos(th) * b
    if h > w:
        w, h, e1 = h, w, e2
    centre = c0 + cu * a + cv * b
    centre = centre - (np.dot(n, centre) + d) * n
    return centre, float(w), float(h), e1


def _trim(cl: np.ndarray, spec: BoardSpec, pattern: ScanPattern = DEFAULT_PATTERN) -> np.ndarray:
    """Drop points further from the cluster's median than the board's half diagonal (other surfaces that
    graze the board's plane at its rim), and isolated points: a noise tail of a wall just behind the board
    falls inside the plane's band now and then, and one such point a ring gap off the edge widens the
    rectangle past the board's size."""
    from scipy.spatial import cKDTree

    half_diag = 0.5 * float(np.hypot(*spec.outer_size_m))
    cl = cl[np.linalg.norm(cl - np.median(cl, axis=0), axis=1) <= 1.05 * half_diag]
    if len(cl) < MIN_POINTS:
        return cl
    tree = cKDTree(cl)
    if pattern.from_beams:
        radius = ISOLATION_COLUMN_GAPS * pattern.column_gap_rad * float(np.median(np.linalg.norm(cl, axis=1)))
    else:  # no columns: the points' own spacing
        radius = ISOLATION_COLUMN_GAPS * float(np.median(tree.query(cl, k=2)[0][:, 1]))
    counts = tree.query_ball_point(cl, radius, return_length=True)
    return cl[counts > ISOLATION_MIN_NEIGHBOURS]


def incidence_deg(normal: np.ndarray, centre: np.ndarray) -> float:
    """The angle (degrees) between a plane's normal and the line of sight to `centre` from the frame's origin:
    the same in the camera's frame and the LiDAR's (up to the rig's baseline), whatever the rotation between them."""
    return float(np.degrees(np.arccos(np.clip(abs(float(normal @ centre)) / max(float(np.linalg.norm(centre)), 1e-9),
                                              0.0, 1.0))))


def _match(cl: np.ndarray, spec: BoardSpec, pattern: ScanPattern = DEFAULT_PATTERN,
           near_m: float | None = None, near_incidence_deg: float | None = None) -> float | None:
    """How far a planar cluster's extent is from the board's (lower is better), None if it is no board (or, with
    `near_m`, the range the camera sees the board at, one further than RANGE_GATE_M from it; with
    `near_incidence_deg`, the camera's `incidence_deg` of the board, one seen at an incidence further than
    INCIDENCE_GATE_DEG from it: a wall or the floor cut to a board's size by the range gate)."""
    W, H = spec.outer_size_m
    long_side, short_side = max(W, H), min(W, H)
    if len(cl) < MIN_POINTS:
        return None
    r = float(np.median(np.linalg.norm(cl, axis=1)))
    if near_m is not None and abs(r - near_m) > RANGE_GATE_M:
        return None
    n, d, rms = fit_plane(cl)
    if rms > PLANE_THRESHOLD_M:
        return None
    centre, w, h, _ = _rectangle(cl, n, d, spec)
    if near_incidence_deg is not None and abs(incidence_deg(n, centre) - near_incidence_deg) > INCIDENCE_GATE_DEG:
        return None
    ew, eh = abs(w - long_side) / long_side, abs(h - short_side) / short_side
    # A sparse sensor's rings miss up to a gap at each edge: the allowed shortfall grows with the ring gap there.
    tol_w = max(SIZE_TOLERANCE[0], SIZE_TOLERANCE_RING_GAPS * pattern.ring_gap_rad * r / long_side)
    tol_h = max(SIZE_TOLERANCE[1], SIZE_TOLERANCE_RING_GAPS * pattern.ring_gap_rad * r / short_side)
    if ew <= tol_w and eh <= tol_h and w <= long_side * OVERSIZE[0] + OVERSIZE[1] \
            and h <= short_side * OVERSIZE[0] + OVERSIZE[1]:
        return ew + eh
    return None


def range_segments(xyz: np.ndarray, valid: np.ndarray, max_range_m: float = MAX_RANGE_M) -> list[np.ndarray]:
    """Split a destaggered (H, W, 3) image into segments bounded by depth jumps; (N, 3) points per segment.

    Neighbouring pixels (left/right, with the revolution wrapping around, and up/down) are joined when their
    ranges differ by less than JUMP_M + JUMP_FRACTION x range; segments are the connected components.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    H, W = valid.shape
    r = np.linalg.norm(xyz, axis=2)
    ok = valid & (r > 0) & (r < max_range_m)
    thr = JUMP_M + JUMP_FRACTION * r
    idx = np.arange(H * W).reshape(H, W)
    a_h, b_h = idx, np.roll(idx, -1, axis=1)  # right neighbour, wrapping
    a_v, b_v = idx[:-1], idx[1:]
    a = np.concatenate([a_h.ravel(), a_v.ravel()])
    b = np.concatenate([b_h.ravel(), b_v.ravel()])
    rf, okf, tf = r.ravel(), ok.ravel(), thr.ravel()
    keep = okf[a] & okf[b] & (np.abs(rf[a] - rf[b]) < np.minimum(tf[a], tf[b]))
    g = coo_matrix((np.ones(keep.sum(), np.int8), (a[keep], b[keep])), shape=(H * W, H * W))
    _, lab = connected_components(g, directed=False)
    lab = np.where(okf, lab, -1)
    counts = np.bincount(lab[lab >= 0])
    pts = xyz.reshape(-1, 3)
    return [pts[lab == k] for k in np.flatnonzero(counts >= MIN_POINTS)]


def ransac_plane(points: np.ndarray, threshold_m: float, iterations: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of the points within `threshold_m` of the plane through three of `points` that has the most such
    points (all hypotheses scored at once), the band then re-centred on their least-squares plane.

    Ours rather than Open3D's `segment_plane`: that one runs its iterations on several threads and gives
    slightly different inlier sets from run to run even when seeded, which moved calibrations by 0.01 degrees.
    """
    count = len(points)
    if count < 3:
        return np.arange(count)
    tri = points[rng.integers(0, count, size=(iterations, 3))]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normals, axis=1)
    ok = norm > 1e-12
    if not ok.any():
        return np.arange(count)
    normals = normals[ok] / norm[ok, None]
    offsets = -np.einsum("ij,ij->i", normals, tri[ok, 0])
    # Hypotheses are scored on a sample of the points: a plane holding a share f of them holds about f of the
    # sample, and scoring is what costs.
    sample = points if count <= RANSAC_SCORE_SAMPLE else points[rng.choice(count, RANSAC_SCORE_SAMPLE, replace=False)]
    best, best_count = 0, -1
    for start in range(0, len(normals), 64):  # blocks of hypotheses bound the (N, 64) distance matrix
        d = np.abs(sample @ normals[start : start + 64].T + offsets[start : start + 64])
        counts = np.count_nonzero(d < threshold_m, axis=0)
        k = int(np.argmax(counts))
        if counts[k] > best_count:
            best, best_count = start + k, int(counts[k])
    inl = np.flatnonzero(np.abs(points @ normals[best] + offsets[best]) < threshold_m)
    # The band about a plane through three noisy points cuts the noise's tails unevenly (a tilt, a bias of a
    # millimetre); re-centre it on the least-squares plane of the inliers.
    for _ in range(3):
        if len(inl) < 3:
            break
        normal, offset, _ = fit_plane(points[inl])
        inl = np.flatnonzero(np.abs(points @ normal + offset) < threshold_m)
    return inl


def _cluster_eps(plane_pts: np.ndarray, pattern: ScanPattern) -> float:
    """DBSCAN radius joining a plane's neighbouring returns: a ring gap and a half at their range (the gap
    grows with range), or for a cloud without beams a few of its median neighbour spacings."""
    if pattern.from_beams:
        return max(CLUSTER_EPS_MIN_M, CLUSTER_EPS_RING_GAPS * pattern.ring_gap_rad
                   * float(np.median(np.linalg.norm(plane_pts, axis=1))))
    from scipy.spatial import cKDTree

    spacing = float(np.median(cKDTree(plane_pts).query(plane_pts, k=2)[0][:, 1]))
    return max(CLUSTER_EPS_MIN_M, CLUSTER_EPS_NEIGHBOUR_GAPS * spacing)


def _planar_clusters(points: np.ndarray, max_planes: int, rng: np.random.Generator,
                     pattern: ScanPattern = DEFAULT_PATTERN) -> list[np.ndarray]:
    """Peel up to `max_planes` RANSAC planes off `points`; each plane's inliers split into connected clusters."""
    out = []
    rest = points
    for _ in range(max_planes):
        if len(rest) < MIN_POINTS:
            break
        inl = ransac_plane(rest, PLANE_THRESHOLD_M, RANSAC_ITERATIONS, rng)
        if len(inl) < MIN_POINTS:
            break
        plane_pts = rest[inl]
        eps = _cluster_eps(plane_pts, pattern)
        labels = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(plane_pts)).cluster_dbscan(eps, 5))
        out += [plane_pts[labels == lab] for lab in np.unique(labels[labels >= 0]) if (labels == lab).sum() >= MIN_POINTS]
        rest = np.delete(rest, inl, axis=0)
    return out


def _best_board(clusters: list[np.ndarray], spec: BoardSpec, pattern: ScanPattern = DEFAULT_PATTERN,
                near_m: float | None = None, near_incidence_deg: float | None = None) -> LidarBoard:
    trimmed = [_trim(cl, spec, pattern) for cl in clusters]
    scored = [(score, cl) for cl in trimmed
              if (score := _match(cl, spec, pattern, near_m, near_incidence_deg)) is not None]
    if not scored:
        W, H = spec.outer_size_m
        where = f"within {pattern.max_range_m(spec):.1f} m of the LiDAR" + (
            "" if near_m is None else f" and {RANGE_GATE_M:g} m of the {near_m:.2f} m the camera sees it at"
            + ("" if near_incidence_deg is None else f", at {near_incidence_deg:.0f} +- {INCIDENCE_GATE_DEG:g} degrees "
               "incidence"))
        raise CalibrationError(f"no {W:.2f} x {H:.2f} m board-sized plane {where}")
    return _board_from_cluster(min(scored, key=lambda sc: sc[0])[1], spec)


def row_shifts(frame) -> np.ndarray:
    """(H,) int: the columns each row of an organised frame is rolled right by to destagger it, told by the frame
    itself (for frames without metadata: a bag's).

    A pixel's azimuth is its column's encoder angle plus its beam's azimuth offset, so each row's mean offset
    from the encoder angles (a circular mean over its returns) is its beam's, in columns. Shifts are relative to
    their median, so the image seam stays within a few columns of where the metadata would put it. An already
    destaggered frame (ouster-ros publishes those) gets shifts of about 0. Rows without returns are not moved.
    """
    H, W = frame.shape
    ret = frame.returns
    azimuth = np.arctan2(frame.xyz[..., 1], frame.xyz[..., 0])
    encoder = -2.0 * np.pi * np.arange(W) / W  # the encoder angle falls as the column index grows
    z = np.where(ret, np.exp(1j * (azimuth - encoder[None, :])), 0.0).sum(axis=1)
    cols = -np.angle(z) * W / (2.0 * np.pi)
    have = ret.any(axis=1)
    if not have.any():
        return np.zeros(H, np.int64)
    rel = (cols - cols[have][0] + W / 2) % W - W / 2  # unwrapped about the first row with returns
    rel -= np.median(rel[have])
    return np.where(have, np.rint(rel), 0).astype(np.int64)


def destaggered(frame, meta) -> tuple[np.ndarray, np.ndarray]:
    """(xyz, returns) of an organised frame destaggered by its metadata, else by `row_shifts`."""
    from limrsf.drivers.ouster_geometry import destagger

    if meta is not None:
        return destagger(meta, frame.xyz), destagger(meta, frame.returns)
    H, W = frame.shape
    cols = (np.arange(W)[None, :] - row_shifts(frame)[:, None]) % W
    rows = np.arange(H)[:, None]
    return frame.xyz[rows, cols], frame.returns[rows, cols]


def find_board_in_frame(frame, meta, spec: BoardSpec, seed: int = 0, near_m: float | None = None,
                        near_incidence_deg: float | None = None) -> LidarBoard:
    """Locate the board in a LidarFrame (organised: staggered, as read, `meta` its Ouster metadata or None for a
    frame without, such as a bag's or a PCD's; 1 x N: `find_board`). `near_m`: the range from the camera to the
    board's centre, which the LiDAR's differs from by no more than the rig's baseline; candidates elsewhere are
    left out; `near_incidence_deg`: the camera's `incidence_deg` of the board, candidates seen at another
    incidence are left out. Radii and tolerances follow the frame's `ScanPattern`.

    Segments are cut at depth jumps first; within a segment (a board close to a wall may join it) planes are
    peeled as in `find_board`.
    """
    pattern = ScanPattern.of_frame(frame, meta)
    if frame.shape[0] == 1:
        return find_board(frame.points(), spec, seed, pattern, near_m, near_incidence_deg)
    segments = range_segments(*destaggered(frame, meta), pattern.max_range_m(spec))
    return _board_in_segments(segments, spec, np.random.default_rng(seed), pattern, near_m, near_incidence_deg)


def _board_in_segments(segments: list[np.ndarray], spec: BoardSpec, rng: np.random.Generator, pattern: ScanPattern,
                       near_m: float | None, near_incidence_deg: float | None) -> LidarBoard:
    """The board among segments of a cloud (each a connected piece of surface): a board held in the air is a
    segment of its own, so those of about its size are tried first (one plane each), big segments are peeled
    (PLANES_PER_SEGMENT planes) only if need be."""
    diag = float(np.hypot(*spec.outer_size_m))
    extent = [float(np.linalg.norm(seg.max(axis=0) - seg.min(axis=0))) for seg in segments]
    small = [seg for seg, e in zip(segments, extent) if e <= 1.5 * diag]
    try:
        return _best_board([c for seg in small for c in _planar_clusters(seg, 1, rng, pattern)], spec, pattern, near_m,
                           near_incidence_deg)
    except CalibrationError:
        large = [seg for seg, e in zip(segments, extent) if e > 1.5 * diag]
        return _best_board([c for seg in large for c in _planar_clusters(seg, PLANES_PER_SEGMENT, rng, pattern)],
                           spec, pattern, near_m, near_incidence_deg)


def _euclidean_segments(points: np.ndarray, pattern: ScanPattern) -> list[np.ndarray]:
    """A 1 x N cloud's segments: DBSCAN clusters of its points (`_cluster_eps`: a ring gap and a half, or a few
    median neighbour spacings), the unorganised counterpart of `range_segments`."""
    if len(points) < MIN_POINTS:
        return []
    labels = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).cluster_dbscan(
        _cluster_eps(points, pattern), 5))
    counts = np.bincount(labels[labels >= 0]) if (labels >= 0).any() else np.zeros(0, int)
    return [points[labels == k] for k in np.flatnonzero(counts >= MIN_POINTS)]


def find_board(points: np.ndarray, spec: BoardSpec, seed: int = 0, pattern: ScanPattern = DEFAULT_PATTERN,
               near_m: float | None = None, near_incidence_deg: float | None = None) -> LidarBoard:
    """Locate `spec`'s board among (N, 3) LiDAR-frame points; CalibrationError if no board-sized plane is there.

    With `near_m` (the camera's range to the board) only points within RANGE_GATE_M of that range, grown by the
    board's half diagonal, are searched, and with `near_incidence_deg` (the camera's `incidence_deg` of it) only
    planes seen at about that incidence are taken: the planes near where the camera says the board is, without
    an extrinsic (the two are the same in both sensors' frames). A cloud with neither a grid nor rings (a
    non-repetitive scanner's, a filtered one) is searched this way first; where that fails, the views found
    give a rough extrinsic and `find_board_near` looks where it predicts (`extrinsics_session.board_views`).
    """
    r = np.linalg.norm(points, axis=1)
    keep = (r < pattern.max_range_m(spec)) & np.all(np.isfinite(points), axis=1) & (r > 0)
    if near_m is not None:
        keep &= np.abs(r - near_m) < RANGE_GATE_M + 0.5 * float(np.hypot(*spec.outer_size_m))
    rng = np.random.default_rng(seed)
    if near_m is not None:
        # Planes peeled off the whole range shell cut strips off the board (a wall's 3 cm band through it):
        # connected pieces first, as a grid's range segments, then the shell.
        try:
            return _board_in_segments(_euclidean_segments(points[keep], pattern), spec, rng, pattern, near_m,
                                      near_incidence_deg)
        except CalibrationError:
            pass
    return _best_board(_planar_clusters(points[keep], MAX_PLANES, rng, pattern), spec, pattern, near_m,
                       near_incidence_deg)


def find_board_near(points: np.ndarray, spec: BoardSpec, T_lidar_board_guess: np.ndarray, seed: int = 0,
                    pattern: ScanPattern = DEFAULT_PATTERN) -> LidarBoard:
    """The board where a rough extrinsic predicts it: the returns within the predicted outline (grown by
    GUIDED_OUTLINE_M) and near the predicted plane (GUIDED_BAND_M), then the usual plane fit and size check.

    For boards that range jumps cannot cut free of their surroundings (held against a wall, touching a desk
    edge, on a stand): no search over the whole frame, so nothing else of board size can be taken for it.
    """
    T = T_lidar_board_guess
    loc = (points - T[:3, 3]) @ T[:3, :3]
    oc = spec.outer_corners()
    m = GUIDED_OUTLINE_M
    near = ((np.abs(loc[:, 2]) < GUIDED_BAND_M) & (loc[:, 0] > oc[0, 0] - m) & (loc[:, 0] < oc[2, 0] + m)
            & (loc[:, 1] > oc[0, 1] - m) & (loc[:, 1] < oc[2, 1] + m))
    return _best_board(_planar_clusters(points[near], 1, np.random.default_rng(seed), pattern), spec, pattern)


def _board_from_cluster(cl: np.ndarray, spec: BoardSpec) -> LidarBoard:
    W, H = spec.outer_size_m
    n, d, _ = fit_plane(cl)
    # Keep the points near the refined plane only (the RANSAC band is wider than the noise).
    resid = cl @ n + d
    cl = cl[np.abs(resid) < 3.0 * max(np.std(resid), 1e-3)]
    n, d, rms = fit_plane(cl)
    centre, _, _, e_long = _rectangle(cl, n, d, spec)
    z = -n  # printed face looks along -z, towards the sensor
    x = e_long if W >= H else np.cross(z, e_long)
    T = _board_pose(spec, centre, x, z)
    T_flip = _board_pose(spec, centre, -x, z)
    return LidarBoard(cl, n, d, rms, T, T_flip)


def _board_pose(spec: BoardSpec, centre: np.ndarray, x: np.ndarray, z: np.ndarray) -> np.ndarray:
    x = x - np.dot(x, z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = centre - R @ spec.board_centre  # the rectangle's centre is the backing board's, not the pattern's
    return T

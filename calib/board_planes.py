"""LiDAR-camera extrinsic `T_camera_lidar` from board views: PnP on the LiDAR rectangle's corners, then the joint
board-plane refinement.

A board view is the board's corners detected in the image and the board found in the LiDAR frames taken meanwhile
(`calib.lidar_board`), whose fitted rectangle gives the corners' 3D positions. Those corners start the solve
(`calib.pnp.solve_pairs`). The refinement goes further: each view's board pose in the camera is a free parameter
tied to its image corners (reprojection residuals), and every LiDAR return on the board must lie on that plane
(residuals measured along each return's ray, where the range noise is). The plane is what a 32-beam LiDAR
measures well; the rectangle's in-plane position is not, so the corners from the rectangle only start the solve.
Residuals are weighted by robust sigmas estimated from the data, so the covariance from the Jacobian is in
physical units.

With `extrinsics.use_edges`, each view's ring ends on the board (`calib.board_edges`) add one residual each: the
edge crossing, carried into the board frame through T_camera_lidar and the view's T_camera_board, against the
outline side nearest to it at the start, whitened by its own sigma (return spacing / sqrt(12)). Planes fix the
translation only along the normals the views span; a ring crossing a side fixes the board's in-plane position
across that side, which is what boards tilted alike leave weak. Edges beyond `outlier_sigmas` are left out as
the other residuals are.

The joint solve, in steps: residuals at the start -> noise levels -> inliers -> solve -> residuals -> inliers
again (and once more if they changed) -> uncertainty -> result.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix
from scipy.spatial.transform import Rotation

from limrsf.calib.board_edges import assign_sides, crossings, edge_residuals
from limrsf.calib.pnp import (
    ExtrinsicResult,
    ImageFit,
    Pairs,
    PlaneFit,
    Uncertainty,
    check_conditioning,
    compose,
    covariance,
    reprojection,
    robust_sigma,
    solve_pairs,
)
from limrsf.camera import CameraModel
from limrsf.config import ExtrinsicsConfig
from limrsf.errors import CalibrationError
from limrsf.transforms import apply, invert, make_transform

MIN_INCIDENCE_COS = 0.1  # returns hitting the board more grazing than ~84 degrees carry no plane information
READMIT_SHARE = 0.9  # a left-out view comes back when this share of its returns lie on its predicted plane
FD_STEP = 1e-7  # finite-difference step of the corner and edge rows' Jacobian (rad, m)
EDGE_START_TOL_M = 0.05  # at the start (the PnP extrinsic, off by a centimetre or two) edges this far off are out


@dataclass(frozen=True)
class BoardView:
    """One calibration view: detected corners (ids into the board's corner list, pixels) and the LiDAR board."""

    corners_board: np.ndarray  # (C, 3) the board's corners in its own frame, in id order
    ids: np.ndarray  # (M,) int
    uv: np.ndarray  # (M, 2)
    lidar_points: np.ndarray  # (N, 3) returns on the board, LiDAR frame
    lidar_candidates: tuple[np.ndarray, np.ndarray]  # two T_lidar_board (half a turn apart)
    n_frames: int = 1  # LiDAR frames whose board returns are pooled in lidar_points
    outline: np.ndarray | None = None  # (4, 3) the board's outer corners in its frame (BoardSpec.outer_corners)
    edges: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 3)))  # (E, 2, 3) ring ends on the board
    # (calib.board_edges: p_on, p_prev), from one frame (every frame of a held board has the same edges)

    @property
    def object_points(self) -> np.ndarray:
        """(M, 3) board-frame positions of the detected corners."""
        return self.corners_board[self.ids]


def board_pose_in_camera(cam: CameraModel, corners_board: np.ndarray, ids: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """T_camera_board from one view's detected corners (iterative PnP on the planar board)."""
    obj = corners_board[ids].reshape(-1, 1, 3).astype(np.float64)
    img = uv.reshape(-1, 1, 2).astype(np.float64)
    if len(ids) < 4:
        raise CalibrationError(f"only {len(ids)} board corners detected; need at least 4")
    if cam.distortion_model == "equidistant":
        img = cv2.fisheye.undistortPoints(img, cam.K, cam.D, P=cam.K)
        D = np.zeros(5)
    else:
        D = cam.D
    ok, rvec, tvec = cv2.solvePnP(obj, img, cam.K, D, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise CalibrationError("could not solve the board's pose from its corners")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, cam.K, D, rvec, tvec)
    return make_transform(cv2.Rodrigues(rvec)[0], tvec.ravel())


# ---- consistent views and the first stage ----------------------------------------------------------------------


def _rotation_between_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.linalg.norm(Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).as_rotvec())))


def _consistent_views(T_cb: list[np.ndarray], views: list[BoardView], cfg: ExtrinsicsConfig) -> tuple[list[np.ndarray], list[int]]:
    """Per view, the LiDAR rectangle pose (of its two half-turn candidates) that agrees with the other views,
    and the indices of views that agree with none (a wrong plane found in the LiDAR frame, a misdetection).

    Each view alone gives a rough T_camera_lidar; the reference is the candidate with the smallest median
    disagreement with the rest, so a few bad views cannot pull it.
    """
    cands = [[Tc @ invert(Tl) for Tl in v.lidar_candidates] for Tc, v in zip(T_cb, views)]

    def dist(a: np.ndarray, b: np.ndarray) -> float:
        # Rotation and translation in one number: degrees plus decimetres.
        return _rotation_between_deg(a, b) + 10.0 * float(np.linalg.norm(a[:3, 3] - b[:3, 3]))

    def score(ref: np.ndarray) -> tuple[float, list[int], list[float]]:
        picks, best = [], []
        for c in cands:
            d = [dist(ref, x) for x in c]
            picks.append(int(np.argmin(d)))
            best.append(min(d))
        return float(np.median(best)), picks, best

    ref = min((x for c in cands for x in c), key=lambda r: score(r)[0])
    _, picks, best = score(ref)
    chosen = [cands[k][j] for k, j in enumerate(picks)]
    outliers = [k for k, c in enumerate(chosen)
                if _rotation_between_deg(ref, c) > cfg.view_outlier_deg or np.linalg.norm(ref[:3, 3] - c[:3, 3]) > cfg.view_outlier_m]
    return [v.lidar_candidates[j] for v, j in zip(views, picks)], outliers


def solve_board_views(
    cam: CameraModel, views: list[BoardView], cfg: ExtrinsicsConfig = ExtrinsicsConfig(),
    plane_refinement: bool | None = None, use_edges: bool | None = None,
) -> ExtrinsicResult:
    """T_camera_lidar from board views: PnP on rectangle corners, then the joint refinement (see module doc);
    `plane_refinement` and `use_edges` override the config's switches."""
    if len(views) < cfg.min_views:
        raise CalibrationError(f"need at least {cfg.min_views} board views seen by both sensors, got {len(views)}")
    all_views, all_T_cb = views, [board_pose_in_camera(cam, v.corners_board, v.ids, v.uv) for v in views]
    T_lb, outliers = _consistent_views(all_T_cb, views, cfg)
    keep = [k for k in range(len(views)) if k not in outliers]
    views, T_cb, T_lb = [views[k] for k in keep], [all_T_cb[k] for k in keep], [T_lb[k] for k in keep]
    if len(views) < cfg.min_views:
        raise CalibrationError(f"only {len(views)} board views agree with each other (need {cfg.min_views}); "
                               "the LiDAR found something else than the board in the others")
    pairs = Pairs(
        np.concatenate([v.uv for v in views]),
        np.concatenate([apply(Tl, v.object_points) for Tl, v in zip(T_lb, views)]),
        np.concatenate([np.full(len(v.ids), k) for k, v in enumerate(views)]),
    )
    start = solve_pairs(cam, pairs, cfg)
    refine = cfg.plane_refinement if plane_refinement is None else plane_refinement
    if not refine:
        return dataclasses.replace(start, method="pnp-board-corners", rejected_views=outliers)
    edges = cfg.use_edges if use_edges is None else use_edges
    res = refine_board_planes(JointProblem(cam, views, T_cb, start.T_camera_lidar, edges), start.image, cfg)
    # A view is left out above when its LiDAR rectangle disagrees, but the refinement uses only its plane: a far
    # board on a few rings has a poor rectangle and a good plane. Views whose returns lie on the board plane
    # that the refined extrinsic predicts from the image come back.
    back = [k for k in outliers if _on_predicted_plane(res.T_camera_lidar, all_T_cb[k], all_views[k].lidar_points, cfg)]
    if back:
        again = JointProblem(cam, views + [all_views[k] for k in back], T_cb + [all_T_cb[k] for k in back],
                             res.T_camera_lidar, edges)
        res = refine_board_planes(again, start.image, cfg)
    rejected = [k for k in outliers if k not in back]
    return dataclasses.replace(res, T_initial=start.T_camera_lidar, rejected_views=rejected)


def _on_predicted_plane(T: np.ndarray, T_cb: np.ndarray, pts: np.ndarray, cfg: ExtrinsicsConfig) -> bool:
    """Whether LiDAR board returns lie on the board plane T_camera_board, given T_camera_lidar."""
    r = _range_residuals(T, T_cb, pts)
    tol = cfg.readmit_tolerance_m
    return bool(np.mean(np.abs(r) < tol) >= READMIT_SHARE and abs(float(np.median(r))) < tol / 3)


# ---- LiDAR returns against a board plane ----------------------------------------------------------------------


def _range_residuals(T: np.ndarray, Tc: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Range errors (m) of LiDAR returns against the board plane of T_camera_board, with T = T_camera_lidar.

    A LiDAR's noise lies along each return's ray, not along the plane normal. Point-to-plane distances would
    treat it as isotropic, and on a tilted board the noise then tilts the fitted plane: the plane's scatter
    matrix gains sigma^2 u u^T off its normal axis, which turned into 0.01-0.02 degrees of extrinsic rotation on
    the synthetic rig. The distance along the ray, (n . p + d) / (n . u), is the range error itself, whose
    likelihood is the one the noise has. The ray is taken through the LiDAR origin (the beam origins are ~3 cm
    off it, changing n . u by well under 1 % at calibration distances).
    """
    n_c = Tc[:3, 2]
    dist = apply(T, pts) @ n_c - n_c @ Tc[:3, 3]
    return dist / _clip_incidence(_unit_rays(pts) @ (T[:3, :3].T @ n_c))


def _unit_rays(pts: np.ndarray) -> np.ndarray:
    """(N, 3) unit directions from the LiDAR origin to its returns."""
    return pts / np.maximum(np.linalg.norm(pts, axis=1), 1e-9)[:, None]


def _clip_incidence(cos: np.ndarray) -> np.ndarray:
    """cos(incidence) kept at least MIN_INCIDENCE_COS in magnitude, sign kept."""
    return np.copysign(np.maximum(np.abs(cos), MIN_INCIDENCE_COS), cos)


def _left_jacobian(w: np.ndarray) -> np.ndarray:
    """SO(3) left Jacobian: exp(w + d) = exp(J d) exp(w) to first order, so that d/dw = d/d(left) @ J."""
    th = float(np.linalg.norm(w))
    W = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-8:
        return np.eye(3) + 0.5 * W
    return np.eye(3) + (1 - np.cos(th)) / th**2 * W + (th - np.sin(th)) / th**3 * (W @ W)


def _range_jacobian(T: np.ndarray, Tc: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """d `_range_residuals` / d (left rotation, translation) of T_camera_lidar and of T_camera_board: (N, 6) each."""
    n, t_c = Tc[:3, 2], Tc[:3, 3]
    Rp = pts @ T[:3, :3].T
    q = Rp + T[:3, 3]
    g = _unit_rays(pts) @ T[:3, :3].T  # rays, camera frame
    s = (q - t_c) @ n
    c = g @ n
    clipped = np.abs(c) < MIN_INCIDENCE_COS
    ce = _clip_incidence(c)[:, None]
    ds_ext = np.concatenate([np.cross(Rp, n), np.broadcast_to(n, Rp.shape)], axis=1)
    ds_board = np.concatenate([np.cross(n, q - t_c), np.broadcast_to(-n, Rp.shape)], axis=1)
    dc_ext = np.concatenate([np.cross(g, n), np.zeros_like(g)], axis=1)
    dc_board = np.concatenate([np.cross(n, g), np.zeros_like(g)], axis=1)
    dc_ext[clipped] = 0.0
    dc_board[clipped] = 0.0
    return (ds_ext * ce - s[:, None] * dc_ext) / ce**2, (ds_board * ce - s[:, None] * dc_board) / ce**2


# ---- the joint solve ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class JointProblem:
    """What the joint solve fits: the views, each view's starting board pose in the camera, and the starting
    T_camera_lidar. Parameters x: 6 for the extrinsic, then 6 per view (rotation vector, translation; `compose`)."""

    cam: CameraModel
    views: list[BoardView]
    T_camera_board: list[np.ndarray]
    T_start: np.ndarray
    use_edges: bool = False  # add the ring ends' residuals against the board outline (module doc)

    @property
    def n_params(self) -> int:
        return 6 + 6 * len(self.views)

    def poses(self, x: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """(T_camera_lidar, T_camera_board per view) at parameters x."""
        return compose(self.T_start, x[:6]), [compose(Tc, x[6 + 6 * k : 12 + 6 * k])
                                              for k, Tc in enumerate(self.T_camera_board)]


@dataclass(frozen=True)
class EdgeTerms:
    """One view's edge crossings in the solve: the ring ends (E, 2, 3) (p_on, p_prev, LiDAR frame), the outline
    side each is measured against (E,) (0-3: left, right, top, bottom) and its sigma (E,), metres."""

    edges: np.ndarray
    side: np.ndarray
    sigma: np.ndarray

    @classmethod
    def none(cls) -> EdgeTerms:
        return cls(np.zeros((0, 2, 3)), np.zeros(0, np.int64), np.zeros(0))

    def residuals(self, outline: np.ndarray | None, T: np.ndarray, T_cb: np.ndarray) -> np.ndarray:
        """(E,) signed distances (m) of the crossings from their sides, at T_camera_lidar T and T_camera_board."""
        if not len(self.side):
            return np.zeros(0)
        return edge_residuals(outline, T, T_cb, self.edges, self.side)


def _edge_terms(p: JointProblem) -> list[EdgeTerms]:
    """Per view, the edges the solve uses, their sides chosen at the starting poses (crossings near a corner,
    where the side is ambiguous, and on sides whose face the LiDAR sees, left out: `assign_sides`); none without
    `use_edges` or for a view without an outline."""
    out = []
    for v, T_cb in zip(p.views, p.T_camera_board):
        if not p.use_edges or v.outline is None or not len(v.edges):
            out.append(EdgeTerms.none())
            continue
        xy, step = crossings(p.T_start, T_cb, v.edges)
        sensor = invert(T_cb) @ p.T_start[:, 3]  # the LiDAR's origin in the board frame
        kept, side, sigma = assign_sides(v.outline, xy, step, sensor[:2])
        out.append(EdgeTerms(v.edges[kept], side[kept], sigma[kept]))
    return out


@dataclass(frozen=True)
class JointResiduals:
    """Per view, the corners' pixel residuals (M, 2), the board returns' range residuals (N,), metres, and the
    edge crossings' distances from their outline sides (E,), metres."""

    pixels: list[np.ndarray]
    ranges: list[np.ndarray]
    edges: list[np.ndarray]


@dataclass(frozen=True)
class NoiseLevels:
    """The residual scales, robust and estimated from the data: corner pixels (px) and LiDAR ranges (m)."""

    pixel_px: float
    range_m: float


@dataclass(frozen=True)
class Inliers:
    """Per view, which corners, which board returns and which edge crossings the solve uses (bool masks)."""

    corners: list[np.ndarray]
    points: list[np.ndarray]
    edges: list[np.ndarray]

    def same_as(self, other: Inliers) -> bool:
        return all(np.array_equal(a, b) for a, b in zip(self.corners + self.points + self.edges,
                                                        other.corners + other.points + other.edges))


def _residuals(p: JointProblem, T: np.ndarray, T_cb: list[np.ndarray], et: list[EdgeTerms]) -> JointResiduals:
    return JointResiduals([reprojection(p.cam, Tc, v.object_points, v.uv) for Tc, v in zip(T_cb, p.views)],
                          [_range_residuals(T, Tc, v.lidar_points) for Tc, v in zip(T_cb, p.views)],
                          [e.residuals(v.outline, T, Tc) for Tc, v, e in zip(T_cb, p.views, et)])


def _noise_levels(r: JointResiduals, cfg: ExtrinsicsConfig) -> NoiseLevels:
    """Corner noise from the per-view PnP, LiDAR noise from the spread about each view's plane (median-centred,
    since the starting extrinsic may still be off by a centimetre)."""
    sigma_px = max(robust_sigma(np.concatenate(r.pixels).ravel()), cfg.min_sigma_px)
    sigma_m = max(robust_sigma(np.concatenate([x - np.median(x) for x in r.ranges])), cfg.min_sigma_m)
    return NoiseLevels(sigma_px, sigma_m)


def _inliers(r: JointResiduals, noise: NoiseLevels, et: list[EdgeTerms], cfg: ExtrinsicsConfig,
             centred: bool) -> Inliers:
    """Observations within `cfg.outlier_sigmas` sigmas; `centred` measures ranges about each view's median (at
    the start, before the extrinsic is refined), and keeps edges within EDGE_START_TOL_M (the start's in-plane
    error is what the edges are there to remove)."""
    k = cfg.outlier_sigmas
    return Inliers([np.linalg.norm(x, axis=1) < k * noise.pixel_px * np.sqrt(2) for x in r.pixels],
                   [np.abs(x - np.median(x) if centred else x) < k * noise.range_m for x in r.ranges],
                   [np.abs(x) < EDGE_START_TOL_M if centred else np.abs(x) < k * e.sigma for x, e in zip(r.edges, et)])


def refine_board_planes(p: JointProblem, start_fit: ImageFit, cfg: ExtrinsicsConfig) -> ExtrinsicResult:
    """Board poses and T_camera_lidar together: corner reprojections plus board returns on the board planes.

    `start_fit` is the fit of the PnP start, whose pair counts the result reports.
    """
    et = _edge_terms(p)
    r = _residuals(p, p.T_start, p.T_camera_board, et)
    noise = _noise_levels(r, cfg)
    inl = _inliers(r, noise, et, cfg, centred=True)
    x = np.zeros(p.n_params)
    for _ in range(2):  # solve, drop what the solution calls outliers, solve again
        x, J = _solve_joint(p, noise, inl, et, x)
        T, T_cb = p.poses(x)
        r = _residuals(p, T, T_cb, et)
        new = _inliers(r, noise, et, cfg, centred=False)
        same = new.same_as(inl)
        inl = new
        if same:
            break
    u = _joint_uncertainty(r, inl, noise, et, J, len(x))
    check_conditioning(u, cfg)
    res = _joint_result(T, r, inl, u, start_fit, p.T_start)
    return dataclasses.replace(res, n_edges=sum(int(m.sum()) for m in inl.edges))


def _joint_uncertainty(r: JointResiduals, inl: Inliers, noise: NoiseLevels, et: list[EdgeTerms], J: csr_matrix,
                       n_params: int) -> Uncertainty:
    """The extrinsic's 6 x 6 covariance: the solve's residuals were in sigma units, so (J^T J)^-1 is scaled by the
    fitted variance of the real residuals."""
    sq = sum(float(np.sum(x[m] ** 2)) for x, m in zip(r.pixels, inl.corners)) / noise.pixel_px**2
    sq += sum(float(np.sum(x[m] ** 2)) for x, m in zip(r.ranges, inl.points)) / noise.range_m**2
    sq += sum(float(np.sum((x[m] / e.sigma[m]) ** 2)) for x, m, e in zip(r.edges, inl.edges, et))
    n_obs = 2 * sum(int(m.sum()) for m in inl.corners) + sum(int(m.sum()) for m in inl.points + inl.edges)
    s2 = sq / max(n_obs - n_params, 1)
    return Uncertainty(covariance(J, s2)[:6, :6])


def _joint_result(T: np.ndarray, r: JointResiduals, inl: Inliers, u: Uncertainty, start_fit: ImageFit,
                  T_start: np.ndarray) -> ExtrinsicResult:
    per_view = [float(np.sqrt(np.mean(np.sum(x[m] ** 2, axis=1)))) if m.any() else float("nan")
                for x, m in zip(r.pixels, inl.corners)]
    all_px = np.concatenate([np.sum(x[m] ** 2, axis=1) for x, m in zip(r.pixels, inl.corners)])
    all_pl = np.concatenate([x[m] ** 2 for x, m in zip(r.ranges, inl.points)])
    fit = ImageFit(float(np.sqrt(np.mean(all_px))), per_view, start_fit.n_correspondences, start_fit.n_inliers)
    return ExtrinsicResult(T, "joint-board-planes", fit, u, PlaneFit(float(np.sqrt(np.mean(all_pl))), int(len(all_pl))),
                           T_initial=T_start)


def _solve_joint(p: JointProblem, noise: NoiseLevels, inl: Inliers, et: list[EdgeTerms],
                 x0: np.ndarray) -> tuple[np.ndarray, csr_matrix]:
    """One Levenberg-Marquardt solve of the joint problem on the inliers; the parameters and the (sparse) Jacobian.

    The LiDAR rows, tens of thousands, get their Jacobian in closed form (`_range_jacobian`); the few corner
    and edge rows per view by finite differences (of the camera model; of the crossings through both poses).
    """
    cam, K = p.cam, len(p.views)
    sigma_px, sigma_m = noise.pixel_px, noise.range_m
    pts = [v.lidar_points[m] for v, m in zip(p.views, inl.points)]
    obj = [v.object_points[m] for v, m in zip(p.views, inl.corners)]
    uv = [v.uv[m] for v, m in zip(p.views, inl.corners)]
    edg = [EdgeTerms(e.edges[m], e.side[m], e.sigma[m]) for e, m in zip(et, inl.edges)]
    n_px = [2 * len(o) for o in obj]
    starts = np.cumsum([0] + [a + len(q) + len(e.side) for a, q, e in zip(n_px, pts, edg)])

    def edge_rows(k: int, x: np.ndarray) -> np.ndarray:
        T = compose(p.T_start, x[:6])
        Tc = compose(p.T_camera_board[k], x[6 + 6 * k : 12 + 6 * k])
        return edg[k].residuals(p.views[k].outline, T, Tc) / edg[k].sigma

    def fun(x: np.ndarray) -> np.ndarray:
        T, Tcs = p.poses(x)
        out = []
        for k in range(K):
            out.append((reprojection(cam, Tcs[k], obj[k], uv[k]) / sigma_px).ravel())
            out.append(_range_residuals(T, Tcs[k], pts[k]) / sigma_m)
            out.append(edge_rows(k, x))
        return np.concatenate(out)

    def jac(x: np.ndarray) -> csr_matrix:
        T, Tcs = p.poses(x)
        J_ext = np.eye(6)
        J_ext[:3, :3] = _left_jacobian(x[:3])
        rows, cols, vals = [], [], []
        for k in range(K):
            xk = x[6 + 6 * k : 12 + 6 * k]
            col_k = 6 + 6 * k + np.arange(6)
            r0 = (reprojection(cam, Tcs[k], obj[k], uv[k]) / sigma_px).ravel()
            h = FD_STEP
            d_px = np.stack([((reprojection(cam, compose(p.T_camera_board[k], xk + h * e), obj[k], uv[k])
                               / sigma_px).ravel() - r0) / h for e in np.eye(6)], axis=1)
            J_board = np.eye(6)
            J_board[:3, :3] = _left_jacobian(xk[:3])
            d_ext, d_brd = _range_jacobian(T, Tcs[k], pts[k])
            blocks = ((starts[k], d_px, col_k), (starts[k] + n_px[k], d_ext @ J_ext / sigma_m, np.arange(6)),
                      (starts[k] + n_px[k], d_brd @ J_board / sigma_m, col_k))
            if len(edg[k].side):  # d/d(extrinsic) and d/d(this view's board pose), by finite differences
                e0, cols_e = edge_rows(k, x), np.concatenate([np.arange(6), col_k])
                steps = np.zeros((len(cols_e), len(x)))
                steps[np.arange(len(cols_e)), cols_e] = h
                d_edge = np.stack([(edge_rows(k, x + dx) - e0) / h for dx in steps], axis=1)
                blocks += ((starts[k] + n_px[k] + len(pts[k]), d_edge, cols_e),)
            for r_start, block, c in blocks:
                rr, cc = np.meshgrid(r_start + np.arange(len(block)), c, indexing="ij")
                rows.append(rr.ravel())
                cols.append(cc.ravel())
                vals.append(block.ravel())
        return csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(int(starts[-1]), 6 + 6 * K))

    sol = least_squares(fun, x0, jac=jac, method="trf", x_scale="jac")
    return sol.x, sol.jac

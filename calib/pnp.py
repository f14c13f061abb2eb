"""LiDAR-camera extrinsic `T_camera_lidar` from 2D-3D pairs by PnP, with its uncertainty.

Pairs come from `pairs.csv` (pixel u, v and the LiDAR point x, y, z, e.g. picked in CloudCompare and an image
viewer) or from board views (`calib.board_planes`: image corners against the corners of the board rectangle
found in the LiDAR). The solve: RANSAC PnP (SQPnP, EPnP as fallback) for a start, then robust
Levenberg-Marquardt. Residuals are weighted by their robust sigma, so the covariance from the Jacobian is in
physical units; it is reported as 1-sigma rotation (degrees, RMS over the three axes) and translation (metres).
The result types here are shared with the board-plane refinement.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from limrsf.camera import CameraModel
from limrsf.config import ExtrinsicsConfig
from limrsf.errors import CalibrationError, InputError
from limrsf.fileio import atomic_path, csv_errors
from limrsf.transforms import apply, make_transform


@dataclass(frozen=True)
class Pairs:
    """2D-3D correspondences: pixels (N, 2), LiDAR points (N, 3) in metres, and a view index (N,)."""

    uv: np.ndarray
    xyz: np.ndarray
    view: np.ndarray

    def __len__(self) -> int:
        return len(self.uv)


# ---- results ----------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Uncertainty:
    """How well the data fix T_camera_lidar: the covariance from the Jacobian and its 1-sigma summaries."""

    covariance: np.ndarray  # (6, 6): rotation vector (rad) then translation (m), of T_camera_lidar

    @property
    def sigma_rotation_deg(self) -> float:
        """Rotation 1-sigma, degrees, RMS over the three axes."""
        return float(np.degrees(np.sqrt(np.trace(self.covariance[:3, :3]))))

    @property
    def sigma_translation_m(self) -> float:
        """Translation 1-sigma, metres, RMS over the three axes."""
        return float(np.sqrt(np.trace(self.covariance[3:, 3:])))


@dataclass(frozen=True)
class ImageFit:
    """The fit in the image: RMS reprojection error of the inlier pixels, over all and per view, and the counts
    of the PnP pairs (for board views: the rectangle corners that started the refinement)."""

    rms_px: float
    per_view_rms_px: list[float]
    n_correspondences: int
    n_inliers: int


@dataclass(frozen=True)
class PlaneFit:
    """The fit in the LiDAR (board-plane refinement only): RMS range residual of the board returns used, metres."""

    rms_m: float
    n_points: int


@dataclass(frozen=True)
class ExtrinsicResult:
    """T_camera_lidar, how it was found (`method`), its fit in the image and the LiDAR, and its uncertainty."""

    T_camera_lidar: np.ndarray
    method: str  # "pnp", "pnp-board-corners" or "joint-board-planes"
    image: ImageFit
    uncertainty: Uncertainty
    planes: PlaneFit | None = None
    T_initial: np.ndarray | None = None  # the PnP start, before the joint refinement
    rejected_views: list[int] = field(default_factory=list)  # board views left out as disagreeing with the rest
    n_edges: int = 0  # board-edge crossings in the joint solve (calib.board_edges), inliers

    def report(self) -> dict:
        """The flat keys of `calib extrinsics --json` (design.md)."""
        t = self.T_camera_lidar[:3, 3]
        return {
            "rms_px": self.image.rms_px, "T_camera_lidar": self.T_camera_lidar.tolist(),
            "translation_m": t.tolist(),
            "quaternion_xyzw": Rotation.from_matrix(self.T_camera_lidar[:3, :3]).as_quat().tolist(),
            "sigma_rotation_deg": self.uncertainty.sigma_rotation_deg,
            "sigma_translation_m": self.uncertainty.sigma_translation_m,
            "n_correspondences": self.image.n_correspondences, "n_inliers": self.image.n_inliers,
            "method": self.method, "per_view_rms_px": self.image.per_view_rms_px,
            "plane_rms_m": None if self.planes is None else self.planes.rms_m,
            "n_plane_points": 0 if self.planes is None else self.planes.n_points,
            "n_edge_crossings": self.n_edges,
            "rejected_views": self.rejected_views,
        }


# ---- pairs.csv ------------------------------------------------------------------------------------------------


def read_pairs(path: str | Path) -> Pairs:
    """Read `pairs.csv` (header `u,v,x,y,z`, optional `view`); malformed rows raise InputError with the line."""
    p = Path(path)
    if not p.is_file():
        raise InputError("no such correspondences file", p)
    with open(p, newline="", encoding="utf-8") as fh, csv_errors(p):
        reader = csv.DictReader(fh)
        cols = [c.strip() for c in (reader.fieldnames or [])]
        missing = [c for c in ("u", "v", "x", "y", "z") if c not in cols]
        if missing:
            raise InputError(f"pairs.csv lacks columns {', '.join(missing)} (header must be u,v,x,y,z[,view])", p)
        rows = []
        for n, row in enumerate(reader, start=2):
            row = {k.strip(): v for k, v in row.items() if k is not None}
            try:
                rows.append([float(row[c]) for c in ("u", "v", "x", "y", "z")] + [float(row.get("view") or 0)])
            except (TypeError, ValueError):
                raise InputError(f"line {n}: not numbers", p) from None
    a = np.asarray(rows, dtype=float).reshape(-1, 6)
    if not np.all(np.isfinite(a)):
        raise InputError("pairs.csv holds NaN or infinite values", p)
    return Pairs(a[:, :2], a[:, 2:5], a[:, 5].astype(int))


def write_pairs(path: str | Path, pairs: Pairs) -> None:
    """Write `pairs.csv` (u, v in pixels, x, y, z in metres, view) atomically."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["u", "v", "x", "y", "z", "view"])
        for (u, v), (x, y, z), k in zip(pairs.uv, pairs.xyz, pairs.view):
            w.writerow([f"{u:.4f}", f"{v:.4f}", f"{x:.6f}", f"{y:.6f}", f"{z:.6f}", int(k)])


# ---- parameters, residuals, noise ------------------------------------------------------------------------------


def compose(T0: np.ndarray, x: np.ndarray) -> np.ndarray:
    """T0 perturbed by x = (rotation vector, translation): R = exp(w) R0, t = t0 + v."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(x[:3]).as_matrix() @ T0[:3, :3]
    T[:3, 3] = T0[:3, 3] + x[3:6]
    return T


def reprojection(cam: CameraModel, T: np.ndarray, xyz: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(N, 2) pixel residuals of points `xyz` mapped by T into the camera against the pixels `uv`."""
    proj, front = cam.project(apply(T, xyz))
    r = proj - uv
    r[~front] = 1e3  # a point behind the camera is as wrong as can be
    return r


def robust_sigma(r: np.ndarray) -> float:
    """1.4826 x median absolute deviation: the sigma that outliers do not inflate (0 for no residuals)."""
    return float(1.4826 * np.median(np.abs(r - np.median(r)))) if len(r) else 0.0


def covariance(J, s2: float) -> np.ndarray:
    """s2 (J^T J)^-1 for a dense or sparse Jacobian J."""
    JtJ = J.T @ J
    JtJ = JtJ.toarray() if hasattr(JtJ, "toarray") else np.asarray(JtJ)
    try:
        return s2 * np.linalg.inv(JtJ)
    except np.linalg.LinAlgError as exc:
        raise CalibrationError("the problem is degenerate: the correspondences do not fix all six degrees of "
                               "freedom") from exc


def check_conditioning(u: Uncertainty, cfg: ExtrinsicsConfig) -> None:
    """CalibrationError when the data leave the pose more uncertain than `cfg.max_sigma_*` allow."""
    srot, st = u.sigma_rotation_deg, u.sigma_translation_m
    if not np.all(np.isfinite(u.covariance)) or srot > cfg.max_sigma_rotation_deg or st > cfg.max_sigma_translation_m:
        raise CalibrationError(
            f"ill-conditioned: the data leave the pose uncertain by {srot:.2f} deg / {st:.3f} m (1 sigma); "
            "use more, better spread correspondences (points at several depths, boards tilted several ways)"
        )


def rms_px(r: np.ndarray) -> float:
    """RMS length of (N, 2) pixel residuals."""
    return float(np.sqrt(np.mean(np.sum(r**2, axis=1))))


# ---- RANSAC PnP -------------------------------------------------------------------------------------------------


def _check_pairs(pairs: Pairs, cfg: ExtrinsicsConfig) -> None:
    if len(pairs) < 4:
        raise CalibrationError(f"PnP needs at least 4 correspondences, got {len(pairs)}")
    c = pairs.xyz - pairs.xyz.mean(axis=0)
    s = np.linalg.svd(c, compute_uv=False)
    if s[0] < 1e-9 or s[1] / s[0] < cfg.min_spread_ratio:
        raise CalibrationError("the 3D points are (nearly) collinear: a line does not fix the rotation about it; "
                               "spread the points over the scene")
    su = np.linalg.svd(pairs.uv - pairs.uv.mean(axis=0), compute_uv=False)
    if su[1] < cfg.min_image_spread_px:
        raise CalibrationError("the pixels are (nearly) collinear or bunched together in the image; spread them out")


def _ransac_pnp(cam: CameraModel, pairs: Pairs, cfg: ExtrinsicsConfig) -> tuple[np.ndarray, np.ndarray]:
    """(T_camera_lidar, inlier mask) from RANSAC PnP: SQPnP first, EPnP if SQPnP finds nothing."""
    obj = pairs.xyz.astype(np.float64).reshape(-1, 1, 3)
    img = pairs.uv.astype(np.float64).reshape(-1, 1, 2)
    dist = cam.D if cam.distortion_model != "equidistant" else None
    if cam.distortion_model == "equidistant":
        img = cv2.fisheye.undistortPoints(img, cam.K, cam.D, P=cam.K)
        dist = np.zeros(5)
    best = None
    for flag in (cv2.SOLVEPNP_SQPNP, cv2.SOLVEPNP_EPNP):
        ok, rvec, tvec, inl = cv2.solvePnPRansac(
            obj, img, cam.K, dist, flags=flag, reprojectionError=cfg.ransac_threshold_px,
            confidence=cfg.ransac_confidence, iterationsCount=cfg.ransac_iterations,
        )
        if ok and inl is not None and len(inl) >= 4:
            best = (rvec, tvec, inl.ravel())
            break
    if best is None:
        if _dlt_front_fraction(cam, pairs) < 0.5:
            raise CalibrationError("the points lie behind the camera for every pose that fits the pixels: the pairs "
                                   "are inconsistent (mirrored, or pixel and point columns swapped)")
        raise CalibrationError("PnP found no consistent pose: check that the pixels and points really correspond")
    rvec, tvec, inl = best
    mask = np.zeros(len(pairs), bool)
    mask[inl] = True
    return make_transform(cv2.Rodrigues(rvec)[0], tvec.ravel()), mask


def _dlt_front_fraction(cam: CameraModel, pairs: Pairs) -> float:
    """Share of points in front of the camera for the linear (DLT) projection that fits the pairs best.

    DLT ignores which side of the camera points are on (P and -P project alike); fixing the sign so that the
    3x3 part is a rotation (det > 0) recovers it. Needs 6 pairs not all on one plane; 1.0 when it cannot tell.
    """
    if len(pairs) < 6:
        return 1.0
    xy = cam.undistort_points(pairs.uv)
    X = np.column_stack([pairs.xyz, np.ones(len(pairs))])
    A = np.zeros((2 * len(pairs), 12))
    A[0::2, 0:4], A[0::2, 8:12] = X, -xy[:, :1] * X
    A[1::2, 4:8], A[1::2, 8:12] = X, -xy[:, 1:2] * X
    s, vt = np.linalg.svd(A)[1:]
    if s[-2] < 1e-9 * s[0]:  # a one-parameter family: coplanar points, no answer
        return 1.0
    P = vt[-1].reshape(3, 4)
    if np.linalg.det(P[:, :3]) < 0:
        P = -P
    return float(np.mean(X @ P[2] > 0))


def _check_in_front(T: np.ndarray, xyz: np.ndarray) -> None:
    z = apply(T, xyz)[:, 2]
    if np.mean(z > 0) < 0.5:
        raise CalibrationError("the solution puts the points behind the camera: the pairs are inconsistent "
                               "(mirrored, or pixel and point columns swapped)")


# ---- the solve --------------------------------------------------------------------------------------------------


def solve_pairs(cam: CameraModel, pairs: Pairs, cfg: ExtrinsicsConfig = ExtrinsicsConfig()) -> ExtrinsicResult:
    """T_camera_lidar from 2D-3D pairs: RANSAC PnP, then robust Levenberg-Marquardt, covariance from the Jacobian."""
    _check_pairs(pairs, cfg)
    T0, inl = _ransac_pnp(cam, pairs, cfg)
    _check_in_front(T0, pairs.xyz[inl])
    xyz, uv = pairs.xyz[inl], pairs.uv[inl]
    scale = max(robust_sigma(reprojection(cam, T0, xyz, uv).ravel()), cfg.min_sigma_px)

    def fun(x):
        return (reprojection(cam, compose(T0, x), xyz, uv) / scale).ravel()

    sol = least_squares(fun, np.zeros(6), loss=cfg.robust_loss, f_scale=cfg.robust_scale, method="trf", x_scale="jac")
    T = compose(T0, sol.x)
    res = reprojection(cam, T, xyz, uv)
    # Re-check the outliers against the refined pose, then the covariance on the inliers only.
    all_res = np.linalg.norm(reprojection(cam, T, pairs.xyz, pairs.uv), axis=1)
    sigma = max(robust_sigma(res.ravel()), cfg.min_sigma_px)
    inl = all_res < max(cfg.ransac_threshold_px, cfg.outlier_sigmas * sigma * np.sqrt(2))
    J = sol.jac * scale  # jacobian of pixel residuals
    n_obs = 2 * int(inl.sum())
    dof = max(n_obs - 6, 1)
    s2 = float(np.sum(reprojection(cam, T, pairs.xyz[inl], pairs.uv[inl]) ** 2) / dof)
    u = Uncertainty(covariance(J, s2))
    check_conditioning(u, cfg)
    fit = ImageFit(rms_px(res), _per_view(cam, T, pairs, inl), len(pairs), int(inl.sum()))
    return ExtrinsicResult(T, "pnp", fit, u, T_initial=T0)


def _per_view(cam: CameraModel, T: np.ndarray, pairs: Pairs, inl: np.ndarray) -> list[float]:
    out = []
    for k in np.unique(pairs.view):
        m = (pairs.view == k) & inl
        if m.any():
            out.append(rms_px(reprojection(cam, T, pairs.xyz[m], pairs.uv[m])))
    return out

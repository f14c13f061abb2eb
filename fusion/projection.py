"""Projection of points into the camera, an occlusion z-buffer for sparse LiDAR points, and bilinear sampling.

Camera frame: OpenCV (x right, y down, z forward), pixel centres at integer coordinates (design.md).

Occlusion. A LiDAR point may be seen by the LiDAR yet hidden from the camera a few centimetres away by a nearer
surface. A z-buffer of the points themselves does not see that surface between its samples: the OS0-32's beams
are about 2.9 degrees apart (some 50 px of a 1440 px wide, 70 degree image) and its columns 0.35 degrees (6 px),
so background points leak through the gaps. Each point therefore occludes its LiDAR footprint: the z-buffer
(at `cell_px` reduced resolution) takes the nearest depth per cell, then a min-filter (an erosion) of the size
of one beam x column spacing in the image spreads every depth over its footprint. A point is visible if its
depth is within a tolerance of the nearest depth around it. The footprint makes foreground objects about half a
beam spacing fatter in the z-buffer: background points just beyond an edge stay uncoloured rather than take the
foreground's colour (the true edge lies somewhere in the gap between beams).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from limrsf.camera import CameraModel

BORDER_SAMPLES = 64  # points along each image edge to find the field of view in normalised coordinates
FOV_MARGIN = 0.02  # relative margin on that field of view for the cheap cull before distortion


@dataclass(frozen=True)
class Footprint:
    """z-buffer geometry: cell size in pixels, buffer size in cells, and the min-filter kernel in cells."""

    cell_px: int
    width_cells: int
    height_cells: int
    kernel_w: int
    kernel_h: int


def footprint(cam: CameraModel, column_spacing_rad: float, beam_spacing_rad: float, cell_px: int,
              columns: float = 2.0, beams: float = 1.2) -> Footprint:
    """Kernel covering a LiDAR sample's footprint in the image: `columns` x `beams` angular spacings, in cells.

    A kernel of k cells centred on a point reaches (k - 1) / 2 cells each way, so a splat of s pixels needs
    k >= ceil(s / cell) + 1 (odd, to stay centred). With one spacing (1.0), neighbours' splats just meet and a
    surface has no gaps; horizontally the default 2.0 also reaches one column past an object's last return,
    where its true edge may lie. Vertically 1.6 stays short of the next beam's returns, so a slanted surface
    (a floor far ahead) does not hide its own next row.
    """
    c = max(int(cell_px), 1)

    def size(spacing_px: float) -> int:
        if spacing_px <= 0:
            return 1
        k = int(np.ceil(spacing_px / c)) + 1
        return k + 1 - k % 2

    return Footprint(c, -(-cam.width // c), -(-cam.height // c), size(columns * cam.fx * column_spacing_rad),
                     size(beams * cam.fy * beam_spacing_rad))


class ImageProjector:
    """Projects camera-frame points through the full distortion model and keeps those inside the image.

    Before distorting, points outside the field of view (in normalised coordinates, with a small margin) are
    culled. That is also what keeps far-off-axis points out: polynomial distortion folds back beyond the lens's
    field of view and would map some of them into the image.
    """

    def __init__(self, cam: CameraModel, min_depth_m: float = 0.1, border_px: float = 0.0) -> None:
        self.cam = cam
        self.min_depth = float(min_depth_m)
        self.border = float(border_px)
        t = np.linspace(0.0, 1.0, BORDER_SAMPLES)
        w, h = cam.width - 1.0, cam.height - 1.0
        edge = np.concatenate([
            np.stack([t * w, np.zeros_like(t)], 1), np.stack([t * w, np.full_like(t, h)], 1),
            np.stack([np.zeros_like(t), t * h], 1), np.stack([np.full_like(t, w), t * h], 1),
        ])
        xy = cam.undistort_points(edge)
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        pad = FOV_MARGIN * (hi - lo)
        self.xy_min, self.xy_max = lo - pad, hi + pad

    @property
    def hfov_deg(self) -> float:
        """Horizontal field of view (from the image edges, distortion included)."""
        return float(np.degrees(np.arctan(self.xy_max[0]) - np.arctan(self.xy_min[0])))

    def project(self, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(index, uv, depth): indices of the (N, 3) points that land in the image, their pixels (M, 2), their z."""
        p = np.asarray(points_cam)
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x, y = p[:, 0] / z, p[:, 1] / z
        keep = (z > self.min_depth) & (x > self.xy_min[0]) & (x < self.xy_max[0]) & (y > self.xy_min[1]) & (y < self.xy_max[1])
        idx = np.flatnonzero(keep)
        uv, _ = self.cam.project(p[idx].astype(np.float64, copy=False))
        b = self.border
        inside = (uv[:, 0] >= b) & (uv[:, 0] <= self.cam.width - 1 - b) & (uv[:, 1] >= b) & (uv[:, 1] <= self.cam.height - 1 - b)
        return idx[inside], uv[inside], z[idx[inside]]


def zbuffer_visible(uv: np.ndarray, depth: np.ndarray, fp: Footprint, tol_m: float, tol_ratio: float,
                    splat: bool = True) -> np.ndarray:
    """(M,) bool: points that are the nearest surface along their pixel ray, within the depth tolerance.

    `splat` spreads each point over its footprint (the min-filter); without it only points sharing a cell
    occlude each other (the naive z-buffer, which sparse points leak through).
    """
    if len(depth) == 0:
        return np.zeros(0, bool)
    c = fp.cell_px
    col = np.minimum((uv[:, 0] + 0.5).astype(np.int32) // c, fp.width_cells - 1)
    row = np.minimum((uv[:, 1] + 0.5).astype(np.int32) // c, fp.height_cells - 1)
    cell = row * fp.width_cells + col
    d = depth.astype(np.float32, copy=False)
    buf = np.full(fp.width_cells * fp.height_cells, np.inf, np.float32)
    np.minimum.at(buf, cell, d)
    if splat and (fp.kernel_w > 1 or fp.kernel_h > 1):
        kernel = np.ones((fp.kernel_h, fp.kernel_w), np.uint8)
        buf = cv2.erode(buf.reshape(fp.height_cells, fp.width_cells), kernel).ravel()
    return d <= buf[cell] * np.float32(1.0 + tol_ratio) + np.float32(tol_m)


def sample_bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(M, 3) float32 colours of an (H, W, 3) image at sub-pixel positions (pixel centres at integers).

    Positions must lie in [0, W - 1] x [0, H - 1] (as `ImageProjector.project` returns them).
    """
    H, W = image.shape[:2]
    u = uv[:, 0].astype(np.float32)
    v = uv[:, 1].astype(np.float32)
    u0 = np.clip(np.floor(u).astype(np.int32), 0, W - 2)
    v0 = np.clip(np.floor(v).astype(np.int32), 0, H - 2)
    fu = (u - u0)[:, None]
    fv = (v - v0)[:, None]
    flat = image.reshape(-1, image.shape[2])
    i00 = v0 * W + u0
    c00, c01 = flat[i00].astype(np.float32), flat[i00 + 1].astype(np.float32)
    c10, c11 = flat[i00 + W].astype(np.float32), flat[i00 + W + 1].astype(np.float32)
    top = c00 + (c01 - c00) * fu
    bottom = c10 + (c11 - c10) * fu
    return top + (bottom - top) * fv

"""Exact-viewpoint rendering of a mesh (issue 11, item 5): what a camera with given intrinsics and distortion sees
of the mesh from a pose, on the CPU, headless.

One projection code path: the pixel rays are the simulator's (`limrsf.datasets.camera_sim.camera_rays`, the
CameraModel's own inverse of its distortion, fisheye included) and they are cast into the mesh by the simulator's
`render_albedo` (Open3D RaycastingScene), the mesh standing in for the simulator's textured scene: its "albedo"
at a hit is the vertex colours interpolated barycentrically. So a render of the simulator's own scene mesh at a
simulated camera pose lines up with the simulated photo pixel for pixel.

Optional: the blind vertices red (`highlight`, the mesh stage's `highlight_colors`), and transparency (`alpha`,
`blind_alpha`: the mesh stage's `paper_look` opacities, per face the mean of its corners'), composited over a background image (the photo, for the
mixed-reality look) or black. Pixels that see no mesh are the background and False in the returned mask.

Frames: mesh vertices in the map frame (metres); `T_map_camera` the camera's pose in it (OpenCV camera axes:
x right, y down, z forward).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from limrsf.camera import CameraModel
from limrsf.errors import EvalError
from limrsf.mesh.types import Mesh


class VertexColourScene:
    """A mesh as the simulator's Scene for `render_albedo`: `albedo(face_ids, points)` is the (N, 3) vertex colour
    (0-1) interpolated at the points by their barycentric coordinates in the faces."""

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray, colors01: np.ndarray) -> None:
        self.triangles = np.asarray(triangles, np.int64)
        self.colors = np.asarray(colors01, np.float32)
        self.corner_a, self.to_vw = barycentric_frames(np.asarray(vertices, np.float64), self.triangles)

    def albedo(self, face_ids: np.ndarray, points: np.ndarray) -> np.ndarray:
        w = barycentric(self.corner_a, self.to_vw, face_ids, points)
        c = self.colors[self.triangles[face_ids]]  # (N, 3 corners, channels)
        return np.einsum("nk,nkc->nc", w, c)


def barycentric_frames(vertices: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per face, its first corner a (F, 3) and the (F, 2, 3) map from p - a to the barycentric (v, w) of corners
    b and c: the least-squares solution of p - a = v (b - a) + w (c - a), computed once per face (float32: a
    colour weight needs no more)."""
    a, b, c = (vertices[tri[:, k]] for k in range(3))
    e = np.stack([b - a, c - a], axis=1)  # (F, 2, 3)
    gram = np.einsum("fik,fjk->fij", e, e)
    det = gram[:, 0, 0] * gram[:, 1, 1] - gram[:, 0, 1] ** 2
    ok = np.abs(det) > 1e-30  # degenerate faces: all weight on the first corner
    inv = np.zeros_like(gram)
    inv[ok] = np.linalg.inv(gram[ok])
    return a.astype(np.float32), np.einsum("fij,fjk->fik", inv, e).astype(np.float32)


def barycentric(corner_a: np.ndarray, to_vw: np.ndarray, face_ids: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(N, 3) float32 barycentric weights of points p (N, 3) in faces `face_ids`, clipped to the triangle (a hit
    on an edge may fall a float hair outside)."""
    q = np.asarray(p, np.float32) - corner_a[face_ids]
    vw = np.einsum("nij,nj->ni", to_vw[face_ids], q)
    out = np.empty((len(q), 3), np.float32)
    out[:, 1:] = np.clip(vw, 0.0, 1.0)
    out[:, 0] = np.maximum(1.0 - out[:, 1] - out[:, 2], 0.0)
    return out / np.maximum(out.sum(axis=1, keepdims=True), 1e-12)


@dataclass(frozen=True)
class Rendered:
    """A rendered view: (H, W, 3) uint8 RGB, (H, W) bool mask of pixels that see the mesh, (H, W) face ids (-1)."""

    image: np.ndarray
    mask: np.ndarray
    face: np.ndarray


def view_colors(mesh: Mesh, highlight: bool, alpha: float, blind_alpha: float) -> np.ndarray:
    """(V, 4) float 0-1 RGBA of the mesh as rendered: its colours (grey without), blind vertices red when
    `highlight`, opacity `alpha` (blind vertices `blind_alpha` when highlighted)."""
    from limrsf.mesh.glb import highlight_colors, paper_look

    blind = mesh.properties.get("blind") if highlight else None
    if highlight and blind is None:
        raise EvalError("highlight asked for, but the mesh has no 'blind' vertex property")
    rgb = (highlight_colors(mesh, np.asarray(blind, bool)) if highlight else
           mesh.colors if mesh.colors is not None else np.full((mesh.n_vertices, 3), 128, np.uint8))
    rgba = paper_look(rgb, None if blind is None else np.asarray(blind, bool), alpha, blind_alpha)
    return rgba.astype(np.float32) / 255.0


def render_mesh(mesh: Mesh, cam: CameraModel, T_map_camera: np.ndarray, highlight: bool = False,
                alpha: float = 1.0, blind_alpha: float = 1.0, background: np.ndarray | None = None,
                pixel_rays: np.ndarray | None = None) -> Rendered:
    """Render `mesh` as `cam` sees it from `T_map_camera` (4x4); `pixel_rays` (H, W, 3), the camera's rays
    (`camera_rays(cam, PIXEL_RAY_GRID_STEP)`, as the simulator's), when already computed for several views."""
    from limrsf.datasets.camera_sim import camera_rays, render_albedo
    from limrsf.datasets.sim_room import PIXEL_RAY_GRID_STEP
    from limrsf.eval.map_accuracy import raycasting_scene

    if mesh.n_triangles == 0:
        raise EvalError("the mesh has no triangles to render")
    if not (0.0 <= alpha <= 1.0 and 0.0 <= blind_alpha <= 1.0):
        raise EvalError(f"opacities must lie in [0, 1], not alpha {alpha:g} and blind alpha {blind_alpha:g}")
    rays = camera_rays(cam, step=PIXEL_RAY_GRID_STEP) if pixel_rays is None else pixel_rays
    if rays.shape[:2] != (cam.height, cam.width):
        raise EvalError(f"pixel rays of {rays.shape[1]} x {rays.shape[0]} for a {cam.width} x {cam.height} camera")
    rgba = view_colors(mesh, highlight, alpha, blind_alpha)
    scene = VertexColourScene(mesh.vertices, mesh.triangles, rgba[:, :3])
    rc = raycasting_scene(mesh.vertices, mesh.triangles)
    col, face = render_albedo(scene, rc, rays, np.asarray(T_map_camera, np.float64))
    mask = face >= 0
    # Opacity per face (the mean of its corners'): the look has two opacities, so faces between them blend.
    face_alpha = rgba[mesh.triangles, 3].mean(axis=1)
    bg = (np.zeros((cam.height, cam.width, 3), np.float32) if background is None
          else np.asarray(background, np.float32) / 255.0)
    if bg.shape != (cam.height, cam.width, 3):
        raise EvalError(f"the background is {bg.shape[1]} x {bg.shape[0]}, the camera {cam.width} x {cam.height}")
    a = np.where(mask, face_alpha[np.maximum(face, 0)], 0.0)[..., None]
    out = col * a + bg * (1.0 - a)
    return Rendered(np.clip(np.rint(out * 255.0), 0, 255).astype(np.uint8), mask, face)


def parse_pose(text: str) -> np.ndarray:
    """4x4 T_map_camera from "x y z qx qy qz qw" (metres; a unit quaternion, x y z w, as TUM)."""
    from limrsf.transforms import from_quaternion

    try:
        v = np.array([float(t) for t in text.replace(",", " ").split()], np.float64)
    except ValueError as exc:
        raise EvalError(f"pose {text!r}: expected seven numbers \"x y z qx qy qz qw\"") from exc
    if len(v) != 7 or not np.isfinite(v).all():
        raise EvalError(f"pose {text!r}: expected seven finite numbers \"x y z qx qy qz qw\"")
    n = float(np.linalg.norm(v[3:]))
    if abs(n - 1.0) > 1e-3:
        raise EvalError(f"pose {text!r}: the quaternion has norm {n:.4f}, not 1")
    return from_quaternion(v[:3], v[3:] / n)


def session_camera_pose(session: str | Path, index: int, trajectory: str | Path | None = None,
                        extrinsics: str | Path | None = None) -> np.ndarray:
    """T_map_camera of camera frame `index` of a session at its mid-exposure: the LiDAR trajectory (default the
    synthetic truth gt/trajectory.tum) composed with the inverse of T_camera_lidar (default gt/extrinsics.yaml)."""
    from limrsf.rig import read_extrinsics_yaml
    from limrsf.session import open_session
    from limrsf.trajectory import read_tum
    from limrsf.transforms import invert

    s = open_session(session)
    records = s.camera_records()
    if not 0 <= index < len(records):
        raise EvalError(f"no camera frame {index}: the session has {len(records)}", s.root)
    gt = s.root / "gt"
    traj = read_tum(trajectory or gt / "trajectory.tum")
    T_camera_lidar = read_extrinsics_yaml(extrinsics or gt / "extrinsics.yaml")
    stamp = records[index].mid_exposure_ns
    if not traj.covers(np.array([stamp]))[0]:
        raise EvalError(f"camera frame {index} (mid-exposure {stamp} ns) lies outside the trajectory", s.root)
    return traj.interpolate(np.array([stamp]))[0] @ invert(T_camera_lidar)


@dataclass
class RenderResult:
    """`limrsf eval render`: what was rendered and where it went."""

    mesh: Path
    out: Path
    size: tuple[int, int]
    mesh_pixels: int
    seconds: float

    def summary_lines(self) -> list[str]:
        w, h = self.size
        return [f"{self.out}: {self.mesh} rendered at {w} x {h}, the mesh in {self.mesh_pixels:,} pixels "
                f"({100 * self.mesh_pixels / (w * h):.1f} %), {self.seconds:.2f} s"]


def run_render(mesh: str | Path, camera: str | Path, pose: str, out: str | Path, highlight: bool = False,
               alpha: float = 1.0, blind_alpha: float = 1.0, mask_out: str | Path | None = None,
               cfg=None) -> RenderResult:
    """Render the mesh PLY `mesh` with the camera of `camera` (camera.yaml) from `pose` ("x y z qx qy qz qw",
    T_map_camera) to the PNG `out`; `mask_out`, a PNG of the pixels that see the mesh (255), for `eval images
    --mask`. Writes the provenance beside `out`."""
    import time

    from limrsf.camera import read_camera_yaml
    from limrsf.config import Config
    from limrsf.errors import LimrsfError
    from limrsf.mesh.io import read_mesh_ply
    from limrsf.provenance import write_provenance
    from limrsf.session import write_image

    t0 = time.monotonic()
    T = parse_pose(pose)
    cam = read_camera_yaml(camera)
    try:
        m = read_mesh_ply(mesh)
    except LimrsfError as exc:
        raise EvalError(exc.message, exc.path) from exc
    if not np.isfinite(m.vertices).all():
        raise EvalError("the mesh has NaN or infinite vertex coordinates", mesh)
    r = render_mesh(m, cam, T, highlight, alpha, blind_alpha)
    write_image(out, r.image)
    if mask_out:
        write_image(mask_out, np.repeat((r.mask * 255).astype(np.uint8)[..., None], 3, axis=2))
    write_provenance(out, cfg or Config(), [mesh, camera], stage="eval render",
                     parameters={"pose": pose, "highlight": highlight, "alpha": alpha, "blind_alpha": blind_alpha},
                     outputs=[mask_out] if mask_out else [])
    return RenderResult(Path(mesh), Path(out), (cam.width, cam.height), int(r.mask.sum()), time.monotonic() - t0)

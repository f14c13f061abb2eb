"""Exact-viewpoint rendering (limrsf.eval.render): geometry against the camera model's own projection, colours
interpolated in the faces, highlight and transparency, and the simulator's scene rendered at a simulated camera
pose against the simulated photo."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import binary_erosion

from limrsf.camera import CameraModel, read_camera_yaml
from limrsf.datasets.camera_sim import camera_rays
from limrsf.datasets.sim_room import PIXEL_RAY_GRID_STEP
from limrsf.errors import EvalError
from limrsf.eval.images import compare_images
from limrsf.eval.render import parse_pose, render_mesh, session_camera_pose
from limrsf.mesh.io import read_mesh_ply
from limrsf.mesh.types import Mesh
from limrsf.session import read_image
from limrsf.transforms import euler_deg, make_transform, to_quaternion

CAM = CameraModel(320, 240, 250.0, 252.0, 161.5, 118.25, "plumb_bob", (-0.25, 0.08, 0.001, -0.0005, 0.0))


def quad(x0: float, x1: float, y0: float, y1: float, z: float, colors: np.ndarray | None = None,
         blind: np.ndarray | None = None) -> Mesh:
    """A rectangle facing the camera at depth z (camera frame = map frame here)."""
    v = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], float)
    props = {} if blind is None else {"blind": blind}
    return Mesh(v, np.array([[0, 1, 2], [0, 2, 3]]), colors, props)


def test_silhouette_is_where_the_camera_model_projects_it():
    # An off-centre rectangle near the image corner, where the distortion moves pixels most.
    m = quad(-1.1, -0.4, -0.8, -0.3, 2.0, np.full((4, 3), 200, np.uint8))
    r = render_mesh(m, CAM, np.eye(4))
    # Dense samples of the rectangle projected by CameraModel.project: the rendered mask must cover exactly the
    # pixels whose centres they land on (up to the one-pixel rim the sampling blurs).
    s = np.linspace(0, 1, 400)
    gx, gy = np.meshgrid(-1.1 + 0.7 * s, -0.8 + 0.5 * s)
    uv, ok = CAM.project(np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, 2.0)], axis=1))
    px = np.rint(uv[ok]).astype(int)
    inside = np.zeros_like(r.mask)
    inside[px[:, 1], px[:, 0]] = True
    core = binary_erosion(inside, iterations=1)
    assert r.mask[core].all()  # every pixel well inside the projection sees the mesh
    assert not r.mask[binary_erosion(~inside, iterations=1)].any()  # nor any pixel well outside it
    assert abs(int(r.mask.sum()) - int(inside.sum())) <= 0.05 * inside.sum()
    ys, xs = np.nonzero(r.mask)
    ys2, xs2 = np.nonzero(inside)
    assert abs(xs.min() - xs2.min()) <= 1 and abs(xs.max() - xs2.max()) <= 1
    assert abs(ys.min() - ys2.min()) <= 1 and abs(ys.max() - ys2.max()) <= 1


def test_colours_are_interpolated_in_the_faces_and_misses_are_background():
    # Red 0 at x = -1, 250 at x = +1: a pixel's red is linear in the x it sees.
    cols = np.array([[0, 50, 0], [250, 50, 0], [250, 50, 0], [0, 50, 0]], np.uint8)
    m = quad(-1.0, 1.0, -0.5, 0.5, 2.0, cols)
    bg = np.full((CAM.height, CAM.width, 3), 7, np.uint8)
    r = render_mesh(m, CAM, np.eye(4), background=bg)
    v, u = np.nonzero(r.mask)
    rays = CAM.pixel_rays()
    x_seen = 2.0 * rays[v, u, 0] / rays[v, u, 2]
    assert np.abs(r.image[v, u, 0] - (x_seen + 1.0) * 125.0).max() <= 1.0
    assert (r.image[v, u, 1] == 50).all()
    assert (r.image[~r.mask] == 7).all()
    assert (r.face[~r.mask] == -1).all() and set(np.unique(r.face[r.mask])) == {0, 1}


def test_highlight_and_transparency_over_a_background():
    m = quad(-1.0, 1.0, -0.5, 0.5, 2.0, np.full((4, 3), 100, np.uint8), blind=np.array([1, 1, 1, 1], np.uint8))
    bg = np.full((CAM.height, CAM.width, 3), 200, np.uint8)
    r = render_mesh(m, CAM, np.eye(4), highlight=True, alpha=0.7, blind_alpha=0.5, background=bg)
    px = r.image[r.mask]
    # Blind red (255, 0, 0) at opacity 0.5 (paper_look rounds it to 128/255) over grey 200.
    a = 128 / 255
    assert np.abs(px - np.array([255 * a + 200 * (1 - a), 200 * (1 - a), 200 * (1 - a)])).max() <= 1
    r = render_mesh(m, CAM, np.eye(4), alpha=0.7, background=bg)  # no highlight: its colour at 0.7
    a = round(0.7 * 255) / 255
    assert np.abs(r.image[r.mask].astype(float) - (100 * a + 200 * (1 - a))).max() <= 1
    with pytest.raises(EvalError, match="no 'blind' vertex property"):
        render_mesh(quad(-1, 1, -1, 1, 2), CAM, np.eye(4), highlight=True)


def test_pose_text():
    T = make_transform(euler_deg(10, -20, 30), np.array([1.0, 2.0, 3.0]))
    t, q = to_quaternion(T)
    assert np.allclose(parse_pose(" ".join(f"{x:.12f}" for x in (*t, *q))), T, atol=1e-9)
    for bad in ("1 2 3", "1 2 3 0 0 0 2", "a b c d e f g", "1 2 nan 0 0 0 1"):
        with pytest.raises(EvalError, match="pose"):
            parse_pose(bad)


def test_scene_at_the_simulated_camera_pose_matches_the_photo(small_session):
    """The session's own scene mesh (vertex colours: the texture sampled at its vertices) rendered where the
    simulator's camera was: SSIM 0.79-0.84 on the session of seed 101 (grey, whole image), every view better
    than the same view 0.5 degree off."""
    mesh = read_mesh_ply(small_session / "gt" / "scene.ply")
    cam = read_camera_yaml(small_session / "gt" / "camera.yaml")
    rays = camera_rays(cam, PIXEL_RAY_GRID_STEP)
    exact, off = [], []
    for k in range(3):
        photo = read_image(small_session / "camera" / f"{k:06d}.png") / 255.0
        T = session_camera_pose(small_session, k)
        r = render_mesh(mesh, cam, T, pixel_rays=rays)
        assert r.mask.mean() > 0.99  # indoors every pixel sees the room
        exact.append(compare_images(photo, r.image / 255.0).grey.ssim)
        tilted = T @ make_transform(euler_deg(0.5, 0.0, 0.0), np.zeros(3))
        off.append(compare_images(photo, render_mesh(mesh, cam, tilted, pixel_rays=rays).image / 255.0).grey.ssim)
    assert min(exact) > 0.77, exact
    assert all(e > o for e, o in zip(exact, off)), (exact, off)

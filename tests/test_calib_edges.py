"""The board's edges in the joint solve (`extrinsics.use_edges`, calib.board_edges): boards tilted alike leave the
translation weakly fixed along the boards (the vertical, for boards turned a little left or right), and where
each LiDAR ring leaves the board fixes it. Then the board finder on clouds with neither a grid nor rings.

Seeds: 0-2 were looked at while building, and 201, on which the edge finder's runs ending at trimmed board
returns were found; the tests run on 202-204, used for nothing else. Measured on 202-206 (10 views of the
1.4 x 1.1 m board at 1.2-3 m, tilts within 1 degree up/down and 15 left/right, one OS0-32 frame each): the
weakest direction's 1-sigma 4.9-8.3 mm with planes only, 0.57-0.71 mm with the edges (ratio 6.9-12); the error
along it 0.4-5.5 mm with planes only, 0.14-1.38 mm (at most 2.0 sigma) with the edges.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from limrsf.boards import parse_board
from limrsf.config import Config

BIG_BOARD = "chessboard:11x8:0.1"
TILTED_ALIKE_DEG = (1.0, 15.0)  # up/down, left/right: all boards facing the rig
SEEDS = (202, 203, 204)
SIGMA_RATIO_MIN = 4.0  # measured 6.9-12 on seeds 202-206
ERROR_SIGMAS_MAX = 3.0  # measured at most 2.0 sigma
ERROR_WITH_EDGES_MAX_M = 0.002  # measured at most 1.38 mm
ERROR_SHARE_MAX = 0.5  # error along the weak direction with edges / planes only, summed over the seeds: 0.24


@pytest.fixture(scope="module")
def rig():
    from limrsf.datasets.camera_sim import blackfly_s_model
    from limrsf.datasets.room import build_room
    from limrsf.datasets.sim_room import calibration_rig_pose, rig_extrinsic

    cfg = Config()
    room = build_room(cfg.sim, small=True, seed=0)
    return cfg, room, blackfly_s_model(cfg.camera), rig_extrinsic(cfg), calibration_rig_pose(room, cfg)


def _tilted_alike_views(rig, seed: int) -> list:
    from limrsf.calib.extrinsics_session import board_views
    from limrsf.datasets.calib_capture import extrinsics_capture

    cfg, room, cam, T_true, T_map_lidar = rig
    cap = extrinsics_capture(room.scene, parse_board(BIG_BOARD), cam, T_true, T_map_lidar, 10, seed, cfg.lidar,
                             distance_m=(1.2, 3.0), max_tilt_deg=TILTED_ALIKE_DEG)
    return board_views(cap.view_captures(0.3, np.random.default_rng(seed)), cam, cap.meta, cfg.extrinsics).views


def test_edges_fix_the_direction_that_boards_tilted_alike_leave_weak(rig):
    from limrsf.calib.board_planes import solve_board_views
    from limrsf.calib.extrinsics_session import constraints_report, weakest_direction

    cfg, _, cam, T_true, _ = rig
    err_planes = err_edges = 0.0
    for seed in SEEDS:
        views = _tilted_alike_views(rig, seed)
        planes = solve_board_views(cam, views, cfg.extrinsics, use_edges=False)
        edges = solve_board_views(cam, views, cfg.extrinsics)  # the default: use_edges = true
        w_p, w_e = weakest_direction(planes.uncertainty.covariance), weakest_direction(edges.uncertainty.covariance)
        d = np.array(w_p["weakest_direction"])  # what the planes leave weak
        e_p = abs(float((planes.T_camera_lidar[:3, 3] - T_true[:3, 3]) @ d))
        e_e = abs(float((edges.T_camera_lidar[:3, 3] - T_true[:3, 3]) @ d))
        print(f"seed {seed}: weakest {np.round(d, 2)}, 1-sigma planes {1000 * w_p['sigma_weakest_m']:.2f} mm, "
              f"with {edges.n_edges} edges {1000 * w_e['sigma_weakest_m']:.2f} mm; error along it "
              f"{1000 * e_p:.2f} -> {1000 * e_e:.2f} mm")
        assert planes.n_edges == 0 and edges.n_edges >= 10 * len(views)
        assert abs(d[1]) > 0.9  # boards turned left or right: the vertical is weak
        assert w_p["sigma_weakest_m"] >= SIGMA_RATIO_MIN * w_e["sigma_weakest_m"]
        assert e_e <= ERROR_SIGMAS_MAX * w_e["sigma_weakest_m"] and e_e <= ERROR_WITH_EDGES_MAX_M
        err_planes, err_edges = err_planes + e_p, err_edges + e_e
    assert err_edges <= ERROR_SHARE_MAX * err_planes
    # The report of what was used and what the edges moved (last seed).
    rep = constraints_report(cam, views, edges, cfg.extrinsics)
    moved = 1000 * float(np.linalg.norm(edges.T_camera_lidar[:3, 3] - planes.T_camera_lidar[:3, 3]))
    assert rep["edges"] == "used" and rep["n_edge_crossings"] == edges.n_edges
    assert np.isclose(rep["edges_moved_translation_mm"], moved) and rep["n_plane_views"] == len(views)
    assert np.isclose(rep["sigma_weakest_planes_only_m"], w_p["sigma_weakest_m"])
    off = dataclasses.replace(cfg.extrinsics, use_edges=False)
    assert constraints_report(cam, views, planes, off)["edges"] == "not used: extrinsics.use_edges = false"


# ---- clouds with neither a grid nor rings ------------------------------------------------------------------------

NONREPETITIVE_SEEDS = (311, 312)  # 301-306 were looked at while building
NR_POINTS, NR_HALF_FOV_DEG, NR_VIEWS = 20000, 35.0, 8
# Measured on seeds 311-316 (8 views each): 0.015-0.040 deg and 0.5-1.7 mm (reported 1-sigma 0.023-0.033 deg,
# 1.0-1.8 mm), a view found only where predicted in one seed and one left out in another. The limits: about the
# worst seen plus the reported 1-sigma.
NR_ROTATION_MAX_DEG, NR_TRANSLATION_MAX_M = 0.08, 0.0035


def test_boards_in_clouds_without_grid_or_rings(rig, tmp_path):
    """A non-repetitive scanner's clouds (as Livox's: 20,000 returns uniform over a 70-degree cone, no beams, no
    columns), written as KITTI .bin views: they stay 1 x N frames, and the board is found by planes near where the
    camera sees it (its range and incidence), the rest where the first views' extrinsic predicts it. Every view's
    board is the true one, the extrinsic within the limits measured for it, and no edges are used (no rings)."""
    from limrsf.board_capture import ViewCapture
    from limrsf.calib.board_planes import solve_board_views
    from limrsf.calib.extrinsics_session import board_views, constraints_report
    from limrsf.datasets.calib_capture import board_texture, sample_board_poses, scene_with_board, view_truth
    from limrsf.datasets.lidar_sim import simulate_nonrepetitive
    from limrsf.drivers.views_folder import read_cloud
    from limrsf.transforms import apply, invert, rotation_angle_deg

    cfg, room, cam, T_true, T_map_lidar = rig
    spec = parse_board(BIG_BOARD)
    T_map_camera = T_map_lidar @ invert(T_true)
    for seed in NONREPETITIVE_SEEDS:
        rng = np.random.default_rng(seed)
        poses = sample_board_poses(spec, cam, T_map_camera, room.scene, NR_VIEWS, rng, (1.2, 3.0), 35.0)
        caps, truth = [], {}
        for k, T in enumerate(poses):
            world = scene_with_board(room.scene, spec, board_texture(spec), T_map_camera @ T, 0.1)
            pts = simulate_nonrepetitive(world, T_map_lidar, NR_POINTS, NR_HALF_FOV_DEG, cfg.lidar.range_noise_m,
                                         1000 * seed + k)
            f = tmp_path / f"{seed}_{k}.bin"
            np.column_stack([pts, np.full(len(pts), 0.5)]).astype("<f4").tofile(f)
            frame, _ = read_cloud(f)
            assert frame.shape == (1, len(pts))  # no beams to organise it by
            t = view_truth(spec, cam, T_true, T)
            caps.append(ViewCapture(f"view {k}", spec, np.arange(len(t.corners_px)),
                                    t.corners_px + rng.normal(0.0, 0.3, t.corners_px.shape), [frame]))
            truth[f"view {k}"] = t.T_lidar_board
        sv = board_views(caps, cam, None, cfg.extrinsics)
        res = solve_board_views(cam, sv.views, cfg.extrinsics)
        rot = rotation_angle_deg(res.T_camera_lidar, T_true)
        trans = float(np.linalg.norm(res.T_camera_lidar[:3, 3] - T_true[:3, 3]))
        print(f"seed {seed}: views {len(sv.views)}/{NR_VIEWS} ({len(sv.guided)} where predicted), rejected "
              f"{res.rejected_views}; rotation {rot:.4f} deg, translation {1000 * trans:.2f} mm")
        assert len(sv.views) == NR_VIEWS and len(res.rejected_views) <= 1
        for k, (name, v) in enumerate(zip(sv.used, sv.views)):  # each view used: its returns on its true board
            if k in res.rejected_views:
                continue
            local = (v.lidar_points - truth[name][:3, 3]) @ truth[name][:3, :3]
            assert np.percentile(np.abs(local[:, 2]), 99) < 0.04, name
        assert rot <= NR_ROTATION_MAX_DEG and trans <= NR_TRANSLATION_MAX_M
        assert res.n_edges == 0 and constraints_report(cam, sv.views, res, cfg.extrinsics)["edges"].startswith(
            "not used: no LiDAR ring")

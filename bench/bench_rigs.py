"""Benchmark of extrinsic calibration from views folders of the rigs users have: sensor x camera x board.

For each rig and seed, `sim room --views`'s code (`datasets.sim_room.simulate_views`) writes a views folder of the
small room's calibration captures (one LiDAR frame per pose, as acfr's cam_lidar_calibration saves them; images
rendered through the camera's lens), and `calib extrinsics --views` (`calib.extrinsics_session.run_extrinsics`)
calibrates it; the errors are against the simulated truth. Rigs: OS0-32 (1024 x 10), OS0-128 and OS1-64 (2048 x 10,
Ouster's beam tables), a 16-beam LiDAR (unorganised PCD views with a ring field), each with the Blackfly S, and
the OS0-32 with a 190-degree equidistant fisheye. Seeds 120 and up: never used for tuning (0-19) nor by the tests
(100-111). Time: the calibration of one views folder (clouds read, board found, solved), not the simulation.

A second table is the boards tilted alike (`--tilted-alike`, or alone with `--only-tilted-alike`): 10 poses of the
big board on the OS0-32 and the Blackfly S, tilted within 1 degree up/down and 15 degrees left/right, solved with
the board planes only and with the planes and the board's edges (`extrinsics.use_edges`); the truth's pixel
corners plus 0.3 px of noise stand in for detections (no images rendered), so it takes seconds per seed.

    .venv/bin/python bench/bench_rigs.py [--seeds 3] [--first-seed 120] [--views 12] [--workers 2]
        [--tilted-alike | --only-tilted-alike]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from common import load_line, machine_line  # bench/ is on sys.path when run as a script

BIG_BOARD = "chessboard:11x8:0.1"
RIGS = (  # (LiDAR, camera, board of sim.<name>_board, its SPEC)
    ("os0-32", "blackfly-s", "chessboard", BIG_BOARD),
    ("os0-32", "blackfly-s", "charuco", "charuco:11x8:0.06:0.045:DICT_5X5_100"),
    ("os0-128", "blackfly-s", "chessboard", BIG_BOARD),
    ("os1-64", "blackfly-s", "chessboard", BIG_BOARD),
    ("vlp16", "blackfly-s", "chessboard", BIG_BOARD),
    ("os0-32", "fisheye190", "chessboard", BIG_BOARD),
)


def one(job: tuple[str, str, str, str, int, int]) -> tuple[float, float, int, int, float]:
    """(rotation error deg, translation error m, views used, views, calibration seconds) of one rig and seed."""
    from limrsf.calib.extrinsics_session import run_extrinsics
    from limrsf.config import load_config
    from limrsf.datasets.sim_room import simulate_views
    from limrsf.rig import read_extrinsics_yaml
    from limrsf.transforms import rotation_angle_deg

    lidar, camera, board, spec, seed, n_views = job
    cfg = load_config(None, [f"sim.{board}_board={spec}", "sim.calib_hold_frames=1", f"sim.small_calib_views={n_views}"])
    with tempfile.TemporaryDirectory() as tmp:
        simulate_views(tmp, cfg, seed, small=True, show_progress=False, lidar=lidar, camera=camera, boards=(board,))
        folder = Path(tmp) / board
        t = time.monotonic()
        rep = run_extrinsics(folder / "gt" / "camera.yaml", Path(tmp) / "e.yaml", cfg, views=folder, board=spec)
        dt = time.monotonic() - t
        T, T_true = read_extrinsics_yaml(Path(tmp) / "e.yaml"), read_extrinsics_yaml(folder / "gt" / "extrinsics.yaml")
    return (rotation_angle_deg(T, T_true), float(np.linalg.norm(T[:3, 3] - T_true[:3, 3])), rep["n_views_used"],
            rep["n_views"], dt)


TILTED_ALIKE_DEG = (1.0, 15.0)  # up/down, left/right (datasets.calib_capture.sample_board_poses)


def tilted_alike(seed: int) -> dict[bool, tuple[float, float, float, float, int]]:
    """Per use_edges (False, True): (rotation error deg, translation error m, weakest-direction 1-sigma m, error
    along the planes-only weakest direction m, edge crossings used) of 10 boards tilted alike."""
    from limrsf.boards import parse_board
    from limrsf.calib.board_planes import solve_board_views
    from limrsf.calib.extrinsics_session import board_views, weakest_direction
    from limrsf.config import Config
    from limrsf.datasets.calib_capture import extrinsics_capture
    from limrsf.datasets.camera_sim import blackfly_s_model
    from limrsf.datasets.room import build_room
    from limrsf.datasets.sim_room import calibration_rig_pose, rig_extrinsic
    from limrsf.transforms import rotation_angle_deg

    cfg = Config()
    room, cam, T_true = build_room(cfg.sim, small=True, seed=0), blackfly_s_model(cfg.camera), rig_extrinsic(cfg)
    cap = extrinsics_capture(room.scene, parse_board(BIG_BOARD), cam, T_true, calibration_rig_pose(room, cfg), 10,
                             seed, cfg.lidar, distance_m=(1.2, 3.0), max_tilt_deg=TILTED_ALIKE_DEG)
    views = board_views(cap.view_captures(0.3, np.random.default_rng(seed)), cam, cap.meta, cfg.extrinsics).views
    out, weak = {}, None
    for edges in (False, True):
        r = solve_board_views(cam, views, cfg.extrinsics, use_edges=edges)
        w = weakest_direction(r.uncertainty.covariance)
        weak = np.array(w["weakest_direction"]) if weak is None else weak
        e = r.T_camera_lidar[:3, 3] - T_true[:3, 3]
        out[edges] = (rotation_angle_deg(r.T_camera_lidar, T_true), float(np.linalg.norm(e)), w["sigma_weakest_m"],
                      abs(float(e @ weak)), r.n_edges)
    return out


def print_tilted_alike(seeds: range, workers: int) -> None:
    with ProcessPoolExecutor(max_workers=workers) as pool:
        res = list(pool.map(tilted_alike, seeds))
    print(f"boards tilted alike (within {TILTED_ALIKE_DEG[0]:g} deg up/down, {TILTED_ALIKE_DEG[1]:g} deg left/right), "
          f"os0-32 + blackfly-s, {BIG_BOARD}, 10 poses, one LiDAR frame each, seeds {seeds.start}-{seeds.stop - 1}\n")
    print("| constraints | rotation error deg (median / max) | translation error mm (median / max) "
          "| weakest 1-sigma mm (median / max) | error along it mm (median / max) | edge crossings (median) |")
    print("|---|---:|---:|---:|---:|---:|")
    for edges, name in ((False, "planes"), (True, "planes + edges")):
        r = np.array([x[edges] for x in res])
        print(f"| {name} | {np.median(r[:, 0]):.4f} / {r[:, 0].max():.4f} | {1000 * np.median(r[:, 1]):.2f} / "
              f"{1000 * r[:, 1].max():.2f} | {1000 * np.median(r[:, 2]):.2f} / {1000 * r[:, 2].max():.2f} | "
              f"{1000 * np.median(r[:, 3]):.2f} / {1000 * r[:, 3].max():.2f} | {np.median(r[:, 4]):.0f} |")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--first-seed", type=int, default=120)
    ap.add_argument("--views", type=int, default=12, help="board poses per rig")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--tilted-alike", action="store_true", help="also the boards tilted alike, without and with edges")
    ap.add_argument("--only-tilted-alike", action="store_true", help="only that table")
    args = ap.parse_args()
    print(machine_line() + "\n")
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    if args.only_tilted_alike:
        print_tilted_alike(seeds, args.workers)
        print("\n" + load_line())
        return
    jobs = [(*rig, s, args.views) for rig in RIGS for s in seeds]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        res = dict(zip(jobs, pool.map(one, jobs)))
    print(f"seeds {seeds.start}-{seeds.stop - 1}, {args.views} board poses per rig, one LiDAR frame per pose, "
          "1 cm range noise\n")
    print("| LiDAR | camera | board | rotation error deg (median / max) | translation error mm (median / max) "
          "| views used | calibration s (median) |")
    print("|---|---|---|---:|---:|---:|---:|")
    for rig in RIGS:
        r = np.array([res[(*rig, s, args.views)] for s in seeds])
        print(f"| {rig[0]} | {rig[1]} | {rig[3]} | {np.median(r[:, 0]):.4f} / {r[:, 0].max():.4f} | "
              f"{1000 * np.median(r[:, 1]):.2f} / {1000 * r[:, 1].max():.2f} | "
              f"{r[:, 2].min():.0f}-{r[:, 2].max():.0f} of {r[0, 3]:.0f} | {np.median(r[:, 4]):.1f} |")
    if args.tilted_alike:
        print()
        print_tilted_alike(seeds, args.workers)
    print("\n" + load_line())


if __name__ == "__main__":
    main()

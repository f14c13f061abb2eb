"""`limrsf sim room`: synthetic worlds with ground truth."""

from __future__ import annotations

import argparse

from limrsf.commands import command, group, output, print_lines
from limrsf.config import Config


def add_to(sub: argparse._SubParsersAction) -> None:
    worlds = group(sub, "sim", "Synthetic worlds with ground truth.", "WORLD")
    sp = command(worlds, "room", "Simulate the rig walking through a lab; write a session folder with ground truth.",
                 run_room)
    sp.add_argument("--out", required=True, type=output("folder"), help="session folder to write")
    sp.add_argument("--seed", type=int, default=0, help="random seed (default 0): same seed, same session")
    sp.add_argument("--small", action="store_true", help="6 x 5 m room, 8 s walk, fewer views: for tests")
    sp.add_argument("--lidar", default="os0-32", choices=("os0-32", "os0-128", "os1-64", "vlp16"),
                    help="the LiDAR (default os0-32, in lidar.columns x lidar.rate_hz); os0-128 and os1-64 at 2048x10 "
                         "with Ouster's published beam tables; vlp16, a 16-beam LiDAR, has no pcap: it writes "
                         "unorganised PCD board views (ring field) to --out")
    sp.add_argument("--camera", default="blackfly-s", choices=("blackfly-s", "fisheye190"),
                    help="the camera (default blackfly-s); fisheye190: a 190-degree equidistant fisheye on its sensor")
    sp.add_argument("--views", type=output("folder"), metavar="DIR",
                    help="also write the calibration captures as folders of board views (DIR/<board>/images/*.png "
                         "with pcd/*_full.pcd, truth in gt/), for calib extrinsics --views")


def run_room(args: argparse.Namespace, cfg: Config) -> int:
    from limrsf.datasets.sim_room import simulate_room

    res = simulate_room(args.out, cfg, seed=args.seed, small=args.small, show_progress=not args.quiet,
                        lidar=args.lidar, camera=args.camera, views=args.views)
    return print_lines(res.summary_lines())

"""`limrsf live`: colourise and mesh while scanning, from the live rig or a replay."""

from __future__ import annotations

import argparse

from limrsf.commands import command, config_option, existing, output, print_lines
from limrsf.config import Config


def add_to(sub: argparse._SubParsersAction) -> None:
    sp = command(sub, "live", "Colourise, mesh and serve while scanning (live rig or a replayed recording).",
                 run_live_command)
    sp.add_argument("--lidar", metavar="HOST", help="sensor hostname or IP (with --camera)")
    sp.add_argument("--camera", metavar="ID", help="camera id, as `record` takes it (with --lidar)")
    sp.add_argument("--lidar-meta", type=existing("file"), metavar="JSON",
                    help="the sensor's metadata, where it serves none (with --lidar; e.g. a pcap replayed over UDP)")
    sp.add_argument("--replay", type=existing("path"), metavar="SESSION|BAG|PCAP", help="instead of the live rig")
    sp.add_argument("--speed", type=float, default=1.0, help="replay speed (default 1.0: real time)")
    sp.add_argument("--camera-calib", required=True, type=existing("file"), metavar="camera.yaml")
    sp.add_argument("--extrinsics", required=True, type=existing("file"), metavar="extrinsics.yaml")
    sp.add_argument("--serve", action="store_true", help="serve the growing mesh to the headset")
    config_option(sp, "--host", "serve.host", "address the server listens on (with --serve)")
    config_option(sp, "--port", "serve.port", "TCP port (with --serve; 0: any free port)", type=int)
    config_option(sp, "--protocol", "serve.protocol", "ROS-TCP-Endpoint flavour", choices=("ros1", "ros2"))
    config_option(sp, "--web-port", "serve.web_port", "port of the WebXR viewer (0: none)", type=int, metavar="N")
    sp.add_argument("--out", type=output("folder"), metavar="DIR")
    sp.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: end of the replay)")


def run_live_command(args: argparse.Namespace, cfg: Config) -> int:
    import sys

    from limrsf.errors import ConfigError
    from limrsf.live import run_live

    if args.replay is not None and (args.lidar or args.camera):
        raise ConfigError("give either --replay or the live rig (--lidar HOST --camera ID), not both")
    if args.replay is None and not (args.lidar and args.camera):
        raise ConfigError("give --replay SESSION|BAG, or the live rig: both --lidar HOST and --camera ID")

    def serving(info) -> None:
        print_lines(info.summary_lines())
        for w in info.warnings:
            sys.stderr.write(f"limrsf: warning: {w}\n")
        sys.stdout.flush()

    res = run_live(args.replay, args.camera_calib, args.extrinsics, cfg, out=args.out, speed=args.speed,
                   serve=args.serve, duration_s=args.duration, on_serving=serving, show_status=not args.quiet,
                   lidar=args.lidar, camera_id=args.camera, lidar_meta=args.lidar_meta)
    return print_lines(res.summary_lines())

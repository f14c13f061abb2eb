"""`limrsf calib board|intrinsics|extrinsics`: printable targets, camera intrinsics, LiDAR-camera extrinsics."""

from __future__ import annotations

import argparse

from limrsf.commands import command, config_option, existing, group, output, print_lines, write_json
from limrsf.config import Config


def add_to(sub: argparse._SubParsersAction) -> None:
    steps = group(sub, "calib", "Camera intrinsics and LiDAR-camera extrinsics.", "STEP")

    sp = command(steps, "board", "Render a printable calibration target.", run_board)
    sp.add_argument("--board", required=True, metavar="SPEC", help="e.g. charuco:11x8:0.06:0.045:DICT_5X5_100")
    sp.add_argument("--out", required=True, type=output(), metavar="board.png")
    sp.add_argument("--dpi", type=float, default=300.0,
                    help="printer dots per inch (default 300); the PNG carries it, the summary says the printed square size")

    sp = command(steps, "intrinsics", "Calibrate camera intrinsics from board images.", run_intrinsics)
    sp.add_argument("images", nargs="+", type=existing("file"), metavar="IMAGES")
    sp.add_argument("--board", required=True, metavar="SPEC")
    sp.add_argument("--backend", choices=("opencv", "mrcal"), default="opencv")
    sp.add_argument("--out", required=True, type=output(), metavar="camera.yaml",
                    help="ROS camera_info YAML; CAMERA.opencv.yaml, CAMERA.cameramodel, CAMERA_residuals.png and "
                         "CAMERA_coverage.png are written beside it")
    sp.add_argument("--json", type=output(), metavar="PATH")
    sp.add_argument("--lens-model", metavar="MODEL",
                    help="plumb_bob (opencv default), rational_polynomial (mrcal default: LENSMODEL_OPENCV8), fisheye "
                         "(opencv only), splined (mrcal only) or an mrcal LENSMODEL_... name")
    sp.add_argument("--fisheye", action="store_true", help="same as --lens-model fisheye (cv2.fisheye, equidistant)")
    config_option(sp, "--legacy-pattern", "calib.charuco_legacy_pattern",
                  "ChArUco board printed with OpenCV < 4.6 (old layout of boards with an even row count)",
                  action="store_true")
    sp.add_argument("--opencv-yaml", type=output(), metavar="PATH", help="where to write the OpenCV FileStorage YAML")
    sp.add_argument("--cameramodel", type=output(), metavar="PATH", help="where to write the mrcal .cameramodel")

    sp = command(steps, "extrinsics", "Estimate T_camera_lidar by PnP (picked pairs or board views).", run_extrinsics)
    sp.add_argument("--camera", required=True, type=existing("file"), metavar="camera.yaml")
    src = sp.add_mutually_exclusive_group(required=True)
    src.add_argument("--correspondences", type=existing("file"), metavar="pairs.csv")
    src.add_argument("--session", type=existing("path"), metavar="DIR|BAG",
                     help="a session folder with calibration captures, or a ROS bag of the board moved and held still")
    src.add_argument("--views", type=existing("path"), metavar="DIR|BAG",
                     help="board views from files: NAME.png|jpg with NAME.pcd|ply|bin beside it, or images/ and pcd/ "
                          "(or clouds/) subfolders whose stems match after common suffixes (pose1.png with "
                          "pose1_full.pcd); or a ROS bag of the board moved and held still")
    sp.add_argument("--board", metavar="SPEC", help="the board of a bag or a views folder (required there); with a "
                                                    "session, only its captures of this board; keyed fields "
                                                    "size=WxH (backing board, m) and offset=X,Y (pattern centre off "
                                                    "the board centre, m)")
    sp.add_argument("--lidar-topic", metavar="TOPIC", help="the bag's PointCloud2 topic (default: its only one)")
    sp.add_argument("--camera-topic", metavar="TOPIC", help="the bag's image topic (default: its only one)")
    sp.add_argument("--out", required=True, type=output(), metavar="extrinsics.yaml")
    sp.add_argument("--json", type=output(), metavar="PATH")


def run_board(args: argparse.Namespace, cfg: Config) -> int:
    from limrsf.boards import parse_board
    from limrsf.calib.targets import write_board_png

    return print_lines(write_board_png(args.out, parse_board(args.board), args.dpi, cfg).summary_lines())


def run_intrinsics(args: argparse.Namespace, cfg: Config) -> int:
    from limrsf.boards import parse_board
    from limrsf.calib.intrinsics import run_intrinsics

    paths = {k: v for k, v in (("opencv_yaml", args.opencv_yaml), ("cameramodel", args.cameramodel)) if v}
    res = run_intrinsics(args.images, parse_board(args.board), args.out, cfg, args.backend,
                         "fisheye" if args.fisheye else args.lens_model, args.json, paths, show_progress=not args.quiet)
    return print_lines(res.summary_lines())


def run_extrinsics(args: argparse.Namespace, cfg: Config) -> int:
    from limrsf.calib.extrinsics_session import run_extrinsics

    rep = run_extrinsics(args.camera, args.out, cfg, pairs_csv=args.correspondences, session=args.session,
                         show_progress=not args.quiet, board=args.board, lidar_topic=args.lidar_topic,
                         camera_topic=args.camera_topic, views=args.views)
    print_lines(rep.summary_lines())
    write_json(args.json, rep)
    return 0

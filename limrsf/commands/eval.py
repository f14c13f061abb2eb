"""`limrsf eval blindspots|images|render|report`: accuracy audits."""

from __future__ import annotations

import argparse

from limrsf.commands import command, config_option, existing, group, output, print_lines
from limrsf.config import Config


def add_to(sub: argparse._SubParsersAction) -> None:
    audits = group(sub, "eval", "Accuracy audits: blind spots (Eq. 11-15), image similarity (Eq. 16-18), reports.",
                   "AUDIT")
    sp = command(audits, "blindspots", "Score mesh blind spots against cloud density (Eq. 11-15).",
                 run_blindspots)
    sp.add_argument("--cloud", required=True, type=existing("file"), metavar="CLOUD.ply")
    sp.add_argument("--mesh", required=True, type=existing("file"), metavar="MESH.ply")
    config_option(sp, "--radius", "eval.density_radius_m", "density radius r of Eq. 11, metres", type=float,
                  metavar="R")
    config_option(sp, "--percentile", "eval.percentile", "density percentile P of Eq. 12", type=float)
    config_option(sp, "--mapping-radius", "eval.mapping_radius_m", "mapping radius r_m of Eq. 13, metres",
                  type=float)
    sp.add_argument("--truth", type=existing("dir"), metavar="SESSION/gt", help="score against a synthetic truth too")
    sp.add_argument("--json", type=output(), metavar="PATH")

    sp = command(audits, "images", "SSIM, PSNR and MSE of a rendered view against a photo (Eq. 16-18).",
                 run_images)
    sp.add_argument("--truth", required=True, type=existing("file"), metavar="A.png")
    sp.add_argument("--test", required=True, type=existing("file"), metavar="B.png")
    sp.add_argument("--mask", type=existing("file"), metavar="M.png", help="compare only where the mask is set")
    sp.add_argument("--json", type=output(), metavar="PATH")

    sp = command(audits, "render", "Render a mesh as a camera sees it from a pose.", run_render)
    sp.add_argument("mesh", type=existing("file"), metavar="MESH")
    sp.add_argument("--camera", required=True, type=existing("file"), metavar="camera.yaml")
    sp.add_argument("--pose", required=True, metavar='"x y z qx qy qz qw"', help="camera pose in the map frame")
    sp.add_argument("--out", required=True, type=output(), metavar="view.png")
    sp.add_argument("--mask-out", type=output(), metavar="mask.png",
                    help="also write the pixels that see the mesh (for eval images --mask)")
    sp.add_argument("--highlight", action="store_true", help="blind vertices red (needs the mesh's 'blind')")
    sp.add_argument("--alpha", type=float, default=1.0, help="opacity of the mesh over black (default: 1)")
    sp.add_argument("--blind-alpha", type=float, default=1.0, help="opacity of highlighted blind spots (default: 1)")

    sp = command(audits, "report", "An HTML accuracy report of an output folder.", run_report)
    sp.add_argument("dir", type=existing("dir"), metavar="DIR")
    sp.add_argument("--out", required=True, type=output(), metavar="report.html")
    sp.add_argument("--views", type=int, default=3, metavar="N",
                    help="camera frames rendered for the image-similarity table (default: 3)")


def run_blindspots(args: argparse.Namespace, cfg: Config) -> int:
    from limrsf.eval.blindspot_eval import run_blindspots as run

    return print_lines(run(args.cloud, args.mesh, cfg, truth=args.truth, json_path=args.json).summary_lines())


def run_images(args: argparse.Namespace, cfg: Config) -> int:
    from limrsf.eval.images import run_images as run

    return print_lines(run(args.truth, args.test, args.mask, args.json, cfg).summary_lines())


def run_render(args: argparse.Namespace, cfg: Config) -> int:
    from limrsf.eval.render import run_render as run

    return print_lines(run(args.mesh, args.camera, args.pose, args.out, args.highlight, args.alpha, args.blind_alpha,
                           args.mask_out, cfg).summary_lines())


def run_report(args: argparse.Namespace, cfg: Config) -> int:
    from limrsf.eval.report import run_report as run

    return print_lines(run(args.dir, args.out, cfg, views=args.views).summary_lines())

"""`limrsf audit SESSIONS... --out DIR`: the per-session stages over many sessions, on all cores or a Dask cluster."""

from __future__ import annotations

import argparse

from limrsf.audit.summary import RescanRules
from limrsf.commands import command, existing, output, print_lines
from limrsf.config import Config

RULES = RescanRules()  # the defaults shown in --help


def add_to(sub: argparse._SubParsersAction) -> None:
    sp = command(sub, "audit", "Audit many sessions: redo the stages whose inputs changed, score them, report.",
                 run_audit)
    sp.add_argument("sessions", nargs="+", metavar="SESSIONS",
                    help="session folders, bags or pcaps, or glob patterns of them (quoted)")
    sp.add_argument("--out", required=True, type=output("folder"), metavar="DIR")
    sp.add_argument("--scheduler", metavar="tcp://HOST:8786",
                    help="an existing Dask scheduler (default: a cluster of this machine's cores)")
    sp.add_argument("--workers", type=int, metavar="N",
                    help="local worker processes (default: one per core; 0: no Dask, one session after another)")
    sp.add_argument("--stages", metavar="S,S...",
                    help="the stages to run, of drivers,calib,fusion,mesh,serve,eval (default: all)")
    sp.add_argument("--camera", type=existing("file"), metavar="camera.yaml",
                    help="with --extrinsics: the calibration of sessions without calibration captures")
    sp.add_argument("--extrinsics", type=existing("file"), metavar="extrinsics.yaml")
    sp.add_argument("--views", type=int, default=3, metavar="N",
                    help="camera frames rendered per session for the image-similarity table (default: 3)")
    sp.add_argument("--max-blind", type=float, default=RULES.max_blind_fraction, metavar="F",
                    help="a session blind over more than this fraction of its surface needs a rescan "
                         f"(default: {RULES.max_blind_fraction:g})")
    sp.add_argument("--max-rms-px", type=float, default=RULES.max_rms_px, metavar="PX",
                    help=f"... or whose calibration rms is above this (default: {RULES.max_rms_px:g} px)")
    sp.add_argument("--min-ssim", type=float, default=RULES.min_ssim, metavar="S",
                    help="... or whose mesh rendered at the camera poses has a mean SSIM below this "
                         f"(default: {RULES.min_ssim:g})")


def run_audit(args: argparse.Namespace, cfg: Config) -> int:
    from limrsf.audit.runner import run_audit as run

    rules = RescanRules(args.max_blind, args.max_rms_px, args.min_ssim)
    return print_lines(run(args.sessions, args.out, cfg, scheduler=args.scheduler, workers=args.workers,
                           stages=args.stages, camera=args.camera, extrinsics=args.extrinsics, views=args.views,
                           rules=rules, show_progress=not args.quiet).summary_lines())

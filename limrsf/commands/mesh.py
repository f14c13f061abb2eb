"""`limrsf mesh`: mesh a coloured cloud, highlight blind spots, simplify for the headset."""

from __future__ import annotations

import argparse

from limrsf.commands import command, config_option, existing, output, print_lines, write_json
from limrsf.config import Config


def add_to(sub: argparse._SubParsersAction) -> None:
    sp = command(sub, "mesh", "Mesh a coloured cloud, highlight blind spots, simplify for the headset.", run_mesh)
    sp.add_argument("cloud", type=existing("file"), metavar="CLOUD.ply")
    sp.add_argument("--out", required=True, type=output("folder"), metavar="DIR")
    sp.add_argument("--paper", action="store_true",
                    help="the paper's exact pipeline and parameters (Poisson depth 13: minutes and several GB)")
    config_option(sp, "--target-vertices", "mesh.target_vertices", "vertices of the simplified headset mesh",
                  type=int, metavar="N")
    sp.add_argument("--trajectory", type=existing("file"), metavar="traj.tum",
                    help="the scan's trajectory (where the operator walked; default: poses.tum beside the cloud)")
    sp.add_argument("--json", type=output(), metavar="PATH", help="also write the report (mesh_report.json) here")


def run_mesh(args: argparse.Namespace, cfg: Config) -> int:
    import logging

    from limrsf.mesh.pipeline import mesh_cloud

    # Warnings on stderr as `limrsf: warning: ...` as they are found, with --quiet too.
    res = mesh_cloud(args.cloud, args.out, cfg, paper=args.paper, target_vertices=args.target_vertices,
                     trajectory=args.trajectory, show_progress=not args.quiet,
                     on_warning=logging.getLogger("limrsf.mesh").warning)
    print_lines(res.summary_lines())
    write_json(args.json, res.report())
    return 0

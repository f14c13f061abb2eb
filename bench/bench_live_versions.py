"""Benchmark: what the versions `limrsf live` makes while scanning cost, and how they score against the truth.

Each synthetic session is replayed once on its sensor clock (`run_live`, not serving) and every map snapshot the
mesher is given is kept. Each snapshot is then meshed, one at a time in this process (one OpenMP thread, as the
mesher has), with four settings:
- `before`: the versions' settings before map normals: normals estimated and oriented towards the trajectory,
  Poisson cell 0.12 m, the mesh section's 0.05 m voxel filter (`live.map_normals=false`, `live.fast_cell_m=0.12`,
  `live.fast_voxel_m=0`);
- `cell`: the defaults (`limrsf.live.loop.version_config`) at the cell's own octree depth: the map's own normals,
  `live.fast_cell_m`, `live.fast_voxel_m`, `live.outlier_k`;
- `budget`: each snapshot as the run made it, at the depth `live.version_budget_s` held it to (its job's own
  configuration; printed: the depths);
- `last`: what the last version of a run is meshed with (the mesh section, as `limrsf mesh` on colored.ply beside
  poses.tum; at the end of a replay the map is made again from the frames registered once more, the snapshots
  here are those made while scanning).
Scored with limrsf.eval.blindspot_truth against the session's truth, the mesh put in the truth's frame by the run's
trajectory aligned to the true one (as ATE is taken); the trajectory estimated normals face is the run's whole one.
Printed: per session, the mean F1 over its snapshots and the mean seconds per version, per setting. Seeds 101 and
0 (its 30 s walk) tuned `live.fast_cell_m` and `live.fast_voxel_m`; the others are held out.

    .venv/bin/python bench/bench_live_versions.py [--seeds 101,0:30,100,102,103]
    .venv/bin/python bench/bench_live_versions.py --lab --seeds 101,100 --every 4 --settings cell,budget

`--lab`: the paper's 12 x 10 m lab instead (its 90 s walk), every `--every`-th snapshot, with the `--settings`
named (the lab's snapshots take seconds each; the last version's tens).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # the mesher's one thread; before Open3D starts any

import numpy as np

from common import cached_session, load_line, machine_line  # bench/ is on sys.path when run as a script

TUNING = {"101", "0:30"}


def _snapshots(session: Path, cfg, keep: Path, every: int = 1) -> tuple[Path, list]:
    """Replay `session` at 1x; copy every map snapshot made while scanning into `keep`; the run's poses.tum and
    each snapshot's configuration as the run made it."""
    from limrsf.live import loop
    from limrsf.ply import write_ply

    submit = loop.Mesher.submit
    last = loop.version_config(cfg, True)
    made = []

    def keeping(self, job):
        if job.cfg != last and (job.version - 1) % every == 0:
            write_ply(keep / f"snap_{job.version:03d}.ply", job.columns)
            made.append(job.cfg)
        return submit(self, job)

    loop.Mesher.submit = keeping
    try:
        loop.run_live(session, session / "gt" / "camera.yaml", session / "gt" / "extrinsics.yaml", cfg,
                      out=keep / "out", show_status=False)
    finally:
        loop.Mesher.submit = submit
    return keep / "out" / "poses.tum", made


def _settings(cfg) -> dict:
    """name -> (configuration, use the trajectory for normals)."""
    from limrsf.config import apply_overrides
    from limrsf.live.loop import version_config

    before = apply_overrides(cfg, {"live": {"map_normals": False, "fast_cell_m": 0.12, "fast_voxel_m": 0.0}}, "bench")
    return {"before": (version_config(before, False), True), "cell": (version_config(cfg, False), not cfg.live.map_normals),
            "budget": (None, not cfg.live.map_normals), "last": (version_config(cfg, True), True)}


def _score(session: Path, snaps: list[Path], poses: Path, cfgs: list, use_traj: bool, work: Path
           ) -> tuple[float, float]:
    from limrsf.eval.blindspot_truth import read_blindspot_truth, score_blind_vertices
    from limrsf.eval.map_accuracy import absolute_trajectory_error
    from limrsf.mesh.io import read_mesh_ply
    from limrsf.mesh.pipeline import mesh_cloud
    from limrsf.trajectory import read_tum

    truth = read_blindspot_truth(session)
    traj = read_tum(poses)
    _, T = absolute_trajectory_error(traj, read_tum(session / "gt" / "trajectory.tum"))
    f1, secs = [], []
    for s, cfg in zip(snaps, cfgs):
        t = time.monotonic()
        res = mesh_cloud(s, work, cfg, show_progress=False, trajectory=traj if use_traj else None)
        secs.append(time.monotonic() - t)
        m = read_mesh_ply(res.files["mesh_simplified.ply"])
        f1.append(score_blind_vertices(m.vertices @ T[:3, :3].T + T[:3, 3], m.properties["blind"] > 0, truth).f1)
    return float(np.mean(f1)), float(np.mean(secs))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="101,0:30,100,102,103",
                    help="small-room seeds, comma-separated; SEED:S simulates an S-second walk")
    ap.add_argument("--lab", action="store_true", help="the paper's 12 x 10 m lab (its 90 s walk) instead")
    ap.add_argument("--every", type=int, default=1, help="every K-th snapshot only (1: all)")
    ap.add_argument("--settings", default="before,cell,budget,last", help="which settings, comma-separated")
    args = ap.parse_args()
    from limrsf.config import Config

    print(machine_line())
    cfg = Config()
    keys = ("before", "cell", "budget", "last")
    unknown = set(args.settings.split(",")) - set(keys)
    if unknown:
        ap.error(f"unknown settings {sorted(unknown)}: choose from {', '.join(keys)}")
    keys = tuple(k for k in keys if k in args.settings.split(","))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for spec in args.seeds.split(","):
            seed, _, dur = spec.partition(":")
            scfg, name = cfg, f"{'lab' if args.lab else 'small'}-{seed}"
            if dur:
                scfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, small_duration_s=float(dur)))
                name += f"-{float(dur):g}s"
            session = cached_session(name, scfg, int(seed), not args.lab)
            keep = Path(tmp) / name
            keep.mkdir()
            poses, made = _snapshots(session, cfg, keep, args.every)
            snaps = sorted(keep.glob("snap_*.ply"))
            row = {"seed": spec, "role": "tuning" if spec in TUNING else "held out", "n": len(snaps),
                   "depths": [c.mesh.fast_max_depth if c.mesh.fast_max_depth < cfg.mesh.fast_max_depth else None
                              for c in made]}
            for label, (vcfg, use_traj) in _settings(cfg).items():
                if label not in keys:
                    row[label] = (float("nan"), float("nan"))
                    continue
                cfgs = made if vcfg is None else [vcfg] * len(snaps)
                row[label] = _score(session, snaps, poses, cfgs, use_traj, keep / label)
            rows.append(row)
            print(f"  {spec}: {row}", file=sys.stderr, flush=True)
    print()
    room = "the paper's lab" if args.lab else "small room"
    every = "" if args.every == 1 else f", every {args.every}th snapshot"
    print(f"{room}{every}; versions' settings now: map normals {cfg.live.map_normals}, Poisson cell "
          f"{cfg.live.fast_cell_m} m, voxel {cfg.live.fast_voxel_m} m, {cfg.live.outlier_k} outlier neighbours, budget "
          f"{cfg.live.version_budget_s} s; the last version's: cell {cfg.mesh.fast_cell_m} m, voxel "
          f"{cfg.mesh.fast_voxel_size_m} m")
    print()
    names = " / ".join(keys)
    print(f"| seed | role | snapshots | depths the budget held them to (- : the cell's) | truth F1 {names} | "
          f"s per version {names} |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        f = " / ".join(f"{r[k][0]:.3f}" for k in keys)
        s = " / ".join(f"{r[k][1]:.2f}" for k in keys)
        d = " ".join("-" if x is None else str(x) for x in r["depths"])
        print(f"| {r['seed'].replace(':', ' (') + (' s walk)' if ':' in r['seed'] else '')} | {r['role']} | {r['n']} | "
              f"{d} | {f} | {s} |")
    held = [r for r in rows if r["role"] == "held out"]
    if held:
        said = []
        if {"before", "cell"} <= set(keys):
            said.append(f"truth F1 cell - before {np.mean([r['cell'][0] - r['before'][0] for r in held]):+.3f}")
        if {"cell", "budget"} <= set(keys):
            said.append(f"budget - cell {np.mean([r['budget'][0] - r['cell'][0] for r in held]):+.3f}")
        if {"before", "cell"} <= set(keys):
            said.append(f"before / cell time per version x{np.mean([r['before'][1] / r['cell'][1] for r in held]):.2f}")
        if {"cell", "budget"} <= set(keys):
            said.append(f"cell / budget time per version x{np.mean([r['cell'][1] / r['budget'][1] for r in held]):.2f}")
        print()
        print("held out (means): " + ", ".join(said))
    print(load_line())
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Sweeps of the blind-spot evaluation (issue 11, item 3): the best setting chosen on tuning seeds, reported on
held-out ones, by the truth and by the paper's proxy.

On the small room (6 x 5 m, 6 s walk) colourised at 3 cm with the true poses and calibration (~0.26 M points,
bench_mesh.py's `lab_cloud`), tuning seeds 0-2:

1. The paper's detector (Eq. 6, densities read min-max) over Poisson depth x density threshold, F1 against the
   proxy (Eq. 11-15 at P 60, r_m 0.5 m) and against the truth (limrsf.eval.blindspot_truth), on the full mesh;
   fast mode's rules on the same Poisson surface (pruned) per depth.
2. The precision-recall curve of the detector over the threshold at the depth the truth chooses.
3. P and r_m, one at a time (the detector at the paper's 0.3 on the deepest mesh): the detector's proxy F1, and
   the truth F1 of the set each moves (G for P: "is sparse truly blind?", M for r_m).
4. Each setting chosen by mean truth F1 and by mean proxy F1 on the tuning seeds, then scored on the held-out
   seeds 100-102 (only the depths chosen are meshed there).

    .venv/bin/python bench/bench_eval_sweeps.py [--depths 7,8,9,10] [--tuning 0,1,2] [--held-out 100,101,102]

Sessions and clouds are kept in out/bench/ (made the first time, about 30 s each). About 11 minutes on the shared
2-core machine at a load average of 6-8 (Poisson depth 10 ~25 s a mesh). Prints markdown tables.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from bench_mesh import lab_cloud  # bench/ is on sys.path when run as a script
from common import load_line, machine_line

VOXEL_M = 0.03
THRESHOLDS = (0.1, 0.3, 0.5, 0.7, 0.8, 0.9, 0.95, 1.0, 1.05)
PERCENTILES = (5.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0)
MAPPING_RADII_M = (0.1, 0.25, 0.5, 0.75, 1.0, 1.5)


def run_seed(seed: int, depths, thresholds, percentiles, radii, pr_depth: int):
    """(truth, depth sweep) of one small-room session."""
    from limrsf.eval.blindspot_truth import read_blindspot_truth
    from limrsf.eval.depth_sweep import sweep_poisson_depth
    from limrsf.mesh.io import read_cloud
    from limrsf.trajectory import read_tum

    session, cloud_ply = lab_cloud(seed, VOXEL_M, small=True)
    cloud = read_cloud(cloud_ply)
    truth = read_blindspot_truth(session)
    path = read_tum(cloud_ply.with_name("poses.tum")).poses[:, :3, 3]
    t = time.monotonic()

    def said(p):
        print(f"  seed {seed} depth {p.depth}: {p.vertices:,} vertices, Poisson {p.poisson_s:.1f} s, "
              f"{time.monotonic() - t:.0f} s so far", file=sys.stderr, flush=True)

    res = sweep_poisson_depth(cloud, sorted(depths), truth=truth, sensor_path=path, percentiles=percentiles,
                              mapping_radii=radii, density_thresholds=thresholds, pr_depths={pr_depth},
                              on_depth=said)
    return len(cloud), truth, res


def tables(res, ref_depth: int) -> dict[str, dict]:
    """A seed's settings keyed per family: detector (depth, threshold), fast (depth), P, r_m (at ref_depth)."""
    grid, fast, pct, rm = {}, {}, {}, {}
    for p in res:
        fast[p.depth] = p.fast
        for s in p.sweep:
            if s.parameter == "density_threshold":
                grid[(p.depth, s.value)] = s
            elif p.depth == ref_depth and s.parameter == "percentile":
                pct[s.value] = s
            elif p.depth == ref_depth and s.parameter == "mapping_radius":
                rm[s.value] = s
    return {"detector": grid, "fast": fast, "P": pct, "r_m": rm}


def name(family: str, key) -> str:
    return {"detector": lambda k: f"depth {k[0]}, threshold {k[1]:g}", "fast": lambda k: f"depth {k}",
            "P": lambda k: f"P {k:g}", "r_m": lambda k: f"r_m {k:g} m"}[family](key)


def pf(x: float) -> str:
    return f"{x:.3f}"


def main() -> None:
    from limrsf.config import Config
    from limrsf.eval.sweeps import choose_setting, mean_scores

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--depths", default="7,8,9,10")
    ap.add_argument("--tuning", default="0,1,2")
    ap.add_argument("--held-out", default="100,101,102")
    args = ap.parse_args()
    depths = [int(d) for d in args.depths.split(",")]
    tuning = [int(s) for s in args.tuning.split(",")]
    held = [int(s) for s in args.held_out.split(",")]
    cfg = Config()
    ref_depth, t_paper = max(depths), cfg.mesh.density_threshold
    p_paper, rm_paper = cfg.eval.percentile, cfg.eval.mapping_radius_m
    print(machine_line() + "\n")
    t0 = time.monotonic()

    tune = [run_seed(s, depths, THRESHOLDS, PERCENTILES, MAPPING_RADII_M, ref_depth) for s in tuning]
    per_seed = [tables(r, ref_depth) for _, _, r in tune]
    fam = {f: [t[f] for t in per_seed] for f in ("detector", "fast", "P", "r_m")}
    seeds = ", ".join(map(str, tuning))
    pts = int(np.mean([n for n, _, _ in tune]))
    blind = np.mean([100 * tr.blind_fraction for _, tr, _ in tune])
    print(f"### The paper's detector over Poisson depth and density threshold (small room, tuning seeds {seeds}; "
          f"~{pts:,} points at {VOXEL_M * 100:.0f} cm, {blind:.0f} % of the surface truly blind)\n")
    print(f"Mean F1 against the proxy (Eq. 11-15, P {p_paper:g}, r_m {rm_paper:g} m) / against the truth; Eq. 6 "
          f"with min-max densities on the full mesh. Last rows: fast mode's rules ({cfg.mesh.rules} + "
          f"{cfg.mesh.blind_grow_m:g} m margin) on the same Poisson surface, pruned.\n")
    print("| threshold (x mean) | " + " | ".join(f"depth {d}" for d in depths) + " |")
    print("|---|" + "---|" * len(depths))
    mp, mt = mean_scores(fam["detector"], "proxy"), mean_scores(fam["detector"], "truth")
    for t in THRESHOLDS:
        print(f"| {t:g}{' (paper)' if t == t_paper else ''} | "
              + " | ".join(f"{pf(mp[(d, t)][2])} / {pf(mt[(d, t)][2])}" for d in depths) + " |")
    fp, ft = mean_scores(fam["fast"], "proxy"), mean_scores(fam["fast"], "truth")
    print("| fast mode's rules | " + " | ".join(f"{pf(fp[d][2])} / {pf(ft[d][2])}" for d in depths) + " |")
    print("| vertices (mean) | " + " | ".join(
        f"{int(np.mean([p.vertices for _, _, r in tune for p in r if p.depth == d])):,}" for d in depths) + " |")
    print("| Poisson (s, mean) | " + " | ".join(
        f"{np.mean([p.poisson_s for _, _, r in tune for p in r if p.depth == d]):.1f}" for d in depths) + " |")
    print()

    chosen = {f: {a: choose_setting(fam[f], a) for a in ("truth", "proxy")} for f in fam}
    d_best = chosen["detector"]["truth"][0]
    print(f"### Precision-recall curve of the detector over the threshold (depth {d_best}, the truth's choice; "
          f"tuning seeds {seeds}, means)\n")
    print("| threshold | blind vertices | proxy P | proxy R | truth P | truth R |")
    print("|---|---|---|---|---|---|")
    for t in THRESHOLDS:
        nb = np.mean([g[(d_best, t)].proxy.blind_vertices for g in fam["detector"]])
        print(f"| {t:g} | {nb:,.0f} | {pf(mp[(d_best, t)][0])} | {pf(mp[(d_best, t)][1])} | "
              f"{pf(mt[(d_best, t)][0])} | {pf(mt[(d_best, t)][1])} |")
    print()

    print(f"### P and r_m one at a time (tuning seeds {seeds}; detector: threshold {t_paper:g} at depth "
          f"{ref_depth}; means)\n")
    print("| parameter | value | detector's proxy F1 | moved set against the truth: P / R / F1 |")
    print("|---|---|---|---|")
    for f, what in (("P", "G"), ("r_m", "M")):
        sp, st = mean_scores(fam[f], "proxy"), mean_scores(fam[f], "truth")
        for k in sp:
            print(f"| {f} ({what}) | {k:g} | {pf(sp[k][2])} | {pf(st[k][0])} / {pf(st[k][1])} / {pf(st[k][2])} |")
    print()

    # Held out: only the depths and values some row needs
    rows = []  # (family, label, key)
    for f, paper_key in (("detector", (ref_depth, t_paper)), ("fast", None), ("P", p_paper), ("r_m", rm_paper)):
        for a in ("truth", "proxy"):
            rows.append((f, f"chosen by {a} F1", chosen[f][a]))
        if paper_key is not None:
            rows.append((f, "the paper's value" + (f" (at depth {ref_depth})" if f == "detector" else ""),
                         paper_key))
    need_d = sorted({k[0] for f, _, k in rows if f == "detector"} | {k for f, _, k in rows if f == "fast"}
                    | {ref_depth})
    need_t = tuple(sorted({k[1] for f, _, k in rows if f == "detector"}))
    need_p = tuple(sorted({k for f, _, k in rows if f == "P"}))
    need_rm = tuple(sorted({k for f, _, k in rows if f == "r_m"}))
    heldres = [tables(r, ref_depth) for _, _, r in
               (run_seed(s, need_d, need_t, need_p, need_rm, ref_depth) for s in held)]
    tsp = {f: (mean_scores(fam[f], "proxy"), mean_scores(fam[f], "truth")) for f in fam}
    print(f"### Chosen on tuning seeds {seeds}, reported on held-out seeds {', '.join(map(str, held))} "
          "(F1 against the proxy / against the truth)\n")
    print("| what | how chosen | setting | tuning mean | " + " | ".join(f"seed {s}" for s in held)
          + " | held-out mean |")
    print("|---|---|---|---|" + "---|" * (len(held) + 1))
    label = {"detector": "paper's detector", "fast": "fast mode's rules", "P": "P (proxy: detector; truth: G)",
             "r_m": "r_m (proxy: detector; truth: M)"}
    for f, how, key in rows:
        tp, tt = tsp[f][0][key][2], tsp[f][1][key][2]
        cells = [f"{pf(h[f][key].proxy.f1)} / {pf(h[f][key].truth.f1)}" for h in heldres]
        hp = np.mean([h[f][key].proxy.f1 for h in heldres])
        ht = np.mean([h[f][key].truth.f1 for h in heldres])
        print(f"| {label[f]} | {how} | {name(f, key)} | {pf(tp)} / {pf(tt)} | " + " | ".join(cells)
              + f" | {pf(hp)} / {pf(ht)} |")
    print()
    agree = {f: chosen[f]["truth"] == chosen[f]["proxy"] for f in fam}
    print("Proxy and truth choose the same setting: " + ", ".join(f"{label[f].split(' (')[0]} "
                                                                  f"{'yes' if agree[f] else 'no'}" for f in fam)
          + f". Run time {time.monotonic() - t0:.0f} s.\n")
    print(load_line())


if __name__ == "__main__":
    main()

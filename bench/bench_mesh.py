"""The mesh stage (issue 10): the paper's mode against fast mode on the same clouds, both against the truth.

1. The default lab (12 x 10 m, 90 s walk, seed 100: held out from tuning) colourised with its true poses and
   calibration at 2 cm voxels (~2.2 M points). Paper mode and fast mode end to end, each in a process of its own
   (so that peak memory is that mode's): time per step, peak memory (and Poisson's estimate of it), vertices,
   the Chamfer distance of the simplified mesh to the true scene, blind-spot precision / recall / F1 of the
   simplified mesh against the truth (limrsf.eval.blindspot_truth), and fast mode's ratios to paper mode.
2. Growth with the cloud's size: the same session colourised at 4.5, 3, 2 and 1.4 cm (~0.5, 1, 2, 4 M points),
   both modes; paper mode is skipped where its estimated peak exceeds the memory available (said so).
3. F1 of each blind-spot rule alone and of the default combination against the truth, on the held-out sessions
   (seeds 100-102, fast mode, simplified mesh), and the paper's density rule (both readings of Eq. 6) on paper
   mode's mesh of section 1.
4. `--tune`: the sweep on the tuning sessions (seeds 0-4) that chose the defaults of MeshConfig.

`--quick` checks the script end to end in about three minutes: the same tables on the small room (6 x 5 m, 6 s
walk) colourised at 3 cm (~0.26 M points), one size, rules on seeds 100-101, and paper mode at Poisson depth 10
instead of 13 (said in its heading): its figures are not the benchmark's.

    .venv/bin/python bench/bench_mesh.py [--skip-paper] [--sizes 0.5,1,2,4] [--tune] [--quick]

Sessions and colourised clouds are kept in out/bench/ (a cloud is made again when its session or the fusion
settings change). Prints markdown tables (make bench pastes them into docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common import CACHE, cached_session, load_line, machine_line  # bench/ is on sys.path when run as a script

HELD_OUT = (100, 101, 102)
TUNING = (0, 1, 2, 3, 4)
SIZE_VOXELS_M = {0.5: 0.045, 1.0: 0.03, 2.0: 0.02, 4.0: 0.014}  # target M points -> colourising voxel
MAIN_VOXEL_M = 0.02
BENCH_MEMORY_CAP_GB = 12.0  # the machine is shared: a paper-mode run estimated above this is not started
CLOUDS = CACHE / "mesh-clouds"


@dataclass(frozen=True)
class Plan:
    """What one run measures: the room, the clouds (target M points -> colourising voxel), the seeds."""

    small: bool  # the small room (6 x 5 m) instead of the default lab
    voxels: dict[float, float]  # target M points -> voxel (m)
    main_size: float  # the size of section 1 (and of the rules' clouds)
    rule_seeds: tuple[int, ...]
    paper_depth: int | None = None  # None: the paper's 13 (MeshConfig.poisson_depth)

    @property
    def room(self) -> str:
        return "small room" if self.small else "default lab"


FULL = Plan(False, SIZE_VOXELS_M, 2.0, HELD_OUT)
QUICK = Plan(True, {0.25: 0.03}, 0.25, HELD_OUT[:2], paper_depth=10)


# ---- inputs ----------------------------------------------------------------------------------------------------

def lab_session(seed: int, small: bool = False) -> Path:
    from limrsf.config import Config

    return cached_session(f"{'small' if small else 'lab'}-{seed}", Config(), seed, small)


def lab_cloud(seed: int, voxel_m: float, small: bool = False) -> tuple[Path, Path]:
    """(session, colourised cloud) of the default lab (or the small room) walked with seed `seed`, coloured at
    `voxel_m` with the true poses and calibration; the cloud is kept beside a key of what made it."""
    from limrsf.config import Config
    from limrsf.fusion import colorize_session
    from limrsf.trajectory import read_tum

    session = lab_session(seed, small)
    cfg = Config()
    cfg = dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, voxel_size_m=voxel_m))
    folder = CLOUDS / f"{'small' if small else 'lab'}-{seed}-{round(voxel_m * 1000)}mm"
    cloud = folder / "colored.ply"
    key = json.dumps({"session": (session / "simulation.key").read_text(), "fusion": dataclasses.asdict(cfg.fusion)},
                     sort_keys=True)
    if not cloud.is_file() or not (folder / "cloud.key").is_file() or (folder / "cloud.key").read_text() != key:
        t = time.monotonic()
        gt = session / "gt"
        colorize_session(session, gt / "camera.yaml", gt / "extrinsics.yaml", poses=read_tum(gt / "trajectory.tum"),
                         out=cloud, cfg=cfg, show_progress=False)
        (folder / "cloud.key").write_text(key)
        print(f"colourised {cloud} in {time.monotonic() - t:.0f} s", file=sys.stderr, flush=True)
    return session, cloud


# ---- one mode in its own process -------------------------------------------------------------------------------

def run_mode(cloud: Path, out: Path, paper: bool, depth: int | None = None) -> dict:
    """`mesh_cloud` in a child process (its peak memory is the mode's); the report it wrote. `depth` replaces
    paper mode's Poisson depth (--quick)."""
    code = ("import sys, dataclasses; from limrsf.config import Config; from limrsf.mesh.pipeline import mesh_cloud; "
            "cfg = Config(); d = int(sys.argv[4]); "
            "cfg = dataclasses.replace(cfg, mesh=dataclasses.replace(cfg.mesh, poisson_depth=d)) if d else cfg; "
            "mesh_cloud(sys.argv[1], sys.argv[2], cfg, paper=sys.argv[3] == '1', show_progress=False)")
    t = time.monotonic()
    r = subprocess.run([sys.executable, "-c", code, str(cloud), str(out), "1" if paper else "0", str(depth or 0)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{'paper' if paper else 'fast'} mode failed on {cloud}:\n{r.stderr[-2000:]}")
    report = json.loads((out / "mesh_report.json").read_text())
    report["wall_s"] = time.monotonic() - t  # interpreter start and imports included
    return report


def chamfer_to_scene(mesh_ply: Path, session: Path, samples: int = 200_000) -> dict[str, float]:
    """Accuracy (mean distance of the simplified mesh's surface to the true scene), completeness (mean distance
    of the true surface samples gt/coverage_points.ply to the mesh; blind surface included) and their mean, m."""
    import open3d as o3d

    from limrsf.mesh.io import read_mesh_ply
    from limrsf.ply import read_ply

    def scene_of(v: np.ndarray, t: np.ndarray) -> o3d.t.geometry.RaycastingScene:
        rs = o3d.t.geometry.RaycastingScene()
        rs.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(t.astype(np.uint32)))
        return rs

    m = read_mesh_ply(mesh_ply)
    rng = np.random.default_rng(0)  # area-weighted uniform samples of the mesh's surface
    area = m.face_areas()
    face = rng.choice(len(area), samples, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(samples)), rng.random(samples)
    a, b, c = (m.vertices[m.triangles[face, k]] for k in range(3))
    on_mesh = (1 - r1)[:, None] * a + (r1 * (1 - r2))[:, None] * b + (r1 * r2)[:, None] * c
    sv, sf, _ = read_ply(session / "gt" / "scene.ply")
    truth = scene_of(np.stack([sv["x"], sv["y"], sv["z"]], axis=1), sf)
    acc = truth.compute_distance(o3d.core.Tensor(on_mesh.astype(np.float32))).numpy()
    gv, _, _ = read_ply(session / "gt" / "coverage_points.ply")
    gt_pts = np.stack([gv["x"], gv["y"], gv["z"]], axis=1).astype(np.float32)
    comp = scene_of(m.vertices, m.triangles).compute_distance(o3d.core.Tensor(gt_pts)).numpy()
    return {"accuracy_m": float(acc.mean()), "completeness_m": float(comp.mean()),
            "chamfer_m": float(0.5 * (acc.mean() + comp.mean()))}


def truth_scores(mesh_ply: Path, session: Path, props: tuple[str, ...] = ("blind",)) -> dict[str, object]:
    from limrsf.eval.blindspot_truth import read_blindspot_truth, score_blind_vertices
    from limrsf.mesh.io import read_mesh_ply

    m = read_mesh_ply(mesh_ply)
    truth = read_blindspot_truth(session)
    return {p: score_blind_vertices(m.vertices, m.properties[p] > 0, truth) for p in props if p in m.properties}


# ---- sections --------------------------------------------------------------------------------------------------

def fmt_steps(report: dict) -> str:
    return ", ".join(f"{k} {v:.1f}" for k, v in report["timings_s"].items() if k != "total")


def section_modes(plan: Plan, sizes: list[float], skip_paper: bool, work: Path) -> dict:
    """Sections 1 and 2; returns the main cloud's runs for section 3."""
    from limrsf.config import Config
    from limrsf.mesh.poisson import available_memory_gb, estimate_poisson_memory_gb

    depth = plan.paper_depth or Config().mesh.poisson_depth
    runs: dict[float, dict] = {}
    for size in sizes:
        session, cloud = lab_cloud(plan.rule_seeds[0], plan.voxels[size], plan.small)
        fast = run_mode(cloud, work / f"fast-{size}", paper=False)
        paper = None
        n = fast["counts"]["points_in"]
        extent = None
        if not skip_paper:
            from limrsf.mesh.io import read_cloud

            extent = read_cloud(cloud).extent_m
            need = estimate_poisson_memory_gb(n, depth, extent)
            cap = min(available_memory_gb(), BENCH_MEMORY_CAP_GB)
            if need > cap:
                paper = {"skipped": f"Poisson estimated at {need:.0f} GB, over the {cap:.0f} GB this shared machine "
                                    "gives the bench"}
            else:
                print(f"paper mode on {n:,} points (Poisson depth {depth}): minutes ...", file=sys.stderr, flush=True)
                paper = run_mode(cloud, work / f"paper-{size}", paper=True, depth=plan.paper_depth)
        runs[size] = {"session": session, "cloud": cloud, "fast": fast, "paper": paper, "points": n}

    main_size = plan.main_size if plan.main_size in runs else sizes[-1]
    main = runs[main_size]
    quick = "" if plan.paper_depth is None else f"; --quick: paper mode at Poisson depth {depth}, not 13"
    print(f"### Paper mode and fast mode on the {plan.room} (seed {plan.rule_seeds[0]}, {main['points']:,} points, "
          f"colourised at {plan.voxels[main_size] * 100:.0f} cm{quick})\n")
    print("| | paper mode | fast mode | fast / paper |")
    print("|---|---|---|---|")
    rows = []
    for mode in ("paper", "fast"):
        rep = main[mode]
        if rep is None or "skipped" in rep:
            rows.append(None)
            continue
        out = Path(rep["files"]["mesh_simplified.ply"])
        rep["chamfer"] = chamfer_to_scene(out, main["session"])
        rep["truth"] = truth_scores(out, main["session"])["blind"]
        rows.append(rep)
    p, f = rows

    def cell(rep, fn):
        return fn(rep) if rep is not None else "-"

    def ratio(fn, invert=False):
        if p is None:
            return "-"
        a, b = fn(f), fn(p)
        return f"{(b / a if invert else a / b):.2f}" + (" x faster" if invert else "")

    lines = [
        ("end to end (s)", lambda r: f"{r['timings_s']['total']:.1f}", lambda r: r["timings_s"]["total"], True),
        ("steps (s)", fmt_steps, None, False),
        ("peak memory (GB)", lambda r: f"{r['peak_memory_gb']:.2f}", lambda r: r["peak_memory_gb"], False),
        ("Poisson depth", lambda r: str(r["poisson_depth"]), None, False),
        ("Poisson memory estimate (GB)", lambda r: f"{r['parameters']['poisson_memory_estimate_gb']:.1f}", None, False),
        ("points meshed", lambda r: f"{r['counts']['points_meshed']:,}", None, False),
        ("vertices: Poisson / full / simplified", lambda r: f"{r['counts']['vertices_poisson']:,} / "
         f"{r['counts']['vertices_full']:,} / {r['counts']['vertices_simplified']:,}", None, False),
        ("Chamfer, simplified mesh to scene (mm)", lambda r: f"{1000 * r['chamfer']['chamfer_m']:.1f} (accuracy "
         f"{1000 * r['chamfer']['accuracy_m']:.1f}, completeness {1000 * r['chamfer']['completeness_m']:.1f})",
         lambda r: r["chamfer"]["chamfer_m"], False),
        ("blind spots vs truth: P / R / F1", lambda r: f"{r['truth'].precision:.3f} / {r['truth'].recall:.3f} / "
         f"{r['truth'].f1:.3f}", lambda r: r["truth"].f1, False),
        ("blind share of the surface", lambda r: f"{100 * r['blind_fraction']:.1f} %", None, False),
    ]
    for name, show, value, invert in lines:
        print(f"| {name} | {cell(p, show)} | {cell(f, show)} | {ratio(value, invert) if value else ''} |")
    if p is None:
        print("\n(paper mode not run)")
    print()

    print(f"### Time and peak memory against the cloud's size ({plan.room}, seed {plan.rule_seeds[0]})\n")
    print("| points | voxel | fast: time (s) | fast: peak (GB) | paper: time (s) | paper: peak (GB) | paper: Poisson "
          "estimate (GB) | fast / paper time |")
    print("|---|---|---|---|---|---|---|---|")
    for size, r in runs.items():
        fr, pr = r["fast"], r["paper"]
        if pr is None:
            ptime = ppeak = pest = ratio_s = "not run"
        elif "skipped" in pr:
            ptime, ppeak, pest, ratio_s = f"skipped: {pr['skipped']}", "-", "-", "-"
        else:
            ptime, ppeak = f"{pr['timings_s']['total']:.1f}", f"{pr['peak_memory_gb']:.2f}"
            pest = f"{pr['parameters']['poisson_memory_estimate_gb']:.1f}"
            ratio_s = f"1 / {pr['timings_s']['total'] / fr['timings_s']['total']:.0f}"
        print(f"| {r['points']:,} | {plan.voxels[size] * 100:.1f} cm | {fr['timings_s']['total']:.1f} | "
              f"{fr['peak_memory_gb']:.2f} | {ptime} | {ppeak} | {pest} | {ratio_s} |")
    print()
    return main


def section_rules(plan: Plan, main: dict | None, work: Path) -> None:
    from limrsf.config import BLIND_SPOT_RULES, Config
    from limrsf.eval.blindspot_truth import read_blindspot_truth, score_blind_vertices, score_flag_sets
    from limrsf.mesh.io import read_mesh_ply

    rules = Config().mesh.rules
    seeds = plan.rule_seeds
    print(f"### Blind-spot rules against the truth ({plan.room}, held-out seeds {', '.join(map(str, seeds))}; "
          "fast mode, simplified mesh; P / R / F1)\n")
    props = tuple(f"blind_{r}" for r in BLIND_SPOT_RULES) + ("blind",)
    header = [f"`{p.removeprefix('blind_')}` alone" if p != "blind" else f"default: {rules} + margin" for p in props]
    print("| seed | truly blind | " + " | ".join(header) + " | every vertex flagged (the mesh's cap) |")
    print("|---|---|" + "---|" * (len(props) + 1))

    def cell(s) -> str:
        return f"{s.precision:.2f} / {s.recall:.2f} / {s.f1:.3f}" if s else "-"

    per: dict[str, list] = {p: [] for p in (*props, "cap")}
    for seed in seeds:
        session, cloud = lab_cloud(seed, plan.voxels[plan.main_size], plan.small)
        rep = run_mode(cloud, work / f"rules-{seed}", paper=False)
        m = read_mesh_ply(Path(rep["files"]["mesh_simplified.ply"]))
        truth = read_blindspot_truth(session)
        present = [p for p in props if p in m.properties]  # a rule the cloud can't feed writes no property
        # One pass over the vertex-element pairs for every rule, and the cap (every vertex flagged).
        scores = score_flag_sets(m.vertices, [m.properties[p] > 0 for p in present] + [np.ones(m.n_vertices, bool)],
                                 truth)
        got = dict(zip([*present, "cap"], scores))
        for p in per:
            per[p].append(got.get(p))
        cells = " | ".join(cell(got.get(p)) for p in (*props, "cap"))
        print(f"| {seed} | {100 * truth.blind_fraction:.1f} % | {cells} |")
    means = []
    for p in (*props, "cap"):
        got = [s for s in per[p] if s]
        means.append(f"{np.mean([s.precision for s in got]):.2f} / {np.mean([s.recall for s in got]):.2f} / "
                     f"{np.mean([s.f1 for s in got]):.3f}" if got else "-")
    print("| mean | | " + " | ".join(means) + " |")
    print()
    if main and main.get("paper") and "skipped" not in main["paper"]:
        from limrsf.mesh.blindspots import density_rule

        full = read_mesh_ply(Path(main["paper"]["files"]["mesh_full.ply"]))
        truth = read_blindspot_truth(main["session"])
        d = full.properties["density"]
        thr = Config().mesh.density_threshold
        print(f"Paper mode's densities on its depth-{main['paper']['poisson_depth']} mesh (seed {seeds[0]}): "
              f"{d.min():.2f} to {d.max():.2f}, "
              f"mean {d.mean():.2f} (octree depths). Eq. 6 with {thr} x mean, on the full mesh:\n")
        print("| reading of Eq. 6 | blind vertices | P | R | F1 |")
        print("|---|---|---|---|---|")
        for reading in ("literal", "minmax"):
            flags = density_rule(d, thr, reading)
            s = score_blind_vertices(full.vertices, flags, truth)
            print(f"| {reading} | {int(flags.sum()):,} | {s.precision:.3f} | {s.recall:.3f} | {s.f1:.3f} |")
        print()


def section_tune(work: Path) -> None:
    """The sweep that chose MeshConfig's rule parameters, on the tuning seeds: geometry once per session (fast
    mode), then each rule's threshold, the combination, the margin and the share that carries labels."""
    from limrsf.config import Config
    from limrsf.eval.blindspot_truth import read_blindspot_truth, score_blind_vertices
    from limrsf.mesh.blindspots import combine, estimate_blind_spots, grow, support_distance
    from limrsf.mesh.io import read_cloud
    from limrsf.mesh.normals import estimate_normals, orient_normals_towards_trajectory
    from limrsf.mesh.outliers import remove_statistical_outlier, voxel_down_sample
    from limrsf.mesh.poisson import create_from_point_cloud_poisson, depth_for_cell
    from limrsf.mesh.simplify import simplify_to_vertices, transfer_attributes
    from limrsf.trajectory import read_tum

    m0 = Config().mesh
    data = []
    for seed in TUNING:
        session, cloud = lab_cloud(seed, MAIN_VOXEL_M)
        c = voxel_down_sample(read_cloud(cloud), m0.fast_voxel_size_m)
        c, _ = remove_statistical_outlier(c, m0.outlier_k, m0.outlier_std_ratio)
        n = estimate_normals(c.points, m0.fast_normal_radius_m, m0.normal_max_nn)
        path = read_tum(cloud.with_name("poses.tum")).poses[:, :3, 3]
        c = c.with_normals(orient_normals_towards_trajectory(c.points, n, path))
        mesh = create_from_point_cloud_poisson(c, depth_for_cell(c.extent_m, m0.fast_cell_m, m0.poisson_scale,
                                                                 m0.fast_min_depth, m0.fast_max_depth))
        sup = support_distance(mesh.vertices, c.points)
        mesh, sup = mesh.keep_vertices(sup <= m0.prune_distance_m), sup[sup <= m0.prune_distance_m]
        v, t = simplify_to_vertices(mesh, m0.target_vertices, m0.vertex_tolerance, "fast-simplification")
        data.append((read_blindspot_truth(session), c, mesh, sup, v, t))

    def score(m, rules, margin):
        out = []
        for truth, c, mesh, sup, v, t in data:
            flags, _ = estimate_blind_spots(mesh, c, m, sup)
            full = mesh.with_properties(blind=grow(mesh.vertices, combine(flags, rules, mesh.n_vertices), margin))
            s = transfer_attributes(full, v, t, m.blind_share)
            out.append(score_blind_vertices(s.vertices, s.properties["blind"], truth))
        return [np.mean([getattr(s, k) for s in out]) for k in ("precision", "recall", "f1")]

    print(f"### Tuning sweep (seeds {', '.join(map(str, TUNING))}; simplified mesh; mean P / R / F1)\n")
    print("| rule, parameter | value | P | R | F1 |")
    print("|---|---|---|---|---|")
    R = dataclasses.replace
    sweeps = [
        ("support", "support_tolerance_m", (0.03, 0.05, 0.08, 0.1, 0.15)),
        ("sampling", "min_returns_per_m2", (1000.0, 2000.0, 4000.0, 8000.0)),
        ("sampling", "sampling_cell_m", (0.05, 0.1, 0.15)),
        ("holes", "hole_rim_m", (0.1, 0.25, 0.4)),
        ("density", "density_threshold", (0.3, 0.6, 0.9)),
        ("views", "min_view_count", (0.5, 1.0, 2.0)),
    ]
    for rule, key, values in sweeps:
        for val in values:
            p, r, f = score(R(m0, **{key: val}), (rule,), 0.0)
            print(f"| {rule}: {key} | {val:g} | {p:.3f} | {r:.3f} | {f:.3f} |")
    for rules in (("support",), ("support", "sampling"), ("support", "sampling", "holes"),
                  ("support", "sampling", "holes", "density"), ("support", "sampling", "holes", "views")):
        p, r, f = score(m0, rules, 0.0)
        print(f"| union | {'+'.join(rules)} | {p:.3f} | {r:.3f} | {f:.3f} |")
    default = tuple(m0.rules.split(","))
    for margin in (0.0, 0.1, 0.2, 0.3):
        p, r, f = score(m0, default, margin)
        print(f"| margin: blind_grow_m | {margin:g} | {p:.3f} | {r:.3f} | {f:.3f} |")
    for share in (0.1, 0.25, 0.5):
        p, r, f = score(R(m0, blind_share=share), default, m0.blind_grow_m)
        print(f"| labels: blind_share | {share:g} | {p:.3f} | {r:.3f} | {f:.3f} |")
    print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--skip-paper", action="store_true", help="fast mode only (paper mode takes minutes and ~9 GB)")
    ap.add_argument("--sizes", default="0.5,1,2,4", help="cloud sizes in M points, of 0.5, 1, 2, 4")
    ap.add_argument("--tune", action="store_true", help="print the tuning sweep (seeds 0-4) instead")
    ap.add_argument("--quick", action="store_true",
                    help="a check of the script in minutes: the small room, one size, paper mode at depth 10")
    args = ap.parse_args()
    plan = QUICK if args.quick else FULL
    sizes = list(plan.voxels) if args.quick else [float(s) for s in args.sizes.split(",")]
    if not set(sizes) <= set(plan.voxels):
        ap.error(f"--sizes: each of {', '.join(f'{k:g}' for k in plan.voxels)}")
    print(machine_line() + "\n")
    with tempfile.TemporaryDirectory(prefix="bench-mesh-") as tmp:
        work = Path(tmp)
        if args.tune:
            section_tune(work)
        else:
            main_run = section_modes(plan, sizes, args.skip_paper, work)
            section_rules(plan, main_run, work)
    print(load_line())


if __name__ == "__main__":
    main()

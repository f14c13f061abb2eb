"""Benchmark of the eval stage's speed targets (issue 11), each as a ratio to its target in the same run.

- Eq. 11-15 (`limrsf.eval.blindspot_metrics.evaluate_blindspots`) on a 5 M-point cloud and a 150,000-vertex mesh:
  target < 15 s on 2 cores; against a straightforward per-point implementation (a Python loop over points, one
  cKDTree query each for Eq. 11 and one for Eq. 13) on a 100k subset of the same cloud, as a throughput ratio
  (the subset's points are queried against the whole cloud, so each does the same work; their counts must equal
  ours).
- Rendering a 1440 x 1080 view (the simulated Blackfly S) of a 150,000-vertex mesh (`limrsf.eval.render`):
  target < 2 s; the first view includes the camera's pixel rays, the later ones reuse them.
- The audit report of the demo (`limrsf eval report` on what `limrsf demo` writes, the default 6 x 5 m room):
  target < 30 s; the demo is run first into out/bench/demo when its outputs are missing (not timed).

The data: a 12 x 10 x 3 m lab (floor, ceiling, walls, six boxes) sampled at the same density everywhere but in 40
sparse patches (15 % of the points kept), about 13,000 points per m^2 (a paper-like unvoxelised scan: its room's
2.2 M points), 5 mm noise; the mesh is a grid on the same surfaces, vertices in the patches blind.

    .venv/bin/python bench/bench_eval.py [--points 5000000] [--vertices 150000] [--subset 100000] [--views 3]
        [--skip-report]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from common import CACHE, load_line, machine_line  # bench/ is on sys.path when run as a script

ROOM = (12.0, 10.0, 3.0)
BOXES = [((2, 2, 0), (1.2, 0.8, 0.9)), ((8, 3, 0), (0.6, 0.6, 1.8)), ((5, 7, 0), (2.0, 1.0, 0.75)),
         ((10, 8, 0), (1.0, 1.5, 1.2)), ((3, 8.5, 0), (0.5, 0.5, 2.2)), ((7, 1, 0), (1.5, 0.5, 1.0))]


def rectangles() -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(origin, edge u, edge v) of every surface of the lab, metres, Z up."""
    L, W, H = ROOM
    o, ex, ey, ez = np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0])
    rects = [(o, L * ex, W * ey), (H * ez, L * ex, W * ey), (o, L * ex, H * ez), (W * ey, L * ex, H * ez),
             (o, W * ey, H * ez), (L * ex, W * ey, H * ez)]
    for (x, y, _), (a, b, h) in BOXES:
        p = np.array([x, y, 0.0])
        rects += [(p + h * ez, a * ex, b * ey), (p, a * ex, h * ez), (p + b * ey, a * ex, h * ez),
                  (p, b * ey, h * ez), (p + a * ex, b * ey, h * ez)]
    return rects


def areas(rects) -> np.ndarray:
    return np.array([np.linalg.norm(np.cross(u, v)) for _, u, v in rects])


def sparse_patches(rng: np.random.Generator, n: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """Centres (n, 3) on the surfaces and radii (n,) of the sparse patches."""
    rects = rectangles()
    a = areas(rects)
    k = rng.choice(len(rects), n, p=a / a.sum())
    s = rng.random((n, 2))
    centres = np.array([rects[i][0] + s[j, 0] * rects[i][1] + s[j, 1] * rects[i][2] for j, i in enumerate(k)])
    return centres, rng.uniform(0.3, 1.0, n)


def in_patches(p: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    from scipy.spatial import cKDTree

    d, i = cKDTree(centres).query(p, k=4, workers=-1)
    return (d < radii[i]).any(axis=1)


def make_cloud(n: int, rng: np.random.Generator, patches) -> np.ndarray:
    """About n points on the lab's surfaces, thinned to 15 % in the patches, 5 mm noise."""
    rects = rectangles()
    a = areas(rects)
    keep_share = 1.0  # draw enough that about n remain after thinning
    out, total = [], 0
    while total < n:
        m = int((n - total) * 1.25 * keep_share) + 1000
        k = rng.choice(len(rects), m, p=a / a.sum())
        s = rng.random((m, 2))
        o = np.array([r[0] for r in rects])[k]
        u = np.array([r[1] for r in rects])[k]
        v = np.array([r[2] for r in rects])[k]
        p = o + s[:, :1] * u + s[:, 1:] * v + rng.normal(0, 0.005, (m, 3))
        keep = ~in_patches(p, *patches) | (rng.random(m) < 0.15)
        out.append(p[keep])
        total += int(keep.sum())
    return np.concatenate(out)[:n]


def make_mesh(n_vertices: int, patches):
    """A grid mesh on the lab's surfaces with about n_vertices vertices; blind in the patches; a colour pattern."""
    from limrsf.mesh.types import Mesh

    rects = rectangles()
    a = areas(rects)
    verts, tris, base = [], [], 0
    for (o, u, v), ar in zip(rects, a):
        nodes = max(4.0, n_vertices * ar / a.sum())
        ratio = np.linalg.norm(u) / np.linalg.norm(v)
        nu, nv = max(2, int(round(np.sqrt(nodes * ratio)))), max(2, int(round(np.sqrt(nodes / ratio))))
        su, sv = np.meshgrid(np.linspace(0, 1, nu), np.linspace(0, 1, nv), indexing="ij")
        verts.append(o + su.reshape(-1, 1) * u + sv.reshape(-1, 1) * v)
        i = np.arange(nu - 1)[:, None] * nv + np.arange(nv - 1)[None, :]
        i = i.ravel() + base
        tris.append(np.concatenate([np.stack([i, i + nv, i + nv + 1], 1), np.stack([i, i + nv + 1, i + 1], 1)]))
        base += nu * nv
    vert = np.concatenate(verts)
    checker = ((np.floor(vert[:, 0] / 0.5) + np.floor(vert[:, 1] / 0.5) + np.floor(vert[:, 2] / 0.5)) % 2)[:, None]
    colors = np.where(checker > 0, [200, 190, 170], [90, 110, 140]).astype(np.uint8)
    blind = in_patches(vert, *patches)
    return Mesh(vert, np.concatenate(tris), colors, {"blind": blind})


def per_point(points: np.ndarray, idx: np.ndarray, blind_vertices: np.ndarray, r: float, r_m: float):
    """The straightforward way: a Python loop over the points at `idx`, one tree query each (Eq. 11, Eq. 13)."""
    from scipy.spatial import cKDTree

    t = time.perf_counter()
    tree, btree = cKDTree(points), cKDTree(blind_vertices)
    build = time.perf_counter() - t
    rho = np.empty(len(idx), np.int64)
    mapped = np.empty(len(idx), bool)
    t, c = time.perf_counter(), time.process_time()
    for k, i in enumerate(idx):
        rho[k] = len(tree.query_ball_point(points[i], r))
        mapped[k] = len(btree.query_ball_point(points[i], r_m)) > 0
    return rho, mapped, build, time.perf_counter() - t, time.process_time() - c


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=5_000_000)
    ap.add_argument("--vertices", type=int, default=150_000)
    ap.add_argument("--subset", type=int, default=100_000)
    ap.add_argument("--views", type=int, default=3)
    ap.add_argument("--skip-report", action="store_true", help="do not time the demo's audit report")
    args = ap.parse_args()
    print(machine_line())
    from limrsf.config import Config
    from limrsf.eval.blindspot_metrics import evaluate_blindspots
    from limrsf.eval.neighbours import backend

    cfg = Config().eval
    rng = np.random.default_rng(0)
    patches = sparse_patches(rng)
    t = time.perf_counter()
    pts = make_cloud(args.points, rng, patches)
    mesh = make_mesh(args.vertices, patches)
    print(f"data: {len(pts):,} points ({len(pts) / areas(rectangles()).sum():,.0f} per m^2), mesh "
          f"{mesh.n_vertices:,} vertices / {mesh.n_triangles:,} faces, {int(mesh.properties['blind'].sum()):,} blind "
          f"(made in {time.perf_counter() - t:.1f} s)", file=sys.stderr)
    blind = mesh.properties["blind"]
    r, P, r_m = cfg.density_radius_m, cfg.percentile, cfg.mapping_radius_m

    evaluate_blindspots(pts[:20_000], mesh.vertices, blind, r, P, r_m)  # compile / load the kernel first
    t, c = time.perf_counter(), time.process_time()
    m, sets = evaluate_blindspots(pts, mesh.vertices, blind, r, P, r_m)
    ours, ours_cpu = time.perf_counter() - t, time.process_time() - c

    idx = rng.choice(len(pts), args.subset, replace=False)
    rho_b, mapped_b, build_b, loop_b, loop_cpu = per_point(pts, idx, mesh.vertices[blind], r, r_m)
    same = bool(np.array_equal(rho_b, sets.density[idx]) and np.array_equal(mapped_b, sets.mapped[idx]))
    per_point_5m = build_b + loop_b * len(pts) / len(idx)

    print()
    print(f"Eq. 11-15, r {r:g} m, P {P:g}, r_m {r_m:g} m ({backend()}); mean rho {sets.density.mean():.0f} points, "
          f"T {m.threshold:.1f}; TP {m.tp:,} FP {m.fp:,} FN {m.fn:,}, IoU {m.iou:.4f} F1 {m.f1:.4f}")
    print()
    print("| measurement | seconds | CPU seconds (all threads) | target | ratio to target |")
    print("|---|---:|---:|---:|---:|")
    print(f"| Eq. 11-15, {len(pts):,} points, {mesh.n_vertices:,}-vertex mesh | {ours:.2f} | {ours_cpu:.2f} | 15 | "
          f"{ours / 15:.2f} |")
    print(f"| per-point loop, {len(idx):,} points (trees built in {build_b:.1f} s) | {loop_b:.2f} | {loop_cpu:.2f} | | |")
    print(f"| per-point loop extrapolated to {len(pts):,} points | {per_point_5m:.0f} | | | |")
    print()
    cpu_ratio = (loop_cpu / len(idx)) / (ours_cpu / len(pts))
    print(f"per-point loop / ours, same points: {per_point_5m / ours:.0f} x faster by wall clock "
          f"({loop_b / len(idx) * 1e6:.1f} us vs {ours / len(pts) * 1e6:.2f} us per point), {cpu_ratio:.0f} x by CPU "
          f"time ({loop_cpu / len(idx) * 1e6:.1f} us vs {ours_cpu / len(pts) * 1e6:.2f} us per point); the per-point "
          f"counts equal ours on the subset: {same}")

    from limrsf.datasets.camera_sim import blackfly_s_model
    from limrsf.eval.render import render_mesh
    from limrsf.transforms import make_transform

    cam = blackfly_s_model(Config().camera)
    times, cpu = [], []
    rays = None
    for k in range(args.views):
        yaw = np.radians(30 + 100 * k)
        fwd = np.array([np.cos(yaw), np.sin(yaw), -0.15])
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        R = np.stack([right, np.cross(fwd, right), fwd], axis=1)  # camera x right, y down, z forward
        T = make_transform(R, np.array([6.0, 5.0, 1.6]))
        t, c = time.perf_counter(), time.process_time()
        if rays is None:
            from limrsf.datasets.camera_sim import camera_rays
            from limrsf.datasets.sim_room import PIXEL_RAY_GRID_STEP

            rays = camera_rays(cam, PIXEL_RAY_GRID_STEP)
            first_rays = time.perf_counter() - t
        view = render_mesh(mesh, cam, T, highlight=True, alpha=0.7, blind_alpha=0.5, pixel_rays=rays)
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
        assert view.mask.mean() > 0.95
    print()
    print("| render | seconds | CPU seconds (all threads) | target | ratio to target |")
    print("|---|---:|---:|---:|---:|")
    print(f"| {cam.width} x {cam.height}, {mesh.n_vertices:,} vertices, first view (pixel rays "
          f"{first_rays:.2f} s) | {times[0]:.2f} | {cpu[0]:.2f} | 2 | {times[0] / 2:.2f} |")
    if len(times) > 1:
        later, later_cpu = float(np.median(times[1:])), float(np.median(cpu[1:]))
        print(f"| the same camera, later views (median of {len(times) - 1}) | {later:.2f} | {later_cpu:.2f} | 2 | "
              f"{later / 2:.2f} |")
    if not args.skip_report:
        report_row()
    print()
    print(load_line())


def report_row() -> None:
    """Time `limrsf eval report` on the demo's output folder (the demo run first if its outputs are missing)."""
    from limrsf.config import Config
    from limrsf.demo import run_demo
    from limrsf.eval.report import run_report

    out = CACHE / "demo"
    if not ((out / "colored.ply").is_file() and (out / "mesh" / "mesh_full.ply").is_file()):
        t = time.monotonic()
        run_demo(out, Config(), show_progress=False)
        print(f"demo written to {out} in {time.monotonic() - t:.0f} s", file=sys.stderr, flush=True)
    t, c = time.perf_counter(), time.process_time()
    rep = run_report(out, out / "report.html", Config())
    sec, cpu = time.perf_counter() - t, time.process_time() - c
    print()
    print("| audit report | seconds | CPU seconds (all threads) | target | ratio to target |")
    print("|---|---:|---:|---:|---:|")
    print(f"| `limrsf eval report` of the demo ({', '.join(rep.sections)}; {len(rep.sections)} sections) | {sec:.2f} | "
          f"{cpu:.2f} | 30 | {sec / 30:.2f} |")


if __name__ == "__main__":
    main()

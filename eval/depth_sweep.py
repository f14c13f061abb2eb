"""The Poisson-depth sweep of the blind-spot evaluation (issue 11, item 3): each depth is a new mesh.

The cloud is prepared once as the mesh stage prepares it (paper mode: statistical outlier removal, normals in
`mesh.normal_radius_m` facing the sensor; fast mode: the voxel filter first and `mesh.fast_normal_radius_m`), then
for each depth:

- Poisson (limrsf.mesh.poisson, its memory estimate checked first: a depth that would not fit is refused with a
  MeshError before any depth runs);
- the paper's detector: Eq. 6 on the full, unpruned mesh (`mesh.density_threshold` x mean of the densities read
  as `mesh.density_reading`, min-max normalised by default), scored against the proxy (Eq. 11-15 at
  `eval.percentile`, `eval.mapping_radius_m`) and, with a truth, against it (limrsf.eval.blindspot_truth, on the
  mesh's vertices);
- optionally fast mode's detector on the same Poisson surface: pruned to `mesh.prune_distance_m` of the cloud,
  the union of `mesh.rules`, grown by `mesh.blind_grow_m`; scored the same way;
- `sweep_blindspots` on the paper detector's mesh: P, r_m and the density threshold at this depth (the
  threshold sweep at every depth is the depth x threshold grid of the detector).

Eq. 11 is computed once for the whole sweep. Meshes are full (not simplified): the depth's effect is on them.
Frames: the cloud, the meshes and the truth in one map frame, metres.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from limrsf.config import Config, MeshConfig
from limrsf.eval.blindspot_metrics import evaluate_blindspots, point_density
from limrsf.eval.blindspot_truth import BlindSpotTruth, score_blind_vertices
from limrsf.eval.sweeps import DENSITY_THRESHOLDS, MAPPING_RADII_M, PERCENTILES, SweepPoint, sweep_blindspots
from limrsf.mesh.blindspots import combine, density_rule, estimate_blind_spots, grow, parse_rules, support_distance
from limrsf.mesh.normals import estimate_normals, orient_normals_towards_free_space, orient_normals_towards_trajectory
from limrsf.mesh.outliers import remove_statistical_outlier, voxel_down_sample
from limrsf.mesh.poisson import check_memory, create_from_point_cloud_poisson
from limrsf.mesh.types import Cloud, Mesh

DEPTHS = (7, 8, 9, 10)  # the small room (6 x 5 m): 5 to 0.7 cm cells, 50 k to 540 k vertices, < 1 GB


@dataclass(frozen=True)
class DepthPoint:
    """One Poisson depth: the mesh's size, Poisson's time (s) and memory estimate (GB), the paper detector
    (`paper`, parameter "poisson_depth"), fast mode's detector on the same surface (`fast`, or None), the
    sweeps of P, r_m and the threshold on this mesh, and the mesh itself when kept."""

    depth: int
    vertices: int
    triangles: int
    poisson_s: float
    memory_estimate_gb: float
    paper: SweepPoint
    fast: SweepPoint | None
    sweep: list[SweepPoint]
    mesh: Mesh | None = None  # the paper detector's mesh (with `blind` and `density`), if keep_meshes

    def as_dict(self) -> dict[str, Any]:
        return {"depth": self.depth, "vertices": self.vertices, "triangles": self.triangles,
                "poisson_s": self.poisson_s, "memory_estimate_gb": self.memory_estimate_gb,
                "paper": self.paper.as_dict(), "fast": None if self.fast is None else self.fast.as_dict(),
                "sweep": [s.as_dict() for s in self.sweep]}


def prepare_cloud(cloud: Cloud, m: MeshConfig, paper: bool = True, sensor_path: np.ndarray | None = None) -> Cloud:
    """The cloud as `limrsf mesh` meshes it: filtered (paper: outlier removal; fast: voxel filter, then outlier
    removal) and with normals facing the sensor positions `sensor_path` (K, 3), else the cloud's own normals,
    else the room's free space (limrsf.mesh.pipeline's order)."""
    if not paper:
        cloud = voxel_down_sample(cloud, m.fast_voxel_size_m)
    cloud, _ = remove_statistical_outlier(cloud, m.outlier_k, m.outlier_std_ratio)
    if cloud.normals is not None and sensor_path is None:
        return cloud
    n = estimate_normals(cloud.points, m.normal_radius_m if paper else m.fast_normal_radius_m, m.normal_max_nn)
    if sensor_path is not None:
        return cloud.with_normals(orient_normals_towards_trajectory(cloud.points, n, sensor_path))
    return cloud.with_normals(orient_normals_towards_free_space(cloud.points, n)[0])


def fast_detector(mesh: Mesh, cloud: Cloud, m: MeshConfig) -> Mesh:
    """Fast mode's blind vertices on a Poisson surface of `cloud`: the mesh pruned to `prune_distance_m`, with
    `blind` = the union of `m.rules` grown by `blind_grow_m` (as limrsf.mesh.pipeline's prune and label steps)."""
    support = support_distance(mesh.vertices, cloud.points)
    keep = support <= m.prune_distance_m
    pruned = mesh.keep_vertices(keep)
    flags, _ = estimate_blind_spots(pruned, cloud, m, support[keep])
    blind = grow(pruned.vertices, combine(flags, parse_rules(m.rules), pruned.n_vertices), m.blind_grow_m)
    return pruned.with_properties(blind=blind)


def _point(points: np.ndarray, rho: np.ndarray, mesh: Mesh, blind: np.ndarray, depth: int, cfg: Config,
           truth: BlindSpotTruth | None) -> SweepPoint:
    e = cfg.eval
    proxy, _ = evaluate_blindspots(points, mesh.vertices, blind, e.density_radius_m, e.percentile,
                                   e.mapping_radius_m, density=rho)
    score = None if truth is None else score_blind_vertices(mesh.vertices, blind, truth)
    return SweepPoint("poisson_depth", float(depth), proxy, score)


def sweep_poisson_depth(cloud: Cloud, depths=DEPTHS, cfg: Config | None = None, truth: BlindSpotTruth | None = None,
                        sensor_path: np.ndarray | None = None, paper: bool = True, fast_rules: bool = True,
                        percentiles=PERCENTILES, mapping_radii=MAPPING_RADII_M,
                        density_thresholds=DENSITY_THRESHOLDS, pr_depths=None, keep_meshes: bool = False,
                        on_depth=None) -> list[DepthPoint]:
    """The sweep of the module docstring over `depths` for `cloud` (map frame, metres; its points are the P of
    Eq. 11-15), with the sensor positions `sensor_path` (K, 3) to orient normals by. `pr_depths`: the depths that
    sweep P and r_m too (None: all; G does not depend on the mesh, so one depth is often enough).
    `on_depth(DepthPoint)` is called after each depth (progress). MeshError (before any Poisson run) for a depth
    whose estimated memory exceeds `mesh.max_memory_gb` (0: the memory available)."""
    cfg = cfg or Config()
    m, e = cfg.mesh, cfg.eval
    points = cloud.points
    prepared = prepare_cloud(cloud, m, paper, sensor_path)
    need = {int(d): check_memory(len(prepared), int(d), prepared.extent_m, m.poisson_scale, m.max_memory_gb)
            for d in depths}
    rho = point_density(points, e.density_radius_m)  # Eq. 11, once for every depth
    out = []
    for d in need:
        t = time.monotonic()
        mesh = create_from_point_cloud_poisson(prepared, d, m.poisson_scale)
        dt = time.monotonic() - t
        blind = density_rule(mesh.properties["density"], m.density_threshold, m.density_reading)
        mesh = mesh.with_properties(blind=blind)
        fast = None
        if fast_rules:
            fm = fast_detector(mesh, prepared, m)
            fast = _point(points, rho, fm, fm.properties["blind"], d, cfg, truth)
        pr = pr_depths is None or d in pr_depths
        sweep = sweep_blindspots(points, mesh, cfg, truth, percentiles if pr else (), mapping_radii if pr else (),
                                 density_thresholds, density=rho)
        paper_point = _point(points, rho, mesh, blind, d, cfg, truth)
        p = DepthPoint(d, mesh.n_vertices, mesh.n_triangles, dt, need[d], paper_point, fast, sweep,
                       mesh if keep_meshes else None)
        if on_depth is not None:
            on_depth(p)
        out.append(p)
    return out

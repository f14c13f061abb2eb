"""`limrsf mesh`: a point cloud -> Poisson mesh with blind spots highlighted -> simplified mesh for the headset.

Named steps (each timed in the report): read, filter, normals, poisson, prune (fast mode), blind spots,
simplify, write. Two modes:

- paper (`paper=True`): the paper's Sec. 3.2 / 4.3 exactly: statistical outlier removal (k 20, std ratio 2.0),
  normals in a 0.5 m radius, Poisson depth 13 with densities, blind where density < 0.3 x mean (Eq. 6, read as
  `mesh.density_reading`), quadric decimation (Open3D) to 10,000 vertices via the paper's ~150,000.
- fast (the default): a voxel filter matched to the sensor noise, then the same outlier removal; normals in a
  small radius; the Poisson depth whose finest cell is `fast_cell_m` for the cloud's extent; surface farther
  than `prune_distance_m` from every input point removed; blind = the union of `mesh.rules`; fast-simplification.

Normals face the sensor: along the trajectory given, else `poses.tum` beside the cloud (what `limrsf colorize`
writes), else the cloud's own normals, else the room's free space (limrsf.mesh.normals).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import resource
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from limrsf import __version__
from limrsf.config import Config, MeshConfig, config_to_dict
from limrsf.errors import ConfigError, MeshError, OutputError, naming
from limrsf.fileio import write_text
from limrsf.mesh.blindspots import RULES, combine, estimate_blind_spots, grow, parse_rules, support_distance
from limrsf.mesh.glb import highlight_colors, write_glb
from limrsf.mesh.io import file_digest, read_cloud, write_mesh_ply
from limrsf.mesh.normals import estimate_normals, orient_normals_towards_free_space, orient_normals_towards_trajectory
from limrsf.mesh.outliers import remove_statistical_outlier, voxel_down_sample
from limrsf.mesh.poisson import check_memory, create_from_point_cloud_poisson, depth_for_cell
from limrsf.mesh.simplify import simplify_to_vertices, transfer_attributes
from limrsf.mesh.types import Cloud, Mesh
from limrsf.trajectory import Trajectory, read_tum

OUTPUTS = ("mesh_full.ply", "mesh_highlighted.ply", "mesh_simplified.ply", "mesh_simplified.glb", "mesh_report.json")
TRAJECTORY_BESIDE = "poses.tum"
LONG_DEPTH = 11  # Poisson at this depth or more on LONG_POINTS or more runs for minutes: said before it starts
LONG_POINTS = 100_000


@dataclass
class MeshResult:
    """What `mesh_cloud` made: counts, per-step timings (s), blind shares, the files written."""

    out_dir: Path
    mode: str  # "paper" or "fast"
    input_path: Path | None  # None: a cloud given in memory (`limrsf live`'s map snapshots)
    input_digest: str | None
    counts: dict[str, int]
    timings_s: dict[str, float]
    blind_fraction: float  # blind share of the full mesh's area (the rules in `blind`)
    blind_fraction_per_rule: dict[str, float]  # each rule's share of the full mesh's area
    blind_fraction_simplified: float
    poisson_depth: int
    normals_from: str
    parameters: dict[str, Any]
    peak_memory_gb: float
    files: dict[str, Path] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    simplified: Mesh | None = field(default=None, repr=False)  # mesh_simplified.ply's mesh, without reading it back

    def summary_lines(self) -> list[str]:
        """What was made, for stdout (the warnings are in `warnings`: the command prints them on stderr)."""
        c = self.counts
        lines = [
            f"{self.out_dir}: {self.mode} mode, {c['vertices_full']:,} vertices ({c['triangles_full']:,} triangles) "
            f"-> {c['vertices_simplified']:,} for the headset; blind {100 * self.blind_fraction:.1f} % of the surface "
            f"({', '.join(self.parameters['blind_rules'])})",
            f"  {c['points_in']:,} points in, {c['points_meshed']:,} meshed ({c['outliers_removed']:,} outliers "
            f"removed); Poisson depth {self.poisson_depth}; normals {self.normals_from}",
            "  per rule: " + ", ".join(f"{r} {100 * f:.1f} %" for r, f in self.blind_fraction_per_rule.items()),
            "  " + ", ".join(f"{k} {v:.1f} s" for k, v in self.timings_s.items())
            + f"; peak memory {self.peak_memory_gb:.1f} GB",
        ]
        return lines

    def report(self) -> dict[str, Any]:
        """mesh_report.json / --json: flat keys first (design.md), then the details."""
        return {
            "mode": self.mode, "timings_s": self.timings_s,
            "vertices_full": self.counts["vertices_full"], "triangles_full": self.counts["triangles_full"],
            "vertices_simplified": self.counts["vertices_simplified"],
            "triangles_simplified": self.counts["triangles_simplified"],
            "blind_fraction": self.blind_fraction, "blind_fraction_per_rule": self.blind_fraction_per_rule,
            "blind_fraction_simplified": self.blind_fraction_simplified,
            "parameters": self.parameters, "poisson_depth": self.poisson_depth, "normals_from": self.normals_from,
            "counts": self.counts, "peak_memory_gb": self.peak_memory_gb,
            "input": {"path": None if self.input_path is None else str(self.input_path), "digest": self.input_digest},
            "files": {k: str(v) for k, v in self.files.items()}, "warnings": self.warnings,
            "limrsf_version": __version__,
        }


def peak_memory_gb() -> float:
    """This process's peak resident memory, GB. VmHWM, not ru_maxrss: Linux carries ru_maxrss across exec, so a
    child of a big parent (the bench, a notebook) would report the parent's size as its own."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024**2  # kB
    except (OSError, ValueError, IndexError):
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2  # KiB on Linux


def _area_share(mesh: Mesh, flags: np.ndarray) -> float:
    area = mesh.vertex_areas()
    return float(area[flags].sum() / max(area.sum(), 1e-12))


class _Steps:
    """Times the named steps and reports each on stderr when asked."""

    def __init__(self, show: bool) -> None:
        self.show, self.timings = show, {}
        self._name, self._t0 = "", 0.0

    def title(self, text: str) -> None:
        if self.show:
            print(text, file=sys.stderr, flush=True)

    def say(self, text: str) -> None:
        if self.show:
            print(f"  {self._name:<12} {text}", file=sys.stderr, flush=True)

    def start(self, name: str, text: str = "") -> None:
        self._name, self._t0 = name, time.monotonic()
        if text:
            self.say(text)

    def done(self, text: str = "") -> None:
        self.timings[self._name] = self.timings.get(self._name, 0.0) + time.monotonic() - self._t0
        self.say(f"{text}{'; ' if text else ''}{self.timings[self._name]:.1f} s")


class _Warnings(list):
    """The run's warnings, each also passed to `on_warning` as it is found (so that one shows before an error
    that follows it, e.g. a cloud in millimetres that then meshes to nothing)."""

    def __init__(self, on_warning: Callable[[str], None] | None) -> None:
        super().__init__()
        self._on = on_warning

    def append(self, text: str) -> None:
        super().append(text)
        if self._on is not None:
            self._on(text)

    def extend(self, texts: Iterable[str]) -> None:
        for t in texts:
            self.append(t)


def _trajectory(trajectory: str | Path | Trajectory | None, cloud_path: Path | None
                ) -> tuple[Trajectory | None, str, Path | None]:
    """The trajectory to orient normals by, how to name it, and its file."""
    if isinstance(trajectory, Trajectory):
        return trajectory, "the trajectory given", None
    if trajectory is not None:
        return read_tum(trajectory), f"the trajectory {trajectory}", Path(trajectory)
    beside = cloud_path.with_name(TRAJECTORY_BESIDE) if cloud_path is not None else None
    if beside is not None and beside.is_file():
        return read_tum(beside), f"the trajectory {beside} (beside the cloud)", beside
    return None, "", None


def _orient(cloud: Cloud, traj: Trajectory | None, traj_name: str, radius_m: float, max_nn: int,
            warnings: list[str]) -> tuple[Cloud, str]:
    if cloud.normals is not None and traj is None:
        return cloud, "from the cloud"
    normals = estimate_normals(cloud.points, radius_m, max_nn)
    if traj is not None:
        return cloud.with_normals(orient_normals_towards_trajectory(cloud.points, normals, traj.poses[:, :3, 3])), \
            f"towards {traj_name}"
    normals, ok = orient_normals_towards_free_space(cloud.points, normals)
    if not ok:
        warnings.append("no free space inside the cloud's bounding box to orient normals towards (not a room "
                        "scanned from inside?): give the trajectory (--trajectory)")
    return cloud.with_normals(normals), "towards the room's free space (no trajectory)"


def _filter(cloud: Cloud, m: MeshConfig, paper: bool, steps: _Steps) -> tuple[Cloud, int]:
    steps.start("filter")
    if not paper:
        cloud = voxel_down_sample(cloud, m.fast_voxel_size_m)
    kept, removed = remove_statistical_outlier(cloud, m.outlier_k, m.outlier_std_ratio) if m.outlier_k > 0 \
        else (cloud, 0)
    steps.done(f"{len(kept):,} points ({removed:,} outliers removed)")
    return kept, removed


def _reconstruct(cloud: Cloud, m: MeshConfig, paper: bool, steps: _Steps) -> tuple[Mesh, int, float]:
    depth = m.poisson_depth if paper else depth_for_cell(cloud.extent_m, m.fast_cell_m, m.poisson_scale,
                                                          m.fast_min_depth, m.fast_max_depth)
    need = check_memory(len(cloud), depth, cloud.extent_m, m.poisson_scale, m.max_memory_gb)
    steps.start("poisson", f"depth {depth} on {len(cloud):,} points, about {need:.1f} GB"
                + (": this runs for minutes" if depth >= LONG_DEPTH and len(cloud) >= LONG_POINTS else ""))
    mesh = create_from_point_cloud_poisson(cloud, depth, m.poisson_scale, threads=m.poisson_threads)
    steps.done(f"{mesh.n_vertices:,} vertices")
    return mesh, depth, need


def _prune(mesh: Mesh, cloud: Cloud, m: MeshConfig, steps: _Steps) -> tuple[Mesh, np.ndarray]:
    """Fast mode: Poisson surface farther than `prune_distance_m` from every point removed; the kept vertices'
    distances to the cloud."""
    steps.start("prune")
    support = support_distance(mesh.vertices, cloud.points)
    keep = support <= m.prune_distance_m
    mesh, support = mesh.keep_vertices(keep), support[keep]
    if mesh.n_triangles == 0:
        raise MeshError(f"no Poisson surface lies within {m.prune_distance_m} m of the cloud's points "
                        "(mesh.prune_distance_m)")
    steps.done(f"{int((~keep).sum()):,} vertices farther than {m.prune_distance_m} m from every point removed")
    return mesh, support


def _label(mesh: Mesh, cloud: Cloud, m: MeshConfig, rules: tuple[str, ...], paper: bool, steps: _Steps,
           warnings: list[str], support: np.ndarray | None = None) -> tuple[Mesh, dict[str, float]]:
    """The mesh with `blind` and every rule's flags (`blind_<rule>`), and each rule's share of its area."""
    steps.start("blind spots")
    flags, notes = estimate_blind_spots(mesh, cloud, m, support)
    warnings.extend(f"blind-spot rule {n}" for n in notes)
    blind = combine(flags, rules, mesh.n_vertices)
    if not paper:
        blind = grow(mesh.vertices, blind, m.blind_grow_m)
    full = mesh.with_properties(blind=blind, **{f"blind_{r}": f for r, f in flags.items()})
    steps.done(f"{100 * _area_share(full, blind):.1f} % of the surface blind ({', '.join(rules)})")
    return full, {r: _area_share(full, f) for r, f in flags.items()}


def _simplify(full: Mesh, m: MeshConfig, target: int, paper: bool, steps: _Steps, warnings: list[str]) -> Mesh:
    steps.start("simplify")
    if full.n_vertices <= target:
        warnings.append(f"the mesh has {full.n_vertices:,} vertices, not more than the target {target:,}: "
                        "kept as it is")
        steps.done()
        return full
    v, t = full.vertices, full.triangles
    if paper and full.n_vertices > m.full_vertices > target:
        # The paper decimates its ~150,000-vertex mesh; a deeper Poisson mesh goes there first, in one pass.
        steps.say(f"Open3D's quadric decimation of {full.n_vertices:,} vertices to {m.full_vertices:,}"
                  + (": this runs for minutes" if full.n_vertices > 1_000_000 else ""))
        v, t = simplify_to_vertices(full, m.full_vertices, 0.5, "open3d")
        steps.say(f"{len(v):,} vertices (the paper's full mesh size)")
    v, t = simplify_to_vertices(Mesh(v, t), target, m.vertex_tolerance, "open3d" if paper else "fast-simplification",
                                steps.say)
    simplified = transfer_attributes(full, v, t, m.blind_share)
    steps.done(f"{simplified.n_vertices:,} vertices, {simplified.n_triangles:,} triangles")
    return simplified


def _write(out: Path, full: Mesh, simplified: Mesh, m: MeshConfig, steps: _Steps) -> dict[str, Path]:
    steps.start("write")
    files = {name: out / name for name in OUTPUTS}
    note = ("limrsf mesh: map frame, metres", "blind: 0/1 blind-spot vertex; blind_<rule>: each rule's flag")
    write_mesh_ply(files["mesh_full.ply"], full, note)
    blind = full.properties["blind"]
    write_mesh_ply(files["mesh_highlighted.ply"], dataclasses.replace(full, colors=highlight_colors(full, blind)),
                   note + ("blind vertices red",))
    sb = simplified.properties["blind"]
    write_mesh_ply(files["mesh_simplified.ply"], dataclasses.replace(simplified, colors=highlight_colors(simplified, sb)),
                   note + ("simplified for the headset (Eq. 7); blind vertices red",))
    write_glb(files["mesh_simplified.glb"], simplified, sb, m.glb_alpha, m.glb_blind_alpha)
    steps.done()
    return files


def mesh_cloud(cloud: str | Path | Cloud, out_dir: str | Path, cfg: Config | None = None, paper: bool = False,
               target_vertices: int | None = None, trajectory: str | Path | Trajectory | None = None,
               show_progress: bool = True, on_warning: Callable[[str], None] | None = None) -> MeshResult:
    """Mesh the PLY point cloud `cloud` (or a Cloud in memory: no file read, no trajectory looked for beside it)
    into `out_dir` (OUTPUTS); defaults from `cfg.mesh`. Each warning goes to `on_warning` when it is found, and all
    of them into the result's `warnings`."""
    cfg = cfg or Config()
    m = cfg.mesh
    target = int(target_vertices if target_vertices is not None else m.target_vertices)
    if target < 4:
        raise ConfigError(f"target vertices {target}: must be at least 4")
    given = cloud if isinstance(cloud, Cloud) else None
    cloud_path, out = (None if given is not None else Path(cloud)), Path(out_dir)
    if out.exists() and not out.is_dir():
        raise OutputError("exists and is not a folder", out)
    rules = ("density",) if paper else parse_rules(m.rules)
    steps = _Steps(show_progress)
    warnings = _Warnings(on_warning)
    t_start = time.monotonic()

    steps.title(f"mesh: {'paper' if paper else 'fast'} mode, {cloud_path or 'a cloud in memory'} -> {out}")
    # messages about the data name the cloud
    with naming(cloud_path) if cloud_path is not None else contextlib.nullcontext():
        steps.start("read")
        c = given if given is not None else read_cloud(cloud_path, warnings)
        traj, traj_name, traj_file = _trajectory(trajectory, cloud_path)
        digest = file_digest(cloud_path) if cloud_path is not None else None
        steps.done(f"{len(c):,} points")
        points_in = len(c)
        c, removed = _filter(c, m, paper, steps)
        steps.start("normals")
        c, normals_from = _orient(c, traj, traj_name, m.normal_radius_m if paper else m.fast_normal_radius_m,
                                  m.normal_max_nn, warnings)
        steps.done(normals_from)
        mesh, depth, need = _reconstruct(c, m, paper, steps)
        n_poisson = mesh.n_vertices
        mesh, support = (mesh, None) if paper else _prune(mesh, c, m, steps)
    full, per_rule = _label(mesh, c, m, rules, paper, steps, warnings, support)
    simplified = _simplify(full, m, target, paper, steps, warnings)
    files = _write(out, full, simplified, m, steps)
    steps.timings["total"] = time.monotonic() - t_start
    counts = {
        "points_in": points_in, "points_meshed": len(c), "outliers_removed": removed,
        "vertices_poisson": n_poisson, "vertices_full": full.n_vertices, "triangles_full": full.n_triangles,
        "vertices_simplified": simplified.n_vertices, "triangles_simplified": simplified.n_triangles,
        "blind_vertices_simplified": int(simplified.properties["blind"].sum()),
    }
    parameters = dict(config_to_dict(cfg)["mesh"])
    parameters.update(paper=paper, target_vertices=target, blind_rules=list(rules), poisson_memory_estimate_gb=need,
                      rules_available=[r for r in RULES if r in per_rule])
    result = MeshResult(out, "paper" if paper else "fast", cloud_path, digest, counts, steps.timings,
                        _area_share(full, full.properties["blind"]), per_rule,
                        _area_share(simplified, simplified.properties["blind"]), depth, normals_from, parameters,
                        peak_memory_gb(), files, list(warnings), simplified)
    write_text(files["mesh_report.json"], json.dumps(result.report(), indent=2) + "\n")
    from limrsf.provenance import write_provenance

    write_provenance(out, cfg, [cloud_path, traj_file], stage="mesh",
                     parameters={"paper": paper, "target_vertices": target}, outputs=list(files.values()))
    return result

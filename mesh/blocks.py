"""The mesh of a growing map, re-made block by block: only where the map changed (`limrsf live`).

The map frame's ground plane is cut into square columns (`block_m` on a side, full height). At every update a
column is
- re-meshed when it holds new surface: at least `min_new_cells` more cells of `surface_cell_m` (Poisson's cell
  in fast mode) hold map points than when it was last meshed, and `new_share` of them. Counted in cells that
  coarse, not in map voxels: the voxel map keeps gaining voxels everywhere (range noise and pose error thicken
  every wall by a voxel or two), which is no new surface; the fast mode's steps (voxel filter, outlier removal, normals towards the trajectory,
  Poisson, prune, blind-spot rules) run once over all such columns together, on the map's points within
  `margin_m` around them, and each keeps the triangles whose centroid falls inside it. The margin keeps the
  rules' view of the surface whole: a hole's rim (`mesh.hole_rim_m`) and the highlight's growth
  (`mesh.blind_grow_m`) reach no further than the margin, so the region's own cut edge flags nothing inside it;
  a column that appears for the first time takes its neighbours along (their hole rims along the shared edge
  were the empty column's);
- re-labelled when only its returns grew (by `relabel_growth`): a blind spot rescanned turns grey without a new
  surface. The rules that read the returns (support, sampling, views) run again on its stored mesh; the holes
  rule is the topology's, kept from its last meshing;
- else kept as it is.
The published mesh is the columns' meshes together, simplified to the headset's budget. Columns meet along thin
seams (each was meshed at its own time); the mesh written at the end of a live run is the whole-map mesh stage's.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from limrsf.config import Config
from limrsf.errors import MeshError
from limrsf.mesh.blindspots import combine, estimate_blind_spots, grow, parse_rules
from limrsf.mesh.types import Cloud, Mesh
from limrsf.trajectory import Trajectory


@dataclass
class _Column:
    cells: int  # surface cells with map points in it when last meshed
    returns: int  # and their returns when last labelled
    mesh: Mesh  # labelled, its own triangles only


@dataclass
class BlockUpdate:
    """What one update did: the columns re-meshed and re-labelled, the points meshed, the union's vertices."""

    remeshed: int
    relabelled: int
    kept: int
    points_meshed: int
    vertices: int
    seconds: dict[str, float] = field(default_factory=dict)


def submesh(mesh: Mesh, triangles: np.ndarray) -> Mesh:
    """The mesh made of the triangles where `triangles` (F,) is True, with only the vertices they use."""
    tri = mesh.triangles[np.asarray(triangles, bool)]
    used = np.zeros(mesh.n_vertices, bool)
    used[tri.ravel()] = True
    index = np.cumsum(used) - 1
    return Mesh(mesh.vertices[used], index[tri], None if mesh.colors is None else mesh.colors[used],
                {k: v[used] for k, v in mesh.properties.items()})


def concatenate(meshes: list[Mesh]) -> Mesh:
    """One mesh of several (their properties: those all of them have)."""
    offsets = np.cumsum([0] + [m.n_vertices for m in meshes[:-1]])
    names = set.intersection(*(set(m.properties) for m in meshes)) if meshes else set()
    colors = None if any(m.colors is None for m in meshes) else np.concatenate([m.colors for m in meshes])
    return Mesh(np.concatenate([m.vertices for m in meshes]),
                np.concatenate([m.triangles + o for m, o in zip(meshes, offsets)]), colors,
                {k: np.concatenate([m.properties[k] for m in meshes]) for k in sorted(names)})


class BlockMesher:
    """Keeps each column's mesh between updates; `update(cloud, trajectory)` -> (the union, what it did).

    `cloud` is the whole map at this update (mesh.types.Cloud with point_count: the voxel map's PLY), map frame."""

    def __init__(self, cfg: Config, block_m: float = 2.5, margin_m: float | None = None, min_new_cells: int = 10,
                 new_share: float = 0.02, relabel_growth: float = 0.3, surface_cell_m: float | None = None) -> None:
        self.cfg, self.m = cfg, cfg.mesh
        self.block_m = block_m
        # The rules' reach and three Poisson cells besides, so the region's cut edge is out of sight.
        self.margin_m = margin_m if margin_m is not None else \
            self.m.hole_rim_m + self.m.blind_grow_m + 3 * self.m.fast_cell_m
        self.min_new_cells, self.new_share, self.relabel_growth = min_new_cells, new_share, relabel_growth
        self.surface_cell_m = surface_cell_m or self.m.fast_cell_m
        self.rules = parse_rules(self.m.rules)
        self.columns: dict[tuple[int, int], _Column] = {}

    def _keys(self, xy: np.ndarray) -> np.ndarray:
        return np.floor(xy / self.block_m).astype(np.int64)

    def _near(self, points: np.ndarray, keys: set[tuple[int, int]], reach_m: float) -> np.ndarray:
        """(N,) points within `reach_m` (< block_m) of a column in `keys`."""
        k = self._keys(points[:, :2])
        out = np.zeros(len(points), bool)
        wanted = np.array(sorted(keys), np.int64).reshape(-1, 2)
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                cand = k + (di, dj)
                hit = _member(cand, wanted)
                if not hit.any():
                    continue
                lo = cand[hit] * self.block_m
                p = points[hit, :2]
                gap = np.maximum(np.maximum(lo - p, p - (lo + self.block_m)), 0.0)
                idx = np.flatnonzero(hit)
                out[idx[np.hypot(gap[:, 0], gap[:, 1]) <= reach_m]] = True
        return out

    def update(self, cloud: Cloud, trajectory: Trajectory | None) -> tuple[Mesh, BlockUpdate]:
        import time

        from limrsf.mesh import pipeline as P

        t0 = time.monotonic()
        keys = self._keys(cloud.points[:, :2])
        uniq, inverse = np.unique(keys, axis=0, return_inverse=True)
        inverse = inverse.ravel()
        counts = cloud.point_count if cloud.point_count is not None else np.ones(len(cloud), np.int64)
        returns = np.bincount(inverse, weights=counts.astype(np.float64), minlength=len(uniq))
        # Surface cells per column: the distinct (column, cell) pairs.
        cell = np.floor(cloud.points / self.surface_cell_m).astype(np.int64)
        cell -= cell.min(axis=0)
        span = cell.max(axis=0) + 1
        code = (inverse * span[0] + cell[:, 0]) * span[1] * span[2] + cell[:, 1] * span[2] + cell[:, 2]
        cells = np.bincount(np.unique(code) // (span[1] * span[2]) // span[0], minlength=len(uniq))
        remesh, relabel = set(), set()
        for key, v, r in zip(map(tuple, uniq.tolist()), cells, returns):
            col = self.columns.get(key)
            if col is None or v - col.cells >= max(self.min_new_cells, self.new_share * col.cells):
                remesh.add(key)
            elif r >= (1.0 + self.relabel_growth) * col.returns:
                relabel.add(key)
        # A column meshed while its neighbour was empty saw a hole's rim along their edge; now that the neighbour
        # has surface, that rim is a seam: they are meshed again with it.
        for i, j in [k for k in remesh if k not in self.columns]:
            for near in ((i + di, j + dj) for di in (-1, 0, 1) for dj in (-1, 0, 1)):
                if near in self.columns:
                    remesh.add(near)
                    relabel.discard(near)
        seconds: dict[str, float] = {"plan": time.monotonic() - t0}
        steps, warnings = P._Steps(False), []
        points_meshed = 0
        if remesh:
            t = time.monotonic()
            region = cloud.select(np.flatnonzero(self._near(cloud.points, remesh, self.margin_m)))
            c, _ = P._filter(region, self.m, False, steps)
            c, _ = P._orient(c, trajectory, "the trajectory", self.m.fast_normal_radius_m, self.m.normal_max_nn,
                             warnings)
            mesh, _, _ = P._reconstruct(c, self.m, False, steps)
            mesh, support = P._prune(mesh, c, self.m, steps)
            full, _ = P._label(mesh, c, self.m, self.rules, False, steps, warnings, support)
            points_meshed = len(c)
            centroid = full.vertices[full.triangles].mean(axis=1)
            owner = self._keys(centroid[:, :2])
            v_of = dict(zip(map(tuple, uniq.tolist()), cells))
            r_of = dict(zip(map(tuple, uniq.tolist()), returns))
            for key in remesh:
                mine = (owner[:, 0] == key[0]) & (owner[:, 1] == key[1])
                self.columns[key] = _Column(int(v_of[key]), int(r_of[key]), submesh(full, mine))
            seconds["remesh"] = time.monotonic() - t
            seconds.update({f"remesh_{k.replace(' ', '_')}": v for k, v in steps.timings.items()})
        if relabel:
            t = time.monotonic()
            self._relabel(cloud, relabel, dict(zip(map(tuple, uniq.tolist()), returns)))
            seconds["relabel"] = time.monotonic() - t
        parts = [c.mesh for c in self.columns.values() if c.mesh.n_triangles > 0]
        if not parts:
            raise MeshError("no surface in the map yet")
        union = concatenate(parts)
        return union, BlockUpdate(len(remesh), len(relabel), len(self.columns) - len(remesh) - len(relabel),
                                  points_meshed, union.n_vertices, seconds)

    def _relabel(self, cloud: Cloud, keys: set[tuple[int, int]], returns: dict) -> None:
        """The returns' rules again on the columns' stored meshes (holes kept: the surface did not change)."""
        from limrsf.mesh import pipeline as P

        reach = self.m.blind_grow_m + 3 * self.m.sampling_cell_m
        near = cloud.select(np.flatnonzero(self._near(cloud.points, keys, reach)))
        c, _ = P._filter(near, self.m, False, P._Steps(False))  # the map as the fast mode's rules see it
        for key in keys:
            col = self.columns[key]
            mesh = col.mesh
            if mesh.n_vertices == 0:
                continue
            flags, _ = estimate_blind_spots(Mesh(mesh.vertices, mesh.triangles), c, self.m)
            flags["holes"] = mesh.properties["blind_holes"]
            blind = grow(mesh.vertices, combine(flags, self.rules, mesh.n_vertices), self.m.blind_grow_m)
            props = {f"blind_{r}": f for r, f in flags.items() if f"blind_{r}" in mesh.properties}
            col.mesh = mesh.with_properties(blind=blind, **props)
            col.returns = int(returns[key])


def write_union(union: Mesh, out: Path, cfg: Config) -> tuple[Path, Mesh, float]:
    """The union simplified to `mesh.target_vertices` and written as the mesh stage writes its files into `out`:
    (mesh_simplified.ply, the simplified mesh, its blind share of the area)."""
    from limrsf.mesh import pipeline as P

    steps, warnings = P._Steps(False), []
    simplified = P._simplify(union, cfg.mesh, cfg.mesh.target_vertices, False, steps, warnings)
    files = P._write(out, union, simplified, cfg.mesh, steps)
    return files["mesh_simplified.ply"], simplified, P._area_share(simplified, simplified.properties["blind"])


def _member(rows: np.ndarray, table: np.ndarray) -> np.ndarray:
    """(N,) whether each (N, 2) int row is one of `table`'s (K, 2) rows."""
    if len(table) == 0:
        return np.zeros(len(rows), bool)
    lo = np.minimum(rows.min(axis=0), table.min(axis=0))
    span = np.maximum(rows.max(axis=0), table.max(axis=0)) - lo + 1
    code = lambda a: (a[:, 0] - lo[0]) * span[1] + (a[:, 1] - lo[1])  # noqa: E731
    return np.isin(code(rows), code(table))

"""Screened Poisson reconstruction (Eq. 4) with per-vertex densities (Eq. 5), through Open3D (Kazhdan's code).

Open3D's densities are PoissonRecon's `--density` output: the octree depth at which each vertex's samples were
splatted (about 4 to the reconstruction depth), low where few samples support the surface. `width=0` is passed
explicitly: in Open3D 0.16 `width` changed results even with `depth` set (PoissonRecon#251).

Poisson's memory grows with the depth even where the octree does not refine (depth 13 took 9.0 GB for the mesh
depth 11 made in 1.9 GB), and the kernel kills a process that takes more than the machine has, with no error to
catch. So the peak is estimated first (`estimate_poisson_memory_gb`, fitted to measured peaks) and a run that
would not fit is refused with a MeshError.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import open3d as o3d

from limrsf.errors import MeshError
from limrsf.mesh.outliers import to_open3d
from limrsf.mesh.types import Cloud, Mesh

# Peak resident memory of a process running Open3D 0.20's Poisson, in GB:
#   base + per * (points / 1e6)^a * (r / 300)^b,  r = 2^depth / (scale * extent), the finest cells per metre.
# Least-squares fit (in log) to ten measured peaks: limrsf's colourised rooms at 0.25 M points and depths 8-11,
# the lab at 0.37, 0.92 and 2.2 M points and depth 13 (bench/bench_mesh.py prints estimate and measurement),
# and issue 10's 0.76 M (depths 11, 13) and 2 M (13). Estimate / measured peak 0.6 to 1.2 (0.6 where the base
# dominates, 0.84 M points at depth 9; 0.8 on the lab's 0.37 and 0.92 M at depth 13, whose measured peak is the
# whole run's): a guard that refuses a run 2x too big, not a prediction.
_MEM_BASE_GB = 0.55
_MEM_PER_GB = 2.0
_MEM_POINTS_EXP = 0.68
_MEM_CELLS_EXP = 1.29


def estimate_poisson_memory_gb(n_points: int, depth: int, extent_m: float, scale: float = 1.1) -> float:
    """Estimated peak memory (GB) of a Poisson run on `n_points` oriented points spanning `extent_m` at `depth`."""
    cells_per_m = 2.0**depth / max(scale * extent_m, 1e-9)
    return _MEM_BASE_GB + _MEM_PER_GB * (n_points / 1e6) ** _MEM_POINTS_EXP * (cells_per_m / 300.0) ** _MEM_CELLS_EXP


def available_memory_gb() -> float:
    """MemAvailable of /proc/meminfo in GB (what can be allocated without swapping); inf where unknown."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) / 1024**2
    except (OSError, ValueError, IndexError):
        pass
    return math.inf


def depth_for_cell(extent_m: float, cell_m: float, scale: float, min_depth: int, max_depth: int) -> int:
    """The smallest octree depth whose finest cell (scale * extent / 2^depth) is at most `cell_m`, clamped."""
    need = math.ceil(math.log2(max(scale * extent_m / cell_m, 1.0)))
    return int(min(max(need, min_depth), max_depth))


def check_memory(n_points: int, depth: int, extent_m: float, scale: float, max_memory_gb: float) -> float:
    """The estimated peak (GB); MeshError if it exceeds `max_memory_gb` (0: the memory available now)."""
    need = estimate_poisson_memory_gb(n_points, depth, extent_m, scale)
    limit = max_memory_gb if max_memory_gb > 0 else available_memory_gb()
    if need > limit:
        raise MeshError(f"Poisson depth {depth} on {n_points:,} points needs about {need:.1f} GB, only "
                        f"{limit:.1f} GB {'allowed (mesh.max_memory_gb)' if max_memory_gb > 0 else 'available'}: "
                        "use fast mode (no --paper) or a lower mesh.poisson_depth")
    return need


def create_from_point_cloud_poisson(cloud: Cloud, depth: int, scale: float = 1.1, linear_fit: bool = False,
                                    samples_per_node: float = 1.5, point_weight: float = 2.0, threads: int = 1) -> Mesh:
    """Poisson surface of an oriented cloud: a mesh with Poisson-interpolated colours (where the cloud has
    colours) and the property `density` (Eq. 5's d_i). MeshError if Poisson fails or runs out of memory.

    `threads`: PoissonRecon's own thread pool (0: all cores). One thread gives the same mesh on every run and
    avoids a crash PoissonRecon's threads have at random (Open3D#6828, PoissonRecon#298: seen twice here in the
    live mesher, once in a clean-clone test run); several give run-to-run differences of a few vertices and
    1.2-1.3x the speed at depth 8 on 2 cores."""
    if cloud.normals is None:
        raise ValueError("Poisson needs normals")
    pcd = to_open3d(cloud.points)
    pcd.normals = o3d.utility.Vector3dVector(cloud.normals)
    if cloud.colors is not None:
        pcd.colors = o3d.utility.Vector3dVector(cloud.colors / 255.0)
    try:
        mesh, densities = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
            pcd, depth=int(depth), width=0, scale=float(scale), linear_fit=bool(linear_fit),
            samples_per_node=float(samples_per_node), point_weight=float(point_weight),
            n_threads=int(threads) if threads > 0 else -1)
    except MemoryError as exc:
        raise MeshError(f"Poisson depth {depth} ran out of memory: use fast mode (no --paper) or a lower "
                        "mesh.poisson_depth") from exc
    except RuntimeError as exc:
        if "alloc" in str(exc).lower():
            raise MeshError(f"Poisson depth {depth} ran out of memory ({exc}): use fast mode (no --paper) or a "
                            "lower mesh.poisson_depth") from exc
        raise MeshError(f"Poisson reconstruction failed: {exc}") from exc
    vertices = np.asarray(mesh.vertices)
    if len(vertices) == 0:
        raise MeshError(f"Poisson made no surface from {len(cloud):,} points (too few, or all on a line or plane "
                        "edge-on?)")
    colors = None
    if cloud.colors is not None and mesh.has_vertex_colors():
        colors = np.clip(np.rint(np.asarray(mesh.vertex_colors) * 255.0), 0, 255).astype(np.uint8)
    return Mesh(vertices.copy(), np.asarray(mesh.triangles).astype(np.int64), colors,
                {"density": np.asarray(densities, np.float64).copy()})

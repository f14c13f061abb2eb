"""The live loop's mesher: the mesh stage in a process of its own.

Meshing a map is seconds of Python and numpy that hold the GIL for much of the time. In the loop's process it
starved the mapping thread: on a 30 s walk replayed at real speed the queue overflowed in bursts, kiss-icp lost
track across the gaps and the map smeared. In a process of its own (spawned: the loop's process runs threads, which
`fork` would copy half-way) the mesher takes one core and the frames the other.

A job is a map snapshot (its PLY columns, meshed as they are: no file between the two processes); the answer is
the mesh stage's files in the job's folder and what the loop needs to publish and report them (`MeshDone`). The
process ignores SIGINT: Ctrl-C stops the loop, which then waits for the mesh being made (the last version).
"""

from __future__ import annotations

import multiprocessing
import signal
import time
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from limrsf.config import Config
from limrsf.live.guidance import BlindRegion
from limrsf.mesh.types import Cloud, Mesh
from limrsf.trajectory import Trajectory


@dataclass(frozen=True)
class MeshJob:
    """One mesh version to make from a map snapshot (`columns`: colored.ply's, map frame) into `folder`."""

    version: int
    columns: dict[str, np.ndarray]
    folder: Path
    cfg: Config
    trajectory: Trajectory | None  # normals estimated and facing the poses so far; None: the cloud's own normals
    pose: np.ndarray  # T_map_lidar at the newest frame: where the blind regions are said from
    n_regions: int
    min_region_m2: float
    incremental: bool = False  # only the map's changed columns re-meshed (mesh.blocks); else the whole map


@dataclass(frozen=True)
class MeshDone:
    """A version made (`mesh` set) or not (`error` says why: too little map yet), timed in the mesher's process."""

    version: int
    folder: Path
    mesh: Path | None
    vertices: int = 0
    blind_fraction: float = 0.0
    regions: list[BlindRegion] = field(default_factory=list)
    mesh_s: float = 0.0  # the mesh stage's own time (the job's queueing and transfer not included)
    peak_rss_mb: float = 0.0  # the mesher process's peak so far
    error: str | None = None
    blocks: dict | None = None  # an incremental version: columns re-meshed / re-labelled / kept, seconds per step
    depth: int = 0  # Poisson's octree depth (a whole-map version; 0: by columns)
    poisson_s: float = 0.0  # of mesh_s, Poisson's
    extent_m: float = 0.0  # the snapshot's (its bounding box's largest side)


_BLOCKS = None  # the mesher process's BlockMesher: the columns' meshes live between versions


def make_version(job: MeshJob) -> MeshDone:
    """Run the mesh stage (fast mode) on the snapshot, whole or by changed columns; its blind regions from the pose."""
    from limrsf.errors import LimrsfError
    from limrsf.live.guidance import blind_regions
    from limrsf.mesh.io import cloud_from_columns
    from limrsf.mesh.pipeline import mesh_cloud, peak_memory_gb

    t = time.monotonic()
    blocks, depth, poisson_s = None, 0, 0.0
    try:
        cloud = cloud_from_columns(job.columns)
        if job.incremental:
            path, simplified, blind, blocks = _by_columns(job, cloud)
        else:
            res = mesh_cloud(cloud, job.folder, job.cfg, trajectory=job.trajectory, show_progress=False)
            path, simplified, blind = res.files["mesh_simplified.ply"], res.simplified, res.blind_fraction_simplified
            depth, poisson_s = res.poisson_depth, res.timings_s.get("poisson", 0.0)
    except LimrsfError as exc:  # too little map yet (the first seconds): the next version tries again
        return MeshDone(job.version, job.folder, None, peak_rss_mb=1024.0 * peak_memory_gb(), error=exc.message)
    vertices = simplified.n_vertices
    regions = blind_regions(simplified, job.pose, n=job.n_regions, min_area_m2=job.min_region_m2)
    return MeshDone(job.version, job.folder, path, vertices, blind, regions, time.monotonic() - t,
                    1024.0 * peak_memory_gb(), blocks=blocks, depth=depth, poisson_s=poisson_s, extent_m=cloud.extent_m)


def _by_columns(job: MeshJob, cloud: Cloud) -> tuple[Path, Mesh, float, dict]:
    """An incremental version: the changed columns re-meshed (mesh.blocks), the union simplified and written as
    the mesh stage writes its files."""
    from limrsf.mesh.blocks import BlockMesher, write_union

    global _BLOCKS
    if _BLOCKS is None or _BLOCKS.cfg != job.cfg:
        _BLOCKS = BlockMesher(job.cfg, job.cfg.live.block_m)
    t = time.monotonic()
    union, upd = _BLOCKS.update(cloud, job.trajectory)
    t_s = time.monotonic()
    path, simplified, blind = write_union(union, job.folder, job.cfg)
    upd.seconds.update(simplify_write=time.monotonic() - t_s, total=time.monotonic() - t)
    blocks = {"remeshed": upd.remeshed, "relabelled": upd.relabelled, "kept": upd.kept,
              "points_meshed": upd.points_meshed, "vertices_full": upd.vertices, "seconds": upd.seconds}
    return path, simplified, blind, blocks


def _start(threads: int) -> None:
    """The process's start: SIGINT ignored (the loop decides when to stop), its OpenMP threads (Open3D's Poisson
    and normals) set before Open3D starts any, the mesh stage imported once."""
    import os

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if threads > 0:
        os.environ["OMP_NUM_THREADS"] = str(threads)
    import limrsf.live.guidance  # noqa: F401
    import limrsf.mesh.pipeline  # noqa: F401


def _ready() -> bool:
    """A first mesh, of a small box room, so that the first version does not pay for Open3D's and the mesh stage's
    first calls (it took 1.6 s against the next ones' 0.5-0.8 s)."""
    import dataclasses
    import tempfile

    from limrsf.mesh.pipeline import mesh_cloud

    g = np.arange(0.05, 3.0, 0.1)
    u, v = (a.ravel() for a in np.meshgrid(g, g))
    walls = []
    for axis in range(3):
        for side in (0.0, 3.0):
            p = np.insert(np.stack([u, v], axis=1), axis, side, axis=1)
            n = np.zeros_like(p)
            n[:, axis] = 1.0 if side == 0.0 else -1.0  # facing in, as a room scanned from inside
            walls.append((p, n))
    points, normals = (np.concatenate(x) for x in zip(*walls))
    cloud = Cloud(points, np.full((len(points), 3), 128, np.uint8), normals, np.ones(len(points), np.int64),
                  np.full(len(points), 5, np.int64))
    cfg = Config()
    cfg = dataclasses.replace(cfg, mesh=dataclasses.replace(cfg.mesh, fast_cell_m=0.2, fast_min_depth=4))
    with tempfile.TemporaryDirectory() as tmp:
        mesh_cloud(cloud, tmp, cfg, show_progress=False)
    return True


class Mesher:
    """One mesher process of `threads` OpenMP threads (0: as many as cores); `submit(job)` -> Future[MeshDone].
    Started (and its imports done) on creation."""

    def __init__(self, threads: int = 0) -> None:
        self.pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"), initializer=_start,
                                        initargs=(threads,))
        self._warm = self.pool.submit(_ready)

    def wait_ready(self, timeout_s: float = 120.0) -> None:
        """Block until the process runs (a spawned process imports open3d and the mesh stage: about 2 s)."""
        self._warm.result(timeout_s)

    def submit(self, job: MeshJob) -> Future:
        return self.pool.submit(make_version, job)

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)

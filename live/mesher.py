"""The live loop's mesher: the mesh stage in a process of its own.

Meshing a map is seconds of Python and numpy that hold the GIL for much of the time. In the loop's process it
starved the mapping thread: on a 30 s walk replayed at real speed the queue overflowed in bursts, kiss-icp lost
track across the gaps and the map smeared. In a process of its own (spawned: the loop's process runs threads, which
`fork` would copy half-way) the mesher takes one core and the frames the other.

A job is a map snapshot (its PLY columns, which the mesher writes: not the loop's thread); the answer is the mesh stage's files in the job's folder and what the loop
needs to publish and report them (`MeshDone`). The process ignores SIGINT: Ctrl-C stops the loop, which then waits
for the mesh being made (the last version), as before.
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
from limrsf.trajectory import Trajectory


@dataclass(frozen=True)
class MeshJob:
    """One mesh version to make from the map snapshot `cloud` (PLY, map frame; written first from `columns` if
    given) into `folder`."""

    version: int
    cloud: Path
    folder: Path
    cfg: Config
    trajectory: Trajectory | None  # normals estimated and facing the poses so far; None: the cloud's own normals
    pose: np.ndarray  # T_map_lidar at the newest frame: where the blind regions are said from
    n_regions: int
    min_region_m2: float
    incremental: bool = False  # only the map's changed columns re-meshed (mesh.blocks); else the whole map
    columns: dict[str, np.ndarray] | None = None  # the snapshot's PLY columns, written to `cloud` by the mesher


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


_BLOCKS = None  # the mesher process's BlockMesher: the columns' meshes live between versions


def make_version(job: MeshJob) -> MeshDone:
    """Run the mesh stage (fast mode) on the snapshot, whole or by changed columns; its blind regions from the pose.
    The snapshot is removed."""
    from limrsf.errors import LimrsfError
    from limrsf.live.guidance import blind_regions
    from limrsf.mesh.io import read_mesh_ply
    from limrsf.mesh.pipeline import mesh_cloud, peak_memory_gb

    t = time.monotonic()
    blocks = None
    if job.columns is not None:
        from limrsf.ply import write_ply

        write_ply(job.cloud, job.columns, comments=("limrsf live: map frame, metres",))
    try:
        if job.incremental:
            path, vertices, blind, blocks = _by_columns(job)
        else:
            res = mesh_cloud(job.cloud, job.folder, job.cfg, trajectory=job.trajectory, show_progress=False)
            path, vertices, blind = (res.files["mesh_simplified.ply"], res.counts["vertices_simplified"],
                                     res.blind_fraction_simplified)
    except LimrsfError as exc:  # too little map yet (the first seconds): the next version tries again
        return MeshDone(job.version, job.folder, None, peak_rss_mb=1024.0 * peak_memory_gb(), error=exc.message)
    finally:
        job.cloud.unlink(missing_ok=True)
    regions = blind_regions(read_mesh_ply(path), job.pose, n=job.n_regions, min_area_m2=job.min_region_m2)
    return MeshDone(job.version, job.folder, path, vertices, blind, regions, time.monotonic() - t,
                    1024.0 * peak_memory_gb(), blocks=blocks)


def _by_columns(job: MeshJob) -> tuple[Path, int, float, dict]:
    """An incremental version: the changed columns re-meshed (mesh.blocks), the union simplified and written as
    the mesh stage writes its files."""
    from limrsf.mesh.blocks import BlockMesher, write_union
    from limrsf.mesh.io import read_cloud

    global _BLOCKS
    if _BLOCKS is None or _BLOCKS.cfg != job.cfg:
        _BLOCKS = BlockMesher(job.cfg, job.cfg.live.block_m)
    t = time.monotonic()
    union, upd = _BLOCKS.update(read_cloud(job.cloud), job.trajectory)
    t_s = time.monotonic()
    path, simplified, blind = write_union(union, job.folder, job.cfg)
    upd.seconds.update(simplify_write=time.monotonic() - t_s, total=time.monotonic() - t)
    blocks = {"remeshed": upd.remeshed, "relabelled": upd.relabelled, "kept": upd.kept,
              "points_meshed": upd.points_meshed, "vertices_full": upd.vertices, "seconds": upd.seconds}
    return path, simplified.n_vertices, blind, blocks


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

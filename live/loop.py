"""`limrsf live`: the map, its blind spots and the headset's mesh updated while the frames come, from the live rig
(`open_live_inputs`) or a recording replayed on its sensor clock.

Besides the frame reader (`FrameFeed`) and, for the live rig, the camera reader (`CameraBuffer`):
- the loop (the caller's thread): takes each frame from the bounded queue, registers it (plain kiss-icp at a voxel
  from the scene, `scanning_fusion`; guarded against losing track: `fusion.odometry.GuardedOdometry`; a frame after
  a jump is warned about and not mapped),
  then deskews, colourises and fuses it into the voxel map (`MapBuilder`, with the trajectory so far); the voxels'
  return counts are the coverage map (`point_count` in colored.ply). No frame for `live.silent_after_s`: said, and
  the last mesh stays served. While a version is being made and the queue has room, the loop waits for it rather
  than map beside it (`live.yield_to_mesher`);
- the mesher, a process of its own (`live.mesher`: in this one it starved the mapping): at the first mapped frame,
  then every `live.update_period_s` (one mesh at a time), a snapshot of the map goes through the mesh stage
  (`mesh_cloud`, fast mode with the map's own normals, Poisson cell `live.fast_cell_m`, voxel filter
  `live.fast_voxel_m`, octree depth held to `live.version_budget_s`: `next_depth`; the whole map, or with
  `live.incremental` only its columns with new surface: `mesh.blocks`), and the loop publishes the simplified mesh
  through the `limrsf serve` server with header stamp = the sensor time of the newest LiDAR frame in it; the
  largest blind regions go to the status line and, as JSON, to `live.blind_regions_topic` (std_msgs/String; the
  WebXR page lists and marks them).

Latency of a frame: from its release by the sensor (the replay clock) to the publication of the first mesh that
holds it (to the mesh being ready when not serving). On stop (end of replay, --duration, the LiDAR gone) the loop
meshes the whole map once more with the mesh section's settings as the last version, at the end of a replay from
the frames registered once more (`live.refine_at_end`); after Ctrl-C it waits for the running mesh only. Then it
writes LIVE_OUTPUTS.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import sys
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from limrsf import __version__
from limrsf.config import Config, FusionConfig
from limrsf.errors import ConfigError, FusionError, LimrsfError, MeshError
from limrsf.drivers.sources import FrameSource
from limrsf.frames import LidarFrame
from limrsf.fusion.odometry import GuardedOdometry, kiss_config
from limrsf.fileio import write_text
from limrsf.live.feed import Arrival, FrameFeed
from limrsf.live.guidance import BlindRegion
from limrsf.live.mesher import MeshDone, MeshJob, Mesher
from limrsf.trajectory import Trajectory

LIVE_OUTPUTS = ("colored.ply", "poses.tum", "mesh", "live_report.json")
MESHER_RESTARTS = 3  # a mesher process that died is restarted this often; then the loop stops with a MeshError
# Poisson's time one octree level finer, as a multiple (measured on the small room's maps, one thread: depth 5 to 6
# 0.2 to 0.6 s; a sphere's 6 to 7, x4.4): a level finer is tried only when even this much would fit the budget.
LEVEL_COST = 3.0
# kiss-icp's voxel while scanning from the scene (live.kiss_voxel_m 0): the first frame's 90th-percentile range over
# this, no coarser than KISS_COARSEST x the fusion section's. The lab's 6.5 m gives 0.43 m (its trajectory error
# as at 0.35 m, at half the time); the small room's 3.7 m stays at the fusion's 0.35 m.
KISS_RANGE_PER_VOXEL = 15.0
KISS_COARSEST = 3.0
WORK_FOLDER = ".live-updates"  # inside --out: one folder per mesh version, the last one becomes `mesh/`


@dataclass(frozen=True)
class _Snapshot:
    """What one mesh version is made of: the map's PLY columns, the trajectory, the frames new since the last."""

    version: int
    columns: dict[str, np.ndarray]
    trajectory: Trajectory
    stamp_ns: int  # newest LiDAR frame in it (sensor clock)
    pose: np.ndarray  # T_map_lidar at that frame
    arrivals: list[Arrival]
    frames_mapped: int
    taken_s: float


@dataclass(frozen=True)
class Update:
    """One mesh version made (and published when serving)."""

    version: int
    stamp_ns: int
    frames_mapped: int
    mesh_s: float  # snapshot to mesh ready
    published_s: float  # time.monotonic at publication (or when ready, not serving)
    mesher_s: float  # of mesh_s, the mesh stage's own time in the mesher (the rest: snapshot out, job in, result back)
    publish_s: float  # ready to published (the server's encoding and sending)
    folder: Path
    vertices: int
    blind_fraction: float
    regions: list[BlindRegion]
    depth: int = 0  # Poisson's octree depth (0: by columns)


@dataclass
class LiveResult:
    out: Path | None
    report: dict[str, Any]
    updates: list[Update] = field(default_factory=list)
    frames: list[tuple[int, int]] = field(default_factory=list)  # (stamp_ns, arrived_ns wall) of each mapped frame

    def summary_lines(self) -> list[str]:
        r = self.report
        lat = r["latency_s"]
        lines = [
            f"{self.out or 'live (nothing written: no --out)'}: {r['stop_reason']} after {r['duration_s']:.1f} s; "
            f"{r['frames_in']} frames in, {r['frames_dropped']} dropped, {r['frames_mapped']} mapped; "
            f"{r['map_voxels']:,} voxels; {r['updates']} mesh versions",
            f"  latency (frame to {r['latency_to']}) p50 {lat['p50']:.2f} s, p95 {lat['p95']:.2f} s; mesh "
            f"{r['mesh_s']['p50']:.1f} s per version; frame {1e3 * r['frame_s']['p50']:.0f} ms; peak RSS "
            f"{r['peak_rss_mb']:.0f} MB",
        ]
        lines += [f"  blind: {g['text']} ({g['area_m2']:.2f} m^2)" for g in r["blind_regions"]]
        if r.get("session"):
            lines.append(f"  session recorded in {r['session']}")
        return lines + [f"  warning: {w}" for w in r["warnings"]]


def _quantiles(values: list[float]) -> dict[str, float]:
    if not values:
        return {"p50": float("nan"), "p95": float("nan"), "max": float("nan"), "n": 0}
    a = np.asarray(values, float)
    return {"p50": float(np.percentile(a, 50)), "p95": float(np.percentile(a, 95)), "max": float(a.max()),
            "n": int(len(a))}


def peak_rss_mb() -> float:
    """This process's peak resident memory, MB (the mesh stage's reading: VmHWM, which exec does not carry over)."""
    from limrsf.mesh.pipeline import peak_memory_gb

    return 1024.0 * peak_memory_gb()


def version_config(cfg: Config, final: bool, depth: int | None = None) -> Config:
    """The configuration a mesh version is made with: for the versions made while scanning, the live section's
    coarser Poisson cell, voxel filter and outlier neighbours (`live.fast_cell_m`, `live.fast_voxel_m`,
    `live.outlier_k`, 0: no outlier removal; the support rule's tolerance at least the voxel, as its distances are
    to the filtered points), and octree depth at most `depth` (the budget's: `next_depth`); the mesh section's own
    for the last one. Both with Poisson on the mesher's threads (`live.mesher_threads`; one: none of PoissonRecon's
    random crashes)."""
    m, live = cfg.mesh, cfg.live
    threads = live.mesher_threads or m.poisson_threads
    if final:
        return replace(cfg, mesh=replace(m, poisson_threads=threads))
    voxel = live.fast_voxel_m or m.fast_voxel_size_m
    depths = {} if depth is None else {"fast_max_depth": depth, "fast_min_depth": min(m.fast_min_depth, depth)}
    return replace(cfg, mesh=replace(m, fast_cell_m=live.fast_cell_m or m.fast_cell_m, fast_voxel_size_m=voxel,
                                     support_tolerance_m=max(m.support_tolerance_m, voxel), poisson_threads=threads,
                                     outlier_k=live.outlier_k, **depths))


def next_depth(live, scale: float, done: MeshDone, cap: int | None) -> int | None:
    """The octree depth cap for the next version made while scanning (None: the cell's depth), from the last one,
    made under `cap` (`live.version_budget_s`): a level coarser when its mesher time exceeded the budget (not
    coarser than `live.coarsest_cell_m` gives over the map's extent), a level finer when its Poisson time x
    LEVEL_COST would still have fitted, else the same."""
    from limrsf.mesh.poisson import depth_for_cell

    d = done.depth
    if live.version_budget_s <= 0 or d <= 0 or (cap is not None and d < cap):  # no budget, by columns, or the cell
        return None
    if done.mesh_s > live.version_budget_s:
        return max(d - 1, min(d, depth_for_cell(done.extent_m, live.coarsest_cell_m, scale, 1, 64)))
    if cap is not None and done.mesh_s + (LEVEL_COST - 1.0) * done.poisson_s <= live.version_budget_s:
        return d + 1
    return cap


def scanning_fusion(cfg: Config, first: LidarFrame | None = None) -> FusionConfig:
    """The fusion section as the loop registers and maps with while scanning, from its `first` frame: merges of
    `live.merge_rows`, and kiss-icp's voxel `live.kiss_voxel_m`, or with 0 the scene's: the frame's 90th-percentile
    range / KISS_RANGE_PER_VOXEL, between the fusion section's voxel and KISS_COARSEST times it (kiss-icp's time
    grows with the surface in view). The refinement at the end (`live.refine_at_end`) and the batch use the
    fusion section as it is."""
    voxel = cfg.live.kiss_voxel_m
    if voxel <= 0 and first is not None and first.returns.any():
        base = kiss_config(cfg.fusion).mapping.voxel_size
        p90 = float(np.percentile(first.range_mm[first.returns], 90)) * 1e-3
        voxel = float(np.clip(p90 / KISS_RANGE_PER_VOXEL, base, KISS_COARSEST * base))
    return replace(cfg.fusion, merge_rows=cfg.live.merge_rows,
                   kiss_voxel_size_m=voxel if voxel > 0 else cfg.fusion.kiss_voxel_size_m)


def _versions_differ(cfg: Config) -> bool:
    """Whether a version made while scanning differs from the last one's making (which then follows it)."""
    fast, last = version_config(cfg, False), version_config(cfg, True)
    return cfg.live.incremental or cfg.live.map_normals or fast.mesh != last.mesh


class LiveLoop:
    """One run of the loop over `inputs` (fusion.pipeline.ColorizeInputs); see the module's docstring."""

    def __init__(self, inputs, cfg: Config, work: Path, speed: float | None, serve_options: dict[str, Any] | None,
                 on_serving: Callable[[Any], None] | None, show_status: bool) -> None:
        from limrsf.live.camera_buffer import CameraBuffer

        self.inputs, self.cfg, self.work = inputs, cfg, work
        self.live = cfg.live
        self.feed = FrameFeed(inputs.source.lidar_frames, self.live.queue_frames, speed)
        # A live camera is a stream: its newest frames are kept to pair LiDAR frames with (a recording has them all).
        self.camera = CameraBuffer(inputs.source.camera_frames, self.live.camera_frames_kept) \
            if inputs.source.kind == "live" else None
        self.fusion = scanning_fusion(cfg)
        self.odo: GuardedOdometry | None = None  # kiss-icp at the first frame: its voxel from the scene
        self.builder = None
        self.serve_options, self.on_serving = serve_options, on_serving
        self.server = None
        self.show_status = show_status
        self.mesher = Mesher(self.live.mesher_threads)
        self.mesher_peak_mb = 0.0
        self.mesher_restarts = 0
        self._job: Future | None = None
        self._job_snapshot: _Snapshot | None = None
        self._depth_cap: int | None = None  # the versions' octree depth held down to the budget (next_depth)
        self._job_final = False
        self._refined: Trajectory | None = None  # the poses of `_refine_at_end`
        self._arrivals: deque[float] = deque(maxlen=21)  # when the last frames came (time.monotonic)
        self.refine_s = 0.0
        self._snapshots = 0
        self._pending: list[Arrival] = []  # mapped since the last snapshot
        self._last_submit = -float("inf")  # the first version as soon as a frame is mapped: the room seen at once
        self._last_status = 0.0
        self._stamp_ns = 0
        self._pose: np.ndarray | None = None
        self.frames_mapped = 0
        self.frames_skipped = 0  # empty, repeated or outside the poses
        self.frames_jumped: list[int] = []  # where odometry lost track (not mapped)
        self.silences: list[dict] = []  # the LiDAR silent: after which frame, for how long (s)
        self._silent_since: float | None = None
        self._last_heard, self._last_heard_index = 0.0, -1
        self.frame_s: list[float] = []
        self.mapped: list[tuple[int, int]] = []
        self.latencies: list[float] = []
        self.updates: list[Update] = []
        self.blocks: list[dict] = []  # per incremental version: columns re-meshed / re-labelled / kept, seconds
        self.warnings: list[str] = []
        self.started = 0.0

    # ---- the loop's thread ------------------------------------------------------------------------------------
    def _map(self, a: Arrival) -> None:
        from limrsf.fusion.pipeline import MapBuilder

        t = time.monotonic()
        if self.odo is None:  # kiss-icp (refined online if asked), restarted where it loses track
            if not a.frame.returns.any():  # its voxel from the first frame that shows the scene
                self.frames_skipped += 1
                return
            self.fusion = scanning_fusion(self.cfg, a.frame)
            self.odo = GuardedOdometry(self.fusion, self.live.max_speed_m_s, self.live.max_turn_deg_s,
                                       self.live.refine_odometry)
        if self.odo.refine and self.feed.pending >= max(self.live.queue_frames // 2, 2):
            self.odo.stop_refining()  # falling behind: half the odometry's work, rather than dropping frames
            self.warnings.append(f"odometry refinement off from frame {a.index}: the loop could not keep up "
                                 f"({self.feed.pending} frames queued)")
        step = self.odo.step(a.frame)
        if step is None:
            self.frames_skipped += 1
            return
        if step[2]:  # lost track: the frame's pose is a guess, the map is kept as it is
            j = self.odo.jumps[-1]
            self.frames_jumped.append(a.index)
            self.warnings.append(f"odometry lost track at frame {a.index} (a step of {j['step_m']:.2f} m, "
                                 f"{j['turn_deg']:.0f} deg in {j['dt_s']:.2f} s): restarted there, frame not mapped")
            return
        traj = self.odo.trajectory()
        src = self.inputs.source
        mids, image, name = self.camera.snapshot() if self.camera is not None else \
            (src.camera_mid_ns, src.camera_image, src.camera_name)
        if self.builder is None:
            self.builder = MapBuilder(self.inputs.cam, self.inputs.T_camera_lidar, traj, self.fusion,
                                      mids, image, src.meta, "footprint", name)
        elif self.camera is not None:
            self.builder.camera_mid_ns, self.builder.camera_image, self.builder.camera_name = mids, image, name
        self.builder.traj = traj
        if self.builder.process(a.frame) in ("empty", "outside_poses"):
            self.frames_skipped += 1
            return
        self.frame_s.append(time.monotonic() - t)
        self.frames_mapped += 1
        self.mapped.append((a.stamp_ns, a.arrived_ns))
        self._pending.append(a)
        self._stamp_ns, self._pose = a.stamp_ns, step[1]

    def _heard(self, a: Arrival) -> None:
        """A frame came: a silence before it ends (and is put in the report)."""
        self._arrivals.append(a.arrived_s)
        if self._silent_since is not None:
            self.silences.append({"after_frame": self._last_heard_index, "duration_s": a.arrived_s - self._silent_since
                                  + self.live.silent_after_s})
            if self.show_status:
                print(f"live: LiDAR frames again after {self.silences[-1]['duration_s']:.1f} s", file=sys.stderr,
                      flush=True)
            self._silent_since = None
        self._last_heard, self._last_heard_index = a.arrived_s, a.index

    def _check_silence(self) -> None:
        """No frame for `live.silent_after_s`: said once on the status line; the last mesh stays served."""
        now = time.monotonic()
        if self._silent_since is None and now - self._last_heard > self.live.silent_after_s:
            self._silent_since = now
            u = self.updates[-1] if self.updates else None
            served = f"still serving mesh v{u.version}" if u and self.serve_options is not None else \
                "keeping the map" + (f" and mesh v{u.version}" if u else "")
            self.warnings.append(f"the LiDAR went silent after frame {self._last_heard_index} "
                                 f"(no frame for {self.live.silent_after_s:g} s): {served}")
            if self.show_status:
                print(f"live: {self.warnings[-1]}", file=sys.stderr, flush=True)

    def _snapshot(self, normals: bool) -> _Snapshot:
        cols = self.builder.map.columns(self.cfg.fusion.uncolored_gray, normals=normals)
        self._snapshots += 1
        snap = _Snapshot(self._snapshots, cols, self.trajectory(), self._stamp_ns,
                         self._pose, self._pending, self.frames_mapped, time.monotonic())
        self._pending = []
        return snap

    def _collect(self, wait: bool = False) -> None:
        """Take the finished mesh version (waiting for it if asked) and publish it; what the mesher raised is raised
        here. The frames of a version that could not be made wait for the next one (their latency runs on)."""
        if self._job is not None and (wait or self._job.done()):
            job, self._job = self._job, None
            try:
                done: MeshDone = job.result()
            except BrokenProcessPool:
                self._restart_mesher()
                return
            self.mesher_peak_mb = max(self.mesher_peak_mb, done.peak_rss_mb)
            if done.mesh is None:
                self.warnings.append(f"mesh version {done.version} not made: {done.error}")
                shutil.rmtree(done.folder, ignore_errors=True)
                self._pending[:0] = self._job_snapshot.arrivals
                return
            self.updates.append(self._published(self._job_snapshot, done))
            if not self._job_final:
                self._depth_cap = next_depth(self.live, self.cfg.mesh.poisson_scale, done, self._depth_cap)
            if done.blocks is not None:
                self.blocks.append({"version": done.version, **done.blocks})

    def _restart_mesher(self) -> None:
        """The mesher process died (a crash in native code, or killed: the OOM killer): said, a new one started, the
        version's frames left for the next. MeshError after MESHER_RESTARTS deaths (the map is still written)."""
        snap = self._job_snapshot
        self.mesher_restarts += 1
        self.warnings.append(f"the mesher process died making mesh version {snap.version} (a crash, or killed): "
                             + ("restarted; its frames go in the next version" if self.mesher_restarts
                                <= MESHER_RESTARTS else "not restarted again"))
        if self.show_status:
            print(f"live: {self.warnings[-1]}", file=sys.stderr, flush=True)
        shutil.rmtree(self.work / f"update_{snap.version:04d}", ignore_errors=True)
        self._pending[:0] = snap.arrivals
        self.mesher.close()
        if self.mesher_restarts > MESHER_RESTARTS:
            raise MeshError(f"the mesher process died {self.mesher_restarts} times (see the warnings)")
        self.mesher = Mesher(self.live.mesher_threads)
        self.mesher.wait_ready()

    def _submit(self, final: bool = False) -> None:
        # While scanning, the map's own normals (each return's, from its frame's grid, facing its sensor) save the
        # mesh stage estimating and orienting them anew (0.45 of 1.3 s a version in the small room); the last version
        # is meshed as `limrsf mesh` meshes colored.ply beside poses.tum.
        map_normals = self.live.map_normals and not final
        self._last_submit = time.monotonic()  # the period runs from the decision: the snapshot is part of a version
        snap = self._job_snapshot = self._snapshot(normals=map_normals)
        self._job_final = final
        folder = self.work / f"update_{snap.version:04d}"
        folder.mkdir(parents=True, exist_ok=True)
        # The columns go to the mesher as arrays, meshed as they are: a million-voxel map's PLY written here took the
        # loop's thread long enough to drop frames (the lab), and the mesher's write and read back 0.1-0.2 s a version
        job = MeshJob(snap.version, snap.columns, folder, version_config(self.cfg, final, self._depth_cap),
                      None if map_normals else snap.trajectory, snap.pose, self.live.blind_regions,
                      self.live.min_region_m2, incremental=self.live.incremental and not final)
        try:
            self._job = self.mesher.submit(job)
        except BrokenProcessPool:  # it died between versions
            self._restart_mesher()

    def trajectory(self) -> Trajectory:
        """The poses so far (T_map_lidar): the odometry's, or after `_refine_at_end` the refined ones."""
        return self._refined if self._refined is not None else self.odo.trajectory()

    def _refine_at_end(self) -> None:
        """At the end of a replay (`live.refine_at_end`), the frames registered once more by kiss-icp deskewed by the
        loop's poses (the batch's refinement pass, `fusion.odometry`) and the map made again from them, for the last
        version and the outputs: the loop's plain kiss-icp leaves the map 0.07 F1 below the batch's against the
        truth, and refining as it goes took most of the loop's core. Not after odometry lost track (its chains
        restart) nor on the live rig (its frames are in the session recording: `limrsf colorize` remakes it)."""
        from limrsf.fusion.odometry import Odometry
        from limrsf.fusion.pipeline import accumulate

        if not self.live.refine_at_end or self.builder is None or self.odo.refine or self.camera is not None \
                or self.odo.jumps or self.feed.error is not None:  # a replay that ended early: as it came
            return
        t = time.monotonic()
        if self.show_status:
            print(f"live: the {self.frames_mapped} frames registered once more (kiss-icp deskewed by the live poses) "
                  "for the last version", file=sys.stderr, flush=True)
        odo = Odometry(self.cfg.fusion, deskew_with=self.odo.trajectory())
        try:
            for frame in self.inputs.source.lidar_frames():
                odo.step(frame)
            if len(odo.poses) < 2:
                return
            refined = odo.trajectory()
            builder = accumulate(self.inputs, refined, self.cfg.fusion)  # as `limrsf colorize` maps with its poses
        except LimrsfError as exc:  # the replay read differently the second time: the live map is kept
            self.warnings.append(f"the frames were not registered once more at the end: {exc}")
            return
        self.builder, self._refined = builder, refined
        self.refine_s = time.monotonic() - t

    def _yield_to_mesher(self) -> bool:
        """While a version is being made and the queue has room (`live.yield_to_mesher`), wait for it (50 ms at a
        time) rather than map: on this machine's two cores, mapping beside the mesher made a version 1.3-2x slower
        (they share the memory bandwidth), and a frame mapped now waits for the next version anyway. The frames
        queued meanwhile are mapped after it, before the next period ends: no more are let wait than a quarter of
        the queue and `_backlog_limit`. The version is published as soon as it is ready."""
        if self._job is None or not self.live.yield_to_mesher or self.feed.finished:
            return False
        if self.feed.pending >= min(max(self.live.queue_frames // 4, 1), self._backlog_limit()):
            return False
        wait([self._job], timeout=0.05)
        return True

    def _backlog_limit(self) -> float:
        """How many queued frames the loop can still work off within half a period: with f seconds to map a frame
        and frames every I seconds it gains I / f - 1 frames per frame interval (none when f >= I, as in the lab
        at 1x), from the last 20 frames' medians."""
        if len(self.frame_s) < 5 or len(self._arrivals) < 5:
            return 0.0
        f, gap = float(np.median(self.frame_s[-20:])), float(np.median(np.diff(self._arrivals)))
        return 0.5 * self.live.update_period_s * (gap - f) / (f * gap) if gap > f > 0 else 0.0

    def _maybe_update(self) -> None:
        """A version every `live.update_period_s`, one at a time, and not while frames wait: the snapshot takes the
        loop's thread, and a frame dropped is lost while a version put off is only late."""
        if self._job is None and self._pending and time.monotonic() - self._last_submit >= self.live.update_period_s \
                and self.feed.pending <= max(self.live.queue_frames // 4, 1):
            self._submit()

    def _status(self, force: bool = False) -> None:
        now = time.monotonic()
        if not self.show_status or (not force and now - self._last_status < self.live.status_interval_s):
            return
        self._last_status = now
        voxels = len(self.builder.map) if self.builder is not None else 0
        u = self.updates[-1] if self.updates else None
        lat = f"latency p95 {np.percentile(self.latencies, 95):.1f} s" if self.latencies else "no mesh yet"
        mesh = f"mesh v{u.version} ({u.vertices:,} vertices)" if u else "mesh -"
        blind = f"; blind: {u.regions[0].text} ({u.regions[0].area_m2:.1f} m^2)" if u and u.regions else ""
        silent = f" | LiDAR SILENT {now - self._last_heard:.0f} s" if self._silent_since is not None else ""
        line = (f"live {now - self.started:5.1f} s | frames {self.feed.frames_in} in, {self.feed.dropped} dropped, "
                f"{self.feed.pending} queued | map {voxels:,} voxels | {mesh} | {lat}{blind}{silent}")
        end = "\r" if sys.stderr.isatty() and not force else "\n"
        print(line, end=end, file=sys.stderr, flush=True)

    def run(self, duration_s: float | None) -> str:
        """Map frames until the replay ends, `duration_s` passes or a stop signal; why it stopped."""
        from limrsf.drivers.recorder import StopFlag, stop_on_signals

        self.mesher.wait_ready()  # its imports before the first frame, not in the first version's latency
        self.started = self._last_heard = time.monotonic()
        stop = StopFlag()  # a signal only sets it: a frame half-mapped or a version half-published would be lost
        signals = stop_on_signals(stop) if threading.current_thread() is threading.main_thread() \
            else contextlib.nullcontext()
        reason = "end of replay" if self.camera is None else "the LiDAR stream ended"
        self.feed.start()
        if self.camera is not None:
            self.camera.start()
        try:
            with signals:
                while not stop.is_set():
                    if duration_s is not None and time.monotonic() - self.started >= duration_s:
                        reason = "duration"
                        break
                    if self._yield_to_mesher():
                        self._collect()
                        self._maybe_update()
                        self._status()
                        continue
                    a = self.feed.get(0.05)
                    if a is not None:
                        self._heard(a)
                        self._map(a)
                    elif not self.feed.finished:
                        self._check_silence()
                    else:
                        if self.feed.error is not None and self.camera is not None:
                            reason = f"the LiDAR went silent ({self.feed.error.message})"
                        elif self.feed.error is not None:
                            reason = "replay ended early"
                            self.warnings.append(f"the replay ended early: {self.feed.error}")
                        break
                    self._collect()
                    self._maybe_update()
                    self._status()
                self.feed.stop()
                if self.camera is not None:  # the session's recording ends with the LiDAR, not after the last mesh
                    self.inputs.source.stop()
                self._collect(wait=True)  # after a stop signal, the mesh being made is the last one
                if stop.is_set():
                    reason = stop.reason
                elif self.builder is not None:
                    if self._pending:  # the last frames, as fast as any other version
                        self._submit()
                        self._collect(wait=True)
                    self._refine_at_end()
                    if _versions_differ(self.cfg) or self._refined is not None:
                        self._submit(final=True)  # then the whole map at once, with the mesh section's cell
                        self._collect(wait=True)
        finally:
            self.feed.stop()
            if self.camera is not None:
                self.inputs.source.stop()  # both live streams end at their next poll
                self.camera.join()
            self.feed.join()
            self.mesher.close()
        self._status(force=True)
        return reason

    # ---- publishing ----------------------------------------------------------------------------------------------
    def _published(self, snap: _Snapshot, done: MeshDone) -> Update:
        """Publish a version made by the mesher; its frames' latencies; only the newest version's files kept."""
        ready = time.monotonic()
        version = self._publish(done.mesh, snap.stamp_ns, done.regions)
        published = time.monotonic()
        self.latencies += [published - a.arrived_s for a in snap.arrivals]
        for old in self.updates[-1:]:
            shutil.rmtree(old.folder, ignore_errors=True)
        return Update(version, snap.stamp_ns, snap.frames_mapped, ready - snap.taken_s, published, done.mesh_s,
                      published - ready, done.folder, done.vertices, done.blind_fraction, done.regions, done.depth)

    def _publish(self, mesh_path: Path, stamp_ns: int, regions: list[BlindRegion]) -> int:
        """Publish the mesh (the server starts with the first one) and the blind regions; the version number."""
        if self.serve_options is None:
            return len(self.updates) + 1
        from limrsf.mr_client.meshfile import read_mesh
        from limrsf.mr_client.runner import BackgroundServer

        if self.server is None:
            server = BackgroundServer(mesh_path, self.cfg, {**self.serve_options, "stamp_ns": stamp_ns})
            self.server = server.__enter__()
            version = 1
            if self.on_serving is not None:
                self.on_serving(self.server.info)
        else:
            served = read_mesh(mesh_path, self.cfg.mesh.glb_alpha, self.cfg.mesh.glb_blind_alpha)
            version = self.server.publish_mesh(served, stamp_ns)
        text = json.dumps({"stamp_ns": stamp_ns, "version": version, "regions": [r.to_json() for r in regions]})
        self.server.publish_string(self.live.blind_regions_topic, text)
        return version

    # ---- the end ------------------------------------------------------------------------------------------------
    def report(self, reason: str, speed: float | None) -> dict[str, Any]:
        vmap = self.builder.map if self.builder is not None else None
        count = vmap.count if vmap is not None else np.zeros(0, np.int64)
        last = self.updates[-1] if self.updates else None
        serve = None
        if self.server is not None:
            st = self.server.stats()
            serve = {"port": self.server.info.port, "versions": st["published"], "connections": st["connections"]}
        return {
            "latency_s": _quantiles(self.latencies), "latency_to": "published" if self.serve_options is not None else "meshed",
            "frames_in": self.feed.frames_in, "frames_dropped": self.feed.dropped, "frames_mapped": self.frames_mapped,
            "frames_skipped": self.frames_skipped,
            "frames_jumped": self.frames_jumped, "silences": self.silences,
            "frames_colored": self.builder.counts.colored if self.builder is not None else 0,
            "camera_frames_in": self.camera.frames_in if self.camera is not None else None, "frames_left_in_queue": self.feed.pending,
            "updates": len(self.updates), "mesher_restarts": self.mesher_restarts,
            # Both processes' peaks added: an upper bound of what the loop held at once.
            "peak_rss_mb": peak_rss_mb() + self.mesher_peak_mb,
            "peak_rss_mb_by_process": {"loop": peak_rss_mb(), "mesher": self.mesher_peak_mb},
            "stop_reason": reason, "duration_s": time.monotonic() - self.started, "speed": speed,
            "queue_frames": self.live.queue_frames, "update_period_s": self.live.update_period_s,
            "frame_s": _quantiles(self.frame_s), "mesh_s": _quantiles([u.mesh_s for u in self.updates]),
            "mesher_s": _quantiles([u.mesher_s for u in self.updates]),
            "publish_s": _quantiles([u.publish_s for u in self.updates]),
            # each version's octree depth, the last one's included (live.version_budget_s holds the others down)
            "depths": [u.depth for u in self.updates], "version_budget_s": self.live.version_budget_s,
            "refined_at_end_s": self.refine_s if self._refined is not None else None,
            "kiss_voxel_m": kiss_config(self.fusion).mapping.voxel_size,  # while scanning (live.kiss_voxel_m)
            "incremental": self.blocks,
            "map_voxels": int(len(count)),
            "coverage": {"returns_p50": float(np.median(count)) if len(count) else 0.0,
                         "voxels_under_3_returns": int((count < 3).sum())},
            "stamps_ns": [u.stamp_ns for u in self.updates],
            "blind_fraction": last.blind_fraction if last else None,
            "blind_regions": [r.to_json() for r in last.regions] if last else [],
            "serve": serve, "warnings": self.warnings, "limrsf_version": __version__,
        }

    def write(self, out: Path, report: dict[str, Any], inputs: list) -> None:
        """colored.ply (+ provenance), poses.tum, mesh/ (the last version's files), live_report.json."""
        from limrsf.provenance import write_provenance
        from limrsf.trajectory import write_tum

        out.mkdir(parents=True, exist_ok=True)
        fc = self.cfg.fusion
        if self.builder is not None:
            self.builder.map.write_ply(out / "colored.ply", fc.uncolored_gray, comments=(
                "limrsf live: map frame, metres",
                "poses: kiss-icp odometry" + (", refined once at the end" if self._refined is not None else ""),
                f"fusion {fc.fusion_method}, voxel {fc.voxel_size_m} m"))
            live = {"lidar": self.inputs.source.path} if self.camera is not None else {}
            write_provenance(out / "colored.ply", self.cfg, inputs, stage="live",
                             parameters={"speed": report["speed"], **live})
            write_tum(out / "poses.tum", self.trajectory())
        if self.updates:
            _replace_folder(self.updates[-1].folder, out / "mesh")
        write_text(out / "live_report.json", json.dumps(report, indent=2, default=float) + "\n")


def _replace_folder(src: Path, dst: Path) -> None:
    """Move the folder `src` to `dst`, replacing it: the old one renamed away first, so `dst` is never half-made."""
    old = dst.with_name(dst.name + ".old")
    shutil.rmtree(old, ignore_errors=True)
    if dst.exists():
        os.replace(dst, old)
    os.replace(src, dst)
    shutil.rmtree(old, ignore_errors=True)


def open_live_inputs(lidar: str, camera_id: str, camera: str | Path, extrinsics: str | Path, cfg: Config,
                     lidar_meta: str | Path | None = None, session: Path | None = None):
    """The live rig as the loop's inputs (fusion.pipeline.ColorizeInputs of a LiveSource): the sensor at `lidar`
    (its metadata from `lidar_meta` where the host serves none, e.g. a replay on loopback) and the camera
    `camera_id`, opened with the lidar and record sections' settings as `limrsf record` opens them. The LiDAR
    stream ends after `live.lidar_gone_s` without a packet (shorter silences are said and waited out). With
    `session`, both streams are recorded there as they come (`LiveSource.record`; the caller finishes it)."""
    from limrsf.camera import read_camera_yaml
    from limrsf.drivers.ouster_meta import load_meta
    from limrsf.drivers.recorder import device_settings
    from limrsf.drivers.sources import open_source
    from limrsf.fusion.pipeline import ColorizeInputs
    from limrsf.rig import read_extrinsics_yaml

    cam_model, T_camera_lidar = read_camera_yaml(camera), read_extrinsics_yaml(extrinsics)  # before the devices
    live, cam = device_settings(cfg)
    source = open_source(lidar=lidar, camera=camera_id, meta=load_meta(lidar_meta) if lidar_meta else None,
                         live_settings=replace(live, timeout_s=cfg.live.lidar_gone_s), camera_settings=cam)
    source.camera_timeout_s = cfg.live.lidar_gone_s  # a silent camera leaves the map uncoloured, not stopped
    if session is not None:
        try:
            source.record(session, "limrsf live", "live", cfg, [lidar_meta])
        except BaseException:
            source.close()
            raise
    return ColorizeInputs(source, cam_model, T_camera_lidar, camera)


def run_live(replay: str | Path | FrameSource | None, camera: str | Path, extrinsics: str | Path,
             cfg: Config | None = None, out: str | Path | None = None, speed: float = 1.0, serve: bool = False,
             duration_s: float | None = None, on_serving: Callable[[Any], None] | None = None,
             show_status: bool = True, lidar: str | None = None, camera_id: str | None = None,
             lidar_meta: str | Path | None = None) -> LiveResult:
    """Run the live loop on the recording `replay` (session folder, bag, or a FrameSource of a recording) played
    back at `speed`, or with `replay` None on the live rig (`lidar` host, `camera_id`; see open_live_inputs) until
    Ctrl-C or `duration_s`; write LIVE_OUTPUTS into `out` if given (live, also the streams recorded into
    `out/session` as `limrsf record` records them: its pcap closed when the LiDAR stream ends, session.yaml
    written when the loop stops). With `serve`, meshes go out through the
    `limrsf serve` server (cfg.serve: host, port, protocol, web_port); `on_serving(ServeInfo)` is called once it
    listens (with the first mesh)."""
    from limrsf.fusion.pipeline import check_colorize_inputs, open_colorize_inputs

    cfg = cfg or Config()
    if speed <= 0:
        raise ConfigError(f"--speed must be positive, got {speed:g}")
    out_dir = Path(out) if out is not None else None
    if replay is None:
        if not lidar or not camera_id:
            raise ConfigError("give a recording to replay, or both a LiDAR host and a camera id")
        inputs, speed = open_live_inputs(lidar, camera_id, camera, extrinsics, cfg, lidar_meta,
                                         out_dir / "session" if out_dir is not None else None), None
    else:
        inputs = open_colorize_inputs(replay, camera, extrinsics, None, None)
        if len(inputs.source.camera_mid_ns) > 0:
            check_colorize_inputs(inputs)  # images of the calibrated size: before any work
    uncoloured = inputs.source.kind != "live" and len(inputs.source.camera_mid_ns) == 0
    recording = getattr(inputs.source, "recording", None)
    tmp = None
    if out_dir is not None:
        work = out_dir / WORK_FOLDER
    else:
        tmp = tempfile.TemporaryDirectory(prefix="limrsf-live-")
        work = Path(tmp.name)
    try:
        loop = LiveLoop(inputs, cfg, work, speed, {} if serve else None, on_serving, show_status)
    except BaseException:  # the devices closed (and a recording finished, saying why), not left open
        inputs.source.close()
        raise
    if uncoloured:  # a bare pcap: geometry, coverage and blind spots all the same
        loop.warnings.append(f"{inputs.source.path} holds no camera frames: the map is not coloured")
    failure = None
    try:
        try:
            reason = loop.run(duration_s)
        except LimrsfError as exc:  # e.g. the server's port taken: what was mapped is still written
            failure, reason = exc, f"stopped by an error: {exc.message}"
        if recording is not None:  # the streams are done: their files first, whatever follows
            recording.finish(reason)
        report = {**loop.report(reason, speed), "session": str(recording.out) if recording is not None else None}
        if loop.server is not None:
            loop.server.stop()
            loop.server = None
        if out_dir is not None:
            recorded = [] if inputs.source.kind == "live" else [inputs.source.path]  # a host is no file to digest
            loop.write(out_dir, report, [*recorded, camera, extrinsics, lidar_meta])
    finally:
        if loop.server is not None:
            loop.server.stop()
        shutil.rmtree(work, ignore_errors=True)
        if tmp is not None:
            tmp.cleanup()
        inputs.source.close()
    if failure is not None:
        raise failure
    if loop.builder is None or loop.frames_mapped == 0:
        raise FusionError(f"no LiDAR frame could be mapped ({loop.feed.frames_in} in, {loop.feed.dropped} dropped)"
                          + (f": {loop.feed.error}" if loop.feed.error else ""), inputs.source.path)
    return LiveResult(out_dir, report, loop.updates, loop.mapped)

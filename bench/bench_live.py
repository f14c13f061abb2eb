"""Benchmark: `limrsf live --replay` on the small synthetic room, scan to hologram (issue 14).

The small room (`limrsf sim room --small`, 60 frames of an OS0-32 at 1024x10) is replayed on its sensor clock at
each `--speeds` multiple, each run in its own process (so that peak RSS is that run's), through the whole loop:
bounded queue, plain kiss-icp, colourising and fusing into the voxel map, the mesh stage (fast mode, whole map)
every `live.update_period_s`, and the `limrsf serve` server with a fake Unity client (`fake_unity`: the
connector's bytes and the MeshReceiver) connected from the first version on.

Scan-to-hologram latency of a frame: from its release by the (replayed) sensor to the moment the client has
decoded the first mesh version that holds it (header stamp >= the frame's sensor time); wall clock in both
processes' threads, one clock. Two quantiles of it: over every frame (frames that bring nothing new count as much
as those that do), and over the surface as the issue defines it, from the frame that first reveals it: each cell
of REVEAL_CELL_M (the in-scan versions' Poisson cell) takes the latency of the first frame whose returns reach it
(`revealed_cells`, in the run's own trajectory). Printed per speed: frames in / dropped, mesh versions, mesh time per version,
mapping time per frame, latency p50 / p95, peak RSS. Throughput: the highest speed with nothing dropped, as a
multiple of the sensor rate. Target (issue 14): p95 under 3 s at 1x.

Memory against session length (`--laps 1,2,4,8`): a closed walk (`sim.walk_shape=closed`: it ends where it starts,
with the same heading and velocity) replayed that many times at 1x, each lap's LiDAR and camera frames the first
lap's re-stamped one walk period later (`Laps`): every lap re-scans the same room, deskewed and coloured as the
first, so the mapped area stays while the session grows. Per lap count: the map's voxels, the peak RSS of the
loop's process and of the mesher's, scan-to-hologram p95; then the ratios from the first row to the last, and
the odometry's drift lap by lap in the longest run (the live poses against the truth tiled over the laps).

    .venv/bin/python bench/bench_live.py [--speeds 1,2,4] [--seed 101] [--small-duration 30] [--set mesh.fast_cell_m=0.12]
    .venv/bin/python bench/bench_live.py --laps 1,2,4,8 --seed 0 --small-duration 30
"""

from __future__ import annotations

import argparse
import bisect
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from common import cached_session, load_line, machine_line  # bench/ is on sys.path when run as a script


class Laps:
    """A recorded session of a closed walk replayed `laps` times: lap k's LiDAR and camera frames are the first
    lap's, re-stamped k walk periods (gt/trajectory.tum's span) later; the LiDAR frames are read anew each lap."""

    CLOSED_M = 0.01  # the walk's first and last true positions this close, or it is no closed walk

    def __init__(self, source, laps: int) -> None:
        from limrsf.trajectory import read_tum

        self._source, self.laps = source, laps
        self.lap_truth = read_tum(source.ground_truth["trajectory"])
        gap = float(np.linalg.norm(self.lap_truth.poses[0, :3, 3] - self.lap_truth.poses[-1, :3, 3]))
        if gap > self.CLOSED_M:
            raise SystemExit(f"{source.path}: the walk ends {gap:.2f} m from where it starts: no lap replay "
                             "(simulate with sim.walk_shape=closed)")
        self.period_ns = int(self.lap_truth.stamps_ns[-1] - self.lap_truth.stamps_ns[0])
        self._n_cam = len(source.camera_mid_ns)
        self.camera_mid_ns = np.concatenate([source.camera_mid_ns + k * self.period_ns for k in range(laps)])
        self.n_lidar_frames = source.n_lidar_frames * laps

    def __getattr__(self, name):
        return getattr(self._source, name)

    def camera_image(self, index: int) -> np.ndarray:
        return self._source.camera_image(index % self._n_cam)

    def camera_name(self, index: int) -> str:
        return f"{self._source.camera_name(index % self._n_cam)} (lap {index // self._n_cam + 1})"

    def lidar_frames(self):
        from dataclasses import replace

        j = 0
        for k in range(self.laps):
            for f in self._source.lidar_frames():
                yield replace(f, frame_id=j, timestamps_ns=f.timestamps_ns + k * self.period_ns)
                j += 1

    def truth(self):
        """The true trajectory tiled over the laps (each lap's last sample is the next one's first)."""
        from limrsf.trajectory import Trajectory

        t, P = self.lap_truth.stamps_ns, self.lap_truth.poses
        last = t[-1:] + (self.laps - 1) * self.period_ns
        stamps = np.concatenate([t[:-1] + k * self.period_ns for k in range(self.laps)] + [last])
        return Trajectory(stamps, np.concatenate([P[:-1]] * self.laps + [P[-1:]]))


def lap_drift(est, replay: Laps) -> list[dict]:
    """Per lap, the live poses against the truth: ATE aligned on the lap alone, and the position / rotation error
    with the first lap's alignment (how far the lap maps from where the first lap put the same room), m and deg."""
    from scipy.spatial.transform import Rotation

    from limrsf.eval.map_accuracy import absolute_trajectory_error
    from limrsf.trajectory import Trajectory

    gt = replay.truth()
    t0 = int(replay.lap_truth.stamps_ns[0])
    lap = (est.stamps_ns - t0) // replay.period_ns
    out, T1 = [], None
    for k in range(replay.laps):
        m = (lap == k) & gt.covers(est.stamps_ns)
        if m.sum() < 3:
            continue
        part = Trajectory(est.stamps_ns[m], est.poses[m])
        ate, T = absolute_trajectory_error(part, gt)
        T1 = T if T1 is None else T1
        aligned = T1 @ part.poses
        truth = gt.interpolate(part.stamps_ns)
        pos = np.linalg.norm(aligned[:, :3, 3] - truth[:, :3, 3], axis=1)
        rot = Rotation.from_matrix(np.einsum("nji,njk->nik", truth[:, :3, :3], aligned[:, :3, :3])).magnitude()
        out.append({"lap": k + 1, "ate_m": ate, "vs_lap1_m": float(np.sqrt(np.mean(pos**2))),
                    "vs_lap1_deg": float(np.degrees(np.sqrt(np.mean(rot**2))))})
    return out


REVEAL_CELL_M = 0.15  # a surface at the in-scan versions' own resolution (live.fast_cell_m, their Poisson cell)


def revealed_cells(replay, mapped_stamps: list[int], traj, cfg) -> np.ndarray:
    """Per mapped frame (`mapped_stamps`, in order), how many REVEAL_CELL_M cells of the map its returns are the first
    to reach: the surface it reveals. Each frame's returns within the fusion's range limits are put in the map
    frame by the run's own trajectory (deskewed per column, as the loop maps them)."""
    from limrsf.drivers.sources import open_source
    from limrsf.fusion.deskew import frame_span_ns, to_map
    from limrsf.fusion.voxel_map import voxel_keys

    where = {int(s): i for i, s in enumerate(mapped_stamps)}
    source = open_source(replay) if isinstance(replay, Path) else replay
    keys, owner = [], []
    f = cfg.fusion
    for frame in source.lidar_frames():
        i = where.get(frame_span_ns(frame)[1]) if frame.returns.any() else None
        if i is None or not traj.covers(np.array(frame_span_ns(frame))).all():
            continue
        rng = np.linalg.norm(frame.xyz, axis=2)
        use = frame.returns & (rng >= f.min_range_m) & (rng <= f.max_range_m)
        k = np.unique(voxel_keys(to_map(frame, traj)[use], REVEAL_CELL_M))
        keys.append(k)
        owner.append(np.full(len(k), i, np.int64))
    if not keys:
        return np.zeros(len(mapped_stamps), np.int64)
    _, first = np.unique(np.concatenate(keys), return_index=True)  # frames in order: the first frame to reach each
    return np.bincount(np.concatenate(owner)[first], minlength=len(mapped_stamps))


def child(session: Path, speed: float, sets: list[str], laps: int = 0) -> dict:
    """One replay at `speed` (with `laps`, the closed walk that many times: `Laps`) with a fake Unity client; its
    numbers."""
    from limrsf.config import load_config
    from limrsf.live import run_live
    from limrsf.mr_client.fake_unity import FakeUnityConnection, MeshReceiver

    cfg = load_config(None, ["serve.port=0", *sets])
    conns: list[FakeUnityConnection] = []

    def serving(info) -> None:
        conn = FakeUnityConnection(info.host, info.port)
        MeshReceiver(conn, info.topic)
        conn.connect()
        conn.wait_messages(info.topic, 1, 30)
        conns.append(conn)

    from limrsf.drivers.sources import open_source
    from limrsf.trajectory import read_tum

    replay = Laps(open_source(session), laps) if laps else session
    with tempfile.TemporaryDirectory() as tmp:
        res = run_live(replay, session / "gt" / "camera.yaml", session / "gt" / "extrinsics.yaml", cfg,
                       out=Path(tmp) / "out", speed=speed, serve=True, on_serving=serving, show_status=False)
        traj = read_tum(Path(tmp) / "out" / "poses.tum")
        drift = lap_drift(traj, replay) if laps else []
    reveals = revealed_cells(replay, [st for st, _ in res.frames], traj, cfg)
    r = res.report
    conn = conns[0]
    conn.wait_messages("/limrsf/mesh", r["updates"], 30)
    got = sorted((m.message.header.stamp_ns, m.decoded_ns) for m in conn.received if m.topic == "/limrsf/mesh")
    conn.close()
    stamps = [s for s, _ in got]
    lat, weight = [], []
    for (stamp, arrived_ns), cells in zip(res.frames, reveals):
        k = bisect.bisect_left(stamps, stamp)  # the first version holding this frame
        if k < len(got):
            lat.append((got[k][1] - arrived_ns) / 1e9)
            weight.append(cells)
    by_surface = np.repeat(lat, weight)  # each revealed cell takes the latency of the frame that revealed it
    return {"speed": speed, "frames_in": r["frames_in"], "dropped": r["frames_dropped"], "mapped": r["frames_mapped"],
            "versions": len(got), "mesh_s_p50": r["mesh_s"]["p50"], "frame_ms_p50": 1e3 * r["frame_s"]["p50"],
            "frame_ms_p95": 1e3 * r["frame_s"]["p95"], "lat_p50": float(np.percentile(lat, 50)),
            "lat_p95": float(np.percentile(lat, 95)), "lat_n": len(lat),
            "reveal_p50": float(np.percentile(by_surface, 50)), "reveal_p95": float(np.percentile(by_surface, 95)),
            "reveal_cells": int(len(by_surface)), "reveal_frames": int(np.count_nonzero(weight)), "peak_rss_mb": r["peak_rss_mb"],
            "voxels": r["map_voxels"], "duration_s": r["duration_s"], "laps": laps, "colored": r["frames_colored"],
            "voxels_under_3": r["coverage"]["voxels_under_3_returns"], "drift": drift,
            "refine_off": next((w.split(" frame ")[1].split(":")[0] for w in r["warnings"]
                                if w.startswith("odometry refinement off")), None), "warnings": r["warnings"],
            "rss_loop_mb": r["peak_rss_mb_by_process"]["loop"], "rss_mesher_mb": r["peak_rss_mb_by_process"]["mesher"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speeds", default="1,2,4", help="replay speeds, comma-separated")
    ap.add_argument("--seed", type=int, default=101)
    ap.add_argument("--lab", action="store_true", help="the paper's 12 x 10 m lab (its 90 s walk) instead of the "
                    "small room")
    ap.add_argument("--small-duration", type=float, metavar="S", help="simulate a longer walk in the small room "
                    "(sim.small_duration_s; default the simulator's 6 s): peak RSS against session length")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="configuration overrides")
    ap.add_argument("--compare", action="append", default=[], metavar="KEY=VALUE",
                    help="also run 1x with these overrides (the baseline) and print the latency ratio")
    ap.add_argument("--laps", help="memory against session length: a closed walk (sim.walk_shape=closed) replayed "
                    "this many times, comma-separated, at 1x (instead of --speeds)")
    ap.add_argument("--child", nargs=3, metavar=("SESSION", "SPEED", "LAPS"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(Path(args.child[0]), float(args.child[1]), args.set, int(args.child[2]))), flush=True)
        return 0

    import dataclasses

    from limrsf.config import Config

    print(machine_line())
    cfg = Config()
    name = f"{'lab' if args.lab else 'small'}-{args.seed}"
    if args.small_duration:
        cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, small_duration_s=args.small_duration))
        name += f"-{args.small_duration:g}s"
    if args.laps:
        cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, walk_shape="closed"))
        name += "-closed"
    session = cached_session(name, cfg, args.seed, not args.lab)
    room = "the paper's lab" if args.lab else "small room"
    runs = [(1.0, int(n), []) for n in args.laps.split(",")] if args.laps else \
        [(float(s), 0, []) for s in args.speeds.split(",")]
    if args.compare:
        runs.append((1.0, 0, args.compare))
    rows = []
    for speed, laps, extra in runs:
        cmd = [sys.executable, __file__, "--child", str(session), str(speed), str(laps)] + \
            [f"--set={s}" for s in args.set + extra]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
        if r.returncode != 0:
            print(f"speed {speed:g}x failed:\n{r.stderr}", file=sys.stderr)
            return 1
        rows.append({**json.loads(r.stdout.strip().splitlines()[-1]), "extra": extra})
        print(f"  {speed:g}x" + (f", {laps} lap(s)" if laps else "") + f" done: {rows[-1]}", file=sys.stderr,
              flush=True)
    if args.laps:
        return memory_table(rows, args, room)
    print(f"\n{room}, seed {args.seed}, {rows[0]['frames_in'] / 10:g} s walk, 1024x10 (10 Hz); configuration "
          f"overrides: {', '.join(args.set) or 'none'}\n")
    print("| replay speed | frames in | dropped | mesh versions | mesh s / version | frame ms p50 / p95 | "
          "scan-to-hologram, every frame, p50 / p95 s | ... each surface from the frame revealing it, p50 / p95 s | "
          "peak RSS MB |")
    print("|---|---|---|---|---|---|---|---|---|")
    for w in rows:
        label = f"{w['speed']:g}x" + (f", {', '.join(w['extra'])}" if w["extra"] else "")
        print(f"| {label} | {w['frames_in']} | {w['dropped']} | {w['versions']} | {w['mesh_s_p50']:.1f} | "
              f"{w['frame_ms_p50']:.0f} / {w['frame_ms_p95']:.0f} | {w['lat_p50']:.2f} / {w['lat_p95']:.2f} | "
              f"{w['reveal_p50']:.2f} / {w['reveal_p95']:.2f} | {w['peak_rss_mb']:.0f} |")
    base = next((w for w in rows if w["extra"]), None)
    rows = [w for w in rows if not w["extra"]]
    clean = [w["speed"] for w in rows if w["dropped"] == 0]
    print(f"\nthroughput: nothing dropped up to {max(clean):g}x the sensor rate ({10 * max(clean):g} frames/s) of the "
          f"speeds tried" if clean else "\nthroughput: frames dropped at every speed tried")
    one = next((w for w in rows if w["speed"] == 1.0), None)
    if one is not None:
        print(f"revealed surface: {one['reveal_cells']:,} cells of {REVEAL_CELL_M:g} m, first reached by "
              f"{one['reveal_frames']} of {one['lat_n']} frames")
        for what, p95 in (("each revealed surface", one["reveal_p95"]), ("every frame", one["lat_p95"])):
            print(f"target p95 < 3 s at 1x, {what}: {'met' if p95 < 3.0 else 'not met'} ({p95:.2f} s); "
                  f"{180.0 / p95:.0f}x sooner than the paper's batch (about 3 minutes of meshing)")
    if one is not None and base is not None:
        print(f"against the baseline ({', '.join(base['extra'])}), same run: every frame p50 "
              f"x{one['lat_p50'] / base['lat_p50']:.2f}, p95 x{one['lat_p95'] / base['lat_p95']:.2f}; each revealed "
              f"surface p95 x{one['reveal_p95'] / base['reveal_p95']:.2f}; mesh s / version "
              f"x{one['mesh_s_p50'] / base['mesh_s_p50']:.2f}")
    print(load_line())
    return 0


def memory_table(rows: list[dict], args, room: str) -> int:
    """Peak RSS against session length (the lap replays of the closed walk), and the odometry's drift per lap."""
    lap_s = rows[0]["frames_in"] / max(rows[0]["laps"], 1) / 10
    print(f"\n{room}, seed {args.seed}, a closed {lap_s:g} s walk replayed lap after lap; 1x; configuration "
          f"overrides: {', '.join(args.set) or 'none'}\n")
    print("| laps | session s | frames in | dropped | frames coloured | odometry refined | map voxels | voxels under 3 "
          "returns | peak RSS loop MB | peak RSS mesher MB | scan-to-hologram p95 s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for w in rows:
        refined = "all frames" if w["refine_off"] is None else f"until frame {w['refine_off']}"
        print(f"| {w['laps']} | {w['frames_in'] / 10:.0f} | {w['frames_in']} | {w['dropped']} | {w['colored']} | "
              f"{refined} | {w['voxels']:,} | {w['voxels_under_3']:,} | {w['rss_loop_mb']:.0f} | "
              f"{w['rss_mesher_mb']:.0f} | {w['lat_p95']:.2f} |")
    for w in rows:  # what else the loop said (a version not made, a mesher restarted): it changes the peaks
        for text in (t for t in w["warnings"] if not t.startswith("odometry refinement off")):
            print(f"\n{w['laps']} laps: warning: {text}")
    a, b = rows[0], rows[-1]
    print(f"\nfrom {a['laps']} to {b['laps']} laps ({b['frames_in'] / max(a['frames_in'], 1):.0f}x the session "
          f"length): peak RSS loop x{b['rss_loop_mb'] / max(a['rss_loop_mb'], 1.0):.2f}, mesher "
          f"x{b['rss_mesher_mb'] / max(a['rss_mesher_mb'], 1.0):.2f}, both "
          f"x{(b['rss_loop_mb'] + b['rss_mesher_mb']) / max(a['rss_loop_mb'] + a['rss_mesher_mb'], 1.0):.2f}; "
          f"map voxels x{b['voxels'] / max(a['voxels'], 1):.2f}")
    if b["drift"]:
        print(f"\nodometry against the truth, lap by lap ({b['laps']} laps): ATE (the lap aligned alone) and the "
              "error with the first lap's alignment (where the lap maps the room against where the first put it)\n")
        print("| lap | ATE m | against lap 1, m | against lap 1, deg |")
        print("|---|---|---|---|")
        for d in b["drift"]:
            print(f"| {d['lap']} | {d['ate_m']:.3f} | {d['vs_lap1_m']:.3f} | {d['vs_lap1_deg']:.2f} |")
    print(load_line())
    return 0


if __name__ == "__main__":
    sys.exit(main())

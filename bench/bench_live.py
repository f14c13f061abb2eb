"""Benchmark: `limrsf live --replay` on the small synthetic room, scan to hologram (issue 14).

The small room (`limrsf sim room --small`, 60 frames of an OS0-32 at 1024x10) is replayed on its sensor clock at
each `--speeds` multiple, each run in its own process (so that peak RSS is that run's), through the whole loop:
bounded queue, plain kiss-icp, colourising and fusing into the voxel map, the mesh stage (fast mode, whole map)
every `live.update_period_s`, and the `limrsf serve` server with a fake Unity client (`fake_unity`: the
connector's bytes and the MeshReceiver) connected from the first version on.

Scan-to-hologram latency of a frame: from its release by the (replayed) sensor to the moment the client has
decoded the first mesh version that holds it (header stamp >= the frame's sensor time); wall clock in both
processes' threads, one clock. Printed per speed: frames in / dropped, mesh versions, mesh time per version,
mapping time per frame, latency p50 / p95, peak RSS. Throughput: the highest speed with nothing dropped, as a
multiple of the sensor rate. Target (issue 14): p95 under 3 s at 1x.

Memory against session length (`--passes 1,2,4`): the walk replayed forth and back that many times, at 1x, its
frames re-stamped one after another (a back-and-forth walk over the same room, poses continuous: the map's area
stays, the session grows); peak RSS of the loop's process and of the mesher's, and the map's size.

    .venv/bin/python bench/bench_live.py [--speeds 1,2,4] [--seed 101] [--small-duration 30] [--set mesh.fast_cell_m=0.12]
    .venv/bin/python bench/bench_live.py --passes 1,2,4 --seed 0 --small-duration 30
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


class BackAndForth:
    """A recorded session whose LiDAR frames come `passes` times, every other pass in reverse order, re-stamped
    frame after frame at the sensor's period (camera frames are only the first pass's: later passes are uncoloured)."""

    def __init__(self, source, passes: int) -> None:
        self._source, self.passes = source, passes

    def __getattr__(self, name):
        return getattr(self._source, name)

    def lidar_frames(self):
        from dataclasses import replace

        frames = list(self._source.lidar_frames())
        period = int(np.median(np.diff([f.timestamps_ns[0] for f in frames])))
        t0 = int(frames[0].timestamps_ns[0])
        j = 0
        for p in range(self.passes):
            for f in (frames if p % 2 == 0 else frames[::-1]):
                yield replace(f, frame_id=j, timestamps_ns=f.timestamps_ns - f.timestamps_ns[0] + t0 + j * period)
                j += 1


def child(session: Path, speed: float, sets: list[str], passes: int = 1) -> dict:
    """One replay at `speed` (the walk forth and back `passes` times) with a fake Unity client; its numbers."""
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

    replay = BackAndForth(open_source(session), passes) if passes > 1 else session
    with tempfile.TemporaryDirectory() as tmp:
        res = run_live(replay, session / "gt" / "camera.yaml", session / "gt" / "extrinsics.yaml", cfg,
                       out=Path(tmp) / "out", speed=speed, serve=True, on_serving=serving, show_status=False)
    r = res.report
    conn = conns[0]
    conn.wait_messages("/limrsf/mesh", r["updates"], 30)
    got = sorted((m.message.header.stamp_ns, m.decoded_ns) for m in conn.received if m.topic == "/limrsf/mesh")
    conn.close()
    stamps = [s for s, _ in got]
    lat = []
    for stamp, arrived_ns in res.frames:
        k = bisect.bisect_left(stamps, stamp)  # the first version holding this frame
        if k < len(got):
            lat.append((got[k][1] - arrived_ns) / 1e9)
    return {"speed": speed, "frames_in": r["frames_in"], "dropped": r["frames_dropped"], "mapped": r["frames_mapped"],
            "versions": len(got), "mesh_s_p50": r["mesh_s"]["p50"], "frame_ms_p50": 1e3 * r["frame_s"]["p50"],
            "frame_ms_p95": 1e3 * r["frame_s"]["p95"], "lat_p50": float(np.percentile(lat, 50)),
            "lat_p95": float(np.percentile(lat, 95)), "lat_n": len(lat), "peak_rss_mb": r["peak_rss_mb"],
            "voxels": r["map_voxels"], "duration_s": r["duration_s"], "passes": passes,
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
    ap.add_argument("--passes", help="memory against session length: the walk forth and back this many times, "
                    "comma-separated, at 1x (instead of --speeds)")
    ap.add_argument("--child", nargs=3, metavar=("SESSION", "SPEED", "PASSES"), help=argparse.SUPPRESS)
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
    session = cached_session(name, cfg, args.seed, not args.lab)
    room = "the paper's lab" if args.lab else "small room"
    runs = [(1.0, int(p), []) for p in args.passes.split(",")] if args.passes else \
        [(float(s), 1, []) for s in args.speeds.split(",")]
    if args.compare:
        runs.append((1.0, 1, args.compare))
    rows = []
    for speed, passes, extra in runs:
        cmd = [sys.executable, __file__, "--child", str(session), str(speed), str(passes)] + \
            [f"--set={s}" for s in args.set + extra]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
        if r.returncode != 0:
            print(f"speed {speed:g}x failed:\n{r.stderr}", file=sys.stderr)
            return 1
        rows.append({**json.loads(r.stdout.strip().splitlines()[-1]), "extra": extra})
        print(f"  {speed:g}x, {passes} pass(es) done: {rows[-1]}", file=sys.stderr, flush=True)
    if args.passes:
        return memory_table(rows, args, room)
    print(f"\n{room}, seed {args.seed}, {rows[0]['frames_in'] / 10:g} s walk, 1024x10 (10 Hz); configuration "
          f"overrides: {', '.join(args.set) or 'none'}\n")
    print("| replay speed | frames in | dropped | mesh versions | mesh s / version | frame ms p50 / p95 | "
          "scan-to-hologram p50 / p95 s | peak RSS MB |")
    print("|---|---|---|---|---|---|---|---|")
    for w in rows:
        label = f"{w['speed']:g}x" + (f", {', '.join(w['extra'])}" if w["extra"] else "")
        print(f"| {label} | {w['frames_in']} | {w['dropped']} | {w['versions']} | {w['mesh_s_p50']:.1f} | "
              f"{w['frame_ms_p50']:.0f} / {w['frame_ms_p95']:.0f} | {w['lat_p50']:.2f} / {w['lat_p95']:.2f} | "
              f"{w['peak_rss_mb']:.0f} |")
    base = next((w for w in rows if w["extra"]), None)
    rows = [w for w in rows if not w["extra"]]
    clean = [w["speed"] for w in rows if w["dropped"] == 0]
    print(f"\nthroughput: nothing dropped up to {max(clean):g}x the sensor rate ({10 * max(clean):g} frames/s) of the "
          f"speeds tried" if clean else "\nthroughput: frames dropped at every speed tried")
    one = next((w for w in rows if w["speed"] == 1.0), None)
    if one is not None:
        print(f"target p95 < 3 s at 1x: {'met' if one['lat_p95'] < 3.0 else 'not met'} ({one['lat_p95']:.2f} s); "
              f"{180.0 / one['lat_p95']:.0f}x sooner than the paper's batch (about 3 minutes of meshing)")
    if one is not None and base is not None:
        print(f"against the baseline ({', '.join(base['extra'])}), same run: p50 x{one['lat_p50'] / base['lat_p50']:.2f}, "
              f"p95 x{one['lat_p95'] / base['lat_p95']:.2f}, mesh s / version x{one['mesh_s_p50'] / base['mesh_s_p50']:.2f}")
    print(load_line())
    return 0


def memory_table(rows: list[dict], args, room: str) -> int:
    """Peak RSS against session length (the back-and-forth replays)."""
    print(f"\n{room}, seed {args.seed}, walked forth and back; 1x; configuration overrides: "
          f"{', '.join(args.set) or 'none'}\n")
    print("| passes | session s | frames in | dropped | map voxels | peak RSS loop MB | peak RSS mesher MB | "
          "scan-to-hologram p95 s |")
    print("|---|---|---|---|---|---|---|---|")
    for w in rows:
        print(f"| {w['passes']} | {w['frames_in'] / 10:.0f} | {w['frames_in']} | {w['dropped']} | {w['voxels']:,} | "
              f"{w['rss_loop_mb']:.0f} | {w['rss_mesher_mb']:.0f} | {w['lat_p95']:.2f} |")
    a, b = rows[0], rows[-1]
    grow = (b["rss_loop_mb"] + b["rss_mesher_mb"]) / max(a["rss_loop_mb"] + a["rss_mesher_mb"], 1.0)
    print(f"\n{b['frames_in'] / max(a['frames_in'], 1):.0f}x the session length: peak RSS x{grow:.2f}, map voxels "
          f"x{b['voxels'] / max(a['voxels'], 1):.2f}")
    print(load_line())
    return 0


if __name__ == "__main__":
    sys.exit(main())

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

    .venv/bin/python bench/bench_live.py [--speeds 1,2,4] [--seed 101] [--small-duration 30] [--set mesh.fast_cell_m=0.12]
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


def child(session: Path, speed: float, sets: list[str]) -> dict:
    """One replay at `speed` with a fake Unity client; its numbers as a dict."""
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

    with tempfile.TemporaryDirectory() as tmp:
        res = run_live(session, session / "gt" / "camera.yaml", session / "gt" / "extrinsics.yaml", cfg,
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
            "voxels": r["map_voxels"], "duration_s": r["duration_s"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speeds", default="1,2,4", help="replay speeds, comma-separated")
    ap.add_argument("--seed", type=int, default=101)
    ap.add_argument("--small-duration", type=float, metavar="S", help="simulate a longer walk in the small room "
                    "(sim.small_duration_s; default the simulator's 6 s): peak RSS against session length")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="configuration overrides")
    ap.add_argument("--child", nargs=2, metavar=("SESSION", "SPEED"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(Path(args.child[0]), float(args.child[1]), args.set)), flush=True)
        return 0

    import dataclasses

    from limrsf.config import Config

    print(machine_line())
    cfg = Config()
    name = f"small-{args.seed}"
    if args.small_duration:
        cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, small_duration_s=args.small_duration))
        name += f"-{args.small_duration:g}s"
    session = cached_session(name, cfg, args.seed, True)
    rows = []
    for speed in (float(s) for s in args.speeds.split(",")):
        cmd = [sys.executable, __file__, "--child", str(session), str(speed)] + [f"--set={s}" for s in args.set]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
        if r.returncode != 0:
            print(f"speed {speed:g}x failed:\n{r.stderr}", file=sys.stderr)
            return 1
        rows.append(json.loads(r.stdout.strip().splitlines()[-1]))
        print(f"  {speed:g}x done: {rows[-1]}", file=sys.stderr, flush=True)
    print(f"\nsmall room, seed {args.seed}, {rows[0]['frames_in'] / 10:g} s walk, 1024x10 (10 Hz); configuration "
          f"overrides: {', '.join(args.set) or 'none'}\n")
    print("| replay speed | frames in | dropped | mesh versions | mesh s / version | frame ms p50 / p95 | "
          "scan-to-hologram p50 / p95 s | peak RSS MB |")
    print("|---|---|---|---|---|---|---|---|")
    for w in rows:
        print(f"| {w['speed']:g}x | {w['frames_in']} | {w['dropped']} | {w['versions']} | {w['mesh_s_p50']:.1f} | "
              f"{w['frame_ms_p50']:.0f} / {w['frame_ms_p95']:.0f} | {w['lat_p50']:.2f} / {w['lat_p95']:.2f} | "
              f"{w['peak_rss_mb']:.0f} |")
    clean = [w["speed"] for w in rows if w["dropped"] == 0]
    print(f"\nthroughput: nothing dropped up to {max(clean):g}x the sensor rate ({10 * max(clean):g} frames/s) of the "
          f"speeds tried" if clean else "\nthroughput: frames dropped at every speed tried")
    one = next((w for w in rows if w["speed"] == 1.0), None)
    if one is not None:
        print(f"target p95 < 3 s at 1x: {'met' if one['lat_p95'] < 3.0 else 'not met'} ({one['lat_p95']:.2f} s)")
    print(load_line())
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Benchmark: `limrsf audit` over small sessions, without Dask and on a LocalCluster of 1 and 2 workers (issue 15).

The sessions are `--sessions` copies of one simulated small-room session (6 s walk, seed 0, out/bench/small-0),
without their calibration captures: the audit is given the session's true camera.yaml and extrinsics.yaml, so every
session runs drivers, fusion (truth poses), mesh, serve and eval; `--voxel` (fusion map voxel) and `--views`
(rendered camera frames per session) keep a session to seconds. Each run writes into a fresh folder (a re-run
would skip every session). Prints:

- sessions per minute for the plain loop in this process (`--workers 0`) and for 1 and 2 workers;
- the overhead of Dask against the plain loop (same sessions, same run): wall time and its ratio, and the cost of
  one scheduled task measured with no-op tasks on the 2-worker cluster;
- a scaling estimate to `--estimate` workers from the measured per-session compute time, tasks per session, the
  per-task scheduler cost and the data sizes (inputs read, outputs written, results returned to the client), with
  the limit each one sets; the shared file system's bandwidth is an assumption (`--fs-mb-s`), not a measurement.

    .venv/bin/python bench/bench_audit.py [--sessions 4] [--voxel 0.1] [--views 1] [--estimate 100] [--fs-mb-s 1000]
"""

from __future__ import annotations

import argparse
import logging
import pickle
import shutil
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import yaml

from limrsf.audit.runner import run_audit
from limrsf.config import Config
from common import cached_session, load_line, machine_line  # bench/ is on sys.path when run as a script


def folder_bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def make_sessions(src: Path, root: Path, n: int) -> list[Path]:
    """`n` copies of the session `src` without calibration captures (the audit is given the calibration)."""
    out = []
    for k in range(n):
        d = root / f"session-{k:03d}"
        shutil.copytree(src, d, ignore=shutil.ignore_patterns("calib"))
        info = yaml.safe_load((d / "session.yaml").read_text())
        info.pop("calibration", None)
        (d / "session.yaml").write_text(yaml.safe_dump(info))
        out.append(d)
    return out


def task_cost_ms(n_tasks: int = 2000) -> float:
    """Scheduler round trip per task: `n_tasks` no-op tasks on a fresh 2-worker LocalCluster, ms per task."""
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None,
                      silence_logs=logging.CRITICAL) as cluster, Client(cluster) as client:
        client.gather(client.map(int, range(50), pure=False))  # warm up
        t = time.monotonic()
        client.gather(client.map(int, range(n_tasks), pure=False))
        return 1000 * (time.monotonic() - t) / n_tasks


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=int, default=4)
    ap.add_argument("--voxel", type=float, default=0.1, help="fusion voxel size, m (default 0.1)")
    ap.add_argument("--views", type=int, default=1)
    ap.add_argument("--estimate", type=int, default=100, help="workers of the scaling estimate (default 100)")
    ap.add_argument("--fs-mb-s", type=float, default=1000.0,
                    help="assumed bandwidth of the shared file system, MB/s (default 1000: about 10 GbE)")
    args = ap.parse_args()
    print(machine_line())
    print()
    base = Config()
    cfg = replace(base, fusion=replace(base.fusion, voxel_size_m=args.voxel))
    src = cached_session("small-0", base, 0, True)
    gt = src / "gt"
    with tempfile.TemporaryDirectory(prefix="bench-audit-") as tmp:
        root = Path(tmp)
        sessions = make_sessions(src, root / "sessions", args.sessions)
        print(f"{args.sessions} copies of {src} (small room, 6 s walk), given calibration, fusion voxel "
              f"{args.voxel:g} m, {args.views} rendered view(s) per session; stages drivers, calib (given), fusion, "
              "mesh, serve, eval")
        print()
        runs = {}
        for workers in (0, 1, 2):
            out = root / f"out-{workers}"
            t = time.monotonic()
            r = run_audit(sessions, out, cfg, workers=workers, camera=gt / "camera.yaml",
                          extrinsics=gt / "extrinsics.yaml", views=args.views, show_progress=False)
            runs[workers] = (r, time.monotonic() - t, out)
            bad = [s["name"] for s in r.sessions if s["status"] != "ok"]
            if bad:
                raise SystemExit(f"sessions not ok with {workers} workers: {bad}")
        per_task_ms = task_cost_ms()
        plain, plain_wall, plain_out = runs[0]
        seconds = [sum(_record_seconds(plain_out, s["name"]).values()) for s in plain.sessions]
        stage_s: dict[str, list[float]] = {}
        for s in plain.sessions:
            for k, v in _record_seconds(plain_out, s["name"]).items():
                stage_s.setdefault(k, []).append(v)
        in_bytes = statistics.mean(folder_bytes(p) for p in sessions)
        out_bytes = statistics.mean(folder_bytes(plain_out / s["name"]) for s in plain.sessions)
        result_bytes = statistics.mean(len(pickle.dumps(s)) for s in plain.sessions)
        tasks_per_session = plain.tasks / len(plain.sessions)

    print("| run | workers | sessions | wall (s) | sessions / min | vs the plain loop |")
    print("|---|---:|---:|---:|---:|---:|")
    for workers, (r, wall, _) in runs.items():
        name = "plain loop in this process (--workers 0)" if workers == 0 else "LocalCluster, processes, 1 thread each"
        print(f"| {name} | {workers or 1} | {len(r.sessions)} | {wall:.1f} | {60 * len(r.sessions) / wall:.1f} | "
              f"{wall / plain_wall:.2f} |")
    print()
    d1 = runs[1][1] - plain_wall
    print(f"Dask overhead, 1 worker against the plain loop: {d1:+.1f} s over {args.sessions} sessions "
          f"({d1 / args.sessions:+.2f} s per session, ratio {runs[1][1] / plain_wall:.2f}; includes starting the "
          f"cluster); one scheduled task costs {per_task_ms:.2f} ms (no-op tasks, 2 workers)")
    print("per-stage compute in the plain loop, mean s: "
          + ", ".join(f"{k} {statistics.mean(v):.2f}" for k, v in stage_s.items()))
    print()
    T = statistics.mean(seconds)
    W = args.estimate
    compute = W / T * 60  # sessions / min when every worker computes all the time
    sched = 60 / (tasks_per_session * per_task_ms / 1000)  # one scheduler, tasks handled one after another
    fs = 60 * args.fs_mb_s * 1e6 / (in_bytes + out_bytes)  # every byte read and written over the shared FS
    client = 60 * 100e6 / result_bytes  # records of ~result_bytes over a 100 MB/s link to the client
    print(f"Scaling estimate to {W} workers (per session: {T:.1f} s of compute, {tasks_per_session:.0f} tasks, "
          f"{in_bytes / 1e6:.1f} MB read, {out_bytes / 1e6:.1f} MB written, {result_bytes / 1e3:.1f} kB of results "
          "to the client):")
    print(f"- compute: {W} x 60 / {T:.1f} s = {compute:.0f} sessions / min")
    print(f"- scheduler: 60 / ({tasks_per_session:.0f} tasks x {per_task_ms:.2f} ms) = {sched:.0f} sessions / min")
    print(f"- shared file system at {args.fs_mb_s:g} MB/s (assumed): {fs:.0f} sessions / min")
    print(f"- results to the client at 100 MB/s: {client:.0f} sessions / min")
    limit = min(("compute", compute), ("scheduler", sched), ("shared file system", fs), ("client", client),
                key=lambda x: x[1])
    print(f"=> about {limit[1]:.0f} sessions / min, limited by the {limit[0]} "
          f"({100 * limit[1] / compute:.0f} % of the compute bound)")
    print()
    print(load_line())


def _record_seconds(out: Path, name: str) -> dict[str, float]:
    import json

    return json.loads((out / name / "audit_session.json").read_text())["seconds"]


if __name__ == "__main__":
    main()

"""Benchmark of the foundation issue's speed targets, each as a ratio to its target in the same run.

- `limrsf sim room --small`: target < 10 s (wall clock of the command, interpreter start included)
- `limrsf sim room` (default 12 x 10 m lab, 90 s walk): target < 120 s
- `limrsf demo --quick` and `limrsf demo`: target < 300 s once set up
- the test suite (`pytest -q`, as `make test` runs it once .venv exists): target < 600 s

    .venv/bin/python bench/bench_foundation.py [--repeat 3] [--skip-default] [--skip-tests] [--skip-demo]

Prints a markdown table (paste it into docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def timed(cmd: list[str], cwd: Path) -> float:
    t = time.perf_counter()
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    dt = time.perf_counter() - t
    if r.returncode != 0:
        sys.exit(f"failed: {' '.join(cmd)}\n{r.stderr[-2000:]}")
    return dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skip-default", action="store_true")
    ap.add_argument("--skip-tests", action="store_true")
    ap.add_argument("--skip-demo", action="store_true")
    args = ap.parse_args()
    py = sys.executable
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        small = [timed([py, "-m", "limrsf", "--quiet", "sim", "room", "--small", "--out", str(tmp / f"s{k}")], tmp)
                 for k in range(args.repeat)]
        rows.append(("`limrsf sim room --small`", sorted(small)[len(small) // 2], 10.0, f"median of {args.repeat}"))
        if not args.skip_default:
            rows.append(("`limrsf sim room` (120 m^2, 90 s walk)",
                         timed([py, "-m", "limrsf", "--quiet", "sim", "room", "--out", str(tmp / "full")], tmp), 120.0, "1 run"))
        if not args.skip_demo:
            rows.append(("`limrsf demo --quick`",
                         timed([py, "-m", "limrsf", "--quiet", "demo", "--quick", "--out", str(tmp / "dq")], tmp), 300.0, "1 run"))
            rows.append(("`limrsf demo`", timed([py, "-m", "limrsf", "--quiet", "demo", "--out", str(tmp / "d")], tmp), 300.0, "1 run"))
        if not args.skip_tests:
            rows.append(("test suite (`pytest -q`)", timed([py, "-m", "pytest", "-q", "-x"], REPO), 600.0, "1 run"))
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}\n")
    print("| what | seconds | target s | time / target |")
    print("|---|---:|---:|---:|")
    for name, sec, target, note in rows:
        print(f"| {name} ({note}) | {sec:.1f} | {target:.0f} | {sec / target:.2f} |")


if __name__ == "__main__":
    main()

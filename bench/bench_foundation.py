"""Benchmark of the foundation issue's speed targets, each as a ratio to its target in the same run.

- `limrsf sim room --small`: target < 10 s (wall clock of the command, interpreter start included)
- `limrsf sim room` (default 12 x 10 m lab, 90 s walk): target < 120 s
- `limrsf demo` (the default 6 x 5 m room, 30 s walk): target about 120 s once set up, even on a busy machine;
  run twice into the same folder, the second run reuses the simulated session; `--quick` and `--room paper` too
- the test suite (`pytest -q -n auto --dist loadfile`, as `make test` runs it once .venv exists: a worker per
  core): target < 600 s; the counts of passed and skipped tests are read from pytest's summary line

    .venv/bin/python bench/bench_foundation.py [--repeat 3] [--skip-default] [--skip-tests] [--skip-demo]
        [--skip-paper-demo]

Prints a markdown table (paste it into docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import REPO, load_line, machine_line  # bench/ is on sys.path when run as a script


def timed(cmd: list[str], cwd: Path) -> float:
    return run(cmd, cwd)[0]


def run(cmd: list[str], cwd: Path) -> tuple[float, str]:
    """(wall seconds, stdout) of a command that must succeed."""
    t = time.perf_counter()
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    dt = time.perf_counter() - t
    if r.returncode != 0:
        sys.exit(f"failed: {' '.join(cmd)}\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
    return dt, r.stdout


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skip-default", action="store_true")
    ap.add_argument("--skip-tests", action="store_true")
    ap.add_argument("--skip-demo", action="store_true")
    ap.add_argument("--skip-paper-demo", action="store_true")
    args = ap.parse_args()
    print(machine_line() + "\n")
    py = sys.executable
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        # the suite first: it is the run that says whether everything else can be trusted
        if not args.skip_tests:
            sec, out = run([py, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-n", "auto", "--dist", "loadfile"], REPO)
            summary = next((ln for ln in reversed(out.splitlines()) if " passed" in ln), "?")
            counts = ", ".join(re.findall(r"\d+ (?:passed|skipped|failed|xfailed|errors?)", summary))
            rows.append((f"test suite (`pytest -q -n auto`, {os.cpu_count()} workers: {counts})", sec, 600.0, "1 run"))
        small = [timed([py, "-m", "limrsf", "--quiet", "sim", "room", "--small", "--out", str(tmp / f"s{k}")], tmp)
                 for k in range(args.repeat)]
        rows.append(("`limrsf sim room --small`", sorted(small)[len(small) // 2], 10.0, f"median of {args.repeat}"))
        if not args.skip_default:
            rows.append(("`limrsf sim room` (120 m^2, 90 s walk)",
                         timed([py, "-m", "limrsf", "--quiet", "sim", "room", "--out", str(tmp / "full")], tmp), 120.0, "1 run"))
        if not args.skip_demo:
            demo = [py, "-m", "limrsf", "--quiet", "demo"]
            rows.append(("`limrsf demo --quick`", timed(demo + ["--quick", "--out", str(tmp / "dq")], tmp), 120.0, "1 run"))
            rows.append(("`limrsf demo` (6 x 5 m room, 30 s walk)", timed(demo + ["--out", str(tmp / "d")], tmp), 120.0,
                         "first run"))
            rows.append(("`limrsf demo` again into the same folder", timed(demo + ["--out", str(tmp / "d")], tmp), 120.0,
                         "session reused"))
            if not args.skip_paper_demo:
                rows.append(("`limrsf demo --room paper` (12 x 10 m lab, 90 s walk)",
                             timed(demo + ["--room", "paper", "--out", str(tmp / "dp")], tmp), 300.0, "1 run"))
    print("| what | seconds | target s | time / target |")
    print("|---|---:|---:|---:|")
    for name, sec, target, note in rows:
        print(f"| {name} ({note}) | {sec:.1f} | {target:.0f} | {sec / target:.2f} |")
    print("\n" + load_line())


if __name__ == "__main__":
    main()

"""`limrsf audit SESSIONS... --out DIR`: the per-session stages (limrsf.session_pipeline) over many sessions, as Dask
tasks on a LocalCluster of this machine's cores or on an existing cluster (`scheduler`), then one summary.

Each session is a chain of tasks (limrsf.audit.tasks): check (up to date?), drivers, calib, fusion, mesh, then
serve and eval, then finish; chains of different sessions run side by side, so the mesh of one session runs while
another is colourised. Tasks are submitted with `retries` (a task whose worker dies is run again elsewhere by the
scheduler; an unexpected exception is retried); the futures of a session's stages are released as soon as they
are done, so a worker lost later does not make the scheduler recompute finished stages.
"""

from __future__ import annotations

import glob
import os
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from limrsf.audit.summary import RescanRules, write_summary
from limrsf.audit.tasks import DEPENDS, SessionJob, check, finish, one_line, run_plain, stage
from limrsf.config import Config
from limrsf.errors import AuditError, ConfigError, InputError
from limrsf.fileio import check_output, make_dir
from limrsf.session_pipeline import STAGES

RETRIES = 2  # per task, on top of the first try (Dask's, on another worker when the first one died)
CONNECT_TIMEOUT_S = 10.0  # an existing scheduler that does not answer within this is a one-line error
GLOB_CHARS = "*?["


@dataclass
class AuditResult:
    out: Path
    sessions: list[dict[str, Any]]
    workers: int
    wall_s: float
    tasks: int
    needs_rescan: list[tuple[str, list[str]]] = field(default_factory=list)

    def count(self, status: str) -> int:
        return sum(s["status"] == status for s in self.sessions)

    def summary_lines(self) -> list[str]:
        lines = [f"audit of {len(self.sessions)} sessions on {self.workers} worker(s), {self.tasks} tasks in "
                 f"{self.wall_s:.1f} s: {self.count('ok')} ok, {self.count('skipped')} skipped (up to date), "
                 f"{self.count('failed')} failed"]
        lines += [f"  failed  {s['name']}: {s['error']}" for s in self.sessions if s["status"] == "failed"]
        lines += [f"  rescan  {name}: {'; '.join(why)}" for name, why in self.needs_rescan]
        lines += [f"{self.out / 'audit.html'}: the report", f"{self.out / 'audit.json'}: its numbers"]
        return lines


def expand_sessions(items: Iterable[str | Path]) -> list[Path]:
    """Session folders, bags or pcaps, and glob patterns (expanded, sorted), each once, in the order given. A path
    that does not exist, or a pattern that matches nothing, is an InputError."""
    found: list[Path] = []
    for item in items:
        text = os.fspath(item)
        if any(c in text for c in GLOB_CHARS) and not Path(text).exists():
            matches = sorted(glob.glob(text))
            if not matches:
                raise InputError("matches no session folder, bag or pcap", text)
            found += [Path(m) for m in matches]
        elif Path(text).exists():
            found.append(Path(text))
        else:
            raise InputError("no such session folder, bag or pcap", text)
    seen: set[Path] = set()
    return [p for p in found if not (p.resolve() in seen or seen.add(p.resolve()))]


def session_jobs(paths: Sequence[Path], out: Path, stages: Sequence[str], camera: str | Path | None,
                 extrinsics: str | Path | None, views: int) -> list[SessionJob]:
    """One job per session; its output folder `out/NAME` (the folder's or file's name, `-2`, `-3` ... when taken)."""
    jobs, taken = [], set()
    for p in paths:
        base = p.name if p.is_dir() else p.stem
        name, k = base, 1
        while name in taken:
            k += 1
            name = f"{base}-{k}"
        taken.add(name)
        jobs.append(SessionJob(name, str(p.resolve()), str((out / name).resolve()), tuple(stages),
                               str(Path(camera).resolve()) if camera else None,
                               str(Path(extrinsics).resolve()) if extrinsics else None, int(views)))
    return jobs


def parse_stages(stages: str | Sequence[str] | None) -> tuple[str, ...]:
    """The selected stages in pipeline order ("mesh,eval" or a sequence; None: all of them)."""
    if stages is None:
        return STAGES
    names = [s.strip() for s in (stages.split(",") if isinstance(stages, str) else stages) if s.strip()]
    unknown = [s for s in names if s not in STAGES]
    if unknown or not names:
        raise ConfigError(f"unknown stage(s) {', '.join(unknown) or '(none given)'}: choose from {', '.join(STAGES)}")
    return tuple(s for s in STAGES if s in names)


def run_audit(sessions: Iterable[str | Path], out: str | Path, cfg: Config | None = None, *,
              scheduler: str | None = None, workers: int | None = None, stages: str | Sequence[str] | None = None,
              camera: str | Path | None = None, extrinsics: str | Path | None = None, views: int = 3,
              rules: RescanRules | None = None, show_progress: bool = True) -> AuditResult:
    """Audit `sessions` into `out` (see the module docstring); write `out/audit.json` and `out/audit.html`.

    `scheduler`: the address of an existing Dask scheduler (tcp://HOST:8786), used as it is; else a LocalCluster
    of `workers` processes (default: one per core) with one thread each; `workers=0`: no Dask, one session after
    another in this process. `camera`/`extrinsics`: the calibration of sessions without calibration captures.
    `views`: camera frames rendered per session for the image-similarity table. Poisson runs on one thread per
    task (`mesh.poisson_threads` 0 taken as 1): the sessions already run side by side, and one thread makes a
    session's results the same to the bit wherever and however often it runs.
    """
    cfg = cfg or Config()
    if cfg.mesh.poisson_threads == 0:
        cfg = replace(cfg, mesh=replace(cfg.mesh, poisson_threads=1))
    t0 = time.monotonic()
    if workers is not None and workers < 0:
        raise ConfigError(f"--workers {workers}: give 0 (no Dask) or more")
    if workers == 0 and scheduler:
        raise ConfigError("--workers 0 runs without Dask: give it or --scheduler, not both")
    if bool(camera) != bool(extrinsics):
        raise ConfigError("give --camera and --extrinsics together (the calibration of sessions without captures)")
    selected = parse_stages(stages)
    root = check_output(out, folder=True)  # created by the first task that writes into it
    jobs = session_jobs(expand_sessions(sessions), root, selected, camera, extrinsics, views)
    if workers == 0:
        records = [run_plain(j, cfg) for j in jobs]
        n_workers, n_tasks = 0, sum(len(j.stages) + 2 for j in jobs)
    else:
        records, n_workers, n_tasks = _run_dask(jobs, cfg, scheduler, workers, show_progress)
    wall = time.monotonic() - t0
    rescan = write_summary(make_dir(root), records, n_workers, wall, rules or RescanRules())
    return AuditResult(root, records, n_workers, wall, n_tasks, rescan)


def _run_dask(jobs: list[SessionJob], cfg: Config, scheduler: str | None, workers: int | None,
              show_progress: bool) -> tuple[list[dict], int, int]:
    """Submit every job's chain, follow them, and return (records in the order of `jobs`, workers, tasks)."""
    import logging

    from distributed import Client, LocalCluster

    cluster = None
    if scheduler:
        client = _connect(scheduler)
    else:
        n = workers or os.cpu_count() or 1
        # Loopback only, no dashboard (it would need bokeh and a port): the cluster lives as long as this call.
        # Its own logs are silenced: on a busy machine closing it can log a worker's missed heartbeat with a
        # traceback, and what went wrong in a task is in audit.json.
        try:
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                   dashboard_address=None, silence_logs=logging.CRITICAL)
        except (OSError, RuntimeError) as exc:
            raise AuditError(f"cannot start a local Dask cluster of {n} workers: {' '.join(str(exc).split())}") from exc
        client = Client(cluster)
    try:
        n_workers = len(client.scheduler_info()["workers"])
        finals, stage_futures = _submit(client, jobs, cfg)
        n_tasks = len(stage_futures) + len(finals)
        _follow(client, finals, stage_futures, show_progress)
        return [_record(job, fut) for job, fut in zip(jobs, finals)], n_workers, n_tasks
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _connect(address: str):
    """A Client of the existing scheduler at `address`; an address that is malformed or does not answer is an
    AuditError naming it (no cluster of our own is started instead)."""
    from distributed import Client

    try:
        return Client(address, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise AuditError(f"cannot connect to the Dask scheduler within {CONNECT_TIMEOUT_S:g} s: "
                         f"{' '.join(str(exc).split()) or type(exc).__name__}", address) from exc


def _submit(client, jobs: list[SessionJob], cfg: Config):
    """Every job's chain as futures: (the finish future of each job, every other future)."""
    finals, others = [], []
    # The configuration (a few kB) goes with every task rather than scattered once: scattered data is not
    # recomputable, so a cluster that lost every worker holding it could not finish.
    for job in jobs:
        key = f"{job.name}-{time.time_ns()}"  # unique per run: a re-run is never served an old result
        checked = client.submit(check, job, cfg, key=f"check-{key}", retries=RETRIES, pure=False)
        done: dict[str, Any] = {}
        for name in job.stages:
            deps = [done[d] for d in DEPENDS[name] if d in done]
            done[name] = client.submit(stage, name, job, cfg, checked, *deps, key=f"{name}-{key}",
                                       retries=RETRIES, pure=False)
        finals.append(client.submit(finish, job, cfg, checked, *done.values(), key=f"finish-{key}",
                                    retries=RETRIES, pure=False))
        others += [checked, *done.values()]
    return finals, others


def _follow(client, finals: list, others: list, show_progress: bool) -> None:
    """Wait for every future, with a progress line over all tasks on stderr (done / running / failed, ETA).
    Stage futures are dropped when done (their results are small records the next tasks already hold)."""
    from distributed import wait

    pending = set(finals) | set(others)
    total = len(pending)
    done = failed = 0
    t0 = time.monotonic()
    line = _ProgressLine(show_progress)
    while pending:
        try:
            finished, pending = wait(pending, timeout=0.5, return_when="FIRST_COMPLETED")
        except TimeoutError:
            finished = set()
        for f in finished:
            done += 1
            if f.status == "error" or (f.status == "finished" and _failed_result(f)):
                failed += 1
        others[:] = [f for f in others if f not in finished]  # release finished stages
        del finished
        running = sum(len(v) for v in client.processing().values())
        elapsed = time.monotonic() - t0
        eta = elapsed / done * (total - done) if done else float("nan")
        line.show(done, total, running, failed, elapsed, eta, final=not pending)


def _failed_result(fut) -> bool:
    """Whether a finished task's record says failed (a user error ends a chain without a Dask error): a stage's,
    or the check of a session that cannot be audited."""
    r = fut.result()
    return r.get("state") == "failed" or ("skip" in r and bool(r.get("error")))


def _record(job: SessionJob, fut) -> dict[str, Any]:
    """The session's record from its finish future; a chain Dask gave up on (a bug's exception after its retries,
    a task that killed its workers) is a failed session with that exception's line."""
    try:
        return fut.result()
    except Exception as exc:  # noqa: BLE001 - any task failure, already retried by Dask, fails only this session
        return {"name": job.name, "path": job.path, "out": job.out, "status": "failed", "error": one_line(exc),
                "metrics": {}, "lines": {}}


class _ProgressLine:
    """`audit  tasks 12/40 done, 2 running, 1 failed, 35 s, ETA 80 s` on stderr: redrawn in place on a terminal,
    a line every 10 s otherwise (as limrsf.progress)."""

    def __init__(self, enabled: bool, stream=None) -> None:
        self.enabled, self.stream = enabled, stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.last = 0.0

    def show(self, done: int, total: int, running: int, failed: int, elapsed: float, eta: float,
             final: bool) -> None:
        now = time.monotonic()
        if not self.enabled or (not final and now - self.last < (0.5 if self.tty else 10.0)):
            return
        self.last = now
        eta_text = "ETA -" if eta != eta else f"ETA {eta:.0f} s"  # nan before the first task is done
        end = "\n" if final or not self.tty else "\r"
        self.stream.write(f"  audit  tasks {done}/{total} done, {running} running, {failed} failed, "
                          f"{elapsed:.0f} s, {eta_text}{end}")
        self.stream.flush()

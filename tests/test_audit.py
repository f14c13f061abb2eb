"""`limrsf audit`: several small sessions on a LocalCluster of 2 worker processes on loopback, one session corrupt and
one worker killed during the run, against the same audit run in this process without Dask.

The sessions are copies of the `small_session` fixture (the 6 s walk of the small room): "a-truth" keeps its ground
truth (poses and blind-spot truth), "b-odometry" has none (kiss-icp poses, no truth scores), "c-corrupt" has its
lidar.pcap cut to a third. None keeps its calibration captures: the audit is given the session's true camera.yaml
and extrinsics.yaml (--camera/--extrinsics), so no test pays for calibrating. A 0.1 m fusion voxel (a quarter of the
points) and one rendered view per session keep the work to seconds per session.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from limrsf.audit.runner import run_audit
from limrsf.cli import main
from limrsf.config import Config

CFG = replace(Config(), fusion=replace(Config().fusion, voxel_size_m=0.1))
GOOD = ("a-truth", "b-odometry")
# Every output is deterministic (the audit runs Poisson on one thread: mesh.poisson_threads), so byte-equal
# wherever it was made, and every metric equal.
EXACT_FILES = ("scan_000.ply", "colored.ply", "poses.tum", "mesh/mesh_full.ply", "mesh/mesh_simplified.ply")


def _strip(session_yaml: Path, keys: tuple[str, ...]) -> None:
    info = yaml.safe_load(session_yaml.read_text())
    for k in keys:
        info.pop(k, None)
    session_yaml.write_text(yaml.safe_dump(info))


@pytest.fixture(scope="module")
def sessions(small_session: Path, tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("audit-sessions")
    calib = root / "calibration"
    calib.mkdir()
    shutil.copy(small_session / "gt" / "camera.yaml", calib / "camera.yaml")
    shutil.copy(small_session / "gt" / "extrinsics.yaml", calib / "extrinsics.yaml")
    out = {"camera": calib / "camera.yaml", "extrinsics": calib / "extrinsics.yaml"}
    for name, keep_truth in (("a-truth", True), ("b-odometry", False), ("c-corrupt", True)):
        d = root / "sessions" / name
        shutil.copytree(small_session, d, ignore=shutil.ignore_patterns("calib", *(() if keep_truth else ("gt",))))
        _strip(d / "session.yaml", ("calibration",) if keep_truth else ("calibration", "ground_truth"))
        out[name] = d
    pcap = out["c-corrupt"] / "lidar.pcap"
    pcap.write_bytes(pcap.read_bytes()[: pcap.stat().st_size // 3])
    return out


def _audit(sessions: dict[str, Path], out: Path, **kw):
    return run_audit([sessions[n] for n in (*GOOD, "c-corrupt")], out, CFG, camera=sessions["camera"],
                     extrinsics=sessions["extrinsics"], views=1, show_progress=False, **kw)


@pytest.fixture(scope="module")
def reference(sessions, tmp_path_factory):
    """The audit without Dask: every task one after another in this process."""
    out = tmp_path_factory.mktemp("audit-plain")
    return out, _audit(sessions, out, workers=0)


def _numbers(metrics: dict, prefix: str = "") -> dict[str, float]:
    """Every number in a metrics document, by its path (timings and the per-view table left out)."""
    found: dict[str, float] = {}
    for k, v in metrics.items():
        if k in ("timings_s", "views", "folder", "warnings"):
            continue
        if isinstance(v, dict):
            found |= _numbers(v, f"{prefix}{k}.")
        elif isinstance(v, list):
            for i, x in enumerate(v):
                if isinstance(x, dict):
                    found |= _numbers(x, f"{prefix}{k}[{i}].")
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            found[prefix + k] = float(v)
    return found


def assert_same_results(ours: Path, theirs: Path, name: str) -> None:
    for f in EXACT_FILES:
        assert (ours / name / f).read_bytes() == (theirs / name / f).read_bytes(), f"{name}/{f} differs"
    for doc in ("metrics.json", "audit_session.json"):
        a = _numbers(json.loads((ours / name / doc).read_text()))
        b = _numbers(json.loads((theirs / name / doc).read_text()))
        if doc == "audit_session.json":  # its "seconds" are timings
            a = {k: v for k, v in a.items() if not k.startswith("seconds.")}
            b = {k: v for k, v in b.items() if not k.startswith("seconds.")}
        assert a.keys() == b.keys(), (name, doc, a.keys() ^ b.keys())
        off = {k: (a[k], b[k]) for k in a if a[k] != b[k] and not (math.isnan(a[k]) and math.isnan(b[k]))}
        assert not off, (name, doc, off)


def _kill_a_worker_during(client, prefix: str, timeout_s: float = 120.0) -> str:
    """SIGKILL the worker process running a task whose key starts with `prefix`, once one does; its address."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        for addr, keys in client.processing().items():
            if any(str(k).startswith(prefix) for k in keys):
                pid = client.run(os.getpid, workers=[addr])[addr]
                os.kill(pid, signal.SIGKILL)
                return addr
        time.sleep(0.05)
    raise AssertionError(f"no task {prefix}* ran within {timeout_s} s")


def test_cluster_audit_survives_a_killed_worker_and_a_corrupt_session(sessions, reference, tmp_path):
    import logging

    from distributed import Client, LocalCluster

    ref_out, ref = reference
    assert [s["status"] for s in ref.sessions] == ["ok", "ok", "failed"]
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None,
                      silence_logs=logging.CRITICAL) as cluster, Client(cluster) as client:
        result: dict = {}
        runner = threading.Thread(target=lambda: result.update(r=_audit(sessions, tmp_path,
                                                                        scheduler=cluster.scheduler_address)))
        runner.start()
        killed = _kill_a_worker_during(client, "mesh-")
        runner.join(timeout=300)
        assert not runner.is_alive() and "r" in result, "the audit did not finish"
        assert killed not in client.scheduler_info()["workers"]  # that worker really died (its nanny made a new one)
    res = result["r"]
    assert res.workers == 2
    status = {s["name"]: s for s in json.loads((tmp_path / "audit.json").read_text())["sessions"]}
    assert {n: status[n]["status"] for n in status} == {"a-truth": "ok", "b-odometry": "ok", "c-corrupt": "failed"}
    for name in GOOD:
        assert_same_results(tmp_path, ref_out, name)
        assert status[name]["error"] is None and (tmp_path / name / "report.html").stat().st_size > 10_000
    # Truth scores only where the session has a truth.
    assert "truth_f1" in status["a-truth"]["metrics"]["mesh"] and "truth_f1" not in status["b-odometry"]["metrics"]["mesh"]
    assert status["b-odometry"]["metrics"]["fusion"]["poses"] == "kiss-icp odometry"
    # The corrupt session: its one-line error, naming its pcap; nothing of it marked complete.
    err = status["c-corrupt"]["error"]
    assert str(sessions["c-corrupt"] / "lidar.pcap") in err and "truncated" in err and "\n" not in err
    assert not (tmp_path / "c-corrupt" / "provenance.toml").exists()
    # The summary page: the failed session first, with its error, and links to the good sessions' reports.
    page = (tmp_path / "audit.html").read_text()
    assert page.index("c-corrupt") < min(page.index(n) for n in GOOD) and "truncated" in page
    assert all(f"href='{n}/report.html'" in page for n in GOOD) and "c-corrupt/report.html" not in page


def test_rerun_skips_complete_sessions_and_redoes_changed_ones(sessions, reference, tmp_path):
    ref_out, _ = reference
    out = tmp_path / "audit"
    shutil.copytree(ref_out, out)  # complete results, as a first run leaves them
    # The results name their session by path: the copy's own records point at the same sessions, so they match.
    stamps = {n: (out / n / "colored.ply").stat().st_mtime_ns for n in GOOD}
    again = _audit(sessions, out, workers=1)  # a LocalCluster of our own, one worker
    status = {s["name"]: s["status"] for s in again.sessions}
    assert status == {"a-truth": "skipped", "b-odometry": "skipped", "c-corrupt": "failed"}
    assert {n: (out / n / "colored.ply").stat().st_mtime_ns for n in GOOD} == stamps  # no stage ran again
    stored = json.loads((ref_out / "a-truth" / "audit_session.json").read_text())["metrics"]
    assert next(s for s in again.sessions if s["name"] == "a-truth")["metrics"] == stored
    assert json.loads((out / "audit.json").read_text())["workers"] == 1
    # Another selection of stages is another audit: both sessions are redone (their drivers stage only, the rest of
    # their outputs left alone).
    third = _audit(sessions, out, workers=0, stages="drivers")
    assert {s["name"]: s["status"] for s in third.sessions} == {"a-truth": "ok", "b-odometry": "ok",
                                                                "c-corrupt": "failed"}
    assert (out / "b-odometry" / "colored.ply").stat().st_mtime_ns == stamps["b-odometry"]
    # A changed input (a note in one session.yaml changes its digest) redoes that session only.
    yaml_path = sessions["a-truth"] / "session.yaml"
    before = yaml_path.read_bytes()
    try:
        yaml_path.write_bytes(before + b"note: x\n")
        fourth = _audit(sessions, out, workers=0, stages="drivers")
    finally:
        yaml_path.write_bytes(before)
    assert {s["name"]: s["status"] for s in fourth.sessions} == {"a-truth": "ok", "b-odometry": "skipped",
                                                                 "c-corrupt": "failed"}


def test_a_session_without_calibration_fails_alone(sessions, tmp_path):
    r = run_audit([sessions["b-odometry"], sessions["a-truth"]], tmp_path, CFG, workers=0, stages="drivers,calib",
                  show_progress=False)
    by = {s["name"]: s for s in r.sessions}
    assert by["b-odometry"]["status"] == by["a-truth"]["status"] == "failed"
    assert "no calibration captures" in by["b-odometry"]["error"] and str(sessions["b-odometry"]) in by["b-odometry"]["error"]
    r = run_audit([sessions["a-truth"]], tmp_path, CFG, workers=0, stages="drivers,calib", show_progress=False,
                  camera=sessions["camera"], extrinsics=sessions["extrinsics"])
    assert r.sessions[0]["status"] == "ok" and r.sessions[0]["metrics"]["calib"]["source"] == "given"


def _one_line_error(capsys, argv: list[str]) -> str:
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "Traceback" not in err[0], (rc, err)
    return err[0]


def test_cli_bad_input_is_one_line_and_exit_2(sessions, tmp_path, capsys):
    out = tmp_path / "out"
    line = _one_line_error(capsys, ["audit", str(tmp_path / "missing"), "--out", str(out)])
    assert str(tmp_path / "missing") in line and "no such session" in line
    line = _one_line_error(capsys, ["audit", str(tmp_path / "nothing-*"), "--out", str(out)])
    assert "matches no session" in line
    line = _one_line_error(capsys, ["audit", str(sessions["a-truth"]), "--out", str(out), "--stages", "mesh,paint"])
    assert "paint" in line
    # A scheduler that is not there: no cluster of our own instead, nothing written.
    for address in ("tcp://127.0.0.1:1", "nonsense://x"):
        line = _one_line_error(capsys, ["audit", str(sessions["a-truth"]), "--out", str(out), "--scheduler", address])
        assert address in line and "Dask scheduler" in line
    assert not (out / "audit.json").exists() and not (out / "a-truth").exists()

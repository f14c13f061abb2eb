"""The tasks of an audit, one per session and stage, each a plain function of picklable values (a `SessionJob`, the
configuration and the small result dicts of the tasks before it), so Dask can run any of them on any worker.

A stage's outputs are files in the session's output folder `job.out`; what a task returns is a few numbers and a
line (its `StageRecord`), never arrays. A user error (`LimrsfError`) ends the session's chain: it is the same on
every retry, so the task returns it as its result ("failed") and the later stages return "blocked" without work;
any other exception is left to Dask (its retries, then the session is failed with that exception's line).

Re-run skip: `finish` writes `job.out/provenance.toml` last, after every output of the session, with the digests of
its inputs (limrsf.provenance), the configuration and the audit's parameters; `check` skips a session whose
provenance matches all three and whose recorded outputs are all there, and returns its stored metrics.
"""

from __future__ import annotations

import json
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from limrsf import session_pipeline as sp
from limrsf.config import PROVENANCE_SECTION, Config, format_config
from limrsf.errors import LimrsfError, SessionError
from limrsf.fileio import make_dir, write_text
from limrsf.provenance import describe_input, provenance_path, write_provenance

RECORD_FILE = "audit_session.json"  # the session's audit record (status, metrics, lines, outputs), beside its report
# What each stage needs before it (of the stages selected): a session whose recording cannot be read is not
# calibrated, and the report reads the mesh and the calibration summary.
DEPENDS = {"drivers": (), "calib": ("drivers",), "fusion": ("drivers", "calib"), "mesh": ("fusion",),
           "serve": ("mesh",), "eval": ("mesh", "calib")}
# The files each stage leaves in the session's output folder (checked before a re-run skips the session).
OUTPUTS = {"drivers": ("scan_000.ply",), "calib": ("camera.yaml", "camera.json", "extrinsics.yaml", "extrinsics.json"),
           "fusion": ("colored.ply", "poses.tum"), "mesh": ("mesh/mesh_full.ply", "mesh/mesh_simplified.ply"),
           "serve": (), "eval": ("report.html", "metrics.json")}


@dataclass(frozen=True)
class SessionJob:
    """One session of an audit: its name (the output folder's), the recording, the output folder, the selected
    stages, and the calibration given on the command line for sessions without calibration captures."""

    name: str
    path: str
    out: str
    stages: tuple[str, ...]
    camera: str | None = None
    extrinsics: str | None = None
    views: int = 3

    def parameters(self, calibration: str) -> dict[str, Any]:
        """The audit's parameters recorded in (and compared with) the session's provenance."""
        return {"stages": list(self.stages), "views": int(self.views), "calibration": calibration}


def one_line(exc: BaseException) -> str:
    """An exception as the one line the audit reports (LimrsfError: its message naming the file)."""
    text = str(exc) if isinstance(exc, LimrsfError) else f"internal error: {type(exc).__name__}: {exc}"
    return " ".join(text.split())


def calibration_source(job: SessionJob) -> tuple[str, list[str]]:
    """How the session gets its calibration ("session": calibrated from its captures; "given": --camera and
    --extrinsics; "earlier": the files of an earlier run, calib not selected; "none": no selected stage needs one)
    and the input files that implies."""
    if "calib" not in job.stages and "fusion" not in job.stages:
        return "none", []
    has_captures = False
    if sp.is_session_folder(job.path):
        from limrsf.session import open_session

        boards = (open_session(job.path).info.get("calibration") or {}).get("boards") or []
        has_captures = any(b["spec"].startswith("charuco") for b in boards)
    if "calib" in job.stages and has_captures:
        return "session", []
    if job.camera and job.extrinsics:
        return "given", [job.camera, job.extrinsics]
    if "calib" not in job.stages and all((Path(job.out) / f).is_file() for f in ("camera.yaml", "extrinsics.yaml")):
        return "earlier", []
    raise SessionError("no calibration captures (a ChArUco board) to calibrate from, and no --camera and --extrinsics "
                       "given", job.path)


def check(job: SessionJob, cfg: Config) -> dict[str, Any]:
    """The first task of a session: whether its stored results are complete and up to date ({"skip": True, "record":
    stored}), else {"skip": False} after removing its stale provenance (so an interrupted re-run is never taken
    for a complete one); {"error": line} for a session that cannot be audited at all."""
    try:
        calibration, extra = calibration_source(job)
        inputs = [describe_input(p) for p in [job.path, *extra]]
    except LimrsfError as exc:
        return {"skip": False, "error": one_line(exc)}
    prov = provenance_path(make_dir(job.out))
    record = Path(job.out) / RECORD_FILE
    if prov.is_file() and record.is_file():
        stored = json.loads(record.read_text())
        if _up_to_date(prov, stored, inputs, cfg, job.parameters(calibration)):
            return {"skip": True, "record": {**stored, "status": "skipped"}, "calibration": calibration}
    prov.unlink(missing_ok=True)
    return {"skip": False, "calibration": calibration}


def _up_to_date(prov: Path, stored: dict, inputs: list[dict], cfg: Config, parameters: dict) -> bool:
    """Whether the provenance `prov` of a complete earlier run has these input digests, configuration and
    parameters, and every output it recorded is still there."""
    try:
        doc = tomllib.loads(prov.read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return False
    head = doc.pop(PROVENANCE_SECTION, {})
    digests = [(i.get("kind"), i.get("sha256")) for i in head.get("inputs", [])]
    root = prov.parent
    return (stored.get("status") == "ok" and digests == [(i["kind"], i["sha256"]) for i in inputs]
            and head.get("parameters", {}) == parameters and doc == tomllib.loads(format_config(cfg))
            and all((root / f).is_file() for f in stored.get("outputs", [])))


def stage(name: str, job: SessionJob, cfg: Config, checked: dict, *before: dict) -> dict[str, Any]:
    """Run the stage `name` of `job` after `before` (the records of the stages it needs); its record:
    {"stage", "state" ("ok" | "failed" | "blocked" | "skipped"), "line", "metrics", "error", "seconds"}."""
    if checked.get("skip"):
        return {"stage": name, "state": "skipped"}
    if checked.get("error") or any(b["state"] in ("failed", "blocked") for b in before):
        return {"stage": name, "state": "blocked"}
    t = time.monotonic()
    try:
        line, metrics = _RUN[name](job, cfg, checked["calibration"])
    except LimrsfError as exc:
        return {"stage": name, "state": "failed", "error": one_line(exc), "seconds": time.monotonic() - t}
    return {"stage": name, "state": "ok", "line": line, "metrics": metrics, "seconds": time.monotonic() - t}


def _calibration_files(job: SessionJob, calibration: str) -> tuple[Path, Path]:
    if calibration == "given":
        return Path(job.camera), Path(job.extrinsics)
    return Path(job.out) / "camera.yaml", Path(job.out) / "extrinsics.yaml"


def _drivers(job: SessionJob, cfg: Config, calibration: str) -> sp.StageResult:
    return sp.check_recording(job.path, Path(job.out))


def _calib(job: SessionJob, cfg: Config, calibration: str) -> sp.StageResult:
    if calibration != "session":
        camera, extrinsics = _calibration_files(job, calibration)
        return f"{calibration} calibration: {camera} and {extrinsics}", {"source": calibration}
    *_, result = sp.calibrate_session(job.path, Path(job.out), cfg, show_progress=False)
    return result[0], {"source": "session", **result[1]}


def _fusion(job: SessionJob, cfg: Config, calibration: str) -> sp.StageResult:
    camera, extrinsics = _calibration_files(job, calibration)
    return sp.colorize(job.path, camera, extrinsics, Path(job.out), cfg, sp.camera_rate_hz(job.path), False)


def _mesh(job: SessionJob, cfg: Config, calibration: str) -> sp.StageResult:
    out = Path(job.out)
    return sp.mesh(out / "colored.ply", out / "mesh", job.path if sp.has_truth(job.path) else None, cfg, False)


def _serve(job: SessionJob, cfg: Config, calibration: str) -> sp.StageResult:
    return sp.serve_check(Path(job.out) / "mesh" / "mesh_simplified.ply", cfg)


def _eval(job: SessionJob, cfg: Config, calibration: str) -> sp.StageResult:
    return sp.evaluate(Path(job.out), job.path, cfg, job.views)


_RUN = {"drivers": _drivers, "calib": _calib, "fusion": _fusion, "mesh": _mesh, "serve": _serve, "eval": _eval}


def finish(job: SessionJob, cfg: Config, checked: dict, *records: dict) -> dict[str, Any]:
    """The last task of a session: its audit record ({name, path, status, error, metrics, lines}); for a complete
    session also written to `job.out/audit_session.json`, then its provenance (last: it marks the results complete)."""
    if checked.get("skip"):
        return checked["record"]
    base = {"name": job.name, "path": job.path, "out": job.out}
    if checked.get("error"):
        return {**base, "status": "failed", "error": checked["error"], "metrics": {}, "lines": {}}
    failed = next((r for r in records if r["state"] == "failed"), None)
    ok = [r for r in records if r["state"] == "ok"]
    rec = {**base, "status": "failed" if failed else "ok", "error": failed["error"] if failed else None,
           "failed_stage": failed["stage"] if failed else None,
           "metrics": {r["stage"]: r["metrics"] for r in ok}, "lines": {r["stage"]: r["line"] for r in ok},
           "seconds": {r["stage"]: round(r["seconds"], 3) for r in records if "seconds" in r}}
    if failed:
        return rec
    out = Path(job.out)
    calibration = checked["calibration"]
    # A given or earlier calibration is an input, not an output of this run.
    rec["outputs"] = [f for s in job.stages if s != "calib" or calibration == "session" for f in OUTPUTS[s]]
    write_text(out / RECORD_FILE, json.dumps(rec, indent=2, default=float) + "\n")
    extra = [job.camera, job.extrinsics] if calibration == "given" else []
    write_provenance(out, cfg, [job.path, *extra], stage="audit", parameters=job.parameters(calibration),
                     outputs=[out / f for f in rec["outputs"]])
    return rec


def run_plain(job: SessionJob, cfg: Config) -> dict[str, Any]:
    """Every task of `job` one after another in this process (the audit without Dask: `workers=0`)."""
    checked = check(job, cfg)
    done: dict[str, dict] = {}
    for name in job.stages:
        done[name] = stage(name, job, cfg, checked, *(done[d] for d in DEPENDS[name] if d in done))
    return finish(job, cfg, checked, *done.values())

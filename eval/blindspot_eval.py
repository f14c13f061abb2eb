"""`limrsf eval blindspots`: Eq. 11-15 on a cloud and a mesh's blind vertices from files, optionally against the
truth of a synthetic session (issue 11, items 1, 2 and 7).

Against the truth (beyond the paper), three sets are scored by the rule of limrsf.eval.blindspot_truth (area-
weighted recall per surface element, precision of flagged points near the true surface): the detector (the
mesh's blind vertices), the paper's yardstick G (the cloud's sparse points, Eq. 12) and M (the cloud points the
blind vertices map to, Eq. 13). The row of G answers how often "sparse in the cloud" means "truly blind".

Checks before any work: the cloud and mesh must overlap (else both bounding boxes are named: different frames
or units), neither may hold NaN or infinite coordinates (Eq. 11 counts every point), the mesh must carry `blind`;
the truth folder must belong to the session the cloud was made from (the session digest recorded in the cloud's
provenance against the truth session's own).
"""

from __future__ import annotations

import json
import logging
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from limrsf.config import Config
from limrsf.errors import EvalError, LimrsfError, require_dir, require_file
from limrsf.eval.blindspot_metrics import BlindSpotMetrics, ProxySets, evaluate_blindspots
from limrsf.eval.blindspot_truth import BlindSpotScore, read_blindspot_truth, score_blind_vertices, score_flag_sets
from limrsf.eval.neighbours import backend
from limrsf.mesh.types import Mesh
from limrsf.ply import read_ply

log = logging.getLogger("limrsf.eval")
EXTENT_RATIO_LIMIT = 10.0  # cloud and mesh extents further apart than this are in different units


def read_points(path: str | Path, what: str = "cloud") -> np.ndarray:
    """(N, 3) float64 x, y, z of a PLY; EvalError for no points or non-finite coordinates."""
    p = require_file(path, "PLY file")
    vert, _, _ = read_ply(p)
    if not {"x", "y", "z"} <= vert.keys():
        raise EvalError(f"not a point {what}: the PLY has no x, y, z vertex properties", p)
    xyz = np.stack([vert["x"], vert["y"], vert["z"]], axis=1).astype(np.float64)
    _finite(xyz, p, "points" if what == "cloud" else "vertices")
    if len(xyz) == 0:
        raise EvalError(f"the {what} has no points", p)
    return xyz


def _finite(xyz: np.ndarray, path: Path, what: str) -> None:
    bad = ~np.isfinite(xyz).all(axis=1)
    if bad.any():
        raise EvalError(f"{int(bad.sum())} of {len(xyz)} {what} have NaN or infinite coordinates (Eq. 11-15 count "
                        "every point: drop them first)", path)


def read_blind_mesh(path: str | Path) -> Mesh:
    """A mesh PLY with its `blind` vertex property (0/1) as bool; EvalError when it has none."""
    from limrsf.mesh.io import read_mesh_ply

    try:
        mesh = read_mesh_ply(path)
    except LimrsfError as exc:
        raise EvalError(exc.message, exc.path) from exc
    _finite(mesh.vertices, Path(path), "vertices")
    if "blind" not in mesh.properties:
        raise EvalError("the mesh has no 'blind' vertex property: give a mesh written by `limrsf mesh` "
                        "(mesh_full.ply, mesh_highlighted.ply or mesh_simplified.ply)", path)
    b = np.asarray(mesh.properties["blind"])
    if not np.isin(b, (0, 1)).all():
        raise EvalError("the mesh's 'blind' vertex property holds values other than 0 and 1", path)
    return mesh.with_properties(blind=b.astype(bool))


def _box(xyz: np.ndarray) -> str:
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    return "[" + ", ".join(f"{a:.3g}..{b:.3g}" for a, b in zip(lo, hi)) + "]"


def check_overlap(points: np.ndarray, vertices: np.ndarray, cloud_path: str | Path, mesh_path: str | Path) -> None:
    """EvalError naming both bounding boxes when the cloud and mesh do not overlap on every axis, or when their
    extents differ by more than EXTENT_RATIO_LIMIT (the same room in metres and millimetres overlaps)."""
    lo = np.maximum(points.min(axis=0), vertices.min(axis=0))
    hi = np.minimum(points.max(axis=0), vertices.max(axis=0))
    ext_c, ext_m = float(np.ptp(points, axis=0).max()), float(np.ptp(vertices, axis=0).max())
    ratio = max(ext_c, ext_m) / max(min(ext_c, ext_m), 1e-12)
    if np.any(lo > hi) or ratio > EXTENT_RATIO_LIMIT:
        why = "do not overlap" if np.any(lo > hi) else f"differ {ratio:.0f} times in size"
        raise EvalError(f"the cloud and the mesh {why} (different frames or units?): cloud box {_box(points)} m, "
                        f"mesh {mesh_path} box {_box(vertices)} m", cloud_path)


# ---- the truth's session -----------------------------------------------------------------------------------------

def truth_session(truth: str | Path) -> Path | None:
    """The session folder of a truth folder (SESSION or SESSION/gt), or None for a loose truth folder."""
    p = Path(truth)
    if (p / "session.yaml").is_file():
        return p
    if (p.parent / "session.yaml").is_file():
        return p.parent
    return None


def recorded_sessions(output: str | Path) -> list[dict[str, Any]]:
    """The folder inputs (path, sha256) recorded in the provenance of `output` (empty without one)."""
    from limrsf.provenance import provenance_path

    prov = provenance_path(output)
    if not prov.is_file():
        return []
    try:
        data = tomllib.loads(prov.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise EvalError(f"unreadable provenance file: {exc}", prov) from exc
    inputs = data.get("provenance", {}).get("inputs", [])
    return [i for i in inputs if i.get("kind") == "folder" and "sha256" in i]


def check_truth_session(cloud: str | Path, truth: str | Path) -> str | None:
    """EvalError when `truth` belongs to a session other than the one `cloud` was made from (digests differ);
    a warning text when that cannot be checked."""
    from limrsf.provenance import describe_input, provenance_path

    recorded = recorded_sessions(cloud)
    session = truth_session(truth)
    if not recorded:
        return (f"cannot check that the truth belongs to the cloud's session: {provenance_path(cloud)} records no "
                "session folder")
    if session is None:
        return f"cannot check that the truth belongs to the cloud's session: {truth} is not in a session folder"
    digest = describe_input(session)["sha256"]
    if any(r["sha256"] == digest for r in recorded):
        return None
    r = recorded[0]
    raise EvalError(f"is the truth of another session: its session {session} has digest {digest[:12]}, but the "
                    f"cloud {cloud} was made from {r.get('path')} (digest {r['sha256'][:12]}, its provenance)", truth)


# ---- the result -------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class TruthRow:
    """One set scored against the truth (limrsf.eval.blindspot_truth's rule)."""

    name: str
    what: str
    flagged: int
    score: BlindSpotScore


@dataclass
class BlindSpotResult:
    """Eq. 11-15 of a cloud and a mesh, the truth table when a truth was given, and what was read."""

    metrics: BlindSpotMetrics
    sets: ProxySets
    cloud: Path
    mesh: Path
    truth: Path | None = None
    truth_rows: list[TruthRow] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    timings_s: dict[str, float] = field(default_factory=dict)

    def report(self) -> dict[str, Any]:
        """--json: the design's flat keys first, then the truth table and the details."""
        out: dict[str, Any] = self.metrics.as_dict()
        if self.truth_rows:
            det = self.truth_rows[0].score
            out.update(truth_precision=det.precision, truth_recall=det.recall, truth_f1=det.f1,
                       truth={r.name: {"what": r.what, "flagged": r.flagged, **r.score.as_dict()}
                              for r in self.truth_rows})
        out.update(cloud=str(self.cloud), mesh=str(self.mesh), truth_folder=None if self.truth is None else str(self.truth),
                   backend=backend(), timings_s=self.timings_s, warnings=self.warnings)
        return out

    def summary_lines(self) -> list[str]:
        m = self.metrics
        lines = [
            f"{self.mesh}: Eq. 11-15 against {self.cloud} ({m.points:,} points, {m.blind_vertices:,} blind vertices)",
            f"  r {m.radius:g} m, P {m.percentile:g}, r_m {m.mapping_radius:g} m: threshold T {m.threshold:.2f} "
            f"points, |G| {m.low_density_points:,}, |M| {m.mapped_points:,}",
            f"  TP {m.tp:,}  FP {m.fp:,}  FN {m.fn:,}   IoU {m.iou:.4f}  precision {m.precision:.4f}  "
            f"recall {m.recall:.4f}  F1 {m.f1:.4f}",
        ]
        if self.truth_rows:
            lines.append(f"  against the truth of {self.truth} (precision / recall / F1):")
            lines += [f"    {r.what:<44} {r.score.precision:.3f} / {r.score.recall:.3f} / {r.score.f1:.3f}"
                      for r in self.truth_rows]
        return lines


def truth_table(points: np.ndarray, mesh: Mesh, sets: ProxySets, truth_dir: str | Path) -> list[TruthRow]:
    """The detector, G and M scored against the truth in `truth_dir` (SESSION or SESSION/gt)."""
    truth = read_blindspot_truth(truth_dir)
    blind = mesh.properties["blind"]
    det = score_blind_vertices(mesh.vertices, blind, truth)
    g, m = score_flag_sets(points, [sets.low, sets.mapped], truth)
    return [TruthRow("detector", "detector: blind mesh vertices", int(blind.sum()), det),
            TruthRow("low_density", "G: sparse cloud points (rho < T, Eq. 12)", int(sets.low.sum()), g),
            TruthRow("mapped", "M: points near blind vertices (Eq. 13)", int(sets.mapped.sum()), m)]


def run_blindspots(cloud: str | Path, mesh: str | Path, cfg: Config | None = None, truth: str | Path | None = None,
                   json_path: str | Path | None = None) -> BlindSpotResult:
    """Eq. 11-15 of `cloud` against the blind vertices of `mesh` with `cfg.eval`'s r, P and r_m; with `truth`, the
    truth table too. Writes `json_path` (and its provenance) when given."""
    cfg = cfg or Config()
    e = cfg.eval
    t0 = time.monotonic()
    points = read_points(cloud)
    m = read_blind_mesh(mesh)
    check_overlap(points, m.vertices, cloud, mesh)
    warnings: list[str] = []
    if truth is not None:
        require_dir(truth, "truth folder")
        note = check_truth_session(cloud, truth)
        warnings += [note] if note else []
    if not m.properties["blind"].any():
        warnings.append(f"{mesh} has no blind vertex: M is empty, so TP = FP = 0 and precision, recall, F1 and "
                        "IoU are 0")
    timings = {"read": time.monotonic() - t0}
    t = time.monotonic()
    metrics, sets = evaluate_blindspots(points, m.vertices, m.properties["blind"], e.density_radius_m,
                                        e.percentile, e.mapping_radius_m)
    timings["eq_11_15"] = time.monotonic() - t
    rows = []
    if truth is not None:
        t = time.monotonic()
        rows = truth_table(points, m, sets, truth)
        timings["truth"] = time.monotonic() - t
    for w in warnings:
        log.warning(w)
    result = BlindSpotResult(metrics, sets, Path(cloud), Path(mesh), None if truth is None else Path(truth), rows,
                             warnings, timings)
    if json_path:
        write_json_with_provenance(json_path, result.report(), cfg, [cloud, mesh, truth], "eval blindspots")
    return result


def write_json_with_provenance(path: str | Path, data: dict[str, Any], cfg: Config, inputs: list, stage: str) -> None:
    """Write `data` as JSON atomically, its provenance beside it."""
    from limrsf.fileio import write_text
    from limrsf.provenance import write_provenance

    write_text(path, json.dumps(data, indent=2, default=float) + "\n")
    write_provenance(path, cfg, inputs, stage=stage)

"""`limrsf eval report DIR --out report.html`: one self-contained HTML audit of a demo or session output folder
(issue 11, item 6), plus `metrics.json` beside it.

DIR holds what `limrsf demo` writes: `colored.ply` (the cloud), `mesh/mesh_full.ply` and `mesh/mesh_simplified.ply`
(with `blind`, and `density` for the threshold sweep), `session/` (a synthetic session's `gt/` and camera frames),
and optionally `camera.json` / `extrinsics.json` (the calibration). Sections, each present when its inputs are:
the Table 4.4.1 analogue (Eq. 11-15), the truth table (item 2), the density histogram with T, the sweeps and the
precision-recall curve, views of the highlighted mesh, the Table 4.4.2 analogue (SSIM / PSNR / MSE of the full
and the simplified mesh rendered at the camera frames' poses, per section: the scene objects the truth scene
shows most of in that view) with image triplets and SSIM maps, the calibration summary, and every input's
provenance. Images and plots are embedded as PNG data URIs: no network, no other file.
"""

from __future__ import annotations

import base64
import html
import io
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from limrsf.config import Config
from limrsf.errors import EvalError

MAX_VIEWS = 3
SECTIONS = 5  # Table 4.4.2 has five sections (three walls, two objects)
MIN_SECTION_PIXELS = 2000
VIEW_WIDTH = 720  # pixels across of the embedded views (half the Blackfly S): the page stays a few MB


@dataclass
class ReportResult:
    out: Path
    metrics_json: Path
    sections: list[str]
    seconds: float
    warnings: list[str] = field(default_factory=list)

    def summary_lines(self) -> list[str]:
        return [f"{self.out}: audit report ({', '.join(self.sections)}) in {self.seconds:.1f} s",
                f"{self.metrics_json}: its numbers"]


def _png(img: np.ndarray, max_width: int = 0) -> str:
    """A PNG data URI of an image, shrunk to `max_width` pixels across when wider (keeps the page small)."""
    import cv2

    if max_width and img.shape[1] > max_width:
        h = int(round(img.shape[0] * max_width / img.shape[1]))
        img = cv2.resize(img, (max_width, h), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if img.ndim == 3 else img)
    return "data:image/png;base64," + base64.b64encode(buf.tobytes()).decode()


def _fig(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def _img(src: str, width: int = 360, title: str = "") -> str:
    return f'<figure><img src="{src}" width="{width}"><figcaption>{html.escape(title)}</figcaption></figure>'


def _table(head: list[str], rows: list[list[Any]]) -> str:
    def cell(v):
        return f"{v:.4f}" if isinstance(v, float) else f"{v:,}" if isinstance(v, int) else html.escape(str(v))

    return ("<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr>"
            + "".join("<tr>" + "".join(f"<td>{cell(v)}</td>" for v in r) + "</tr>" for r in rows) + "</table>")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def density_histogram(rho: np.ndarray, threshold: float) -> str:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 3))
    ax.hist(rho, bins=min(100, max(10, int(rho.max()) + 1)), color="#4a7", log=True)
    ax.axvline(threshold, color="r", label=f"T = {threshold:.1f} (Eq. 12)")
    ax.set_xlabel("rho: points within r (Eq. 11)")
    ax.set_ylabel("points")
    ax.legend()
    return _fig(fig)


def sweep_plots(sweep) -> list[str]:
    plt = _plt()
    out = []
    for name, label in (("percentile", "P (Eq. 12)"), ("mapping_radius", "r_m (Eq. 13), m"),
                        ("density_threshold", "density threshold (x mean, Eq. 6)")):
        pts = [s for s in sweep if s.parameter == name]
        if not pts:
            continue
        fig, ax = plt.subplots(figsize=(4, 3))
        x = [s.value for s in pts]
        ax.plot(x, [s.proxy.f1 for s in pts], "o-", label="F1 against the proxy (Eq. 15)")
        if pts[0].truth is not None:
            ax.plot(x, [s.truth.f1 for s in pts], "s-", label="F1 against the truth")
        ax.set_xlabel(label)
        ax.set_ylabel("F1")
        ax.set_ylim(0, 1)
        ax.legend(fontsize=7)
        out.append(_fig(fig))
    pts = [s for s in sweep if s.parameter == "density_threshold"]
    if pts:
        fig, ax = plt.subplots(figsize=(4, 3))
        ax.plot([s.proxy.recall for s in pts], [s.proxy.precision for s in pts], "o-", label="against the proxy")
        if pts[0].truth is not None:
            ax.plot([s.truth.recall for s in pts], [s.truth.precision for s in pts], "s-", label="against the truth")
        ax.set_xlabel("recall")
        ax.set_ylabel("precision")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_title("detector over the density threshold", fontsize=8)
        ax.legend(fontsize=7)
        out.append(_fig(fig))
    return out


def ssim_colour(smap: np.ndarray) -> np.ndarray:
    import cv2

    g = np.clip(np.rint((np.clip(smap, -1, 1) + 1) * 127.5), 0, 255).astype(np.uint8)
    return cv2.cvtColor(cv2.applyColorMap(g, cv2.COLORMAP_VIRIDIS), cv2.COLOR_BGR2RGB)


def _find(root: Path, *names: str) -> Path | None:
    return next((root / n for n in names if (root / n).is_file()), None)


def run_report(folder: str | Path, out: str | Path, cfg: Config | None = None, views: int = MAX_VIEWS,
               session: str | Path | None = None) -> ReportResult:
    """Write the audit report of `folder` to `out` (HTML) and `metrics.json` beside it; see the module docstring.
    `views`: how many camera frames (spread over the session) the Table 4.4.2 analogue renders; `session`: the
    session folder when it is not `folder/session` or `folder` (`limrsf audit` keeps its outputs apart)."""
    from limrsf.eval.blindspot_eval import check_overlap, read_blind_mesh, read_points, truth_table
    from limrsf.eval.blindspot_metrics import evaluate_blindspots
    from limrsf.eval.blindspot_truth import read_blindspot_truth
    from limrsf.eval.sweeps import sweep_blindspots
    from limrsf.fileio import write_text

    t0 = time.monotonic()
    cfg = cfg or Config()
    root = Path(folder)
    cloud = _find(root, "colored.ply", "cloud.ply")
    full = _find(root, "mesh/mesh_full.ply", "mesh_full.ply")
    simplified = _find(root, "mesh/mesh_simplified.ply", "mesh_simplified.ply")
    if cloud is None or full is None:
        raise EvalError("not a demo or session output folder: needs colored.ply and mesh/mesh_full.ply "
                        "(what `limrsf demo` writes)", root)
    if session is not None:
        session = Path(session) if (Path(session) / "session.yaml").is_file() else None  # a bag: no session
    else:
        session = root / "session" if (root / "session" / "session.yaml").is_file() else (
            root if (root / "session.yaml").is_file() else None)
    gt = session / "gt" if session is not None and (session / "gt" / "coverage.npz").is_file() else None
    e = cfg.eval
    metrics: dict[str, Any] = {"folder": str(root.resolve())}
    parts: list[str] = []
    sections: list[str] = []
    warnings: list[str] = []

    points = read_points(cloud)
    mesh = read_blind_mesh(full)
    check_overlap(points, mesh.vertices, cloud, full)
    m, sets = evaluate_blindspots(points, mesh.vertices, mesh.properties["blind"], e.density_radius_m, e.percentile,
                                  e.mapping_radius_m)
    metrics["blindspots"] = m.as_dict()
    parts.append("<h2>Blind spots against the cloud's density (Table 4.4.1, Eq. 11-15)</h2>"
                 f"<p>{html.escape(str(cloud))} against the blind vertices of {html.escape(str(full))}; r "
                 f"{m.radius:g} m, P {m.percentile:g}, r_m {m.mapping_radius:g} m, T {m.threshold:.2f}.</p>"
                 + _table(["TP", "FP", "FN", "IoU", "Precision", "Recall", "F1"],
                          [[m.tp, m.fp, m.fn, m.iou, m.precision, m.recall, m.f1]])
                 + _img(density_histogram(sets.density, m.threshold), 420, "density histogram and its threshold"))
    sections.append("Table 4.4.1")

    truth = None
    if gt is not None:
        truth = read_blindspot_truth(gt)
        rows = truth_table(points, mesh, sets, gt)
        metrics["truth"] = {r.name: {"what": r.what, "flagged": r.flagged, **r.score.as_dict()} for r in rows}
        parts.append("<h2>Against the truth of the synthetic session</h2>"
                     + _table(["set", "flagged", "precision", "recall", "F1"],
                              [[r.what, r.flagged, r.score.precision, r.score.recall, r.score.f1] for r in rows]))
        sections.append("truth table")

    timings = {"blind spots": time.monotonic() - t0}
    t = time.monotonic()
    sweep = sweep_blindspots(points, mesh, cfg, truth)
    metrics["sweeps"] = [s.as_dict() for s in sweep]
    parts.append("<h2>Sweeps and the precision-recall curve</h2>"
                 + "".join(_img(p, 330) for p in sweep_plots(sweep)))
    sections.append("sweeps")

    timings["sweeps"] = time.monotonic() - t
    t = time.monotonic()
    table = _views(session, simplified, mesh, views, metrics, warnings) if session is not None and views else ""
    timings["views"] = time.monotonic() - t
    if table:
        parts.append(table)
        sections.append("Table 4.4.2")
    parts.append(_calibration(root, metrics))
    parts.append(_provenance(root))
    body = "\n".join(p for p in parts if p)
    page = ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>limrsf audit</title><style>"
            "body{font-family:sans-serif;margin:2em;max-width:1200px}table{border-collapse:collapse;margin:.5em 0}"
            "td,th{border:1px solid #bbb;padding:2px 8px;text-align:right}figure{display:inline-block;margin:4px}"
            "figcaption{font-size:11px}pre{font-size:11px;background:#f4f4f4;padding:6px;overflow:auto}"
            f"</style></head><body><h1>limrsf audit of {html.escape(str(root))}</h1>{body}</body></html>\n")
    metrics["warnings"] = warnings
    metrics["timings_s"] = timings
    write_text(out, page)
    metrics_json = Path(out).with_name("metrics.json")
    write_text(metrics_json, json.dumps(metrics, indent=2, default=_json_default) + "\n")
    return ReportResult(Path(out), metrics_json, sections, time.monotonic() - t0, warnings)


def _json_default(v: Any) -> Any:
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return str(v)


def _views(session: Path, simplified: Path | None, mesh, views: int, metrics: dict, warnings: list[str]) -> str:
    """The Table 4.4.2 analogue: the full and simplified meshes rendered at up to `views` camera frames."""
    from limrsf.camera import read_camera_yaml
    from limrsf.datasets.camera_sim import camera_rays
    from limrsf.datasets.sim_room import PIXEL_RAY_GRID_STEP
    from limrsf.eval.blindspot_eval import read_blind_mesh
    from limrsf.eval.images import grey, similarity, ssim_map, ssim_support
    from limrsf.eval.render import render_mesh, session_camera_pose
    from limrsf.ply import read_ply
    from limrsf.session import open_session, read_image

    gt = session / "gt"
    if not (gt / "camera.yaml").is_file() or not (gt / "trajectory.tum").is_file():
        warnings.append("no Table 4.4.2: the session has no gt/camera.yaml and gt/trajectory.tum (poses)")
        return ""
    cam = read_camera_yaml(gt / "camera.yaml")
    rays = camera_rays(cam, PIXEL_RAY_GRID_STEP)
    meshes = {"original": mesh}
    if simplified is not None:
        meshes["simplified"] = read_blind_mesh(simplified)
    scene = None
    if (gt / "scene.ply").is_file():
        from limrsf.mesh.io import read_mesh_ply

        scene = read_mesh_ply(gt / "scene.ply")
        _, _, face_cols = read_ply(gt / "scene.ply")
        face_object = face_cols.get("object")
    records = open_session(session).camera_records()
    picks = np.unique(np.linspace(0, len(records) - 1, min(views, len(records))).round().astype(int))
    rows, figs, out = [], [], []
    for k in picks:
        photo = read_image(records[k].path)
        T = session_camera_pose(session, int(k))
        sect: dict[str, np.ndarray] = {"whole view": np.ones(photo.shape[:2], bool)}
        if scene is not None and face_object is not None:
            f = render_mesh(scene, cam, T, pixel_rays=rays).face
            obj = np.where(f >= 0, face_object[np.maximum(f, 0)], -1)
            ids, n = np.unique(obj[obj >= 0], return_counts=True)
            for i in ids[np.argsort(-n)][:SECTIONS]:
                if (obj == i).sum() >= MIN_SECTION_PIXELS:
                    sect[f"object {int(i)}"] = obj == i
        renders = {name: render_mesh(m, cam, T, pixel_rays=rays) for name, m in meshes.items()}
        hl = render_mesh(mesh, cam, T, highlight=True, alpha=0.7, blind_alpha=0.5, background=photo, pixel_rays=rays)
        g_photo = grey(photo / 255.0)
        scored = {}
        for name, r in renders.items():  # one SSIM map per render, every section scored from it
            g_render = grey(r.image / 255.0)
            scored[name] = (g_render, ssim_map(g_photo, g_render)[1], r.mask)
        for s_name, s_mask in sect.items():
            row = [f"frame {int(k)}", s_name]
            for name, (g_render, smap, seen) in scored.items():
                mask = s_mask & seen
                if mask.sum() < MIN_SECTION_PIXELS or not ssim_support(mask).any():
                    row += ["-", "-", "-"]
                    continue
                c, _ = similarity(g_photo, g_render, mask, smap)
                row += [c.ssim, c.psnr, c.mse]
                metrics.setdefault("views", []).append({"frame": int(k), "section": s_name, "mesh": name,
                                                        **c.as_dict()})
                if s_name == "whole view" and name == "original":
                    figs.append((k, photo, renders[name].image, ssim_colour(smap), hl.image, c.ssim))
            rows.append(row)
    head = ["view", "section"] + [f"{h} ({n})" for n in meshes for h in ("SSIM", "PSNR dB", "MSE")]
    out.append("<h2>Rendered at the camera's pose against the photo (Table 4.4.2, Eq. 16-18)</h2>"
               "<p>Sections: the scene objects the truth scene shows most of in each view. Grey images on [0, 1], "
               "pixels without mesh masked.</p>" + _table(head, rows))
    for k, photo, render, smap, hl, s in figs:
        out.append(f"<h3>frame {int(k)}: SSIM {s:.4f}</h3>" + _img(_png(photo, VIEW_WIDTH), 300, "photo")
                   + _img(_png(render, VIEW_WIDTH), 300, "mesh rendered at its pose")
                   + _img(_png(smap, VIEW_WIDTH), 300, "SSIM map")
                   + _img(_png(hl, VIEW_WIDTH), 300, "blind spots highlighted over the photo"))
    return "\n".join(out)


def _calibration(root: Path, metrics: dict) -> str:
    found = {n: root / n for n in ("camera.json", "extrinsics.json") if (root / n).is_file()}
    if not found:
        return ""
    rows = []
    for name, p in found.items():
        try:
            data = json.loads(p.read_text())
        except (OSError, ValueError) as exc:
            raise EvalError(f"unreadable calibration summary: {exc}", p) from exc
        scalars = {k: v for k, v in data.items() if isinstance(v, (int, float, str)) and not isinstance(v, bool)}
        metrics.setdefault("calibration", {})[name] = scalars
        rows += [[name, k, v] for k, v in scalars.items()]
    return "<h2>Calibration</h2>" + _table(["file", "key", "value"], rows)


def _provenance(root: Path) -> str:
    files = sorted(set(root.glob("*.provenance.toml")) | set(root.glob("*/*.provenance.toml"))
                   | set(root.glob("*/provenance.toml")) | set(root.glob("provenance.toml")))
    if not files:
        return ""
    return "<h2>Provenance of the inputs</h2>" + "".join(
        f"<details><summary>{html.escape(str(f.relative_to(root)))}</summary><pre>"
        f"{html.escape(f.read_text(errors='replace'))}</pre></details>" for f in files)

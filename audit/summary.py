"""The audit's summary over all sessions: `DIR/audit.json` (every session's record) and `DIR/audit.html` (a table of
their metrics, worst first, the sessions that need a rescan and why, links to each session's report.html).

A session needs a rescan when its mesh is blind over more than `max_blind_fraction` of its surface, when its
calibration is out of tolerance (intrinsic or extrinsic reprojection rms above `max_rms_px`), or when its mesh
rendered at the camera's poses looks unlike the photos (mean SSIM below `min_ssim`: colours or geometry off).
"""

from __future__ import annotations

import html
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from limrsf.fileio import write_text


@dataclass(frozen=True)
class RescanRules:
    max_blind_fraction: float = 0.25  # of the mesh surface (the quick demo room: 0.23)
    max_rms_px: float = 1.0  # intrinsic and extrinsic reprojection rms, pixels
    min_ssim: float = 0.5  # mean SSIM of the mesh rendered at the camera poses against the photos


def rescan_reasons(rec: dict[str, Any], rules: RescanRules) -> list[str]:
    """Why the session of `rec` needs a rescan (empty: it does not); a failed session needs one by definition."""
    if rec["status"] == "failed":
        return [f"failed: {rec['error']}"]
    m = rec.get("metrics") or {}
    why = []
    blind = (m.get("mesh") or {}).get("blind_fraction")
    if blind is not None and blind > rules.max_blind_fraction:
        why.append(f"blind over {100 * blind:.1f} % of the surface (> {100 * rules.max_blind_fraction:g} %)")
    calib = m.get("calib") or {}
    for key, what in (("intrinsics_rms_px", "intrinsic"), ("extrinsics_rms_px", "extrinsic")):
        if calib.get(key) is not None and calib[key] > rules.max_rms_px:
            why.append(f"{what} calibration rms {calib[key]:.2f} px (> {rules.max_rms_px:g} px)")
    ssim = (m.get("eval") or {}).get("ssim_mean")
    if ssim is not None and ssim < rules.min_ssim:
        why.append(f"mesh unlike the photos: mean SSIM {ssim:.3f} (< {rules.min_ssim:g})")
    return why


def _badness(rec: dict[str, Any], why: list[str]) -> tuple:
    """Sort key, worst first: failed, then more reasons, then a larger blind fraction."""
    blind = ((rec.get("metrics") or {}).get("mesh") or {}).get("blind_fraction") or 0.0
    return (rec["status"] != "failed", -len(why), -blind, rec["name"])


# The table's columns: (heading, stage, metric key).
COLUMNS = [("blind %", "mesh", "blind_fraction"), ("truth F1", "mesh", "truth_f1"),
           ("density F1", "eval", "f1_density"), ("SSIM", "eval", "ssim_mean"),
           ("coloured %", "fusion", "colored_fraction"), ("points", "fusion", "points"),
           ("intr. rms px", "calib", "intrinsics_rms_px"), ("extr. rms px", "calib", "extrinsics_rms_px"),
           ("extr. error deg", "calib", "extrinsics_error_deg")]


def _cell(stage: str, key: str, rec: dict[str, Any]) -> str:
    v = ((rec.get("metrics") or {}).get(stage) or {}).get(key)
    if v is None:
        return "-"
    if key.endswith("fraction"):
        return f"{100 * v:.1f}"
    return f"{v:,}" if isinstance(v, int) else f"{v:.3f}"


def write_summary(root: Path, records: list[dict[str, Any]], workers: int, wall_s: float,
                  rules: RescanRules) -> list[tuple[str, list[str]]]:
    """Write `root/audit.json` and `root/audit.html`; return (name, reasons) of the sessions that need a rescan,
    worst first."""
    reasons = {r["name"]: rescan_reasons(r, rules) for r in records}
    order = sorted(records, key=lambda r: _badness(r, reasons[r["name"]]))
    sessions = [{k: r.get(k) for k in ("name", "path", "status", "error", "metrics")} for r in records]
    doc = {"sessions": sessions, "workers": workers, "wall_s": round(wall_s, 3), "rescan_rules": asdict(rules),
           "needs_rescan": {r["name"]: reasons[r["name"]] for r in order if reasons[r["name"]]}}
    write_text(root / "audit.json", json.dumps(doc, indent=2, default=float) + "\n")
    write_text(root / "audit.html", _page(root, order, reasons, workers, wall_s, rules))
    return [(r["name"], reasons[r["name"]]) for r in order if reasons[r["name"]]]


def _page(root: Path, order: list[dict], reasons: dict[str, list[str]], workers: int, wall_s: float,
          rules: RescanRules) -> str:
    esc = html.escape
    head = "".join(f"<th>{esc(h)}</th>" for h in ["session", "status", "report", *(c[0] for c in COLUMNS)])
    rows = []
    for r in order:
        report = Path(r.get("out") or root / r["name"]) / "report.html"
        link = (f"<a href='{esc(r['name'])}/report.html'>report</a>" if report.is_file() and r["status"] != "failed"
                else "-")
        cls = " class='bad'" if reasons[r["name"]] else ""
        rows.append(f"<tr{cls}><td style='text-align:left'>{esc(r['name'])}</td><td>{esc(r['status'])}</td>"
                    f"<td>{link}</td>" + "".join(f"<td>{_cell(s, k, r)}</td>" for _, s, k in COLUMNS) + "</tr>")
    rescan = "".join(f"<li><b>{esc(r['name'])}</b>: {esc('; '.join(reasons[r['name']]))}</li>"
                     for r in order if reasons[r["name"]]) or "<li>none</li>"
    n = len(order)
    return ("<!DOCTYPE html><html><head><meta charset='utf-8'><title>limrsf audit</title><style>"
            "body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}td,th{border:1px solid #bbb;"
            "padding:2px 8px;text-align:right}tr.bad td{background:#fde8e8}</style></head><body>"
            f"<h1>limrsf audit of {n} session{'s' if n != 1 else ''}</h1>"
            f"<p>{esc(str(root))}: {sum(r['status'] == 'ok' for r in order)} ok, "
            f"{sum(r['status'] == 'skipped' for r in order)} skipped (up to date), "
            f"{sum(r['status'] == 'failed' for r in order)} failed; {workers} worker(s), {wall_s:.1f} s.</p>"
            f"<h2>Sessions that need a rescan</h2><ul>{rescan}</ul>"
            f"<p>Rules: blind over {100 * rules.max_blind_fraction:g} % of the surface, calibration rms above "
            f"{rules.max_rms_px:g} px, mean SSIM below {rules.min_ssim:g}, or a failed session.</p>"
            f"<h2>Every session, worst first</h2><table><tr>{head}</tr>{''.join(rows)}</table></body></html>\n")

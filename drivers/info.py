"""`limrsf info`: what a pcap (+json), a ROS bag, a session folder, a PLY or a GLB holds, as a flat dict."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from limrsf.errors import InputError
from limrsf.ply import ply_header

BAG_SUFFIXES = (".bag", ".db3", ".mcap")


class InfoReport(dict):
    """What `describe` found: flat keys as in design.md (a dict, for --json), and its human summary."""

    def summary_lines(self) -> list[str]:
        lines = []
        for key, value in self.items():
            if key == "topics":
                lines.append("topics:")
                lines += [f"  {t['name']:<32} {t['type']:<36} {t['count']}" for t in value]
            elif key == "warnings":
                lines += [f"warning: {w}" for w in value]
            else:
                lines.append(f"{key}: {', '.join(map(str, value)) if isinstance(value, list) else value}")
        return lines


def detect_kind(path: Path) -> str:
    """'session', 'bag', 'pcap', 'ply' or 'glb'; anything else is a LimrsfError."""
    if path.is_dir():
        if (path / "session.yaml").is_file():
            return "session"
        if (path / "metadata.yaml").is_file() or any(path.glob("*.db3")) or any(path.glob("*.mcap")):
            return "bag"
        raise InputError("folder is neither a session (no session.yaml) nor a ROS 2 bag (no metadata.yaml)", path)
    suffix = path.suffix.lower()
    if suffix == ".pcap":
        return "pcap"
    if suffix in BAG_SUFFIXES:
        return "bag"
    if suffix in (".ply", ".glb"):
        return suffix[1:]
    raise InputError("unknown kind of file (expected .pcap, .bag, .db3, .mcap, .ply, .glb or a session folder)", path)


def describe(path: str | Path, meta: str | Path | None = None, backend: str = "auto") -> InfoReport:
    """Describe `path`; keys as in design.md (`kind`, `frames`, and per kind `sensor`, `topics`, `points` ...).

    `backend` is the Ouster reader of a pcap ("auto", "numpy" or "sdk"); a fallback to the SDK adds `warnings`.
    """
    p = Path(path)
    if not p.exists():
        raise InputError("no such file or folder", p)
    kind = detect_kind(p)
    if kind == "pcap":
        return InfoReport(describe_pcap(p, meta, backend))
    if kind == "glb":  # the headset mesh: described by the server that sends it
        from limrsf.mr_client.glb import describe_glb

        return InfoReport(describe_glb(p))
    return InfoReport({"bag": describe_bag, "session": describe_session, "ply": describe_ply}[kind](p))


def describe_pcap(path: Path, meta_path: str | Path | None = None, backend: str = "auto") -> dict[str, Any]:
    """Sensor, mode, profile and frame counts; with limrsf's own reader also packet counts and drops."""
    from limrsf.drivers.ouster import choose_backend, open_meta_for, read_frames
    from limrsf.drivers.ouster_packets import AssemblyStats

    meta = open_meta_for(path, meta_path)
    chosen, _ = choose_backend(meta, backend)
    stats = AssemblyStats()
    warnings: list[str] = []
    first = last = None
    n = complete = 0
    window = meta.window_columns
    for f in read_frames(path, meta_path, backend=backend, stats=stats, warnings=warnings):
        ts = f.timestamps_ns[f.valid_columns]
        if len(ts):
            first = ts.min() if first is None else min(first, ts.min())
            last = ts.max() if last is None else max(last, ts.max())
        complete += bool(f.valid_columns[window].all())
        n += 1
    out: dict[str, Any] = {
        "kind": "pcap", "path": str(path), "frames": n, "sensor": meta.prod_line, "serial": meta.serial,
        "firmware": meta.firmware, "lidar_mode": meta.lidar_mode, "udp_profile": meta.udp_profile_lidar,
        "columns": meta.columns, "beams": meta.pixels_per_column,
        "duration_s": 0.0 if first is None else round((int(last) - int(first)) / 1e9, 3),
        "backend": chosen,
    }
    if chosen == "numpy":
        out.update({"complete_frames": stats.complete_frames, "partial_frames": stats.partial_frames,
                    "dropped_packets": stats.dropped_packets, "packets": stats.packets})
    else:  # the SDK tells no packet counts; a frame is complete when every column of the window is valid
        out["complete_frames"] = complete
    if warnings:
        out["warnings"] = warnings
    return out


def describe_bag(path: Path) -> dict[str, Any]:
    from limrsf.drivers.bag import bag_info

    info = bag_info(path)
    topics = [{"name": name, "type": msgtype, "count": int(count)} for name, msgtype, count in info.topics]
    clouds = sum(t["count"] for t in topics if t["type"].endswith("PointCloud2"))
    images = sum(t["count"] for t in topics if t["type"].endswith(("/Image", "/CompressedImage")))
    return {"kind": "bag", "path": str(path), "format": info.kind, "storage": info.storage, "frames": clouds,
            "images": images, "duration_s": round(info.duration_s, 3), "topics": topics}


def describe_session(path: Path) -> dict[str, Any]:
    from limrsf.drivers.ouster_meta import load_meta
    from limrsf.drivers.pcap_io import count_records
    from limrsf.session import open_session

    s = open_session(path)
    meta = load_meta(s.lidar_meta)
    records = s.camera_records()
    out: dict[str, Any] = {
        "kind": "session", "path": str(path), "created_by": s.info.get("created_by", ""),
        "frames": int(s.info["lidar"].get("frames", 0)), "lidar_packets": count_records(s.lidar_pcap),
        "sensor": meta.prod_line, "lidar_mode": meta.lidar_mode, "udp_profile": meta.udp_profile_lidar,
        "camera_frames": len(records),
    }
    if records:
        out["camera_duration_s"] = round((records[-1].device_stamp_ns - records[0].device_stamp_ns) / 1e9, 3)
    boards = (s.info.get("calibration") or {}).get("boards") or []
    out["calibration_views"] = {b["folder"].split("/")[-1]: int(b["views"]) for b in boards}
    out["ground_truth"] = sorted(k for k, v in s.ground_truth.items() if v.exists())
    return out


def describe_ply(path: Path) -> dict[str, Any]:
    fmt, elements = ply_header(path)
    el = {name: (count, props) for name, count, props in elements}
    v = el.get("vertex", (0, []))
    f = el.get("face", (0, []))
    return {"kind": "ply", "path": str(path), "format": fmt, "frames": 1, "points": v[0], "properties": v[1],
            "faces": f[0], "face_properties": [x for x in f[1] if x != "vertex_indices"]}

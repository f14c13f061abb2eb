"""`limrsf demo`: every stage that exists, end to end, on a synthetic room. Later stages plug in here.

Three sizes of room (`DEMO_ROOMS`): "demo", the default, the 6 x 5 m room walked for 30 s (blind spots behind the
shelf, under the desk and in the nook, as in the big lab, and about 40 s of work on an idle 2-core machine);
"quick", the same room walked for 6 s (the test suite's); "paper", the paper's 12 x 10 m lab walked for 90 s.
The simulated session is kept in `OUT/session` with a key of what made it (`datasets.session_cache`): a second
run with the same seed and settings reuses it and redoes only the stages after it.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from limrsf.config import Config
from limrsf.errors import SessionError
from limrsf.fileio import make_dir, write_text
from limrsf.provenance import write_provenance

# size -> (the small room?, sim settings replaced for the size)
DEMO_ROOMS: dict[str, tuple[bool, dict]] = {
    "demo": (True, {"small_duration_s": 30.0, "small_calib_views": 12}),
    "quick": (True, {}),
    "paper": (False, {}),
}


def demo_config(cfg: Config, size: str) -> tuple[Config, bool]:
    """The configuration the demo simulates `size` with, and whether it is the small room."""
    if size not in DEMO_ROOMS:
        raise SessionError(f"unknown demo room {size!r} (one of {', '.join(DEMO_ROOMS)})")
    small, sim = DEMO_ROOMS[size]
    return replace(cfg, sim=replace(cfg.sim, **sim)), small


def simulate_or_reuse(out: Path, cfg: Config, size: str, seed: int, show_progress: bool) -> tuple[str, bool]:
    """Simulate the demo session into `out`, or reuse the one there when nothing that made it changed;
    (summary line, reused)."""
    from limrsf.datasets.session_cache import simulate_cached
    from limrsf.session import open_session

    sim_cfg, small = demo_config(cfg, size)
    t = time.monotonic()
    res, reused = simulate_cached(out, sim_cfg, seed, small, show_progress)
    if reused:
        info = open_session(out).info
        return (f"reused {out} ({info['lidar']['frames']} LiDAR frames, {info['camera']['frames']} images, "
                f"blind area {100 * info['stats']['blind_area_fraction']:.1f}%: same size, seed, settings and "
                "simulator)"), True
    return (f"{res.lidar_frames} LiDAR frames, {res.camera_frames} images, calibration views {res.calib_views}, "
            f"blind area {100 * res.blind_area_fraction:.1f}% ({time.monotonic() - t:.1f} s)"), False


class DemoSummary(dict):
    """One line per stage (stage -> line), and the demo's printed summary."""

    def summary_lines(self) -> list[str]:
        return ["demo summary"] + [f"  {stage:<12} {line}" for stage, line in self.items()]


def run_demo(out: Path, cfg: Config, size: str = "demo", seed: int = 0, show_progress: bool = True) -> DemoSummary:
    """Run the pipeline into `out` (session in `out/session`) on the room `size` (`DEMO_ROOMS`); return a
    one-line summary per stage. Each stage's output has its provenance beside it, the folder its own."""
    from limrsf.drivers.info import describe
    from limrsf.drivers.ouster import open_meta_for, read_frames
    from limrsf.drivers.scan_export import frame_to_ply
    from limrsf.drivers.time_sync import associate, camera_facing_columns, reference_stamps
    from limrsf.session import open_session

    out = make_dir(out)
    steps = 7
    summary = DemoSummary()

    def step(k: int, text: str) -> None:
        if show_progress:
            print(f"[{k}/{steps}] {text}", flush=True)

    step(1, f"sim room ({size}) -> {out / 'session'}")
    summary["sim"], _ = simulate_or_reuse(out / "session", cfg, size, seed, show_progress)

    t = time.monotonic()
    step(2, "drivers: read the session back, export a scan, pair LiDAR and camera frames")
    session = open_session(out / "session")
    info = describe(session.root)
    meta = open_meta_for(session.lidar_pcap)
    frames = list(read_frames(session.lidar_pcap, backend="numpy"))
    n_points = frame_to_ply(out / "scan_000.ply", frames[0])
    mid = np.array([r.mid_exposure_ns for r in session.camera_records()])
    assoc = associate(reference_stamps(frames, camera_facing_columns(meta)), mid, int(0.5e9 / meta.rate_hz))
    rep = assoc.report()
    summary["drivers"] = (
        f"{info['frames']} frames of {info['sensor']} {info['lidar_mode']}, scan_000.ply {n_points} points, "
        f"{rep['paired']} LiDAR frames paired with a camera frame (|offset| <= {rep.get('offset_abs_max_ms', 0):.1f} ms) "
        f"({time.monotonic() - t:.1f} s)"
    )

    t = time.monotonic()
    step(3, "calib: intrinsics from the session's ChArUco images, then the LiDAR-camera extrinsic")
    camera_yaml, extrinsics_yaml, text = calibrate_demo_session(session, out, cfg, show_progress)
    summary["calib"] = f"{text} ({time.monotonic() - t:.1f} s)"

    t = time.monotonic()
    step(4, f"fusion: colourise the session with the calibration and its true poses -> {out / 'colored.ply'}")
    from dataclasses import replace

    from limrsf.fusion.pipeline import colorize_session

    # The simulated camera runs at 0.5-1 Hz (the real one at 30): pair each LiDAR frame with the nearest image.
    rate = cfg.sim.small_camera_rate_hz if DEMO_ROOMS[size][0] else cfg.sim.camera_rate_hz
    fcfg = replace(cfg, fusion=replace(cfg.fusion, max_time_gap_ms=max(cfg.fusion.max_time_gap_ms, 500.0 / rate)))
    col, _ = colorize_session(session.root, camera_yaml, extrinsics_yaml, poses=session.ground_truth["trajectory"],
                              out=out / "colored.ply", cfg=fcfg, show_progress=show_progress)
    summary["fusion"] = (
        f"colored.ply {col.points} points, {100 * col.colored_points / max(col.points, 1):.0f}% coloured by "
        f"{col.camera_frames_used} images, {col.counts.occluded_points} occluded returns left uncoloured "
        f"({time.monotonic() - t:.1f} s)"
    )
    t = time.monotonic()
    step(5, f"mesh: fast mode on colored.ply, blind spots scored against the truth -> {out / 'mesh'}")
    summary["mesh"] = f"{mesh_demo_cloud(out / 'colored.ply', out / 'mesh', session.root, cfg, show_progress)} " \
                      f"({time.monotonic() - t:.1f} s)"
    t = time.monotonic()
    step(6, "serve: the headset mesh on loopback for a moment, received by a fake Unity client (ROS-TCP-Connector)")
    summary["serve"] = f"{serve_demo_mesh(out / 'mesh' / 'mesh_simplified.ply', cfg)} ({time.monotonic() - t:.1f} s)"
    t = time.monotonic()
    step(7, f"eval: the audit report (Eq. 11-15, truth, renders at camera poses, Eq. 16-18) -> {out / 'report.html'}")
    from limrsf.eval.report import run_report

    rep = run_report(out, out / "report.html", cfg)
    summary["eval"] = f"{'; '.join(rep.summary_lines())} ({time.monotonic() - t:.1f} s)"
    summary["outputs"] = str(out)
    write_provenance(out, cfg, stage="demo", parameters={"room": size, "seed": int(seed)})
    return summary


def mesh_demo_cloud(cloud: Path, out: Path, session: Path, cfg: Config, show_progress: bool) -> str:
    """Mesh the demo's cloud in fast mode into `out` (`limrsf mesh`, normals towards the poses.tum that
    colourising wrote beside it); one line with the mesh and its blind-spot score against the session's truth."""
    from limrsf.eval.blindspot_truth import read_blindspot_truth, score_blind_vertices
    from limrsf.mesh.io import read_mesh_ply
    from limrsf.mesh.pipeline import mesh_cloud

    res = mesh_cloud(cloud, out, cfg, show_progress=show_progress)
    simplified = read_mesh_ply(res.files["mesh_simplified.ply"])
    s = score_blind_vertices(simplified.vertices, simplified.properties["blind"] > 0, read_blindspot_truth(session))
    c = res.counts
    warned = f"; {len(res.warnings)} warning(s): {'; '.join(res.warnings)}" if res.warnings else ""
    return (f"mesh/mesh_simplified.glb {c['vertices_simplified']:,} vertices (from {c['vertices_full']:,}), blind "
            f"{100 * res.blind_fraction:.1f} % of the surface; blind spots vs truth P {s.precision:.2f} R "
            f"{s.recall:.2f} F1 {s.f1:.2f}{warned}")


def serve_demo_mesh(mesh: Path, cfg: Config) -> str:
    """Serve `mesh` as `limrsf serve` would, on a free loopback port, receive it with the fake Unity client and say
    in one line what arrived and whether it equals the file."""
    from limrsf.mr_client import loopback_check

    r = loopback_check(mesh, cfg)
    same = r["triangles_equal"] and r["colors_equal"] and r["max_position_error_m"] <= 1e-6
    return (f"{r['vertices']:,} vertices, {r['triangles']:,} triangles ({r['blind']:,} blind) received over "
            f"ROS-TCP-Endpoint {r['endpoint_version']} ({r['protocol']}, {r['bytes'] / 1e3:.0f} kB) in "
            f"{r['latency_ms']:.1f} ms; {'equal to the file' if same else 'DIFFERENT from the file'} (positions "
            f"within {r['max_position_error_m']:.0e} m) and {r['marker_points']:,} Marker points")


def calibrate_demo_session(session, out: Path, cfg: Config, show_progress: bool) -> tuple[Path, Path, str]:
    """Calibrate a synthetic session as a user would (`calib intrinsics`, then `calib extrinsics --session`);
    return camera.yaml, extrinsics.yaml and a line comparing them with the session's truth."""
    from limrsf.boards import parse_board
    from limrsf.calib.extrinsics_session import run_extrinsics
    from limrsf.calib.intrinsics import calibrate_images, write_outputs
    from limrsf.camera import read_camera_yaml
    from limrsf.rig import read_extrinsics_yaml
    from limrsf.session import read_frames_csv
    from limrsf.transforms import rotation_angle_deg

    boards = (session.info.get("calibration") or {}).get("boards") or []
    board = next((b for b in boards if b["spec"].startswith("charuco")), None)
    if board is None:
        raise SessionError("session has no ChArUco calibration images to calibrate the camera from", session.root)
    images = [r.path for r in read_frames_csv(session.path(board["folder"]) / "frames.csv")]
    intr = calibrate_images(images, parse_board(board["spec"]), cfg=cfg.calib, show_progress=show_progress)
    camera_yaml, extrinsics_yaml = out / "camera.yaml", out / "extrinsics.yaml"
    write_outputs(intr, camera_yaml, out / "camera.json", cfg, board=parse_board(board["spec"]))
    ext = run_extrinsics(camera_yaml, extrinsics_yaml, cfg, session=session.root, show_progress=show_progress)
    write_text(out / "extrinsics.json", json.dumps(ext, indent=2, default=float) + "\n")
    gt = session.ground_truth
    K, K_true = intr.camera.K, read_camera_yaml(gt["camera"]).K
    T, T_true = read_extrinsics_yaml(extrinsics_yaml), read_extrinsics_yaml(gt["extrinsics"])
    text = (f"camera.yaml from {len(images)} images (rms {intr.rms_px:.3f} px; fx {100 * (K[0, 0] / K_true[0, 0] - 1):+.3f} %, "
            f"cx {K[0, 2] - K_true[0, 2]:+.2f} px, cy {K[1, 2] - K_true[1, 2]:+.2f} px off the truth), extrinsics.yaml "
            f"from {ext['views_used']} board views ({rotation_angle_deg(T, T_true):.4f} deg, "
            f"{1000 * np.linalg.norm(T[:3, 3] - T_true[:3, 3]):.2f} mm off the truth)")
    return camera_yaml, extrinsics_yaml, text

"""`limrsf demo`: every stage that exists, end to end, on a synthetic room. Later stages plug in here.

Three sizes of room (`DEMO_ROOMS`): "demo", the default, the 6 x 5 m room walked for 30 s (blind spots behind the
shelf, under the desk and in the nook, as in the big lab, and about 40 s of work on an idle 2-core machine);
"quick", the same room walked for 6 s (the test suite's); "paper", the paper's 12 x 10 m lab walked for 90 s.
The simulated session is kept in `OUT/session` with a key of what made it (`datasets.session_cache`): a second
run with the same seed and settings reuses it and redoes only the stages after it.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

from limrsf.config import Config
from limrsf.errors import SessionError
from limrsf.fileio import make_dir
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
    one-line summary per stage. Each stage's output has its provenance beside it, the folder its own. The stages
    after the simulation are those `limrsf audit` runs on every session (`limrsf.session_pipeline`)."""
    from limrsf import session_pipeline as sp

    out = make_dir(out)
    steps = 7
    summary = DemoSummary()

    def step(k: int, text: str) -> None:
        if show_progress:
            print(f"[{k}/{steps}] {text}", flush=True)

    step(1, f"sim room ({size}) -> {out / 'session'}")
    summary["sim"], _ = simulate_or_reuse(out / "session", cfg, size, seed, show_progress)
    session = out / "session"

    t = time.monotonic()
    step(2, "drivers: read the session back, export a scan, pair LiDAR and camera frames")
    summary["drivers"] = f"{sp.check_recording(session, out)[0]} ({time.monotonic() - t:.1f} s)"

    t = time.monotonic()
    step(3, "calib: intrinsics from the session's ChArUco images, then the LiDAR-camera extrinsic")
    camera_yaml, extrinsics_yaml, (text, _) = sp.calibrate_session(session, out, cfg, show_progress)
    summary["calib"] = f"{text} ({time.monotonic() - t:.1f} s)"

    t = time.monotonic()
    step(4, f"fusion: colourise the session with the calibration and its true poses -> {out / 'colored.ply'}")
    # The simulated camera's rate is known: the room's setting, not one measured from its few frames.
    rate = cfg.sim.small_camera_rate_hz if DEMO_ROOMS[size][0] else cfg.sim.camera_rate_hz
    text, _ = sp.colorize(session, camera_yaml, extrinsics_yaml, out, cfg, rate, show_progress)
    summary["fusion"] = f"{text} ({time.monotonic() - t:.1f} s)"
    t = time.monotonic()
    step(5, f"mesh: fast mode on colored.ply, blind spots scored against the truth -> {out / 'mesh'}")
    summary["mesh"] = f"{sp.mesh(out / 'colored.ply', out / 'mesh', session, cfg, show_progress)[0]} " \
                      f"({time.monotonic() - t:.1f} s)"
    t = time.monotonic()
    step(6, "serve: the headset mesh on loopback for a moment, received by a fake Unity client (ROS-TCP-Connector)")
    summary["serve"] = f"{sp.serve_check(out / 'mesh' / 'mesh_simplified.ply', cfg)[0]} ({time.monotonic() - t:.1f} s)"
    t = time.monotonic()
    step(7, f"eval: the audit report (Eq. 11-15, truth, renders at camera poses, Eq. 16-18) -> {out / 'report.html'}")
    summary["eval"] = f"{sp.evaluate(out, None, cfg)[0]} ({time.monotonic() - t:.1f} s)"
    summary["outputs"] = str(out)
    write_provenance(out, cfg, stage="demo", parameters={"room": size, "seed": int(seed)})
    return summary


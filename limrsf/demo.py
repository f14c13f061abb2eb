"""`limrsf demo`: every stage that exists, end to end, on a synthetic room. Later stages plug in here."""

from __future__ import annotations

import time
from pathlib import Path

from limrsf.config import Config


def run_demo(out: Path, cfg: Config, quick: bool = False, seed: int = 0, show_progress: bool = True) -> dict[str, str]:
    """Run the pipeline into `out` (session in `out/session`); return a one-line summary per stage."""
    from limrsf.datasets.sim_room import simulate_room

    out = Path(out)
    summary: dict[str, str] = {}
    t = time.monotonic()
    if show_progress:
        print(f"[1/1] sim room{' (small)' if quick else ''} -> {out / 'session'}", flush=True)
    res = simulate_room(out / "session", cfg, seed=seed, small=quick, show_progress=show_progress)
    summary["sim"] = (
        f"{res.lidar_frames} LiDAR frames, {res.camera_frames} images, calibration views {res.calib_views}, "
        f"blind area {100 * res.blind_area_fraction:.1f}% ({time.monotonic() - t:.1f} s)"
    )
    summary["outputs"] = str(out)
    return summary

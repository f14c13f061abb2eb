"""Simulated sessions kept on disk and reused while nothing that made them has changed.

A session simulated by `simulate_cached` carries a key file: the seed, the room size, the sensor and simulator
settings, the limrsf version and a digest of the simulator's source. A later call with the same key reuses the
folder; with another key the folder is simulated again. The demo and the benchmarks keep their sessions this way.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import asdict
from pathlib import Path

from limrsf import __version__
from limrsf.config import Config
from limrsf.errors import OutputError
from limrsf.fileio import write_text

KEY_FILE = "simulation.key"
# Sim keys added after sessions were cached: left out of the key at these (their default) values, so that the
# sessions simulated before them keep their keys.
KEY_OPTIONAL_SIM = {"walk_shape": "open"}


def session_key(cfg: Config, seed: int, small: bool) -> str:
    """What a simulated session depends on, as canonical JSON."""
    src = hashlib.sha256()
    for f in sorted(Path(__file__).parent.glob("*.py")):
        src.update(f.read_bytes())
    sim = {k: v for k, v in asdict(cfg.sim).items() if k not in KEY_OPTIONAL_SIM or KEY_OPTIONAL_SIM[k] != v}
    return json.dumps({"seed": int(seed), "small": bool(small), "version": __version__,
                       "datasets_sha256": src.hexdigest(), "lidar": asdict(cfg.lidar), "camera": asdict(cfg.camera),
                       "sim": sim}, sort_keys=True)


def cached_session(folder: str | Path, cfg: Config, seed: int, small: bool) -> bool:
    """Whether `folder` holds a complete session simulated with exactly these inputs."""
    f = Path(folder)
    key = f / KEY_FILE
    return (f / "session.yaml").is_file() and key.is_file() and key.read_text() == session_key(cfg, seed, small)


def simulate_cached(folder: str | Path, cfg: Config, seed: int = 0, small: bool = False,
                    show_progress: bool = True):
    """`simulate_room` into `folder` unless it already holds that very session; (SimResult or None, reused).

    A folder holding another simulated session is replaced; one holding anything else is refused (LimrsfError).
    """
    from limrsf.datasets.sim_room import simulate_room
    from limrsf.session import open_session

    f = Path(folder)
    if cached_session(f, cfg, seed, small):
        return None, True
    if f.exists():
        if (f / "session.yaml").is_file() and open_session(f).info.get("created_by") == "limrsf sim room":
            shutil.rmtree(f)  # simulated earlier with other settings
        elif f.is_dir() and any(f.iterdir()):
            raise OutputError("exists and is not a simulated session: choose another folder", f)
    res = simulate_room(f, cfg, seed=seed, small=small, show_progress=show_progress)
    write_text(f / KEY_FILE, session_key(cfg, seed, small))
    return res, False

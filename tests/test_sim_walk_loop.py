"""The closed simulated walk (`sim.walk_shape=closed`): it ends where it starts, so that a replay can go lap after
lap (bench/bench_live.py --laps); the open walk, the default, keeps the sessions cached before it their keys."""

from __future__ import annotations

import json
from dataclasses import asdict

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from limrsf.config import Config, load_config
from limrsf.errors import ConfigError

SEED = 101
RATE_HZ = 200.0


def _walk(small: bool, duration_s: float, shape: str):
    from limrsf.datasets.sim_room import build_world

    key = "small_duration_s" if small else "duration_s"
    return build_world(load_config(None, [f"sim.walk_shape={shape}", f"sim.{key}={duration_s}"]), SEED, small).traj


def _seam(P: np.ndarray) -> tuple[float, float]:
    """(position gap m, rotation gap deg) between the walk's first and last poses."""
    gap = float(np.linalg.norm(P[0, :3, 3] - P[-1, :3, 3]))
    return gap, float(np.degrees(Rotation.from_matrix(P[0, :3, :3].T @ P[-1, :3, :3]).magnitude()))


@pytest.mark.parametrize(("small", "duration_s"), [(True, 30.0), (True, 13.0), (False, 90.0)])
def test_closed_walk_ends_as_it_starts(small: bool, duration_s: float) -> None:
    traj = _walk(small, duration_s, "closed")
    P = traj.poses
    gap_m, gap_deg = _seam(P)
    # Measured: 1e-14 m and 1e-12 deg; the brief's bounds.
    assert gap_m < 0.01 and gap_deg < 0.1
    assert traj.stamps_ns[-1] - traj.stamps_ns[0] == round(duration_s * 1e9)  # a lap is the walk's duration
    # Velocity through the seam: the acceleration across it (second difference, the last sample being the first)
    # is one the walk has elsewhere; a kink in the velocity would be ~ the speed x 200 Hz.
    dt = 1.0 / RATE_HZ
    p = P[:, :3, 3]
    inner = np.linalg.norm(p[2:] - 2 * p[1:-1] + p[:-2], axis=1).max() / dt**2
    seam = np.linalg.norm(p[1] - 2 * p[0] + p[-2]) / dt**2
    assert seam <= 1.05 * inner
    # The rig's attitude rate too: the turn across the seam's two steps, against the largest turn between steps.
    R = Rotation.from_matrix(P[:, :3, :3])
    steps = (R[1:] * R[:-1].inv()).as_rotvec()
    turn_change = np.linalg.norm(steps[1:] - steps[:-1], axis=1).max()
    assert np.linalg.norm(steps[0] - steps[-1]) <= 1.05 * turn_change


def test_open_walk_is_the_default_and_does_not_close() -> None:
    assert Config().sim.walk_shape == "open"
    gap_m, gap_deg = _seam(_walk(True, 30.0, "open").poses)
    assert gap_m > 0.5 or gap_deg > 10.0  # measured 1.5 m, 135 deg (seed 0): the open walk stops anywhere


def test_closed_walk_too_short_for_a_loop_is_refused() -> None:
    # The small room's path is 11.2 m: 6 s would need 1.9 m/s against the walk's 0.8.
    with pytest.raises(ConfigError, match=r"sim.walk_shape=closed: a 6 s walk is too short .* at least 10 s"):
        _walk(True, 6.0, "closed")


def test_cache_key_unchanged_by_the_open_default() -> None:
    from limrsf.datasets.session_cache import session_key

    cfg = Config()
    key = json.loads(session_key(cfg, SEED, True))
    before = {k: v for k, v in asdict(cfg.sim).items() if k != "walk_shape"}  # the sim keys before walk_shape
    assert key["sim"] == json.loads(json.dumps(before))
    closed = json.loads(session_key(load_config(None, ["sim.walk_shape=closed"]), SEED, True))
    assert closed["sim"]["walk_shape"] == "closed"
    assert closed["sim"] != key["sim"]

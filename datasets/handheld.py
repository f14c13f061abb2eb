"""A handheld walk: the smooth path of a person carrying the rig at walking speed, panning as they scan.

Poses are `T_map_lidar` sampled densely (`rate_hz`), so that interpolating the written trajectory reproduces
the poses the simulator used; the simulator itself interpolates the same samples.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

from limrsf.errors import ConfigError
from limrsf.trajectory import Trajectory

MAX_LAP_SPEEDUP = 1.5  # a closed walk refused when its whole loops would need a faster walk than this x the speed


def loop_path(waypoints_xy: np.ndarray) -> tuple[CubicSpline, float]:
    """Closed C2 curve through the waypoints, parametrised by approximate arc length; and its length in metres."""
    pts = np.vstack([waypoints_xy, waypoints_xy[:1]])
    chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    spline = CubicSpline(chord, pts, bc_type="periodic")
    # Re-parametrise by true arc length so walking speed is what it says.
    s = np.linspace(0, chord[-1], 4000)
    d = np.linalg.norm(spline(s, 1), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(0.5 * (d[1:] + d[:-1]) * np.diff(s))])
    samples = spline(s)
    samples[-1] = samples[0]
    return CubicSpline(arc, samples, bc_type="periodic"), float(arc[-1])


def handheld_trajectory(
    waypoints_xy: np.ndarray,
    duration_s: float,
    speed_mps: float,
    height_m: float,
    start_ns: int,
    seed: int,
    rate_hz: float = 200.0,
    closed: bool = False,
) -> Trajectory:
    """Walk the closed path through `waypoints_xy` for `duration_s`, rig at `height_m`, facing roughly ahead.

    The operator pans (yaw up to about 45 degrees off the walking direction), tilts and bobs with each step;
    phases are drawn from `seed`. `closed`: the walk ends as it starts (position, attitude and their rates), so
    that it can be replayed lap after lap: a whole number of loops of the path (the nearest to `speed_mps`, at
    least one: the mean speed is adjusted to it) and every sway a whole number of its cycles (each period the
    nearest whole fraction of `duration_s`); the samples then span `duration_s` exactly.
    """
    rng = np.random.default_rng(seed)
    path, length = loop_path(np.asarray(waypoints_xy, dtype=float))
    n = int(round(duration_s * rate_hz)) + 1
    t = np.arange(n) / rate_hz if not closed else np.linspace(0.0, duration_s, n)
    ph = rng.uniform(0, 2 * np.pi, 8)
    # Closed, each period (s) and frequency (Hz) of the sways is rounded to whole cycles; open, they stay as
    # written, bit for bit (the sessions simulated before `closed` existed).
    period = _whole_cycles(duration_s) if closed else (lambda p: p)
    hz = (lambda f: 1.0 / period(1.0 / f)) if closed else (lambda f: f)
    if closed:
        speed_mps = _lap_speed(length, duration_s, speed_mps)
    # Speed varies gently; s(t) is its integral, so the pace never reverses.
    s = speed_mps * (t + 0.8 * np.sin(2 * np.pi * t / period(13.0) + ph[0]) * period(13.0) / (2 * np.pi) * 0.15)
    s = np.mod(s, length)
    xy = path(s)
    tangent = path(s, 1)
    heading = np.arctan2(tangent[:, 1], tangent[:, 0])
    normal = np.stack([-np.sin(heading), np.cos(heading)], axis=1)
    xy = xy + normal * (0.02 * np.sin(2 * np.pi * hz(0.9) * t + ph[1]))[:, None]
    z = height_m + 0.03 * np.sin(2 * np.pi * hz(1.8) * t + ph[2]) + 0.05 * np.sin(2 * np.pi * t / period(11.0) + ph[3])
    yaw = heading + np.radians(35.0 * np.sin(2 * np.pi * t / period(9.0) + ph[4])
                               + 10.0 * np.sin(2 * np.pi * t / period(3.7) + ph[5]))
    pitch = np.radians(4.0 + 8.0 * np.sin(2 * np.pi * t / period(6.3) + ph[6]))  # positive: nose down (about lidar y)
    roll = np.radians(3.0 * np.sin(2 * np.pi * t / period(4.1) + ph[7]))
    R = Rotation.from_euler("ZYX", np.stack([yaw, pitch, roll], axis=1)).as_matrix()
    T = np.zeros((n, 4, 4))
    T[:, :3, :3] = R
    T[:, :3, 3] = np.column_stack([xy, z])
    T[:, 3, 3] = 1.0
    stamps = start_ns + np.round(t * 1e9).astype(np.int64)
    return Trajectory(stamps, T)


def _whole_cycles(duration_s: float):
    """period_s -> the nearest period that fits a whole number of times (at least once) into `duration_s`."""
    return lambda period_s: duration_s / max(round(duration_s / period_s), 1)


def _lap_speed(length_m: float, duration_s: float, speed_mps: float) -> float:
    """The mean speed (m/s) of the whole number of loops of `length_m` nearest `speed_mps` in `duration_s`;
    ConfigError when even one loop needs more than MAX_LAP_SPEEDUP x `speed_mps`."""
    laps = max(round(speed_mps * duration_s / length_m), 1)
    if laps * length_m / duration_s > MAX_LAP_SPEEDUP * speed_mps:
        need = length_m / (MAX_LAP_SPEEDUP * speed_mps)
        raise ConfigError(f"sim.walk_shape=closed: a {duration_s:g} s walk is too short for one loop of the "
                          f"{length_m:.1f} m path at sim.walk_speed_mps {speed_mps:g} (it would walk at "
                          f"{length_m / duration_s:.2f} m/s): make it at least {np.ceil(need):.0f} s")
    return laps * length_m / duration_s

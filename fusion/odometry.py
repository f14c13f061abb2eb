"""LiDAR odometry by KISS-ICP (1.x) when no trajectory is given: a Trajectory of `T_odom_lidar` poses.

KISS-ICP deskews each frame itself from per-point timestamps (it normalises them to [0, 1] within the frame and
compensates to the frame's last point, with the constant-velocity motion of the previous frame), registers it
to its local map and returns the pose at that last point. So pose k is stamped with frame k's latest return,
and the map frame is the LiDAR's at the end of the first frame. Interpolating these poses per column then
deskews every frame for colourising exactly as with a trajectory file.

KISS-ICP's constant-velocity deskew lags a handheld rig's accelerations (panning starts and stops): on the
synthetic walk, perfectly deskewed input halves its trajectory error. So `kiss_refine_passes` further passes
deskew every frame with the previous pass's trajectory (interpolated between the poses at the frame's two ends,
no constant-velocity guess) and register again without kiss-icp's own deskew.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np

from limrsf.config import FusionConfig
from limrsf.errors import FusionError
from limrsf.frames import LidarFrame
from limrsf.fusion.deskew import deskew, pixel_stamps
from limrsf.progress import Progress
from limrsf.trajectory import Trajectory


def kiss_config(cfg: FusionConfig):
    """A kiss_icp KISSConfig from the fusion section (voxel size 0: kiss-icp's default, max range / 100)."""
    from kiss_icp.config import KISSConfig

    kc = KISSConfig()
    kc.data.max_range = float(cfg.kiss_max_range_m)
    kc.data.min_range = float(cfg.kiss_min_range_m)
    kc.data.deskew = bool(cfg.kiss_deskew)
    kc.mapping.voxel_size = float(cfg.kiss_voxel_size_m) if cfg.kiss_voxel_size_m > 0 else kc.data.max_range / 100.0
    kc.mapping.max_points_per_voxel = int(cfg.kiss_max_points_per_voxel)
    kc.registration.max_num_threads = int(cfg.kiss_threads)
    return kc


class Odometry:
    """Frame-by-frame KISS-ICP: `step(frame)` returns (stamp_ns, T_odom_lidar) or None for an empty frame."""

    def __init__(self, cfg: FusionConfig, deskew_with: Trajectory | None = None) -> None:
        from kiss_icp.kiss_icp import KissICP

        kc = kiss_config(cfg)
        if deskew_with is not None:
            kc.data.deskew = False
        self.deskew_with = deskew_with
        self.icp = KissICP(kc)
        self.stamps: list[int] = []
        self.poses: list[np.ndarray] = []
        self.first_stamp: int | None = None

    def step(self, frame: LidarFrame) -> tuple[int, np.ndarray] | None:
        ret = frame.returns
        if not ret.any():
            return None
        st = pixel_stamps(frame)[ret]
        t0, t1 = int(st.min()), int(st.max())
        if self.stamps and t1 <= self.stamps[-1]:
            return None  # a repeated or out-of-order frame
        if self.deskew_with is not None and self.deskew_with.covers(np.array([t0, t1])).all():
            pts = deskew(frame, self.deskew_with, t1)[ret].astype(np.float64)
            times = np.zeros(0)
        else:
            pts = frame.xyz[ret].astype(np.float64)
            # Normalised per-point times; a frame with one stamp for all points cannot be deskewed (kiss-icp
            # would divide by zero), so it gets none.
            times = ((st - t0) / (t1 - t0)).astype(np.float64) if t1 > t0 else np.zeros(0)
        self.icp.register_frame(pts, times)
        pose = np.array(self.icp.last_pose, dtype=np.float64)
        if self.first_stamp is None:
            self.first_stamp = t0
        self.stamps.append(t1)
        self.poses.append(pose)
        return t1, pose

    def trajectory(self) -> Trajectory:
        """The poses so far; the first frame's start gets the first pose (kiss-icp takes that frame as static)."""
        return _trajectory(self.stamps, self.poses, self.first_stamp)


def _trajectory(stamps: list[int], poses: list[np.ndarray], first_start: int | None) -> Trajectory:
    """The poses at their frames' ends, and the first one also at the first frame's start (kiss-icp takes that
    frame as static)."""
    if not poses:
        raise FusionError("odometry: no LiDAR frame with returns")
    stamps, poses = list(stamps), list(poses)
    if first_start is not None and first_start < stamps[0]:
        stamps.insert(0, first_start)
        poses.insert(0, poses[0])
    return Trajectory(np.asarray(stamps, np.int64), np.stack(poses))


def odometry_trajectory(frames: Callable[[], Iterable[LidarFrame]], cfg: FusionConfig, total: int = 0,
                        show_progress: bool = True) -> Trajectory:
    """Run KISS-ICP over `frames()` (1 + cfg.kiss_refine_passes passes); the LiDAR's trajectory in the odometry frame."""
    traj = None
    for k in range(1 + max(int(cfg.kiss_refine_passes), 0)):
        odo = Odometry(cfg, deskew_with=traj)
        label = "odometry (kiss-icp)" if k == 0 else f"odometry refine {k}"
        with Progress(label, total, show_progress) as prog:
            for f in frames():
                odo.step(f)
                prog.update()
        if len(odo.poses) < 2:
            raise FusionError("odometry needs at least two LiDAR frames with returns")
        traj = odo.trajectory()
    return traj


class GuardedOdometry:
    """Frame-by-frame KISS-ICP for the live loop: refined as it goes, and noticing when it loses track.

    Refined online (`refine`): the batch refines by deskewing every frame with the previous pass's trajectory
    (`kiss_refine_passes`); a frame's deskew needs only the poses at its two ends, so a second kiss-icp follows
    the first one frame behind nothing: each frame is registered once with kiss-icp's constant-velocity deskew (for
    its end pose), then again deskewed between the first chain's poses at its start and end. On the synthetic
    walk that takes the trajectory error from 5.1 to 4.3 cm (batch, two passes: 4.1).

    A step faster than a carried rig can move (`max_speed_m_s`, `max_turn_deg_s`, over the time between the two
    frames) is a jump, not motion. On a jump kiss-icp is restarted from that frame (its local map holds the bad
    registration) and the new chain of poses is put where the motion before the jump leads (constant velocity
    over the gap): the map built so far stays consistent. The jumped frame's own pose is that guess, so it is
    marked and not to be mapped. `step(frame)` -> (stamp_ns, T_map_lidar, jumped) or None (an empty or repeated
    frame).
    """

    def __init__(self, cfg: FusionConfig, max_speed_m_s: float, max_turn_deg_s: float, refine: bool = True) -> None:
        self.cfg, self.max_speed_m_s, self.max_turn_deg_s, self.refine = cfg, max_speed_m_s, max_turn_deg_s, refine
        self._restart()
        self.correction = np.eye(4)  # T_map_odom of the current kiss-icp chain
        self.stamps: list[int] = []
        self.poses: list[np.ndarray] = []  # T_map_lidar
        self.jumps: list[dict] = []  # stamp_ns, step_m, turn_deg of each jump
        self._first_start: int | None = None  # the first frame's earliest return

    def _restart(self) -> None:
        self.first = Odometry(self.cfg) if self.refine else None  # kiss-icp's own deskew: each frame's end pose
        # The chain whose poses are used; refined, it deskews by the first chain (a placeholder until it has two
        # poses: a deskew trajectory that does not cover the frame leaves it as it is).
        self.odo = Odometry(self.cfg, deskew_with=Trajectory(np.zeros(1, np.int64), np.eye(4)[None])
                            if self.refine else None)

    def stop_refining(self) -> None:
        """From the next frame on, only the first chain (half the work): its poses put where the refined chain
        left off, so the trajectory goes on without a step."""
        from limrsf.transforms import invert

        if self.first is None:
            return
        if self.first.poses and self.odo.poses:
            self.correction = self.correction @ self.odo.poses[-1] @ invert(self.first.poses[-1])
        self.odo, self.first, self.refine = self.first, None, False

    def _register(self, frame: LidarFrame) -> tuple[int, np.ndarray] | None:
        if self.first is None:
            return self.odo.step(frame)
        if self.first.step(frame) is None:
            return None
        k = min(len(self.first.poses), 3)
        self.odo.deskew_with = Trajectory(np.asarray(self.first.stamps[-k:], np.int64), np.stack(self.first.poses[-k:]))
        return self.odo.step(frame)

    def step(self, frame: LidarFrame) -> tuple[int, np.ndarray, bool] | None:
        from limrsf.transforms import invert, rotation_angle_deg

        got = self._register(frame)
        if got is None:
            return None
        stamp, raw = got
        if self._first_start is None:
            self._first_start = self.odo.first_stamp
        pose = self.correction @ raw
        jumped = False
        if self.poses:
            dt = max((stamp - self.stamps[-1]) / 1e9, 1e-3)
            step_m = float(np.linalg.norm(pose[:3, 3] - self.poses[-1][:3, 3]))
            turn = rotation_angle_deg(self.poses[-1], pose)
            if step_m > self.max_speed_m_s * dt or turn > self.max_turn_deg_s * dt:
                jumped = True
                self.jumps.append({"stamp_ns": int(stamp), "step_m": step_m, "turn_deg": turn, "dt_s": dt})
                pose = self._predicted(stamp)
                self._restart()
                self._register(frame)  # the restarted chain's origin: this frame at the identity
                self.correction = pose @ invert(np.asarray(self.odo.poses[-1]))
        self.stamps.append(int(stamp))
        self.poses.append(pose)
        return int(stamp), pose, jumped

    def _predicted(self, stamp: int) -> np.ndarray:
        """The pose at `stamp` that the last two poses' motion leads to (the last pose when there is one)."""
        from scipy.spatial.transform import Rotation

        from limrsf.transforms import invert

        if len(self.poses) < 2:
            return self.poses[-1].copy()
        rel = invert(self.poses[-2]) @ self.poses[-1]
        f = (stamp - self.stamps[-1]) / max(self.stamps[-1] - self.stamps[-2], 1)
        step = np.eye(4)
        step[:3, :3] = Rotation.from_rotvec(Rotation.from_matrix(rel[:3, :3]).as_rotvec() * f).as_matrix()
        step[:3, 3] = rel[:3, 3] * f
        return self.poses[-1] @ step

    def trajectory(self) -> Trajectory:
        """The corrected poses so far (the first frame's start gets the first pose, as `Odometry.trajectory`)."""
        return _trajectory(self.stamps, self.poses, self._first_start)

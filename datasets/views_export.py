"""Simulated calibration captures written as a folder of board views, in the layout other tools export
(`drivers.views_folder`): `images/<board>_NNNNNN.png` with `pcd/<board>_NNNNNN_full.pcd`, as acfr's
cam_lidar_calibration names its poses, and the truth in `gt/` (camera.yaml, extrinsics.yaml, board.txt).

Clouds as the sensors' ROS drivers publish them:
- an Ouster (ouster-ros): organised HEIGHT x WIDTH, destaggered, fields x y z intensity t reflectivity ring ambient
  range (ring 0 the top beam, t the column's ns offset in the scan), no return = a zero point; binary PCD;
- the 16-beam LiDAR (velodyne_pointcloud): unorganised, returns only, in firing order, fields x y z intensity ring
  time (ring 0 the bottom beam, time in seconds from the scan's start); binary_compressed PCD.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from limrsf.boards import BoardSpec
from limrsf.camera import CameraModel, write_camera_yaml
from limrsf.drivers.ouster_geometry import destagger
from limrsf.drivers.ouster_meta import OusterMeta
from limrsf.drivers.pcd import write_pcd
from limrsf.fileio import write_text
from limrsf.frames import LidarFrame
from limrsf.rig import write_extrinsics_yaml
from limrsf.session import write_image

_OUSTER_FIELDS = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("t", "<u4"),
                  ("reflectivity", "<u2"), ("ring", "<u2"), ("ambient", "<u2"), ("range", "<u4")]
_VELODYNE_FIELDS = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("ring", "<u2"),
                    ("time", "<f4")]


def is_ouster(meta: OusterMeta) -> bool:
    return meta.prod_line.startswith("OS-")


def cloud_array(frame: LidarFrame, meta: OusterMeta) -> np.ndarray:
    """The frame as its sensor's ROS driver publishes it (module doc): a structured array, (H, W) or (N,)."""
    H, W = frame.shape
    t = (frame.timestamps_ns - frame.timestamps_ns[0]).astype(np.int64)
    if is_ouster(meta):
        a = np.zeros((H, W), _OUSTER_FIELDS)
        xyz = destagger(meta, frame.xyz)
        for k, name in enumerate("xyz"):
            a[name] = xyz[..., k]
        a["intensity"] = destagger(meta, frame.signal)
        a["t"] = destagger(meta, np.broadcast_to(t[None, :], (H, W)).copy())
        a["reflectivity"] = destagger(meta, frame.reflectivity)
        a["ring"] = np.arange(H)[:, None]
        a["ambient"] = destagger(meta, frame.near_ir)
        a["range"] = destagger(meta, frame.range_mm)
        return a
    col, row = np.nonzero(frame.returns.T)  # column by column, then beam by beam: the firing order
    a = np.zeros(len(col), _VELODYNE_FIELDS)
    for k, name in enumerate("xyz"):
        a[name] = frame.xyz[row, col, k]
    a["intensity"] = frame.reflectivity[row, col]
    a["ring"] = H - 1 - row  # velodyne counts rings from the bottom beam
    a["time"] = t[col] * 1e-9
    return a


def write_view(folder: Path, name: str, image: np.ndarray, frame: LidarFrame, meta: OusterMeta) -> None:
    """One view: `images/NAME.png` and `pcd/NAME_full.pcd`."""
    write_image(folder / "images" / f"{name}.png", image)
    write_pcd(folder / "pcd" / f"{name}_full.pcd", cloud_array(frame, meta),
              "binary" if is_ouster(meta) else "binary_compressed")


def write_truth(folder: Path, cam: CameraModel, T_camera_lidar: np.ndarray, spec: BoardSpec,
                meta: OusterMeta) -> None:
    """`gt/camera.yaml` (the true intrinsics), `gt/extrinsics.yaml` (the true T_camera_lidar) and `gt/board.txt`
    (the board SPEC and the LiDAR model) of a simulated views folder."""
    write_camera_yaml(folder / "gt" / "camera.yaml", cam)
    write_extrinsics_yaml(folder / "gt" / "extrinsics.yaml", T_camera_lidar, 0.0, 0.0, 0.0, None,
                          "ground truth of the simulated rig")
    write_text(folder / "gt" / "board.txt", f"{spec}\n{meta.prod_line}\n")

"""limrsf: LiDAR + RGB scanning rig toolkit with mixed-reality blind-spot feedback.

Implements and extends "3D Reconstruction by Looking: Instantaneous Blind Spot Detector for Indoor SLAM
through Mixed Reality" (Chang, Choi, Yeum). Stages live in subpackages: drivers, calib, fusion, mesh, eval,
mr_client, datasets.
"""

__version__ = "0.1.0"

from limrsf.errors import LimrsfError

__all__ = ["LimrsfError", "__version__"]

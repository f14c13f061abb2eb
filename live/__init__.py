"""limrsf.live: the instantaneous loop (`limrsf live`): map, blind spots and the headset's mesh while scanning.

It composes stages and adds no algorithm of its own: frames from `drivers` (the live rig, or a recording replayed
on its sensor clock), the guarded, online-refined kiss-icp odometry and the colourised voxel map of `fusion`, the
mesh stage's `mesh_cloud` every update period (in a process of its own), and the `mr_client` server to publish
each mesh version.

- `run_live(replay, camera, extrinsics, cfg, ...)` (loop): the `limrsf live` command; `LiveResult`.
- `FrameFeed` (feed): LiDAR frames released on their sensor clock into a bounded queue, drops counted.
- `CameraBuffer` (camera_buffer): a live camera's newest frames, to pair LiDAR frames with.
- `Mesher` (mesher): the mesh stage in its own process.
- `blind_regions`, `describe` (guidance): the largest connected blind regions and where they are from the pose.
"""

from limrsf.live.feed import Arrival, FrameFeed
from limrsf.live.guidance import BlindRegion, blind_regions, describe
from limrsf.live.loop import LIVE_OUTPUTS, LiveResult, run_live

__all__ = ["LIVE_OUTPUTS", "Arrival", "BlindRegion", "FrameFeed", "LiveResult", "blind_regions", "describe", "run_live"]

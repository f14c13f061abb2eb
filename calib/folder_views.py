"""Board views from a folder of files: an image and a point cloud per board pose, as ROS tools and other
calibrators export them (`drivers.views_folder`: layouts, pairing rule, cloud formats).

Each pair is one view: the board's corners detected in the image, and the board found in the cloud, which is
organised by beam where it can be (an organised PCD as it is; an unorganised one by its ring field, else by its
beams' elevations) and otherwise searched by planes near the range at which the camera sees the board. Then
the views go through the same two passes as a session's (`extrinsics_session.board_views`).
"""

from __future__ import annotations

from limrsf.board_capture import ViewCapture
from limrsf.boards import BoardSpec
from limrsf.calib.extrinsics_session import SessionViews, board_views
from limrsf.calib.targets import detect_images
from limrsf.camera import CameraModel, check_image_size
from limrsf.config import Config
from limrsf.drivers.sources import ViewsFolderSource
from limrsf.drivers.views_folder import listing
from limrsf.errors import CalibrationError, naming


def folder_board_views(source: ViewsFolderSource, spec: BoardSpec, cam: CameraModel, cfg: Config,
                       show_progress: bool = False, camera_path=None) -> SessionViews:
    """Board views of a views folder's pairs (module doc); the pairing is kept in the result (`pairs`,
    `unpaired`). `camera_path`, the file `cam` came from, is blamed for an image-size mismatch."""
    files = source.files
    frames = list(source.lidar_frames())  # every cloud read (and the folder checked for mixed sensors) first
    images = [img for img, _ in files.pairs]
    dets = detect_images(images, spec, cfg.calib, show_progress=show_progress)
    out = SessionViews([])  # images are files: the default loader reads them
    out.pairs = {str(img): str(cloud) for img, cloud in files.pairs}
    out.unpaired = [str(p) for p in files.unpaired_images + files.unpaired_clouds]
    for img, det in zip(images, dets):
        check_image_size(cam, *det.image_size, img, camera_path)
    captures = []
    for img, det, frame in zip(images, dets, frames):
        if not det.usable or len(det.ids) < cfg.calib.min_corners_per_view:
            out.skipped[str(img)] = f"board not found in the image ({det.reason or det.status})"
            continue
        captures.append(ViewCapture(str(img), spec, det.ids, det.corners_px, [frame]))
    if not captures:
        raise CalibrationError(f"board {spec} not found in any of the {len(images)} images "
                               f"({listing(images, files.root)})", files.root)
    with naming(files.root):  # the first pass's solve: views that disagree
        board_views(captures, cam, None, cfg.extrinsics, out)
    if not out.views:
        raise CalibrationError(f"the board was not found in any of the {len(captures)} point clouds whose image "
                               "shows it", files.root)
    return out

"""A folder of calibration board views, as other tools export them: an image and a point cloud per board pose.

Layouts (design.md, `calib extrinsics --views DIR`):
- flat: `NAME.png|jpg|jpeg` with `NAME.pcd|ply|bin` beside it (image_points_calibrator, koide3's preprocessed
  folders);
- split: an image subfolder (`images`, `image`, `imgs`, `img`, `camera`, `cam`, `rgb`) and a cloud subfolder (`pcd`,
  `pcds`, `clouds`, `cloud`, `lidar`, `velodyne`, `points`, `pointclouds`); acfr cam_lidar_calibration writes
  `images/poseN.png` with `pcd/poseN_full.pcd` (and the cropped board, `poseN_target.pcd`); KITTI-style folders
  with a `data/` folder inside each are read there.

Pairing rule: stems are compared after dropping, case-insensitively, one trailing suffix of COMMON_SUFFIXES
(`_full`, `_target`, `_cloud`, `_image`, ... with `_`, `-` or `.` before it) and leading zeros of numeric stems
(`000001.png` with `1.pcd`). An image whose key several clouds share takes the one without a suffix, else a full
cloud (`_full`, `_cloud`, ...) before a cropped one (`_target`, `_board`). Everything not paired is listed.

Point clouds: PCD (ascii, binary, binary_compressed; `drivers.pcd`, every field kept), PLY (`limrsf.ply`, every
vertex property kept), KITTI `.bin` (float32 x y z reflectance, reflectance 0-1 kept as `intensity` x 255).
Each becomes a LidarFrame by the rules of `drivers.bag_read.cloud_to_lidar_frame`: an organised cloud (PCD
HEIGHT > 1) keeps its grid, an unorganised one is organised by its `ring` field (or `channel`, `laser_id`) or
else its beams' elevations, and an all-zero or NaN point is no return.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from limrsf.errors import InputError, LimrsfError
from limrsf.frames import LidarFrame

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
CLOUD_SUFFIXES = (".pcd", ".ply", ".bin")
IMAGE_FOLDERS = ("images", "image", "imgs", "img", "camera", "cam", "rgb")
CLOUD_FOLDERS = ("pcd", "pcds", "clouds", "cloud", "lidar", "velodyne", "points", "pointclouds")
CROPPED = ("target", "board", "crop", "cropped", "roi")  # a cloud cut down to the board: second choice
COMMON_SUFFIXES = ("full", "cloud", "points", "pcd", "lidar", "scan", "image", "img", "rgb", "camera", "cam",
                   "color", "colour", "rect", "raw", *CROPPED)
_SUFFIX = re.compile(r"^(.*?)[_.\-](" + "|".join(COMMON_SUFFIXES) + r")$", re.IGNORECASE)
MAX_LISTED = 8  # names listed in a message; the rest counted


@dataclass(frozen=True)
class ViewFiles:
    """The pairs of a views folder (image, cloud), sorted by image name, and the files left unpaired."""

    root: Path
    pairs: list[tuple[Path, Path]]
    unpaired_images: list[Path] = field(default_factory=list)
    unpaired_clouds: list[Path] = field(default_factory=list)


def listing(paths: list[Path], root: Path) -> str:
    """Up to MAX_LISTED names relative to `root`, comma-separated, and how many more."""
    names = [str(p.relative_to(root)) if p.is_relative_to(root) else str(p) for p in paths]
    more = f" and {len(names) - MAX_LISTED} more" if len(names) > MAX_LISTED else ""
    return ", ".join(names[:MAX_LISTED]) + more


def pairing_key(stem: str) -> tuple[str, int]:
    """(key, rank): the stem less one common suffix, numbers without leading zeros; rank 0 for no suffix, 1 for a
    full-cloud or image suffix, 2 for a cropped cloud's."""
    s, rank = stem.lower(), 0
    m = _SUFFIX.match(s)
    if m and m.group(1):
        s, rank = m.group(1), 2 if m.group(2) in CROPPED else 1
    return (str(int(s)) if s.isdigit() else s), rank


def _files(folder: Path, suffixes: tuple[str, ...]) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in suffixes)


def _subfolder(root: Path, names: tuple[str, ...]) -> Path | None:
    for name in names:
        for d in (root / name, root / name.upper(), root / name.capitalize()):
            if d.is_dir():
                return d / "data" if (d / "data").is_dir() and not any(d.glob("*.*")) else d
    return None


def is_views_folder(path: Path) -> bool:
    """Whether `path` is a folder of board views (images with point clouds, either layout)."""
    if not path.is_dir() or (path / "session.yaml").is_file():
        return False
    if _subfolder(path, IMAGE_FOLDERS) and _subfolder(path, CLOUD_FOLDERS):
        return True
    return bool(_files(path, IMAGE_SUFFIXES)) or bool(_files(path, CLOUD_SUFFIXES))


def find_view_files(root: str | Path) -> ViewFiles:
    """Pair a views folder's images and clouds (module doc); InputError naming the folder when nothing pairs."""
    root = Path(root)
    if not root.is_dir():
        raise InputError("no such folder of board views", root)
    img_dir, cloud_dir = _subfolder(root, IMAGE_FOLDERS), _subfolder(root, CLOUD_FOLDERS)
    if img_dir is None or cloud_dir is None:
        img_dir = cloud_dir = root
    images, clouds = _files(img_dir, IMAGE_SUFFIXES), _files(cloud_dir, CLOUD_SUFFIXES)
    by_key: dict[str, list[tuple[int, Path]]] = {}
    for c in clouds:
        key, rank = pairing_key(c.stem)
        by_key.setdefault(key, []).append((rank, c))
    pairs, lone, used = [], [], set()
    for img in images:
        cands = sorted(by_key.get(pairing_key(img.stem)[0], []), key=lambda rc: (rc[0], rc[1].name))
        cands = [rc for rc in cands if rc[1] not in used]
        if cands:
            pairs.append((img, cands[0][1]))
            used.add(cands[0][1])
        else:
            lone.append(img)
    spare = [c for c in clouds if c not in used]
    if not pairs:
        where = f"{img_dir.name}/ and {cloud_dir.name}/" if img_dir != cloud_dir else "the folder"
        what = (f"images without clouds: {listing(lone, root)}" if lone and clouds else
                f"images {listing(lone, root)} but no .pcd, .ply or .bin clouds" if lone else
                f"clouds {listing(spare, root)} but no .png or .jpg images" if spare else "no images and no clouds")
        raise InputError(f"no board views: no image and point cloud in {where} share a name ({what}; pairs are "
                         "NAME.png with NAME.pcd|ply|bin, or NAME_full.pcd and the like)", root)
    return ViewFiles(root, pairs, lone, spare)


# ---- point clouds -------------------------------------------------------------------------------------------


def read_cloud_array(path: str | Path) -> np.ndarray:
    """A point cloud file as a structured array of its fields: (H, W) for an organised PCD, else (N,)."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".pcd":
        from limrsf.drivers.pcd import read_pcd

        return read_pcd(p).points
    if suffix == ".ply":
        from limrsf.ply import read_ply

        cols, _, _ = read_ply(p)
        if not all(k in cols for k in ("x", "y", "z")):
            raise InputError(f"PLY vertices have no x, y, z (properties: {', '.join(cols)})", p)
        a = np.zeros(len(cols["x"]), [(k, np.asarray(v).dtype) for k, v in cols.items()])
        for k, v in cols.items():
            a[k] = v
        return a
    if suffix == ".bin":
        size = p.stat().st_size
        if size % 16:
            raise InputError(f"not a KITTI point cloud: {size} bytes is not a whole number of 16-byte points "
                             "(float32 x, y, z, reflectance)", p)
        raw = np.fromfile(p, "<f4").reshape(-1, 4)
        a = np.zeros(len(raw), [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4")])
        a["x"], a["y"], a["z"] = raw[:, 0], raw[:, 1], raw[:, 2]
        a["intensity"] = raw[:, 3] * 255.0  # KITTI reflectance is 0-1; limrsf's intensity an 8/16-bit count
        return a
    raise InputError("not a point cloud (expected .pcd, .ply or .bin)", p)


def sensor_signature(a: np.ndarray) -> str:
    """What a cloud tells of its sensor: its fields, and its grid (organised) or highest ring (unorganised)."""
    names = [n for n in (a.dtype.names or ()) if not n.startswith("#$%&~~")]  # pypcd4's names of padding
    if a.ndim == 2:
        grid = f"organised {a.shape[0]} x {a.shape[1]}"
    else:
        ring = next((n for n in ("ring", "channel", "laser_id") if n in names), None)
        grid = "unorganised" + (f", rings up to {int(np.max(a[ring]))}" if ring and len(a) else "")
    return f"{grid}; fields {' '.join(names)}"


def read_cloud(path: str | Path, frame_id: int = 0, stamp_ns: int = 0) -> tuple[LidarFrame, str]:
    """A point cloud file as a LidarFrame stamped `stamp_ns` (module doc) and its `sensor_signature`; errors name
    the file."""
    from limrsf.drivers.bag_read import structured_to_lidar_frame

    p = Path(path)
    a = read_cloud_array(p)
    try:
        return structured_to_lidar_frame(a, stamp_ns, frame_id), sensor_signature(a)
    except LimrsfError as exc:
        raise InputError(exc.message.replace("PointCloud2", "point cloud"), p) from exc


VIEW_SPACING_NS = 1_000_000_000  # view k's image and cloud are stamped k seconds: a folder carries no times


def read_view_clouds(files: ViewFiles) -> list[LidarFrame]:
    """Every pair's cloud as a LidarFrame (frame_id = pair index, stamped as VIEW_SPACING_NS says); InputError
    naming the first cloud whose sensor differs from the first pair's (another grid, other fields: clouds of
    different sensors mixed)."""
    frames, first = [], None
    for k, (_, cloud) in enumerate(files.pairs):
        frame, sig = read_cloud(cloud, k, k * VIEW_SPACING_NS)
        if first is None:
            first = (cloud, sig)
        elif sig != first[1]:
            raise InputError(f"is from another sensor than {listing([first[0]], files.root)}: {sig}, against "
                             f"{first[1]} (one views folder holds one LiDAR's clouds)", cloud)
        frames.append(frame)
    return frames

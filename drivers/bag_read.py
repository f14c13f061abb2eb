"""Read ROS1 and ROS2 bags (rosbags 0.9.23) into limrsf LidarFrames and CameraFrames.

Accepted inputs: a ROS1 `.bag` file; a ROS2 bag folder (metadata.yaml + .db3 or .mcap files); a standalone
ROS2 `.db3` or `.mcap` file, or a folder holding exactly one of them without metadata.yaml. rosbags 0.9.23
opens ROS2 storage only through a folder's metadata.yaml, so for a standalone file we describe the file from
its own contents (the sqlite `topics`/`messages` tables, or the MCAP summary / a scan of its records) in a
metadata.yaml written to a temporary folder beside a symlink to the file, and open that folder: one reading
path (rosbags' AnyReader) for every input. The kind of a file is told by its magic bytes, not its name.

Messages are decoded with the types the bag embeds (ROS1, ROS2 db3 from Iron on, MCAP), else with ROS2
Humble's. Message types are reported normalised, ROS2 style (`sensor_msgs/msg/PointCloud2`). Bad input raises
LimrsfError naming the bag: missing or unknown files and missing topics at the call, damage while iterating.
"""

from __future__ import annotations

import contextlib
import os
import sqlite3
import struct
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from struct import iter_unpack
from typing import Any, NamedTuple

import cv2
import numpy as np
import yaml
import zstandard
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Connection, ConnectionExtRosbag2
from rosbags.rosbag1 import ReaderError as Reader1Error
from rosbags.rosbag2 import ReaderError as Reader2Error
from rosbags.rosbag2.storage_mcap import MCAPFile
from rosbags.typesys import Stores, get_typestore

from limrsf.drivers.cloud_organise import RING_FIELDS, group_median, organise_points
from limrsf.errors import BagError, LimrsfError
from limrsf.frames import CameraFrame, LidarFrame

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_TYPES = (IMAGE, COMPRESSED_IMAGE)

_MAGIC_ROS1 = b"#ROSBAG V2.0\n"
_MAGIC_SQLITE = b"SQLite format 3\x00"
_MAGIC_MCAP = b"\x89MCAP0\r\n"
_NOT_A_BAG = ("not a ROS bag: expected a ROS1 .bag file, a ROS2 bag folder with metadata.yaml, "
              "or a ROS2 .db3 / .mcap file")

# What rosbags, sqlite and the decompressors raise on damaged input (rosbags also uses bare asserts).
_STORAGE_ERRORS = (AnyReaderError, Reader1Error, Reader2Error, sqlite3.Error, struct.error, EOFError, OSError,
                   ValueError, KeyError, IndexError, AssertionError, RuntimeError, zstandard.ZstdError)


class BagTopic(NamedTuple):
    """One topic of a bag: name, normalised message type, number of messages."""

    name: str
    msgtype: str
    count: int


@dataclass(frozen=True)
class BagInfo:
    """What a bag holds. Times are the bag's receive stamps, int64 ns; end_ns is the last message's."""

    kind: str  # "ros1" or "ros2"
    storage: str  # "rosbag1", "sqlite3" or "mcap"
    topics: list[BagTopic]
    start_ns: int
    end_ns: int
    duration_s: float

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics)


@dataclass
class _OpenBag:
    reader: AnyReader
    path: Path  # what the user named
    kind: str
    storage: str


@contextlib.contextmanager
def _storage_errors(path: Path) -> Iterator[None]:
    """Turn rosbags / sqlite / decompression failures into one LimrsfError naming the bag."""
    try:
        yield
    except LimrsfError:
        raise
    except _STORAGE_ERRORS as exc:
        detail = " ".join(str(a) for a in exc.args if str(a)) or type(exc).__name__
        raise BagError(f"cannot read the bag (damaged, truncated or unsupported): {detail.rstrip('.')}",
                          path) from exc


# ---- opening ------------------------------------------------------------------------------------------------

def _magic(path: Path) -> bytes:
    try:
        with path.open("rb") as f:
            return f.read(16)
    except OSError as exc:
        raise BagError(f"cannot open: {exc.strerror}", path) from exc


def _single_storage_file(folder: Path) -> Path:
    files = sorted(p for p in folder.iterdir() if p.suffix in (".db3", ".mcap") and p.is_file())
    if len(files) != 1:
        found = f"{len(files)} .db3/.mcap files" if files else "no .db3/.mcap file"
        raise BagError(f"folder is not a ROS2 bag: no metadata.yaml and {found}", folder)
    return files[0]


def _topics_meta(rows: list[tuple[str, str, str, str, int]]) -> list[dict[str, Any]]:
    return [{"topic_metadata": {"name": name, "type": typ, "serialization_format": fmt,
                                "offered_qos_profiles": qos}, "message_count": int(n)}
            for name, typ, fmt, qos, n in rows]


def _metadata(storage: str, file: Path, rows: list[tuple[str, str, str, str, int]],
              start: int, end: int) -> dict[str, Any]:
    """A rosbag2 metadata.yaml (version 8) describing one storage file."""
    count = sum(int(r[4]) for r in rows)
    span = {"starting_time": {"nanoseconds_since_epoch": int(start)}, "duration": {"nanoseconds": int(end - start)}}
    return {"rosbag2_bagfile_information": {
        "version": 8, "storage_identifier": storage, "relative_file_paths": [file.name], **span,
        "message_count": count, "topics_with_message_count": _topics_meta(rows),
        "compression_format": "", "compression_mode": "",
        "files": [{"path": file.name, **span, "message_count": count}], "custom_data": {}, "ros_distro": ""}}


def _sqlite_metadata(db: Path) -> dict[str, Any]:
    """Metadata of a standalone rosbag2 sqlite3 file, read from its tables."""
    try:
        con = sqlite3.connect(f"file:{db}?immutable=1", uri=True)
        try:
            tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
            if not {"topics", "messages"} <= tables:
                raise BagError("SQLite file without the rosbag2 tables 'topics' and 'messages': not a ROS2 bag",
                                  db)
            cols = {r[1] for r in con.execute("PRAGMA table_info(topics)")}
            qos = "offered_qos_profiles" if "offered_qos_profiles" in cols else "''"
            counts = dict(con.execute("SELECT topic_id, count(*) FROM messages GROUP BY topic_id").fetchall())
            topics = con.execute(f"SELECT id, name, type, serialization_format, {qos} FROM topics ORDER BY id")
            rows = [(n, t, f, q or "", counts.get(i, 0)) for i, n, t, f, q in topics.fetchall()]
            start, end = con.execute("SELECT min(timestamp), max(timestamp) FROM messages").fetchone()
        finally:
            con.close()
    except sqlite3.Error as exc:
        raise BagError(f"cannot read the ROS2 sqlite3 bag (damaged or truncated): {exc}", db) from exc
    return _metadata("sqlite3", db, rows, start or 0, end or 0)


def _mcap_metadata(path: Path) -> dict[str, Any]:
    """Metadata of a standalone ROS2 MCAP file: its summary section, else a scan of its records."""
    f = MCAPFile(path)
    with _storage_errors(path):
        try:
            f.open()
            if not f.channels:
                f.meta_scan()  # no summary section: schemas and channels are in the data section
            chans = f.channels
            counts: dict[int, int] = dict.fromkeys(chans, 0)
            if f.statistics is not None:
                counts.update(dict(iter_unpack("<HQ", f.statistics.channel_message_counts)))
                start, end = f.statistics.start_time, f.statistics.end_time
            elif f.chunks:
                for c in f.chunks:
                    for cid, n in c.channel_count.items():
                        counts[cid] = counts.get(cid, 0) + n
                start = min(c.message_start_time for c in f.chunks)
                end = max(c.message_end_time for c in f.chunks)
            else:  # unindexed file: count by scanning every message record
                conns = [Connection(cid, ch.topic, ch.schema, "", "", 0, ConnectionExtRosbag2("cdr", ""), None)
                         for cid, ch in chans.items()]
                stamps: list[int] = []
                for conn, t, _ in f.messages_scan(conns):
                    counts[conn.id] += 1
                    stamps.append(t)
                start, end = (min(stamps), max(stamps)) if stamps else (0, 0)
        finally:
            if f.bio is not None:
                f.close()
    rows = [(ch.topic, ch.schema, ch.message_encoding, "", counts.get(cid, 0)) for cid, ch in sorted(chans.items())]
    return _metadata("mcap", path, rows, start, end if any(r[4] for r in rows) else start)


def _standalone_folder(file: Path, storage: str, tmp: Path) -> Path:
    """A bag folder in `tmp`: a link to `file` plus the metadata.yaml rosbags 0.9.23 needs to open it."""
    meta = _sqlite_metadata(file) if storage == "sqlite3" else _mcap_metadata(file)
    link = tmp / file.name
    try:
        os.symlink(file.resolve(), link)
    except OSError:
        os.link(file.resolve(), link)  # filesystems without symlinks
    (tmp / "metadata.yaml").write_text(yaml.safe_dump(meta, sort_keys=False), encoding="utf-8")
    return tmp


def _classify(path: Path) -> tuple[str, str, Path | None]:
    """(kind, storage, standalone storage file or None) of a bag path; LimrsfError when it is none."""
    if not path.exists():
        raise BagError("no such bag file or folder", path)
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return "ros2", "", None
        single = _single_storage_file(path)
        return _classify(single)
    if path.name == "metadata.yaml":
        return _classify(path.parent)
    head = _magic(path)
    if not head:
        raise BagError(f"empty file, {_NOT_A_BAG}", path)
    if head.startswith(_MAGIC_ROS1):
        return "ros1", "rosbag1", None
    if head.startswith(_MAGIC_SQLITE):
        return "ros2", "sqlite3", path
    if head.startswith(_MAGIC_MCAP):
        return "ros2", "mcap", path
    raise BagError(_NOT_A_BAG, path)


@contextlib.contextmanager
def open_bag(path: str | Path) -> Iterator[_OpenBag]:
    """Open any accepted bag with rosbags' AnyReader (closed on exit); LimrsfError naming it if unreadable."""
    path = Path(path)
    kind, storage, standalone = _classify(path)
    with contextlib.ExitStack() as stack:
        if standalone is not None:
            tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="limrsf-bag-")))
            folder = _standalone_folder(standalone, storage, tmp)
        elif kind == "ros2":
            folder = path.parent if path.name == "metadata.yaml" else path
        else:
            folder = path
        store = get_typestore(Stores.ROS2_HUMBLE)  # used only when a ROS2 bag embeds no type definitions
        with _storage_errors(path):
            reader = AnyReader([folder], default_typestore=store)
            reader.open()
        try:
            if kind == "ros2" and not storage:
                storage = str(reader.readers[0].metadata["storage_identifier"])  # type: ignore[union-attr]
            yield _OpenBag(reader, path, kind, storage)
        finally:
            with contextlib.suppress(*_STORAGE_ERRORS):
                reader.close()


def _topics(bag: _OpenBag) -> list[BagTopic]:
    return sorted(BagTopic(name, info.msgtype or "(several types)", int(info.msgcount))
                  for name, info in bag.reader.topics.items())


def bag_info(path: str | Path) -> BagInfo:
    """Kind, storage, topics (name, type, count) and time span of a bag."""
    with open_bag(path) as bag:
        topics = _topics(bag)
        with _storage_errors(bag.path):
            n = bag.reader.message_count
            start, end = (bag.reader.start_time, bag.reader.end_time) if n else (0, 0)
    if n:
        end -= 1  # rosbags' end_time is one past the last message (rosbag1 and rosbag2 alike)
    return BagInfo(bag.kind, bag.storage, topics, int(start), int(end), (end - start) / 1e9)


# ---- topics and messages ------------------------------------------------------------------------------------

def _topic_list(topics: list[BagTopic]) -> str:
    return ", ".join(f"{t.name} ({t.msgtype})" for t in topics) or "none"


def pick_topic(topics: list[BagTopic], topic: str | None, types: tuple[str, ...], what: str, path: Path,
               option: str = "topic=...") -> str:
    """The topic to read among a bag's `topics`: `topic` if given (it must exist and be of one of `types`), else
    the one topic of those types. BagError naming the bag (`path`) and listing its topics otherwise; `option` is
    how the caller names a topic (a keyword argument, a command-line option)."""
    if topic is not None:
        found = [t for t in topics if t.name == topic]
        if not found:
            raise BagError(f"no topic {topic} in the bag; its topics: {_topic_list(topics)}", path)
        if found[0].msgtype not in types:
            raise BagError(f"topic {topic} is {found[0].msgtype}, not {' or '.join(types)}", path)
        return topic
    cands = [t for t in topics if t.msgtype in types]
    if not cands:
        raise BagError(f"no {what} topic ({' or '.join(types)}) in the bag; its topics: {_topic_list(topics)}", path)
    if len(cands) > 1:
        raise BagError(f"several {what} topics: {_topic_list(cands)}; name one ({option})", path)
    return cands[0].name


def _resolve_topic(path: str | Path, topic: str | None, types: tuple[str, ...], what: str) -> tuple[Path, str]:
    with open_bag(path) as bag:
        return bag.path, pick_topic(_topics(bag), topic, types, what, bag.path)


def iter_messages(path: str | Path, topic: str) -> Iterator[tuple[int, Any]]:
    """(bag receive time ns, deserialised message) of one topic, in bag-time order."""
    with open_bag(path) as bag:
        conns = [c for c in bag.reader.connections if c.topic == topic]
        with _storage_errors(bag.path):
            it = bag.reader.messages(connections=conns)
        while True:
            with _storage_errors(bag.path):
                try:
                    conn, t_ns, raw = next(it)
                except StopIteration:
                    return
                msg = bag.reader.deserialize(raw, conn.msgtype)
            yield int(t_ns), msg


def stamp_ns(msg: Any) -> int:
    """header.stamp of a message as int64 ns."""
    s = msg.header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def _with_path(exc: LimrsfError, path: Path, where: str) -> LimrsfError:
    return LimrsfError(f"{where}: {exc.message}", path) if exc.path is None else exc


# ---- PointCloud2 ------------------------------------------------------------------------------------------

_PF_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}  # PointField.INT8..FLOAT64


def pointcloud2_dtype(msg: Any) -> np.dtype:
    """The numpy structured dtype of one point of a PointCloud2: its fields at their offsets, itemsize point_step.

    Byte order from is_bigendian; count > 1 fields become sub-arrays; bytes not named by a field are padding.
    Duplicate or empty field names get a suffix (`name_1`, `_3`).
    """
    e = ">" if msg.is_bigendian else "<"
    names: list[str] = []
    formats: list[Any] = []
    offsets: list[int] = []
    end = 0
    for i, f in enumerate(msg.fields):
        if f.datatype not in _PF_TYPES:
            raise BagError(f"PointCloud2 field {f.name!r} has unknown datatype {f.datatype}")
        name, k = f.name or f"_{i}", 1
        while name in names:
            name, k = f"{f.name or '_'}_{k}", k + 1
        base = np.dtype(e + _PF_TYPES[f.datatype])
        count = max(int(f.count), 1)
        names.append(name)
        formats.append(base if count == 1 else (base, (count,)))
        offsets.append(int(f.offset))
        end = max(end, int(f.offset) + base.itemsize * count)
    if end > msg.point_step:
        raise BagError(f"PointCloud2 fields end at byte {end}, beyond point_step {msg.point_step}")
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": int(msg.point_step)})


def _pointcloud2_view(msg: Any) -> np.ndarray:
    """A zero-copy (height, width) strided structured view of a PointCloud2's data (see `pointcloud2_to_array`)."""
    dt = pointcloud2_dtype(msg)
    h, w, ps, rs = int(msg.height), int(msg.width), int(msg.point_step), int(msg.row_step)
    buf = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if h * w == 0:
        return np.zeros((h, w), dt)
    if rs < w * ps:
        raise BagError(f"PointCloud2 row_step {rs} is smaller than width x point_step = {w * ps}")
    need = (h - 1) * rs + w * ps
    if buf.size < need:
        raise BagError(f"PointCloud2 data is {buf.size} bytes, its {h} x {w} points of {ps} bytes with row_step "
                          f"{rs} need {need}")
    return np.ndarray((h, w), dtype=dt, buffer=buf, offset=0, strides=(rs, ps))


def pointcloud2_to_array(msg: Any) -> np.ndarray:
    """A PointCloud2 as a numpy structured array, (height, width), or (width,) when height == 1.

    Honours any field layout (offsets, padding, point_step), row_step padding, is_bigendian and count > 1
    fields (see `pointcloud2_dtype`); vectorised, a copy independent of the message buffer.
    """
    arr = np.array(_pointcloud2_view(msg))  # copies the strided view into a compact array of the same dtype
    return arr.reshape(arr.shape[1]) if arr.shape[0] == 1 else arr


def _field(a: np.ndarray, *names: str) -> np.ndarray | None:
    """The first present field among `names` as a plain (H, W) array (first element of a count > 1 field)."""
    for n in names:
        if a.dtype.names and n in a.dtype.names:
            v = a[n]
            return v[..., 0] if v.ndim > a.ndim else v
    return None


def _to_uint(v: np.ndarray, dtype: type) -> np.ndarray:
    """Numbers as an unsigned integer image: rounded, clipped to the type's range, NaN -> 0."""
    if v.dtype.kind == "f":
        info = np.iinfo(dtype)
        out = np.clip(np.rint(np.nan_to_num(v.astype(np.float64), nan=0.0, posinf=0.0, neginf=0.0)), 0, info.max)
        return out.astype(dtype)
    if np.can_cast(v.dtype.newbyteorder("="), dtype, "safe"):
        return v.astype(dtype)
    return np.clip(v.astype(np.int64), 0, np.iinfo(dtype).max).astype(dtype)


def _ring(a: np.ndarray) -> np.ndarray | None:
    """The beam index field (`ring`, `channel` or `laser_id`) as int64, if the cloud has an integer one."""
    v = _field(a, *RING_FIELDS)
    if v is None:
        return None
    if v.dtype.kind in "iu":
        return v.astype(np.int64)
    if v.dtype.kind == "f" and np.all(np.isfinite(v)) and np.all(v == np.rint(v)):  # integers stored as floats
        return v.astype(np.int64)
    return None


def _organise(a: np.ndarray, images: dict[str, np.ndarray], xyz: np.ndarray,
              t: np.ndarray | None) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray | None, int] | None:
    """The returns of a 1 x N cloud put into an H x W grid (drivers.cloud_organise), or None if it shows no beams.

    (images, xyz, t, collisions): the (1, N) images scattered to (H, W), zero where no point fell; `t` per pixel,
    pixels without a point taking their column's median stamp (columns without any, their neighbours'), so that
    every pixel's stamp lies within the frame's.
    """
    ret = images["range_mm"][0] > 0
    ring = _ring(a)
    pts = xyz[0][ret]
    layout = organise_points(pts, images["range_mm"][0][ret] * 1e-3, None if ring is None else ring[0][ret],
                             None if t is None else t[0][ret])
    if layout is None:
        return None
    H, W = layout.shape
    kept = layout.pixel >= 0
    pix = layout.pixel[kept]
    grid = {}
    for name, img in images.items():
        g = np.zeros(H * W, img.dtype)
        g[pix] = img[0][ret][kept]
        grid[name] = g.reshape(H, W)
    g3 = np.zeros((H * W, 3), np.float64)
    g3[pix] = pts[kept]
    t_grid = None
    if t is not None:
        tk = t[0][ret][kept]
        med = group_median(tk, pix % W, W)
        have = np.isfinite(med)
        med = np.rint(np.interp(np.arange(W), np.flatnonzero(have), med[have])).astype(np.int64)
        t_grid = np.tile(med, H)
        t_grid[pix] = tk
        t_grid = t_grid.reshape(H, W)
    return grid, g3.reshape(H, W, 3), t_grid, layout.collisions


def cloud_to_lidar_frame(msg: Any, frame_id: int) -> LidarFrame:
    """A PointCloud2 as a LidarFrame (frame of the cloud's header, usually the Ouster sensor frame).

    Layout rule: an organised cloud (height > 1, e.g. ouster-ros' 32 x W clouds) maps pixel for pixel to an
    H x W frame. An unorganised cloud (height == 1, as velodyne, rslidar, ouster-ros with organized:=false and
    PCL filters publish) is organised by `drivers.cloud_organise`: its returns go to (beam, azimuth column)
    pixels, beams from its `ring` (or `channel`, `laser_id`) field or else from its elevation angles, top beam
    row 0; points that lose their pixel to a nearer one are counted in extra["collisions"] (0-d int64). A
    cloud that shows no beams (no ring field, elevations not clustered) stays a 1 x N frame, one column a point.
    Fields: xyz from x, y, z (metres, to float64); range_mm from `range` (mm) when present, else the xyz norm
    (distance from the frame origin); reflectivity from `reflectivity`; signal from `intensity`; near_ir from
    `ambient` (or `near_ir`, `noise`); absent fields are 0. A point with a NaN/inf or all-zero xyz, or range 0,
    is no return: range_mm and xyz are 0 there (the other fields are kept).
    Timestamps: header.stamp + the `t` field (ns offset) of each column, else header.stamp. ouster-ros publishes
    destaggered clouds, whose `t` varies along a column (as it does in a frame organised from an unorganised
    cloud: a column holds one azimuth, not one firing); the frame then keeps that layout, takes each column's
    median `t`, and puts the exact per-pixel stamps in extra["t_ns"] (H, W) int64.
    A cloud has no column status: valid_columns is all True.
    """
    return structured_to_lidar_frame(_pointcloud2_view(msg), stamp_ns(msg), frame_id)  # fields copied out there


def structured_to_lidar_frame(a: np.ndarray, stamp: int, frame_id: int) -> LidarFrame:
    """A (height, width) structured array of points (fields as a PointCloud2's, e.g. read from a PCD file) as a
    LidarFrame stamped `stamp` (int64 ns) plus any `t` field: the rules of `cloud_to_lidar_frame`."""
    if a.ndim == 1:
        a = a.reshape(1, -1)
    if a.size == 0:
        a = np.zeros((1, 0), a.dtype)
    h, w = a.shape
    x, y, z = (_field(a, n) for n in ("x", "y", "z"))
    if x is None or y is None or z is None:
        raise BagError(f"PointCloud2 has no x, y, z fields (fields: {', '.join(a.dtype.names or ())})")
    xyz = np.empty((h, w, 3), np.float64)
    xyz[..., 0], xyz[..., 1], xyz[..., 2] = x, y, z
    none = ~(np.isfinite(x) & np.isfinite(y) & np.isfinite(z)) | ((x == 0) & (y == 0) & (z == 0))
    rng_field = _field(a, "range")
    if rng_field is not None:
        rng = _to_uint(rng_field, np.uint32)
        none |= rng == 0
    if none.any():
        xyz[none] = 0.0
    if rng_field is None:
        rng = _to_uint(np.sqrt(np.einsum("hwk,hwk->hw", xyz, xyz)) * 1000.0, np.uint32)
    rng[none] = 0

    def u16(*names: str) -> np.ndarray:
        v = _field(a, *names)
        return np.zeros((h, w), np.uint16) if v is None else _to_uint(v, np.uint16)

    images = {"range_mm": rng, "reflectivity": u16("reflectivity"), "signal": u16("intensity", "signal"),
              "near_ir": u16("ambient", "near_ir", "noise")}
    extra: dict[str, np.ndarray] = {}
    t = _field(a, "t")
    t64 = None
    if t is not None:
        t64 = np.rint(t.astype(np.float64)).astype(np.int64) if t.dtype.kind == "f" else t.astype(np.int64)
    if h == 1 and w > 1:
        organised = _organise(a, images, xyz, t64)
        if organised is not None:
            images, xyz, t64, collisions = organised
            h, w = xyz.shape[:2]
            extra["collisions"] = np.array(collisions, np.int64)
    if t64 is None:
        stamps = np.full(w, stamp, np.int64)
    elif (t64 == t64[:1]).all():
        stamps = stamp + t64[0]
    else:
        stamps = stamp + np.median(t64, axis=0).astype(np.int64)
        extra["t_ns"] = stamp + t64
    return LidarFrame(frame_id=int(frame_id), timestamps_ns=stamps, range_mm=images["range_mm"],
                      reflectivity=images["reflectivity"], signal=images["signal"], near_ir=images["near_ir"],
                      valid_columns=np.ones(w, bool), xyz=xyz, extra=extra)


def lidar_frames(path: str | Path, topic: str | None = None) -> Iterator[LidarFrame]:
    """The PointCloud2 messages of a bag as LidarFrames (see `cloud_to_lidar_frame`), frame_id 0, 1, ...

    `topic` defaults to the bag's one PointCloud2 topic; LimrsfError if it has none or several, or if the named
    topic is missing or of another type (raised at the call).
    """
    bag_path, name = _resolve_topic(path, topic, (POINTCLOUD2,), "point cloud")
    return _lidar_iter(bag_path, name)


def _lidar_iter(path: Path, topic: str) -> Iterator[LidarFrame]:
    for i, (_, msg) in enumerate(iter_messages(path, topic)):
        try:
            yield cloud_to_lidar_frame(msg, i)
        except LimrsfError as exc:
            raise _with_path(exc, path, f"{topic} message {i}") from exc


# ---- images -------------------------------------------------------------------------------------------------

# encoding -> (channels, bits, order); order "bayer" carries the OpenCV code. OpenCV names a Bayer pattern by
# the second row's 2nd/3rd pixels, so ROS bayer_rggb8 (R at (0, 0)) is OpenCV "BayerBG", and so on.
_BAYER = {"rggb": cv2.COLOR_BayerBG2RGB, "bggr": cv2.COLOR_BayerRG2RGB,
          "gbrg": cv2.COLOR_BayerGR2RGB, "grbg": cv2.COLOR_BayerGB2RGB}
_ENCODINGS: dict[str, tuple[int, int, str | int]] = {
    "rgb8": (3, 8, "rgb"), "bgr8": (3, 8, "bgr"), "rgba8": (4, 8, "rgb"), "bgra8": (4, 8, "bgr"),
    "mono8": (1, 8, "mono"), "mono16": (1, 16, "mono"),
    "rgb16": (3, 16, "rgb"), "bgr16": (3, 16, "bgr"), "rgba16": (4, 16, "rgb"), "bgra16": (4, 16, "bgr"),
    **{f"bayer_{p}8": (1, 8, c) for p, c in _BAYER.items()},
    **{f"bayer_{p}16": (1, 16, c) for p, c in _BAYER.items()},
}
IMAGE_ENCODINGS = tuple(_ENCODINGS)


def _raw_image(msg: Any) -> np.ndarray:
    """RGB uint8 (H, W, 3) from a sensor_msgs/Image (step padding and is_bigendian honoured)."""
    enc = str(msg.encoding)
    spec = _ENCODINGS.get(enc.lower())
    if spec is None:
        raise BagError(f"unsupported image encoding {enc!r} (supported: {', '.join(IMAGE_ENCODINGS)}, "
                          "and CompressedImage jpeg/png)")
    ch, bits, order = spec
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row = w * ch * bits // 8
    buf = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if step < row:
        raise BagError(f"image step {step} is smaller than width x pixel size = {row} ({enc})")
    if h and buf.size < (h - 1) * step + row:
        raise BagError(f"image data is {buf.size} bytes, {h} rows of step {step} need {(h - 1) * step + row}")
    if buf.size < h * step:  # last row without its padding
        buf = np.concatenate([buf, np.zeros(h * step - buf.size, np.uint8)])
    rows = np.ascontiguousarray(buf[: h * step].reshape(h, step)[:, :row])
    if bits == 16:
        px = (rows.view(">u2" if msg.is_bigendian else "<u2") >> 8).astype(np.uint8)
    else:
        px = rows
    px = px.reshape(h, w, ch) if ch > 1 else px.reshape(h, w)
    if isinstance(order, int):
        return cv2.cvtColor(np.ascontiguousarray(px), order)
    if order == "mono":
        return np.repeat(px[..., None], 3, axis=2)
    if order == "bgr":
        return np.ascontiguousarray(px[..., 2::-1])
    return np.ascontiguousarray(px[..., :3])


def _compressed_image(msg: Any) -> np.ndarray:
    """RGB uint8 (H, W, 3) from a sensor_msgs/CompressedImage (jpeg or png, decoded by OpenCV)."""
    fmt = str(msg.format)
    if "compresseddepth" in fmt.lower():
        raise BagError(f"unsupported CompressedImage format {fmt!r} (a depth image; jpeg and png are supported)")
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if bgr is None:
        raise BagError(f"cannot decode the CompressedImage data (format {fmt!r}; jpeg and png are supported)")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def image_to_rgb(msg: Any) -> np.ndarray:
    """A sensor_msgs/Image or CompressedImage as RGB uint8 (H, W, 3).

    Image encodings: rgb8, bgr8, rgba8, bgra8, mono8, mono16, rgb16, bgr16, rgba16, bgra16 (16-bit scaled to
    8-bit by >> 8), bayer_rggb8/bggr8/gbrg8/grbg8 and their 16-bit forms (demosaiced by OpenCV). Unsupported
    encodings raise LimrsfError naming the encoding.
    """
    if hasattr(msg, "encoding"):
        return _raw_image(msg)
    if hasattr(msg, "format"):
        return _compressed_image(msg)
    raise BagError(f"not an image message: {type(msg).__name__}")


def camera_frames(path: str | Path, topic: str | None = None) -> Iterator[CameraFrame]:
    """The Image / CompressedImage messages of a bag as CameraFrames, index 0, 1, ...

    device_stamp_ns = header.stamp, host_stamp_ns = bag receive time; exposure_us and gain_db are 0 (a bag
    does not carry them). `topic` defaults to the bag's one image topic; LimrsfError if it has none or
    several, or if the named topic is missing or of another type (raised at the call).
    """
    bag_path, name = _resolve_topic(path, topic, CAMERA_TYPES, "image")
    return _camera_iter(bag_path, name)


def _camera_iter(path: Path, topic: str) -> Iterator[CameraFrame]:
    for i, (t_ns, msg) in enumerate(iter_messages(path, topic)):
        try:
            img = image_to_rgb(msg)
        except LimrsfError as exc:
            raise _with_path(exc, path, f"{topic} message {i}") from exc
        yield CameraFrame(index=i, image=img, device_stamp_ns=stamp_ns(msg), host_stamp_ns=t_ns,
                          exposure_us=0.0, gain_db=0.0)

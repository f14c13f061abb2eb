"""Where frames come from: one protocol for every input, so that no stage asks where its data came from.

Two protocols, in the manner of rosbags' `ReaderProtocol` (what every reader does) and `AnyReader` (one way to
open them all):

- `FrameSource`: what every input does. `lidar_frames()` yields `LidarFrame`s and `camera_frames()` yields
  `CameraFrame`s (limrsf.frames), each call a new iterator. A source is a context manager; `close()` releases
  what it holds (a live sensor and camera; nothing for a recording, whose iterators open and close their files).
- `RecordedSource`: a recording, which can also tell its camera stamps up front (`camera_mid_ns`, mid-exposure,
  camera clock) and give any image by index (`camera_image(j)`): what pairing LiDAR frames with images in time
  needs (fusion's MapBuilder, calibration from a bag). A live pair cannot: its future frames are not known yet.

Implementations, all opened by `open_source`: `PcapSource` (an Ouster pcap + its metadata JSON: LiDAR only),
`SessionSource` (a session folder), `BagSource` (ROS1 .bag, ROS2 folder, .db3 or .mcap; one point cloud and
one image topic), `ViewsFolderSource` (a folder of board views: an image and a point cloud per pose) and `LiveSource` (an `OusterLive` + a camera of drivers.camera_source, streamed as they come).
Recorded sources stream from disk, never all in memory: images are decoded only when asked for, the last one
cached, and a bag's images are cheapest asked for in increasing index order.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, overload, runtime_checkable

import numpy as np

from limrsf.drivers.info import detect_kind
from limrsf.errors import BagError, InputError, PcapError, SessionError
from limrsf.frames import CameraFrame, LidarFrame

if TYPE_CHECKING:
    from limrsf.config import Config
    from limrsf.drivers.camera_source import CameraSettings, CameraSource
    from limrsf.drivers.ouster_live import LiveSettings, OusterLive
    from limrsf.drivers.ouster_meta import OusterMeta
    from limrsf.drivers.recorder import SessionWriter


@runtime_checkable
class FrameSource(Protocol):
    """Any input: LiDAR frames and camera frames, as limrsf's frame types.

    `kind` is "pcap", "session", "bag", "views" or "live" (or a caller's own); `path` is what errors name: the file or
    folder read, or the live sensor's host. `meta` is the Ouster metadata where the input has it (a pcap, a
    session, a live sensor), else None (a bag).
    """

    kind: str
    path: str | Path
    meta: OusterMeta | None

    def lidar_frames(self) -> Iterator[LidarFrame]:
        """LiDAR frames in time order (a recording: a new pass over it per call)."""
        ...

    def camera_frames(self) -> Iterator[CameraFrame]:
        """Camera frames in time order, images decoded (a recording: a new pass over it per call)."""
        ...

    def close(self) -> None:
        """Release the devices or files the source holds (idempotent)."""

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@runtime_checkable
class RecordedSource(FrameSource, Protocol):
    """A recording: camera stamps known up front and images by index, besides the frame streams.

    `camera_mid_ns[j]` is camera frame j's mid-exposure (int64 ns, camera clock; a bag's header stamp, since a
    bag carries no exposure time). `n_lidar_frames` is 0 where it is not known without reading the LiDAR
    stream (a pcap). `ground_truth` names the truth files of a synthetic session (empty otherwise).
    """

    path: Path
    n_lidar_frames: int
    camera_mid_ns: np.ndarray
    ground_truth: Mapping[str, Path]

    def camera_image(self, index: int) -> np.ndarray:
        """RGB uint8 (H, W, 3) image of camera frame `index`."""
        ...

    def camera_name(self, index: int) -> str:
        """How messages name camera frame `index` (its file, or the bag message)."""
        ...


class PcapSource(RecordedSource):
    """An Ouster capture: `lidar.pcap` + its metadata JSON (default: the pcap's name with .json). No camera."""

    def __init__(self, pcap: str | Path, meta: str | Path | None = None, backend: str = "auto") -> None:
        from limrsf.drivers.ouster import meta_path_for, open_meta_for

        self.kind = "pcap"
        self.path = Path(pcap)
        if not self.path.is_file():
            raise PcapError("no such pcap file", self.path)
        self.meta_path = meta_path_for(self.path, meta)
        self.meta = open_meta_for(self.path, self.meta_path)
        self.backend = backend
        self.n_lidar_frames = 0
        self.camera_mid_ns = np.zeros(0, np.int64)
        self.ground_truth: Mapping[str, Path] = {}

    def lidar_frames(self) -> Iterator[LidarFrame]:
        from limrsf.drivers.ouster import read_frames

        return read_frames(self.path, self.meta_path, self.backend)

    def camera_frames(self) -> Iterator[CameraFrame]:
        return iter(())

    def camera_image(self, index: int) -> np.ndarray:
        raise PcapError(f"an Ouster capture holds no camera frames (asked for frame {index})", self.path)

    def camera_name(self, index: int) -> str:
        return f"{self.path} camera frame {index}"

    def close(self) -> None:
        pass


class SessionSource(RecordedSource):
    """A session folder (design.md): `lidar.pcap` + `lidar.json`, `camera/NNNNNN.png` + `frames.csv`."""

    def __init__(self, root: str | Path) -> None:
        from limrsf.drivers.ouster import open_meta_for
        from limrsf.session import open_session

        self.kind = "session"
        self.session = open_session(root)
        self.path = self.session.root
        self.meta = open_meta_for(self.session.lidar_pcap, self.session.lidar_meta)
        self.records = self.session.camera_records()
        self.camera_mid_ns = np.array([r.mid_exposure_ns for r in self.records], np.int64)
        self.ground_truth = self.session.ground_truth
        self.n_lidar_frames = int((self.session.info.get("lidar") or {}).get("frames") or 0)
        self._cache: tuple[int, np.ndarray] | None = None

    def lidar_frames(self) -> Iterator[LidarFrame]:
        from limrsf.drivers.ouster import read_frames

        return read_frames(self.session.lidar_pcap, self.session.lidar_meta)  # "auto": numpy, else the SDK

    def camera_frames(self) -> Iterator[CameraFrame]:
        from limrsf.session import camera_frames

        return camera_frames(self.records)

    def camera_image(self, index: int) -> np.ndarray:
        from limrsf.session import read_image

        if not 0 <= index < len(self.records):
            raise SessionError(f"no camera frame {index}: the session has {len(self.records)}", self.path)
        if self._cache is None or self._cache[0] != index:
            self._cache = (index, read_image(self.records[index].path))
        return self._cache[1]

    def camera_name(self, index: int) -> str:
        return str(self.records[index].path)

    def close(self) -> None:
        self._cache = None


class BagSource(RecordedSource):
    """A ROS1 or ROS2 bag with one PointCloud2 topic and one Image / CompressedImage topic (or the ones named:
    `lidar_topic`, `camera_topic`; the command line's --lidar-topic, --camera-topic)."""

    def __init__(self, path: str | Path, lidar_topic: str | None = None, camera_topic: str | None = None) -> None:
        from limrsf.drivers.bag import CAMERA_TYPES, POINTCLOUD2, bag_info, iter_messages, pick_topic, stamp_ns

        self.kind = "bag"
        self.path = Path(path)
        self.meta = None
        self.ground_truth: Mapping[str, Path] = {}
        info = bag_info(self.path)
        self.lidar_topic = pick_topic(info.topics, lidar_topic, (POINTCLOUD2,), "point cloud", self.path,
                                      "--lidar-topic")
        self.camera_topic = pick_topic(info.topics, camera_topic, CAMERA_TYPES, "image", self.path, "--camera-topic")
        self.n_lidar_frames = next(t.count for t in info.topics if t.name == self.lidar_topic)
        # A bag carries no exposure time: the header stamp is taken as mid-exposure.
        self.camera_mid_ns = np.array([stamp_ns(m) for _, m in iter_messages(self.path, self.camera_topic)], np.int64)
        self._iter: Iterator | None = None
        self._pos = -1
        self._cache: tuple[int, np.ndarray] | None = None

    def lidar_frames(self) -> Iterator[LidarFrame]:
        from limrsf.drivers.bag import lidar_frames

        return lidar_frames(self.path, self.lidar_topic)

    def camera_frames(self) -> Iterator[CameraFrame]:
        from limrsf.drivers.bag import camera_frames

        return camera_frames(self.path, self.camera_topic)

    def camera_image(self, index: int) -> np.ndarray:
        """Image `index` of the camera topic: read on from the last one asked for, or from the start if it is
        behind it."""
        from limrsf.drivers.bag import image_to_rgb, iter_messages
        from limrsf.errors import LimrsfError

        if self._cache is not None and self._cache[0] == index:
            return self._cache[1]
        if not 0 <= index < len(self.camera_mid_ns):
            raise BagError(f"no message {index} on {self.camera_topic}: it has {len(self.camera_mid_ns)}", self.path)
        if self._iter is None or index <= self._pos:
            self._iter, self._pos = iter_messages(self.path, self.camera_topic), -1
        msg = None
        while self._pos < index:
            try:
                _, msg = next(self._iter)
            except StopIteration:
                raise BagError(f"image {index} missing from topic {self.camera_topic}", self.path) from None
            self._pos += 1
        try:
            img = image_to_rgb(msg)
        except LimrsfError as exc:
            raise BagError(f"{self.camera_topic} message {index}: {exc.message}", self.path) from exc
        self._cache = (index, img)
        return img

    def camera_name(self, index: int) -> str:
        return f"{self.path} {self.camera_topic} message {index}"

    def close(self) -> None:
        self._iter, self._pos, self._cache = None, -1, None


class ViewsFolderSource(RecordedSource):
    """A folder of board views (`drivers.views_folder`): pair k is camera frame k and LiDAR frame k, both stamped
    k seconds (a folder carries no times). No Ouster metadata: the clouds tell their own layout."""

    def __init__(self, root: str | Path) -> None:
        from limrsf.drivers.views_folder import VIEW_SPACING_NS, find_view_files

        self.kind = "views"
        self.path = Path(root)
        self.meta = None
        self.ground_truth: Mapping[str, Path] = {}
        self.files = find_view_files(self.path)
        self.n_lidar_frames = len(self.files.pairs)
        self.camera_mid_ns = np.arange(len(self.files.pairs), dtype=np.int64) * VIEW_SPACING_NS
        self._cache: tuple[int, np.ndarray] | None = None

    def lidar_frames(self) -> Iterator[LidarFrame]:
        from limrsf.drivers.views_folder import read_view_clouds

        return iter(read_view_clouds(self.files))  # all read first: a mixed folder fails before any work

    def camera_frames(self) -> Iterator[CameraFrame]:
        for k, t in enumerate(self.camera_mid_ns):
            yield CameraFrame(k, self.camera_image(k), int(t), int(t), 0.0, 0.0)

    def camera_image(self, index: int) -> np.ndarray:
        from limrsf.session import read_image

        if not 0 <= index < len(self.files.pairs):
            raise InputError(f"no view {index}: the folder has {len(self.files.pairs)}", self.path)
        if self._cache is None or self._cache[0] != index:
            self._cache = (index, read_image(self.files.pairs[index][0]))
        return self._cache[1]

    def camera_name(self, index: int) -> str:
        return str(self.files.pairs[index][0])

    def close(self) -> None:
        self._cache = None


class LiveSource(FrameSource):
    """A live Ouster sensor and a camera, streamed as their frames arrive; the source owns both (`close()` closes
    them). Each stream can be read once, from one thread each (a recorder's pattern); `stop()` ends both.

    Each stream ends with a LimrsfError when its device goes silent (`OusterLive.frames`, `CameraSource.frames`
    after `camera_timeout_s`), and quietly after `stop()`. After `record(folder)`, both streams are also written
    into a session folder as they are received (`recording`, a drivers.recorder.SessionWriter).
    """

    def __init__(self, lidar: OusterLive, camera: CameraSource, camera_timeout_s: float = 2.0) -> None:
        self.kind = "live"
        self.lidar, self.camera = lidar, camera
        self.path = lidar.hostname
        self.meta = lidar.meta
        self.camera_timeout_s = camera_timeout_s
        self.recording: SessionWriter | None = None

    def record(self, folder: str | Path, created_by: str, stage: str, cfg: Config | None = None,
               inputs: Iterable[str | Path | None] = (), image_nice: int = 19) -> SessionWriter:
        """Write the streams into the session folder `folder` as `limrsf record` does, from here on: each LiDAR
        packet as the sensor's reader receives it (before frame assembly, so a frame its consumer drops is still
        recorded), each camera frame as it is read. The images are encoded at a CPU priority lowered by
        `image_nice` (19: only on CPU time nothing else wants), so that the consumer's work comes first: the live
        loop's per-frame time on 2 busy cores (the live rig test, recording on and off in alternate windows) rose
        37% at 0, 10% at 10 and 3% at 19, while 0%, 0-7% and 3-22% of the images were dropped (counted in
        session.yaml); the LiDAR's packets cost nothing measurable. The LiDAR stream's end closes the pcap; the caller ends the
        recording with `recording.finish(reason)` (session.yaml, provenance)."""
        from limrsf.drivers.recorder import SessionWriter

        self.recording = SessionWriter(folder, self.lidar, self.camera, created_by, stage, cfg, inputs,
                                       image_nice=image_nice)
        self.lidar.on_packet = self.recording.packet
        return self.recording

    def lidar_frames(self) -> Iterator[LidarFrame]:
        try:
            yield from self.lidar.frames()
        finally:  # the stream ended (the sensor silent, or its reader stopped): the recorded pcap is complete
            if self.recording is not None:
                self.recording.end_lidar()

    def camera_frames(self) -> Iterator[CameraFrame]:
        for frame in self.camera.frames(self.camera_timeout_s):
            if self.recording is not None:
                self.recording.image(frame)
            yield frame

    def stop(self) -> None:
        """Make both streams end at their next poll (safe from another thread)."""
        self.lidar.stop()
        self.camera.stop()

    def close(self) -> None:
        """Close both devices; a recording not finished yet is finished first, its `stop_reason` the exception
        being handled if there is one (an error on the way), else "closed"."""
        try:
            if self.recording is not None:
                exc = sys.exc_info()[1]
                self.recording.finish("closed" if exc is None else f"stopped by an error: {exc!r}")
        finally:
            try:
                self.camera.close()
            finally:
                self.lidar.close()


@overload
def open_source(path: str | Path, lidar_topic: str | None = None, camera_topic: str | None = None, *,
                meta: str | Path | None = None, backend: str = "auto") -> RecordedSource: ...


@overload
def open_source(path: None = None, lidar_topic: None = None, camera_topic: None = None, *,
                meta: str | Path | OusterMeta | None = None, lidar: str | OusterLive, camera: str | CameraSource,
                live_settings: LiveSettings | None = None,
                camera_settings: CameraSettings | None = None) -> LiveSource: ...


def open_source(path=None, lidar_topic=None, camera_topic=None, *, meta=None, backend="auto", lidar=None, camera=None,
                live_settings=None, camera_settings=None):
    """Open any input as a FrameSource.

    With `path`: a session folder, a ROS bag (ROS1 .bag, ROS2 folder / .db3 / .mcap; `lidar_topic` and
    `camera_topic` pick its topics), a folder of board views (images with point clouds) or an Ouster pcap
    (`meta`: its metadata JSON, default beside it; `backend` its reader), as a RecordedSource.
    Without: a live pair, `lidar` an OusterLive or a sensor hostname (`live_settings`; `meta` an OusterMeta or
    metadata JSON to listen without configuring the sensor) and `camera` a CameraSource or a camera id
    (`camera_settings`; see drivers.camera_source.open_camera), as a LiveSource that owns both.
    """
    if path is None:
        if lidar is None or camera is None:
            raise InputError("no input: give a session folder, bag or pcap, or a live LiDAR and camera")
        return _open_live(lidar, camera, meta, live_settings, camera_settings)
    if lidar is not None or camera is not None:
        raise InputError("give either a recording or a live LiDAR and camera, not both", path)
    p = Path(path)
    if not p.exists():
        raise InputError("no such session folder, bag or pcap", p)
    from limrsf.drivers.views_folder import is_views_folder

    if is_views_folder(p):
        return ViewsFolderSource(p)
    kind = detect_kind(p)
    if kind == "session":
        return SessionSource(p)
    if kind == "bag":
        return BagSource(p, lidar_topic, camera_topic)
    if kind == "pcap":
        return PcapSource(p, meta, backend)
    raise InputError(f"expected a session folder, a ROS bag or an Ouster pcap, not a {kind} file", p)


def _open_live(lidar, camera, meta, live_settings, camera_settings) -> LiveSource:
    """A LiveSource of objects or of ids; what it opened here is closed again if the other fails to open."""
    from limrsf.drivers.camera_source import open_camera
    from limrsf.drivers.ouster_live import LiveSettings, OusterLive
    from limrsf.drivers.ouster_meta import OusterMeta, load_meta

    if isinstance(lidar, str):
        if meta is not None and not isinstance(meta, OusterMeta):
            meta = load_meta(meta)
        lidar = OusterLive(lidar, live_settings or LiveSettings(), meta=meta)
    try:
        if isinstance(camera, str):
            camera = open_camera(camera, camera_settings)
    except BaseException:
        lidar.close()
        raise
    return LiveSource(lidar, camera)

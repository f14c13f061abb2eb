"""The session recorder: both live sensors into a session folder, with a live status line.

`SessionWriter` is the folder being written, fed by the threads that receive: the LiDAR's packets go to
`lidar.pcap` as they arrive (host receive stamps, before frame assembly), camera frames to PNGs through a small
pool of writer threads; when the disk cannot keep up, frames are dropped and counted rather than stalling the
camera. `record_session` (`limrsf record`) drives one with the sensors alone, assembling frames on the way so that
dropped packets and incomplete frames are counted; `limrsf live` drives one from its LiveSource
(`LiveSource.record`) while it maps. Ctrl-C (or SIGTERM, under `stop_on_signals`), the duration, or a sensor that
goes silent all end the recording the same way: every thread stops, everything received is flushed, `frames.csv`
and `session.yaml` are written last, and the folder is a valid session.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from limrsf.drivers.ouster_live import OusterLive
from limrsf.drivers.ouster_meta import write_meta
from limrsf.drivers.ouster_packets import AssemblyStats, decode_packets, packet_layout
from limrsf.drivers.pcap_io import PcapWriter
from limrsf.config import Config
from limrsf.errors import LimrsfError, OutputError
from limrsf.fileio import make_dir
from limrsf.frames import CameraFrame
from limrsf.session import image_name, write_frames_csv, write_image, write_session_yaml

LIDAR_WRITE_BATCH = 64  # packets per pcap write (one 1024-column frame)
STATUS_INTERVAL_S = 0.5


class StopRequested(KeyboardInterrupt):
    """A stop signal, with the reason the session records."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class StopFlag:
    """Set by a stop signal (`stop_on_signals(flag)`) instead of raising: for loops that must not be interrupted
    half-way through a step, and look at the flag between steps."""

    def __init__(self) -> None:
        self.reason: str | None = None

    def set(self, reason: str) -> None:
        self.reason = self.reason or reason

    def is_set(self) -> bool:
        return self.reason is not None


@contextlib.contextmanager
def stop_on_signals(flag: StopFlag | None = None) -> Iterator[None]:
    """SIGINT (Ctrl-C) and SIGTERM end a recording cleanly while this is active (main thread only): they raise
    StopRequested, or only set `flag` when one is given.

    Set explicitly: a process started as a shell's background job inherits SIGINT ignored, and Python then
    installs no Ctrl-C handler of its own; and SIGTERM (`kill`, systemd, a container stop) would otherwise end the
    process without writing the session.
    """
    reasons = {signal.SIGINT: "interrupted (Ctrl-C)", signal.SIGTERM: "terminated (SIGTERM)"}

    def handler(signum: int, _frame) -> None:
        if flag is None:
            raise StopRequested(reasons[signum])
        flag.set(reasons[signum])

    old = {s: signal.signal(s, handler) for s in reasons}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@dataclass
class RecordStatus:
    """A snapshot for the status line."""

    elapsed_s: float = 0.0
    lidar_packets: int = 0
    lidar_frames: int = 0
    lidar_dropped: int = 0  # packets missing inside frames (wherever they were lost)
    camera_frames: int = 0
    camera_dropped: int = 0  # frames the writers could not keep up with
    disk_bytes: int = 0
    disk_free_bytes: int = 0

    def line(self) -> str:
        e = max(self.elapsed_s, 1e-9)
        return (f"{self.elapsed_s:6.1f} s  lidar {self.lidar_frames} frames ({self.lidar_frames / e:4.1f} Hz, "
                f"{self.lidar_dropped} dropped pkts)  camera {self.camera_frames} frames ({self.camera_frames / e:4.1f} Hz, "
                f"{self.camera_dropped} dropped)  disk {self.disk_bytes / 1e6:7.1f} MB ({self.disk_free_bytes / 1e9:.1f} GB free)")


@dataclass
class RecordResult:
    out: Path
    status: RecordStatus
    stop_reason: str
    lidar_stats: AssemblyStats = field(default_factory=AssemblyStats)

    def summary_lines(self) -> list[str]:
        st = self.status
        return [f"session {self.out}: {st.lidar_frames} LiDAR frames, {st.camera_frames} camera frames "
                f"({st.camera_dropped} dropped), {st.elapsed_s:.1f} s; stopped: {self.stop_reason}"]


def _lower_priority(nice: int) -> None:
    """Lower the calling thread's CPU priority by `nice` (Linux schedules threads apart; elsewhere not done, since
    it would lower the whole process)."""
    if nice > 0 and sys.platform.startswith("linux"):
        tid = threading.get_native_id()
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + nice)


class _Camera:
    """The camera side: frames to PNGs through a bounded pool of writers (`offer`, from the camera's thread), their
    CPU priority lowered by `nice`."""

    def __init__(self, folder: Path, writers: int, queue: int, nice: int = 0) -> None:
        self.folder = folder
        self.pool = ThreadPoolExecutor(max_workers=writers, thread_name_prefix="png", initializer=_lower_priority,
                                       initargs=(nice,))
        self.slots = threading.BoundedSemaphore(queue)
        self.records: list[dict[str, Any]] = []
        self.lock = threading.Lock()
        self.closed = False
        self.submitted = 0  # the next image's index
        self.written = 0
        self.bytes = 0
        self.dropped = 0

    def _write(self, index: int, frame: CameraFrame) -> None:
        try:
            path = self.folder / image_name(index)
            write_image(path, frame.image)
            size = path.stat().st_size
            with self.lock:
                self.bytes += size
                self.records.append({"index": index, "device_stamp_ns": frame.device_stamp_ns,
                                     "host_stamp_ns": frame.host_stamp_ns, "exposure_us": frame.exposure_us,
                                     "gain_db": frame.gain_db})
                self.written += 1
        finally:
            self.slots.release()

    def offer(self, frame: CameraFrame) -> None:
        """Queue `frame` for writing as the next image, or drop and count it when every writer slot is taken;
        never waits. Ignored once `finish` has begun."""
        if not self.slots.acquire(blocking=False):
            self.dropped += 1
            return
        with self.lock:
            if self.closed:
                self.slots.release()
                return
            self.pool.submit(self._write, self.submitted, frame)
            self.submitted += 1

    def finish(self) -> None:
        with self.lock:
            self.closed = True
        self.pool.shutdown(wait=True)
        write_frames_csv(self.folder / "frames.csv", sorted(self.records, key=lambda r: r["index"]))


PCAP_RECORD_OVERHEAD = 16 + 42  # pcap record header + Ethernet/IPv4/UDP headers, bytes


class SessionWriter:
    """One session folder written while the sensors stream, from the threads that receive them.

    `packet(host_ns, payload)` takes each LiDAR packet as it is received (before frame assembly: a frame the
    consumer drops is still recorded) into `lidar.pcap`, in writes of LIDAR_WRITE_BATCH packets; `image(frame)`
    each camera frame, as a PNG through `_Camera`'s bounded pool of writers (`image_nice`: their CPU priority
    lowered, for a caller whose own work comes first: frames are then dropped and counted, as when the disk is
    slow, rather than taking the CPU from it). `end_lidar()` writes the last packets and closes the pcap (complete
    and valid from then on; later packets are not taken); `finish(reason)` ends the camera's side too and writes
    frames.csv, session.yaml (with `stop_reason`) last, and provenance.toml (`cfg`, `inputs`, `stage`). Both are
    idempotent and safe from any thread. Refuses a folder that already holds a session.
    """

    def __init__(self, out: str | Path, lidar: OusterLive, camera: Any | None, created_by: str, stage: str,
                 cfg: Config | None = None, inputs: Iterable[str | Path | None] = (), image_writers: int = 2,
                 image_queue: int = 16, image_nice: int = 0) -> None:
        out = Path(out)
        if (out / "session.yaml").exists():
            raise OutputError("already holds a session; choose another folder", out)
        make_dir(out / "camera")
        write_meta(out / "lidar.json", lidar.meta)
        self.out, self.lidar, self.camera = out, lidar, camera
        self.created_by, self.stage, self.cfg, self.inputs = created_by, stage, cfg, tuple(inputs)
        self.cam = _Camera(out / "camera", image_writers, image_queue, image_nice) if camera is not None else None
        self.packets = 0
        self.frames = 0  # frames in lidar.pcap, as assemble_frames (and so any reader of it) splits them
        self._frame_id: int | None = None
        self._batch: list[bytes] = []
        self._stamps: list[int] = []
        self._lock = threading.Lock()
        self._stack = contextlib.ExitStack()
        self._pcap: PcapWriter | None = self._stack.enter_context(PcapWriter(out / "lidar.pcap"))
        self.started = time.monotonic()
        self.ended: float | None = None
        self._finishing = False
        self.status_at_finish: RecordStatus | None = None

    # ---- fed from the receiving threads ----------------------------------------------------------------------
    def packet(self, host_ns: int, payload: bytes) -> None:
        """One LiDAR packet as received (host stamp ns, UDP payload)."""
        with self._lock:
            if self._pcap is None:
                return
            self._batch.append(payload)
            self._stamps.append(host_ns)
            self.packets += 1
            if len(self._batch) >= LIDAR_WRITE_BATCH:
                self._flush()

    def image(self, frame: CameraFrame) -> None:
        """One camera frame as received: written, or dropped and counted when the writers are behind."""
        if self.cam is not None:
            self.cam.offer(frame)

    def _flush(self) -> None:
        if not self._batch:
            return
        batch, stamps, self._batch, self._stamps = self._batch, self._stamps, [], []
        size = len(batch[0])
        if all(len(p) == size for p in batch):  # as always from one sensor: one copy, for the file and the count
            batch = np.frombuffer(b"".join(batch), np.uint8).reshape(len(batch), size)
        self._pcap.write(batch, stamps, dst_port=self.lidar.settings.lidar_port)
        self._count_frames(batch)

    def _count_frames(self, batch: np.ndarray | list[bytes]) -> None:
        """Frames started in `batch`: a new frame where the frame id moves forward, a packet behind the current
        frame is a late one (the rule of `assemble_frames`); packets it cannot decode are left to it to report."""
        try:
            lay = packet_layout(self.lidar.meta)
            if not isinstance(batch, np.ndarray):
                good = [p for p in batch if len(p) == lay.size]
                batch = np.frombuffer(b"".join(good), np.uint8).reshape(len(good), lay.size)
            if len(batch) == 0 or batch.shape[1] != lay.size:
                return
            fid = decode_packets(batch, self.lidar.meta, fields=(), check_ids=False)["frame_id"].astype(np.int64)
        except LimrsfError:
            return
        wrap = 1 << lay.frame_id_bits
        for f in fid[np.r_[0, np.flatnonzero(np.diff(fid)) + 1]].tolist():  # the first packet of each run
            if self._frame_id is None or 0 < (f - self._frame_id) % wrap < wrap // 2:
                self.frames += 1
                self._frame_id = f

    # ---- the end -----------------------------------------------------------------------------------------------
    def end_lidar(self) -> None:
        """The LiDAR stream ended: its last packets written and lidar.pcap closed, kept whatever happened."""
        with self._lock:
            if self._pcap is None:
                return
            try:
                self._flush()
            finally:
                self._pcap = None
                self._stack.__exit__(None, None, None)  # what was written is kept, even after a failed write

    def finish(self, reason: str) -> RecordStatus:
        """End the recording (`end_lidar`, the image writers drained) and write frames.csv, session.yaml saying
        `reason`, and provenance.toml; the final status. Once only: later calls return the same status."""
        with self._lock:
            if self._finishing:
                return self.status_at_finish or self.status()
            self._finishing = True  # a second caller does not write the session again
        self.end_lidar()
        if self.cam is not None:
            self.cam.finish()
        self.ended = time.monotonic()
        status = self.status_at_finish = self.status()
        lidar, stats = self.lidar, self.lidar.stats.assembly
        camera = self.camera
        write_session_yaml(self.out, {
            "created_by": self.created_by,
            "stop_reason": reason,
            "lidar": {"pcap": "lidar.pcap", "meta": "lidar.json", "frames": self.frames, "host": lidar.hostname,
                      "lidar_mode": lidar.meta.lidar_mode, "udp_profile": lidar.meta.udp_profile_lidar,
                      "sensor": lidar.meta.prod_line, "packets": self.packets,
                      "dropped_packets": stats.dropped_packets, "socket_dropped": lidar.stats.socket_dropped,
                      "buffer_dropped": lidar.stats.buffer_dropped,
                      "socket_buffer_bytes": lidar.stats.socket_buffer_bytes,
                      "incomplete_frames": stats.frames - stats.complete_frames},
            "camera": {"folder": "camera", "frames": status.camera_frames, "dropped": status.camera_dropped,
                       **({"info": _plain(camera.info.as_dict()), "stats": camera.stats.as_dict()}
                          if camera is not None else {})},
            "duration_s": round(status.elapsed_s, 3),
        })
        _write_provenance(self.out, self.cfg, self.inputs, lidar, camera, self.stage)
        return status

    def status(self) -> RecordStatus:
        """What was recorded so far (the LiDAR's dropped packets as its assembler counts them)."""
        from limrsf.drivers.ouster_packets import packet_size

        cam = self.cam
        used = self.packets * (packet_size(self.lidar.meta) + PCAP_RECORD_OVERHEAD) + (cam.bytes if cam else 0)
        return RecordStatus(
            elapsed_s=(self.ended or time.monotonic()) - self.started, lidar_packets=self.packets,
            lidar_frames=self.frames,
            lidar_dropped=self.lidar.stats.assembly.dropped_packets,  # socket and queue losses show up here too
            camera_frames=cam.written if cam else 0, camera_dropped=cam.dropped if cam else 0,
            disk_bytes=used, disk_free_bytes=shutil.disk_usage(self.out).free,
        )


def record_session(
    out: str | Path,
    lidar: OusterLive,
    camera: Any | None,
    duration_s: float | None = None,
    on_status: Callable[[RecordStatus], None] | None = None,
    stop_event: threading.Event | None = None,
    camera_timeout_s: float = 3.0,
    image_writers: int = 2,
    image_queue: int = 16,
    cfg: Config | None = None,
    inputs: tuple[str | Path | None, ...] = (),
) -> RecordResult:
    """Record until `duration_s`, `stop_event`, Ctrl-C, or a sensor goes silent; return what was recorded.

    `camera` is a started-or-not CameraSource (see `drivers.camera_source`), or None for a LiDAR-only session.
    `cfg` and `inputs` (a metadata file given) go into the session's provenance.toml with the sensors' settings.
    """
    writer = SessionWriter(out, lidar, camera, "limrsf record", "record", cfg, inputs, image_writers, image_queue)
    stop = stop_event or threading.Event()
    errors: dict[str, BaseException] = {}

    def lidar_loop() -> None:
        try:  # frames assembled only to count dropped packets and incomplete frames
            for _ in lidar.frames(batch=LIDAR_WRITE_BATCH):
                if stop.is_set():
                    break
        except BaseException as exc:  # noqa: BLE001 - reported by the main loop
            errors["lidar"] = exc
        finally:
            writer.end_lidar()
            stop.set()

    def camera_loop() -> None:
        try:
            for frame in camera.frames(camera_timeout_s):
                if stop.is_set():
                    break
                writer.image(frame)
        except BaseException as exc:  # noqa: BLE001 - reported by the main loop
            errors["camera"] = exc
        finally:
            stop.set()

    reason = "stopped"
    lidar.on_packet = writer.packet
    threads = [threading.Thread(target=lidar_loop, name="lidar", daemon=True)]
    if camera is not None:
        camera.start()
        threads.append(threading.Thread(target=camera_loop, name="camera", daemon=True))
    for th in threads:
        th.start()
    try:
        while not stop.is_set():
            stop.wait(STATUS_INTERVAL_S)
            status = writer.status()
            if on_status:
                on_status(status)
            if duration_s is not None and status.elapsed_s >= duration_s:
                reason = f"duration {duration_s:g} s reached"
                break
    except KeyboardInterrupt as exc:
        reason = getattr(exc, "reason", "interrupted (Ctrl-C)")
    finally:
        stop.set()
        lidar.stop()
        if camera is not None:
            camera.stop()
        for th in threads:
            th.join(timeout=10.0)
        lidar.on_packet = None
    if lidar.gone:
        reason = f"LiDAR went silent: {lidar.gone_message}"
    elif "lidar" in errors:
        reason = f"LiDAR failed: {errors['lidar']}"
    elif "camera" in errors:
        reason = f"camera stopped: {errors['camera']}"
    status = writer.finish(reason)
    return RecordResult(writer.out, status, reason, lidar.stats.assembly)


def _write_provenance(out: Path, cfg: Config | None, inputs, lidar: OusterLive, camera: Any | None,
                      stage: str) -> None:
    from dataclasses import asdict

    from limrsf.provenance import write_provenance

    params = {"lidar_host": lidar.hostname,
              **{k if k.startswith("lidar_") else f"lidar_{k}": v for k, v in asdict(lidar.settings).items()}}
    settings = getattr(camera, "settings", None)
    if settings is not None:
        params.update({f"camera_{k}": v for k, v in asdict(settings).items()})
    write_provenance(out, cfg, inputs, stage=stage, parameters=params)


def device_settings(cfg: Config, timestamp_mode: str | None = None, exposure_us: float | None = None,
                    gain_db: float | None = None, frame_rate_hz: float | None = None, ptp: bool = False):
    """(LiveSettings, CameraSettings) for the rig as `cfg` sets it up (lidar section; record section: timeouts,
    pixel format, trigger); None leaves the device's own value. `record` and `limrsf live` open the rig so."""
    from limrsf.drivers.camera_source import CameraSettings
    from limrsf.drivers.ouster_live import LiveSettings

    live = LiveSettings(lidar_mode=f"{cfg.lidar.columns}x{cfg.lidar.rate_hz}", udp_profile=cfg.lidar.udp_profile,
                        timestamp_mode=timestamp_mode, lidar_port=cfg.lidar.udp_port, imu_port=cfg.lidar.udp_port + 1,
                        timeout_s=cfg.record.lidar_timeout_s)
    cam = CameraSettings(pixel_format=cfg.record.pixel_format, exposure_us=exposure_us, gain_db=gain_db,
                         frame_rate_hz=frame_rate_hz, trigger=cfg.record.trigger, ptp=ptp)
    return live, cam


def record(out: str | Path, lidar_host: str, camera_id: str, cfg: Config, duration_s: float | None = None,
           lidar_meta: str | Path | None = None, timestamp_mode: str | None = None, exposure_us: float | None = None,
           gain_db: float | None = None, frame_rate_hz: float | None = None, ptp: bool = False,
           on_status: Callable[[RecordStatus], None] | None = None) -> RecordResult:
    """`limrsf record`: open the OS0-32 at `lidar_host` and the camera `camera_id` with the settings of `cfg`
    (lidar mode, UDP profile and port; record timeouts, pixel format, trigger) and record into `out` until
    Ctrl-C, SIGTERM, `duration_s` or a sensor going silent. None leaves the device's own value."""
    from limrsf.drivers.camera_source import open_camera
    from limrsf.drivers.ouster_meta import load_meta

    live, cam = device_settings(cfg, timestamp_mode, exposure_us, gain_db, frame_rate_hz, ptp)
    meta = load_meta(lidar_meta) if lidar_meta else None
    with open_camera(camera_id, cam) as camera, OusterLive(lidar_host, live, meta=meta) as lidar, stop_on_signals():
        return record_session(out, lidar, camera, duration_s=duration_s, on_status=on_status,
                              camera_timeout_s=cfg.record.camera_timeout_s, cfg=cfg, inputs=(lidar_meta,))


def _plain(v: Any) -> Any:
    """YAML-safe copy of a camera's info: tuples as lists, numpy scalars as numbers, anything else as text."""
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    if hasattr(v, "item"):
        return v.item()
    return str(v)

"""The session recorder: both live sensors into a session folder, with a live status line.

The LiDAR's packets are written to `lidar.pcap` as they arrive (host receive stamps), and assembled on the way so
that frames, dropped packets and incomplete frames are counted. Camera frames are written as PNGs by a small pool
of writer threads; when the disk cannot keep up, frames are dropped and counted rather than stalling the camera.
Ctrl-C (or SIGTERM, under `stop_on_signals`), the duration, or a sensor that goes silent all end the recording
the same way: every thread stops, everything received is flushed, `frames.csv` and `session.yaml` are written
last, and the folder is a valid session.
"""

from __future__ import annotations

import contextlib
import shutil
import signal
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from limrsf.drivers.ouster_live import OusterLive
from limrsf.drivers.ouster_meta import write_meta
from limrsf.drivers.ouster_packets import AssemblyStats, assemble_frames
from limrsf.drivers.pcap_io import PcapWriter
from limrsf.config import Config
from limrsf.errors import OutputError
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


class _Camera:
    """The camera side: frames to PNGs through a bounded pool of writers."""

    def __init__(self, source: Any, folder: Path, writers: int, queue: int) -> None:
        self.source, self.folder = source, folder
        self.pool = ThreadPoolExecutor(max_workers=writers, thread_name_prefix="png")
        self.slots = threading.BoundedSemaphore(queue)
        self.records: list[dict[str, Any]] = []
        self.lock = threading.Lock()
        self.written = 0
        self.bytes = 0
        self.dropped = 0
        self.error: BaseException | None = None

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

    def run(self, stop: threading.Event, timeout_s: float) -> None:
        index = 0
        try:
            for frame in self.source.frames(timeout_s):
                if stop.is_set():
                    break
                if not self.slots.acquire(blocking=False):
                    self.dropped += 1
                    continue
                self.pool.submit(self._write, index, frame)
                index += 1
        except BaseException as exc:  # noqa: BLE001 - reported by the recorder's main loop
            self.error = exc
        finally:
            stop.set()

    def finish(self) -> None:
        self.pool.shutdown(wait=True)
        write_frames_csv(self.folder / "frames.csv", sorted(self.records, key=lambda r: r["index"]))


PCAP_RECORD_OVERHEAD = 16 + 42  # pcap record header + Ethernet/IPv4/UDP headers, bytes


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
    out = Path(out)
    if (out / "session.yaml").exists():
        raise OutputError("already holds a session; choose another folder", out)
    make_dir(out / "camera")
    write_meta(out / "lidar.json", lidar.meta)
    stop = stop_event or threading.Event()
    stats = AssemblyStats()
    counts = {"packets": 0, "frames": 0}
    lidar_error: list[BaseException] = []
    t0 = time.monotonic()

    def lidar_loop(writer: PcapWriter) -> None:
        batch: list[bytes] = []
        stamps: list[int] = []

        def tee():
            for host_ns, payload in lidar.packets():
                batch.append(payload)
                stamps.append(host_ns)
                counts["packets"] += 1
                if len(batch) >= LIDAR_WRITE_BATCH:
                    writer.write(batch, stamps, dst_port=lidar.settings.lidar_port)
                    batch.clear()
                    stamps.clear()
                yield payload
                if stop.is_set():
                    return

        try:
            for _ in assemble_frames(tee(), lidar.meta, stats, batch=LIDAR_WRITE_BATCH):
                counts["frames"] += 1
        except BaseException as exc:  # noqa: BLE001 - reported by the main loop
            lidar_error.append(exc)
        finally:
            if batch:
                writer.write(batch, stamps, dst_port=lidar.settings.lidar_port)
            stop.set()

    cam = _Camera(camera, out / "camera", image_writers, image_queue) if camera is not None else None
    status = RecordStatus()
    reason = "stopped"
    with PcapWriter(out / "lidar.pcap") as writer:
        threads = [threading.Thread(target=lidar_loop, args=(writer,), name="lidar", daemon=True)]
        if cam is not None:
            camera.start()
            threads.append(threading.Thread(target=cam.run, args=(stop, camera_timeout_s), name="camera", daemon=True))
        for th in threads:
            th.start()
        try:
            while not stop.is_set():
                stop.wait(STATUS_INTERVAL_S)
                status = _snapshot(t0, counts, stats, lidar, cam, out)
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
    if cam is not None:
        cam.finish()
    if lidar.gone:
        reason = f"LiDAR went silent: {lidar.gone_message}"
    elif lidar_error:
        reason = f"LiDAR failed: {lidar_error[0]}"
    elif cam is not None and cam.error is not None:
        reason = f"camera stopped: {cam.error}"
    status = _snapshot(t0, counts, stats, lidar, cam, out)
    write_session_yaml(out, {
        "created_by": "limrsf record",
        "stop_reason": reason,
        "lidar": {"pcap": "lidar.pcap", "meta": "lidar.json", "frames": counts["frames"], "host": lidar.hostname,
                  "lidar_mode": lidar.meta.lidar_mode, "udp_profile": lidar.meta.udp_profile_lidar,
                  "sensor": lidar.meta.prod_line, "packets": counts["packets"],
                  "dropped_packets": stats.dropped_packets, "socket_dropped": lidar.stats.socket_dropped,
                  "buffer_dropped": lidar.stats.buffer_dropped, "socket_buffer_bytes": lidar.stats.socket_buffer_bytes,
                  "incomplete_frames": stats.frames - stats.complete_frames},
        "camera": {"folder": "camera", "frames": status.camera_frames, "dropped": status.camera_dropped,
                   **({"info": _plain(camera.info.as_dict()), "stats": camera.stats.as_dict()} if camera is not None else {})},
        "duration_s": round(status.elapsed_s, 3),
    })
    _write_provenance(out, cfg, inputs, lidar, camera)
    return RecordResult(out, status, reason, stats)


def _write_provenance(out: Path, cfg: Config | None, inputs, lidar: OusterLive, camera: Any | None) -> None:
    from dataclasses import asdict

    from limrsf.provenance import write_provenance

    params = {"lidar_host": lidar.hostname,
              **{k if k.startswith("lidar_") else f"lidar_{k}": v for k, v in asdict(lidar.settings).items()}}
    settings = getattr(camera, "settings", None)
    if settings is not None:
        params.update({f"camera_{k}": v for k, v in asdict(settings).items()})
    write_provenance(out, cfg, inputs, stage="record", parameters=params)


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


def _snapshot(t0, counts, stats: AssemblyStats, lidar: OusterLive, cam: _Camera | None, out: Path) -> RecordStatus:
    from limrsf.drivers.ouster_packets import packet_size

    used = counts["packets"] * (packet_size(lidar.meta) + PCAP_RECORD_OVERHEAD) + (cam.bytes if cam else 0)
    free = shutil.disk_usage(out).free
    return RecordStatus(
        elapsed_s=time.monotonic() - t0, lidar_packets=counts["packets"], lidar_frames=counts["frames"],
        lidar_dropped=stats.dropped_packets,  # socket and queue losses show up here too: not added twice
        camera_frames=cam.written if cam else 0, camera_dropped=cam.dropped if cam else 0,
        disk_bytes=used, disk_free_bytes=free,
    )

"""Capture from a live Ouster sensor by hostname through ouster-sdk's packet source, into limrsf frames.

With `configure=True` the sensor is configured over its HTTP API first (lidar mode, UDP profile, timestamp mode
such as TIME_FROM_PTP_1588, UDP destination = this host) and its metadata fetched. With metadata given and
`configure=False`, no HTTP call is made: the source only listens on the UDP port, which is how the tests run it
against a pcap replayed to 127.0.0.1. Frames are assembled by limrsf's own decoder, which counts dropped packets
and incomplete frames; the SDK's own socket-level drop count is reported beside them.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

from limrsf.drivers.ouster_meta import OusterMeta, meta_to_json, parse_meta
from limrsf.drivers.ouster_packets import AssemblyStats, assemble_frames
from limrsf.errors import LimrsfError
from limrsf.frames import LidarFrame

TIMESTAMP_MODES = ("TIME_FROM_INTERNAL_OSC", "TIME_FROM_SYNC_PULSE_IN", "TIME_FROM_PTP_1588")


@dataclass(frozen=True)
class LiveSettings:
    """What to ask of the sensor. None leaves the sensor's current setting."""

    lidar_mode: str | None = "1024x10"
    udp_profile: str | None = "RNG19_RFL8_SIG16_NIR16"
    timestamp_mode: str | None = None  # e.g. TIME_FROM_PTP_1588 with a PTP grandmaster on the network
    lidar_port: int = 7502
    imu_port: int = 7503
    timeout_s: float = 2.0  # no packet for this long: the sensor is gone


@dataclass
class LiveStats:
    assembly: AssemblyStats = field(default_factory=AssemblyStats)
    socket_dropped: int = 0  # packets the SDK's receive buffer dropped


def sensor_config(settings: LiveSettings):
    """The ouster-sdk SensorConfig that `configure` sends (SDK objects, so it can be checked without a sensor)."""
    from ouster.sdk import core

    cfg = core.SensorConfig()
    if settings.lidar_mode:
        cfg.lidar_mode = core.LidarMode(settings.lidar_mode)
    if settings.udp_profile:
        cfg.udp_profile_lidar = getattr(core.UDPProfileLidar, settings.udp_profile)
    if settings.timestamp_mode:
        if settings.timestamp_mode not in TIMESTAMP_MODES:
            raise LimrsfError(f"unknown timestamp mode {settings.timestamp_mode!r} (one of {', '.join(TIMESTAMP_MODES)})")
        cfg.timestamp_mode = getattr(core.TimestampMode, settings.timestamp_mode)
    cfg.udp_port_lidar = settings.lidar_port
    cfg.udp_port_imu = settings.imu_port
    return cfg


class OusterLive:
    """A live sensor: `with OusterLive(host, meta=...) as s: for f in s.frames(): ...`."""

    def __init__(self, hostname: str, settings: LiveSettings = LiveSettings(), meta: OusterMeta | None = None,
                 configure: bool | None = None) -> None:
        from ouster.sdk import core, sensor

        core.init_logger("warning")
        self.hostname = hostname
        self.settings = settings
        self.stats = LiveStats()
        self._closed = False
        self.gone = False  # set when no packet came for settings.timeout_s
        configure = meta is None if configure is None else configure
        try:
            if configure:
                sensor.set_config(hostname, sensor_config(settings), persist=False, udp_dest_auto=True)
            if meta is not None:
                si = core.SensorInfo(meta_to_json(meta))
                si.config.udp_port_lidar = settings.lidar_port
                si.config.udp_port_imu = settings.imu_port
                self._src = sensor.SensorPacketSource(hostname, sensor_info=[si], do_not_reinitialize=True,
                                                      no_auto_udp_dest=True, timeout=settings.timeout_s)
            else:
                self._src = sensor.SensorPacketSource(hostname, lidar_port=settings.lidar_port,
                                                      imu_port=settings.imu_port, timeout=settings.timeout_s)
            self.meta = parse_meta(self._src.sensor_info[0].to_json_string(), f"sensor {hostname}")
        except (RuntimeError, ValueError) as exc:
            raise LimrsfError(f"cannot open Ouster sensor: {str(exc).splitlines()[0]}", hostname) from None

    def __enter__(self) -> OusterLive:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def stop(self) -> None:
        """Make `packets()` / `frames()` end at their next poll (safe from another thread)."""
        self._closed = True

    def close(self) -> None:
        self._closed = True
        self._src.close()

    def packets(self, poll_s: float = 0.1) -> Iterator[tuple[int, bytes]]:
        """(host stamp ns, lidar packet bytes) as they arrive; ends, with `gone` set, after `timeout_s` without one.

        Polls with `get_packet`, which releases the GIL while it waits (the SDK's iterator does not, and would
        stall every other thread of a recorder).
        """
        import time

        from ouster.sdk import core
        from ouster.sdk._bindings.client import ClientEventType  # not re-exported by ouster.sdk in 1.0.1

        last = time.monotonic()
        while not self._closed:
            ev = self._src.get_packet(timeout=poll_s)
            self.stats.socket_dropped = int(self._src.dropped_packets)
            if ev.type == ClientEventType.Packet:
                pkt = ev.packet()
                if isinstance(pkt, core.LidarPacket):
                    last = time.monotonic()
                    yield int(pkt.host_timestamp), bytes(pkt.buf)
            elif ev.type == ClientEventType.PollTimeout:
                if time.monotonic() - last > self.settings.timeout_s:
                    self.gone = True
                    return
            elif ev.type == ClientEventType.Exit:
                return
            else:
                raise LimrsfError("the sensor connection failed", self.hostname)

    def frames(self, batch: int = 16) -> Iterator[LidarFrame]:
        """LidarFrames as they complete (counts in `stats.assembly`); LimrsfError once the sensor goes silent.

        The frame in progress when the stream stops is still yielded first.
        """
        yield from assemble_frames((p for _, p in self.packets()), self.meta, self.stats.assembly, batch=batch)
        if self.gone:
            raise LimrsfError(self.gone_message, self.hostname)

    @property
    def gone_message(self) -> str:
        return f"no packets for {self.settings.timeout_s:g} s: sensor gone or UDP destination not this host"

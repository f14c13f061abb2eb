"""Capture from a live Ouster sensor by hostname through ouster-sdk's packet source, into limrsf frames.

With `configure=True` the sensor is configured over its HTTP API first (lidar mode, UDP profile, timestamp mode
such as TIME_FROM_PTP_1588, UDP destination = this host) and its metadata fetched. With metadata given and
`configure=False`, no HTTP call is made: the source only listens on the UDP port, which is how the tests run it
against a pcap replayed to 127.0.0.1. Frames are assembled by limrsf's own decoder, which counts dropped packets
and incomplete frames.

A sensor does not slow down for a busy host, so receiving is kept apart from everything else: the SDK's own
C++ receive thread (`buffer_time_sec`) moves datagrams from the socket into a queue bounded by age
(`LiveSettings.buffer_s`) without the GIL, and the consumer decodes from that queue. The kernel's receive buffer
is asked to be `socket_buffer_bytes` (the SDK alone asks for 1 MiB); Linux caps it at net.core.rmem_max, and
a smaller grant is warned about once. Packets lost in the kernel buffer or aged out of the SDK queue are
counted apart (`LiveStats`), beside the decoder's count of packets missing inside frames.
"""

from __future__ import annotations

import logging
import os
import socket
import struct
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from limrsf.drivers.ouster_meta import OusterMeta, meta_to_json, parse_meta
from limrsf.drivers.ouster_packets import AssemblyStats, assemble_frames
from limrsf.errors import DeviceError, LimrsfError
from limrsf.frames import LidarFrame

TIMESTAMP_MODES = ("TIME_FROM_INTERNAL_OSC", "TIME_FROM_SYNC_PULSE_IN", "TIME_FROM_PTP_1588")
SO_MEMINFO = 55  # Linux <asm-generic/socket.h>; not exported by Python's socket module
SK_MEMINFO_DROPS = 8  # index of the socket's drop counter in SO_MEMINFO's u32 array
_log = logging.getLogger(__name__)
_warned: set[str] = set()


@dataclass(frozen=True)
class LiveSettings:
    """What to ask of the sensor. None leaves the sensor's current setting."""

    lidar_mode: str | None = "1024x10"
    udp_profile: str | None = "RNG19_RFL8_SIG16_NIR16"
    timestamp_mode: str | None = None  # e.g. TIME_FROM_PTP_1588 with a PTP grandmaster on the network
    lidar_port: int = 7502
    imu_port: int = 7503
    timeout_s: float = 2.0  # no packet for this long: the sensor is gone
    # Held in the SDK's receive thread while the consumer is busy; older packets are dropped and counted. 0: no
    # receive thread, the socket is read only when the consumer polls (the SDK's default).
    buffer_s: float = 5.0
    # SO_RCVBUF asked for the lidar socket. Linux doubles it for bookkeeping and caps it at net.core.rmem_max;
    # a 6,400-byte OS0-32 packet takes 8,448 bytes of it on loopback, so 8 MiB (16 MiB booked) holds about
    # 1.5 s of 1024x20 (1,280 packets/s) while the receive thread waits for a core.
    socket_buffer_bytes: int = 8 * 2**20


@dataclass
class LiveStats:
    assembly: AssemblyStats = field(default_factory=AssemblyStats)
    socket_dropped: int = 0  # datagrams the kernel dropped on the lidar socket (its receive buffer was full)
    buffer_dropped: int = 0  # packets aged out of the SDK's receive queue (`buffer_s`) before we read them
    socket_buffer_bytes: int = 0  # SO_RCVBUF as getsockopt reports it (Linux: twice the granted size)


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
            raise DeviceError(f"unknown timestamp mode {settings.timestamp_mode!r} (one of {', '.join(TIMESTAMP_MODES)})")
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
        # Called with (host stamp ns, payload) for each lidar packet as `packets()` receives it, before frame
        # assembly, in the thread that reads them: how a recorder keeps the raw stream (drivers.recorder).
        self.on_packet: Callable[[int, bytes], None] | None = None
        configure = meta is None if configure is None else configure
        try:
            if configure:
                sensor.set_config(hostname, sensor_config(settings), persist=False, udp_dest_auto=True)
            if meta is not None:
                si = core.SensorInfo(meta_to_json(meta))
                si.config.udp_port_lidar = settings.lidar_port
                si.config.udp_port_imu = settings.imu_port
                self._src = sensor.SensorPacketSource(hostname, sensor_info=[si], do_not_reinitialize=True,
                                                      no_auto_udp_dest=True, timeout=settings.timeout_s,
                                                      buffer_time_sec=settings.buffer_s)
            else:
                self._src = sensor.SensorPacketSource(hostname, lidar_port=settings.lidar_port,
                                                      imu_port=settings.imu_port, timeout=settings.timeout_s,
                                                      buffer_time_sec=settings.buffer_s)
            self.meta = parse_meta(self._src.sensor_info[0].to_json_string(), f"sensor {hostname}")
        except (RuntimeError, ValueError) as exc:
            raise DeviceError(f"cannot open Ouster sensor: {str(exc).splitlines()[0]}", hostname) from exc
        try:
            self._sock: socket.socket | None = self._lidar_socket()
        except LimrsfError:
            self._src.close()
            raise
        self.stats.socket_buffer_bytes = grow_receive_buffer(self._sock, settings.socket_buffer_bytes)

    def __enter__(self) -> OusterLive:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def stop(self) -> None:
        """Make `packets()` / `frames()` end at their next poll (safe from another thread)."""
        self._closed = True

    def close(self) -> None:
        self._closed = True
        if self._sock is None:
            return
        self._count_drops()
        self._src.close()
        self._sock.close()
        self._sock = None

    def _lidar_socket(self) -> socket.socket:
        """A duplicate of the SDK's lidar UDP socket (same kernel socket), to size its buffer and read its drops."""
        port = self.meta.udp_port_lidar or self.settings.lidar_port
        for fd in self._src.sockets():
            s = socket.socket(fileno=os.dup(fd))  # family (IPv6 dual-stack or IPv4) is read from the fd
            if s.getsockname()[1] == port:
                return s
            s.close()
        raise DeviceError(f"ouster-sdk opened no socket on the lidar port {port}", self.hostname)

    def _count_drops(self) -> None:
        if self._sock is None:
            return
        self.stats.buffer_dropped = int(self._src.dropped_packets)
        drops = socket_drops(self._sock)
        if drops is not None:
            self.stats.socket_dropped = drops

    def packets(self, poll_s: float = 0.1) -> Iterator[tuple[int, bytes]]:
        """(host stamp ns, lidar packet bytes) as they arrive; ends, with `gone` set, after `timeout_s` without one.

        Polls with `get_packet`, which releases the GIL while it waits (the SDK's iterator does not, and would
        stall every other thread of a recorder). Host stamps are taken by the SDK's receive thread (wall clock,
        ns) when the datagram left the socket, not when we read it from the queue.
        """
        import time

        from ouster.sdk import core
        from ouster.sdk._bindings.client import ClientEventType  # not re-exported by ouster.sdk in 1.0.1

        last = time.monotonic()
        n = 0
        try:
            while not self._closed:
                ev = self._src.get_packet(timeout=poll_s)
                if ev.type == ClientEventType.Packet:
                    pkt = ev.packet()
                    if isinstance(pkt, core.LidarPacket):
                        last = time.monotonic()
                        n += 1
                        if n % 1024 == 0:  # two syscalls and a lock: now and then, not per packet
                            self._count_drops()
                        stamp, payload = int(pkt.host_timestamp), bytes(pkt.buf)
                        if self.on_packet is not None:
                            self.on_packet(stamp, payload)
                        yield stamp, payload
                elif ev.type == ClientEventType.PollTimeout:
                    self._count_drops()
                    if time.monotonic() - last > self.settings.timeout_s:
                        self.gone = True
                        return
                elif ev.type == ClientEventType.Exit:
                    return
                else:
                    raise DeviceError("the sensor connection failed", self.hostname)
        finally:
            self._count_drops()

    def frames(self, batch: int = 16) -> Iterator[LidarFrame]:
        """LidarFrames as they complete (counts in `stats.assembly`); LimrsfError once the sensor goes silent.

        The frame in progress when the stream stops is still yielded first.
        """
        yield from assemble_frames((p for _, p in self.packets()), self.meta, self.stats.assembly, batch=batch)
        if self.gone:
            raise DeviceError(self.gone_message, self.hostname)

    @property
    def gone_message(self) -> str:
        return f"no packets for {self.settings.timeout_s:g} s: sensor gone or UDP destination not this host"


def grow_receive_buffer(sock: socket.socket, want: int) -> int:
    """Ask the kernel for a `want`-byte receive buffer on `sock`; return getsockopt's SO_RCVBUF after the ask.

    Linux caps the ask at net.core.rmem_max and reports (and books) twice what it granted. A grant below the
    ask is logged once per process with the sysctl that would allow it: library code asks, an administrator
    raises the cap.
    """
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, want)
    except OSError:
        pass  # what we have is read back below
    got = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    granted = got // 2 if sys.platform.startswith("linux") else got
    if granted < want:
        try:
            cap = f" (net.core.rmem_max = {int(open('/proc/sys/net/core/rmem_max').read())})"
        except (OSError, ValueError):
            cap = ""
        msg = (f"UDP receive buffer: asked {want / 2**20:g} MiB, got {granted / 2**20:g} MiB{cap}; packets may "
               f"drop on a busy host. As root: sysctl -w net.core.rmem_max={want}")
        if msg not in _warned:
            _warned.add(msg)
            _log.warning(msg)
    return got


def socket_drops(sock: socket.socket) -> int | None:
    """Datagrams the kernel dropped on `sock` since it was opened (Linux SO_MEMINFO), None where unsupported."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        info = sock.getsockopt(socket.SOL_SOCKET, SO_MEMINFO, 4 * (SK_MEMINFO_DROPS + 1))
    except OSError:
        return None
    return struct.unpack(f"{len(info) // 4}I", info)[SK_MEMINFO_DROPS]

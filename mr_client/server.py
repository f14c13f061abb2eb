"""The mesh server: ROS-TCP-Endpoint v0.7.0 on the wire, asyncio, pure Python, no ROS installation.

An unmodified Unity app with ROS-TCP-Connector connects to it as to `ros_tcp_endpoint`: the handshake is the first
frame on every connection; keepalives are ignored; `__subscribe`, `__publish`, `__topic_list`, `__remove_*`,
`__request`/`__response` (consumed with the frame that follows them), `__ping` are handled and anything else is
logged and ignored. The mesh goes out as `limrsf_msgs/ColoredMesh` on the topic and as a TRIANGLE_LIST
`visualization_msgs/Marker` on `<topic>_marker`, encoded once per version for all clients, and the latest version
goes to every new subscriber at once.

Safety: a frame over `max_frame_mib` is refused before it is read (`FrameParser`), malformed JSON, a broken frame,
a frame cut off by EOF or a client silent for `idle_timeout_s` drop that connection only, each client has its own
outbox (`Outbox`: the newest mesh per topic under the "latest" policy) written by its own task, so a client that
reads slowly never blocks the others, and at most `max_clients` connections are served. Subscriptions of a host
that reconnects within `resubscribe_window_s` are restored, for connectors that do not re-send them.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import socket
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from limrsf.config import ServeConfig
from limrsf.errors import ServeError
from limrsf.mr_client import protocol as P
from limrsf.mr_client.framing import FrameError, FrameParser, encode_frame
from limrsf.mr_client.meshfile import ServedMesh
from limrsf.mr_client.messages import (COLORED_MESH, MARKER, ColoredMesh, Header, encode_colored_mesh, encode_marker,
                                       encode_string)
from limrsf.mr_client.outbox import Outbox

log = logging.getLogger("limrsf.mr_client")

READ_CHUNK = 256 * 1024


@dataclass
class ServerStats:
    """Counters of a running server (read them from its event loop's thread, or after it stopped)."""

    connections: int = 0  # accepted, in total
    refused: int = 0  # closed at once: more than max_clients
    published: int = 0  # mesh versions
    frames_queued: int = 0  # mesh frames (ColoredMesh or Marker) handed to clients' outboxes
    replaced: int = 0  # mesh frames a slow client never got because a newer version replaced them
    ended: Counter = field(default_factory=Counter)  # why connections ended: closed, idle, bad frame, ...


class _Latest:
    """One published version: the message and its frames, each encoded once on first use for all clients."""

    def __init__(self, msg: ColoredMesh, version: int, ros2: bool, topics: dict[str, str]) -> None:
        self.msg, self.version, self.ros2, self.topics = msg, version, ros2, topics
        self._frames: dict[str, bytes] = {}

    def size_estimate(self, topic: str) -> int:
        """Bytes of the topic's frame, near enough for an outbox budget, without encoding it."""
        if topic in self._frames:
            return len(self._frames[topic])
        n, f = len(self.msg.positions), len(self.msg.triangles)
        return 64 + (16 * n + 12 * f if self.topics[topic] == COLORED_MESH else 120 + 120 * f)

    def frame(self, topic: str) -> bytes:
        if topic not in self._frames:
            encode = encode_colored_mesh if self.topics[topic] == COLORED_MESH else encode_marker
            self._frames[topic] = encode_frame(topic, encode(self.msg, self.ros2))
        return self._frames[topic]


def bind_error(exc: OSError, host: str, port: int, what: str) -> ServeError:
    """The one-line reason a bind failed, for the user."""
    reasons = {errno.EADDRINUSE: "is in use (another server running? stop it or choose another port)",
               errno.EACCES: "is not ours to bind (ports below 1024 need root)",
               errno.EADDRNOTAVAIL: "is not an address of this machine"}
    reason = reasons.get(exc.errno, f"cannot be bound: {exc.strerror or exc}")
    if isinstance(exc, socket.gaierror):
        reason = f"is not a known host: {exc}"
    return ServeError(f"{what} {host}:{port} {reason}")


def all_interfaces(host: str) -> bool:
    return host in ("", "0.0.0.0", "::", "*")


class MeshServer:
    """The TCP side. Create, `await start(host, port)`, `publish(mesh)` from the loop's thread, `await close()`."""

    def __init__(self, cfg: ServeConfig, protocol: str, topic: str) -> None:
        self.cfg = cfg
        self.protocol = protocol
        self.ros2 = protocol == "ros2"
        self.topics = {topic: COLORED_MESH, f"{topic}_marker": MARKER}
        self.max_frame_bytes = int(cfg.max_frame_mib * 2**20)
        self.latest: _Latest | None = None
        self.latest_text: dict[str, bytes] = {}  # side topic -> its newest std_msgs/String frame (publish_string)
        self.stats = ServerStats()
        self._clients: set[_Client] = set()
        self._remembered: dict[str, tuple[dict[str, str], float]] = {}
        self._server: asyncio.base_events.Server | None = None

    @property
    def clients(self) -> int:
        return len(self._clients)

    async def start(self, host: str, port: int) -> int:
        """Listen on host:port (0: any free port); the bound port. ServeError when it cannot be bound."""
        try:
            self._server = await asyncio.start_server(self._on_client, host or None, port, reuse_address=True)
        except OSError as exc:
            raise bind_error(exc, host, port, "mesh server port") from exc
        return self._server.sockets[0].getsockname()[1]

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
        for c in list(self._clients):
            c.abort("server stopped")
        if self._server is not None:
            await self._server.wait_closed()

    def publish(self, mesh: ServedMesh, frame_id: str, stamp_ns: int | None = None) -> int:
        """Make `mesh` the latest version (stamped `stamp_ns`, default now) and queue it for every subscriber; its
        version number."""
        version = self.stats.published + 1
        header = Header(time.time_ns() if stamp_ns is None else int(stamp_ns), frame_id, version)
        msg = ColoredMesh(header, mesh.positions, mesh.triangles, mesh.rgba)
        self.latest = _Latest(msg, version, self.ros2, self.topics)
        self.stats.published = version
        for client in list(self._clients):
            client.offer_latest()
        return version

    def publish_string(self, topic: str, text: str) -> None:
        """Send `text` as a std_msgs/String on the side topic `topic` to its subscribers (the newest replaces one
        still waiting), and to whoever subscribes later."""
        frame = encode_frame(topic, encode_string(text, self.ros2))
        self.latest_text[topic] = frame
        for client in list(self._clients):
            if topic in client.subs:
                client.outbox.put(frame, len(frame), key=topic)

    def _remember(self, client: _Client) -> None:
        subs = {t: n for t, n in client.subs.items() if t in self.topics}
        if not subs or self.cfg.resubscribe_window_s <= 0:
            return
        # A connector that reconnects at once can be accepted before its old connection's end is seen: the newer
        # connection from that host still waiting for a recall gets the subscriptions now.
        now = time.monotonic()
        for c in self._clients:
            if (c.host == client.host and c.awaiting_recall and not c.subs and c.connected_at >= client.connected_at
                    and now - c.connected_at < self.cfg.resubscribe_window_s):
                c.restore(subs)
                return
        self._remembered[client.host] = (subs, time.monotonic() + self.cfg.resubscribe_window_s)

    def _recall(self, host: str) -> dict[str, str]:
        subs, until = self._remembered.pop(host, ({}, 0.0))
        return subs if time.monotonic() < until else {}

    async def _on_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        peer = writer.get_extra_info("peername") or ("?", 0)
        if len(self._clients) >= self.cfg.max_clients:
            self.stats.refused += 1
            log.warning("refused %s:%s: already %d clients (serve.max_clients)", peer[0], peer[1], len(self._clients))
            writer.transport.abort()
            return
        client = _Client(self, reader, writer, str(peer[0]), int(peer[1]))
        self._clients.add(client)
        self.stats.connections += 1
        log.info("%s: connected (%d clients)", client.name, len(self._clients))
        try:
            reason = await client.run()
        finally:
            self._clients.discard(client)
            self._remember(client)
        self.stats.ended[reason] += 1


class _Client:
    """One connection: reads and dispatches frames; its own task writes its outbox to the socket."""

    def __init__(self, server: MeshServer, reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                 host: str, port: int) -> None:
        self.server, self.reader, self.writer = server, reader, writer
        self.host, self.port = host, port
        self.name = f"{host}:{port}"
        cfg = server.cfg
        self.outbox = Outbox(cfg.queue_policy, int(cfg.max_pending_mib * 2**20))
        self.subs: dict[str, str] = {}  # topic -> message type, as the client subscribed
        self.publishers: dict[str, str] = {}
        self.services: dict[str, str] = {}
        self.mismatched: set[str] = set()  # our topics it asked for with another type: left out of its topic list
        self.sent: dict[str, int] = {}  # topic -> version queued, so a repeated __subscribe sends nothing twice
        self._pending_service: tuple[str, Any] | None = None
        self._abort_reason: str | None = None
        self.connected_at = time.monotonic()
        self.awaiting_recall = False  # connected with nothing to recall yet: an older connection may still be ending

    def send(self, frame: bytes) -> None:
        self.outbox.put(frame, len(frame))

    def error(self, text: str) -> None:
        log.info("%s: %s", self.name, text)
        self.send(P.log_frame(P.ERROR, text))

    def abort(self, reason: str) -> None:
        """End the connection now (pending output discarded): its reader sees EOF and returns `reason`."""
        self._abort_reason = self._abort_reason or reason
        self.outbox.close()
        self.writer.transport.abort()

    def offer_latest(self, topics: list[str] | None = None) -> None:
        """Queue the latest version on each subscribed topic of ours that has not had it yet."""
        latest = self.server.latest
        if latest is None:
            return
        for topic in topics or list(self.subs):
            if topic not in self.server.topics or self.sent.get(topic) == latest.version:
                continue
            before = self.outbox.replaced
            # the frame itself is encoded when the first writer gets to it (once for all clients): the Marker,
            # 6x larger, is then encoded after the ColoredMesh went out, not before
            if not self.outbox.put(lambda t=topic: latest.frame(t), latest.size_estimate(topic), key=topic):
                log.warning("%s: dropped, %.0f MiB of meshes pending (serve.max_pending_mib)", self.name,
                            self.outbox.pending_bytes / 2**20)
                self.abort("too slow")
                return
            self.sent[topic] = latest.version
            self.server.stats.frames_queued += 1
            self.server.stats.replaced += self.outbox.replaced - before

    def restore(self, subs: dict[str, str]) -> None:
        """Take the subscriptions of this host's previous connection and send it the latest mesh on them."""
        self.awaiting_recall = False
        log.info("%s: restored subscriptions %s", self.name, ", ".join(subs))
        self.subs.update(subs)
        self.offer_latest()

    async def run(self) -> str:
        """Serve until the connection ends; why it ended."""
        self.send(P.handshake_frame(self.server.protocol))  # first, before reading anything (tcp_sender.py)
        recalled = self.server._recall(self.host)
        if recalled:
            self.restore(recalled)
        else:
            self.awaiting_recall = True
        writer_task = asyncio.create_task(self._write_loop())
        try:
            reason = await self._read_loop()
        finally:
            self.outbox.close()
            writer_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await writer_task
            self.writer.transport.abort()
        reason = self._abort_reason or reason
        log.info("%s: connection ended (%s)", self.name, reason)
        return reason

    async def _write_loop(self) -> None:
        try:
            while (item := await self.outbox.get()) is not None:
                self.writer.write(item() if callable(item) else item)
                await self.writer.drain()  # waits for this client only
        except (ConnectionError, OSError):
            self.abort("write failed")

    async def _read_loop(self) -> str:
        parser = FrameParser(self.server.max_frame_bytes)
        timeout = self.server.cfg.idle_timeout_s or None
        while True:
            try:
                data = await asyncio.wait_for(self.reader.read(READ_CHUNK), timeout)
            except asyncio.TimeoutError:
                log.warning("%s: dropped, nothing received for %g s (half-open?)", self.name, timeout)
                return "idle"
            except (ConnectionError, OSError):
                return "reset"
            if not data:
                if parser.buffered:
                    log.warning("%s: dropped, frame cut off after %d bytes", self.name, parser.buffered)
                    return "truncated"
                return "closed"
            try:
                for frame in parser.feed(data):
                    self._dispatch(frame.dest, frame.payload)
            except FrameError as exc:
                log.warning("%s: dropped, %s", self.name, exc)
                return "bad frame"
            except P.ProtocolError as exc:
                log.warning("%s: dropped, %s", self.name, exc)
                return "bad command"

    def _dispatch(self, dest: str, payload: bytes) -> None:
        if dest == "":
            return  # keepalive; checked before the pending service payload, as the endpoint does
        if self._pending_service is not None:
            kind, _ = self._pending_service
            self._pending_service = None
            if kind == P.REQUEST:
                self.error(f"no ROS service '{dest}' here: this server only publishes meshes")
            return
        if dest.startswith("__"):
            self._command(dest, P.parse_command(payload))
        elif dest in self.publishers:
            log.debug("%s: %d bytes on %s (nobody here subscribes to it)", self.name, len(payload), dest)
        else:
            self.error(f"Not registered to publish topic '{dest}'")

    def _command(self, name: str, p: dict[str, Any]) -> None:
        topic = p.get("topic")
        if name in (P.SUBSCRIBE, P.PUBLISH, P.ROS_SERVICE, P.UNITY_SERVICE) and not (
                isinstance(topic, str) and isinstance(p.get("message_name"), str)):
            self.error(f"{name} needs a topic and a message_name")
            return
        if name == P.SUBSCRIBE:
            self._subscribe(topic, p["message_name"])
        elif name == P.REMOVE_SUBSCRIBER:
            self.subs.pop(topic, None)
            self.sent.pop(topic, None)
        elif name == P.PUBLISH:
            self.publishers[topic] = p["message_name"]
        elif name == P.REMOVE_PUBLISHER:
            self.publishers.pop(topic, None)
        elif name in (P.ROS_SERVICE, P.UNITY_SERVICE):
            self.services[topic] = p["message_name"]
        elif name in (P.REMOVE_ROS_SERVICE, P.REMOVE_UNITY_SERVICE):
            self.services.pop(topic, None)
        elif name in (P.REQUEST, P.RESPONSE):
            self._pending_service = (name, p.get("srv_id"))
        elif name == P.TOPIC_LIST:
            mine = [t for t in self.server.topics if t not in self.mismatched]
            self.send(P.command_frame(P.TOPIC_LIST, {"topics": mine, "types": [self.server.topics[t] for t in mine]}))
        elif name == P.PING:
            self.send(P.command_frame(P.PING_RESPONSE, {"request_time": p.get("request_time", "")}))
        else:
            log.info("%s: ignored unknown command %s", self.name, name)

    def _subscribe(self, topic: str, message_name: str) -> None:
        expected = self.server.topics.get(topic)
        if expected is not None and message_name != expected:
            # Unity would deserialise our bytes as its type: refuse, and keep the topic out of its topic list so
            # that Unity does not switch its subscriber to our type either.
            self.mismatched.add(topic)
            self.error(f"{topic} carries {expected}, not {message_name} (limrsf_msgs in mr_client/unity)")
            return
        self.mismatched.discard(topic)
        self.subs[topic] = message_name
        self.offer_latest([topic])
        if topic in self.server.latest_text and self.sent.get(topic) is None:
            self.sent[topic] = 0
            frame = self.server.latest_text[topic]
            self.outbox.put(frame, len(frame), key=topic)

"""A Unity app with ROS-TCP-Connector v0.7.0 and the MeshReceiver of mr_client/unity, byte for byte, in Python.

`FakeUnityConnection` does what ROSConnection does on the wire: connect, an 8-zero keepalive at once and after
every `keepalive_s` without sending, the registrations of every topic with a subscriber written straight after
connecting, then `__topic_list {}`; a reader whose first frame must be the `__handshake` (version "v0.7." and the
protocol of this build), that drops keepalives and hands topic frames to the subscribers. In ROS2 mode every string
it writes (destination and JSON) is `[len + 1][bytes][NUL]`, as MessageSerializer.Write does under `#if ROS2`; its
JSON has no spaces, as JsonUtility writes it.

`MeshReceiver` mirrors MeshReceiver.cs line for line (with numpy in place of its loops), so that the tests run the
Unity side's logic: ROS frame to Unity's, the winding swap, 32-bit indices, Color32 vertex colours.
"""

from __future__ import annotations

import json
import socket
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from limrsf.mr_client import protocol as P
from limrsf.mr_client.framing import KEEPALIVE, Frame, FrameParser
from limrsf.mr_client.messages import (COLORED_MESH, MARKER, STRING, ColoredMesh, decode_colored_mesh, decode_marker,
                                       decode_string)

DECODERS = {COLORED_MESH: decode_colored_mesh, MARKER: decode_marker, STRING: decode_string}


def unity_string(text: str, ros2: bool) -> bytes:
    """MessageSerializer.Write(string): `[len][utf8]`, or `[len + 1][utf8][NUL]` in ROS2 mode."""
    data = text.encode("utf-8")
    return struct.pack("<I", len(data) + ros2) + data + (b"\0" if ros2 else b"")


def unity_command(name: str, params: dict, ros2: bool) -> bytes:
    """A system command as ROSConnection.SendSysCommand writes it (JsonUtility.ToJson: no spaces)."""
    return unity_string(name, ros2) + unity_string(json.dumps(params, separators=(",", ":")), ros2)


@dataclass
class Received:
    topic: str
    message: object
    decoded_ns: int  # time.time_ns() when the message was decoded: latency = decoded_ns - header.stamp_ns
    size: int


class FakeUnityConnection:
    """The connector's side of one connection to an endpoint at host:port."""

    def __init__(self, host: str, port: int, ros2: bool = False, keepalive_s: float = 1.0,
                 keep_last: int | None = None) -> None:
        self.host, self.port, self.ros2, self.keepalive_s = host, port, ros2, keepalive_s
        self.subscribers: dict[str, tuple[str, Callable[[object], None]]] = {}
        self.handshake: dict | None = None
        self.handshake_problems: list[str] = []  # what Unity would Debug.LogError about the handshake
        self.topic_list: dict | None = None
        self.logs: list[tuple[str, str]] = []  # (__log | __warn | __error, text) from the endpoint
        self.received: deque[Received] = deque(maxlen=keep_last)  # keep_last: bounded, for long runs
        self.closed_by_peer = threading.Event()
        self._send_lock = threading.Lock()  # one writer at a time, so that frames never interleave
        self._changed = threading.Condition()
        self._sock: socket.socket | None = None
        self._threads: list[threading.Thread] = []
        self._last_send = 0.0
        self._stopping = threading.Event()

    # ---- the ROSConnection API that MeshReceiver uses ----------------------------------------------------------
    def subscribe(self, topic: str, message_name: str, callback: Callable[[object], None]) -> None:
        self.subscribers[topic] = (message_name, callback)
        if self._sock is not None:  # RosTopicState.RegisterSubscriber: queued at once when connected
            self._send(unity_command(P.SUBSCRIBE, {"topic": topic, "message_name": message_name}, self.ros2))

    def unsubscribe(self, topic: str) -> None:
        self.subscribers.pop(topic, None)
        self._send(unity_command(P.REMOVE_SUBSCRIBER, {"topic": topic}, self.ros2))

    # ---- connection -------------------------------------------------------------------------------------------
    def connect(self, resubscribe: bool = True, timeout_s: float = 5.0) -> FakeUnityConnection:
        """Connect as ConnectionThread does; `resubscribe=False` behaves like the connectors that forget to
        re-send registrations after a reconnect."""
        self._stopping.clear()
        self.closed_by_peer.clear()
        self._sock = socket.create_connection((self.host, self.port), timeout=timeout_s)
        self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock.settimeout(None)
        self._send(KEEPALIVE)
        if resubscribe:
            for topic, (name, _) in self.subscribers.items():  # OnConnectionStartedCallback, straight to the stream
                self._send(unity_command(P.SUBSCRIBE, {"topic": topic, "message_name": name}, self.ros2))
        self._send(unity_command(P.TOPIC_LIST, {}, self.ros2))  # RefreshTopicsList
        self._threads = [threading.Thread(target=self._reader, daemon=True),
                         threading.Thread(target=self._keepalive, daemon=True)]
        for t in self._threads:
            t.start()
        return self

    def close(self) -> None:
        self._stopping.set()
        if self._sock is not None:
            try:
                self._sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            self._sock.close()
        for t in self._threads:
            t.join(5)
        self._sock = None

    def __enter__(self) -> FakeUnityConnection:
        return self.connect() if self._sock is None else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def send_raw(self, data: bytes) -> None:
        """Bytes straight onto the socket (abuse tests)."""
        self._send(data)

    def _send(self, data: bytes) -> None:
        with self._send_lock:
            if self._sock is None:
                return
            self._sock.sendall(data)
            self._last_send = time.monotonic()

    def _keepalive(self) -> None:
        while not self._stopping.wait(min(self.keepalive_s, 0.2)):
            if time.monotonic() - self._last_send > self.keepalive_s:
                try:
                    self._send(KEEPALIVE)
                except OSError:
                    return

    def _reader(self) -> None:
        parser = FrameParser(2**31 - 1)  # Unity allocates whatever length it is told (Int32)
        first = True
        try:
            while not self._stopping.is_set():
                data = self._sock.recv(1 << 20)
                if not data:
                    break
                for frame in parser.feed(data):
                    if first:
                        self._on_handshake(frame)
                        first = False
                    elif frame.dest != "":  # keepalives are dropped
                        self._on_frame(frame)
        except OSError:
            pass
        finally:
            self.closed_by_peer.set()
            with self._changed:
                self._changed.notify_all()

    def _on_handshake(self, frame: Frame) -> None:
        if frame.dest != P.HANDSHAKE:
            self.handshake_problems.append("Invalid ROS-TCP-Endpoint version detected: 0.6.0 or older.")
            self._on_frame(frame)
            return
        self.handshake = json.loads(frame.payload)
        if not str(self.handshake.get("version", "")).startswith("v0.7."):
            self.handshake_problems.append(f"Incompatible ROS-TCP-Endpoint version: {self.handshake.get('version')}")
        protocol = json.loads(self.handshake.get("metadata", "{}")).get("protocol")
        if protocol != ("ROS2" if self.ros2 else "ROS1"):
            self.handshake_problems.append(f"Incompatible protocol: ROS-TCP-Endpoint is using {protocol}")

    def _on_frame(self, frame: Frame) -> None:
        if frame.dest.startswith("__"):
            params = json.loads(frame.payload.decode("utf-8"))
            if frame.dest == P.TOPIC_LIST:
                self.topic_list = params
            elif frame.dest in (P.LOG, P.WARN, P.ERROR):
                self.logs.append((frame.dest, params.get("text", "")))
        elif frame.dest in self.subscribers:  # a topic Unity has no state for is dropped silently
            name, callback = self.subscribers[frame.dest]
            msg = DECODERS[name](frame.payload, self.ros2)
            with self._changed:
                self.received.append(Received(frame.dest, msg, time.time_ns(), len(frame.payload)))
            callback(msg)
        with self._changed:
            self._changed.notify_all()

    def wait_for(self, predicate: Callable[[FakeUnityConnection], bool], timeout_s: float = 10.0) -> bool:
        """Wait until `predicate(self)` holds (checked after every frame); False on time-out or a closed socket."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while not predicate(self):
                left = deadline - time.monotonic()
                if left <= 0 or self.closed_by_peer.is_set():
                    return predicate(self)
                self._changed.wait(min(left, 0.5))
        return True

    def wait_messages(self, topic: str, n: int, timeout_s: float = 10.0) -> list[Received]:
        self.wait_for(lambda c: sum(r.topic == topic for r in c.received) >= n, timeout_s)
        return [r for r in self.received if r.topic == topic]


@dataclass
class UnityMesh:
    """The parts of UnityEngine.Mesh that MeshReceiver sets."""

    index_format: str = "UInt16"
    vertices: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))  # Vector3[]
    colors32: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.uint8))  # Color32[]
    triangles: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))  # int[]
    bounds_center: np.ndarray = field(default_factory=lambda: np.zeros(3, np.float32))
    bounds_size: np.ndarray = field(default_factory=lambda: np.zeros(3, np.float32))


class MeshReceiver:
    """MeshReceiver.cs, line for line. `box_center`/`box_size` stand for its BoxCollider (what MRTK grabs)."""

    def __init__(self, connection: FakeUnityConnection, topic: str = "/limrsf/mesh") -> None:
        self.topic = topic
        self.meshes_received = 0
        # void Start()
        self.mesh = UnityMesh()
        self.box_center = np.zeros(3, np.float32)
        self.box_size = np.zeros(3, np.float32)
        connection.subscribe(self.topic, COLORED_MESH, self.on_mesh)

    def on_mesh(self, msg: ColoredMesh) -> None:
        positions, colors, indices = msg.positions.reshape(-1), msg.colors.reshape(-1), msg.triangles.reshape(-1)
        n = len(positions) // 3
        if len(colors) != 4 * n:
            return
        p = positions.reshape(n, 3)
        # ROS map frame (x forward, y left, z up; right-handed) to Unity (x right, y up, z forward; left-handed)
        vertices = np.stack([-p[:, 1], p[:, 2], p[:, 0]], axis=1).astype(np.float32)
        colors32 = colors.reshape(n, 4).copy()
        # The axis change mirrors handedness, so swap two corners of every triangle to keep its front side in front
        triangles = indices[: len(indices) // 3 * 3].astype(np.int32).reshape(-1, 3)[:, [0, 2, 1]].reshape(-1)
        self.mesh = UnityMesh()  # m_Mesh.Clear()
        self.mesh.index_format = "UInt32"  # more than 65,535 vertices
        self.mesh.vertices = vertices
        self.mesh.colors32 = colors32
        self.mesh.triangles = triangles
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)  # m_Mesh.RecalculateBounds()
        self.mesh.bounds_center, self.mesh.bounds_size = (lo + hi) / 2, hi - lo
        self.box_center = self.mesh.bounds_center  # the BoxCollider that ObjectManipulator and
        self.box_size = self.mesh.bounds_size  # NearInteractionGrabbable use follows the mesh
        self.meshes_received += 1

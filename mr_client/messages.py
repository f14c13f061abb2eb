"""The messages the server publishes: `limrsf_msgs/ColoredMesh` and `visualization_msgs/Marker` (TRIANGLE_LIST).

ColoredMesh (mr_client/unity/limrsf_msgs/msg/ColoredMesh.msg, field order = wire order):
    std_msgs/Header header
    float32[] positions   # x y z per vertex, metres, in header.frame_id (our Z-up map frame)
    uint32[] triangles    # three vertex indices per triangle
    uint8[] colors        # r g b a per vertex (sRGB, a = opacity)

Marker is the layout of ROS1 Noetic and ROS 2 Foxy, which is also the class ROS-TCP-Connector v0.7.0 ships
(`MarkerMsg.cs`); ROS 2 Humble's Marker adds texture and mesh_file fields that Unity's class does not read.
`std_msgs/Header` is `uint32 seq, time stamp, string frame_id` in ROS1 and `Time stamp, string frame_id` in ROS2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from limrsf.mr_client.serialization import DecodeError, Reader, Writer

COLORED_MESH = "limrsf_msgs/ColoredMesh"
MARKER = "visualization_msgs/Marker"
STRING = "std_msgs/String"  # side topics such as the live loop's /limrsf/blind_regions (JSON text)
TRIANGLE_LIST = 11
ADD = 0


@dataclass(frozen=True)
class Header:
    stamp_ns: int  # publish time, ns since the Unix epoch
    frame_id: str = "map"
    seq: int = 0  # ROS1 only


@dataclass(frozen=True)
class ColoredMesh:
    """A triangle mesh, RGBA per vertex: positions (N, 3) float32 m, triangles (F, 3) uint32, colors (N, 4) uint8."""

    header: Header
    positions: np.ndarray
    triangles: np.ndarray
    colors: np.ndarray


def _write_header(w: Writer, h: Header) -> None:
    sec, nsec = divmod(int(h.stamp_ns), 1_000_000_000)
    if not w.ros2:
        w.scalar("I", h.seq & 0xFFFFFFFF)
        w.scalar("I", sec)
    else:
        w.scalar("i", sec)
    w.scalar("I", nsec)
    w.string(h.frame_id)


def _read_header(r: Reader) -> Header:
    seq = 0 if r.ros2 else int(r.scalar("I"))
    sec = int(r.scalar("i" if r.ros2 else "I"))
    nsec = int(r.scalar("I"))
    return Header(sec * 1_000_000_000 + nsec, r.string(), seq)


def encode_colored_mesh(msg: ColoredMesh, ros2: bool) -> bytes:
    w = Writer(ros2)
    _write_header(w, msg.header)
    w.array(msg.positions.reshape(-1), "<f4")
    w.array(msg.triangles.reshape(-1), "<u4")
    w.array(msg.colors.reshape(-1), "u1")
    return w.getvalue()


def decode_colored_mesh(payload: bytes, ros2: bool) -> ColoredMesh:
    """DecodeError when the payload is short or its arrays disagree (not whole vertices, triangles, colours)."""
    r = Reader(payload, ros2)
    header = _read_header(r)
    positions = r.array("<f4")
    triangles = r.array("<u4")
    colors = r.array("u1")
    if len(positions) % 3 or len(triangles) % 3 or len(colors) != len(positions) // 3 * 4:
        raise DecodeError(f"ColoredMesh arrays of {len(positions)} coordinates, {len(triangles)} indices and "
                          f"{len(colors)} colour bytes do not describe whole vertices and triangles")
    return ColoredMesh(header, positions.reshape(-1, 3), triangles.reshape(-1, 3), colors.reshape(-1, 4))


def encode_marker(msg: ColoredMesh, ros2: bool, ns: str = "limrsf", marker_id: int = 0) -> bytes:
    """The mesh as a TRIANGLE_LIST Marker: every triangle's three corners in `points`, their colours in `colors`."""
    corners = msg.triangles.reshape(-1).astype(np.intp)
    w = Writer(ros2)
    _write_header(w, msg.header)
    w.string(ns)
    w.scalar("i", marker_id)
    w.scalar("i", TRIANGLE_LIST)
    w.scalar("i", ADD)
    for v in (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0):  # pose: position, orientation x y z w (identity)
        w.scalar("d", v)
    for v in (1.0, 1.0, 1.0):  # scale: TRIANGLE_LIST points are in metres
        w.scalar("d", v)
    for v in (1.0, 1.0, 1.0, 1.0):  # color, used only when `colors` is empty
        w.scalar("f", v)
    w.scalar("i", 0)  # lifetime: forever
    w.scalar("i" if not ros2 else "I", 0)
    w.scalar("?", False)  # frame_locked
    w.array(msg.positions[corners].astype(np.float64), "<f8", align=8)  # geometry_msgs/Point[]
    w.array(msg.colors[corners].astype(np.float32) / np.float32(255), "<f4")  # std_msgs/ColorRGBA[]
    w.string("")  # text
    w.string("")  # mesh_resource
    w.scalar("?", False)  # mesh_use_embedded_materials
    return w.getvalue()


def decode_marker(payload: bytes, ros2: bool) -> dict:
    """The fields of a Marker that a viewer of TRIANGLE_LISTs needs: type, action, points (K, 3), colors (K, 4)."""
    r = Reader(payload, ros2)
    header = _read_header(r)
    ns = r.string()
    marker_id, mtype, action = (int(r.scalar("i")) for _ in range(3))
    pose = [r.scalar("d") for _ in range(7)]
    scale = [r.scalar("d") for _ in range(3)]
    color = [r.scalar("f") for _ in range(4)]
    lifetime = (r.scalar("i"), r.scalar("I" if ros2 else "i"))
    frame_locked = bool(r.scalar("?"))
    points = r.array("<f8", (3,), align=8)
    colors = r.array("<f4", (4,))
    text, mesh_resource = r.string(), r.string()
    embedded = bool(r.scalar("?"))
    return {"header": header, "ns": ns, "id": marker_id, "type": mtype, "action": action, "pose": pose,
            "scale": scale, "color": color, "lifetime": lifetime, "frame_locked": frame_locked, "points": points,
            "colors": colors, "text": text, "mesh_resource": mesh_resource, "mesh_use_embedded_materials": embedded}


def encode_string(text: str, ros2: bool) -> bytes:
    """A std_msgs/String payload (`string data`)."""
    w = Writer(ros2)
    w.string(text)
    return w.getvalue()


def decode_string(payload: bytes, ros2: bool) -> str:
    return Reader(payload, ros2).string()

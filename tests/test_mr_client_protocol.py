"""mr_client without sockets: framing (fuzzed), system commands, ROS1/ROS2 serialisation checked against rosbags'
serialisers, the bytes of the connector, the outbox policies, GLB and mesh files."""

from __future__ import annotations

import dataclasses
import json
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from limrsf.errors import InputError
from limrsf.mr_client import protocol as P
from limrsf.mr_client.fake_unity import unity_command
from limrsf.mr_client.framing import KEEPALIVE, FrameError, FrameParser, encode_frame
from limrsf.mr_client.glb import describe_glb, encode_glb, glb_json, read_glb
from limrsf.mesh.glb import BLIND_RGB as HIGHLIGHT_RGB
from limrsf.mr_client.meshfile import GREY, read_mesh
from limrsf.mr_client.messages import (ColoredMesh, Header, decode_colored_mesh, decode_marker, encode_colored_mesh,
                                       encode_marker)
from limrsf.mr_client.outbox import Outbox
from limrsf.mr_client.serialization import DecodeError
from limrsf.mr_client.synthetic import grid_mesh, write_grid_mesh
from limrsf.ply import write_ply

MSG_FILE = Path(__file__).resolve().parents[1] / "mr_client" / "unity" / "limrsf_msgs" / "msg" / "ColoredMesh.msg"
FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# ---- framing -------------------------------------------------------------------------------------------------------

frames_st = st.lists(st.tuples(st.text(max_size=40), st.binary(max_size=300)), max_size=8)


@FUZZ
@given(frames=frames_st, cuts=st.lists(st.integers(0, 4000), max_size=12))
def test_parser_returns_the_frames_whatever_the_reads(frames, cuts):
    stream = b"".join(encode_frame(d, p) for d, p in frames)
    parser = FrameParser(1 << 20)
    got = []
    edges = sorted({0, len(stream), *[c % (len(stream) + 1) for c in cuts]})
    for a, b in zip(edges, edges[1:]):
        got += parser.feed(stream[a:b])
    assert [(f.dest, f.payload) for f in got] == [(d.rstrip("\0"), p) for d, p in frames]
    assert parser.buffered == 0


@FUZZ
@given(data=st.binary(min_size=256, max_size=4096), limit=st.integers(0, 128))
def test_parser_on_garbage_raises_only_frame_error_and_buffers_at_most_one_frame(data, limit):
    parser = FrameParser(limit)
    try:
        for i in range(0, len(data), 97):
            for f in parser.feed(data[i:i + 97]):
                assert len(f.dest.encode()) + len(f.payload) <= limit
            assert parser.buffered <= limit + 8 + 97  # one frame under the limit plus one read
    except FrameError:
        pass


@FUZZ
@given(dest=st.integers(0, 2**32 - 1), size=st.integers(0, 2**32 - 1))
def test_parser_refuses_a_frame_over_the_limit_from_its_header_alone(dest, size):
    limit = 64 * 2**20
    head = struct.pack("<I", dest) + b"x" * min(dest, 64) + struct.pack("<I", size)
    parser = FrameParser(limit)
    if dest > limit or (dest <= 64 and dest + size > limit):
        with pytest.raises(FrameError):
            parser.feed(head)
    else:
        parser.feed(head)  # waiting for the body: no error, and only what was fed is held
        assert parser.buffered <= len(head)


def test_ros2_destinations_lose_their_nul_and_keepalives_are_empty():
    parser = FrameParser(1024)
    frames = parser.feed(unity_command(P.SUBSCRIBE, {"topic": "/a", "message_name": "x/Y"}, ros2=True) + KEEPALIVE)
    assert [f.dest for f in frames] == [P.SUBSCRIBE, ""]
    assert P.parse_command(frames[0].payload) == {"topic": "/a", "message_name": "x/Y"}
    assert frames[1].payload == b""


def test_destination_not_utf8_is_a_frame_error():
    with pytest.raises(FrameError):
        FrameParser(1024).feed(struct.pack("<I", 2) + b"\xff\xfe" + struct.pack("<I", 0))


# ---- system commands, checked against bytes from the connector's and endpoint's code ------------------------------

def test_handshake_is_the_endpoints_80_bytes():
    # ros-tcp-endpoint-protocol.md 1.5: the exact frame tcp_sender.py queues first (json.dumps of SysCommand_Handshake)
    expected = bytes.fromhex(
        "0b 00 00 00 5f 5f 68 61 6e 64 73 68 61 6b 65 3d 00 00 00 7b 22 76 65 72 73 69 6f 6e 22 3a 20 22 76 30 2e 37"
        "2e 30 22 2c 20 22 6d 65 74 61 64 61 74 61 22 3a 20 22 7b 5c 22 70 72 6f 74 6f 63 6f 6c 5c 22 3a 20 5c 22 52"
        "4f 53 31 5c 22 7d 22 7d")
    assert len(expected) == 80
    assert P.handshake_frame("ros1") == expected
    assert P.handshake_frame("ros2") == expected.replace(b"ROS1", b"ROS2")


def test_fake_unity_writes_subscribe_as_the_connector_does():
    # ros-tcp-endpoint-protocol.md 1.4: MessageSerializer.Write/WriteUnaligned in ROS1 and ROS2 builds
    body = b'{"topic":"/mesh","message_name":"shape_msgs/Mesh"}'
    ros1 = b"\x0b\x00\x00\x00__subscribe" + b"\x32\x00\x00\x00" + body
    ros2 = b"\x0c\x00\x00\x00__subscribe\x00" + b"\x33\x00\x00\x00" + body + b"\x00"
    params = {"topic": "/mesh", "message_name": "shape_msgs/Mesh"}
    assert unity_command(P.SUBSCRIBE, params, ros2=False) == ros1
    assert unity_command(P.SUBSCRIBE, params, ros2=True) == ros2


@pytest.mark.parametrize("payload", [b"{not json", b"[1, 2]", b'"text"', b"\xff\xfe", b"[" * 100_000])
def test_commands_that_are_not_json_objects_are_protocol_errors(payload):
    with pytest.raises(P.ProtocolError):
        P.parse_command(payload)


def test_empty_and_nul_terminated_commands_parse():
    assert P.parse_command(b"") == {}
    assert P.parse_command(b"{}\x00") == {}
    assert json.loads(P.command_frame(P.LOG, {"text": "a"})[4 + 5 + 4:]) == {"text": "a"}


# ---- serialisation: byte for byte what rosbags (genpy's and rclpy's formats) writes --------------------------------

def _random_mesh(n: int = 9, f: int = 5, seed: int = 3) -> ColoredMesh:
    rng = np.random.default_rng(seed)
    return ColoredMesh(Header(1_767_225_637_123_456_789, "map", 7), rng.normal(size=(n, 3)).astype(np.float32),
                       rng.integers(0, n, (f, 3)).astype(np.uint32), rng.integers(0, 256, (n, 4)).astype(np.uint8))


def _rosbags(ros2: bool):
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    ts = get_typestore(Stores.ROS2_FOXY if ros2 else Stores.ROS1_NOETIC)
    ts.register(get_types_from_msg(MSG_FILE.read_text(), "limrsf_msgs/msg/ColoredMesh"))
    return ts


def _rosbags_header(T, h: Header, ros2: bool):
    stamp = T["builtin_interfaces/msg/Time"](sec=h.stamp_ns // 10**9, nanosec=h.stamp_ns % 10**9)
    if ros2:
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=h.frame_id)
    return T["std_msgs/msg/Header"](seq=h.seq, stamp=stamp, frame_id=h.frame_id)


def _serialize(ts, msg, name: str, ros2: bool) -> bytes:
    return bytes(ts.serialize_cdr(msg, name) if ros2 else ts.serialize_ros1(msg, name))


@pytest.mark.parametrize("ros2", [False, True])
@pytest.mark.parametrize("n,f", [(9, 5), (0, 0), (1, 0), (3, 1)])  # empty arrays align differently in CDR
def test_colored_mesh_bytes_equal_rosbags(ros2, n, f):
    ts = _rosbags(ros2)
    T = ts.types
    m = _random_mesh(max(n, 1), f)
    m = ColoredMesh(m.header, m.positions[:n], m.triangles[:f] % max(n, 1), m.colors[:n])
    ref = T["limrsf_msgs/msg/ColoredMesh"](header=_rosbags_header(T, m.header, ros2), positions=m.positions.reshape(-1),
                                           triangles=m.triangles.reshape(-1), colors=m.colors.reshape(-1))
    theirs = _serialize(ts, ref, "limrsf_msgs/msg/ColoredMesh", ros2)
    assert encode_colored_mesh(m, ros2) == theirs
    back = decode_colored_mesh(theirs, ros2)
    assert np.array_equal(back.positions, m.positions) and np.array_equal(back.triangles, m.triangles)
    assert np.array_equal(back.colors, m.colors)
    assert (back.header.stamp_ns, back.header.frame_id) == (m.header.stamp_ns, "map")


@pytest.mark.parametrize("ros2", [False, True])
@pytest.mark.parametrize("f,frame_id", [(5, "map"), (5, "map_2"), (0, "map")])  # CDR pads Point[] to 8, when any
def test_marker_bytes_equal_rosbags(ros2, f, frame_id):
    ts = _rosbags(ros2)
    T = ts.types
    m = _random_mesh(f=f)
    m = ColoredMesh(dataclasses.replace(m.header, frame_id=frame_id), m.positions, m.triangles, m.colors)
    corners = m.triangles.reshape(-1)
    pts = m.positions[corners].astype(np.float64)
    cols = m.colors[corners].astype(np.float32) / np.float32(255)
    Point, Color = T["geometry_msgs/msg/Point"], T["std_msgs/msg/ColorRGBA"]
    ref = T["visualization_msgs/msg/Marker"](
        header=_rosbags_header(T, m.header, ros2), ns="limrsf", id=0, type=11, action=0,
        pose=T["geometry_msgs/msg/Pose"](position=Point(x=0.0, y=0.0, z=0.0),
                                         orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
        scale=T["geometry_msgs/msg/Vector3"](x=1.0, y=1.0, z=1.0), color=Color(r=1.0, g=1.0, b=1.0, a=1.0),
        lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0), frame_locked=False,
        points=[Point(x=float(a), y=float(b), z=float(c)) for a, b, c in pts],
        colors=[Color(r=float(r), g=float(g), b=float(b), a=float(a)) for r, g, b, a in cols],
        text="", mesh_resource="", mesh_use_embedded_materials=False)
    theirs = _serialize(ts, ref, "visualization_msgs/msg/Marker", ros2)
    assert encode_marker(m, ros2) == theirs
    back = decode_marker(theirs, ros2)
    assert back["type"] == 11 and np.array_equal(back["points"], pts) and np.array_equal(back["colors"], cols)


@pytest.mark.parametrize("ros2", [False, True])
def test_truncated_payloads_are_decode_errors(ros2):
    data = encode_colored_mesh(_random_mesh(), ros2)
    for cut in range(0, len(data) - 1, 7):
        with pytest.raises(DecodeError):
            decode_colored_mesh(data[:cut], ros2)


# ---- outbox ----------------------------------------------------------------------------------------------------------

def _drain(box: Outbox) -> list:
    import asyncio

    async def go():
        out = []
        while len(box):
            out.append(await box.get())
        return out

    return asyncio.run(go())


def test_latest_policy_keeps_only_the_newest_item_per_key_and_every_control_item():
    box = Outbox("latest")
    box.put(b"hs", 2)
    for v in range(5):
        box.put(f"mesh{v}", 100, key="/m")
        box.put(f"marker{v}", 1000, key="/m_marker")
    box.put(b"log", 3)
    assert _drain(box) == [b"hs", "mesh4", "marker4", b"log"]
    assert box.replaced == 8


def test_all_policy_keeps_every_item_until_its_budget():
    box = Outbox("all", max_pending_bytes=350)
    assert all(box.put(f"mesh{v}", 100, key="/m") for v in range(3))
    assert not box.put("mesh3", 100, key="/m")
    assert _drain(box) == ["mesh0", "mesh1", "mesh2"]


# ---- GLB and mesh files ----------------------------------------------------------------------------------------------

def test_glb_round_trip_through_trimesh_with_y_up_and_linear_colours(tmp_path):
    import io

    import trimesh

    vertices, triangles = grid_mesh(12, seed=1)
    pos = np.stack([vertices["x"], vertices["y"], vertices["z"]], 1)
    rgba = np.concatenate([np.stack([vertices["red"], vertices["green"], vertices["blue"]], 1),
                           np.full((len(pos), 1), 153, np.uint8)], 1)
    glb = encode_glb(pos, triangles.astype(np.uint32), rgba)
    scene = trimesh.load(io.BytesIO(glb), file_type="glb", force="mesh", process=False)
    # glTF Y-up: our z (up) is its y, our y (left) its -z
    assert np.allclose(scene.vertices[:, 1], pos[:, 2], atol=1e-6) and np.allclose(scene.vertices[:, 2], -pos[:, 1])
    (tmp_path / "m.glb").write_bytes(glb)
    p, t, c = read_glb(tmp_path / "m.glb")
    assert np.abs(p - pos).max() < 1e-6 and np.array_equal(t, triangles)
    assert np.abs(c.astype(int) - rgba).max() <= 3  # sRGB -> 8-bit linear -> sRGB loses a little in the darks
    tree = glb_json(tmp_path / "m.glb")
    assert tree["materials"][0]["alphaMode"] == "BLEND" and tree["asset"]["extras"]["up_axis"] == "Y"
    info = describe_glb(tmp_path / "m.glb")
    assert (info["kind"], info["points"], info["triangles"]) == ("glb", len(pos), len(triangles))
    assert set(info["properties"]) == {"POSITION", "COLOR_0"}


def test_describe_glb_names_a_file_that_is_no_glb(tmp_path):
    bad = tmp_path / "x.glb"
    bad.write_bytes(b"PK\x03\x04" + b"\0" * 40)
    with pytest.raises(InputError, match="not a GLB") as e:
        describe_glb(bad)
    assert e.value.path == str(bad)


def test_mesh_look_blind_red_and_more_transparent(tmp_path):
    path = write_grid_mesh(tmp_path / "mesh.ply", 20, seed=2)
    vertices, _ = grid_mesh(20, seed=2)
    m = read_mesh(path, 0.6, 0.35)
    blind = vertices["blind"] == 1
    assert m.blind == blind.sum() > 0 and not m.warnings
    assert np.array_equal(m.rgba[blind, :3], np.broadcast_to(HIGHLIGHT_RGB, (blind.sum(), 3)))
    assert set(m.rgba[blind, 3]) == {89} and set(m.rgba[~blind, 3]) == {153}  # round(0.35 * 255), round(0.6 * 255)
    assert list(HIGHLIGHT_RGB) == [255, 0, 0]
    rgb = np.stack([vertices["red"], vertices["green"], vertices["blue"]], 1)
    assert np.array_equal(m.rgba[~blind, :3], rgb[~blind])


def test_mesh_without_blind_or_colours_is_served_grey_without_highlight(tmp_path):
    vertices, triangles = grid_mesh(8)
    plain = {k: vertices[k] for k in ("x", "y", "z")}
    write_ply(tmp_path / "plain.ply", plain, triangles)
    m = read_mesh(tmp_path / "plain.ply", 0.6, 0.35)
    assert m.blind is None and len(m.warnings) == 2
    assert "no `blind`" in m.warnings[0] and "grey" in m.warnings[1]
    assert (m.rgba[:, :3] == GREY).all() and (m.rgba[:, 3] == 153).all()


@pytest.mark.parametrize("case,match", [
    ("cloud", "no triangles"), ("text", "not a PLY"), ("nan", "NaN"), ("index", "outside"), ("missing", "no such")])
def test_bad_meshes_are_input_errors_naming_the_file(tmp_path, case, match):
    vertices, triangles = grid_mesh(6)
    path = tmp_path / f"{case}.ply"
    if case == "cloud":
        write_ply(path, vertices)
    elif case == "text":
        path.write_text("hello\n")
    elif case == "nan":
        vertices["z"][3] = np.nan
        write_ply(path, vertices, triangles)
    elif case == "index":
        write_ply(path, vertices, triangles + 1)
    with pytest.raises(InputError, match=match) as e:
        read_mesh(path, 0.6, 0.35)
    assert e.value.path == str(path)

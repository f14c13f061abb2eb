"""The mesh server on loopback with the fake Unity client: the connector's protocol in both modes, what arrives,
when, to how many, after reconnects and file changes, and the user errors."""

from __future__ import annotations

import dataclasses
import json
import socket
import struct
import time

import numpy as np
import pytest

from limrsf.config import Config
from limrsf.errors import ConfigError, InputError, ServeError
from limrsf.mr_client import BackgroundServer, loopback_check, serve
from limrsf.mr_client import protocol as P
from limrsf.mr_client.fake_unity import FakeUnityConnection, MeshReceiver, unity_command, unity_string
from limrsf.mr_client.framing import KEEPALIVE, FrameParser
from limrsf.mr_client.messages import COLORED_MESH, MARKER
from limrsf.mr_client.runner import startup_warnings
from limrsf.mr_client.synthetic import grid_mesh, write_grid_mesh
from limrsf.ply import write_ply

TOPIC = "/limrsf/mesh"


@pytest.fixture(scope="module")
def mesh_file(tmp_path_factory):
    return write_grid_mesh(tmp_path_factory.mktemp("mesh") / "mesh_simplified.ply", 40, seed=5)


def _server(path, **options) -> BackgroundServer:
    return BackgroundServer(path, Config(), {"host": "127.0.0.1", "port": 0, **options})


def _expected(path):
    """What the file should arrive as: its vertices and triangles, colours with the look (blind red, alphas)."""
    vertices, triangles = grid_mesh(40, seed=5)
    pos = np.stack([vertices["x"], vertices["y"], vertices["z"]], 1).astype(np.float32)
    blind = vertices["blind"] == 1
    s = Config().mesh
    alpha = np.full(len(pos), round(s.glb_alpha * 255))
    rgba = np.stack([vertices["red"], vertices["green"], vertices["blue"], alpha], 1).astype(np.uint8)
    rgba[blind] = (255, 0, 0, round(s.glb_blind_alpha * 255))
    return pos, triangles, rgba


@pytest.mark.parametrize("protocol", ["ros1", "ros2"])
def test_unity_client_receives_the_file_exactly(mesh_file, protocol):
    with _server(mesh_file, protocol=protocol) as srv:
        conn = FakeUnityConnection("127.0.0.1", srv.info.port, ros2=protocol == "ros2")
        receiver = MeshReceiver(conn, TOPIC)
        conn.subscribe(f"{TOPIC}_marker", MARKER, lambda m: None)
        with conn.connect():
            assert conn.wait_for(lambda c: len(c.received) >= 2 and c.topic_list is not None)
    assert conn.handshake["version"] == "v0.7.0" and conn.handshake_problems == []
    assert conn.topic_list == {"topics": [TOPIC, f"{TOPIC}_marker"], "types": [COLORED_MESH, MARKER]}
    pos, triangles, rgba = _expected(mesh_file)
    msg = next(r.message for r in conn.received if r.topic == TOPIC)
    assert np.abs(msg.positions - pos).max() <= 1e-6
    assert np.array_equal(msg.triangles, triangles) and np.array_equal(msg.colors, rgba)
    assert msg.header.frame_id == "map"
    # MeshReceiver: Unity's frame (x right, y up, z forward), corners 1 and 2 swapped, 32-bit indices
    assert receiver.meshes_received == 1 and receiver.mesh.index_format == "UInt32"
    assert np.array_equal(receiver.mesh.vertices, np.stack([-pos[:, 1], pos[:, 2], pos[:, 0]], 1))
    assert np.array_equal(receiver.mesh.triangles.reshape(-1, 3), triangles[:, [0, 2, 1]])
    assert np.array_equal(receiver.mesh.colors32, rgba)
    marker = next(r.message for r in conn.received if r.topic == f"{TOPIC}_marker")
    assert marker["type"] == 11 and np.array_equal(marker["points"], pos[triangles.reshape(-1)].astype(np.float64))


def test_handshake_is_the_first_frame_before_the_client_says_anything(mesh_file):
    with _server(mesh_file) as srv, socket.create_connection(("127.0.0.1", srv.info.port), timeout=5) as s:
        data = b""
        while len(data) < 80:
            data += s.recv(80 - len(data))
    assert data == P.handshake_frame("ros1")


def _raw_session(port: int, ros2: bool, *chunks: bytes, wait_s: float = 0.5) -> list:
    """Send `chunks` as raw bytes, then collect the frames the server sends for `wait_s`."""
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        for c in chunks:
            s.sendall(c)
        s.settimeout(wait_s)
        parser, frames = FrameParser(2**31), []
        try:
            while True:
                data = s.recv(1 << 20)
                if not data:
                    break
                frames += parser.feed(data)
        except socket.timeout:
            pass
    return frames


@pytest.mark.parametrize("ros2", [False, True])
def test_commands_of_the_connector_are_handled_and_unknown_ones_ignored(mesh_file, ros2):
    u = lambda name, params: unity_command(name, params, ros2)  # noqa: E731
    chunks = [
        KEEPALIVE,
        u("__unknown_thing", {"x": 1}),  # logged and ignored, not fatal (the official endpoint dies here)
        u(P.PUBLISH, {"topic": "/pose", "message_name": "geometry_msgs/Pose", "queue_size": 10, "latch": False}),
        unity_string("/pose", ros2) + struct.pack("<I", 3) + b"abc",  # data on a registered topic: accepted
        unity_string("/other", ros2) + struct.pack("<I", 1) + b"z",  # not registered: an __error
        u(P.REQUEST, {"srv_id": 101}), KEEPALIVE, unity_string("/srv", ros2) + struct.pack("<I", 2) + b"rq",
        u(P.PING, {"request_time": "12:00"}),
        u(P.SUBSCRIBE, {"topic": TOPIC, "message_name": "shape_msgs/Mesh"}),  # wrong type: refused
        u(P.TOPIC_LIST, {}),
        u(P.SUBSCRIBE, {"topic": f"{TOPIC}_marker", "message_name": MARKER}),
    ]
    with _server(mesh_file, protocol="ros2" if ros2 else "ros1") as srv:
        frames = _raw_session(srv.info.port, ros2, *chunks)
    dests = [f.dest for f in frames]
    assert dests[0] == P.HANDSHAKE
    errors = [json.loads(f.payload)["text"] for f in frames if f.dest == P.ERROR]
    assert any("'/other'" in e for e in errors) and any("'/srv'" in e for e in errors)
    assert any("shape_msgs/Mesh" in e for e in errors)
    assert json.loads(next(f for f in frames if f.dest == P.PING_RESPONSE).payload) == {"request_time": "12:00"}
    topic_list = json.loads(next(f for f in frames if f.dest == P.TOPIC_LIST).payload)
    assert topic_list == {"topics": [f"{TOPIC}_marker"], "types": [MARKER]}  # the refused topic is left out
    assert dests[-1] == f"{TOPIC}_marker" and TOPIC not in dests  # the connection lived on to the last command


def test_latest_mesh_to_each_new_subscriber_and_updates_to_all(mesh_file):
    with _server(mesh_file) as srv:
        first = FakeUnityConnection("127.0.0.1", srv.info.port)
        MeshReceiver(first, TOPIC)
        with first.connect():
            assert len(first.wait_messages(TOPIC, 1)) == 1
            v2 = srv.republish()
            second = FakeUnityConnection("127.0.0.1", srv.info.port)
            MeshReceiver(second, TOPIC)
            with second.connect():
                assert [r.message.header.seq for r in second.wait_messages(TOPIC, 1)] == [v2]  # latest, at once
                v3 = srv.republish()
                assert second.wait_messages(TOPIC, 2)[-1].message.header.seq == v3
            assert [r.message.header.seq for r in first.wait_messages(TOPIC, 3)] == [1, v2, v3]
            first.unsubscribe(TOPIC)
            time.sleep(0.2)
            srv.republish()
            time.sleep(0.3)
            assert len([r for r in first.received if r.topic == TOPIC]) == 3  # __remove_subscriber stops it


def test_subscriptions_survive_a_reconnect_without_re_registration(mesh_file):
    with _server(mesh_file) as srv:
        conn = FakeUnityConnection("127.0.0.1", srv.info.port)
        MeshReceiver(conn, TOPIC)
        conn.connect()
        assert len(conn.wait_messages(TOPIC, 1)) == 1
        conn.close()
        conn.connect(resubscribe=False)  # as connectors that forget to re-send __subscribe
        try:
            got = conn.wait_messages(TOPIC, 2)
            assert len(got) == 2
            srv.republish()
            assert len(conn.wait_messages(TOPIC, 3)) == 3
        finally:
            conn.close()
        conn.connect()  # re-sends __subscribe: the mesh once, not twice
        try:
            conn.wait_messages(TOPIC, 4)
            time.sleep(0.3)
            assert len([r for r in conn.received if r.topic == TOPIC]) == 4
        finally:
            conn.close()


def test_fifty_clients_at_once_all_get_the_mesh_and_its_update(mesh_file):
    with _server(mesh_file) as srv:
        conns = [FakeUnityConnection("127.0.0.1", srv.info.port, ros2=False) for _ in range(50)]
        for c in conns:
            MeshReceiver(c, TOPIC)
            c.connect()
        try:
            assert all(len(c.wait_messages(TOPIC, 1, 20)) == 1 for c in conns)
            v = srv.republish()
            assert all(c.wait_messages(TOPIC, 2, 20)[-1].message.header.seq == v for c in conns)
            assert srv.stats()["clients"] == 50
        finally:
            for c in conns:
                c.close()


def test_watch_publishes_changes_and_keeps_the_last_good_mesh(tmp_path):
    path = write_grid_mesh(tmp_path / "mesh_simplified.ply", 20, seed=1)
    cfg = Config()
    cfg = dataclasses.replace(cfg, serve=dataclasses.replace(cfg.serve, watch_interval_s=0.1))
    with BackgroundServer(path, cfg, {"host": "127.0.0.1", "port": 0, "watch": True}) as srv:
        conn = FakeUnityConnection("127.0.0.1", srv.info.port)
        MeshReceiver(conn, TOPIC)
        with conn.connect():
            assert len(conn.wait_messages(TOPIC, 1)) == 1
            write_grid_mesh(path, 25, seed=2)  # atomic replace, as `limrsf mesh` writes
            got = conn.wait_messages(TOPIC, 2)
            assert len(got) == 2 and len(got[1].message.positions) == 625
            good = path.read_bytes()
            path.write_bytes(good[: len(good) // 2])  # replaced while being written: truncated
            time.sleep(1.0)
            assert len([r for r in conn.received if r.topic == TOPIC]) == 2
            assert srv.session.rejected_updates >= 1
            write_grid_mesh(path, 30, seed=3)
            got = conn.wait_messages(TOPIC, 3)
            assert len(got) == 3 and len(got[2].message.positions) == 900


def test_loopback_check_reports_what_arrived(mesh_file):
    r = loopback_check(mesh_file, Config(), protocol="ros2")
    vertices, _ = grid_mesh(40, seed=5)
    assert (r["protocol"], r["vertices"], r["triangles"]) == ("ros2", 1600, 2 * 39 * 39)
    assert r["blind"] == int(vertices["blind"].sum()) > 0 and r["versions"] == 2 and r["latency_ms"] > 0
    assert r["max_position_error_m"] <= 1e-6 and r["triangles_equal"] and r["colors_equal"]
    assert r["marker_points"] == 3 * r["triangles"] and r["handshake_problems"] == []


def test_port_in_use_is_a_serve_error(mesh_file):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        with pytest.raises(ServeError, match=f"127.0.0.1:{port} is in use"):
            serve(mesh_file, Config(), host="127.0.0.1", port=port, duration_s=1)
        with pytest.raises(ServeError, match=f"web viewer port 127.0.0.1:{port} is in use"):
            serve(mesh_file, Config(), host="127.0.0.1", port=0, web_port=port, duration_s=1)


def test_bad_options_and_inputs_fail_before_binding(mesh_file, tmp_path):
    with pytest.raises(ConfigError, match="serve.protocol"):
        serve(mesh_file, Config(), protocol="ros3", port=0, duration_s=1)
    with pytest.raises(ConfigError, match="serve.topic"):
        serve(mesh_file, Config(), topic="no spaces allowed", port=0, duration_s=1)
    cloud = tmp_path / "cloud.ply"
    vertices, _ = grid_mesh(5)
    write_ply(cloud, vertices)
    with pytest.raises(InputError, match="no triangles"):
        serve(cloud, Config(), port=0, duration_s=1)


def test_serve_runs_for_a_bounded_time_and_summarises(mesh_file):
    seen = []
    t = time.monotonic()
    summary = serve(mesh_file, Config(), host="127.0.0.1", port=0, duration_s=0.5, on_ready=seen.append)
    assert 0.5 <= time.monotonic() - t < 10
    assert summary.stop_reason == "duration" and summary.versions == 1 and summary.info == seen[0]
    assert seen[0].vertices == 1600 and seen[0].warnings == ()


def test_all_interfaces_are_warned_about():
    cfg = Config().serve
    assert startup_warnings(cfg, web=True) == []
    warnings = startup_warnings(dataclasses.replace(cfg, host="0.0.0.0"), web=True)
    assert any("all interfaces" in w for w in warnings) and any("no token" in w for w in warnings)
    assert any("HTTPS" in w for w in warnings)

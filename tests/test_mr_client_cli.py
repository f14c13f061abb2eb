"""`limrsf serve` as a command: a real process on loopback, the fake Unity client, one-line errors."""

from __future__ import annotations

import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from limrsf.mr_client.fake_unity import FakeUnityConnection, MeshReceiver
from limrsf.mr_client.meshfile import read_mesh
from limrsf.mr_client.synthetic import write_grid_mesh


def _serve(*args: str, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "limrsf", "serve", *args], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_serve_command_sends_the_mesh_to_a_unity_client(tmp_path: Path):
    mesh = write_grid_mesh(tmp_path / "mesh_simplified.ply", 30, seed=3)
    proc = _serve(str(mesh), "--port", "0", "--protocol", "ros2", "--duration", "20", cwd=tmp_path)
    try:
        first = proc.stdout.readline() + proc.stdout.readline()
        port = int(re.search(r"on 127\.0\.0\.1:(\d+)", first).group(1))
        assert "vertices" in first and "ROS-TCP-Endpoint v0.7.0 (ros2)" in first
        with FakeUnityConnection("127.0.0.1", port, ros2=True) as conn:
            receiver = MeshReceiver(conn)
            conn.connect()
            assert conn.wait_for(lambda c: receiver.meshes_received >= 1, 10.0)
        truth = read_mesh(mesh, 0.7, 0.5)
        p = truth.positions.reshape(-1, 3)
        np.testing.assert_allclose(receiver.mesh.vertices, np.stack([-p[:, 1], p[:, 2], p[:, 0]], axis=1), atol=1e-6)
    finally:
        proc.terminate()
        out, err = proc.communicate(timeout=20)
    assert "Traceback" not in err


def test_serve_command_port_in_use_is_one_line(tmp_path: Path):
    mesh = write_grid_mesh(tmp_path / "m.ply", 10, seed=1)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        t = time.monotonic()
        r = subprocess.run([sys.executable, "-m", "limrsf", "serve", str(mesh), "--port", str(port), "--duration", "5"],
                           capture_output=True, text=True, cwd=tmp_path, timeout=60)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert str(port) in r.stderr and time.monotonic() - t < 30
    bad = tmp_path / "not_a_mesh.ply"
    bad.write_text("hello")
    r = subprocess.run([sys.executable, "-m", "limrsf", "serve", str(bad), "--duration", "1"], capture_output=True,
                       text=True, cwd=tmp_path, timeout=60)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and str(bad) in r.stderr, r.stderr


def test_info_describes_the_headset_glb(tmp_path: Path):
    import json

    from limrsf.mesh.glb import encode_glb

    m = read_mesh(write_grid_mesh(tmp_path / "m.ply", 12, seed=4), 0.7, 0.5)
    (tmp_path / "m.glb").write_bytes(encode_glb(m.positions, m.triangles, m.rgba))
    r = subprocess.run([sys.executable, "-m", "limrsf", "info", "m.glb", "--json", "info.json"], capture_output=True,
                       text=True, cwd=tmp_path, timeout=60)
    assert r.returncode == 0, r.stderr
    info = json.loads((tmp_path / "info.json").read_text())
    assert (info["kind"], info["points"], info["triangles"]) == ("glb", len(m.positions), len(m.triangles))
    assert info["up_axis"] == "Y" and info["materials"] == ["BLEND"] and "COLOR_0" in info["properties"]
    assert "kind: glb" in r.stdout
    (tmp_path / "bad.glb").write_bytes(b"glTF\x01\x00")
    r = subprocess.run([sys.executable, "-m", "limrsf", "info", "bad.glb"], capture_output=True, text=True,
                       cwd=tmp_path, timeout=60)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "bad.glb" in r.stderr, r.stderr

"""The WebXR viewer in a real headless Chromium (Debian's, driven by Playwright): the page loads with no console
error, draws the mesh, follows an update; and the HTTP side: token, origin, the GLB, HTTPS."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import shutil
import ssl
import subprocess
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from limrsf.config import Config
from limrsf.mr_client import BackgroundServer
from limrsf.mr_client.glb import glb_json
from limrsf.mr_client.synthetic import write_grid_mesh

CHROMIUM = "/usr/bin/chromium"
TOKEN = "s3cret-token"
BACKGROUND = np.array([0x20, 0x20, 0x20])  # the page's clear colour outside XR


def _cfg(**serve) -> Config:
    cfg = Config()
    return dataclasses.replace(cfg, serve=dataclasses.replace(cfg.serve, **serve))


def _url(srv: BackgroundServer, path: str) -> str:
    return srv.info.web_url.split("?")[0].rstrip("/") + path


def _get(url: str, context: ssl.SSLContext | None = None) -> tuple[int, bytes, dict]:
    try:
        with urllib.request.urlopen(url, timeout=10, context=context) as r:
            return r.status, r.read(), dict(r.headers)
    except urllib.error.HTTPError as e:
        return e.code, e.read(), dict(e.headers)


def _pixels(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def _poll(page, expression: str, timeout_s: float = 30.0):
    """Evaluate `expression` until truthy (the page's CSP forbids eval, which Playwright's wait_for_function uses)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = page.evaluate(expression)
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"{expression} still false after {timeout_s:g} s: {page.evaluate('window.limrsfViewer')}")


@contextlib.contextmanager
def _viewer_page():
    """A page of Debian's Chromium (software WebGL), and the list of errors it reports (console, page, requests)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM,
                                     args=["--use-angle=swiftshader", "--enable-unsafe-swiftshader"])
        try:
            page = browser.new_page(viewport={"width": 480, "height": 360})
            problems: list[str] = []
            page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: problems.append(str(e)))
            page.on("requestfailed", lambda r: problems.append(f"request failed: {r.url}"))
            yield page, problems
        finally:
            browser.close()


@pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian's chromium (make setup installs it)")
def test_viewer_in_chromium_draws_the_mesh_and_follows_an_update(tmp_path):
    first = write_grid_mesh(tmp_path / "mesh_simplified.ply", 60, seed=1)
    second = write_grid_mesh(tmp_path / "next.ply", 60, seed=4, blind_fraction=0.4)
    with BackgroundServer(first, _cfg(web_token=TOKEN), {"host": "127.0.0.1", "port": 0, "web_port": 0}) as srv:
        assert srv.info.web_url.endswith(f"?token={TOKEN}")
        with _viewer_page() as (page, problems):
            page.goto(srv.info.web_url)
            _poll(page, "window.limrsfViewer && window.limrsfViewer.meshes >= 1")
            time.sleep(0.3)  # a few animation frames
            shot1 = page.screenshot(path=str(tmp_path / "viewer_mesh1.png"))
            srv.publish_file(second)
            _poll(page, "window.limrsfViewer.meshes >= 2")
            time.sleep(0.3)
            shot2 = page.screenshot(path=str(tmp_path / "viewer_mesh2.png"))
            state = page.evaluate("window.limrsfViewer")
    assert problems == []
    assert (state["version"], state["vertices"], state["triangles"]) == (2, 3600, 2 * 59 * 59)
    a, b = _pixels(shot1)[40:290], _pixels(shot2)[40:290]  # the canvas between the status line and the XR button
    drawn = np.abs(a - BACKGROUND).sum(axis=2) > 30
    red = (a[..., 0] > a[..., 1] + 40) & (a[..., 0] > a[..., 2] + 40)  # the highlight
    assert drawn.mean() > 0.06 and red.mean() > 0.01, (drawn.mean(), red.mean())  # measured 0.19 and 0.06
    changed = np.abs(a - b).sum(axis=2) > 30  # another surface and a larger blind spot
    assert changed.mean() > 0.03, changed.mean()  # measured 0.13


def test_token_origin_and_the_glb(tmp_path):
    import websockets.sync.client as wsc

    mesh = write_grid_mesh(tmp_path / "mesh_simplified.ply", 20, seed=2)
    with BackgroundServer(mesh, _cfg(web_token=TOKEN), {"host": "127.0.0.1", "port": 0, "web_port": 0}) as srv:
        status, page, headers = _get(_url(srv, "/"))
        assert status == 200 and b"viewer.bundle.js" in page
        assert "default-src 'self'" in headers["Content-Security-Policy"]
        status, bundle, _ = _get(_url(srv, "/viewer.bundle.js"))
        assert status == 200 and b"Three.js Authors" in bundle  # three.js inside, from the npm package
        assert _get(_url(srv, "/mesh.glb"))[0] == 403
        assert _get(_url(srv, "/mesh.glb?token=wrong"))[0] == 403
        assert _get(_url(srv, "/nothing"))[0] == 404
        status, glb, headers = _get(_url(srv, f"/mesh.glb?token={TOKEN}"))
        assert status == 200 and headers["Content-Type"] == "model/gltf-binary"
        (tmp_path / "got.glb").write_bytes(glb)
        assert glb_json(tmp_path / "got.glb")["accessors"][1]["count"] == 400
        ws_url = _url(srv, f"/ws?token={TOKEN}").replace("http", "ws")
        with wsc.connect(ws_url) as ws:  # no Origin (not a browser): allowed
            assert json.loads(ws.recv(timeout=10))["type"] == "config"
            header = json.loads(ws.recv(timeout=10))
            assert header["type"] == "mesh" and header["vertices"] == 400 and ws.recv(timeout=10) == glb
        host = ws_url.split("/")[2]
        with pytest.raises(Exception, match="403"):
            wsc.connect(ws_url, origin=f"http://evil.example:{host.split(':')[1]}").close()
        with pytest.raises(Exception, match="403"):
            wsc.connect(ws_url.replace(TOKEN, "wrong")).close()
        with wsc.connect(ws_url, origin=f"http://{host}") as ws:  # the page's own origin
            assert json.loads(ws.recv(timeout=10))["type"] == "config"


def test_the_glb_beside_the_ply_is_what_the_viewer_gets(tmp_path):
    mesh = write_grid_mesh(tmp_path / "mesh_simplified.ply", 20, seed=2)
    other = write_grid_mesh(tmp_path / "other.ply", 10, seed=3)
    with BackgroundServer(other, Config(), {"host": "127.0.0.1", "port": 0, "web_port": 0}) as srv:
        made = _get(_url(srv, "/mesh.glb"))[1]  # the mesh stage's GLB stands in here: one limrsf made
    (tmp_path / "mesh_simplified.glb").write_bytes(made)
    with BackgroundServer(mesh, Config(), {"host": "127.0.0.1", "port": 0, "web_port": 0}) as srv:
        assert _get(_url(srv, "/mesh.glb"))[1] == made
        assert srv.info.vertices == 400  # the headset over TCP still gets the PLY


@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl makes the test certificate")
def test_viewer_over_https(tmp_path):
    import websockets.sync.client as wsc

    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1", "-subj", "/CN=localhost",
                    "-keyout", str(key), "-out", str(cert)], check=True, capture_output=True, timeout=60)
    mesh = write_grid_mesh(tmp_path / "mesh.ply", 10, seed=2)
    ctx = ssl.create_default_context(cafile=str(cert))
    with BackgroundServer(mesh, _cfg(web_certfile=str(cert), web_keyfile=str(key)),
                          {"host": "127.0.0.1", "port": 0, "web_port": 0}) as srv:
        assert srv.info.web_url.startswith("https://localhost:")
        assert _get(_url(srv, "/"), ctx)[0] == 200
        with wsc.connect(_url(srv, "/ws").replace("https", "wss"), ssl=ctx) as ws:
            assert json.loads(ws.recv(timeout=10))["type"] == "config"


def test_viewers_beyond_max_clients_are_refused(tmp_path):
    import websockets.sync.client as wsc
    from websockets.exceptions import ConnectionClosed

    mesh = write_grid_mesh(tmp_path / "mesh.ply", 10, seed=2)
    with BackgroundServer(mesh, _cfg(max_clients=1), {"host": "127.0.0.1", "port": 0, "web_port": 0}) as srv:
        ws_url = _url(srv, "/ws").replace("http", "ws")
        with wsc.connect(ws_url) as first:
            assert json.loads(first.recv(timeout=10))["type"] == "config"
            with wsc.connect(ws_url) as second:
                with pytest.raises(ConnectionClosed) as e:
                    second.recv(timeout=10)
                assert e.value.rcvd.code == 1013
            assert json.loads(first.recv(timeout=10))["type"] == "mesh"  # the first one is served on


@pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian's chromium (make setup installs it)")
def test_viewer_lists_and_marks_the_live_blind_regions(tmp_path):
    """The live loop's blind regions (a JSON string on a side topic) reach the page: listed in words under the
    status line and marked at their centroids (map Z-up -> glTF Y-up, in the mesh's holder); a newer message
    replaces them, and a browser that connects later gets the newest."""
    mesh = write_grid_mesh(tmp_path / "mesh_simplified.ply", 40, seed=2)
    regions = [{"area_m2": 1.25, "vertices": 40, "centroid_map": [1.0, 2.0, 0.5], "offset_lidar": [-2.0, 1.0, -0.5],
                "distance_m": 2.2, "extent_m": 1.1, "text": "2.2 m behind you, left, low"},
               {"area_m2": 0.3, "vertices": 9, "centroid_map": [-1.0, 0.0, 1.5], "offset_lidar": [1.0, 0.0, 0.5],
                "distance_m": 1.0, "extent_m": 0.5, "text": "1.0 m ahead of you, level"}]
    topic = Config().live.blind_regions_topic
    with BackgroundServer(mesh, _cfg(), {"host": "127.0.0.1", "port": 0, "web_port": 0}) as srv:
        srv.publish_string(topic, json.dumps({"stamp_ns": 1, "version": 1, "regions": regions}))
        with _viewer_page() as (page, problems):
            page.goto(srv.info.web_url)  # connects after the regions were published: gets the newest
            _poll(page, "window.limrsfViewer && window.limrsfViewer.regions.length == 2")
            items = page.locator("#regions li").all_inner_texts()
            markers = page.evaluate("window.limrsfViewer.markers")
            srv.publish_string(topic, json.dumps({"stamp_ns": 2, "version": 2, "regions": regions[1:]}))
            _poll(page, "window.limrsfViewer.regions.length == 1")
            after = page.locator("#regions li").all_inner_texts()
            srv.publish_string("/other/topic", "plain words, no JSON")
            time.sleep(0.5)
            still = page.evaluate("window.limrsfViewer.regions.length")
    assert problems == []
    assert items == ["2.2 m behind you, left, low (1.3 m²)", "1.0 m ahead of you, level (0.3 m²)"]
    assert markers == [[1.0, 0.5, -2.0], [-1.0, 1.5, 0.0]]  # (x, y, z) map -> (x, z, -y) glTF
    assert after == ["1.0 m ahead of you, level (0.3 m²)"] and still == 1

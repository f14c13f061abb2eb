"""The WebXR viewer's server: the static page (three.js bundled at build time, mr_client/web) and the mesh over a
WebSocket, on one port (`websockets` answers the plain HTTP requests too).

    GET /                 index.html          GET /viewer.bundle.js   the page's script (three.js inside)
    GET /mesh.glb         the latest GLB      GET /ws                 WebSocket: the mesh, then every new version

On the socket the server sends {"type": "config", "alpha": ..} (text) once, then per version {"type": "mesh",
"version": N, "stamp_ns": .., "vertices": .., "triangles": .., "bytes": ..} (text) and the GLB (binary), and
{"type": "text", "topic": T, "data": ..} (text) for each side topic's newest string (the live loop's blind regions:
`limrsf.live`), a new browser getting the newest of each. Each
browser has its own outbox holding only the newest version, so a slow headset on Wi-Fi never delays the others.
With a token, /mesh.glb and /ws need `?token=TOKEN`; a WebSocket from a page of another origin is refused either
way, so that no web page the user visits can read the mesh from a viewer on localhost.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import logging
import ssl
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from limrsf.errors import ServeError
from limrsf.mr_client.outbox import Outbox
from limrsf.mr_client.server import bind_error

log = logging.getLogger("limrsf.mr_client")

WEB_DIR = Path(__file__).resolve().parent / "web"
STATIC = {"/": ("index.html", "text/html; charset=utf-8"),
          "/index.html": ("index.html", "text/html; charset=utf-8"),
          "/viewer.bundle.js": ("viewer.bundle.js", "text/javascript; charset=utf-8")}
SECURITY_HEADERS = [
    ("Content-Security-Policy", "default-src 'self'; connect-src 'self' ws: wss:; img-src 'self' data: blob:; "
                                "style-src 'self' 'unsafe-inline'"),
    ("X-Content-Type-Options", "nosniff"),
    ("Referrer-Policy", "no-referrer"),
    ("Cache-Control", "no-store"),
]
MAX_INCOMING_BYTES = 64 * 1024  # the page sends nothing; a browser that does gets dropped past this


def load_static(web_dir: Path = WEB_DIR) -> dict[str, bytes]:
    """The page's files; ServeError when the installation lacks them (they are built into mr_client/web)."""
    files = {}
    for name, _ in STATIC.values():
        path = web_dir / name
        if not path.is_file():
            raise ServeError("the WebXR viewer's files are missing from this installation (build them: "
                             "mr_client/web/README.md)", path)
        files[name] = path.read_bytes()
    return files


def ssl_context(certfile: str, keyfile: str) -> ssl.SSLContext | None:
    """An HTTPS context from PEM files (serve.web_certfile, serve.web_keyfile), or None when not configured."""
    if not certfile:
        return None
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    try:
        ctx.load_cert_chain(certfile, keyfile)
    except (OSError, ssl.SSLError) as exc:
        raise ServeError(f"cannot load the viewer's certificate and key: {exc}", certfile) from exc
    return ctx


class WebViewer:
    """Create, `await start(host, port)`, `publish(version, glb, info)` from the loop's thread, `await close()`."""

    def __init__(self, token: str, alpha: float, tls: ssl.SSLContext | None = None, max_browsers: int = 64) -> None:
        self.token = token
        self.alpha = alpha
        self.max_browsers = max_browsers
        self.tls = tls
        self.files = load_static()
        self.glb: bytes | None = None
        self.header: str | None = None
        self.version = 0
        self.texts: dict[str, str] = {}  # side topic -> its newest "text" message
        self.browsers: set[Outbox] = set()
        self.sent = 0  # GLBs handed to browsers' outboxes
        self._server = None

    async def start(self, host: str, port: int) -> int:
        try:
            self._server = await serve(self._session, host or None, port, process_request=self._http,
                                       compression=None, max_size=MAX_INCOMING_BYTES, ssl=self.tls)
        except OSError as exc:
            raise bind_error(exc, host, port, "web viewer port") from exc
        return self._server.sockets[0].getsockname()[1]

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()

    def publish(self, version: int, glb: bytes, info: dict) -> None:
        self.version = version
        self.glb = glb
        self.header = json.dumps({"type": "mesh", "version": version, "bytes": len(glb), **info})
        for box in list(self.browsers):
            self._offer(box)

    def publish_text(self, topic: str, text: str) -> None:
        """The newest `text` of the side topic `topic` to every browser (and to each that connects later)."""
        self.texts[topic] = json.dumps({"type": "text", "topic": topic, "data": text})
        for box in list(self.browsers):
            box.put(self.texts[topic], 0, key=f"text:{topic}")

    def _offer(self, box: Outbox) -> None:
        if self.glb is not None:
            box.put((self.header, self.glb), len(self.glb), key="mesh")
            self.sent += 1

    def _authorised(self, request: Request) -> bool:
        if not self.token:
            return True
        given = parse_qs(urlsplit(request.path).query).get("token", [""])[0]
        return hmac.compare_digest(given.encode(), self.token.encode())

    def _response(self, status: int, reason: str, body: bytes, ctype: str) -> Response:
        headers = Headers([("Content-Type", ctype), ("Content-Length", str(len(body))), ("Connection", "close"),
                           *SECURITY_HEADERS])
        return Response(status, reason, headers, body)

    def _http(self, connection: ServerConnection, request: Request) -> Response | None:
        """Route a request: static files and the GLB answered here; None lets /ws become a WebSocket."""
        path = urlsplit(request.path).path
        if path in STATIC:
            name, ctype = STATIC[path]
            return self._response(200, "OK", self.files[name], ctype)
        if path not in ("/ws", "/mesh.glb"):
            return self._response(404, "Not Found", b"not found\n", "text/plain; charset=utf-8")
        if not self._authorised(request):
            log.warning("viewer: refused %s without the right token", path)
            return self._response(403, "Forbidden", b"wrong or missing token\n", "text/plain; charset=utf-8")
        if path == "/mesh.glb":
            if self.glb is None:
                return self._response(503, "Service Unavailable", b"no mesh yet\n", "text/plain; charset=utf-8")
            return self._response(200, "OK", self.glb, "model/gltf-binary")
        origin = request.headers.get("Origin")
        if origin is not None and urlsplit(origin).netloc != request.headers.get("Host"):
            log.warning("viewer: refused a WebSocket from a page of another origin (%s)", origin)
            return self._response(403, "Forbidden", b"cross-origin WebSocket refused\n", "text/plain; charset=utf-8")
        return None

    async def _session(self, ws: ServerConnection) -> None:
        if len(self.browsers) >= self.max_browsers:
            log.warning("viewer: refused a browser, already %d (serve.max_clients)", len(self.browsers))
            await ws.close(1013, "too many viewers")
            return
        box = Outbox("latest")
        box.put(json.dumps({"type": "config", "alpha": self.alpha}), 0)
        self._offer(box)
        for topic, frame in self.texts.items():
            box.put(frame, 0, key=f"text:{topic}")
        self.browsers.add(box)
        drain = asyncio.create_task(self._ignore_incoming(ws, box))
        try:
            while (item := await box.get()) is not None:
                if isinstance(item, tuple):
                    await ws.send(item[0])
                    await ws.send(item[1])
                else:
                    await ws.send(item)
        except ConnectionClosed:
            pass
        finally:
            self.browsers.discard(box)
            box.close()
            drain.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await drain

    async def _ignore_incoming(self, ws: ServerConnection, box: Outbox) -> None:
        """Read (and drop) what the page sends, so that a closed socket ends the session."""
        with contextlib.suppress(ConnectionClosed):
            async for _ in ws:
                pass
        box.close()

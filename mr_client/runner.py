"""`limrsf serve`: the mesh to headsets over ROS-TCP-Endpoint (Unity) and WebXR (browsers), optionally watched.

`serve(mesh_path, cfg, ...)` runs until Ctrl-C (or for `duration_s`) and returns a `ServeSummary`;
`on_ready(ServeInfo)` is called once it listens, with the addresses and the warnings to show the user.
`BackgroundServer` runs the same in a thread (tests, the demo, benchmarks) and can publish on demand.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from limrsf.config import Config, ServeConfig
from limrsf.errors import LimrsfError, ServeError
from limrsf.mr_client.glb import encode_glb
from limrsf.mr_client.meshfile import ServedMesh, read_mesh
from limrsf.mr_client.server import MeshServer, all_interfaces

log = logging.getLogger("limrsf.mr_client")


@dataclass(frozen=True)
class ServeInfo:
    """Where the server listens and what it serves; `warnings` are for the user (one line each)."""

    host: str
    port: int
    protocol: str
    topic: str
    marker_topic: str
    web_url: str | None
    mesh: str
    vertices: int
    triangles: int
    blind: int | None
    watch: bool
    warnings: tuple[str, ...]

    def summary_lines(self) -> list[str]:
        blind = "no blind property" if self.blind is None else f"{self.blind:,} blind"
        lines = [f"serving {self.mesh}: {self.vertices:,} vertices, {self.triangles:,} triangles, {blind}",
                 f"  ROS-TCP-Endpoint v0.7.0 ({self.protocol}) on {self.host}:{self.port}: {self.topic} "
                 f"(limrsf_msgs/ColoredMesh), {self.marker_topic} (visualization_msgs/Marker)"]
        if self.web_url:
            lines.append(f"  WebXR viewer: {self.web_url}")
        lines.append("  watching the file for changes; Ctrl-C stops" if self.watch else "  Ctrl-C stops")
        return lines


@dataclass
class ServeSummary:
    info: ServeInfo | None
    seconds: float
    versions: int  # mesh versions published (1 + re-publications)
    rejected_updates: int  # watched file changes that did not read as a mesh (the last good one kept)
    connections: int
    refused: int
    ended: dict[str, int]  # why connections ended
    web_sent: int
    stop_reason: str  # "stopped", "duration", "interrupted"

    def summary_lines(self) -> list[str]:
        return [f"stopped ({self.stop_reason}) after {self.seconds:.0f} s: {self.versions} versions published, "
                f"{self.connections} connections ({self.refused} refused), {self.rejected_updates} rejected file changes"]


@dataclass(frozen=True)
class _Options:
    serve: ServeConfig
    port: int  # 0: any free port
    web_port: int | None  # None: no viewer; 0: any free port
    watch: bool


def resolve_options(cfg: Config, host: str | None, port: int | None, protocol: str | None, topic: str | None,
                    web_port: int | None, watch: bool) -> _Options:
    """cfg.serve with the given values put in (and checked by the config: ConfigError). Port 0 means any free port;
    web_port None takes serve.web_port, whose 0 means no viewer."""
    given = {"host": host, "protocol": protocol, "topic": topic, "port": port or None, "web_port": web_port or None}
    s = dataclasses.replace(cfg.serve, **{k: v for k, v in given.items() if v is not None})
    return _Options(s, s.port if port is None else port,
                    web_port if web_port is not None else (s.web_port or None), watch)


def startup_warnings(s: ServeConfig, web: bool) -> list[str]:
    out = []
    if all_interfaces(s.host):
        out.append(f"listening on all interfaces ({s.host or '*'}): anyone on the network can connect; "
                   "use --host with one address, or 127.0.0.1 and a tunnel")
        if web and not s.web_token:
            out.append("the web viewer has no token (serve.web_token) and is reachable from the network")
    if web and not s.web_certfile and s.host not in ("127.0.0.1", "localhost", "::1"):
        out.append("headset browsers allow WebXR only over HTTPS or on localhost: set serve.web_certfile and "
                   "serve.web_keyfile, or forward the port to the headset's localhost (adb reverse)")
    return out


def _signature(paths: list[Path]) -> tuple:
    """What changes when a file is rewritten in place or replaced: (mtime, size, inode) per path, None if missing."""
    out = []
    for p in paths:
        try:
            st = os.stat(p)
            out.append((st.st_mtime_ns, st.st_size, st.st_ino))
        except OSError:
            out.append(None)
    return tuple(out)


class ServeSession:
    """One run of the server: the TCP side, the viewer, the watcher. Build, then `run(duration_s)` (blocking)."""

    def __init__(self, mesh_path: str | Path, cfg: Config, host: str | None = None, port: int | None = None,
                 protocol: str | None = None, topic: str | None = None, web_port: int | None = None,
                 watch: bool = False, stamp_ns: int | None = None) -> None:
        """`stamp_ns`: the header stamp of the file's first publication (None: the time it is published)."""
        self.opts = resolve_options(cfg, host, port, protocol, topic, web_port, watch)
        self.first_stamp_ns = stamp_ns
        s = self.opts.serve
        self.path = Path(mesh_path)
        self.look = (cfg.mesh.glb_alpha, cfg.mesh.glb_blind_alpha)  # the mesh stage's look, one place to set it
        self.mesh = read_mesh(self.path, *self.look)  # bad input fails before anything binds
        self.tls = None
        if self.opts.web_port is not None:
            from limrsf.mr_client.web import load_static, ssl_context

            load_static()
            self.tls = ssl_context(s.web_certfile, s.web_keyfile)
        self.info: ServeInfo | None = None
        self.tcp: MeshServer | None = None
        self.web = None
        self.rejected_updates = 0
        self.stop_reason = "stopped"
        self.loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._publish_lock: asyncio.Lock | None = None
        self._started = 0.0
        self._seconds = 0.0

    # ---- control (any thread) ---------------------------------------------------------------------------------
    def call(self, coro_fn: Callable[[], Any], timeout_s: float = 30.0) -> Any:
        """Run `coro_fn()` (a coroutine) on the server's loop from another thread; its result."""
        if self.loop is None:
            raise ServeError("the server is not running")
        return asyncio.run_coroutine_threadsafe(coro_fn(), self.loop).result(timeout_s)

    def stop(self) -> None:
        if self.loop is not None and self._stop is not None:
            self.loop.call_soon_threadsafe(self._stop.set)

    # ---- on the loop --------------------------------------------------------------------------------------------
    async def publish(self, mesh: ServedMesh | None = None, stamp_ns: int | None = None) -> int:
        """Publish `mesh` (or the current one again) as a new version to TCP clients, then to the viewer; its header
        stamped `stamp_ns` (default now)."""
        async with self._publish_lock:
            self.mesh = mesh or self.mesh
            m = self.mesh
            version = self.tcp.publish(m, self.opts.serve.frame_id, stamp_ns)
            if self.web is not None:
                glb = m.glb if m.glb is not None else await asyncio.to_thread(encode_glb, m.positions, m.triangles,
                                                                                 m.rgba)
                stamp = self.tcp.latest.msg.header.stamp_ns
                self.web.publish(version, glb, {"stamp_ns": stamp, "vertices": len(m.positions),
                                                "triangles": len(m.triangles)})
            return version

    async def publish_file(self, path: str | Path) -> int:
        s = self.opts.serve
        mesh = await asyncio.to_thread(read_mesh, path, *self.look)
        return await self.publish(mesh)

    async def _watch(self) -> None:
        """Re-publish when the file (or the GLB beside it) changes and then stays unchanged for one interval; a
        change that does not read as a mesh (a file replaced while being written) keeps the last good mesh."""
        paths = [self.path] + ([self.path.with_suffix(".glb")] if self.path.suffix.lower() == ".ply" else [])
        s = self.opts.serve
        last = _signature(paths)
        pending = None
        while True:
            await asyncio.sleep(s.watch_interval_s)
            sig = _signature(paths)
            if sig == last or sig != pending:
                pending = None if sig == last else sig
                continue
            last, pending = sig, None
            try:
                mesh = await asyncio.to_thread(read_mesh, self.path, *self.look)
            except LimrsfError as exc:
                self.rejected_updates += 1
                log.warning("%s; kept the last good mesh (version %d)", exc, self.tcp.stats.published)
                continue
            version = await self.publish(mesh)
            log.info("%s changed: published version %d (%d vertices)", self.path, version, len(mesh.positions))

    async def serve_until_stopped(self, duration_s: float | None,
                                  on_ready: Callable[[ServeInfo], None] | None) -> None:
        self.loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        self._publish_lock = asyncio.Lock()
        s, o = self.opts.serve, self.opts
        self.tcp = MeshServer(s, s.protocol, s.topic)
        tasks: list[asyncio.Task] = []
        try:
            port = await self.tcp.start(s.host, o.port)
            web_url = None
            if o.web_port is not None:
                from limrsf.mr_client.web import WebViewer

                self.web = WebViewer(s.web_token, self.look[0], self.tls, s.max_clients)
                wport = await self.web.start(s.host, o.web_port)
                shown = "localhost" if s.host in ("127.0.0.1", "::1") else (s.host if not all_interfaces(s.host)
                                                                            else "THIS-HOST")
                web_url = f"{'https' if self.tls else 'http'}://{shown}:{wport}/" + (
                    f"?token={s.web_token}" if s.web_token else "")
            await self.publish(stamp_ns=self.first_stamp_ns)
            m = self.mesh
            self.info = ServeInfo(s.host, port, s.protocol, s.topic, f"{s.topic}_marker", web_url, str(self.path),
                                  len(m.positions), len(m.triangles), m.blind, o.watch,
                                  tuple(m.warnings) + tuple(startup_warnings(s, self.web is not None)))
            self._started = time.monotonic()
            if on_ready is not None:
                on_ready(self.info)
            if o.watch:
                tasks.append(asyncio.create_task(self._watch()))
            try:
                await asyncio.wait_for(self._stop.wait(), duration_s)
            except asyncio.TimeoutError:
                self.stop_reason = "duration"
        finally:
            self._seconds = time.monotonic() - self._started if self._started else 0.0
            for t in tasks:
                t.cancel()
            if self.web is not None:
                await self.web.close()
            await self.tcp.close()

    def run(self, duration_s: float | None = None, on_ready: Callable[[ServeInfo], None] | None = None) -> ServeSummary:
        """Serve until stopped (`stop()`, Ctrl-C) or for `duration_s` seconds."""
        try:
            asyncio.run(self.serve_until_stopped(duration_s, on_ready))
        except KeyboardInterrupt:
            self.stop_reason = "interrupted"
        return self.summary()

    def summary(self) -> ServeSummary:
        st = self.tcp.stats if self.tcp is not None else None
        return ServeSummary(self.info, round(self._seconds, 3), st.published if st else 0, self.rejected_updates,
                            st.connections if st else 0, st.refused if st else 0, dict(st.ended) if st else {},
                            self.web.sent if self.web is not None else 0, self.stop_reason)


def serve(mesh_path: str | Path, cfg: Config, host: str | None = None, port: int | None = None,
          protocol: str | None = None, topic: str | None = None, web_port: int | None = None, watch: bool = False,
          duration_s: float | None = None, on_ready: Callable[[ServeInfo], None] | None = None) -> ServeSummary:
    """Serve the mesh at `mesh_path` (PLY from `limrsf mesh`, or GLB) until Ctrl-C or for `duration_s` seconds.

    Defaults come from `cfg.serve`; `port=0` / `web_port=0` take any free port (see `ServeInfo`). InputError for a
    file that is not a mesh, ConfigError for a bad option, ServeError for a port in use.
    """
    return ServeSession(mesh_path, cfg, host, port, protocol, topic, web_port, watch).run(duration_s, on_ready)


@dataclass
class BackgroundServer:
    """`serve` in a thread: `with BackgroundServer(mesh, cfg, port=0) as srv: srv.info.port; srv.republish()`."""

    mesh_path: str | Path
    cfg: Config
    options: dict[str, Any] = field(default_factory=dict)  # host, port, protocol, topic, web_port, watch
    ready_timeout_s: float = 30.0

    def __post_init__(self) -> None:
        self.session = ServeSession(self.mesh_path, self.cfg, **self.options)
        self.info: ServeInfo | None = None
        self.summary: ServeSummary | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="limrsf-serve", daemon=True)

    def _run(self) -> None:
        try:
            self.summary = self.session.run(None, self._on_ready)
        except BaseException as exc:  # handed to the thread that waits in __enter__
            self._error = exc
        finally:
            self._ready.set()

    def _on_ready(self, info: ServeInfo) -> None:
        self.info = info
        self._ready.set()

    def __enter__(self) -> BackgroundServer:
        self._thread.start()
        if not self._ready.wait(self.ready_timeout_s):
            raise ServeError(f"the server did not start within {self.ready_timeout_s:g} s")
        if self._error is not None:
            raise self._error
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stop(self) -> ServeSummary | None:
        self.session.stop()
        self._thread.join(30)
        return self.summary

    def republish(self) -> int:
        """The current mesh again as a new version (stamped now); its version number."""
        return self.session.call(self.session.publish)

    def publish_file(self, path: str | Path) -> int:
        return self.session.call(lambda: self.session.publish_file(path))

    def publish_mesh(self, mesh: ServedMesh, stamp_ns: int | None = None) -> int:
        """`mesh` as a new version stamped `stamp_ns` (default now); its version number."""
        return self.session.call(lambda: self.session.publish(mesh, stamp_ns))

    def publish_string(self, topic: str, text: str) -> None:
        """`text` on the side topic `topic` (std_msgs/String), e.g. the live loop's blind regions; to the WebXR
        viewer's browsers too."""
        async def send() -> None:
            self.session.tcp.publish_string(topic, text)
            if self.session.web is not None:
                self.session.web.publish_text(topic, text)

        self.session.call(send)

    def stats(self) -> dict[str, Any]:
        """The TCP server's counters and clients, read on its loop."""
        async def read() -> dict[str, Any]:
            st = self.session.tcp.stats
            return {**dataclasses.asdict(st), "ended": dict(st.ended), "clients": self.session.tcp.clients,
                    "browsers": len(self.session.web.browsers) if self.session.web else 0}

        return self.session.call(read)

"""The web map's server: one page, its static files, a JSON API and a websocket, on an asyncio event loop of its own
thread (aiohttp), so nothing it does waits on, or makes wait, the control loop.

    GET /                 the page (static/index.html)
    GET /static/...       its scripts and style (shipped in the package: no CDN, no build step)
    GET /api/fleet        the newest frame (web/snapshot.py frame), 503 before the first step
    GET /api/mission      the mission as drawn (paths, towers, aircraft, edges, origin)
    GET /api/timeline     the time slider's entries so far (web/snapshot.py compact)
    GET /api/events       the run's events (events.jsonl)
    GET /api/info         live or replay, complete, the run folder, a message, the tile URL
    GET /ws               a websocket: {"frame", "events"} pushed PUSH_HZ times a second

There is no authentication: bound to anything but loopback, anyone who reaches the port sees the fleet (a warning
is printed; the server never accepts a command).
"""
from __future__ import annotations

import asyncio
import ipaddress
import json
import logging
import threading
from pathlib import Path

log = logging.getLogger("dscvf_gcs.web")

STATIC_DIR = Path(__file__).resolve().parent / "static"
PUSH_HZ = 10.0               # websocket frames a second (the page needs ≥ 5)
DEFAULT_HOST = "127.0.0.1"


class WebAddressError(ValueError):
    """A --web value that is not [HOST:]PORT: one line naming it and the fix."""


def parse_address(text: str) -> tuple[str, int]:
    """'[HOST:]PORT' → (host, port); host defaults to loopback. Port 0 picks a free one."""
    raw = str(text).strip()
    host, _, port_text = raw.rpartition(":")
    host = host.strip("[]") or DEFAULT_HOST
    try:
        port = int(port_text)
    except ValueError:
        raise WebAddressError(f"--web {text!r}: the port is not a number. Fix: give [HOST:]PORT, e.g. --web 8080 "
                              "or --web 127.0.0.1:8080") from None
    if not 0 <= port <= 65535:
        raise WebAddressError(f"--web {text!r}: port {port} is outside 0..65535. Fix: e.g. --web 8080")
    return host, port


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def exposure_warning(host: str, port: int) -> str | None:
    """The line printed when the map is served beyond this host (no authentication)."""
    if is_loopback(host):
        return None
    return (f"dscvf-gcs: WARNING: the web map on {host}:{port} has no authentication: anyone who can reach this "
            "address sees the fleet's positions. Fix: bind to 127.0.0.1 and tunnel (ssh -L), unless that is intended")


def _json(data) -> str:
    return json.dumps(data, separators=(",", ":"), allow_nan=False)


class WebServer:
    """`with WebServer(source, host, port): ...` — started on entry (the bound port in `.port`), stopped on exit.
    source: LiveSource (web/live.py) or ReplaySource (web/replay.py)."""

    def __init__(self, source, host: str = DEFAULT_HOST, port: int = 0, push_hz: float = PUSH_HZ,
                 tiles_url: str | None = None):
        self.source = source
        self.host, self.port = host, int(port)
        self.push_period_s = 1.0 / float(push_hz)
        self.tiles_url = tiles_url
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._runner = None
        self._stopping: asyncio.Event | None = None
        self.frames_pushed = 0

    # -- life cycle (caller's thread) -----------------------------------------------------------------------------
    def start(self, timeout_s: float = 10.0) -> "WebServer":
        self._thread = threading.Thread(target=self._run, name="web-map", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise OSError(f"the web map did not start on {self.host}:{self.port} within {timeout_s:.0f} s")
        if self._error is not None:
            err = self._error
            raise OSError(f"--web {self.host}:{self.port}: cannot serve there "
                          f"({getattr(err, 'strerror', None) or err}). Fix: choose a free port, or a local address "
                          "of this host") from None
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        loop = self._loop
        if loop is not None and self._stopping is not None and loop.is_running():
            loop.call_soon_threadsafe(self._stopping.set)
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)

    def __enter__(self) -> "WebServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def url(self) -> str:
        host = self.host if ":" not in self.host else f"[{self.host}]"
        return f"http://{host}:{self.port}/"

    # -- the server's thread --------------------------------------------------------------------------------------
    def _run(self) -> None:
        loop = self._loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        try:
            loop.run_until_complete(self._serve())
        except BaseException as exc:          # noqa: BLE001 - reported to start(); the flight goes on without it
            if not self._ready.is_set():
                self._error = exc
                self._ready.set()
            else:
                log.error("web map stopped: %s: %s", type(exc).__name__, exc)
        finally:
            loop.close()

    async def _serve(self) -> None:
        from aiohttp import web

        self._stopping = asyncio.Event()
        app = web.Application()
        app.router.add_get("/", self._index)
        app.router.add_get("/api/fleet", self._fleet)
        app.router.add_get("/api/mission", self._mission)
        app.router.add_get("/api/timeline", self._timeline)
        app.router.add_get("/api/events", self._events)
        app.router.add_get("/api/info", self._info)
        app.router.add_get("/ws", self._ws)
        app.router.add_static("/static/", STATIC_DIR, show_index=False)
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port, reuse_address=True)
        await site.start()
        sockets = getattr(site._server, "sockets", None) or []
        if sockets:
            self.port = int(sockets[0].getsockname()[1])
        self._ready.set()
        sampler = asyncio.ensure_future(self._sample())
        try:
            await self._stopping.wait()
        finally:
            sampler.cancel()
            await self._runner.cleanup()

    async def _sample(self) -> None:
        """Build each new frame (and so the timeline) whether or not a page is open: the slider of a page opened
        late covers the flight from its start."""
        while True:
            if self.source.live:
                try:
                    self.source.latest()
                except Exception as exc:       # noqa: BLE001 - a bad frame must not stop the server
                    log.error("web map frame failed: %s: %s", type(exc).__name__, exc)
            await asyncio.sleep(self.push_period_s)

    # -- handlers -------------------------------------------------------------------------------------------------
    async def _index(self, request):
        from aiohttp import web
        return web.FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-cache"})

    def _response(self, data, status: int = 200):
        from aiohttp import web
        resp = web.Response(text=_json(data), status=status, content_type="application/json",
                            headers={"Cache-Control": "no-store"})
        return resp

    async def _fleet(self, request):
        fr = self.source.latest()
        if fr is None:
            return self._response({"error": "no step yet: the aircraft are not engaged"}, status=503)
        return self._response(fr)

    async def _mission(self, request):
        return self._response(self.source.mission())

    async def _timeline(self, request):
        resp = self._response({"entries": self.source.timeline()})
        resp.enable_compression()
        return resp

    async def _events(self, request):
        return self._response({"events": self.source.recent_events()})

    async def _info(self, request):
        info = dict(self.source.info())
        info["tiles_url"] = self.tiles_url
        info["push_hz"] = round(1.0 / self.push_period_s, 3)
        return self._response(info)

    async def _ws(self, request):
        from aiohttp import WSMsgType, web
        ws = web.WebSocketResponse(heartbeat=10.0)
        await ws.prepare(request)
        sent_events = len(self.source.recent_events()) if self.source.live else 0
        last_t = None

        async def pusher():
            nonlocal sent_events, last_t
            while not ws.closed:
                fr = self.source.latest() if self.source.live else None
                events = self.source.recent_events() if self.source.live else []
                new_events = events[sent_events:] if len(events) >= sent_events else events
                sent_events = len(events)
                msg = {"frame": fr, "events": new_events[-50:], "fresh": fr is not None and fr["t_s"] != last_t}
                last_t = fr["t_s"] if fr is not None else last_t
                await ws.send_str(_json(msg))
                self.frames_pushed += 1
                await asyncio.sleep(self.push_period_s)

        task = asyncio.ensure_future(pusher())
        try:
            async for msg in ws:                 # the page sends nothing that matters; a close ends the loop
                if msg.type in (WSMsgType.ERROR, WSMsgType.CLOSE):
                    break
        finally:
            task.cancel()
            try:
                await task
            except (asyncio.CancelledError, ConnectionError, RuntimeError):
                pass
        return ws

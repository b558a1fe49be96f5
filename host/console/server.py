"""The console's web server: the page, its WebSocket, and the relay between browsers and the rig.

Every browser gets a snapshot when it connects (link state, latest health, the plots' history,
recent events and commands, the newest previews), then everything as it comes. A browser's
command is validated here with the rig's own protocol (protocol/control.py), forwarded over the
one rig link, and its reply (the rig's result, or its reason for refusing) goes back to that
browser; every browser sees the command log. Previews are dropped for a browser that cannot keep
up; nothing else is.
"""

from __future__ import annotations

import asyncio
import collections
import hmac
import ipaddress
import json
import logging
import time
from pathlib import Path
from urllib.parse import urlsplit

from aiohttp import WSMsgType, web

from protocol import control

from .history import History, health_points
from .riglink import RigLink, RigUnreachable

log = logging.getLogger(__name__)

STATIC = Path(__file__).parent / "static"
COOKIE = "phenorig_console"
BROWSER_QUEUE = 64  # messages waiting for one browser before its previews are dropped


def _loopback_host(host_header: str) -> bool:
    """A Host header (name[:port], [v6]:port) that names this machine's loopback."""
    name = host_header.rsplit("]", 1)[0].lstrip("[") if host_header.startswith("[") else host_header.split(":")[0]
    if name.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False


class Browser:
    def __init__(self, ws: web.WebSocketResponse):
        self.ws = ws
        self.queue: asyncio.Queue = asyncio.Queue(maxsize=BROWSER_QUEUE)
        self.dropped_previews = 0

    def offer(self, text: str, droppable: bool) -> None:
        if droppable and self.queue.qsize() >= BROWSER_QUEUE // 2:
            self.dropped_previews += 1
            return
        try:
            self.queue.put_nowait(text)
        except asyncio.QueueFull:  # a browser that stopped reading: it gets a fresh snapshot if it comes back
            asyncio.get_running_loop().create_task(self.ws.close())

    async def pump(self) -> None:
        while True:
            text = await self.queue.get()
            await self.ws.send_str(text)


class Console:
    """The state the page shows, fed by the rig link; the live rerun stream hangs off it."""

    def __init__(self, rig_url: str, token: str | None, page_token: str | None = None, live=None,
                 viewer_url: str | None = None, history_s: float = 600.0):
        self.page_token = page_token
        self.link = RigLink(rig_url, token, self._on_rig_message, self._on_link_state)
        self.history = History(history_s)
        self.health: dict | None = None
        self.hello: dict | None = None
        self.calibration: dict | None = None
        self.events: collections.deque = collections.deque(maxlen=200)
        self._event_keys: set = set()
        self.commands: collections.deque = collections.deque(maxlen=100)
        self.previews: dict[str, dict] = {}
        self.browsers: set[Browser] = set()
        self.live = live  # host.console.livefeed.LiveFeed or None
        self.viewer_url = viewer_url

    # -- rig side ------------------------------------------------------------------------------
    async def _on_link_state(self, state: dict) -> None:
        if not state["connected"] and self.history.series:
            self._broadcast({"type": "points", "points": self.history.gap()})
        self._broadcast({"type": "link", "link": state})

    async def _on_rig_message(self, msg: dict) -> None:
        kind = msg.get("type")
        if kind == "reply":  # the link's own requests on connect
            if msg.get("ok"):
                if msg["cmd"] == "hello":
                    self.hello = msg["result"]
                    self._broadcast({"type": "hello", "hello": self.hello})
                elif msg["cmd"] == "calibration":
                    self.calibration = msg["result"].get("calibration")
                    if self.live is not None:
                        self.live.set_calibration(self.calibration)
                elif msg["cmd"] == "status":
                    await self._on_rig_message({"type": "health", **msg["result"]})
            return
        if kind == "health":
            health = {k: v for k, v in msg.items() if k != "type"}
            self.health = health
            points = self.history.add(health_points(health))
            self._broadcast({"type": "health", "health": health, "points": points})
            if self.live is not None:
                self.live.health(health)
        elif kind == "preview":
            self.previews[msg["camera"]] = msg
            self._broadcast(msg, droppable=True)
            if self.live is not None:
                self.live.preview(msg)
        elif kind == "event":
            key = (msg.get("seq"), msg.get("time"))
            if key in self._event_keys:  # a reconnect replays the logger's recent events
                return
            self._event_keys.add(key)
            if len(self._event_keys) > 1000:
                self._event_keys = {(e.get("seq"), e.get("time")) for e in self.events}
            self.events.append(msg)
            self._broadcast(msg)
            if self.live is not None:
                self.live.event(msg)

    # -- browser side --------------------------------------------------------------------------
    def _broadcast(self, msg: dict, droppable: bool = False) -> None:
        if not self.browsers:
            return
        text = json.dumps(msg)
        for b in list(self.browsers):
            b.offer(text, droppable)

    def snapshot(self) -> dict:
        return {"type": "snapshot", "link": self.link.state, "hello": self.hello, "health": self.health,
                "history": self.history.snapshot(), "window_s": self.history.window_s,
                "events": list(self.events)[-50:], "commands": list(self.commands)[-30:],
                "previews": self.previews, "viewer_url": self.viewer_url,
                "has_calibration": self.calibration is not None}

    async def command(self, text: str) -> dict:
        """One browser request -> the reply the browser gets (also logged for every browser)."""
        try:
            req = control.parse_request(text)
        except control.ProtocolError as e:  # never sent; logged like a refusal of the rig
            try:
                raw = json.loads(text)
            except (ValueError, RecursionError):
                raw = {}
            raw = raw if isinstance(raw, dict) else {}
            entry = {"time": time.time(), "cmd": str(raw.get("cmd", "?"))[:40], "args": {}, "ok": False,
                     "result": None, "error": str(e)}
            self.commands.append(entry)
            self._broadcast({"type": "command", "entry": entry})
            return {"type": "reply", "id": e.request_id, "ok": False, "error": str(e)}
        entry = {"time": time.time(), "cmd": req["cmd"], "args": req["args"]}
        try:
            reply = await self.link.request(req["cmd"], req["args"])
        except RigUnreachable as e:
            reply = {"ok": False, "error": f"{req['cmd']}: not sent: {e}"}
        entry.update(ok=bool(reply.get("ok")), result=reply.get("result"), error=reply.get("error"))
        self.commands.append(entry)
        self._broadcast({"type": "command", "entry": entry})
        return {"type": "reply", "id": req["id"], "cmd": req["cmd"], "ok": entry["ok"],
                "result": entry["result"], "error": entry["error"]}

    # -- aiohttp -------------------------------------------------------------------------------
    def refusal(self, request: web.Request, hint: str = "a valid token is required") -> web.Response | None:
        """Why this request may not see the page or drive the rig (a response to send), or None."""
        if self.page_token is None:
            # no token on loopback: only a loopback Host, so a site whose name is made to resolve to
            # 127.0.0.1 (DNS rebinding) can neither read the state nor pass the origin check
            if _loopback_host(request.host):
                return None
            return web.Response(status=403, text=f"phenorig console: open it as http://127.0.0.1:PORT/, "
                                f"not as {request.host}\n")
        given = request.cookies.get(COOKIE, "")
        auth = request.headers.get("Authorization", "")
        if auth.startswith("Bearer "):
            given = auth[len("Bearer "):]
        if hmac.compare_digest(given.encode(), self.page_token.encode()):
            return None
        return web.Response(status=401, text=f"phenorig console: {hint}\n")

    def attach_live(self, live, viewer_url: str | None = None) -> None:
        """The live rerun feed, started once the page is served (it may come after the calibration)."""
        self.live, self.viewer_url = live, viewer_url
        if self.calibration is not None:
            live.set_calibration(self.calibration)

    async def page(self, request: web.Request) -> web.StreamResponse:
        token = request.query.get("token")
        if self.page_token is not None and token is not None:
            if not hmac.compare_digest(token.encode(), self.page_token.encode()):
                return web.Response(status=401, text="phenorig console: wrong token\n")
            resp = web.Response(status=302, headers={"Location": "/"})  # the token leaves the address bar
            resp.set_cookie(COOKIE, token, httponly=True, samesite="Strict", max_age=30 * 86400)
            return resp
        refused = self.refusal(request, "open this page once as http://HOST:PORT/?token=TOKEN (the --token)")
        if refused is not None:
            return refused
        return web.FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def websocket(self, request: web.Request) -> web.StreamResponse:
        refused = self.refusal(request)
        if refused is not None:
            return refused
        origin = request.headers.get("Origin")
        if origin is not None and urlsplit(origin).netloc != request.host:
            # another site open in the operator's browser must not drive the rig through this page
            return web.Response(status=403, text="phenorig console: cross-origin WebSocket refused\n")
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=1 << 20)
        await ws.prepare(request)
        browser = Browser(ws)
        await ws.send_str(json.dumps(self.snapshot()))
        self.browsers.add(browser)
        pump = asyncio.get_running_loop().create_task(browser.pump())
        try:
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                asyncio.get_running_loop().create_task(self._answer(browser, msg.data))
        finally:
            self.browsers.discard(browser)
            pump.cancel()
        return ws

    async def _answer(self, browser: Browser, text: str) -> None:
        reply = await self.command(text)
        browser.offer(json.dumps(reply), droppable=False)

    async def state(self, request: web.Request) -> web.StreamResponse:
        """The snapshot as JSON (scripts, tests)."""
        refused = self.refusal(request)
        if refused is not None:
            return refused
        return web.json_response(self.snapshot())

    def app(self) -> web.Application:
        app = web.Application()
        app.router.add_get("/", self.page)
        app.router.add_get("/ws", self.websocket)
        app.router.add_get("/state.json", self.state)
        app.router.add_static("/static/", STATIC, show_index=False)
        app.on_startup.append(self._startup)
        app.on_cleanup.append(self._cleanup)
        return app

    async def _startup(self, app) -> None:
        self.link.start()

    async def _cleanup(self, app) -> None:
        await self.link.close()
        if self.live is not None:
            self.live.close()

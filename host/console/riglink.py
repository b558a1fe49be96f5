"""The console's one WebSocket link to the rig's logger (protocol/control.py), kept alive.

It connects, says hello, subscribes to health and previews and asks for the calibration; every
telemetry message goes to `on_message`. When the rig drops off (closed socket, no pong, or no
health for HEALTH_SILENCE_S) the link says so through `on_state`, fails the requests in flight
with that reason, and reconnects with exponential backoff (0.5 s doubling to 10 s), forever:
the rig records on its own, the console only watches and asks.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from typing import Awaitable, Callable

import aiohttp

log = logging.getLogger(__name__)

BACKOFF_S = (0.5, 10.0)
HEALTH_SILENCE_S = 6.0  # the logger sends health once a second
REQUEST_TIMEOUT_S = 40.0  # longer than the logger's own waits (a session start waits up to 30 s)


class RigUnreachable(Exception):
    """A request that could not reach the rig; the message says why (for the operator)."""


class RigLink:
    def __init__(self, url: str, token: str | None, on_message: Callable[[dict], Awaitable[None] | None],
                 on_state: Callable[[dict], Awaitable[None] | None]):
        self.url, self.token = url, token
        self.on_message, self.on_state = on_message, on_state
        self.state = {"connected": False, "url": url, "error": "connecting", "attempts": 0,
                      "since": time.time(), "retry_at": None}
        self._ws: aiohttp.ClientWebSocketResponse | None = None
        self._pending: dict[int, asyncio.Future] = {}
        self._next_id = 0
        self._task: asyncio.Task | None = None
        self._session: aiohttp.ClientSession | None = None
        self._closing = False

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self._run(), name="rig-link")

    async def close(self) -> None:
        self._closing = True
        if self._task is not None:
            self._task.cancel()
            try:
                await asyncio.wait_for(self._task, 5.0)
            except (asyncio.CancelledError, asyncio.TimeoutError, Exception):
                pass
        if self._session is not None:
            await self._session.close()

    async def _emit(self, fn, arg) -> None:
        try:
            r = fn(arg)
            if asyncio.iscoroutine(r):
                await r
        except Exception:
            log.exception("console: handler failed")

    async def _set_state(self, **changes) -> None:
        self.state = {**self.state, **changes}
        await self._emit(self.on_state, dict(self.state))

    async def _run(self) -> None:
        self._session = aiohttp.ClientSession()
        delay = BACKOFF_S[0]
        headers = {"Authorization": f"Bearer {self.token}"} if self.token else {}
        while not self._closing:
            reason = None
            try:
                async with self._session.ws_connect(self.url, headers=headers, heartbeat=3.0, autoping=True,
                                                    timeout=aiohttp.ClientWSTimeout(ws_close=2.0),
                                                    max_msg_size=8 << 20) as ws:
                    self._ws = ws
                    delay = BACKOFF_S[0]
                    await self._set_state(connected=True, error=None, since=time.time(), retry_at=None,
                                          attempts=0)
                    reason = await self._serve(ws)
            except aiohttp.WSServerHandshakeError as e:
                reason = ("the rig refused the console's token (give the rig's token with --token)"
                          if e.status == 401 else f"the rig answered HTTP {e.status}")
            except (aiohttp.ClientError, OSError, asyncio.TimeoutError) as e:
                reason = f"cannot reach the rig at {self.url} ({type(e).__name__}: {e})" if str(e) else \
                    f"cannot reach the rig at {self.url} ({type(e).__name__})"
            finally:
                self._ws = None
                self._fail_pending(reason or "the link to the rig was lost")
            if self._closing:
                return
            was = self.state["connected"]
            await self._set_state(connected=False, error=reason or "the link to the rig was lost",
                                  since=time.time() if was else self.state["since"],
                                  attempts=self.state["attempts"] + 1, retry_at=time.time() + delay)
            await asyncio.sleep(delay)
            delay = min(delay * 2, BACKOFF_S[1])

    async def _serve(self, ws) -> str:
        """Greet, subscribe, then read until the link ends; returns why it ended."""
        reader = asyncio.get_running_loop().create_task(self._read(ws))
        try:
            for cmd, args in (("hello", {}), ("calibration", {}), ("status", {}),
                              ("subscribe", {"health": True, "preview": True})):
                reply = await self.request(cmd, args, timeout_s=10.0)
                await self._emit(self.on_message, {"type": "reply", "cmd": cmd, **reply})
            return await reader
        except RigUnreachable as e:
            reader.cancel()
            return str(e)
        finally:
            if not reader.done():
                reader.cancel()

    async def _read(self, ws) -> str:
        last_health = time.monotonic()
        while True:
            try:
                msg = await ws.receive(timeout=1.0)
            except asyncio.TimeoutError:
                if time.monotonic() - last_health > HEALTH_SILENCE_S:
                    await ws.close()
                    return f"the rig sent nothing for {HEALTH_SILENCE_S:g} s"
                continue
            if msg.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED, aiohttp.WSMsgType.CLOSING):
                return "the rig closed the link"
            if msg.type == aiohttp.WSMsgType.ERROR:
                return f"the link to the rig failed ({ws.exception()})"
            if msg.type != aiohttp.WSMsgType.TEXT:
                continue
            try:
                data = json.loads(msg.data)
            except ValueError:
                log.warning("console: the rig sent something that is not JSON")
                continue
            if data.get("type") == "health":
                last_health = time.monotonic()
            if "id" in data and data["id"] in self._pending:
                fut = self._pending.pop(data["id"])
                if not fut.done():
                    fut.set_result(data)
                continue
            await self._emit(self.on_message, data)

    def _fail_pending(self, reason: str) -> None:
        for fut in self._pending.values():
            if not fut.done():
                fut.set_exception(RigUnreachable(reason))
        self._pending.clear()

    # -- requests ----------------------------------------------------------------------------
    async def request(self, cmd: str, args: dict | None = None, timeout_s: float = REQUEST_TIMEOUT_S) -> dict:
        """The rig's reply {"ok", "result" | "error"}; RigUnreachable when there is no link or it broke."""
        ws = self._ws
        if ws is None or ws.closed:
            raise RigUnreachable(f"the rig is not connected ({self.state.get('error') or 'connecting'})")
        self._next_id += 1
        req_id = self._next_id
        fut = asyncio.get_running_loop().create_future()
        self._pending[req_id] = fut
        try:
            await ws.send_str(json.dumps({"id": req_id, "cmd": cmd, "args": args or {}}))
            return await asyncio.wait_for(fut, timeout_s)
        except asyncio.TimeoutError:
            raise RigUnreachable(f"the rig did not answer {cmd} within {timeout_s:g} s") from None
        except (aiohttp.ClientError, ConnectionError, RuntimeError) as e:
            raise RigUnreachable(f"the link to the rig failed while sending {cmd} ({e})") from None
        finally:
            self._pending.pop(req_id, None)

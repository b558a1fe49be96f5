"""The logger's control and telemetry endpoint: protocol/control.py over a WebSocket.

Bound to 127.0.0.1:7400 unless configured; any other address needs a token.
Each connection runs on its own thread (websockets' threading server): it
reads requests, validates them against the protocol, hands them to the
service, and replies; a subscriber also gets health once a second and live
previews. A malformed or unauthenticated request gets a clear refusal and
never reaches the rig; so does a browser (a request with an Origin header).
"""

from __future__ import annotations

import hmac
import ipaddress
import logging
import socket
import threading
import time
from http import HTTPStatus
from urllib.parse import parse_qs, urlsplit

from websockets.exceptions import ConnectionClosed
from websockets.sync.server import serve

from protocol import control
from protocol.errors import UserError

log = logging.getLogger(__name__)


class EndpointConfigError(UserError, ValueError):
    """An endpoint that would be open to the network without a token."""


class CommandRefused(UserError):
    """The rig refused a valid command (wrong state, device fault): the reason goes to the operator."""


def is_loopback(host: str) -> bool:
    """localhost, 127.0.0.0/8 or ::1 (also written [::1], as in a URL)."""
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if host in ("localhost",):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class ControlServer:
    def __init__(self, service, host: str = "127.0.0.1", port: int = control.DEFAULT_PORT,
                 token: str | None = None, health_period_s: float = 1.0, preview_period_s: float = 0.5):
        if not is_loopback(host) and not token:
            raise EndpointConfigError(f"binding the control endpoint to {host} needs a token (--token or "
                                      "PHENORIG_TOKEN): anyone on that network could drive the rig")
        self.service = service
        self.host, self.port, self.token = host, port, token
        self.health_period_s, self.preview_period_s = health_period_s, preview_period_s
        self._server = None
        self._thread: threading.Thread | None = None
        self.refused = 0  # malformed, unauthenticated or refused requests

    # -- lifecycle ----------------------------------------------------------
    def start(self) -> "ControlServer":
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET  # create_server's default is IPv4 only
        self._server = serve(self._handle, self.host, self.port, process_request=self._authenticate,
                             max_size=64 * 1024, compression=None, family=family)
        self.port = self._server.socket.getsockname()[1]  # port 0 picks a free one (tests)
        self._thread = threading.Thread(target=self._server.serve_forever, name="control-endpoint", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._thread.join(timeout=5)
            self._server = None

    @property
    def url(self) -> str:
        return f"ws://[{self.host}]:{self.port}/" if ":" in self.host else f"ws://{self.host}:{self.port}/"

    # -- connection handling ------------------------------------------------
    def _authenticate(self, connection, request):
        if request.headers.get("Origin") is not None:
            # only browsers send an Origin, and no page may talk to the rig directly (WebSockets are not
            # bound by the same-origin policy: any site open on the rig computer could drive it)
            self.refused += 1
            return connection.respond(HTTPStatus.FORBIDDEN, "phenorig logger: browsers go through "
                                      "`phenorig console`, not to this endpoint\n")
        if self.token is None:
            return None
        given = parse_qs(urlsplit(request.path).query).get("token", [""])[0]
        auth = request.headers.get("Authorization", "")
        if auth.startswith("Bearer "):
            given = auth[len("Bearer "):]
        if not hmac.compare_digest(given.encode(), self.token.encode()):
            self.refused += 1
            return connection.respond(HTTPStatus.UNAUTHORIZED, "phenorig logger: a valid token is required\n")
        return None

    def _handle(self, conn) -> None:
        subscription = {"health": False, "preview": False}
        pusher = threading.Thread(target=self._push, args=(conn, subscription), daemon=True)
        pusher.start()
        try:
            for text in conn:
                conn.send(self._answer(text, subscription))
        except ConnectionClosed:
            pass
        finally:
            subscription["closed"] = True

    def _answer(self, text, subscription: dict) -> str:
        try:
            req = control.parse_request(text)
        except control.ProtocolError as e:
            self.refused += 1
            return control.reply_error(e.request_id, str(e))
        cmd, args = req["cmd"], req["args"]
        try:
            if cmd == "subscribe":
                subscription.update(health=args.get("health", True), preview=args.get("preview", False))
                return control.reply_ok(req["id"], {"subscribed": {k: v for k, v in subscription.items()
                                                                   if k in ("health", "preview")}})
            return control.reply_ok(req["id"], self.service.command(cmd, args))
        except UserError as e:  # the rig's reason: wrong state, device fault, invalid setting
            self.refused += 1
            return control.reply_error(req["id"], f"{cmd}: {e}")
        except Exception as e:  # a bug must not take the endpoint down; it is logged with its traceback
            log.exception("command %s failed", cmd)
            return control.reply_error(req["id"], f"{cmd}: internal error ({type(e).__name__}: {e})")

    def _push(self, conn, subscription: dict) -> None:
        """Health once a period and previews when new, for as long as the connection lives."""
        last_health = 0.0
        last_preview_seq: dict[str, int] = {}
        while not subscription.get("closed"):
            now = time.monotonic()
            try:
                if subscription["health"] and now - last_health >= self.health_period_s:
                    conn.send(control.telemetry("health", **self.service.health()))
                    last_health = now
                if subscription["preview"]:
                    for p in self.service.previews():
                        if last_preview_seq.get(p["camera"]) != p["sequence"]:
                            conn.send(control.telemetry("preview", **p))
                            last_preview_seq[p["camera"]] = p["sequence"]
                for event in self.service.events_since(subscription):
                    conn.send(control.telemetry("event", **event))
            except ConnectionClosed:
                return
            except Exception:
                log.exception("telemetry push failed")
            time.sleep(min(self.health_period_s, self.preview_period_s) / 4)

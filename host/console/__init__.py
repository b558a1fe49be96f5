"""`phenorig console --rig HOST[:PORT]`: the operator's web page for one rig, and its live 3D view.

The console runs on the operator's laptop (or on the rig computer itself) and serves a page at
http://127.0.0.1:7480/ that any browser opens, a tablet's included: nothing to install there.
It keeps one link to the rig's logger and relays it; the rig records whatever happens to the
console or the network. The page lives in static/ (plain HTML, JS and CSS, nothing fetched
from the internet). See docs/console.md.
"""

from __future__ import annotations

import asyncio
import ipaddress
import logging
import os
import signal

from protocol import control
from protocol.errors import UserError

DEFAULT_BIND = "127.0.0.1:7480"
WEB_VIEWER_PORT = 9090
GRPC_PORT = 9876


class ConsoleConfigError(UserError, ValueError):
    """A console that cannot start as asked (bad address, open to the network without a token)."""


def _is_loopback(host: str) -> bool:
    """As the logger's endpoint decides it (host/ does not import device/)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def parse_host_port(text: str, default_port: int, what: str) -> tuple[str, int]:
    """HOST[:PORT] (IPv6 as [::1]:PORT) -> (host, port); ConsoleConfigError naming the option."""
    text = (text or "").strip()
    if text.startswith("["):
        host, _, rest = text[1:].partition("]")
        port = rest[1:] if rest.startswith(":") else ""
    elif text.count(":") == 1:
        host, _, port = text.partition(":")
    else:
        host, port = text, ""
    if not host or (port and (not port.isdigit() or not 0 <= int(port) <= 65535)):
        raise ConsoleConfigError(f"{what} must be HOST[:PORT], e.g. 127.0.0.1:{default_port}, got {text!r}")
    return host, int(port) if port else default_port


def rig_url(host: str, port: int) -> str:
    return f"ws://[{host}]:{port}/" if ":" in host else f"ws://{host}:{port}/"


def start_live(bind_host: str = "127.0.0.1"):
    """The live rerun sink: a native viewer where there is a display, else rerun's web viewer
    bound where the page is (it has no token: off loopback, anyone who reaches it sees the
    stream; it cannot drive the rig). (LiveFeed, viewer URL or None)."""
    from ..live import LiveRecording
    from .livefeed import LiveFeed

    log = logging.getLogger(__name__)
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return LiveFeed(LiveRecording.spawn_viewer()), None
    live, url = LiveRecording.web_viewer(WEB_VIEWER_PORT, GRPC_PORT, bind=bind_host)
    log.info("console: rerun's web viewer is at %s", url)
    if not _is_loopback(bind_host):
        log.warning("console: rerun's web viewer on %s has no token: anyone there can watch the stream", bind_host)
    return LiveFeed(live), url


def main(args) -> int:
    """Serve the page until Ctrl-C or SIGTERM."""
    from aiohttp import web

    from .server import Console

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    token = args.token or os.environ.get("PHENORIG_TOKEN") or None
    rig_host, rig_port = parse_host_port(args.rig, control.DEFAULT_PORT, "--rig")
    host, port = parse_host_port(args.bind or DEFAULT_BIND, 7480, "--bind")
    if not _is_loopback(host) and not token:
        raise ConsoleConfigError(f"serving the console on {host} needs a token (--token or PHENORIG_TOKEN): "
                                 "anyone on that network could drive the rig")
    console = Console(rig_url(rig_host, rig_port), token, page_token=None if _is_loopback(host) else token)

    async def serve():
        runner = web.AppRunner(console.app(), access_log=None)
        await runner.setup()
        site = web.TCPSite(runner, host, port)
        try:
            await site.start()
        except OSError as e:
            await runner.cleanup()
            raise ConsoleConfigError(f"cannot serve the console on {host}:{port} ({e.strerror or e})") from None
        if not args.no_viewer:  # after the page has its port: a console that cannot start leaves no viewer
            try:
                console.attach_live(*await asyncio.to_thread(start_live, host))
            except Exception as e:  # the page matters more than the 3D view: go on without it, saying why
                logging.getLogger(__name__).warning("console: no live 3D view (%s); the page works without it",
                                                    str(e) or type(e).__name__)
        shown = f"http://{host}:{port}/" + ("?token=..." if console.page_token else "")
        print(f"phenorig console: {shown} (rig {console.link.url})", flush=True)
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        try:
            await stop.wait()
        finally:
            await runner.cleanup()

    asyncio.run(serve())
    print("phenorig console: stopped", flush=True)
    return 0

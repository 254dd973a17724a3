"""The viz server's door: a WebSocket relay (aiohttp) that lets in only allowed Origins.

foxglove-sdk's server takes any WebSocket and cannot look at the handshake's Origin header.
Browsers let any page open a WebSocket to 127.0.0.1 and say where it came from only in
Origin, so a page of another site open in the operator's browser could read the whole bus
from it. The SDK's server therefore listens on an ephemeral loopback port of its own, and this
gate listens on the viz port: a handshake whose Origin is not allowed gets 403 (counted and
logged); an allowed one is relayed, frame by frame and with its subprotocol, both ways. The
hop to the SDK's port is TLS with a certificate of this run only (internal_tls.py), so a page
that finds that port by scanning cannot open it either.

Allowed: no Origin at all (a native client: Foxglove's or Lichtblick's desktop app, a script)
and the origins listed (``allowed_origins``; by default Foxglove's web app). ``null`` (a
sandboxed frame, a file opened in a browser) is not.
"""

from __future__ import annotations

import asyncio
import logging
import ssl
import threading
from collections.abc import Callable

import aiohttp
from aiohttp import WSMsgType, web

DEFAULT_ALLOWED = ("https://app.foxglove.dev",)
_log = logging.getLogger(__name__)


def origin_allowed(origin: str | None, allowed: tuple[str, ...]) -> bool:
    """Whether a handshake with this Origin header may open (module docstring)."""
    return origin is None or origin in allowed


async def _pump(source, sink) -> None:
    async for msg in source:
        if msg.type == WSMsgType.TEXT:
            await sink.send_str(msg.data)
        elif msg.type == WSMsgType.BINARY:
            await sink.send_bytes(msg.data)
        else:
            break


class OriginGate:
    """The relay of the module docstring, on its own thread and event loop."""

    def __init__(self, host: str, port: int, upstream_port: int, allowed: tuple[str, ...],
                 on_refused: Callable[[str | None], None] = lambda origin: None,
                 upstream_tls: ssl.SSLContext | None = None) -> None:
        self.host, self.port, self.upstream_port = host, port, upstream_port
        self.upstream_tls = upstream_tls
        self.allowed = tuple(allowed)
        self.on_refused = on_refused
        self.refused = 0
        self.relayed = 0
        self._loop = asyncio.new_event_loop()
        self._runner: web.AppRunner | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="viz-origin-gate", daemon=True)

    def start(self, timeout_s: float = 5.0) -> int:
        """Listen; returns the port (a free one for 0). OSError if it cannot."""
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise OSError(f"the viz gate did not start within {timeout_s:g} s")
        if self._error is not None:
            raise OSError(str(self._error))
        return self.port

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._listen())
        except BaseException as exc:  # reported by start()
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        self._loop.run_forever()

    async def _listen(self) -> None:
        app = web.Application()
        app.router.add_get("/{tail:.*}", self._handle)
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        self.port = self._runner.addresses[0][1]

    async def _handle(self, request: web.Request) -> web.StreamResponse:
        origin = request.headers.get("Origin")
        if not origin_allowed(origin, self.allowed):
            self.refused += 1
            self.on_refused(origin)
            raise web.HTTPForbidden(text="this page's origin may not open the viz server\n")
        protocols = [p.strip() for p in request.headers.get("Sec-WebSocket-Protocol", "")
                     .split(",") if p.strip()]
        async with aiohttp.ClientSession() as session:
            try:
                scheme = "ws" if self.upstream_tls is None else "wss"
                upstream = await session.ws_connect(
                    f"{scheme}://127.0.0.1:{self.upstream_port}{request.path_qs}",
                    protocols=protocols, max_msg_size=0, autoping=True,
                    ssl=self.upstream_tls if self.upstream_tls is not None else True)
            except aiohttp.ClientError as exc:
                raise web.HTTPBadGateway(text=f"the Foxglove server: {exc}\n") from None
            ws = web.WebSocketResponse(protocols=[upstream.protocol] if upstream.protocol
                                       else (), max_msg_size=0)
            await ws.prepare(request)
            self.relayed += 1
            tasks = [asyncio.ensure_future(_pump(ws, upstream)),
                     asyncio.ensure_future(_pump(upstream, ws))]
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            for task in tasks:
                task.cancel()
            await upstream.close()
            await ws.close()
        return ws

    def stop(self) -> None:
        if not self._thread.is_alive():
            return

        async def shutdown() -> None:
            if self._runner is not None:
                await self._runner.cleanup()
        asyncio.run_coroutine_threadsafe(shutdown(), self._loop).result(timeout=5.0)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=5.0)

"""The hop from the Origin gate to foxglove-sdk's port (services/viz/internal_tls.py): only a
client that trusts this run's certificate opens it; a page's plain or unverified WebSocket
(what a browser would try after scanning the loopback ports) is refused."""

from __future__ import annotations

import asyncio

import aiohttp
import foxglove

from activeteleop.services.viz.internal_tls import make_internal_tls


def test_only_a_client_trusting_this_runs_certificate_opens_the_sdk_port():
    tls = make_internal_tls()
    other = make_internal_tls()
    server = foxglove.start_server(port=0, tls_cert=tls.cert_pem, tls_key=tls.key_pem)
    url = f"127.0.0.1:{server.port}/"

    async def attempt(scheme: str, ssl_context) -> str:
        async with aiohttp.ClientSession() as session:
            try:
                ws = await session.ws_connect(f"{scheme}://{url}", protocols=["foxglove.sdk.v1"],
                                              ssl=ssl_context, timeout=aiohttp.ClientWSTimeout(
                                                  ws_receive=5.0))
            except aiohttp.ClientError as exc:
                return f"refused: {type(exc).__name__}"
            msg = await ws.receive(timeout=5.0)
            await ws.close()
            return msg.data

    try:
        assert '"op":"serverInfo"' in asyncio.run(attempt("wss", tls.client_context()))
        assert asyncio.run(attempt("ws", True)).startswith("refused")           # plain
        assert asyncio.run(attempt("wss", True)).startswith("refused")          # untrusted
        assert asyncio.run(attempt("wss", other.client_context())).startswith("refused")
    finally:
        server.stop()


def test_each_run_has_its_own_key():
    a, b = make_internal_tls(), make_internal_tls()
    assert a.key_pem != b.key_pem and a.cert_pem != b.cert_pem

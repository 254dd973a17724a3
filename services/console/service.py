"""`activeteleop run operator-console`: the pilot's seat in a browser (docs/operator.md).

An aiohttp server on ``host:port`` (127.0.0.1:8080 by default; port 0 takes a free one; the
log prints the URL) serves the page and its assets from ``static/`` (nothing from the
internet) and one WebSocket per page at ``/ws``, to whoever has the console's token (in the
printed URL, then a cookie: `token_gate`; ``token`` in the settings, or one made per run):

- to the page: its role (``hello``), the status at ``status_hz`` (ConsoleTelemetry.snapshot,
  the seat and the input being sent), the camera image as JPEG at up to ``image_hz`` (binary
  frames; the raw image encoded here, or the vehicle's preview JPEG as it came when the raw
  image does not cross the link), confirmation requests with their time to live, refusals
  with their reason. A slow page gets the newest status and image, never a queue: one of each
  in flight until the page acknowledges it (Page);
- from the page, JSON: ``input`` (x east, y north in the unit disc, the dead-man, the device),
  ``hidden``, ``action`` / ``confirm`` (the two steps of a vehicle action), ``request_control``,
  ``hand_over``, ``give_up``, ``ack`` (a status or an image drawn). A malformed message is
  counted (the status's drops) and dropped.

The pilot's input (seat.py: zero when released, hidden, stale after ``input_timeout_s`` or
disconnected) is published at ``input_hz`` as OperatorInput on ``operator/input``; confirmed
actions as VehicleCommand on ``operator/vehicle-command``, the path of `activeteleop vehicle`.
The page itself sends its input at 50 Hz while a pilot drives, and a ``hidden`` when it is
hidden or loses focus.
"""

from __future__ import annotations

import asyncio
import hmac
import json
import logging
import os
import secrets
import sys
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from aiohttp import WSMsgType, web

from activeteleop.protocol import messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.common.jpeg import jpeg
from activeteleop.services.console.seat import CONFIRM_TEXT, PilotSeat
from activeteleop.services.console.telemetry import ConsoleTelemetry
from activeteleop.services.runtime import state_dir, zenoh_node
from activeteleop.services.runtime.settings import load_checked
from activeteleop.services.runtime.zenoh_node import ZenohNode, now_ns

SERVICE = "operator-console"
STATIC = Path(__file__).resolve().parent / "static"
ASSETS = {"console.js": "text/javascript", "console.css": "text/css"}
#: The services whose drop counters the console shows.
STATUS_OF = ("uav-sim", "vision", "estimator", "master", "mavlink-bridge", "camera",
             "recorder", "link")
_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ConsoleSettings:
    host: str = "127.0.0.1"
    port: int = 8080
    input_hz: float = 50.0
    status_hz: float = 10.0
    image_hz: float = 10.0
    jpeg_quality: int = 80
    input_timeout_s: float = 0.2
    confirm_timeout_s: float = 10.0
    takeoff_altitude_m: float = 0.0
    allowed_origins: tuple[str, ...] = ()
    token: str = ""


def allowed_origin(origin: str | None, host: str, port: int, extra: tuple[str, ...]) -> bool:
    """Whether a WebSocket handshake with this Origin header may open: none (not a browser),
    the console's own page (by its host, localhost or 127.0.0.1), or one of `extra`. A page of
    another site in the pilot's browser must not fly the vehicle (cross-site WebSocket
    hijacking: browsers let any page open a socket to 127.0.0.1, and say where it came from
    only in Origin)."""
    if origin is None:
        return True
    own = {f"http://{name}:{port}" for name in (host, "localhost", "127.0.0.1")}
    return origin in own or origin in extra


def check_settings(s: ConsoleSettings) -> ConsoleSettings:
    """s, or ValueError naming the first bad field."""
    if not s.host:
        raise ValueError(f"{SERVICE}.host must be a non-empty string")
    if not 0 <= s.port <= 65535:
        raise ValueError(f"{SERVICE}.port must be in 0..65535 (0: any free port), got {s.port}")
    for name in ("input_hz", "status_hz", "image_hz", "input_timeout_s", "confirm_timeout_s"):
        if not getattr(s, name) > 0:
            raise ValueError(f"{SERVICE}.{name} must be > 0, got {getattr(s, name)!r}")
    if not 1 <= s.jpeg_quality <= 100:
        raise ValueError(f"{SERVICE}.jpeg_quality must be in 1..100, got {s.jpeg_quality}")
    if not s.takeoff_altitude_m >= 0:
        raise ValueError(f"{SERVICE}.takeoff_altitude_m must be >= 0")
    return s


#: A status or image the page has not acknowledged within this long is taken as lost: the next
#: one goes anyway (a page that never acknowledges still gets one every ACK_TIMEOUT_S).
ACK_TIMEOUT_S = 2.0
FLOWS = ("status", "image")


#: The cookie that carries the console's token once the page was opened with it.
TOKEN_COOKIE = "activeteleop-console"
TOKEN_FILE = "operator-console.token"


def console_token(s: ConsoleSettings) -> str:
    """The secret of the console's URL: the settings', or one made for this run and kept in
    the run's folder (0600), so that a restarted console takes the pilot's page back."""
    if s.token:
        return s.token
    saved = state_dir.path(TOKEN_FILE)
    if saved is not None and saved.is_file():
        text = saved.read_text(encoding="utf-8").strip()
        if len(text) >= 16:
            return text
    token = secrets.token_urlsafe(18)
    if saved is not None:
        fd = os.open(saved, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(token)
    return token


def token_verdict(token: str, query: str | None, cookie: str | None) -> str | None:
    """None when a request carries the console's token (in its query or its cookie), else why
    it is refused: the console is the vehicle's controls, and any local user can reach its
    port (another user's process gets a 403 and nothing else)."""
    for given in (query, cookie):
        if given is not None and hmac.compare_digest(given.encode(), token.encode()):
            return None
    if query is None and cookie is None:
        return "no token: open the console with the URL it printed (…/?token=…)"
    return "wrong token"


class Page:
    """One connected page: its socket, the newest status and image still to send, and their
    flow control. Of each flow one message is in flight at a time: the next goes once the page
    has acknowledged the last (it sends ``ack`` when it has drawn it) or after ACK_TIMEOUT_S, so
    a slow page gets the newest and never a queue, in the kernel's buffers or in its own; what
    was replaced unsent is counted (`skipped`: the back-pressure). Control messages
    (confirmation requests, refusals, roles) go at once."""

    def __init__(self, client: str, ws: web.WebSocketResponse,
                 clock=time.monotonic) -> None:
        self.client = client
        self.ws = ws
        self.clock = clock
        self.wake = asyncio.Event()
        self.pending: dict[str, str | bytes | None] = dict.fromkeys(FLOWS)
        self.in_flight: dict[str, float | None] = dict.fromkeys(FLOWS)
        self.sent = dict.fromkeys(FLOWS, 0)
        self.skipped = dict.fromkeys(FLOWS, 0)
        self.control: list[str] = []

    def offer(self, flow: str, payload: str | bytes) -> None:
        """The newest status or image for this page (an unsent older one is skipped)."""
        if self.pending[flow] is not None:
            self.skipped[flow] += 1
        self.pending[flow] = payload
        self.wake.set()

    def ack(self, flow: str) -> None:
        if flow not in FLOWS:
            raise ValueError(f"unknown flow {flow!r}")
        self.in_flight[flow] = None
        self.wake.set()

    def due(self, now: float) -> dict[str, str | bytes]:
        """What may go now (taken off `pending`)."""
        out = {}
        for flow in FLOWS:
            sent_at = self.in_flight[flow]
            if self.pending[flow] is not None and (sent_at is None
                                                   or now - sent_at > ACK_TIMEOUT_S):
                out[flow] = self.pending[flow]
                self.pending[flow] = None
                self.in_flight[flow] = now
                self.sent[flow] += 1
        return out

    async def sender(self) -> None:
        while not self.ws.closed:
            await self.wake.wait()
            self.wake.clear()
            control, self.control = self.control, []
            due = self.due(self.clock())
            try:
                for text in control:
                    await self.ws.send_str(text)
                if "status" in due:
                    await self.ws.send_str(due["status"])
                if "image" in due:
                    await self.ws.send_bytes(due["image"])
            except (ConnectionError, RuntimeError):
                return

    def send(self, payload: dict) -> None:
        self.control.append(json.dumps(payload))
        self.wake.set()


class Console:
    """The console's state between the bus (Zenoh threads) and the pages (the event loop)."""

    def __init__(self, s: ConsoleSettings, zn: ZenohNode) -> None:
        self.s = s
        self.zn = zn
        self.lock = threading.Lock()
        self.telemetry = ConsoleTelemetry()
        self.seat = PilotSeat(input_timeout_s=s.input_timeout_s,
                              confirm_timeout_s=s.confirm_timeout_s)
        self.pages: dict[str, Page] = {}
        self.image: pb.CameraImage | pb.CameraJpeg | None = None
        self.image_seq = -1
        self.bad_messages = 0
        self.input_pub = zn.publisher("input", service="operator")
        self.command_pub = zn.publisher("vehicle-command", service="operator")
        self._subscribe()

    # ---- the bus ---------------------------------------------------------------------------

    def _subscribe(self) -> None:
        t = zenoh_node.local_time_s
        tel = self.telemetry

        def locked(fn):
            def handler(msg):
                with self.lock:
                    fn(msg)
            return handler

        def on_image(msg: pb.CameraImage | pb.CameraJpeg) -> None:
            with self.lock:
                self.image = msg

        routes = {
            ("uav-sim", "state"): locked(lambda m: tel.on_uav(m, t())),
            ("uav-sim", "gps"): locked(lambda m: tel.on_gps(m, t())),
            ("uav-sim", "truth"): locked(tel.on_truth),
            ("uav-sim", "camera/calibration"): locked(tel.on_calibration),
            ("uav-sim", "camera/image"): on_image,
            ("preview", "image"): on_image,     # across a thin link, the raw image is not
            ("vision", "bearings"): locked(tel.on_bearings),
            ("estimator", "force"): locked(lambda m: tel.on_force(m, t(), now_ns())),
            ("estimator", "map"): locked(lambda m: tel.on_map(m, t())),
            ("master", "state"): locked(lambda m: tel.on_master(m, t())),
            ("master", "command"): locked(lambda m: tel.on_command(m, t())),
            ("mavlink-bridge", "vehicle"): locked(lambda m: tel.on_vehicle(m, t())),
        }
        for service in STATUS_OF:
            routes[(service, "status")] = locked(
                lambda m, service=service: tel.on_status(service, m))
        for (service, topic), handler in routes.items():
            self.zn.subscribe(service, topic, handler)

    def publish_input(self) -> None:
        inp = self.seat.current_input(time.monotonic())
        self.input_pub.put(messages.operator_input(
            self.input_pub.header(now_ns()), inp.deflection, inp.deadman, inp.pilot,
            inp.device))

    def send_action(self, action: str) -> None:
        altitude = self.s.takeoff_altitude_m if action == "takeoff" else 0.0
        self.command_pub.put(messages.vehicle_command(
            self.command_pub.header(now_ns()), messages.VEHICLE_ACTIONS[action], altitude))
        _log.info("vehicle command %s from pilot %s", action, self.seat.pilot)

    # ---- the pages -------------------------------------------------------------------------

    def status_text(self, page: Page) -> str:
        with self.lock:
            snapshot = self.telemetry.snapshot(zenoh_node.local_time_s())
        inp = self.seat.current_input(time.monotonic())
        snapshot["drops"]["operator-console (page messages)"] = self.bad_messages
        snapshot.update(
            type="status", role=self.seat.role(page.client), client=page.client,
            flow={"sent": dict(page.sent), "skipped": dict(page.skipped)},
            seat={"pilot": self.seat.pilot, "requests": list(self.seat.requests),
                  "pages": len(self.pages)},
            input={"deflection": [round(float(v), 3) for v in inp.deflection],
                   "deadman": inp.deadman, "device": inp.device})
        return json.dumps(snapshot)

    def broadcast_roles(self) -> None:
        for page in self.pages.values():
            page.send({"type": "role", "role": self.seat.role(page.client),
                       "pilot": self.seat.pilot})

    def on_message(self, page: Page, text: str) -> None:
        """One JSON message of a page (module docstring); malformed: counted, dropped."""
        try:
            msg = json.loads(text)
            kind = msg["type"]
            self._handle(page, kind, msg)
        except (ValueError, KeyError, TypeError) as exc:
            self.bad_messages += 1
            if self.bad_messages <= 5 or self.bad_messages % 100 == 0:
                _log.warning("page %s: malformed message dropped (%d so far): %s",
                             page.client, self.bad_messages, exc)

    def _handle(self, page: Page, kind: str, msg: dict) -> None:
        seat, client, t = self.seat, page.client, time.monotonic()
        if kind == "input":
            x, y = float(msg["x"]), float(msg["y"])
            seat.set_input(client, t, (x, y), bool(msg["deadman"]), str(msg.get("device", "")))
        elif kind == "hidden":
            seat.page_hidden(client)
        elif kind == "action":
            token = seat.ask(client, str(msg["action"]), t)
            if token is None:
                page.send({"type": "refused", "text": "only the pilot commands the vehicle"})
            else:
                page.send({"type": "confirm", "token": token, "action": msg["action"],
                           "text": CONFIRM_TEXT[msg["action"]],
                           "expires_in_s": seat.confirm_timeout_s})
        elif kind == "confirm":
            action, why = seat.confirm_verdict(client, int(msg["token"]), t)
            if action is None:
                _log.warning("page %s: confirmation refused: %s", client, why)
                page.send({"type": "refused", "text": why})
            else:
                self.send_action(action)
                page.send({"type": "sent", "action": action})
        elif kind == "request_control":
            if not seat.request_control(client) and seat.pilot in self.pages:
                self.pages[seat.pilot].send({"type": "handover_request", "from": client})
            self.broadcast_roles()
        elif kind == "hand_over":
            if seat.hand_over(client, str(msg["to"])):
                _log.info("pilot seat handed over from %s to %s", client, msg["to"])
            self.broadcast_roles()
        elif kind == "give_up":
            seat.give_up(client)
            self.broadcast_roles()
        elif kind == "ack":
            page.ack(str(msg["what"]))
        else:
            raise ValueError(f"unknown message type {kind!r}")

    async def websocket(self, request: web.Request) -> web.WebSocketResponse:
        origin = request.headers.get("Origin")
        port = request.url.port or self.s.port
        if not allowed_origin(origin, self.s.host, port, tuple(self.s.allowed_origins)):
            self.bad_messages += 1
            _log.warning("WebSocket from Origin %r refused (allowed_origins)", origin)
            raise web.HTTPForbidden(text="this page's origin may not open the console\n")
        ws = web.WebSocketResponse(heartbeat=2.0, max_msg_size=64 * 1024)
        await ws.prepare(request)
        client = uuid.uuid4().hex[:8]
        page = Page(client, ws)
        self.pages[client] = page
        role = self.seat.connect(client)
        _log.info("page %s connected as %s (%d pages)", client, role, len(self.pages))
        page.send({"type": "hello", "client": client, "role": role,
                   "actions": list(CONFIRM_TEXT)})
        sender = asyncio.create_task(page.sender())
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    self.on_message(page, msg.data)
                elif msg.type == WSMsgType.ERROR:
                    break
                else:
                    self.bad_messages += 1
        finally:
            self.seat.disconnect(client)
            self.pages.pop(client, None)
            page.wake.set()
            sender.cancel()
            self.publish_input()           # a lost pilot is zero now, not at the next tick
            self.broadcast_roles()
            _log.info("page %s left (%d pages); sent %s, skipped for a slow page %s", client,
                      len(self.pages), page.sent, page.skipped)
        return ws

    # ---- periodic tasks --------------------------------------------------------------------

    async def input_loop(self) -> None:
        period = 1.0 / self.s.input_hz
        while True:
            self.publish_input()
            await asyncio.sleep(period)

    async def status_loop(self) -> None:
        period = 1.0 / self.s.status_hz
        while True:
            for page in list(self.pages.values()):
                page.offer("status", self.status_text(page))
            await asyncio.sleep(period)

    async def image_loop(self) -> None:
        period = 1.0 / self.s.image_hz
        while True:
            await asyncio.sleep(period)
            with self.lock:
                image = self.image
            if image is None or not self.pages or image.header.seq == self.image_seq:
                continue
            self.image_seq = image.header.seq
            if isinstance(image, pb.CameraJpeg):
                data = image.image.data
            else:
                data = await asyncio.get_running_loop().run_in_executor(
                    None, jpeg, image, self.s.jpeg_quality)
            for page in list(self.pages.values()):
                page.offer("image", data)


async def _index(_request: web.Request) -> web.FileResponse:
    return web.FileResponse(STATIC / "index.html")


async def _asset(request: web.Request) -> web.StreamResponse:
    name = request.match_info["name"]
    if name not in ASSETS:
        raise web.HTTPNotFound()
    return web.FileResponse(STATIC / name, headers={"Content-Type": ASSETS[name]})


def token_gate(token: str):
    """aiohttp middleware: every request needs the token (token_verdict); a page opened with
    it gets it as a cookie (HttpOnly, SameSite=Strict) and is sent to the clean URL."""
    @web.middleware
    async def gate(request: web.Request, handler):
        query = request.query.get("token")
        why = token_verdict(token, query, request.cookies.get(TOKEN_COOKIE))
        if why is not None:
            _log.warning("%s %s from %s refused: %s", request.method, request.path,
                         request.remote, why)
            raise web.HTTPForbidden(text=f"activeteleop console: {why}\n")
        if query is not None and request.path == "/":
            response = web.HTTPFound("/")
            response.set_cookie(TOKEN_COOKIE, token, httponly=True, samesite="Strict")
            raise response
        return await handler(request)
    return gate


def application(console: Console, token: str | None = None) -> web.Application:
    app = web.Application(middlewares=[token_gate(token)] if token else [])
    app.router.add_get("/", _index)
    app.router.add_get("/static/{name}", _asset)
    app.router.add_get("/ws", console.websocket)
    return app


async def serve(s: ConsoleSettings, zn: ZenohNode) -> None:
    console = Console(s, zn)
    token = console_token(s)
    runner = web.AppRunner(application(console, token), handle_signals=False)
    await runner.setup()
    site = web.TCPSite(runner, s.host, s.port)
    await site.start()
    port = runner.addresses[0][1]
    print(f"operator console: http://{s.host}:{port}/?token={token}", flush=True)
    _log.info("serving the console on http://%s:%d/ (its URL with the token above)", s.host,
              port)
    tasks = [asyncio.create_task(c) for c in
             (console.input_loop(), console.status_loop(), console.image_loop())]
    zn.ready()
    try:
        while not zn.stop.is_set():
            await asyncio.sleep(0.1)
    finally:
        for task in tasks:
            task.cancel()
        for page in list(console.pages.values()):
            await page.ws.close()
        console.seat.pilot = None
        console.publish_input()
        await runner.cleanup()


def main(config: str | None = None) -> int:
    zenoh_node.configure_logging(SERVICE)
    s = load_checked(config, SERVICE, ConsoleSettings(), check_settings)
    zn = ZenohNode(SERVICE)
    zn.serve_settings(s)
    try:
        asyncio.run(serve(s, zn))
    except OSError as exc:
        print(f"activeteleop run {SERVICE}: cannot serve on {s.host}:{s.port}: {exc}",
              file=sys.stderr)
        return 2
    finally:
        zn.close()
    return 0

"""The operator console in a real browser: Debian's headless Chromium (installed by the
Makefile's set-up when missing) driven by playwright-python, against the console and the
services it talks to as real processes over Zenoh on loopback.

Two small stacks, so that each test can look at the vehicle it drives:
- uav-sim (the paper's model (8): the UAV flies the commanded velocity) + master (operator =
  console) + operator-console: the page, the image, dragging the stick, the release, the
  keyboard, a second page;
- the MAVLink emulator of a PX4 + mavlink-bridge + master + operator-console: a vehicle
  action needs the pilot's confirmation, through the path of `activeteleop vehicle`.
Screenshots are left in each test's tmp_path (/tmp/pytest-of-<user>/pytest-current/<test>0/).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import time

import aiohttp
import numpy as np

from activeteleop.protocol import messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.tools.dev.console_browser import (
    EMULATOR_SERVICES,
    SIM_SERVICES,
    browser,
    open_page,
    stack,
    stick_centre,
)


def speed(msg: pb.UavState) -> float:
    return float(np.hypot(msg.velocity_mps.x, msg.velocity_mps.y))


def test_a_pilot_flies_the_simulated_uav_from_the_page(tmp_path):
    with stack(tmp_path, SIM_SERVICES) as (url, bus, lines), browser() as b:
        bus.follow("uav", "uav-sim", "state", pb.UavState)
        bus.follow("command", "master", "command", pb.VelocityCommand)
        bus.follow("input", "operator", "input", pb.OperatorInput)
        errors: list[str] = []
        page = open_page(b, url, errors)
        # the page shows the image and the status
        page.wait_for_function("document.getElementById('no-image').hidden", timeout=20000)
        page.wait_for_function(
            "document.getElementById('altitude').textContent.includes('m')", timeout=10000)
        assert page.locator("#role").inner_text() == "PILOT"
        assert page.locator("#autopilot").inner_text() == "simulated (uav-sim)"
        page.screenshot(path=str(tmp_path / "console-loaded.png"))

        # a drag east flies the UAV east
        cx, cy, radius = stick_centre(page)
        start = messages.vector(bus.wait("uav", lambda m: True, 5).position_m)
        page.mouse.move(cx, cy)
        page.mouse.down()
        page.mouse.move(cx + 0.6 * radius, cy, steps=5)
        moving = bus.wait("uav", lambda m: m.velocity_mps.x > 1.0, 5)
        time.sleep(1.0)
        page.screenshot(path=str(tmp_path / "console-dragging.png"))
        flying = bus.latest("uav")
        assert flying.velocity_mps.x > 1.0 and abs(flying.velocity_mps.y) < 0.2
        assert messages.vector(flying.position_m)[0] - start[0] > 1.0
        assert bus.latest("input").deadman and bus.latest("input").device == "pointer"
        assert moving.mode == pb.FLIGHT_MODE_VELOCITY

        # the release brings it to hover within 0.5 s
        page.mouse.up()
        released = time.monotonic()
        time.sleep(0.7)
        after = bus.since("uav", released + 0.5)
        assert after and all(speed(m) < 0.05 for _, m in after), [speed(m) for _, m in after]
        stopped = [s for s, m in bus.since("command", released)
                   if np.hypot(m.v_s_mps.x, m.v_s_mps.y) < 0.02]
        assert stopped and stopped[0] - released < 0.2

        # the keyboard drives it (held keys), north
        page.keyboard.down("ArrowUp")
        bus.wait("uav", lambda m: m.velocity_mps.y > 0.5, 5)
        assert bus.latest("input").device == "keyboard"
        page.keyboard.up("ArrowUp")
        bus.wait("uav", lambda m: speed(m) < 0.05, 2)

        # a second page is view-only: its drag moves nothing, and it cannot command
        viewer = open_page(b, url, errors)
        viewer.wait_for_function(
            "document.getElementById('role').textContent.startsWith('view only')",
            timeout=10000)
        vx, vy, vr = stick_centre(viewer)
        viewer.mouse.move(vx, vy)
        viewer.mouse.down()
        viewer.mouse.move(vx + 0.8 * vr, vy, steps=5)
        t = time.monotonic()
        time.sleep(1.0)
        viewer.mouse.up()
        assert all(speed(m) < 0.05 for _, m in bus.since("uav", t))
        assert all(not m.deadman for _, m in bus.since("input", t))
        assert viewer.locator("#action-arm").is_disabled()
        viewer.screenshot(path=str(tmp_path / "console-viewer.png"))

        # a hidden pilot page commands zero within 200 ms
        page.mouse.move(cx, cy)
        page.mouse.down()
        page.mouse.move(cx + 0.5 * radius, cy, steps=3)
        bus.wait("input", lambda m: m.deadman, 3)
        page.evaluate("document.dispatchEvent(new Event('visibilitychange'))")
        page.evaluate("window.dispatchEvent(new Event('blur'))")
        hidden = time.monotonic()
        time.sleep(0.4)
        zero = [s for s, m in bus.since("input", hidden) if not m.deadman]
        assert zero and zero[0] - hidden < 0.2
        page.mouse.up()
        assert not errors, errors


def test_a_vehicle_action_needs_the_pilots_confirmation(tmp_path):
    with stack(tmp_path, EMULATOR_SERVICES) as (url, bus, lines), browser() as b:
        bus.follow("vehicle", "mavlink-bridge", "vehicle", pb.VehicleStatus)
        bus.follow("commands", "operator", "vehicle-command", pb.VehicleCommand)
        errors: list[str] = []
        page = open_page(b, url, errors)
        page.wait_for_function("document.getElementById('autopilot').textContent === 'px4'",
                               timeout=20000)
        arm = page.locator("#action-arm")
        arm.wait_for(state="visible")
        page.wait_for_function("!document.getElementById('action-arm').disabled")
        arm.click()
        page.locator("#confirm").wait_for(state="visible")
        assert "Arm" in page.locator("#confirm-text").inner_text()
        page.screenshot(path=str(tmp_path / "console-confirm.png"))
        page.locator("#confirm-cancel").click()
        time.sleep(1.5)
        assert not bus.since("commands", 0) and not bus.latest("vehicle").armed
        arm.click()
        page.locator("#confirm-ok").click()
        bus.wait("vehicle", lambda m: m.armed, 10)
        sent = bus.since("commands", 0)
        assert [m.action for _, m in sent] == [pb.VEHICLE_ACTION_ARM]
        assert sent[0][1].header.source == "operator-console"
        page.locator("#action-takeoff").click()
        page.locator("#confirm-ok").click()
        bus.wait("vehicle", lambda m: m.armed and "TAKEOFF" in m.mode.upper(), 10)
        page.wait_for_function(
            "document.getElementById('armed').textContent === 'armed'", timeout=5000)
        page.screenshot(path=str(tmp_path / "console-armed.png"))
        assert not errors, errors


FAKE_GAMEPAD = """
window.__pad = [0, 0];
navigator.getGamepads = () => [{ axes: window.__pad, buttons: [] }];
"""


def test_a_gamepad_a_handover_a_closed_page_and_a_bad_message(tmp_path):
    with stack(tmp_path, SIM_SERVICES) as (url, bus, lines), browser() as b:
        bus.follow("uav", "uav-sim", "state", pb.UavState)
        bus.follow("input", "operator", "input", pb.OperatorInput)
        errors: list[str] = []
        context = b.new_context(viewport={"width": 1280, "height": 800})
        context.add_init_script(FAKE_GAMEPAD)      # the Gamepad API, as a pad would fill it
        first = context.new_page()
        first.on("pageerror", lambda e: errors.append(str(e)))
        first.goto(url)
        first.wait_for_function("document.getElementById('role').textContent === 'PILOT'")
        first.evaluate("window.__pad = [0.7, 0.0]")
        bus.wait("uav", lambda m: m.velocity_mps.x > 1.0, 5)
        assert bus.latest("input").device == "gamepad"
        first.evaluate("window.__pad = [0.05, 0.0]")            # inside the dead zone
        bus.wait("uav", lambda m: speed(m) < 0.05, 2)

        # handover: the second page asks, the pilot hands over
        second = open_page(b, url, errors)
        second.wait_for_function(
            "document.getElementById('role').textContent.startsWith('view only')")
        second.locator("#request-control").click()
        first.locator("#hand-over").wait_for(state="visible")
        first.locator("#hand-over").click()
        second.wait_for_function("document.getElementById('role').textContent === 'PILOT'")
        first.wait_for_function(
            "document.getElementById('role').textContent.startsWith('view only')")
        first.evaluate("window.__pad = [0.9, 0.0]")             # the old pilot is ignored now
        t = time.monotonic()
        time.sleep(0.5)
        assert all(speed(m) < 0.05 for _, m in bus.since("uav", t))

        # the new pilot drives, then the page closes mid-drag: zero within 200 ms
        cx, cy, radius = stick_centre(second)
        second.mouse.move(cx, cy)
        second.mouse.down()
        second.mouse.move(cx, cy - 0.6 * radius, steps=4)
        bus.wait("uav", lambda m: m.velocity_mps.y > 1.0, 5)
        second.close()
        closed = time.monotonic()
        time.sleep(0.8)
        zero = [s for s, m in bus.since("input", closed) if not m.deadman]
        assert zero and zero[0] - closed < 0.2
        assert all(speed(m) < 0.05 for _, m in bus.since("uav", closed + 0.5))

        # a malformed message from a page is counted and dropped
        first.evaluate("ws.send('not json'); ws.send(JSON.stringify({type: 'warp'}))")
        first.wait_for_function(
            "document.getElementById('drops').textContent.includes('page messages): 2')")
        assert any("malformed message dropped" in line for line in lines)

        # a page of another site in the pilot's browser may not open the socket, nor a
        # process without the console's token (another user's: the port is any user's)
        origin = url.split("/?")[0]
        assert websocket_status(url, "http://evil.example") == 403
        assert websocket_status(url, origin) == 101
        assert websocket_status(url.replace("token=", "token=x"), origin) == 403
        assert http_status(origin + "/") == http_status(origin + "/static/console.js") == 403
        first.wait_for_function(
            "document.getElementById('drops').textContent.includes('page messages): 3')")
        assert any("'http://evil.example' refused" in line for line in lines)
        assert not errors, errors


def http_status(url: str) -> int:
    """The HTTP status of a GET (no cookie, no token)."""
    async def get() -> int:
        async with aiohttp.ClientSession() as session, session.get(url) as response:
            return response.status
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        return pool.submit(asyncio.run, get()).result(timeout=10)


def websocket_status(url: str, origin: str) -> int:
    """The HTTP status of a WebSocket handshake to the console (url: its page's, with its
    token) with this Origin header."""
    base, _, query = url.partition("/?")

    async def handshake() -> int:
        async with aiohttp.ClientSession() as session:
            try:
                async with session.ws_connect(f"{base}/ws?{query}",
                                              headers={"Origin": origin}) as ws:
                    await ws.close()
                    return 101
            except aiohttp.WSServerHandshakeError as e:
                return e.status
    with concurrent.futures.ThreadPoolExecutor(1) as pool:     # playwright's loop runs here
        return pool.submit(asyncio.run, handshake()).result(timeout=10)

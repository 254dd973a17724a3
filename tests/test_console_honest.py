"""The console is honest (issue 25), in Debian's headless Chromium against real processes: a
reading whose data stopped is greyed with its age, whether the vehicle's status stops (the
bridge frozen) or the whole stack does (the socket closes), and a CPU-throttled page (CDP,
6x) flies arm, take-off, engage and land in one go, with no queue behind it and no refusal
left unseen; an expired confirmation closes its dialog and says so until dismissed.
Screenshots are left in each test's tmp_path."""

from __future__ import annotations

import os
import re
import signal
import time

import numpy as np

from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.tools.dev.console_browser import (
    EMULATOR_CAMERA_SERVICES,
    EMULATOR_SERVICES,
    browser,
    console_stack,
    open_page,
)

UNKNOWN = re.compile(r"unknown \((\d+) s old\)")


def _text(page, element_id: str) -> str:
    return page.locator(f"#{element_id}").inner_text()


def _aged(page, element_id: str) -> bool:
    return "aged" in (page.locator(f"#{element_id}").get_attribute("class") or "")


def _heartbeat_s(page) -> float:
    return float(_text(page, "heartbeat").split(" s")[0])


def _act(page, bus, action: str, done, timeout_s: float = 20.0) -> float:
    """Click an action, confirm it; the seconds from the click to the dialog."""
    t = time.monotonic()
    page.locator(f"#action-{action}").click()
    page.locator("#confirm").wait_for(state="visible", timeout=20000)
    shown = time.monotonic() - t
    page.locator("#confirm-ok").click()
    bus.wait("vehicle", done, timeout_s)
    return shown


def test_stale_readings_are_greyed_with_their_age_when_the_vehicle_or_the_stack_stops(
        tmp_path):
    with console_stack(tmp_path, EMULATOR_SERVICES) as (url, bus, _, sup), browser() as b:
        bus.follow("vehicle", "mavlink-bridge", "vehicle", pb.VehicleStatus)
        errors: list[str] = []
        page = open_page(b, url, errors)
        page.wait_for_function("document.getElementById('autopilot').textContent === 'px4'",
                               timeout=20000)
        page.wait_for_function("!document.getElementById('action-arm').disabled")
        _act(page, bus, "arm", lambda m: m.armed)
        page.wait_for_function("document.getElementById('armed').textContent === 'armed'",
                               timeout=5000)
        assert not _aged(page, "armed") and not _aged(page, "mode")

        # the vehicle's data stops (the bridge frozen), the page's socket stays open
        bridge = sup.pids["mavlink-bridge"][-1]
        os.kill(bridge, signal.SIGSTOP)
        try:
            page.wait_for_function(
                "document.getElementById('armed').textContent.startsWith('unknown (')",
                timeout=10000)
            assert _aged(page, "armed") and _aged(page, "mode") and _aged(page, "vehicle-link")
            assert UNKNOWN.fullmatch(_text(page, "mode")), _text(page, "mode")
            before = _heartbeat_s(page)
            time.sleep(1.5)
            assert _heartbeat_s(page) - before >= 1.0          # it keeps counting
            assert _text(page, "link") == "connected"
            page.screenshot(path=str(tmp_path / "console-vehicle-stale.png"))
        finally:
            os.kill(bridge, signal.SIGCONT)
        page.wait_for_function("document.getElementById('armed').textContent === 'armed'",
                               timeout=10000)
        assert not _aged(page, "armed")

        # the whole stack stops: the socket closes, every reading ages from its last value
        sup.request_stop("the test stops the stack mid-flight")
        page.wait_for_function(
            "document.getElementById('link').textContent.startsWith('disconnected')",
            timeout=30000)
        time.sleep(3.0)
        old = UNKNOWN.fullmatch(_text(page, "armed"))
        assert old and int(old.group(1)) >= 3, _text(page, "armed")
        for element_id in ("armed", "mode", "vehicle-link", "altitude", "map"):
            assert _aged(page, element_id) or _text(page, element_id) == "-", element_id
        before = _heartbeat_s(page)
        time.sleep(1.2)
        assert _heartbeat_s(page) - before >= 1.0
        page.screenshot(path=str(tmp_path / "console-stopped.png"))
        assert _aged(page, "camera") or _text(page, "no-image") == "waiting for the camera"
        refused = [e for e in errors if "ERR_CONNECTION_REFUSED" in e]   # its reconnections
        assert not [e for e in errors if e not in refused], errors


def test_a_cpu_throttled_page_flies_arm_takeoff_engage_and_land(tmp_path):
    with console_stack(tmp_path, EMULATOR_CAMERA_SERVICES) as (url, bus, _, _sup), \
            browser() as b:
        bus.follow("vehicle", "mavlink-bridge", "vehicle", pb.VehicleStatus)
        bus.follow("uav", "uav-sim", "state", pb.UavState)
        errors: list[str] = []
        page = open_page(b, url, errors)
        cdp = page.context.new_cdp_session(page)
        cdp.send("Emulation.setCPUThrottlingRate", {"rate": 6})
        page.wait_for_function("document.getElementById('autopilot').textContent === 'px4'",
                               timeout=30000)
        page.wait_for_function("!document.getElementById('action-arm').disabled",
                               timeout=30000)
        shown = [_act(page, bus, "arm", lambda m: m.armed)]
        shown.append(_act(page, bus, "takeoff", lambda m: "LOITER" in m.mode, 40.0))
        bus.wait("uav", lambda m: m.position_m.z > 30.0, 30)
        shown.append(_act(page, bus, "engage", lambda m: m.mode == "OFFBOARD"))
        start = bus.latest("uav").position_m
        page.keyboard.down("ArrowUp")
        try:
            bus.wait("uav", lambda m: m.position_m.y - start.y > 2.0, 15)
        finally:
            page.keyboard.up("ArrowUp")
        shown.append(_act(page, bus, "land", lambda m: "LAND" in m.mode.upper()))
        assert page.locator("#alert").is_hidden(), _text(page, "alert-text")
        flow = page.evaluate("lastStatus.flow")
        assert flow["sent"]["image"] > 0                       # the images came too
        print(f"throttled 6x: click to dialog {np.round(shown, 2).tolist()} s; statuses sent "
              f"{flow['sent']['status']}, skipped {flow['skipped']['status']}; images sent "
              f"{flow['sent']['image']}, skipped {flow['skipped']['image']}")
        assert max(shown) < 5.0, shown
        page.screenshot(path=str(tmp_path / "console-throttled.png"))
        assert not errors, errors


def test_an_expired_confirmation_closes_and_says_so_until_dismissed(tmp_path):
    with console_stack(tmp_path, EMULATOR_SERVICES,
                       console_extra="confirm_timeout_s = 2.0\n") as (url, bus, _, _sup), \
            browser() as b:
        bus.follow("commands", "operator", "vehicle-command", pb.VehicleCommand)
        errors: list[str] = []
        page = open_page(b, url, errors)
        page.wait_for_function("!document.getElementById('action-arm').disabled",
                               timeout=20000)
        page.locator("#action-arm").click()
        page.locator("#confirm").wait_for(state="visible")
        assert re.fullmatch(r"[12] s left to confirm", _text(page, "confirm-deadline"))
        page.locator("#confirm").wait_for(state="hidden", timeout=5000)
        assert "Not confirmed in time" in _text(page, "alert-text")
        time.sleep(1.0)                          # statuses come and go: it stays
        assert page.locator("#alert").is_visible()
        assert not bus.since("commands", 0)
        page.screenshot(path=str(tmp_path / "console-expired.png"))
        page.locator("#alert-dismiss").click()
        assert page.locator("#alert").is_hidden()
        assert not errors, errors

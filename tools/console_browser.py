"""The operator console in Debian's headless Chromium, driven by playwright-python: the small
console stacks (uav-sim or the PX4 emulator, the master on a virtual master, the console) and
the browser, for the browser tests and `activeteleop bench console`.

playwright is a development dependency (pyproject's dev extra); it drives the system's
Chromium (/usr/bin/chromium, which `make test` installs when missing) and never downloads a
browser of its own.
"""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Iterator
from pathlib import Path

from activeteleop.services.runtime import zenoh_config
from activeteleop.tools.launcher.background import Bus, running_stack

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]

SIM_SERVICES = """
[services.uav-sim]
command = "{python} -m activeteleop run uav-sim"
[services.master]
command = "{python} -m activeteleop run master --config MASTER"
depends_on = ["uav-sim"]
[services.operator-console]
command = "{python} -m activeteleop run operator-console --config CONSOLE"
"""
EMULATOR_SERVICES = """
[services.emulator]
command = "{python} -m activeteleop.tools.mavlink_emulator EMULATOR_ARGS"
ready = "started"
[services.mavlink-bridge]
command = "{python} -m activeteleop run mavlink-bridge --config BRIDGE"
[services.master]
command = "{python} -m activeteleop run master --config MASTER"
depends_on = ["mavlink-bridge"]
[services.operator-console]
command = "{python} -m activeteleop run operator-console --config CONSOLE"
"""


EMULATOR_ARGS = ("--flavour px4 --url udpout:127.0.0.1:UDP --takeoff-speed 6 "
                 "--state-interval 0")


@contextlib.contextmanager
def stack(tmp: Path, services: str) -> Iterator[tuple[str, Bus, list[str]]]:
    """The services (SIM_SERVICES or EMULATOR_SERVICES) running in tmp, with the console on
    a free port: yields (its URL, a Bus, the launcher's lines)."""
    port = zenoh_config.free_port()
    udp = zenoh_config.free_port()
    (tmp / "console.toml").write_text(f'[operator-console]\nport = {port}\n')
    (tmp / "master.toml").write_text('[master]\noperator = "console"\nrealtime = false\n')
    (tmp / "bridge.toml").write_text(f'[mavlink-bridge]\nurl = "udpin:127.0.0.1:{udp}"\n'
                                     "flight_height_m = 32.0\n")
    words = {"EMULATOR_ARGS": EMULATOR_ARGS, "CONSOLE": str(tmp / "console.toml"),
             "MASTER": str(tmp / "master.toml"), "BRIDGE": str(tmp / "bridge.toml"),
             "UDP": str(udp)}
    with running_stack(tmp, services, "operator-console", words) as (_, bus, lines):
        yield f"http://127.0.0.1:{port}/", bus, lines


@contextlib.contextmanager
def browser() -> Iterator:
    """Debian's Chromium, headless, with no network of its own (the flags this machine
    needs)."""
    from playwright import sync_api as playwright_sync

    with playwright_sync.sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


def open_page(b, url: str, errors: list[str]):
    """A new page at url; its console errors and uncaught exceptions go to errors."""
    page = b.new_page(viewport={"width": 1280, "height": 800})
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    return page


def stick_centre(page) -> tuple[float, float, float]:
    """The virtual stick's centre (x, y) on the page and its radius, px."""
    box = page.locator("#stick").bounding_box()
    return box["x"] + box["width"] / 2, box["y"] + box["height"] / 2, box["width"] / 2 - 10



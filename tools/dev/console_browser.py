"""The operator console in Debian's headless Chromium, driven by playwright-python: the small
console stacks (uav-sim or the PX4 emulator, the master on a virtual master, the console) and
the browser, for the browser tests and `activeteleop bench console`.

playwright is a development dependency (pyproject's dev extra); it drives the system's
Chromium (/usr/bin/chromium, which `make test` installs when missing) and never downloads a
browser of its own.
"""

from __future__ import annotations

import contextlib
import secrets
import shutil
from collections.abc import Iterator
from pathlib import Path

from activeteleop import deploy
from activeteleop.services.runtime import zenoh_config
from activeteleop.tools.launcher.background import Bus, running_stack
from activeteleop.tools.launcher.supervisor import Supervisor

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

#: The emulator's stack with the rendered camera of PX4 SITL (deploy/config/camera-sitl.toml):
#: the page gets the images too.
EMULATOR_CAMERA_SERVICES = EMULATOR_SERVICES + """
[services.camera]
command = "{python} -m activeteleop run camera --config CAMERA"
depends_on = ["mavlink-bridge"]
"""

EMULATOR_ARGS = ("--flavour px4 --url udpout:127.0.0.1:UDP --takeoff-speed 6 "
                 "--state-interval 0")


@contextlib.contextmanager
def stack(tmp: Path, services: str) -> Iterator[tuple[str, Bus, list[str]]]:
    """The services (SIM_SERVICES or EMULATOR_SERVICES) running in tmp, with the console on
    a free port: yields (its URL with its token, a Bus, the launcher's lines)."""
    with console_stack(tmp, services) as (url, bus, lines, _):
        yield url, bus, lines


@contextlib.contextmanager
def console_stack(tmp: Path, services: str, console_extra: str = ""
                  ) -> Iterator[tuple[str, Bus, list[str], Supervisor]]:
    """`stack`, and its Supervisor (to stop it, or one service, mid-flight); console_extra:
    more lines of the console's settings table."""
    port = zenoh_config.free_port()
    udp = zenoh_config.free_port()
    token = secrets.token_urlsafe(18)
    (tmp / "console.toml").write_text(f'[operator-console]\nport = {port}\ntoken = "{token}"\n'
                                      f'{console_extra}')
    (tmp / "master.toml").write_text('[master]\noperator = "console"\nrealtime = false\n')
    (tmp / "bridge.toml").write_text(f'[mavlink-bridge]\nurl = "udpin:127.0.0.1:{udp}"\n'
                                     "flight_height_m = 32.0\n")
    words = {"EMULATOR_ARGS": EMULATOR_ARGS, "CONSOLE": str(tmp / "console.toml"),
             "MASTER": str(tmp / "master.toml"), "BRIDGE": str(tmp / "bridge.toml"),
             "UDP": str(udp), "CAMERA": str(deploy.DIR / "config" / "camera-sitl.toml")}
    with running_stack(tmp, services, "operator-console", words) as (sup, bus, lines):
        yield f"http://127.0.0.1:{port}/?token={token}", bus, lines, sup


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



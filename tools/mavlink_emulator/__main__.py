"""Command line: ``python -m activeteleop.tools.mavlink_emulator --flavour px4|ardupilot ...``.

Options: ``--url`` (any pymavlink URL, default ``udpout:127.0.0.1:14540``, where PX4 SITL
sends to an offboard program), ``--system-id`` (1), ``--home-lat/--home-lon/--home-alt``
(44.6, 10.9, 50 m AMSL), ``--rate`` (loop rate, 50 Hz), ``--guided-timeout`` (ArduPilot's
velocity setpoint timeout, 0.5 s), ``--state-interval`` (the JSON state lines on stdout, 0.1 s;
0 disables them), ``--log-level``. SIGINT and SIGTERM stop it cleanly (exit status 0).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import stat
import sys
import threading
from collections.abc import Sequence
from typing import TYPE_CHECKING

from activeteleop.tools.mavlink_emulator.flavours import FLAVOURS, flavour
from activeteleop.tools.mavlink_emulator.vehicle import Home

if TYPE_CHECKING:
    from activeteleop.tools.mavlink_emulator.emulator import LineOut


class PipeLines:
    """A non-blocking pipe for the state lines: a line the reader has no room for is dropped.

    Each line is one ``os.write`` shorter than PIPE_BUF, so it goes whole or not at all.
    """

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.dropped = 0
        os.set_blocking(fd, False)

    def write(self, text: str, /) -> int:
        """Write ``text`` at once, or drop it if the pipe is full."""
        try:
            os.write(self.fd, text.encode())
        except BlockingIOError:
            self.dropped += 1
        return len(text)

    def flush(self) -> None:
        """Nothing is buffered."""


def _state_out() -> LineOut:
    try:
        fd = sys.stdout.fileno()
        is_pipe = stat.S_ISFIFO(os.fstat(fd).st_mode)
    except (AttributeError, OSError, ValueError):
        return sys.stdout
    if not is_pipe:
        return sys.stdout
    sys.stdout.flush()
    return PipeLines(fd)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the emulator."""
    p = argparse.ArgumentParser(prog="python -m activeteleop.tools.mavlink_emulator",
                                description="MAVLink vehicle emulator (PX4 / ArduPilot).")
    p.add_argument("--flavour", required=True, choices=sorted(FLAVOURS))
    p.add_argument("--url", default="udpout:127.0.0.1:14540",
                   help="pymavlink connection URL (default: %(default)s)")
    p.add_argument("--system-id", type=int, default=1)
    p.add_argument("--home-lat", type=float, default=Home.lat_deg)
    p.add_argument("--home-lon", type=float, default=Home.lon_deg)
    p.add_argument("--home-alt", type=float, default=Home.alt_m, help="m AMSL")
    p.add_argument("--rate", type=float, default=50.0, help="loop rate, Hz")
    p.add_argument("--guided-timeout", type=float, default=None,
                   help="ArduPilot velocity setpoint timeout, s (default 0.5)")
    p.add_argument("--takeoff-speed", type=float, default=None,
                   help="m/s (default: the flavour's, 1.5); faster for tests")
    p.add_argument("--state-interval", type=float, default=0.1,
                   help="JSON state line period on stdout, s (0: none)")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing with this key file (as the bridge's "
                        "signing_key_file); unsigned without")
    p.add_argument("--log-level", default="INFO")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the emulator until SIGINT/SIGTERM; returns the exit status."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    from activeteleop.tools.mavlink_emulator.emulator import Emulator

    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    emu = Emulator(flavour(args.flavour), args.url, system_id=args.system_id,
                   home=Home(args.home_lat, args.home_lon, args.home_alt), rate_hz=args.rate,
                   guided_timeout_s=args.guided_timeout, state_interval_s=args.state_interval,
                   state_out=_state_out() if args.state_interval > 0 else None,
                   takeoff_speed=args.takeoff_speed, signing_key_file=args.signing_key)
    logging.getLogger(__name__).info("%s emulator, system %d, on %s", args.flavour,
                                     args.system_id, args.url)
    try:
        emu.run(stop.is_set)
    finally:
        emu.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""`activeteleop run mavlink-bridge [--url URL]`: fly a PX4 or ArduPilot vehicle from the bus.

The I/O shell around node.BridgeNode (the rules are there and in docs/mavlink.md):

- MAVLink 2 over any pymavlink URL (``udpin:HOST:PORT``, ``udpout:HOST:PORT``,
  ``tcp:HOST:PORT``, a serial device ``/dev/ttyUSB0`` with ``baud``), dialect ardupilotmega,
  as an onboard controller: system ``system_id``, component MAV_COMP_ID_ONBOARD_COMPUTER (191),
  a HEARTBEAT at 1 Hz (MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID).
- The vehicle is the (system, component) of the first HEARTBEAT that names PX4 or ArduPilot
  (of ``target_system``, when set); every message from another source is dropped and
  counted in the status's drops as ``mavlink/<system>/<component>`` (node.SourceLock).
  At its first heartbeat, and again after every reconnection, the bridge asks with
  MAV_CMD_SET_MESSAGE_INTERVAL for LOCAL_POSITION_NED at ``telemetry_hz``,
  GLOBAL_POSITION_INT at ``gps_hz`` and ATTITUDE at 10 Hz, and for GPS_GLOBAL_ORIGIN once.
- A receive thread turns LOCAL_POSITION_NED into the UavState and VelocityMeasurement that
  uav-sim publishes, on the same keys (``<vehicle>/uav-sim/state``, ``.../velocity``: the
  ``uav-sim`` segment names the vehicle's role, so vision, estimator and master run unchanged;
  header.source says ``mavlink-bridge``), and GLOBAL_POSITION_INT into the GpsFix
  (``.../uav-sim/gps``, projected about the origin, telemetry.py), with the configured
  covariances. Stamps are the receipt time on the bus clock.
- The main loop at ``setpoint_hz`` streams BridgeNode's velocity setpoint as
  SET_POSITION_TARGET_LOCAL_NED (velocity-only type mask, MAV_FRAME_LOCAL_NED) and sends the
  commands it returns; the master's VelocityCommand (``master/command``, dropped when older
  than the time-out on arrival) and the operator's VehicleCommand (``operator/vehicle-command``,
  `activeteleop vehicle ACTION`) go to the node.
- VehicleStatus on ``<vehicle>/mavlink-bridge/vehicle`` at 2 Hz and at every event (mode
  change, COMMAND_ACK, heartbeat lost/back), which is also logged (rejections as warnings).
- Heartbeat lost: a link that can be reopened (``udpout``, ``tcp``, serial) is closed and
  opened again every ``reconnect_s``; a listening one (``udpin``) just keeps listening.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np

from activeteleop.protocol import messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.mavlink_bridge import autopilots as ap
from activeteleop.services.mavlink_bridge import telemetry
from activeteleop.services.mavlink_bridge.mavlink import (
    DIALECT,
    TYPEMASK_VELOCITY_ONLY,
    mav,
    mavutil,
    setup_signing,
    signing_key,
)
from activeteleop.services.mavlink_bridge.node import BridgeConfig, BridgeNode, SourceLock
from activeteleop.services.runtime import zenoh_node
from activeteleop.services.runtime.settings import load_settings
from activeteleop.services.runtime.zenoh_node import Periodic, ZenohNode

SERVICE = "mavlink-bridge"
STATUS_HZ = 2.0
_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BridgeSettings:
    url: str = "udpin:127.0.0.1:14540"
    baud: int = 57600
    system_id: int = 1
    target_system: int = 0          # 0: the first PX4/ArduPilot heartbeat
    telemetry_hz: float = 50.0
    gps_hz: float = 10.0
    gps_cov_m2: float = 7.5
    velocity_cov_m2ps2: float = 0.5
    reconnect_s: float = 2.0
    signing_key_file: str = ""      # MAVLink 2 signing (mavlink.setup_signing); "": unsigned
    # BridgeNode's, settable per stack (bridge_config maps them by name)
    flight_height_m: float = BridgeConfig.flight_height_m
    command_timeout_s: float = BridgeConfig.command_timeout_s
    max_speed_mps: float = BridgeConfig.max_speed_mps
    max_climb_mps: float = BridgeConfig.max_climb_mps
    setpoint_hz: float = BridgeConfig.setpoint_hz
    heartbeat_timeout_s: float = BridgeConfig.heartbeat_timeout_s
    max_takeoff_altitude_m: float = BridgeConfig.max_takeoff_altitude_m
    ground_link_timeout_s: float = BridgeConfig.ground_link_timeout_s

    def bridge_config(self) -> BridgeConfig:
        names = {f.name for f in fields(BridgeConfig)}
        return BridgeConfig(**{k: v for k, v in asdict(self).items() if k in names})


def check_settings(s: BridgeSettings) -> BridgeSettings:
    """s, or ValueError naming the first bad field (the types were checked by
    settings.load_settings; these are the ranges)."""
    if not s.url:
        raise ValueError(f"{SERVICE}.url must not be empty")
    if s.signing_key_file:
        try:
            signing_key(Path(s.signing_key_file).read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise ValueError(f"{SERVICE}.signing_key_file: {exc}") from None
    if not 1 <= s.system_id <= 255:
        raise ValueError(f"{SERVICE}.system_id must be in 1..255, got {s.system_id}")
    for name in ("telemetry_hz", "gps_hz", "reconnect_s"):
        if not getattr(s, name) > 0:
            raise ValueError(f"{SERVICE}.{name} must be > 0, got {getattr(s, name)}")
    try:
        s.bridge_config()
    except ValueError as exc:
        raise ValueError(f"{SERVICE}.{exc}") from None
    return s


def reopenable(url: str) -> bool:
    """Whether a link can be opened again after a loss (a listening UDP socket need not be)."""
    return not url.startswith(("udpin:", "udp:"))


class MavlinkLink:
    """The pymavlink connection: open/reopen, send under a lock, receive in one thread."""

    def __init__(self, s: BridgeSettings) -> None:
        self.settings = s
        self.lock = threading.Lock()
        self.conn = None
        self.opened = 0

    def open(self) -> None:
        s = self.settings
        conn = mavutil.mavlink_connection(s.url, baud=s.baud, source_system=s.system_id,
                                          source_component=mav.MAV_COMP_ID_ONBOARD_COMPUTER,
                                          dialect=DIALECT, autoreconnect=True)
        if s.signing_key_file:
            setup_signing(conn, s.signing_key_file)
        with self.lock:
            old, self.conn = self.conn, conn
        self.opened += 1
        if old is not None:
            try:
                old.close()
            except Exception:
                _log.debug("closing the old link failed", exc_info=True)

    def send(self, fn_name: str, *args) -> bool:
        with self.lock:
            conn = self.conn
            if conn is None:
                return False
            try:
                getattr(conn.mav, fn_name)(*args)
                return True
            except OSError as exc:   # e.g. udpout before the peer exists, a pulled cable
                _log.debug("send %s failed: %s", fn_name, exc)
                return False

    def recv(self, timeout_s: float):
        conn = self.conn
        if conn is None:
            time.sleep(timeout_s)
            return None
        try:
            return conn.recv_match(blocking=True, timeout=timeout_s)
        except (OSError, ValueError):
            time.sleep(timeout_s)
            return None

    def close(self) -> None:
        with self.lock:
            conn, self.conn = self.conn, None
        if conn is not None:
            try:
                conn.close()
            except Exception:
                _log.debug("close failed", exc_info=True)


class Bridge:
    """The service: a BridgeNode between a MavlinkLink and the bus."""

    def __init__(self, s: BridgeSettings, zn: ZenohNode) -> None:
        self.s = s
        self.zn = zn
        self.node = BridgeNode(s.bridge_config())
        self.lock = threading.Lock()
        self.link = MavlinkLink(s)
        self.sources = SourceLock(s.target_system)
        self.origin: telemetry.GeoOrigin | None = None
        self.last_local_enu: np.ndarray | None = None
        self.outbox: list = []
        self.pubs = {t: zn.publisher(t, service="uav-sim") for t in ("state", "velocity", "gps")}
        self.status_pub = zn.publisher("vehicle")
        self._t0 = time.monotonic()
        self._need_streams = True

    @property
    def target(self) -> tuple[int, int] | None:
        """The vehicle's (system, component), once its first heartbeat is heard."""
        return self.sources.vehicle

    # ---- bus inputs --------------------------------------------------------------------------

    def on_command(self, msg: pb.VelocityCommand) -> None:
        with self.lock:
            self.node.on_master_command(zenoh_node.local_time_s(),
                                        messages.vector(msg.v_s_mps))

    def on_operator(self, msg: pb.VehicleCommand) -> None:
        with self.lock:
            t = zenoh_node.local_time_s()
            self.outbox += self.node.on_operator(t, msg.action, msg.takeoff_altitude_m,
                                                 self.zn.clock.engage_refusal(t))

    # ---- MAVLink receive thread ----------------------------------------------------------

    def receive_loop(self) -> None:
        while not self.zn.stop.is_set():
            msg = self.link.recv(0.1)
            if msg is None:
                continue
            try:
                self._on_mavlink(msg)
            except Exception:
                _log.exception("handling %s failed", msg.get_type())

    def _on_mavlink(self, msg) -> None:
        kind = msg.get_type()
        t = zenoh_node.local_time_s()
        if kind == "BAD_DATA":      # garbage, or unsigned / wrongly signed when signing is on
            self.zn.drops.drop("mavlink/bad-data", "decode", str(getattr(msg, "reason", "")))
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        locked = self.sources.vehicle
        if not self.sources.accept(src, msg.autopilot if kind == "HEARTBEAT" else None):
            self.zn.drops.drop(f"mavlink/{src[0]}/{src[1]}", "source",
                               f"{kind} from system {src[0]} component {src[1]}, not the "
                               f"vehicle {self.sources.vehicle}")
            return
        if locked is None:
            _log.info("vehicle: system %d component %d", *src)
        if kind == "HEARTBEAT":
            with self.lock:
                was = self.node.connected
                self.node.on_heartbeat(t, msg.autopilot, msg.base_mode, msg.custom_mode)
                if not was:
                    self._need_streams = True
            return
        if kind == "COMMAND_ACK":
            with self.lock:
                self.node.on_ack(msg.command, msg.result)
        elif kind == "LOCAL_POSITION_NED":
            self._on_local(msg)
        elif kind == "GLOBAL_POSITION_INT":
            self._on_global(msg)
        elif kind == "ATTITUDE":
            with self.lock:
                self.node.on_attitude(msg.roll, msg.pitch, msg.yaw)
        elif kind == "GPS_GLOBAL_ORIGIN":
            self.origin = telemetry.GeoOrigin(msg.latitude * 1e-7, msg.longitude * 1e-7,
                                              msg.altitude * 1e-3)
        elif kind == "STATUSTEXT":
            _log.info("vehicle says: %s", msg.text)

    def _on_local(self, msg) -> None:
        p, v = telemetry.local_position_enu(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
        with self.lock:
            self.node.on_local_position(np.array([msg.x, msg.y, msg.z]))
            following = self.node.engaged and self.node.command_age(
                zenoh_node.local_time_s()) < self.node.config.command_timeout_s
        self.last_local_enu = p
        stamp = zenoh_node.now_ns()
        pub = self.pubs["state"]
        pub.put(messages.uav_state(pub.header(stamp), p, v, self.s.flight_height_m,
                                   hovering=not following))
        pub = self.pubs["velocity"]
        pub.put(messages.velocity_measurement(pub.header(stamp), v, self.s.velocity_cov_m2ps2))

    def _on_global(self, msg) -> None:
        lat, lon, alt = telemetry.global_position_int(msg.lat, msg.lon, msg.alt)
        with self.lock:
            self.node.on_global_position(alt, msg.relative_alt * 1e-3)
        if self.origin is None:
            if self.last_local_enu is None:
                return
            self.origin = telemetry.origin_from_pair(lat, lon, alt, self.last_local_enu)
            _log.info("no GPS_GLOBAL_ORIGIN: origin %.7f %.7f %.2f m from the first fix",
                      self.origin.lat_deg, self.origin.lon_deg, self.origin.alt_m)
        pub = self.pubs["gps"]
        pub.put(messages.gps_fix(pub.header(zenoh_node.now_ns()),
                                 telemetry.geodetic_to_enu(lat, lon, alt, self.origin),
                                 self.s.gps_cov_m2))

    # ---- main loop ---------------------------------------------------------------------------

    def _send_command(self, cmd) -> None:
        if self.target is None:
            return
        _log.info("-> %s %s", cmd.name, ", ".join(f"{p:g}" for p in cmd.params))
        self.link.send("command_long_send", self.target[0], self.target[1], cmd.command, 0,
                       *cmd.params)

    def _request_streams(self) -> None:
        for msg_id, hz in ((mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, self.s.telemetry_hz),
                           (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, self.s.gps_hz),
                           (mav.MAVLINK_MSG_ID_ATTITUDE, 10.0)):
            self._send_command(ap.message_interval(msg_id, hz))
        # even with an origin taken from the first fix: the vehicle's own replaces it
        self._send_command(ap.request_message(mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN))

    def _publish_status(self, t: float) -> None:
        with self.lock:
            fields_ = self.node.status(t)
        pub = self.status_pub
        pub.put(pb.VehicleStatus(header=pub.header(zenoh_node.now_ns()), **fields_))

    def run(self) -> int:
        self.link.open()
        rx = threading.Thread(target=self.receive_loop, name="mavlink-rx", daemon=True)
        rx.start()
        self.zn.ready()
        _log.info("MAVLink on %s as system %d component %d", self.s.url, self.s.system_id,
                  mav.MAV_COMP_ID_ONBOARD_COMPUTER)
        loop = Periodic(self.s.setpoint_hz, self.zn.stop)
        next_heartbeat = next_status = next_reopen = 0.0
        try:
            while not self.zn.stop.is_set():
                t = zenoh_node.local_time_s()
                with self.lock:
                    tick = self.node.tick(t)
                    commands, self.outbox = self.outbox + tick.commands, []
                    events = self.node.take_events()
                    need_streams, self._need_streams = self._need_streams, False
                    lost = not self.node.connected and self.node.lost_reported
                if t >= next_heartbeat:
                    next_heartbeat = t + 1.0
                    self.link.send("heartbeat_send", mav.MAV_TYPE_ONBOARD_CONTROLLER,
                                   mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)
                if self.target is not None:
                    vx, vy, vz = (float(x) for x in tick.velocity_ned)
                    self.link.send("set_position_target_local_ned_send",
                                   int(1000 * (t - self._t0)) & 0xFFFFFFFF, self.target[0],
                                   self.target[1], mav.MAV_FRAME_LOCAL_NED, TYPEMASK_VELOCITY_ONLY,
                                   0.0, 0.0, 0.0, vx, vy, vz, 0.0, 0.0, 0.0, 0.0, 0.0)
                    if need_streams and self.node.connected:
                        self._request_streams()
                for cmd in commands:
                    self._send_command(cmd)
                for text in events:
                    level = logging.WARNING if any(w in text for w in (
                        "REJECTED", "DENIED", "FAILED", "UNSUPPORTED", "lost", "refused",
                        "gave up", "left")) else logging.INFO
                    _log.log(level, "%s", text)
                if lost and reopenable(self.s.url) and t >= next_reopen:
                    next_reopen = t + self.s.reconnect_s
                    _log.info("reopening %s", self.s.url)
                    self.link.open()
                if events or t >= next_status:
                    next_status = t + 1.0 / STATUS_HZ
                    self._publish_status(t)
                loop.wait()
        finally:
            self.zn.stop.set()
            rx.join(timeout=2.0)
            self.link.close()
        return 0


def load(config: str | None, **overrides) -> BridgeSettings:
    s = load_settings(config, SERVICE, BridgeSettings())
    s = replace(s, **{k: v for k, v in overrides.items() if v is not None})
    try:
        return check_settings(s)
    except ValueError as exc:
        raise ValueError(f"{config}: {exc}" if config else str(exc)) from None


def main(config: str | None = None, url: str | None = None) -> int:
    zenoh_node.configure_logging(SERVICE)
    try:
        s = load(config, url=url)
    except ValueError as exc:
        print(f"activeteleop run {SERVICE}: {exc}", file=sys.stderr, flush=True)
        return 2
    zn = ZenohNode(SERVICE)
    zn.serve_settings(s)
    try:
        bridge = Bridge(s, zn)
        zn.subscribe("master", "command", bridge.on_command, max_age_s=s.command_timeout_s)
        zn.subscribe("operator", "vehicle-command", bridge.on_operator, max_age_s=5.0)
        return bridge.run()
    finally:
        zn.close()

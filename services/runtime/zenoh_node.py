"""The shared shell of a service process over Zenoh (the thin layer around a pure node).

A `ZenohNode` opens the session from the launcher's environment (zenoh_config), declares
publishers (each with its own codec.HeaderStamper), subscribers that decode with codec.Decoder
and one shared codec.DropCounters (a bad payload is counted, logged at a limited rate and
dropped; the handler never sees it), publishes the service's ServiceStatus periodically, and
announces the service with its liveliness token once `ready()` is called. SIGINT and SIGTERM
set `stop`; `close()` undeclares everything.

Clocks: every stamp on the bus is ``time.time_ns()``. A subscriber drops a message stamped
more than FUTURE_TOLERANCE_S ahead of the local clock, and, when given `max_age_s`, one older
than that on arrival (clock skew between hosts then fails safe: nothing is accepted). Time-outs
inside a process run on its monotonic clock (`local_time_s`), from the time of receipt, so a
forged future stamp cannot keep a command or a force fresh and a step of the wall clock cannot
stretch a time-out or the UAV's integration step.

Service settings files are read by :mod:`activeteleop.services.runtime.settings`.
"""

from __future__ import annotations

import contextlib
import logging
import os
import secrets
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh
from google.protobuf.message import Message

from activeteleop.protocol import access, codec, keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.runtime import clock_sync, live_settings, producers, zenoh_config

_log = logging.getLogger(__name__)
DEFAULT_VEHICLE = "uav1"
STATUS_PERIOD_S = 1.0


#: How far ahead of the local clock a stamp may be (clock offset between hosts, s).
FUTURE_TOLERANCE_S = 0.5


def now_ns() -> int:
    """The bus clock (ns since the epoch)."""
    return time.time_ns()


def arrival_verdict(
    stamp_ns: int, arrival_ns: int, max_age_s: float | None
) -> tuple[str, str] | None:
    """None if a message stamped stamp_ns may be used on arrival at arrival_ns, else the drop
    (kind, detail): stamped more than FUTURE_TOLERANCE_S ahead, or older than max_age_s."""
    age_s = (arrival_ns - stamp_ns) * 1e-9
    if age_s < -FUTURE_TOLERANCE_S:
        return "future", f"stamp {-age_s:.3f} s ahead"
    if max_age_s is not None and age_s > max_age_s:
        return "stale", f"{age_s:.3f} s old on arrival"
    return None


def local_time_s() -> float:
    """The process's monotonic clock (s), for time-outs and integration steps."""
    return time.monotonic_ns() * 1e-9


def qos_options(key: str) -> dict[str, Any]:
    """declare_publisher's priority, express and congestion_control for a key, from the key
    table's QoS of its family (keys.QOS; Zenoh's defaults for a key outside the table)."""
    try:
        _, service, topic = keys.parse(key)
        qos = keys.qos(service, topic)
    except ValueError:
        qos = keys.DEFAULT_QOS
    return {"priority": getattr(zenoh.Priority, qos.priority), "express": qos.express,
            "congestion_control": getattr(zenoh.CongestionControl, qos.congestion)}


#: A publisher logs the messages it refuses at most once per this many seconds.
REFUSAL_LOG_INTERVAL_S = 5.0


class Publisher:
    """A publisher of one key: stamps headers, validates (codec.encode) and puts. Refused
    messages are counted in a codec.DropCounters of its own (kind ``refused``), which logs the
    first at once and later ones at most every `log_interval_s`, each line saying how many it
    stands for (a node producing NaN at 1 kHz must not flood its log).

    clock: monotonic seconds (inject a fake one in tests)."""

    def __init__(self, session: zenoh.Session, key: str, source: str, *,
                 instance: str = "", log_interval_s: float = REFUSAL_LOG_INTERVAL_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.key = key
        self.message_type = codec.message_type_for_key(key)
        self.encoding = codec.encoding(self.message_type)
        self._zenoh_encoding = zenoh.Encoding(self.encoding)
        self.stamper = codec.HeaderStamper(source, instance=instance)
        self._pub = session.declare_publisher(key, **qos_options(key))
        self.sent = 0
        self.refusals = codec.DropCounters(interval_s=log_interval_s, clock=clock, logger=_log)

    def header(self, stamp_ns: int) -> pb.Header:
        return self.stamper.header(stamp_ns)

    def put(self, msg: Message) -> bool:
        """Publish msg (its header already made with `header`); False if it failed validation
        (NaN, inf, bad shape: never leaves the node)."""
        try:
            payload = codec.encode(msg)
        except codec.InvalidMessageError as exc:
            self.refusals.drop(self.key, "refused", str(exc))
            return False
        self._pub.put(payload, encoding=self._zenoh_encoding)
        self.sent += 1
        return True

    @property
    def refused(self) -> int:
        """Messages refused so far (not published)."""
        return self.refusals.count()

    def undeclare(self) -> None:
        with contextlib.suppress(Exception):  # already closed with the session
            self._pub.undeclare()


#: The vehicle id of a subscription to every vehicle's topics (ZenohNode.subscribe_topics).
ANY_VEHICLE = "*"
#: The exit code of a service that refuses to be a second producer (producers.py).
EXIT_CONFLICT = 2


def key_topic(key: str) -> str:
    """'uav1/uav-sim/state' of a bus key."""
    vehicle, service, topic = keys.parse(key)
    return f"{vehicle}/{service}/{topic}"


def vehicle_id() -> str:
    """The vehicle of a service started without one named: the launcher's, or uav1."""
    return os.environ.get(zenoh_config.ENV_VEHICLE) or DEFAULT_VEHICLE


def alone_notice(service: str, where: str) -> str:
    """The first line of a service that joined no stack (zenoh_config.session_plan)."""
    bus = f"listening on {where}" if where else "with no listener"
    return (f"{service}: alone on a bus of its own ({bus}); it joined no running stack: "
            f"to join one, activeteleop run {service} --stack NAME")


class ZenohNode:
    """Session, liveliness, publishers, decoding subscribers, status and signals of a service."""

    def __init__(self, service: str, vehicle: str | None = None,
                 install_signals: bool = True, attach: bool = False) -> None:
        """attach: a tool (`activeteleop record`) that joins the running stack by itself; a
        service joins one only when the environment names it (zenoh_config), and says on its
        first line when it is alone on a bus of its own."""
        self.service = service
        self.vehicle = vehicle or os.environ.get(zenoh_config.ENV_VEHICLE) or DEFAULT_VEHICLE
        self.stop = threading.Event()
        self.drops = codec.DropCounters(interval_s=5.0)
        plan = zenoh_config.session_plan(attach=attach, name=service)
        if plan.alone and not attach:
            print(alone_notice(service, plan.where), file=sys.stderr, flush=True)
        self.alone = plan.alone
        self.instance = os.environ.get(zenoh_config.ENV_INSTANCE) or secrets.token_hex(4)
        self.replaces = tuple(zenoh_config.split_endpoints(
            os.environ.get(zenoh_config.ENV_REPLACES)))
        self.started_ns = now_ns()
        self.stack = os.environ.get(zenoh_config.ENV_STACK) or "-"
        self.host = producers.host_chunk()
        self._claims: list[Any] = []
        self._settled = False
        self.session = zenoh.open(plan.config)
        self.role = os.environ.get(zenoh_config.ENV_ROLE) or None
        self._clock_watch: clock_sync.ClockWatch | None = None
        if self.role in access.ROLES and os.environ.get(zenoh_config.ENV_ROUTER):
            other = next(r for r in access.ROLES if r != self.role)
            self._clock_watch = clock_sync.ClockWatch(self.session, other)
            self.clock: clock_sync.ClockOffset = self._clock_watch.offset
        else:
            self.clock = clock_sync.SameHost()
        self._publishers: list[Publisher] = []
        self._subscribers: list[Any] = []
        self._token: Any = None
        self._settings_queryable: Any = None
        self._status_pub = self.publisher(keys.STATUS_TOPIC, service=service)
        self._status_thread: threading.Thread | None = None
        self.source = f"{service}@{os.getpid()}"
        if install_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, self._on_signal)

    def _on_signal(self, signum: int, _frame: object) -> None:
        self.stop.set()

    def key(self, topic: str, service: str | None = None) -> str:
        return keys.key(self.vehicle, service or self.service, topic)

    def publisher(self, topic: str, service: str | None = None, vehicle: str | None = None
                  ) -> Publisher:
        """A publisher of this node's (or `vehicle`'s) topic, undeclared by `close` after the
        subscribers, so that no handler puts on it once it is gone."""
        key = keys.key(vehicle or self.vehicle, service or self.service, topic)
        if keys.source_policy(service or self.service, topic) != keys.ANY_SOURCE:
            self.claim(key)
        pub = Publisher(self.session, key, source=self.service, instance=self.instance)
        self._publishers.append(pub)
        return pub

    def claim(self, key: str) -> None:
        """Claim key as its one producer before publishing it (services/runtime/producers.py):
        ProducerConflictError (this node closed) when another live producer holds it. The claim is
        watched for the rest of the node's life: a younger producer that tries is logged (it
        refuses itself), an older one that comes to light late ends this process (exit 2)."""
        if not self._settled:
            self._settled = True
            if not self.alone:
                producers.settle(lambda: len(list(self.session.info.peers_zid())),
                                 min_peers=1)
        mine = producers.Claim(key, self.service, self.instance, self.started_ns, self.stack,
                               self.host)
        try:
            self._claims.append(producers.claim_producer(self.session, mine, self.replaces))
        except producers.ProducerConflictError:
            self.close()
            raise
        self._subscribers.append(self.session.liveliness().declare_subscriber(
            keys.claims_of(key), lambda sample: self._on_claim(mine, sample)))

    def _on_claim(self, mine: producers.Claim, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        try:
            other = producers.Claim.parse(str(sample.key_expr))
        except ValueError:
            return
        if producers.conflicts(mine, [other], self.replaces):
            line = str(producers.ProducerConflictError(mine, other))
            print(f"{self.service}: {line}", file=sys.stderr, flush=True)
            _log.error("%s", line)
            os._exit(EXIT_CONFLICT)
        if other.instance != mine.instance and producers.conflicts(other, [mine]):
            _log.warning("refused a second producer of %s: %s tried to start beside this "
                         "one (%s)", key_topic(mine.key), other.describe(), mine.describe())

    def subscribe(
        self,
        service: str,
        topic: str,
        handler: Callable[[Any], None],
        max_age_s: float | None = None,
        vehicle: str | None = None,
        min_interval_s: float = 0.0,
    ) -> None:
        """handler(message) for every payload on (service, topic) of this node's vehicle (or
        of `vehicle`) that decodes and validates and whose stamp is neither in the future nor
        (with max_age_s) stale on arrival; the rest is counted in `drops`. An exception in
        handler is logged, never raised. With min_interval_s, a sample that arrives sooner
        than that after the last one taken is skipped before it is decoded (a subscriber that
        needs a 200 Hz topic at a lower rate saves the decoding)."""
        self.subscribe_topics(service, {topic: handler}, max_age_s, vehicle, min_interval_s)

    def subscribe_topics(
        self,
        service: str,
        handlers: dict[str, Callable[[Any], None]],
        max_age_s: float | None = None,
        vehicle: str | None = None,
        min_interval_s: float = 0.0,
    ) -> None:
        """`subscribe` for several one-chunk topics of one service through ONE subscriber on
        ``<service>/*``, so that their samples reach the handlers in the order they arrived
        (separate subscribers are called back independently: under load a GPS fix can come
        after a later velocity sample). Samples of other topics are ignored undecoded.
        With vehicle ANY_VEHICLE ("*") the topics of every vehicle, each key decoded and its
        drops counted on its own, and the handler is called as handler(message, vehicle)."""
        vehicle = vehicle or self.vehicle
        every_vehicle = vehicle == ANY_VEHICLE
        prefix = f"{keys.PREFIX}/{keys.VERSION}/{vehicle}/{service}"
        if len(handlers) == 1:
            (topic,) = handlers
            keyexpr = f"{prefix}/{topic}" if every_vehicle else keys.key(vehicle, service, topic)
        else:
            if any("/" in t for t in handlers):
                raise ValueError("subscribe_topics: topics of one key chunk only")
            keyexpr = f"{prefix}/*"
        routes: dict[str, tuple[Callable[..., None], codec.Decoder, str,
                                producers.SourceLock]] = {}

        def route_of(key: str) -> tuple[Callable[..., None], codec.Decoder, str,
                                        producers.SourceLock] | None:
            """(handler, decoder, vehicle, source lock) of a key (made at its first sample
            with every vehicle), None for a key of another topic."""
            route = routes.get(key)
            if route is None and every_vehicle:
                try:
                    v, s, t = keys.parse(key)
                except ValueError:
                    return None
                if s != service or t not in handlers:
                    return None
                route = routes[key] = (handlers[t], codec.decoder_for_key(key, self.drops), v,
                                       producers.SourceLock(keys.source_policy(s, t)))
            return route

        if not every_vehicle:
            for t, h in handlers.items():
                key = keys.key(vehicle, service, t)
                routes[key] = (h, codec.decoder_for_key(key, self.drops), vehicle,
                               producers.SourceLock(keys.source_policy(service, t)))
        remote = self.role is not None and access.SERVICE_ROLE.get(service) not in (
            None, self.role)

        taken: dict[str, float] = {}

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            route = route_of(key)
            if route is None:
                return
            if min_interval_s > 0:
                now = time.monotonic()
                if now - taken.get(key, float("-inf")) < min_interval_s:
                    return
                taken[key] = now
            handler, decoder, source, lock = route
            msg = decoder(sample.payload, key=key, encoding=str(sample.encoding))
            if msg is None:
                return
            arrival = now_ns()
            if remote:       # stamped by the other host's clock: compare with its time
                offset = self.clock.offset_s(local_time_s())
                arrival += int((offset or 0.0) * 1e9)
            verdict = arrival_verdict(msg.header.stamp_ns, arrival, max_age_s)
            if verdict is not None:
                self.drops.drop(key, *verdict)
                return
            foreign = lock.admit(msg.header.source, msg.header.instance, time.monotonic())
            if foreign is not None:
                self.drops.drop(key, "foreign-source", foreign)
                return
            try:
                if every_vehicle:
                    handler(msg, source)
                else:
                    handler(msg)
            except Exception:
                _log.exception("handler of %s failed", key)

        self._subscribers.append(self.session.declare_subscriber(keyexpr, on_sample))

    def subscribe_raw(self, key_expr: str, callback: Callable[[Any], None]) -> None:
        """A subscriber of raw samples, not decoded (the recorder, viz and the link relay
        forward bytes), undeclared by `unsubscribe` or `close` like every other."""
        self._subscribers.append(self.session.declare_subscriber(key_expr, callback))

    def unsubscribe(self) -> None:
        """Undeclare every subscriber now (e.g. before draining what they queued)."""
        subs, self._subscribers = self._subscribers, []
        for sub in subs:
            with contextlib.suppress(Exception):
                sub.undeclare()

    def serve_settings(self, settings: Any) -> None:
        """Answer queries of this service's settings key with settings (live_settings.py)."""
        if self._settings_queryable is not None:
            self._settings_queryable.undeclare()
        self._settings_queryable = live_settings.serve(
            self.session, self.key(keys.SETTINGS_TOPIC), settings,
            os.environ.get(zenoh_config.ENV_INSTANCE) or None)

    def ready(self) -> None:
        """Declare the liveliness token and start the periodic ServiceStatus."""
        instance = os.environ.get(zenoh_config.ENV_INSTANCE) or None
        self._token = self.session.liveliness().declare_token(
            keys.liveliness_key(self.vehicle, self.service, instance))
        self._status_thread = threading.Thread(target=self._status_loop, daemon=True,
                                               name="status")
        self._status_thread.start()
        _log.info("%s ready (vehicle %s)", self.service, self.vehicle)

    def publish_status(self) -> None:
        pub = self._status_pub
        pub.put(messages.service_status(pub.header(now_ns()), self.drops.by_key()))

    def _status_loop(self) -> None:
        while not self.stop.wait(STATUS_PERIOD_S):
            try:
                self.publish_status()
            except Exception:
                _log.exception("status publication failed")

    def close(self) -> None:
        self.stop.set()
        if self._clock_watch is not None:
            self._clock_watch.close()
        if self._status_thread is not None:
            self._status_thread.join(timeout=2.0)
        self.unsubscribe()
        for declared in (self._token, self._settings_queryable, *self._claims):
            if declared is not None:
                with contextlib.suppress(Exception):
                    declared.undeclare()
        for pub in self._publishers:
            pub.undeclare()
        with contextlib.suppress(Exception):
            self.session.close()


class Periodic:
    """A real-time loop at rate_hz: `wait()` sleeps until the next deadline and returns the
    bus time (ns) of the tick. A tick late by more than one period skips the missed deadlines
    (counted in `overruns`; `skipped` says how many the last wait skipped) instead of bursting
    to catch up, so a node whose model advances by a fixed step can step `1 + skipped` times to
    stay on real time."""

    def __init__(self, rate_hz: float, stop: threading.Event | None = None) -> None:
        if not rate_hz > 0:
            raise ValueError("rate_hz must be positive")
        self.period_ns = round(1e9 / rate_hz)
        self.stop = stop
        self._next = time.monotonic_ns()
        self.overruns = 0
        self.ticks = 0
        self.skipped = 0

    def wait(self) -> int:
        self._next += self.period_ns
        now = time.monotonic_ns()
        delay = self._next - now
        self.skipped = 0
        if delay > 0:
            time.sleep(delay * 1e-9)
        elif -delay > self.period_ns:
            self.overruns += 1
            self.skipped = int(-delay // self.period_ns)
            self._next = now
        self.ticks += 1
        return now_ns()


def configure_logging(service: str) -> None:
    level = os.environ.get("ACTIVETELEOP_LOG", "info").upper()
    logging.basicConfig(level=getattr(logging, level, logging.INFO),
                        format=f"%(asctime)s {service} %(levelname)s %(name)s: %(message)s")

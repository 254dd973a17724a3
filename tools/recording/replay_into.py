"""`activeteleop replay FLIGHT.mcap --into estimator --out DIR`: a recording into fresh services.

Starts the stack ``deploy/replay-<service>.toml`` (a fresh estimator and a recorder, with the
launcher's output folder DIR) on a private loopback Zenoh, waits until every service in it is
ready, replays the recording onto that Zenoh (tools.replay.replay_online, at ``--rate``)
without the keys of the replaced service (``activeteleop/v1/*/<service>/**``: the fresh one
publishes its own) and of the old recorder, waits ``settle_s`` for the last outputs, then stops
the stack. DIR/recording.mcap is the flight again, with the fresh service's outputs in place of
the recorded ones; ``activeteleop plot`` and Foxglove open it like any recording.

The replayed messages keep their recorded stamps, and the estimator works in stamp time (it
buffers samples by stamp up to each image's stamp), so a replay at 2x feeds it the same
sequence as the flight, faster; how much the estimates differ from the recorded ones is what
two independent runs of a live, asynchronous pipeline differ by (message interleaving on
arrival), not a bit-exact reproduction: that is the offline replay's job (``--offline``).
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from activeteleop import deploy
from activeteleop.protocol import keys
from activeteleop.tools.recording import replay

#: The services a recording can be replayed into, and the shipped stack (in deploy/) of each.
STACKS = {"estimator": "replay-estimator"}


def stack_file(service: str) -> Path:
    """The shipped stack deploy/replay-<service>.toml."""
    if service not in STACKS:
        raise ValueError(f"cannot replay into {service!r} (known: {', '.join(STACKS)})")
    return deploy.stack_path(STACKS[service])


def excluded_keys(service: str) -> list[str]:
    """The recorded keys not replayed: the replaced service's and the old recorder's."""
    base = f"{keys.PREFIX}/{keys.VERSION}/*"
    return [f"{base}/{service}/**", f"{base}/recorder/**"]


@dataclass
class IntoResult:
    published: int = 0
    code: int = 0
    recording: list[Path] = field(default_factory=list)
    report: object = None


def replay_into(
    path: str | Path, service: str, out_dir: str | Path, *, rate: float = 1.0,
    start_offset_s: float = 0.0, ready_timeout_s: float = 60.0, settle_s: float = 1.5,
    progress: bool = True, echo=None, stack: str | Path | None = None,
) -> IntoResult:
    """Replay a recording into a fresh `service` (see the module doc); returns what happened.
    `stack`: another stack file than deploy/replay-<service>.toml (a benchmark's variant)."""
    import zenoh

    from activeteleop.tools.launcher.stack import load_stack
    from activeteleop.tools.launcher.supervisor import Supervisor

    replay.mcap_io.recording_files(path)  # FileNotFoundError before anything starts
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    stack = load_stack(stack_file(service) if stack is None else stack)
    sup = Supervisor(stack, out_dir=out, echo=echo)
    codes: list[int] = []
    runner = threading.Thread(target=lambda: codes.append(sup.run(None)), daemon=True)
    runner.start()
    result = IntoResult()
    session = None
    try:
        _wait(lambda: bool(sup.endpoints) or not runner.is_alive(), 10.0)
        if not sup.endpoints:
            raise RuntimeError("the launcher did not open its Zenoh session")
        names = set(stack.services)
        if not _wait(lambda: names <= {e.service for e in sup.events_of(kind="ready")}
                     or not runner.is_alive(), ready_timeout_s):
            raise RuntimeError(f"the services {sorted(names)} were not ready within "
                               f"{ready_timeout_s:.0f} s")
        if not runner.is_alive():
            raise RuntimeError(f"the stack stopped: {sup.stop_reason}")
        session = zenoh.open(sup.session_config("test"))
        res = replay.replay_online(path, rate=rate, exclude=excluded_keys(service),
                                   start_offset_s=start_offset_s, progress=progress,
                                   session=session)
        result.published, result.report = res.published, res.report
        time.sleep(settle_s)
    finally:
        if session is not None:
            session.close()
        sup.request_stop("replay done")
        runner.join(timeout=60)
    result.code = codes[0] if codes else 1
    result.recording = sorted(out.glob("recording*.mcap"))
    return result


def _wait(predicate, timeout_s: float, poll_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return bool(predicate())


def main(args) -> int:
    """`activeteleop replay FILE --into SERVICE --out DIR` (arguments from cli.build_parser)."""
    if args.out is None:
        print("activeteleop replay: --into needs --out DIR (the fresh stack's output folder)",
              file=sys.stderr)
        return 2
    try:
        res = replay_into(args.file, args.into, args.out, rate=args.rate,
                          start_offset_s=args.start_offset,
                          progress=not args.quiet and sys.stderr.isatty())
    except (ValueError, FileNotFoundError, RuntimeError) as exc:
        print(f"activeteleop replay: {exc}", file=sys.stderr)
        return 2
    print(f"replay: published {res.published} messages into a fresh {args.into} "
          f"(launcher exit {res.code})")
    if res.report is not None:
        print(f"read: {res.report.summary()}")
    shown = ", ".join(str(p) for p in res.recording) or "(no recording)"
    print(f"recording with the fresh {args.into}'s outputs: {shown}")
    return 0 if res.code == 0 and res.recording else 1

"""activeteleop: shared-control teleoperation of a camera quadrotor with active structure from
motion. Run a stack of services (up), one service (run), the paper's experiments, the
operator's vehicle commands, recordings (record, replay, plot, report, info, export), the
running bus (topic), two-host demos and benchmarks.

examples:
  activeteleop up sim --duration 60 --out out/run     the simulated system (deploy/sim.toml)
  activeteleop report --out out/sim --duration 60     the main job (make run)
  activeteleop plot out/run/recording.mcap --out out/plots
  activeteleop export ros2 out/run/recording.mcap --out out/run/flight_ros2.mcap
  activeteleop demo netns --duration 60 --out out/netns   (as root)"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from activeteleop.services.runtime.package import installed_version

EXPERIMENTS = ("fig3", "fig4", "explore", "hover")


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None


def _positive_float(text: str) -> float:
    value = _number(text)
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a number above 0, got {text}")
    return value


def _non_negative_float(text: str) -> float:
    value = _number(text)
    if not 0 <= value < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a number of at least 0, got {text}")
    return value


class _Parser(argparse.ArgumentParser):
    """A parser whose errors are one line (the usage is one --help away)."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _int_in(low: int, high: int, what: str = "an integer"):
    """An argparse type: an integer in low..high."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not {what}: {text!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"must be in {low}..{high}, got {value}")
        return value
    return parse


def _unit_interval(text: str) -> float:
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must lie in [0, 1], got {value}")
    return value


def _delays(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"comma-separated delays in ms, got {text!r}") from None
    if not values or any(not v >= 0 for v in values):
        raise argparse.ArgumentTypeError(f"delays must be >= 0 ms, got {text!r}")
    return values


def _non_negative_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"seconds, got {text!r}") from None
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0 s, got {text!r}")
    return value


def _fleet_sizes(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"comma-separated fleet sizes, got {text!r}") from None
    if not values or any(v < 1 for v in values):
        raise argparse.ArgumentTypeError(f"fleet sizes must be >= 1, got {text!r}")
    return values


def _experiment(args: argparse.Namespace) -> int:
    from activeteleop.tools.experiments import runner

    names = EXPERIMENTS if args.name == "all" else (args.name,)
    if args.acceptance is not None and args.name == "fig3":
        raise SystemExit("--acceptance: fig3 has no operator on the stylus (F_h = 0)")
    if args.acceptance is not None and args.name == "hover":
        raise SystemExit("--acceptance: hover has no operator (the command is zero)")
    if args.delays is not None and args.name != "delay":
        raise SystemExit("--delays is for the delay experiment")
    if args.uavs is not None and args.name != "fleet":
        raise SystemExit("--uavs is for the fleet experiment")
    if args.warmup is not None and args.name != "fleet":
        raise SystemExit("--warmup is for the fleet experiment")
    for name in names:
        out = Path(args.out) / name if args.name == "all" else Path(args.out)
        summary = runner.run_experiment(name, seeds=args.seeds, out=out, progress=not args.quiet,
                                        acceptance=args.acceptance, delays_ms=args.delays,
                                        sizes=args.uavs, warmup_s=args.warmup)
        print(f"{name}: summary and plots in {out}/ (summary.json)")
        print(runner.summary_table(name, summary))
    return 0


def _bench(args: argparse.Namespace) -> int:
    if args.target == "latency":
        from activeteleop.tools.bench import latency

        return latency.main(json_path=args.json)
    if args.target == "master-loop":
        from activeteleop.tools.bench import master_loop

        return master_loop.main(json_path=args.json, load=args.load,
                                **({} if args.duration is None else {"duration_s": args.duration}))
    if args.target == "transport":
        from activeteleop.tools.bench import transport

        return transport.main(json_path=args.json)
    if args.target == "vision":
        from activeteleop.tools.bench import vision

        return vision.main(json_path=args.json)
    if args.target == "replay-order":
        from activeteleop.tools.bench import replay_order

        return replay_order.main(json_path=args.json)
    if args.target == "console":
        from activeteleop.tools.bench import console

        return console.main(json_path=args.json)
    if args.target == "stack":
        from activeteleop.tools.bench import stack

        return stack.main(json_path=args.json, duration_s=args.duration, stack=args.stack,
                          viz=not args.no_viz, out=args.out, features=args.features,
                          image=args.image, buses=args.bus)
    if args.target == "recorder":
        from activeteleop.tools.bench import recorder

        return recorder.main(json_path=args.json, duration_s=args.duration)
    from activeteleop.tools.bench import estimator

    return estimator.main(json_path=args.json, sizes=args.sizes)


def _up(args: argparse.Namespace) -> int:
    from activeteleop import deploy
    from activeteleop.tools.launcher import up

    try:
        stack = deploy.stack_path(args.stack or "sim")
        return up(stack, args.duration, Path(args.out) if args.out else None)
    except (ValueError, FileNotFoundError) as exc:  # StackError is a ValueError
        print(f"activeteleop up: {exc}", file=sys.stderr)
        return 2


SERVICES = {
    "master": "activeteleop.services.master.service",
    "uav-sim": "activeteleop.services.uav_sim.service",
    "vision": "activeteleop.services.vision.service",
    "estimator": "activeteleop.services.estimator.service",
    "map": "activeteleop.services.map.service",
    "group": "activeteleop.services.fleet.service",
    "recorder": "activeteleop.services.recorder.service",
    "viz": "activeteleop.services.viz.service",
    "camera": "activeteleop.services.camera.service",
    "mavlink-bridge": "activeteleop.services.mavlink_bridge.service",
    "link": "activeteleop.services.link.service",
    "operator-console": "activeteleop.services.console.service",
    "input": "activeteleop.services.input.service",
    "preview": "activeteleop.services.preview.service",
}


def _run(args: argparse.Namespace) -> int:
    import importlib

    from activeteleop.services.runtime.producers import ProducerConflictError

    module = importlib.import_module(SERVICES[args.service])
    if args.url is not None and args.service != "mavlink-bridge":
        print(f"activeteleop run: --url is for mavlink-bridge, not {args.service}",
              file=sys.stderr)
        return 2
    try:
        if args.url is not None:
            return module.main(args.config, url=args.url)
        return module.main(args.config)
    except ProducerConflictError as exc:     # one source per vehicle (runtime/producers.py)
        print(f"activeteleop run {args.service}: {exc}", file=sys.stderr)
        return 2


def _chaos(args: argparse.Namespace) -> int:
    from activeteleop.tools.chaos import campaign

    return campaign.main(args)


def _vehicle(args: argparse.Namespace) -> int:
    from activeteleop.tools.bus import vehicle as vehicle_cli

    return vehicle_cli.main(args)


def _demo_netns(args: argparse.Namespace) -> int:
    from activeteleop.tools.hosts import demo as demo_netns

    return demo_netns.main(args)


def _pki(args: argparse.Namespace) -> int:
    from activeteleop.tools.hosts import pki

    try:
        return pki.main(args)
    except pki.PkiError as exc:
        print(f"activeteleop pki: {exc}", file=sys.stderr)
        return 2


def _record(args: argparse.Namespace) -> int:
    from activeteleop.services.recorder import service

    return service.main(args.config, require_peer=True, out=args.out,
                        keys=tuple(args.keys) if args.keys else None,
                        duration_s=args.duration, foxglove=False if args.no_foxglove else None)


def _replay(args: argparse.Namespace) -> int:
    if args.into:
        from activeteleop.tools.recording import replay_into

        return replay_into.main(args)
    from activeteleop.tools.recording import replay

    return replay.main(args)


def _stack_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--stack", dest="attach", default=None, metavar="NAME",
                        help="the running stack to join when several run (run_state.py)")


def _topic(args: argparse.Namespace) -> int:
    from activeteleop.tools.bus import topic as topic_cli

    return topic_cli.main(args)


def _info(args: argparse.Namespace) -> int:
    from activeteleop.tools.recording import info as mcap_info

    return mcap_info.main(args)


def _export(args: argparse.Namespace) -> int:
    from activeteleop.tools.recording.ros2 import export as export_ros2

    return export_ros2.main(args)


def _plot(args: argparse.Namespace) -> int:
    from activeteleop.tools.report import plot as plot_mcap

    return plot_mcap.main(args)


def _report(args: argparse.Namespace) -> int:
    from activeteleop.tools.report import main_job

    try:
        if args.only:
            summary = main_job.write_report(Path(args.out))
            main_job.print_summary(Path(args.out), summary)
            return 0
        return main_job.run_main_job(Path(args.out), args.duration)
    except (ValueError, FileNotFoundError) as exc:
        print(f"activeteleop report: {exc}", file=sys.stderr)
        return 2


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="activeteleop", description=__doc__,
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version",
                        version=f"activeteleop {installed_version()}")
    sub = parser.add_subparsers(dest="command", required=True)

    exp = sub.add_parser("experiment",
                         help="run one of the paper's experiments, or delay or fleet")
    exp.add_argument("name", choices=EXPERIMENTS + ("delay", "fleet", "all"),
                     help="fig3, fig4, explore, hover (the paper's; all: these four), delay "
                          "(the energy tank on delayed links), fleet (several UAVs, one map)")
    exp.add_argument("--seeds", type=_positive_int, default=10, help="number of seeds (default 10)")
    exp.add_argument("--out", default="out", help="output folder")
    exp.add_argument("--quiet", action="store_true", help="no progress bar")
    exp.add_argument(
        "--acceptance", type=_unit_interval, default=None,
        help="how far the simulated operator lets the cue turn their heading, 0..1 "
             "(fig4, explore; default 0.5)",
    )
    exp.add_argument(
        "--delays", type=_delays, default=None, metavar="MS,MS,...",
        help="delay: the round-trip delays in ms (default 0,50,200,500,1000)")
    exp.add_argument(
        "--uavs", type=_fleet_sizes, default=None, metavar="N,N,...",
        help="fleet: the fleet sizes to fly (default 1,2,3)")
    exp.add_argument(
        "--warmup", type=_non_negative_seconds, default=None, metavar="S",
        help="fleet: seconds every vehicle hovers on its GPS before the tour (default 0)")
    exp.set_defaults(func=_experiment)

    stack = sub.add_parser("up", help="start, watch and stop a stack of services")
    stack.add_argument("stack", nargs="?", default=None,
                       help="a stack file (TOML), or the name of a shipped stack "
                            "(sim, px4-emulator, ...; default sim)")
    stack.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    stack.add_argument("--out", default=None, help="folder for logs and the run's output")
    stack.set_defaults(func=_up)

    run = sub.add_parser("run", help="run one service over Zenoh (as the launcher does)")
    run.add_argument("service", choices=tuple(SERVICES))
    run.add_argument("--config", default=None, help="service settings (TOML)")
    run.add_argument("--stack", dest="attach", default=None, metavar="NAME",
                     help="join the running stack NAME (without it, or the Zenoh environment, "
                          "the service runs alone on a bus of its own)")
    run.add_argument("--url", default=None,
                     help="mavlink-bridge: the MAVLink link, in pymavlink's form (udpin:HOST:PORT, "
                          "udpout:HOST:PORT, tcp:HOST:PORT, /dev/ttyUSB0)")
    run.set_defaults(func=_run)

    chaos = sub.add_parser("chaos", help="a fault campaign: fly a stack, kill its services, "
                           "inject garbage, intruders and a second producer (docs/reliability.md)")
    chaos.add_argument("--stack", default="sim", help="the shipped stack (default sim)")
    chaos.add_argument("--duration", type=_positive_float, default=120.0,
                       help="seconds of the campaign (default 120)")
    chaos.add_argument("--kills", type=_int_in(0, 1000), default=6,
                       help="SIGKILLs of random services (default 6)")
    chaos.add_argument("--seed", type=_int_in(0, 2**31), default=0)
    chaos.add_argument("--out", required=True,
                       help="folder of summary.json, chaos_timeline.png and the run's logs")
    chaos.set_defaults(func=_chaos)

    veh = sub.add_parser("vehicle", help="an explicit operator command to the MAVLink bridge")
    veh.add_argument("action", choices=("arm", "disarm", "takeoff", "engage", "hold", "land"))
    veh.add_argument("--altitude", type=_non_negative_float, default=0.0,
                     help="takeoff: metres above home (default: the bridge's flight height)")
    veh.add_argument("--wait", type=float, default=3.0, metavar="S",
                     help="print the bridge's vehicle status for S seconds (default 3)")
    _stack_option(veh)
    veh.set_defaults(func=_vehicle)

    pki = sub.add_parser("pki", help="the CA and certificates of the TLS links "
                         "(docs/security.md)")
    pki_sub = pki.add_subparsers(dest="pki_command", required=True)
    pki_init = pki_sub.add_parser("init", help="make a CA in DIR (ca.pem, ca.key)")
    pki_init.add_argument("dir")
    pki_init.add_argument("--days", type=int, default=None, help="validity (default 3650)")
    pki_issue = pki_sub.add_parser("issue", help="a certificate whose common name is a role")
    pki_issue.add_argument("name", help="the role: ground, vehicle, ...")
    pki_issue.add_argument("--dir", required=True, help="the CA's folder (init)")
    pki_issue.add_argument("--dns", action="append", default=[], metavar="NAME",
                           help="a DNS name the peer dials (repeatable)")
    pki_issue.add_argument("--ip", action="append", default=[], metavar="ADDRESS",
                           help="an IP address the peer dials (repeatable)")
    pki_issue.add_argument("--days", type=int, default=None, help="validity (default 365)")
    pki.set_defaults(func=_pki)

    demo = sub.add_parser("demo", help="demonstrations across hosts (docs/security.md)")
    demo_sub = demo.add_subparsers(dest="demo_command", required=True)
    netns = demo_sub.add_parser("netns", help="ground and vehicle in two network namespaces "
                                "over mutual TLS, with rogues and an optional shaped or cut link")
    netns.add_argument("--duration", type=_positive_float, default=60.0,
                       help="seconds of flow (default 60)")
    netns.add_argument("--out", required=True, help="folder of the logs, probes, summary.json")
    netns.add_argument("--rate", default=None, help="shape the link with tbf, e.g. 20mbit")
    netns.add_argument("--rogue-seconds", type=_positive_float, default=5.0)
    netns.add_argument("--cut-at", type=_positive_float, default=None, metavar="S",
                       help="cut the link S seconds into the flow")
    netns.add_argument("--cut-for", type=_positive_float, default=3.0, metavar="S")
    netns.add_argument("--delay-ms", type=_non_negative_float, default=0.0, metavar="MS",
                       help="round-trip delay through the project's link relay (services/link, "
                            "split at the link: the ground runs as uav1-ground)")
    netns.add_argument("--jitter-ms", type=_non_negative_float, default=0.0, metavar="MS")
    netns.add_argument("--loss", type=_unit_interval, default=0.0,
                       help="the relay's loss per direction, 0..1")
    netns.add_argument("--vehicle", choices=("sim", "px4"), default="sim",
                       help="the vehicle host: uav-sim (deploy/vehicle.toml) or the PX4 "
                            "emulator behind the MAVLink bridge (deploy/vehicle-px4.toml), "
                            "armed, taken off and engaged from the ground")
    netns.add_argument("--latency-rounds", type=int, default=3, metavar="N",
                       help="blocks of 200 round trips over TCP and over TLS, interleaved, "
                            "before the stacks start (0: none)")
    netns.set_defaults(func=_demo_netns)

    rec = sub.add_parser("record", help="record the bus into an MCAP file")
    rec.add_argument("--out", required=True, help="the MCAP file (FILE.mcap)")
    rec.add_argument("--keys", nargs="+", default=None, metavar="PATTERN",
                     help="key expressions to record (default activeteleop/v1/**)")
    rec.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    rec.add_argument("--config", default=None, help="recorder settings (TOML): chunk size, "
                     "rotation (max_bytes, max_duration_s)")
    rec.add_argument("--no-foxglove", action="store_true",
                     help="record only the bus (no Foxglove scene, image and tf channels)")
    _stack_option(rec)
    rec.set_defaults(func=_record)

    rpl = sub.add_parser("replay", help="replay an MCAP recording onto Zenoh, or offline into "
                         "a fresh estimator")
    rpl.add_argument("file", help="the MCAP file (or the base name of a rotated recording)")
    rpl.add_argument("--rate", type=_positive_float, default=1.0,
                     help="speed factor (default 1)")
    rpl.add_argument("--loop", action="store_true", help="repeat until interrupted")
    rpl.add_argument("--keys", nargs="+", default=None, metavar="PATTERN",
                     help="replay only keys intersecting these key expressions")
    rpl.add_argument("--start-offset", type=float, default=0.0, metavar="S",
                     help="skip the first S seconds of the recording")
    rpl.add_argument("--remap", nargs="+", default=None, metavar="FROM=TO",
                     help="replace key prefix FROM by TO")
    rpl.add_argument("--wait", type=float, default=1.0, metavar="S",
                     help="wait up to S seconds for a peer before publishing (default 1); with "
                          "none, 'no running stack found' and exit 1; 0: publish without "
                          "looking")
    rpl.add_argument("--offline", action="store_true",
                     help="no Zenoh: feed the recording into a fresh estimator, as fast as it "
                          "goes, and write the estimates to --out")
    rpl.add_argument("--into", default=None, choices=("estimator",),
                     help="start a fresh SERVICE (deploy/replay-SERVICE.toml, with a recorder) "
                          "and replay the recording into it, without the old SERVICE's keys; "
                          "the new recording goes to --out DIR")
    rpl.add_argument("--out", default=None,
                     help="offline: the MCAP file of the estimates; --into: the output folder")
    rpl.add_argument("--map-hz", type=float, default=None,
                     help="offline: FeatureMap rate in recording time (default: every image)")
    rpl.add_argument("--foxglove", action="store_true",
                     help="also serve the replay to Foxglove or Lichtblick, whose playback bar "
                          "then pauses, seeks and sets its speed (docs/recording.md)")
    rpl.add_argument("--foxglove-port", type=_int_in(0, 65535, "a port number"), default=8766,
                     metavar="PORT",
                     help="the port of --foxglove (default 8766; 0: any free port, printed)")
    rpl.add_argument("--quiet", action="store_true", help="no progress bar")
    rpl.set_defaults(func=_replay)

    top = sub.add_parser("topic", help="a running stack's bus: list its keys, echo or time one")
    top_sub = top.add_subparsers(dest="topic_command", required=True)
    t_list = top_sub.add_parser("list", help="the keys heard, with counts and rates")
    t_list.add_argument("--seconds", type=_positive_float, default=2.0)
    t_echo = top_sub.add_parser("echo", help="print the messages of KEY")
    t_echo.add_argument("key", help="a bus key, or service/topic (estimator/force)")
    t_echo.add_argument("--count", type=_positive_int, default=1)
    t_echo.add_argument("--seconds", type=_positive_float, default=5.0,
                        help="give up after S seconds (default 5)")
    t_hz = top_sub.add_parser("hz", help="the rate of KEY")
    t_hz.add_argument("key", help="a bus key, or service/topic (uav-sim/state)")
    t_hz.add_argument("--seconds", type=_positive_float, default=5.0)
    for p in (t_list, t_echo, t_hz):
        _stack_option(p)
    top.set_defaults(func=_topic)

    inf = sub.add_parser("info", help="what a recording holds: channels, counts, rates, "
                         "duration, schemas, metadata")
    inf.add_argument("file", help="the MCAP file")
    inf.add_argument("--json", action="store_true", help="print JSON instead of a table")
    inf.set_defaults(func=_info)

    exp_ = sub.add_parser(
        "export", help="a recording in another ecosystem's format (ros2: a ROS 2 bag)",
        description="Write a recording as a ROS 2 bag: one MCAP file, profile ros2, CDR "
                    "(docs/ros2.md).\n\nexample:\n  activeteleop export ros2 "
                    "out/sim/recording.mcap --out out/sim/flight_ros2.mcap\n"
                    "  ros2 bag play out/sim/flight_ros2.mcap",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    exp_.add_argument("format", choices=("ros2",),
                      help="ros2: nav_msgs/Odometry, tf, camera images and camera_info, "
                           "cmd_vel, forces, the feature map as markers")
    exp_.add_argument("file", help="the MCAP recording (or the base name of a rotated one)")
    exp_.add_argument("--out", required=True, help="the bag to write, e.g. flight_ros2.mcap")
    exp_.add_argument("--distro", choices=("humble", "jazzy", "kilted"), default="jazzy",
                      help="the ROS 2 distribution whose message definitions are written "
                           "(default jazzy)")
    exp_.add_argument("--images", choices=("raw", "compressed"), default="raw",
                      help="camera images as sensor_msgs/Image (raw, the default) or JPEG "
                           "sensor_msgs/CompressedImage on image_raw/compressed")
    exp_.add_argument("--jpeg-quality", type=_int_in(1, 100), default=90,
                      help="JPEG quality of --images compressed, 1..100 (default 90)")
    exp_.add_argument("--json", action="store_true", help="print the summary as JSON")
    exp_.add_argument("--quiet", action="store_true", help="no progress bar")
    exp_.set_defaults(func=_export)

    plot = sub.add_parser("plot", help="PNG plots and summary.json of an MCAP recording")
    plot.add_argument("file", help="the MCAP file (or the base name of a rotated recording)")
    plot.add_argument("--out", required=True, help="folder for the plots and summary.json")
    plot.add_argument("--truth", choices=("recorded", "sim-default", "none"), default="recorded",
                      help="true features: the simulator's uav-sim/truth in the recording "
                           "(default), the simulator's default world (assumed), or none")
    plot.set_defaults(func=_plot)

    rep = sub.add_parser("report", help="the main job: run deploy/sim.toml, then its report")
    rep.add_argument("--out", default="out/sim",
                     help="output folder (logs, recording.mcap, report/)")
    rep.add_argument("--duration", type=float, default=60.0, help="run time in s (default 60)")
    rep.add_argument("--only", action="store_true",
                     help="no run: draw the report again from OUT/recording.mcap")
    rep.set_defaults(func=_report)

    bench = sub.add_parser("bench", help="benchmarks that print a table and JSON")
    bench.add_argument(
        "target",
        choices=("estimator", "vision", "latency", "master-loop", "transport", "recorder",
                 "replay-order", "console", "stack"))
    bench.add_argument("--json", default=None, help="write the rows to this JSON file")
    bench.add_argument("--duration", type=_positive_float, default=None,
                       help="recorder: seconds of publishing; master-loop: seconds per row "
                            "(default 10); stack: seconds measured after every service is "
                            "ready (default 60)")
    bench.add_argument("--stack", default="sim",
                       help="stack: the shipped stack to measure (default sim)")
    bench.add_argument("--features", type=int, default=None, metavar="N",
                       help="stack: N markers in the simulated world (225: the explore field)")
    bench.add_argument("--image", default=None, metavar="WxH",
                       help="stack: the simulated camera's image size, e.g. 640x480")
    bench.add_argument("--bus", default="tls", metavar="BUS,BUS,...",
                       help="stack: the bus of each run, one after the other: tls (the "
                            "shipped: mutual TLS on loopback, a CA made for the run), unix "
                            "(Unix sockets in the run's 0700 folder), tcp (plaintext "
                            "loopback), unix-noshm, tcp-noshm (without shared memory)")
    bench.add_argument("--no-viz", action="store_true",
                       help="stack: without the viz service (it runs by default)")
    bench.add_argument("--out", default=None,
                       help="stack: folder for the logs, recording and report (default: a "
                            "new temporary folder)")
    bench.add_argument("--load", action="store_true",
                       help="master-loop: a CPU hog on every core, and the loop as is, with a "
                            "quiet collector, in SCHED_FIFO, and with both")
    bench.add_argument(
        "--sizes", type=lambda s: [int(v) for v in s.split(",")], default=None,
        help="estimator: comma-separated feature counts (default 25,225,2000,10000)",
    )
    bench.set_defaults(func=_bench)
    return parser


def main(argv: list[str] | None = None) -> None:
    from activeteleop.services.runtime.settings import SettingsError

    args = build_parser().parse_args(argv)
    if getattr(args, "attach", None):
        import os

        os.environ["ACTIVETELEOP_ATTACH"] = args.attach      # runtime/run_state.py
    try:
        code = args.func(args)
    except SettingsError as exc:  # a file to fix: its message says where, no traceback
        print(f"activeteleop {args.command}: {exc}", file=sys.stderr)
        code = 2
    except OSError as exc:
        if exc.filename is None:  # not a path the user gave: a real failure, with its traceback
            raise
        print(f"activeteleop {args.command}: {exc.filename}: {exc.strerror}", file=sys.stderr)
        code = 2
    sys.exit(code)

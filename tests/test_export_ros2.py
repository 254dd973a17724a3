"""`activeteleop export ros2` (tools/recording/ros2/export.py, .../ros2/messages.py): a recording
as a ROS 2 MCAP bag, read back by two readers independent of the writer: rosbags (its rosbag2
MCAP storage and its deserialiser built from the message definitions in the file) and
mcap-ros2-support (its own CDR decoder); counts and field values checked against the source."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader

from activeteleop.protocol import codec, keys, messages
from activeteleop.protocol.generated import messages_pb2 as pb
from activeteleop.services.recorder.recorder import McapRecorder
from activeteleop.tools.recording.ros2 import export as export_ros2

T0 = 1_700_000_000_000_000_000
MS = 1_000_000
#: ROS 2 topic names: tokens of letters, digits and underscores, not starting with a digit.
ROS_TOPIC = re.compile(r"^(/[A-Za-z_][A-Za-z0-9_]*)+$")


def _flight(vehicle: str = "uav1", n_states: int = 20) -> list[tuple[str, object, int]]:
    """(key, message, log time) of a short flight with every exported kind, and a few that
    are not exported (status, bearings, GPS)."""
    st = codec.HeaderStamper("test")
    out = []

    def add(service, topic, msg, t):
        out.append((keys.key(vehicle, service, topic), msg, t))

    cal = messages.camera_calibration(st.header(T0), 8, 6, 400.0, 401.0, 4.0, 3.0,
                                      distortion=[0.1, -0.05, 0.001, 0.002, 0.0])
    add("uav-sim", "camera/calibration", cal, T0)
    for i in range(n_states):
        t = T0 + i * 10 * MS
        add("uav-sim", "state", messages.uav_state(
            st.header(t), [1.0 + i, -2.0 + 0.5 * i, 32.0], [0.3 * i, -0.1, 0.0], 32.0,
            hovering=False), t + 1 * MS)
        add("master", "command", messages.velocity_command(st.header(t), [0.2 * i, -0.4]),
            t + 2 * MS)
        add("master", "state", messages.master_state(
            st.header(t), np.zeros(6), np.zeros(6), np.zeros(6),
            [0.5 * i, -0.25, 0.0, 0.0, 0.0, 0.01 * i], feedback_enabled=True,
            force_fresh=True), t + 3 * MS)
        add("uav-sim", "gps", messages.gps_fix(st.header(t), [1.0, 2.0, 32.0], 0.25), t + 4 * MS)
        if i % 4 == 0:
            pixels = (np.arange(8 * 6 * 3, dtype=np.uint8) + i).reshape(6, 8, 3)
            add("uav-sim", "camera/image", messages.camera_image(st.header(t), pixels, "rgb8"),
                t + 5 * MS)
            add("estimator", "force", messages.assistive_force(
                st.header(t), [1.5, -0.5 * i], [0.1, 0.2], 3), t + 6 * MS)
            add("preview", "image", messages.camera_jpeg(st.header(t), b"\xff\xd8jpeg\xff\xd9"),
                t + 7 * MS)
        if i == 10:
            cov = np.stack([np.diag([0.04, 0.09, 0.25]), np.eye(3) * 0.01])
            add("estimator", "map", messages.feature_map(
                st.header(t), [3, 7], [[10.0, 0.0, 0.0], [-4.0, 5.0, 0.5]], cov, [True, False],
                [0.03, 0.05], [1e-4, 2e-4], 1, 0), t + 8 * MS)
            add("uav-sim", "truth", messages.feature_truth(
                st.header(t), [3, 7], [[10.0, 0.1, 0.0], [-4.0, 5.0, 0.0]]), t + 8 * MS)
            add("vision", "status", messages.service_status(st.header(t), {}), t + 9 * MS)
    out.sort(key=lambda item: item[2])
    return out


def _record(path: Path, flight, extra: list[tuple[str, bytes, int]] = ()) -> Path:
    rec = McapRecorder(path, chunk_size=4096)
    for key, msg, t in flight:
        rec.write(key, codec.encode(msg), log_time_ns=t)
    for key, payload, t in extra:
        rec.write(key, payload, log_time_ns=t)
    rec.close()
    return path


def _by_key(flight) -> dict[str, list]:
    out: dict[str, list] = {}
    for key, msg, t in flight:
        out.setdefault(key.split("/", 3)[3], []).append((msg, t))
    return out


def read_ros2_messages(path: Path, topics: list[str]) -> list:
    """The messages of topics as decoded by mcap-ros2-support's own CDR decoder."""
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        return [decoded for _, _, _, decoded in reader.iter_decoded_messages(topics=topics)]


def _stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ros2")
    flight = _flight()
    bad = [(keys.key("uav1", "uav-sim", "state"), b"\x0a\x03not a UavState", T0 + 500 * MS)]
    src = _record(folder / "flight.mcap", flight, bad)
    out = folder / "flight_ros2.mcap"
    report = export_ros2.export_ros2(src, out, progress=False)
    messages_ = {}
    with AnyReader([out]) as reader:
        for connection, t, raw in reader.messages():
            messages_.setdefault(connection.topic, []).append(
                (reader.deserialize(raw, connection.msgtype), t, connection.msgtype))
    return flight, out, report, messages_


def test_the_bag_is_a_ros2_mcap_with_cdr_messages_and_legal_topics(exported):
    _, out, report, _ = exported
    with open(out, "rb") as fh:
        reader = make_reader(fh)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    topics = {c.topic for c in summary.channels.values()}
    assert all(ROS_TOPIC.match(t) for t in topics), topics
    for c in summary.channels.values():
        assert c.metadata["topic_type_hash"].startswith("RIHS01_")
    with Reader(out) as bag:
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in bag.connections}
    assert qos["/tf_static"].durability.name == "TRANSIENT_LOCAL"
    assert qos["/uav1/odom"].durability.name == "VOLATILE"
    assert {q.reliability.name for q in qos.values()} == {"RELIABLE"}
    assert report.invalid == 1        # the damaged UavState: counted and left out


def test_counts_match_the_source(exported):
    flight, _, report, got = exported
    source = Counter(key.split("/", 3)[3] for key, _, _ in flight)
    expected = {
        "/uav1/odom": source["uav-sim/state"], "/tf": source["uav-sim/state"],
        "/tf_static": 1, "/uav1/cmd_vel": source["master/command"],
        "/uav1/master/feedback_force": source["master/state"],
        "/uav1/camera/image_raw": source["uav-sim/camera/image"],
        "/uav1/camera/camera_info": source["uav-sim/camera/image"],
        "/uav1/camera/preview/compressed": source["preview/image"],
        "/uav1/assistive_force": source["estimator/force"],
        "/uav1/feature_map": source["estimator/map"],
        "/uav1/feature_truth": source["uav-sim/truth"],
    }
    assert {t: len(v) for t, v in got.items()} == expected
    assert dict(report.written) == expected
    assert report.not_exported == Counter({keys.key("uav1", "uav-sim", "gps"): 20,
                                           keys.key("uav1", "vision", "status"): 1})


def test_odometry_and_tf_carry_the_uav_state(exported):
    flight, _, _, got = exported
    states = _by_key(flight)["uav-sim/state"]
    assert len(got["/uav1/odom"]) == len(states)
    for (odom, t, msgtype), (state, log_t) in zip(got["/uav1/odom"], states, strict=True):
        assert msgtype == "nav_msgs/msg/Odometry" and t == log_t
        assert odom.header.frame_id == "map" and odom.child_frame_id == "base_link"
        assert _stamp_ns(odom.header) == state.header.stamp_ns
        p, v = odom.pose.pose.position, odom.twist.twist.linear
        assert (p.x, p.y, p.z) == (state.position_m.x, state.position_m.y, state.position_m.z)
        assert (v.x, v.y, v.z) == (state.velocity_mps.x, state.velocity_mps.y,
                                   state.velocity_mps.z)
    tf, _, _ = got["/tf"][5]
    (transform,) = tf.transforms
    assert (transform.header.frame_id, transform.child_frame_id) == ("map", "base_link")
    assert transform.transform.translation.x == states[5][0].position_m.x
    (static,) = got["/tf_static"][0][0].transforms
    assert (static.header.frame_id, static.child_frame_id) == ("base_link",
                                                               "camera_optical_frame")
    q = static.transform.rotation
    assert np.allclose([q.x, q.y, q.z, q.w], [1.0, 0.0, 0.0, 0.0])   # optical z points down


def test_images_and_camera_info_keep_pixels_and_intrinsics(exported):
    flight, _, _, got = exported
    images = _by_key(flight)["uav-sim/camera/image"]
    for (image, _, _), (src, _) in zip(got["/uav1/camera/image_raw"], images, strict=True):
        assert (image.width, image.height, image.encoding, image.step) == (8, 6, "rgb8", 24)
        assert image.data.tobytes() == src.image.data
        assert image.header.frame_id == "camera_optical_frame"
        assert _stamp_ns(image.header) == src.header.stamp_ns
    info, _, _ = got["/uav1/camera/camera_info"][0]
    assert info.k.tolist() == [400.0, 0.0, 4.0, 0.0, 401.0, 3.0, 0.0, 0.0, 1.0]
    assert info.d.tolist() == [0.1, -0.05, 0.001, 0.002, 0.0]
    assert info.distortion_model == "plumb_bob" and (info.width, info.height) == (8, 6)
    assert _stamp_ns(info.header) == images[0][0].header.stamp_ns
    preview, _, _ = got["/uav1/camera/preview/compressed"][0]
    assert preview.format == "jpeg" and preview.data.tobytes() == b"\xff\xd8jpeg\xff\xd9"


def test_command_and_forces_are_twist_and_wrenches(exported):
    flight, _, _, got = exported
    by_key = _by_key(flight)
    for (twist, _, _), (cmd, _) in zip(got["/uav1/cmd_vel"], by_key["master/command"],
                                       strict=True):
        assert (twist.twist.linear.x, twist.twist.linear.y) == (cmd.v_s_mps.x, cmd.v_s_mps.y)
        assert twist.header.frame_id == "base_link"
    for (wrench, _, _), (force, _) in zip(got["/uav1/assistive_force"],
                                          by_key["estimator/force"], strict=True):
        assert (wrench.wrench.force.x, wrench.wrench.force.y) == (force.f_a_n.x, force.f_a_n.y)
    for (wrench, _, _), (state, _) in zip(got["/uav1/master/feedback_force"],
                                          by_key["master/state"], strict=True):
        w = wrench.wrench
        assert [w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z] == \
            list(state.f_m)
        assert wrench.header.frame_id == "master"


def test_the_map_is_a_marker_array_of_ellipsoids_and_ids(exported):
    flight, _, _, got = exported
    (fmap, _), = _by_key(flight)["estimator/map"]
    array, _, _ = got["/uav1/feature_map"][0]
    delete_all, *markers = array.markers
    assert delete_all.action == 3                               # DELETEALL
    spheres = [m for m in markers if m.ns == "features"]
    texts = [m for m in markers if m.ns == "feature_ids"]
    assert [m.id for m in spheres] == [3, 7] and [m.text for m in texts] == ["3", "7"]
    assert (spheres[0].pose.position.x, spheres[1].pose.position.y) == (10.0, 5.0)
    # 2-sigma ellipsoid of diag(0.04, 0.09, 0.25): diameters 0.8, 1.2, 2.0 along its axes
    s = spheres[0].scale
    assert sorted([s.x, s.y, s.z]) == pytest.approx([0.8, 1.2, 2.0])
    assert spheres[0].color.r > spheres[0].color.b       # tracked: orange
    assert spheres[1].color.b > spheres[1].color.r       # lost: blue
    truth, _, _ = got["/uav1/feature_truth"][0]
    (cubes,) = truth.markers
    assert cubes.type == 6 and [(p.x, p.y) for p in cubes.points] == [(10.0, 0.1), (-4.0, 5.0)]
    assert messages.feature_map_arrays(fmap).ids.tolist() == [3, 7]


def test_a_second_cdr_decoder_reads_the_same_values(exported):
    flight, out, _, _ = exported
    states = _by_key(flight)["uav-sim/state"]
    odoms = read_ros2_messages(out, ["/uav1/odom"])
    assert [o.pose.pose.position.x for o in odoms] == [s.position_m.x for s, _ in states]
    maps = read_ros2_messages(out, ["/uav1/feature_map"])
    assert [m.id for m in maps[0].markers if m.ns == "features"] == [3, 7]


def test_compressed_images_are_jpeg_on_the_image_transport_topic(tmp_path):
    import cv2

    src = _record(tmp_path / "flight.mcap", _flight())
    out = tmp_path / "bag.mcap"
    report = export_ros2.export_ros2(src, out, images="compressed", distro="humble",
                                     progress=False)
    assert "/uav1/camera/image_raw" not in report.written
    msgs = read_ros2_messages(out, ["/uav1/camera/image_raw/compressed"])
    assert len(msgs) == 5 and msgs[0].format == "rgb8; jpeg compressed bgr8"
    pixels = cv2.imdecode(np.frombuffer(bytes(msgs[0].data), np.uint8), cv2.IMREAD_COLOR)
    assert pixels.shape == (6, 8, 3)


def test_several_vehicles_get_prefixed_frames_and_ros_legal_names(tmp_path):
    """The delayed-link stack records the ground's relayed copy under ``uav1-ground``."""
    flight = sorted(_flight("uav1", 4) + _flight("uav1-ground", 4), key=lambda item: item[2])
    out = tmp_path / "bag.mcap"
    report = export_ros2.export_ros2(_record(tmp_path / "two.mcap", flight), out,
                                     progress=False)
    assert report.vehicles == ["uav1", "uav1-ground"]
    assert all(ROS_TOPIC.match(t) for t in report.written), sorted(report.written)
    frames = set()
    with AnyReader([out]) as reader:
        for connection, _, raw in reader.messages():
            if connection.topic.endswith("/odom"):
                odom = reader.deserialize(raw, connection.msgtype)
                frames.add((connection.topic, odom.child_frame_id))
    assert frames == {("/uav1/odom", "uav1/base_link"),
                      ("/uav1_ground/odom", "uav1_ground/base_link")}


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "activeteleop", "export", *args],
                          capture_output=True, text=True, timeout=120)


def test_the_command_writes_the_bag_and_prints_json(tmp_path):
    src = _record(tmp_path / "flight.mcap", _flight(n_states=8))
    done = _cli("ros2", str(src), "--out", str(tmp_path / "out" / "bag.mcap"), "--json",
                "--quiet")
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["topics"]["/uav1/odom"] == {"type": "nav_msgs/msg/Odometry", "messages": 8}
    assert (tmp_path / "out" / "bag.mcap").is_file()


@pytest.mark.parametrize("case", ["text file", "folder", "out is the source", "out is a folder",
                                  "missing", "bad quality"])
def test_user_errors_are_one_line_exit_2_and_write_nothing(tmp_path, case):
    src = _record(tmp_path / "flight.mcap", _flight(n_states=2))
    text = tmp_path / "notes.txt"
    text.write_text("not a recording\n")
    out = tmp_path / "bag.mcap"
    args = {"text file": ["ros2", str(text), "--out", str(out)],
            "folder": ["ros2", str(tmp_path), "--out", str(out)],
            "out is the source": ["ros2", str(src), "--out", str(src)],
            "out is a folder": ["ros2", str(src), "--out", str(tmp_path)],
            "missing": ["ros2", str(tmp_path / "none.mcap"), "--out", str(out)],
            "bad quality": ["ros2", str(src), "--out", str(out), "--jpeg-quality", "0"]}[case]
    before = sorted(p.name for p in tmp_path.iterdir())
    done = _cli(*args)
    assert done.returncode == 2
    assert len(done.stderr.strip().splitlines()) == 1 and "Traceback" not in done.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    assert src.read_bytes()[:8] == b"\x89MCAP0\r\n"


def test_a_failed_export_leaves_no_part_file(tmp_path, monkeypatch):
    src = _record(tmp_path / "flight.mcap", _flight(n_states=2))

    def broken(self, *args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(export_ros2._Bag, "write", broken)
    with pytest.raises(RuntimeError):
        export_ros2.export_ros2(src, tmp_path / "bag.mcap", progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flight.mcap"]


def test_a_calibration_without_r_and_p_gets_the_identity_and_k_with_a_zero_column():
    from rosbags.typesys import Stores, get_typestore

    from activeteleop.tools.recording.ros2.messages import Ros2Converter, ros_name

    st = codec.HeaderStamper("test")
    cal = messages.camera_calibration(st.header(T0), 8, 6, 400.0, 401.0, 4.0, 3.0)
    del cal.calibration.R[:]
    del cal.calibration.P[:]
    converter = Ros2Converter(get_typestore(Stores.ROS2_JAZZY))
    converter.on_message(cal)
    pixels = np.zeros((6, 8, 3), np.uint8)
    out = converter.on_message(messages.camera_image(st.header(T0), pixels, "rgb8"))
    (info,) = [m.message for m in out if m.msgtype == "sensor_msgs/msg/CameraInfo"]
    assert info.r.tolist() == np.eye(3).ravel().tolist()
    assert info.p.tolist() == [400.0, 0.0, 4.0, 0.0, 0.0, 401.0, 3.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    assert (ros_name("uav1-ground"), ros_name("7x"), ros_name("ok_1")) == (
        "uav1_ground", "v7x", "ok_1")


def test_unknown_bus_types_are_not_converted():
    from rosbags.typesys import Stores, get_typestore

    from activeteleop.tools.recording.ros2.messages import Ros2Converter

    converter = Ros2Converter(get_typestore(Stores.ROS2_JAZZY))
    assert not converter.converts(pb.Bearings) and converter.converts(pb.UavState)
    assert converter.on_message(pb.GpsFix()) == []
    with pytest.raises(ValueError, match="images"):
        Ros2Converter(get_typestore(Stores.ROS2_JAZZY), images="png")

"""Codec: round trips, garbage and truncated payloads, validation, drop counters, rate-limited
logging, headers."""

from __future__ import annotations

import logging
import math
import threading
import warnings
from types import SimpleNamespace

import numpy as np
import pytest
import zenoh
from google.protobuf import descriptor_pb2
from google.protobuf.descriptor import FieldDescriptor
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support import embedded_message_class, examples

from activeteleop.protocol import codec, messages
from activeteleop.protocol.codec import Decoder, DropCounters, HeaderStamper, encode, validate
from activeteleop.protocol.generated import messages_pb2 as pb

FAST = settings(max_examples=60, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])

# ---- strategies of valid messages ----------------------------------------------------------

finite = st.floats(allow_nan=False, allow_infinity=False)
moderate = st.floats(-1e6, 1e6, allow_nan=False)
headers = st.builds(
    pb.Header,
    stamp_ns=st.integers(0, 2**63 - 1),
    seq=st.integers(0, 2**64 - 1),
    source=st.text(min_size=1, max_size=codec.MAX_SOURCE_LEN),
)


def vec(n, elements=finite):
    return st.lists(elements, min_size=n, max_size=n)


@st.composite
def covariance(draw):
    a = np.array(draw(vec(9, st.floats(-1e3, 1e3)))).reshape(3, 3)
    return a @ a.T


@st.composite
def unit_vectors(draw, n):
    raw = np.array(draw(vec(3 * n, st.floats(-1, 1)))).reshape(n, 3)
    raw[np.linalg.norm(raw, axis=1) < 1e-3] = [0.0, 0.0, 1.0]
    return raw / np.linalg.norm(raw, axis=1, keepdims=True)


feature_ids = st.lists(st.integers(0, codec.MAX_FEATURE_ID), unique=True, max_size=25)


@st.composite
def bearings_msgs(draw):
    ids = draw(feature_ids)
    return messages.bearings(draw(headers), ids, draw(unit_vectors(len(ids))),
                             draw(st.integers(0, 2**64 - 1)))


@st.composite
def feature_maps(draw):
    ids = draw(feature_ids)
    n = len(ids)
    covs = np.array([draw(covariance()) for _ in range(n)]).reshape(n, 3, 3)
    return messages.feature_map(
        draw(headers), ids, np.array(draw(vec(3 * n))), covs,
        draw(st.lists(st.booleans(), min_size=n, max_size=n)),
        draw(vec(n)), draw(vec(n, st.floats(0, 1e6))),
        draw(st.integers(0, 2**64 - 1)), draw(st.integers(0, 2**64 - 1)),
    )


vehicle_ids = st.lists(st.from_regex(r"[a-z0-9][a-z0-9_-]{0,7}", fullmatch=True), unique=True,
                       min_size=1, max_size=codec.MAX_FLEET_VEHICLES).map(sorted)


@st.composite
def fleet_maps(draw):
    vehicles = draw(vehicle_ids)
    ids = sorted(draw(feature_ids))
    n, k = len(ids), len(vehicles)
    merged = SimpleNamespace(
        ids=ids, positions=np.array(draw(vec(3 * n))),
        covariances=np.array([draw(covariance()) for _ in range(n)]).reshape(n, 3, 3),
        vehicles=vehicles,
        contributors=np.array([[(mask >> j) & 1 for j in range(k)] for mask in
                               draw(st.lists(st.integers(1, 2**k - 1), min_size=n,
                                             max_size=n))], dtype=bool).reshape(n, k))
    return messages.fleet_map(draw(headers), merged,
                              draw(st.lists(st.integers(0, 2**63 - 1), min_size=k, max_size=k)),
                              draw(st.sampled_from(sorted(messages.MAP_FUSIONS))),
                              draw(st.lists(st.booleans(), min_size=k, max_size=k)))


@st.composite
def feature_truths(draw):
    ids = draw(feature_ids)
    return messages.feature_truth(draw(headers), ids, np.array(draw(vec(3 * len(ids)))))


@st.composite
def images(draw):
    encoding = draw(st.sampled_from(sorted(messages.IMAGE_LAYOUTS)))
    dtype, channels = messages.IMAGE_LAYOUTS[encoding]
    h, w = draw(st.integers(1, 6)), draw(st.integers(1, 6))
    size = h * w * channels * np.dtype(dtype).itemsize
    data = draw(st.binary(min_size=size, max_size=size))
    pixels = np.frombuffer(data, dtype=dtype).reshape(h, w, channels)
    return messages.camera_image(draw(headers), pixels, encoding)


@st.composite
def calibrations(draw):
    D = draw(st.sampled_from([0, 5, 8]).flatmap(lambda k: vec(k, moderate)))
    positive = st.floats(1e-3, 1e5)
    return messages.camera_calibration(
        draw(headers), draw(st.integers(1, 4096)), draw(st.integers(1, 4096)),
        draw(positive), draw(positive), draw(moderate), draw(moderate), D,
    )


@st.composite
def master_states(draw):
    return messages.master_state(draw(headers), *(draw(vec(6)) for _ in range(4)),
                                 feedback_enabled=draw(st.booleans()),
                                 force_fresh=draw(st.booleans()))


@st.composite
def disc_points(draw):
    """Points of the closed unit disc (its edge included)."""
    angle = draw(st.floats(-math.pi, math.pi))
    radius = draw(st.floats(0.0, 1.0))
    return [radius * math.cos(angle), radius * math.sin(angle)]


MESSAGES = {
    "VelocityCommand": st.builds(messages.velocity_command, headers, vec(2)),
    "MasterState": master_states(),
    "AssistiveForce": st.builds(messages.assistive_force, headers, vec(2), vec(2),
                                st.integers(0, 2**32 - 1)),
    "UavState": st.builds(messages.uav_state, headers, vec(3), vec(3), finite,
                          hovering=st.booleans()),
    "GpsFix": st.builds(messages.gps_fix, headers, vec(3), covariance()),
    "VelocityMeasurement": st.builds(messages.velocity_measurement, headers, vec(3),
                                     covariance()),
    "Bearings": bearings_msgs(),
    "CameraCalibration": calibrations(),
    "CameraImage": images(),
    "CameraJpeg": st.builds(messages.camera_jpeg, headers,
                            st.binary(min_size=2, max_size=64).map(lambda b: b"\xff\xd8" + b)),
    "FeatureMap": feature_maps(),
    "FleetMap": fleet_maps(),
    "FeatureTruth": feature_truths(),
    "VehicleCommand": st.builds(messages.vehicle_command, headers,
                                st.sampled_from([1, 2, 3, 4, 5, 6]), st.floats(0, 1e4)),
    "VehicleStatus": st.builds(
        pb.VehicleStatus, header=headers, autopilot=st.sampled_from(["", "px4", "ardupilot"]),
        connected=st.booleans(), armed=st.booleans(), mode=st.text(max_size=20),
        heartbeat_age_s=st.floats(-1, 1e6), command_fresh=st.booleans(),
        streaming_s=st.floats(0, 1e6), last_ack_command=st.integers(0, 2**32 - 1),
        last_ack_result=st.text(max_size=20), event=st.text(max_size=80),
        roll_rad=moderate, pitch_rad=moderate, yaw_rad=moderate,
        reconnections=st.integers(0, 2**32 - 1)),
    "ServiceStatus": st.builds(messages.service_status, headers,
                               st.dictionaries(st.text(min_size=1, max_size=40),
                                               st.integers(0, 2**64 - 1), max_size=5)),
    "OperatorInput": st.builds(messages.operator_input, headers, disc_points(),
                               st.booleans(), st.text(max_size=codec.MAX_SOURCE_LEN),
                               st.sampled_from(["", "pointer", "keyboard", "gamepad"])),
    "DeviceState": st.builds(messages.device_state, headers, vec(6), vec(6), st.booleans(),
                             vec(6)),
    "DeviceForce": st.builds(messages.device_force, headers, vec(6),
                             st.floats(1e-6, 1e3)),
}
TYPES = {t.DESCRIPTOR.name: t for t in codec.MESSAGE_TYPES}


def test_strategies_cover_every_message_type():
    assert set(MESSAGES) == set(TYPES)


# ---- round trips ---------------------------------------------------------------------------

PER_TYPE = settings(max_examples=40, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])
TYPE_NAMES = sorted(MESSAGES)


@pytest.mark.parametrize("name", TYPE_NAMES)
@PER_TYPE
@given(data=st.data())
def test_round_trip_of_every_message_type(name, data):
    msg = data.draw(MESSAGES[name])
    assert validate(msg) is None
    decoder = Decoder(type(msg))
    out = decoder(encode(msg), key="k")
    assert out == msg
    assert decoder.drops.count() == 0 and decoder.accepted == 1


@pytest.mark.parametrize("name", TYPE_NAMES)
@PER_TYPE
@given(data=st.data())
def test_a_payload_of_another_type_is_dropped(name, data):
    """Decoded as another type, a payload is dropped unless it holds nothing but a header
    (an empty Bearings, say), which only types without required fields accept."""
    msg = data.draw(MESSAGES[name])
    data = encode(msg)
    bare = type(msg)()
    bare.CopyFrom(msg)
    bare.ClearField("header")
    header_only = bare.ByteSize() == 0
    for other in codec.MESSAGE_TYPES:
        if other is type(msg):
            continue
        out = Decoder(other)(data, key="k")
        if out is not None:
            assert header_only
            assert other in (pb.Bearings, pb.FeatureMap, pb.FeatureTruth, pb.VehicleStatus,
                             pb.ServiceStatus)


def test_zenoh_zbytes_payloads_and_key_exprs():
    msg = messages.velocity_command(HeaderStamper("master").header(5), [1.0, -2.0])
    decoder = Decoder(pb.VelocityCommand)
    assert decoder(zenoh.ZBytes(encode(msg))) == msg
    key = zenoh.KeyExpr("activeteleop/v1/uav1/master/command")
    assert decoder(zenoh.ZBytes(b"\xff"), key=key) is None
    assert decoder.drops.count(str(key)) == 1


# ---- garbage -------------------------------------------------------------------------------

def _decode_never_raises(message_type, data):
    decoder = Decoder(message_type)
    out = decoder(data, key="activeteleop/v1/uav1/x/y")
    if out is None:
        assert decoder.drops.count("activeteleop/v1/uav1/x/y") == 1
    else:
        assert validate(out) is None
        assert decoder.drops.count() == 0
    return out


@settings(max_examples=examples(300), deadline=None)
@given(message_type=st.sampled_from(codec.MESSAGE_TYPES), data=st.binary(max_size=300))
def test_random_bytes_are_dropped_or_valid(message_type, data):
    _decode_never_raises(message_type, data)


@settings(max_examples=examples(300), deadline=None)
@given(data=st.binary(max_size=64))
def test_random_bytes_never_become_a_nonfinite_command(data):
    out = _decode_never_raises(pb.VelocityCommand, data)
    if out is not None:
        assert math.isfinite(out.v_s_mps.x) and math.isfinite(out.v_s_mps.y)
        assert out.HasField("v_s_mps") and out.header.source


@pytest.mark.parametrize("name", TYPE_NAMES)
@PER_TYPE
@given(data=st.data(), cut=st.floats(0, 1, exclude_max=True))
def test_truncated_payloads_are_dropped_or_valid(name, data, cut):
    msg = data.draw(MESSAGES[name])
    data = encode(msg)
    _decode_never_raises(type(msg), data[: int(cut * len(data))])


@pytest.mark.parametrize("name", TYPE_NAMES)
@PER_TYPE
@given(data=st.data(), position=st.floats(0, 1, exclude_max=True), flip=st.integers(1, 255))
def test_corrupted_payloads_are_dropped_or_valid(name, data, position, flip):
    msg = data.draw(MESSAGES[name])
    data = bytearray(encode(msg))
    if data:
        data[int(position * len(data))] ^= flip
    _decode_never_raises(type(msg), bytes(data))


@settings(max_examples=examples(300), deadline=None)
@given(message_type=st.sampled_from(codec.MESSAGE_TYPES), header=headers,
       tail=st.binary(max_size=200))
def test_a_valid_header_then_random_bytes_are_dropped_or_valid(message_type, header, tail):
    """Structure-aware garbage: a well-formed header followed by random bytes."""
    prefix = pb.VelocityCommand(header=header).SerializeToString()
    _decode_never_raises(message_type, prefix + tail)


def test_odd_payload_objects_never_raise():
    decoder = Decoder(pb.VelocityCommand)
    for payload in (None, 42, "text", object(), [1, 2], memoryview(b"\x0a\x00")):
        assert decoder(payload, key="k") is None
    assert decoder.drops.count("k") == 6


# ---- validation ----------------------------------------------------------------------------

def _valid(name):
    h = HeaderStamper("test").header(1_000)
    return {
        "VelocityCommand": lambda: messages.velocity_command(h, [1.0, 2.0]),
        "AssistiveForce": lambda: messages.assistive_force(h, [0.1, 0.2], [1.0, 1.0], 3),
        "MasterState": lambda: messages.master_state(h, *[np.zeros(6)] * 4,
                                                     feedback_enabled=True, force_fresh=True),
        "UavState": lambda: messages.uav_state(h, [1, 2, 32], [0, 0, 0], 32.0, hovering=True),
        "GpsFix": lambda: messages.gps_fix(h, [1, 2, 3], 7.5),
        "VelocityMeasurement": lambda: messages.velocity_measurement(h, [1, 2, 0], 0.5),
        "Bearings": lambda: messages.bearings(h, [3, 7], [[0, 0, 1], [0.6, 0, 0.8]]),
        "FeatureMap": lambda: messages.feature_map(h, [3, 7], np.ones((2, 3)),
                                                   np.tile(np.eye(3), (2, 1, 1)),
                                                   [True, False], [0.05, 0.04], [1e-4, 2e-4],
                                                   4, 1),
        "FleetMap": lambda: messages.fleet_map(
            h, SimpleNamespace(ids=[3, 7], positions=np.ones((2, 3)),
                               covariances=np.tile(np.eye(3), (2, 1, 1)),
                               vehicles=["uav1", "uav2"],
                               contributors=[[True, True], [False, True]]),
            [1_000, 900], "independent", [False, True]),
        "FeatureTruth": lambda: messages.feature_truth(h, [3, 7], [[1, 2, 0], [3, 4, 0.5]]),
        "VehicleCommand": lambda: messages.vehicle_command(h, pb.VEHICLE_ACTION_TAKEOFF, 32.0),
        "CameraCalibration": lambda: messages.camera_calibration(h, 640, 480, 320, 320, 320,
                                                                 240),
        "CameraImage": lambda: messages.camera_image(h, np.zeros((4, 6), np.uint8), "mono8"),
        "CameraJpeg": lambda: messages.camera_jpeg(h, b"\xff\xd8\xff\xe0jfif"),
        "VehicleStatus": lambda: pb.VehicleStatus(
            header=h, autopilot="px4", connected=True, armed=True, mode="OFFBOARD",
            heartbeat_age_s=0.2, command_fresh=True, streaming_s=3.0, roll_rad=0.01,
            pitch_rad=-0.02, yaw_rad=1.5),
        "ServiceStatus": lambda: messages.service_status(h, {"a/b": 2}),
        "OperatorInput": lambda: messages.operator_input(h, [0.6, -0.8], True, "pilot-1",
                                                         "pointer"),
        "DeviceState": lambda: messages.device_state(h, np.full(6, 0.01), np.zeros(6), True,
                                                     np.ones(6)),
        "DeviceForce": lambda: messages.device_force(h, np.arange(6.0), 0.02),
    }[name]()


def _set_nan(path, value):
    def apply(m):
        obj = m
        *parents, last = path.split(".")
        for p in parents:
            obj = getattr(obj, p)
        if "[" in last:
            name, index = last[:-1].split("[")
            getattr(obj, name)[int(index)] = value
        else:
            setattr(obj, last, value)
    return apply


NONFINITE_CASES = [
    ("VelocityCommand", "v_s_mps.x"), ("VelocityCommand", "v_s_mps.y"),
    ("AssistiveForce", "f_a_n.x"), ("AssistiveForce", "j_bar_mps.y"),
    ("MasterState", "r_m[3]"), ("MasterState", "x_m[0]"), ("MasterState", "f_m[5]"),
    ("UavState", "position_m.z"), ("UavState", "velocity_mps.x"), ("UavState", "altitude_m"),
    ("GpsFix", "position_m.y"), ("GpsFix", "position_covariance_m2[4]"),
    ("VelocityMeasurement", "velocity_mps.z"),
    ("VelocityMeasurement", "velocity_covariance_m2ps2[0]"),
    ("Bearings", "bearings[2]"), ("FeatureMap", "positions_m[1]"),
    ("FeatureMap", "covariances_m2[8]"), ("FeatureMap", "inverse_depth_per_m[0]"),
    ("FeatureMap", "inverse_depth_var_per_m2[1]"), ("FeatureTruth", "positions_m[4]"),
    ("VehicleCommand", "takeoff_altitude_m"),
    ("CameraCalibration", "calibration.K[2]"),
]


@settings(max_examples=examples(100), deadline=None)
@given(case=st.sampled_from(NONFINITE_CASES),
       value=st.sampled_from([math.nan, math.inf, -math.inf]))
def test_non_finite_values_are_dropped(case, value):
    name, path = case
    msg = _valid(name)
    _set_nan(path, value)(msg)
    assert validate(msg) is not None
    with pytest.raises(codec.InvalidMessageError):
        encode(msg)
    decoder = Decoder(type(msg))
    assert decoder(encode(msg, check=False), key="k") is None
    assert decoder.drops.count("k") == 1 and decoder.drops.by_kind() == {"invalid": 1}


def _float_fields(msg, prefix=""):
    """(path, index) of every float and double in msg and its present sub-messages; index None
    for a scalar, else the element of a repeated field."""
    for f in msg.DESCRIPTOR.fields:
        path = prefix + f.name
        if f.type in (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT):
            if f.is_repeated:
                yield from ((path, i) for i in range(len(getattr(msg, f.name))))
            else:
                yield path, None
        elif (f.type == FieldDescriptor.TYPE_MESSAGE and not f.is_repeated
              and msg.HasField(f.name)):
            yield from _float_fields(getattr(msg, f.name), path + ".")


def _set_field(msg, path, index, value):
    *parents, last = path.split(".")
    for p in parents:
        msg = getattr(msg, p)
    if index is None:
        setattr(msg, last, value)
    else:
        getattr(msg, last)[index] = value


@pytest.mark.parametrize("message_type", codec.MESSAGE_TYPES, ids=lambda t: t.DESCRIPTOR.name)
def test_every_float_of_every_message_must_be_finite(message_type):
    """Walks the schema, not a list of cases: NaN and +-inf in any float field of any message
    type (tank figures, attitudes, covariances, ...) make it invalid."""
    name = message_type.DESCRIPTOR.name
    assert validate(_valid(name)) is None
    fields = list(_float_fields(_valid(name)))
    for path, index in fields:
        for value in (math.nan, math.inf, -math.inf):
            msg = _valid(name)
            _set_field(msg, path, index, value)
            assert validate(msg) is not None, f"{name}.{path}[{index}] = {value} accepted"
    if name in ("MasterState", "VehicleStatus"):
        assert len(fields) >= 5


@pytest.mark.parametrize("off,valid", [(1e-7, True), (-9e-7, True), (9e-7, True),
                                       (1.2e-6, False), (2e-6, False), (-2e-6, False),
                                       (1e-3, False)])
def test_a_bearing_must_be_a_unit_vector_to_within_1e_6(off, valid):
    """Bearings are normalised by the vision node (rounding about 1e-16); a norm off by more
    than codec.UNIT_NORM_TOL = 1e-6 is a bug or garbage."""
    msg = _valid("Bearings")
    s = np.array([0.6, 0.0, 0.8]) * (1.0 + off)
    for i, value in enumerate(s):
        msg.bearings[3 + i] = value
    assert (validate(msg) is None) is valid


def _mutated(name, mutate):
    msg = _valid(name)
    mutate(msg)
    return msg


def _setter(path, value):
    """A mutation that sets msg.<path> (dots for sub-messages, [i] for an element)."""
    return _set_nan(path, value)


#: case: (message, mutation, the reason validate gives, which names what is wrong)
INVALID_CASES = {
    "missing header": ("VelocityCommand", lambda m: m.ClearField("header"), "missing header"),
    "empty source": ("VelocityCommand", _setter("header.source", ""), "empty header.source"),
    "long source": ("VelocityCommand", _setter("header.source", "s" * 129),
                    "header.source too long"),
    "negative stamp": ("AssistiveForce", _setter("header.stamp_ns", -1),
                       "negative header.stamp_ns"),
    "missing command": ("VelocityCommand", lambda m: m.ClearField("v_s_mps"), "missing v_s_mps"),
    "missing force": ("AssistiveForce", lambda m: m.ClearField("f_a_n"), "missing f_a_n"),
    "bearings not 3 per id": ("Bearings", lambda m: m.bearings.append(0.0),
                              "7 bearing values for 2 ids, expected 3 per id"),
    "bearing not unit": ("Bearings", lambda m: m.bearings.__setitem__(0, 0.5),
                         "bearing not a unit vector"),
    "bearing non-finite": ("Bearings", lambda m: m.bearings.__setitem__(4, math.nan),
                           "non-finite bearings"),
    "duplicate ids": ("Bearings", lambda m: m.feature_ids.__setitem__(1, 3),
                      "duplicate feature ids"),
    "id too large": ("Bearings", lambda m: m.feature_ids.__setitem__(0, 65536),
                     "feature id above 65535"),
    "5-vector": ("MasterState", lambda m: m.r_m.pop(), "r_m has 5 values, expected 6"),
    "non-finite tank": ("MasterState", _setter("tank_level", math.inf),
                        "non-finite tank figures"),
    "8 covariance values": ("GpsFix", lambda m: m.position_covariance_m2.pop(),
                            "position_covariance_m2 has 8 values, expected 9"),
    "asymmetric covariance": ("GpsFix", lambda m: m.position_covariance_m2.__setitem__(1, 1),
                              "asymmetric position_covariance_m2"),
    "barely asymmetric covariance": ("GpsFix",
                                     lambda m: m.position_covariance_m2.__setitem__(1, 2e-8),
                                     "asymmetric position_covariance_m2"),
    "negative variance": ("VelocityMeasurement",
                          lambda m: m.velocity_covariance_m2ps2.__setitem__(8, -1e-12),
                          "negative variance in velocity_covariance_m2ps2"),
    "unspecified mode": ("UavState", _setter("mode", 0), "bad mode 0"),
    "unknown mode": ("UavState", _setter("mode", 7), "bad mode 7"),
    "uav altitude": ("UavState", _setter("altitude_m", math.nan), "non-finite altitude_m"),
    "map status length": ("FeatureMap", lambda m: m.status.pop(),
                          "status has 1 values, expected 1 per id (2 ids)"),
    "map unknown status": ("FeatureMap", lambda m: m.status.__setitem__(0, 9),
                           "bad feature status"),
    "map negative variance": ("FeatureMap",
                              lambda m: m.inverse_depth_var_per_m2.__setitem__(1, -1),
                              "negative inverse_depth_var_per_m2"),
    "map asymmetric covariance": ("FeatureMap",
                                  lambda m: m.covariances_m2.__setitem__(9 + 5, 0.5),
                                  "asymmetric covariances_m2"),
    "map duplicate ids": ("FeatureMap", lambda m: m.feature_ids.__setitem__(0, 7),
                          "duplicate feature ids"),
    "no vehicle action": ("VehicleCommand", _setter("action", 0),
                          "unspecified or unknown action"),
    "unknown vehicle action": ("VehicleCommand", _setter("action", 99),
                               "unspecified or unknown action"),
    "negative takeoff altitude": ("VehicleCommand", _setter("takeoff_altitude_m", -1.0),
                                  "takeoff_altitude_m must be finite and >= 0"),
    "no deflection": ("OperatorInput", lambda m: m.ClearField("deflection"),
                      "missing deflection"),
    "deflection off the disc": ("OperatorInput", _setter("deflection.x", 0.61),
                                "deflection outside the unit disc"),
    "long pilot name": ("OperatorInput", _setter("pilot", "p" * 129),
                        "pilot or device name too long"),
    "device state short": ("DeviceState", lambda m: m.x_m.pop(),
                           "x_m has 5 values, expected 6"),
    "device force short": ("DeviceForce", lambda m: m.f_m.pop(),
                           "f_m has 5 values, expected 6"),
    "device force hold": ("DeviceForce", _setter("hold_s", 0.0),
                          "hold_s must be finite and > 0"),
    "truth not 3 per id": ("FeatureTruth", lambda m: m.positions_m.pop(),
                           "positions_m has 5 values, expected 3 per id (2 ids)"),
    "truth duplicate ids": ("FeatureTruth", lambda m: m.feature_ids.__setitem__(1, 3),
                            "duplicate feature ids"),
    "truth non-finite": ("FeatureTruth", lambda m: m.positions_m.__setitem__(5, math.inf),
                         "non-finite positions_m"),
    "image data length": ("CameraImage", _setter("image.data", b"\0" * 23),
                          "image.data has 23 bytes, expected 24"),
    "image encoding": ("CameraImage", _setter("image.encoding", "jpeg"),
                       "unknown image encoding 'jpeg'"),
    "image step": ("CameraImage", _setter("image.step", 5), "image.step shorter than a row"),
    "image stamp": ("CameraImage", _setter("image.timestamp.nanos", 5),
                    "image.timestamp differs from header.stamp_ns"),
    "image nanos": ("CameraImage", _setter("image.timestamp.nanos", 1_000_000_000),
                    "image.timestamp.nanos out of range"),
    "missing image": ("CameraImage", lambda m: m.ClearField("image"), "missing image"),
    "jpeg format": ("CameraJpeg", _setter("image.format", "png"),
                    "image.format must be 'jpeg', got 'png'"),
    "not a jpeg": ("CameraJpeg", _setter("image.data", b"\x89PNG"),
                   "image.data is not a JPEG (FF D8 ..., at most 2 MB)"),
    "jpeg frame": ("CameraJpeg", _setter("image.frame_id", "world"),
                   "image.frame_id must be 'camera', got 'world'"),
    "zero image width": ("CameraImage", _setter("image.width", 0), "bad image width/height"),
    "zero image height": ("CameraImage", _setter("image.height", 0), "bad image width/height"),
    "huge image": ("CameraImage", _setter("image.height", 16385), "bad image width/height"),
    "odd nv12": ("CameraImage", lambda m: (setattr(m.image, "encoding", "nv12"),
                                           setattr(m.image, "height", 5),
                                           setattr(m.image, "data", b"\0" * 42)),
                 "nv12 image with odd width/height"),
    "odd-width nv12": ("CameraImage", lambda m: (setattr(m.image, "encoding", "nv12"),
                                                 setattr(m.image, "width", 9),
                                                 setattr(m.image, "step", 9),
                                                 setattr(m.image, "data", b"\0" * 54)),
                       "nv12 image with odd width/height"),
    "rgb8 step": ("CameraImage", lambda m: (setattr(m.image, "encoding", "rgb8"),
                                            setattr(m.image, "step", 10),
                                            setattr(m.image, "data", b"\0" * 40)),
                  "image.step shorter than a row"),
    "duplicate, not the smallest": ("Bearings", lambda m: m.CopyFrom(messages.bearings(
        m.header, [3, 7, 7], [[0, 0, 1], [0.6, 0, 0.8], [0, 0.6, 0.8]])),
        "duplicate feature ids"),
    "small covariance, asymmetric": ("GpsFix", lambda m: m.position_covariance_m2.__setitem__(
        slice(None), [0.5, 1.5e-9, 0, 0, 0.5, 0, 0, 0, 0.5]),
        "asymmetric position_covariance_m2"),
    "mixed scales, the small one asymmetric": ("FeatureMap", lambda m: m.CopyFrom(
        messages.feature_map(m.header, [3, 7], np.ones((2, 3)),
                             np.array([1e6 * np.eye(3), 0.5 * np.eye(3)
                                       + 1e-5 * np.triu(np.ones((3, 3)), 1)]),
                             [True, False], [0.05, 0.04], [1e-4, 2e-4], 4, 1)),
        "asymmetric covariances_m2"),
    "status non-finite": ("VehicleStatus", _setter("roll_rad", math.nan), "non-finite number"),
    "short nv12": ("CameraImage", _setter("image.encoding", "nv12"),
                   "image.data has 24 bytes, expected 36"),
    "missing calibration": ("CameraCalibration", lambda m: m.ClearField("calibration"),
                            "missing calibration"),
    "zero width": ("CameraCalibration", _setter("calibration.width", 0),
                   "bad calibration width/height"),
    "zero height": ("CameraCalibration", _setter("calibration.height", 0),
                    "bad calibration width/height"),
    "huge calibration": ("CameraCalibration", _setter("calibration.width", 16385),
                         "bad calibration width/height"),
    "8 K": ("CameraCalibration", lambda m: m.calibration.K.pop(),
            "calibration.K must hold 9 finite values"),
    "bad K": ("CameraCalibration", lambda m: m.calibration.K.__setitem__(8, 2.0),
              "calibration.K is not an intrinsic matrix"),
    "zero fx": ("CameraCalibration", lambda m: m.calibration.K.__setitem__(0, 0.0),
                "calibration.K is not an intrinsic matrix"),
    "zero fy": ("CameraCalibration", lambda m: m.calibration.K.__setitem__(4, 0.0),
                "calibration.K is not an intrinsic matrix"),
    "K[3]": ("CameraCalibration", lambda m: m.calibration.K.__setitem__(3, 1.0),
             "calibration.K is not an intrinsic matrix"),
    "K[6]": ("CameraCalibration", lambda m: m.calibration.K.__setitem__(6, 1.0),
             "calibration.K is not an intrinsic matrix"),
    "K[7]": ("CameraCalibration", lambda m: m.calibration.K.__setitem__(7, 1.0),
             "calibration.K is not an intrinsic matrix"),
    "bad D": ("CameraCalibration", lambda m: m.calibration.D.append(0.1),
              "calibration.D does not match the distortion model"),
    "unknown model": ("CameraCalibration", _setter("calibration.distortion_model", "fisheye9"),
                      "unknown distortion model 'fisheye9'"),
    "one R": ("CameraCalibration", lambda m: m.calibration.R.append(1.0),
              "calibration.R must be empty or 9 finite values"),
    "calibration nanos": ("CameraCalibration",
                          lambda m: m.calibration.timestamp.CopyFrom(
                              messages.timestamp(1_000)) or setattr(
                              m.calibration.timestamp, "nanos", -1),
                          "calibration.timestamp.nanos out of range"),
    "calibration stamp": ("CameraCalibration",
                          lambda m: m.calibration.timestamp.CopyFrom(messages.timestamp(999)),
                          "calibration.timestamp differs from header.stamp_ns"),
    "heartbeat age": ("VehicleStatus", _setter("heartbeat_age_s", -1.5),
                      "negative heartbeat_age_s or streaming_s"),
    "streaming": ("VehicleStatus", _setter("streaming_s", -0.1),
                  "negative heartbeat_age_s or streaming_s"),
    "autopilot": ("VehicleStatus", _setter("autopilot", "x" * 30),
                  "unknown autopilot '" + "x" * 20 + "'"),
    "status key": ("ServiceStatus", lambda m: m.drops_by_key.__setitem__("", 1),
                   "empty key in drops_by_key"),
}

#: case: (message, mutation) at the edge of what is valid
VALID_EDGE_CASES = {
    "source of 128": ("VelocityCommand", _setter("header.source", "s" * 128)),
    "id 65535": ("Bearings", lambda m: m.feature_ids.__setitem__(0, 65535)),
    "image 16384 high": ("CameraImage", lambda m: (setattr(m.image, "height", 16384),
                                                   setattr(m.image, "data",
                                                           b"\0" * 6 * 16384))),
    "nv12": ("CameraImage", lambda m: (setattr(m.image, "encoding", "nv12"),
                                       setattr(m.image, "data", b"\0" * 36))),
    "image stamp": ("CameraImage", lambda m: m.image.timestamp.CopyFrom(
        messages.timestamp(1_000))),
    "calibration 16384 wide": ("CameraCalibration", _setter("calibration.width", 16384)),
    "calibration 16384 high": ("CameraCalibration", _setter("calibration.height", 16384)),
    "image 16384 wide": ("CameraImage", lambda m: (setattr(m.image, "width", 16384),
                                                   setattr(m.image, "step", 16384),
                                                   setattr(m.image, "data", b"\0" * 16384 * 4))),
    "rgb8 row": ("CameraImage", lambda m: (setattr(m.image, "encoding", "rgb8"),
                                           setattr(m.image, "step", 18),
                                           setattr(m.image, "data", b"\0" * 72))),
    "three ids": ("Bearings", lambda m: m.CopyFrom(messages.bearings(
        m.header, [9, 3, 7], [[0, 0, 1], [0.6, 0, 0.8], [0, 0.6, 0.8]]))),
    "mixed scales": ("FeatureMap", lambda m: m.CopyFrom(messages.feature_map(
        m.header, [3, 7], np.ones((2, 3)),
        np.array([1e6 * np.eye(3) + 1e-4 * np.triu(np.ones((3, 3)), 1), 0.5 * np.eye(3)]),
        [True, False], [0.05, 0.04], [1e-4, 2e-4], 4, 1))),
    "calibration without R and P": ("CameraCalibration", lambda m: (
        m.calibration.ClearField("R"), m.calibration.ClearField("P"))),
    "plumb_bob": ("CameraCalibration", lambda m: (
        setattr(m.calibration, "distortion_model", "plumb_bob"),
        m.calibration.D.extend([0.1, 0.0, 0.0, 0.0, 0.0]))),
    "no heartbeat yet": ("VehicleStatus", _setter("heartbeat_age_s", -1.0)),
    "full deflection": ("OperatorInput", lambda m: (setattr(m.deflection, "x", 1.0),
                                                    setattr(m.deflection, "y", 0.0))),
    "tiny asymmetry": ("GpsFix", lambda m: m.position_covariance_m2.__setitem__(1, 5e-9)),
    "zero variance": ("VelocityMeasurement",
                      lambda m: m.velocity_covariance_m2ps2.__setitem__(8, 0.0)),
    "no features": ("FeatureMap", lambda m: m.CopyFrom(messages.feature_map(
        m.header, [], np.zeros((0, 3)), np.zeros((0, 3, 3)), [], [], [], 0, 0))),
}


@pytest.mark.parametrize("case", sorted(INVALID_CASES))
def test_invalid_messages_are_dropped_with_their_reason(case):
    name, mutate, reason = INVALID_CASES[case]
    assert validate(_valid(name)) is None
    msg = _mutated(name, mutate)
    assert validate(msg) == reason
    decoder = Decoder(type(msg))
    assert decoder(encode(msg, check=False), key="k") is None
    assert decoder.drops.count("k") == 1
    with pytest.raises(codec.InvalidMessageError, match=f"{msg.DESCRIPTOR.full_name}: "):
        encode(msg)


@pytest.mark.parametrize("case", sorted(VALID_EDGE_CASES))
def test_messages_at_the_edge_of_the_limits_are_valid(case):
    name, mutate = VALID_EDGE_CASES[case]
    msg = _mutated(name, mutate)
    assert validate(msg) is None
    assert Decoder(type(msg))(encode(msg), key="k") == msg


def test_unknown_fields_are_dropped_unless_allowed():
    cmd = _valid("VelocityCommand")
    data = encode(cmd) + b"\xa8\x1f\x01"  # field 501, varint 1
    assert Decoder(pb.VelocityCommand)(data, key="k") is None
    tolerant = Decoder(pb.VelocityCommand, allow_unknown_fields=True)(data, key="k")
    assert tolerant.v_s_mps == cmd.v_s_mps and tolerant.header == cmd.header
    # a Vector3 (z != 0) where a Vector2 is expected: unknown field inside the sub-message
    v3 = pb.Vector3(x=1.0, y=2.0, z=3.0).SerializeToString()
    raw = pb.VelocityCommand(header=cmd.header).SerializeToString() + bytes([0x52, len(v3)]) + v3
    assert Decoder(pb.VelocityCommand)(raw, key="k") is None
    assert Decoder(pb.VelocityCommand, allow_unknown_fields=True)(raw, key="k") is not None


def test_encoding_mismatch_is_a_type_drop():
    cmd = _valid("VelocityCommand")
    decoder = Decoder(pb.VelocityCommand)
    assert decoder(encode(cmd), key="k", encoding=codec.encoding(pb.VelocityCommand)) == cmd
    assert decoder(encode(cmd), key="k", encoding=codec.encoding(pb.UavState)) is None
    assert decoder(encode(cmd), key="k", encoding="zenoh/bytes") is None
    assert decoder.drops.by_kind() == {"type": 2}


def test_oversized_payloads_are_dropped_unparsed():
    decoder = Decoder(pb.CameraImage, max_bytes=100)
    assert decoder(encode(_valid("CameraImage")) + b"\0" * 100, key="k") is None
    assert decoder.drops.by_kind() == {"size": 1}


def test_a_broken_clock_does_not_raise():
    def clock():
        raise RuntimeError("clock")

    decoder = Decoder(pb.VelocityCommand, clock=clock)
    assert decoder(b"\xff\xff", key="k") is None


def test_huge_garbage_is_rejected_without_numpy_warnings():
    """Values that overflow when squared are rejected quietly: a flood of such payloads must
    not become a flood of RuntimeWarnings in a service's log."""
    bearings = _valid("Bearings")
    for i in range(6):
        bearings.bearings[i] = 1e300
    fix = _valid("GpsFix")
    fix.position_covariance_m2[1] = 1e308
    fix.position_covariance_m2[3] = -1e308
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert validate(bearings) == "bearing not a unit vector"
        assert validate(fix) == "asymmetric position_covariance_m2"


def test_encode_leaves_the_unknown_field_walk_to_the_receiver():
    """encode checks everything but unknown fields (a message has them only when it was parsed
    from bytes that had them, and strict decoders refuse those): such a message goes out as it
    came in, and the next strict decoder drops it."""
    data = encode(_valid("VelocityCommand")) + b"\xa8\x1f\x01"  # field 501
    tolerant = Decoder(pb.VelocityCommand, allow_unknown_fields=True)(data, key="k")
    assert tolerant is not None and encode(tolerant) == data
    strict = Decoder(pb.VelocityCommand)
    assert strict(encode(tolerant), key="k") is None
    assert strict.drops.by_kind() == {"invalid": 1}
    bad = _valid("VelocityCommand")
    bad.v_s_mps.x = float("nan")
    with pytest.raises(codec.InvalidMessageError, match="non-finite v_s_mps"):
        encode(bad)
    with pytest.raises(codec.InvalidMessageError, match="not a bus message type: "):
        encode(pb.Header(source="x"))


def test_validate_finds_unknown_fields_at_any_depth():
    """validate refuses fields this build does not know, in the message and in its
    sub-messages, also with a cold cache of the schema walk."""
    codec._SUB_FIELDS.clear()
    cmd = _valid("VelocityCommand")
    assert validate(cmd) is None
    top = pb.VelocityCommand.FromString(encode(cmd) + b"\xa8\x1f\x01")        # field 501
    assert validate(top) == "unknown fields in activeteleop.v1.VelocityCommand"
    codec._SUB_FIELDS.clear()
    v3 = pb.Vector3(x=1.0, y=2.0, z=3.0).SerializeToString()
    inner = pb.VelocityCommand.FromString(
        pb.VelocityCommand(header=cmd.header).SerializeToString() + bytes([0x52, len(v3)]) + v3)
    assert validate(inner) == "unknown fields in activeteleop.v1.Vector2"
    header = pb.AssistiveForce.FromString(encode(_valid("AssistiveForce")))
    header.header.MergeFromString(b"\xa8\x1f\x01")
    assert validate(header) == "unknown fields in activeteleop.v1.Header"
    status = _valid("ServiceStatus")                  # a map field is not one of our messages
    assert validate(status) is None
    assert codec._sub_fields(pb.VelocityCommand.DESCRIPTOR) == (("header", "v_s_mps"), ())
    assert codec._sub_fields(pb.ServiceStatus.DESCRIPTOR) == (("header",), ())


def test_a_validator_that_raises_gives_a_reason_instead(monkeypatch):
    """validate never raises: a validator's own error becomes the reason."""
    def broken(_msg):
        raise RuntimeError("boom")

    monkeypatch.setitem(codec._VALIDATORS, pb.Bearings.DESCRIPTOR.full_name, broken)
    assert validate(_valid("Bearings")) == "validation error: RuntimeError: boom"
    assert validate(pb.Vector2()) == "not a bus message type: activeteleop.v1.Vector2"


def test_encoding_is_deterministic_for_maps():
    h = HeaderStamper("s").header(5)
    a = pb.ServiceStatus(header=h)
    b = pb.ServiceStatus(header=h)
    for key in ("k1", "k2", "k3", "k4"):
        a.drops_by_key[key] = 1
    for key in ("k4", "k2", "k3", "k1"):
        b.drops_by_key[key] = 1
    assert encode(a) == encode(b) == a.SerializeToString(deterministic=True)


def test_decoder_for_a_key_shares_the_counters_and_names_bad_keys():
    counters = DropCounters()
    decoder = codec.decoder_for_key("activeteleop/v1/uav1/estimator/force", counters,
                                    max_bytes=10)
    assert decoder.message_type is pb.AssistiveForce and decoder.drops is counters
    assert decoder.max_bytes == 10
    assert codec.message_type_for_key("activeteleop/v1/uav1/vision/status") is pb.ServiceStatus
    assert codec.message_type_for_key("activeteleop/v1/uav1/vision/bearings") is pb.Bearings
    with pytest.raises(ValueError, match="no message type for 'activeteleop/v1/uav1/x/y'"):
        codec.message_type_for_key("activeteleop/v1/uav1/x/y")
    with pytest.raises(ValueError, match="not a bus message type: activeteleop.v1.Vector2"):
        Decoder(pb.Vector2)


def test_every_drop_is_logged_with_its_kind_and_detail():
    handler = ListHandler()
    logger = logging.Logger("drops")
    logger.addHandler(handler)
    clock = FakeClock()
    decoder = Decoder(pb.VelocityCommand, clock=clock, logger=logger, max_bytes=64)
    cmd = encode(_valid("VelocityCommand"))
    payloads = [(b"\xff", None, "k1"), (cmd, "zenoh/bytes", "k2"), (b"\0" * 65, None, "k3"),
                (encode(pb.VelocityCommand(header=_valid("VelocityCommand").header),
                        check=False), None, "k4"), (object(), None, "k5")]
    for payload, encoding, key in payloads:
        assert decoder(payload, key=key, encoding=encoding) is None
    assert decoder(cmd, key="k6") == _valid("VelocityCommand") and decoder.accepted == 1
    assert decoder(cmd, key="k6") is not None and decoder.accepted == 2
    lines = [r.getMessage() for r in handler.records]
    assert lines[0].startswith("dropped 1 payload(s) on k1 since the last report; last: decode "
                               "(not a VelocityCommand: ")
    assert lines[1] == ("dropped 1 payload(s) on k2 since the last report; last: type "
                        "(encoding 'zenoh/bytes', expected VelocityCommand)")
    assert lines[2] == "dropped 1 payload(s) on k3 since the last report; last: size (65 bytes)"
    assert lines[3] == ("dropped 1 payload(s) on k4 since the last report; last: invalid "
                        "(VelocityCommand: missing v_s_mps)")
    assert lines[4].startswith("dropped 1 payload(s) on k5 since the last report; last: error "
                               "(TypeError: ")
    assert decoder.drops.by_kind() == {"decode": 1, "type": 1, "size": 1, "invalid": 1,
                                       "error": 1}
    counters = DropCounters(logger=logger, clock=clock)
    counters.drop("", "decode")
    assert handler.records[-1].getMessage() == (
        "dropped 1 payload(s) on <no key> since the last report; last: decode")


def test_a_long_encoding_is_cut_to_80_characters_in_the_log_and_no_key_is_counted_as_empty():
    handler = ListHandler()
    logger = logging.Logger("drops-enc")
    logger.addHandler(handler)
    decoder = Decoder(pb.VelocityCommand, logger=logger, interval_s=0.5)
    assert decoder.drops.interval_s == 0.5
    assert decoder(encode(_valid("VelocityCommand")), encoding="e" * 200) is None
    assert decoder.drops.count("") == 1
    assert handler.records[0].getMessage() == (
        "dropped 1 payload(s) on <no key> since the last report; last: type (encoding '"
        + "e" * 80 + "', expected VelocityCommand)")


def test_a_payload_of_exactly_max_bytes_is_parsed():
    cmd = encode(_valid("VelocityCommand"))
    assert Decoder(pb.VelocityCommand, max_bytes=len(cmd))(cmd, key="k") is not None


def test_drop_logs_are_rate_limited_for_10_s_by_default():
    handler = ListHandler()
    logger = logging.Logger("drops10")
    logger.addHandler(handler)
    clock = FakeClock()
    decoder = Decoder(pb.VelocityCommand, clock=clock, logger=logger)
    for t in (0.0, 9.9, 10.0):
        clock.t = t
        decoder(b"\xff", key="k")
    assert len(handler.records) == 2 and decoder.drops.interval_s == 10.0
    assert DropCounters().interval_s == 10.0
    assert DropCounters(interval_s=0).interval_s == 0.0
    with pytest.raises(ValueError, match="^interval_s must be >= 0$"):
        DropCounters(interval_s=-1)


# ---- drop counters and rate-limited logging ------------------------------------------------

class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_log_lines_are_rate_limited_per_key(caplog):
    clock = FakeClock()
    counters = DropCounters(interval_s=1.0, clock=clock)
    decoder = Decoder(pb.VelocityCommand, counters=counters)
    other = Decoder(pb.AssistiveForce, counters=counters)
    with caplog.at_level(logging.WARNING, logger="activeteleop.protocol.codec"):
        for i in range(100):  # 10 s of garbage at 10 Hz on two keys
            clock.t = i / 10
            assert decoder(b"\x0a\x02\x08", key="cmd") is None
            assert other(b"not protobuf", key="force") is None
    lines = [r for r in caplog.records if r.name == "activeteleop.protocol.codec"]
    cmd_lines = [r.getMessage() for r in lines if " on cmd " in r.getMessage()]
    force_lines = [r.getMessage() for r in lines if " on force " in r.getMessage()]
    assert len(cmd_lines) == len(force_lines) == 10  # t = 0, 1, ..., 9
    assert len(lines) == 20
    assert cmd_lines[0].startswith("dropped 1 payload(s)")
    assert all(line.startswith("dropped 10 payload(s)") for line in cmd_lines[1:])
    assert counters.count("cmd") == counters.count("force") == 100
    assert counters.count() == 200
    assert counters.by_key() == {"cmd": 100, "force": 100}


class ListHandler(logging.Handler):
    def __init__(self) -> None:
        super().__init__()
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


@FAST
@given(steps=st.lists(st.floats(0, 3), min_size=1, max_size=60),
       interval=st.floats(0.1, 5), n_keys=st.integers(1, 3))
def test_at_most_one_log_line_per_key_per_interval(steps, interval, n_keys):
    clock = FakeClock()
    handler = ListHandler()
    logger = logging.Logger("test-drops")
    logger.addHandler(handler)
    decoder = Decoder(pb.VelocityCommand, interval_s=interval, clock=clock, logger=logger)
    for i, dt in enumerate(steps):
        clock.t += dt
        decoder(b"\xff", key=f"k{i % n_keys}")
    for k in range(n_keys):
        key = f"k{k}"
        times = [r.created for r in handler.records if f" on {key} " in r.getMessage()]
        drops = decoder.drops.count(key)
        if drops:
            assert 1 <= len(times) <= 1 + clock.t / interval
        reported = sum(int(r.getMessage().split()[1]) for r in handler.records
                       if f" on {key} " in r.getMessage())
        assert reported <= drops


def test_counters_bound_the_number_of_keys():
    counters = DropCounters(interval_s=1e9, logger=logging.Logger("quiet"))
    for i in range(codec.MAX_TRACKED_KEYS + 50):
        counters.drop(f"key{i}", "decode")
    assert len(counters.by_key()) == codec.MAX_TRACKED_KEYS + 1
    assert counters.count(codec.OTHER_KEYS) == 50


# ---- headers -------------------------------------------------------------------------------

def test_header_stamper_counts_per_publisher():
    a, b = HeaderStamper("master"), HeaderStamper("estimator", first_seq=10)
    ha = [a.header(t) for t in (5, 6, 7)]
    assert [h.seq for h in ha] == [0, 1, 2] and {h.source for h in ha} == {"master"}
    assert [h.stamp_ns for h in ha] == [5, 6, 7]
    msg = b.stamp(pb.AssistiveForce(), 42)
    assert (msg.header.seq, msg.header.source, msg.header.stamp_ns) == (10, "estimator", 42)
    assert b.next_seq == 11
    with pytest.raises(ValueError, match="^a header source must have 1 to 128 characters$"):
        HeaderStamper("")
    with pytest.raises(ValueError, match="^a header source must have 1 to 128 characters$"):
        HeaderStamper("s" * 129)
    assert HeaderStamper("s" * 128).header(0).source == "s" * 128
    with pytest.raises(ValueError, match="^first_seq must be >= 0$"):
        HeaderStamper("s", first_seq=-1)
    with pytest.raises(ValueError, match="^stamp_ns must be >= 0, got -1$"):
        a.header(-1)


def test_header_stamper_is_thread_safe():
    stamper = HeaderStamper("x")
    seqs: list[int] = []

    def work():
        seqs.extend(stamper.header(0).seq for _ in range(500))

    threads = [threading.Thread(target=work) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(seqs) == list(range(2000))


# ---- schema for recorders ------------------------------------------------------------------

def test_file_descriptor_set_rebuilds_the_message_in_a_fresh_pool():
    fds = descriptor_pb2.FileDescriptorSet.FromString(codec.file_descriptor_set(pb.CameraImage))
    names = [f.name for f in fds.file]
    assert names[-1] == "activeteleop/v1/messages.proto"
    assert "foxglove/RawImage.proto" in names and "google/protobuf/timestamp.proto" in names
    cls = embedded_message_class("activeteleop.v1.CameraImage",
                                 codec.file_descriptor_set(pb.CameraImage))
    msg = _valid("CameraImage")
    assert cls.FromString(encode(msg)).image.width == 6

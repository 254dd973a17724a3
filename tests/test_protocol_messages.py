"""numpy <-> message helpers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support import examples

from activeteleop.protocol import codec, messages
from activeteleop.protocol.codec import Decoder, HeaderStamper, encode
from activeteleop.protocol.generated import messages_pb2 as pb

H = HeaderStamper("test")


@settings(max_examples=examples(50), deadline=None)
@given(st.integers(0, 2**62))
def test_stamps_round_trip_through_seconds_within_float_precision(ns):
    assert abs(messages.nanoseconds(messages.seconds(ns)) - ns) <= 1 + ns * 4e-16
    ts = messages.timestamp(ns)
    assert ts.seconds * 1_000_000_000 + ts.nanos == ns


@pytest.mark.parametrize("encoding", sorted(messages.IMAGE_LAYOUTS))
def test_image_pixels_round_trip(encoding):
    dtype, channels = messages.IMAGE_LAYOUTS[encoding]
    rng = np.random.default_rng(1)
    shape = (5, 7) if channels == 1 else (5, 7, channels)
    pixels = rng.integers(0, 200, shape).astype(dtype)
    msg = messages.camera_image(H.header(123), pixels, encoding)
    out = Decoder(pb.CameraImage)(encode(msg), key="img")
    assert out.image.timestamp.nanos == 123 and out.image.frame_id == "camera"
    np.testing.assert_array_equal(messages.image_array(out), pixels)


def test_image_with_row_padding_reads_back():
    pixels = np.arange(12, dtype=np.uint8).reshape(3, 4)
    msg = messages.camera_image(H.header(0), pixels, "mono8")
    msg.image.step = 6
    msg.image.data = b"".join(bytes(row) + b"\xee\xee" for row in pixels)
    assert codec.validate(msg) is None
    np.testing.assert_array_equal(messages.image_array(msg), pixels)


def test_bearings_and_map_arrays_round_trip():
    rng = np.random.default_rng(2)
    s = rng.normal(size=(4, 3))
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    ids = np.array([9, 2, 40, 7])
    msg = Decoder(pb.Bearings)(encode(messages.bearings(H.header(5), ids, s, 17)), key="b")
    got_ids, got_s = messages.bearings_arrays(msg)
    np.testing.assert_array_equal(got_ids, ids)
    np.testing.assert_array_equal(got_s, s)
    assert msg.image_seq == 17

    a = rng.normal(size=(4, 3, 3))
    covs = a @ a.transpose(0, 2, 1)
    tracked = np.array([True, False, True, True])
    fm = messages.feature_map(H.header(5), ids, s * 10, covs, tracked, [0.1] * 4, [1e-3] * 4,
                              3, 1)
    arrays = messages.feature_map_arrays(Decoder(pb.FeatureMap)(encode(fm), key="m"))
    np.testing.assert_array_equal(arrays.positions, s * 10)
    np.testing.assert_array_equal(arrays.covariances, covs)
    np.testing.assert_array_equal(arrays.tracked, tracked)
    assert (arrays.reinitialisations_neighbours, arrays.reinitialisations_gps) == (3, 1)


def test_calibration_carries_the_intrinsics():
    msg = messages.camera_calibration(H.header(0), 640, 480, 320.0, 321.0, 319.5, 239.5,
                                      [0.1, -0.01, 0.0, 0.0, 0.001])
    assert codec.validate(msg) is None and msg.calibration.distortion_model == "plumb_bob"
    K, D = messages.intrinsics(msg)
    np.testing.assert_array_equal(K, [[320, 0, 319.5], [0, 321, 239.5], [0, 0, 1]])
    assert D.shape == (5,)
    with pytest.raises(ValueError):
        messages.camera_calibration(H.header(0), 640, 480, 1, 1, 0, 0, [0.1, 0.2, 0.3])


def test_uav_state_from_planar_values_and_sensor_covariances():
    msg = messages.uav_state(H.header(0), [1.0, 2.0], [0.5, 0.0], 32.0, hovering=False)
    assert msg.mode == pb.FLIGHT_MODE_VELOCITY
    np.testing.assert_array_equal(messages.vector(msg.position_m), [1, 2, 32])
    np.testing.assert_array_equal(messages.vector(msg.velocity_mps), [0.5, 0, 0])
    gps = messages.gps_fix(H.header(0), [1, 2, 3], 7.5)
    np.testing.assert_array_equal(messages.matrix3(gps.position_covariance_m2), 7.5 * np.eye(3))
    assert all(codec.validate(m) is None for m in (msg, gps))


def test_builders_refuse_wrong_shapes():
    with pytest.raises(ValueError):
        messages.velocity_command(H.header(0), [1.0, 2.0, 3.0])
    with pytest.raises(ValueError):
        messages.bearings(H.header(0), [1, 2], [[0, 0, 1]])
    with pytest.raises(ValueError):
        messages.master_state(H.header(0), *[np.zeros(5)] * 4, feedback_enabled=True,
                              force_fresh=True)

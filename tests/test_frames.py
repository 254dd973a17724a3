"""protocol.frames: the camera frame and the one ENU/NED conversion."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from activeteleop.protocol import frames

vectors = arrays(np.float64, st.tuples(st.integers(1, 5), st.just(3)),
                 elements=st.floats(-1e6, 1e6, allow_nan=False))


def test_enu_ned_axes():
    east, north, up = np.eye(3)
    assert np.array_equal(frames.enu_ned(east), [0.0, 1.0, 0.0])     # east is NED y
    assert np.array_equal(frames.enu_ned(north), [1.0, 0.0, 0.0])    # north is NED x
    assert np.array_equal(frames.enu_ned(up), [0.0, 0.0, -1.0])      # up is -down
    # a vehicle 32 m up, 3 m east and 4 m north of the origin
    assert np.array_equal(frames.enu_ned([3.0, 4.0, 32.0]), [4.0, 3.0, -32.0])


@given(vectors)
def test_enu_ned_is_its_own_inverse_and_a_proper_rotation(v):
    assert np.array_equal(frames.enu_ned(frames.enu_ned(v)), v)
    m = frames.enu_ned(np.eye(3))
    assert np.isclose(np.linalg.det(m), 1.0) and np.allclose(m @ m.T, np.eye(3))
    assert np.allclose(frames.enu_ned(v), v @ m.T)


def test_enu_ned_refuses_other_shapes():
    with pytest.raises(ValueError, match="3 components"):
        frames.enu_ned([1.0, 2.0])


def test_camera_axes_are_east_south_down():
    east, north, up = np.eye(3)
    assert np.array_equal(frames.world_to_camera(east), [1.0, 0.0, 0.0])
    assert np.array_equal(frames.world_to_camera(north), [0.0, -1.0, 0.0])
    assert np.array_equal(frames.world_to_camera(up), [0.0, 0.0, -1.0])

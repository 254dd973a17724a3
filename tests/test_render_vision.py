"""The rendered world (pybullet, TinyRenderer) and the vision front end (ArUco -> bearings).

The key test of issue 3: vision on a rendered frame finds the markers with the right ids, and
each bearing is within one pixel's angle (1/f rad) of the simulator's ground truth
`camera.true_bearings` of the feature point (the marker centre).
"""

from __future__ import annotations

import cv2
import numpy as np
import pybullet as p
import pytest

from activeteleop.protocol import frames
from activeteleop.services.uav_sim import world
from activeteleop.services.uav_sim.camera import CameraConfig, true_bearings, visible
from activeteleop.services.uav_sim.marker_scene import (
    MarkerStyle,
    expected_detectable,
    occluded,
    project,
)
from activeteleop.services.uav_sim.render import (
    MarkerWorld,
    projection_matrix,
    vertical_fov_deg,
    view_matrix,
)
from activeteleop.services.vision.detector import (
    Detections,
    DetectorConfig,
    MarkerDetector,
    VisionNode,
    diagonal_intersection,
    pixels_to_bearings,
)

CAM_320 = CameraConfig(width=320, height=240)
CAM_640 = CameraConfig()  # 640 x 480
CAM_ODD = CameraConfig(width=321, height=241, hfov_deg=70.0)

#: A handful of features at different heights around a UAV at UAV_POS, with non-contiguous ids.
UAV_POS = np.array([3.0, -2.0, 32.0])
FEATURES = np.array([
    [3.2, -1.7, 0.0],     # straight below, on the ground (smallest marker: 15 px at 320x240)
    [15.0, 8.0, 15.5],    # highest allowed
    [-12.0, -10.0, 7.3],
    [22.0, -14.0, 3.1],
    [-20.0, 5.0, 1.0],    # near the western edge of the 320x240 image
    [-25.0, 14.0, 11.0],  # out of view (west)
    [80.0, 0.0, 5.0],     # far out of view
])
IDS = np.array([7, 42, 100, 249, 3, 150, 61])
IN_VIEW_IDS = {7, 42, 100, 249, 3}


@pytest.fixture(scope="module")
def small_world():
    with MarkerWorld(FEATURES, IDS) as w:
        yield w


@pytest.fixture(scope="module")
def single_world():
    with MarkerWorld(np.array([[0.0, 0.0, 0.0]])) as w:
        yield w


def _angle_px(config: CameraConfig, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles between unit vectors, in units of one pixel's angle 1/f."""
    return np.arccos(np.clip((a * b).sum(axis=1), -1.0, 1.0)) * config.focal_px


# --- projection conventions ---------------------------------------------------------------------


def test_intrinsics_are_the_centred_pinhole():
    for cfg in (CAM_320, CAM_640, CAM_ODD):
        K, dist = cfg.intrinsics()
        assert K[0, 0] == K[1, 1] == pytest.approx(cfg.focal_px)
        assert (K[0, 2], K[1, 2]) == (0.5 * (cfg.width - 1), 0.5 * (cfg.height - 1))
        assert np.all(dist == 0.0)
    assert CAM_320.focal_px == pytest.approx(160.0)
    assert vertical_fov_deg(CAM_640) == pytest.approx(np.degrees(2 * np.arctan(0.75)))


def test_view_matrix_maps_world_points_to_the_camera_frame():
    rng = np.random.default_rng(0)
    eye = np.array([12.0, -7.0, 32.0])
    M = np.array(view_matrix(eye)).reshape(4, 4).T  # pybullet matrices are column-major
    pts = rng.uniform(-40.0, 40.0, (20, 3))
    p_eye = (M @ np.column_stack([pts, np.ones(len(pts))]).T).T[:, :3]
    p_cam = frames.world_to_camera(pts - eye)
    # OpenGL eye frame: x right (= x_C, east), y up (= -y_C, north), looking along -z (= z_C)
    np.testing.assert_allclose(p_eye, p_cam * [1.0, -1.0, -1.0], atol=1e-5)


@pytest.mark.parametrize("cfg", [CAM_320, CAM_640, CAM_ODD], ids=lambda c: f"{c.width}x{c.height}")
def test_projection_matrix_model_is_the_pinhole(cfg):
    """Known 3D points through pybullet's view and projection matrices land, with TinyRenderer's
    sampling (column i at window x = i, row j at window y = H - 1 - j), on the pinhole pixel
    u = cx + f x / z, v = cy + f y / z of CameraConfig.intrinsics()."""
    near, far = 0.5, 100.0
    proj = np.array(projection_matrix(cfg, near, far))
    fov = np.array(p.computeProjectionMatrixFOV(vertical_fov_deg(cfg), cfg.width / cfg.height,
                                                near, far))
    shift = np.zeros(16)
    shift[8], shift[9] = 1.0 / cfg.width, 1.0 / cfg.height
    np.testing.assert_allclose(proj, fov + shift, rtol=1e-6, atol=1e-7)

    rng = np.random.default_rng(1)
    eye = np.array([5.0, 5.0, 32.0])
    pts = np.column_stack([rng.uniform(-25, 35, 30), rng.uniform(-20, 30, 30),
                           rng.uniform(0.0, 15.5, 30)])
    P = proj.reshape(4, 4).T
    V = np.array(view_matrix(eye)).reshape(4, 4).T
    clip = (P @ V @ np.column_stack([pts, np.ones(len(pts))]).T).T
    ndc = clip[:, :2] / clip[:, 3:4]
    x_win = 0.5 * (ndc[:, 0] + 1.0) * cfg.width
    y_win = 0.5 * (ndc[:, 1] + 1.0) * cfg.height
    uv_model = np.column_stack([x_win, cfg.height - 1 - y_win])
    uv, z = project(cfg, eye, pts)
    np.testing.assert_allclose(uv_model, uv, atol=1e-3)
    K, _ = cfg.intrinsics()
    p_c = frames.world_to_camera(pts - eye)
    np.testing.assert_allclose(z, p_c[:, 2])
    np.testing.assert_allclose(uv[:, 0], K[0, 2] + K[0, 0] * p_c[:, 0] / p_c[:, 2])
    np.testing.assert_allclose(uv[:, 1], K[1, 2] + K[1, 1] * p_c[:, 1] / p_c[:, 2])


@pytest.mark.parametrize("cfg", [CAM_320, CAM_640, CAM_ODD], ids=lambda c: f"{c.width}x{c.height}")
def test_rendered_edges_sit_where_the_pinhole_puts_them(single_world, cfg):
    """The white top face of a pillar at height 0 covers exactly the pixels whose centres the
    pinhole projection of the face contains: first column ceil(u_west), last floor(u_east), and
    the same for rows, at random sub-pixel offsets."""
    half = 0.5 * single_world.style.top_side_m
    rng = np.random.default_rng(2)
    checked = 0
    for _ in range(8):
        eye = np.array([rng.uniform(-10, 10), rng.uniform(-8, 8), 32.0])
        (u_w, v_n), (u_e, v_s) = project(cfg, eye, np.array([[-half, half, 0.0],
                                                             [half, -half, 0.0]]))[0]
        if min(abs(x - round(x)) for x in (u_w, v_n, u_e, v_s)) < 0.02:
            continue  # a pixel centre on the edge itself: either side is right
        white = single_world.render(eye, cfg, gray=True) > 200
        cols, rows = np.flatnonzero(white.any(0)), np.flatnonzero(white.any(1))
        assert (cols[0], cols[-1]) == (np.ceil(u_w), np.floor(u_e))
        assert (rows[0], rows[-1]) == (np.ceil(v_n), np.floor(v_s))
        checked += 1
    assert checked >= 4


def test_image_orientation_north_up_east_right():
    """Row 0 is north and column 0 west: a tall pillar north-east of the UAV shows up in the
    top-right quadrant, as camera.true_bearings (x east, y south) says."""
    feat = np.array([[10.0, 8.0, 5.0]])
    with MarkerWorld(feat) as w:
        img = w.render([0.0, 0.0, 32.0], CAM_320, gray=True)
    ys, xs = np.nonzero(img > 200)
    assert xs.mean() > CAM_320.width / 2 and ys.mean() < CAM_320.height / 2
    s = true_bearings(np.array([0.0, 0.0, 32.0]), feat)[0]
    assert s[0] > 0 and s[1] < 0 and s[2] > 0


def test_visible_agrees_with_the_pixel_grid():
    """camera.visible() accepts exactly the bearings that project into the image's pixel area
    [-0.5, W - 0.5] x [-0.5, H - 0.5] (pixel centres at integers), including points a hair
    inside or outside each edge."""
    cfg = CAM_320
    K, _ = cfg.intrinsics()
    eps = 1e-6
    w, h = cfg.width, cfg.height
    pixels = np.array([
        [w - 0.5 - eps, 100.0], [w - 0.5 + eps, 100.0], [-0.5 + eps, 100.0], [-0.5 - eps, 100.0],
        [50.0, -0.5 + eps], [50.0, -0.5 - eps], [50.0, h - 0.5 - eps], [50.0, h - 0.5 + eps],
        [K[0, 2], K[1, 2]], [0.0, 0.0], [w - 1.0, h - 1.0],
    ])
    inside = np.array([True, False, True, False, True, False, True, False, True, True, True])
    s = pixels_to_bearings(pixels, K, np.zeros(5))
    np.testing.assert_array_equal(visible(cfg, s), inside)

    rng = np.random.default_rng(3)
    eye = np.array([0.0, 0.0, 32.0])
    pts = np.column_stack([rng.uniform(-45, 45, 2000), rng.uniform(-35, 35, 2000),
                           rng.uniform(0, 15.5, 2000)])
    uv, _ = project(cfg, eye, pts)
    in_image = ((uv > -0.5) & (uv < [w - 0.5, h - 0.5])).all(axis=1)
    np.testing.assert_array_equal(visible(cfg, true_bearings(eye, pts)), in_image)
    # and the pixel -> bearing path of the detector inverts the projection
    np.testing.assert_allclose(pixels_to_bearings(uv, K, np.zeros(5)), true_bearings(eye, pts),
                               atol=1e-12)


# --- the world -----------------------------------------------------------------------------


def test_worlds_coexist_and_close_independently():
    a = MarkerWorld(np.array([[0.0, 0.0, 5.0]]))
    b = MarkerWorld(np.zeros((0, 3)))
    try:
        assert a.client != b.client
        first = a.render([0.0, 0.0, 32.0], CAM_320)
        empty = b.render([0.0, 0.0, 32.0], CAM_320)
        assert (first == 255).all(axis=2).any() and not (empty == 255).all(axis=2).any()
        b.close()
        np.testing.assert_array_equal(a.render([0.0, 0.0, 32.0], CAM_320), first)
        with pytest.raises(RuntimeError):
            b.render([0.0, 0.0, 32.0], CAM_320)
    finally:
        a.close()
        b.close()


def test_ground_composite_equals_ground_plane_body():
    feats = world.feature_cluster(np.random.default_rng(4), n=25)
    with MarkerWorld(feats) as fast, MarkerWorld(feats, ground_mesh=True) as slow:
        for eye in ([0.0, 0.0, 32.0], [7.0, -3.0, 32.0]):
            np.testing.assert_array_equal(fast.render(eye, CAM_320), slow.render(eye, CAM_320))


def test_world_rejects_bad_ids_and_heights():
    with pytest.raises(ValueError, match="ids"):
        MarkerWorld(np.zeros((1, 3)), ids=np.array([250]))
    with pytest.raises(ValueError, match="unique"):
        MarkerWorld(np.zeros((2, 3)), ids=np.array([4, 4]))
    with pytest.raises(ValueError, match="ground"):
        MarkerWorld(np.array([[0.0, 0.0, -1.0]]))
    with pytest.raises(ValueError, match="dictionary"):
        MarkerWorld(np.zeros((1, 3)), style=MarkerStyle(dictionary="DICT_NOPE"))


def test_marker_size_at_paper_altitude():
    """Marker side in pixels from 32 m: the documented 15 px (320x240) .. 58 px (640x480)."""
    style = MarkerStyle()
    assert style.top_side_m == pytest.approx(4.0)
    side = {(c.width, h): c.focal_px * style.marker_side_m / (32.0 - h)
            for c in (CAM_320, CAM_640) for h in (0.0, 15.5)}
    assert side[(320, 0.0)] == pytest.approx(15.0)
    assert side[(320, 15.5)] == pytest.approx(29.09, abs=0.01)
    assert side[(640, 15.5)] == pytest.approx(58.18, abs=0.01)


# --- vision on rendered frames ------------------------------------------------------------------


@pytest.mark.parametrize("cfg", [CAM_320, CAM_640], ids=lambda c: f"{c.width}x{c.height}")
def test_vision_on_a_rendered_frame(small_world, cfg):
    """The issue's test: the ids found are exactly the visible ones and every bearing is within
    one pixel's angle of camera.true_bearings of the marker centre."""
    expected = expected_detectable(cfg, UAV_POS, FEATURES)
    assert set(IDS[expected]) == IN_VIEW_IDS  # the oracle agrees with the hand-made layout
    assert set(IDS[visible(cfg, true_bearings(UAV_POS, FEATURES))]) == IN_VIEW_IDS

    image = small_world.render(UAV_POS, cfg)
    assert image.shape == (cfg.height, cfg.width, 3) and image.dtype == np.uint8
    det = MarkerDetector.for_camera(cfg).detect(image, stamp_ns=1_234_567_890_123)
    assert det.stamp_ns == 1_234_567_890_123
    assert set(det.ids.tolist()) == IN_VIEW_IDS
    assert det.ids.tolist() == sorted(det.ids.tolist())
    index = {fid: i for i, fid in enumerate(IDS)}
    truth = true_bearings(UAV_POS, FEATURES[[index[i] for i in det.ids]])
    np.testing.assert_allclose(np.linalg.norm(det.bearings, axis=1), 1.0)
    err = _angle_px(cfg, det.bearings, truth)
    assert err.max() < 1.0, err
    uv, _ = project(cfg, UAV_POS, FEATURES[[index[i] for i in det.ids]])
    assert np.abs(det.centres_px - uv).max() < 1.0


def test_vision_over_the_225_feature_grid():
    """The exploration scene (jittered grid, some pillars hiding others): every fully visible
    unhidden marker is found, nothing outside the view is reported, and the bearings of the
    unhidden markers are within one pixel's angle."""
    rng = np.random.default_rng(5)
    feats = world.jittered_grid(rng)
    detector = MarkerDetector.for_camera(CAM_320)
    with MarkerWorld(feats) as w:
        for eye in ([0.0, 0.0, 32.0], [-41.0, 23.0, 32.0], [55.0, -60.0, 32.0]):
            eye = np.asarray(eye)
            det = detector.detect(w.render(eye, CAM_320, gray=True), stamp_ns=7)
            expected = expected_detectable(CAM_320, eye, feats)
            in_view = visible(CAM_320, true_bearings(eye, feats))
            found = np.zeros(len(feats), bool)
            found[det.ids] = True  # ids are 0..224 here
            assert expected.sum() >= 5
            assert not (expected & ~found).any()
            assert not (found & ~in_view).any()
            err = _angle_px(CAM_320, det.bearings, true_bearings(eye, feats[det.ids]))
            assert err[expected[det.ids]].max() < 1.0


def test_occlusion_oracle_sees_a_tall_pillar_hide_a_low_one():
    eye = np.array([0.0, 0.0, 32.0])
    low_behind_tall = np.array([[11.0, 0.0, 0.0], [8.0, 0.0, 15.0], [-15.0, 0.0, 0.0]])
    np.testing.assert_array_equal(occluded(CAM_640, eye, low_behind_tall), [True, False, False])
    with MarkerWorld(low_behind_tall) as w:
        det = MarkerDetector.for_camera(CAM_640).detect(w.render(eye, CAM_640))
    assert set(det.ids.tolist()) == {1, 2}


# --- detector units ----------------------------------------------------------------------------


def test_diagonal_intersection_is_the_projective_centre():
    H = np.array([[1.0, 0.2, 5.0], [0.1, 0.9, 3.0], [0.004, 0.002, 1.0]])
    square = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]], dtype=np.float32)
    quad = cv2.perspectiveTransform(square[None], H)[0]
    centre = cv2.perspectiveTransform(np.array([[[5.0, 5.0]]], dtype=np.float32), H)[0, 0]
    got = diagonal_intersection(quad[None].astype(float))[0]
    np.testing.assert_allclose(got, centre, atol=1e-4)
    assert np.linalg.norm(quad.mean(0) - centre) > 0.1  # the mean of the corners is biased


def test_bearings_undistort_with_the_calibration():
    K = np.array([[400.0, 0.0, 321.0], [0.0, 410.0, 238.0], [0.0, 0.0, 1.0]])
    dist = np.array([-0.12, 0.03, 0.001, -0.0005, 0.0])
    rng = np.random.default_rng(6)
    pts = np.column_stack([rng.uniform(-8, 8, 40), rng.uniform(-6, 6, 40), rng.uniform(10, 30, 40)])
    pix, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, dist)
    s = pixels_to_bearings(pix.reshape(-1, 2), K, dist)
    np.testing.assert_allclose(s, pts / np.linalg.norm(pts, axis=1, keepdims=True), atol=1e-6)


def _synthetic(ids_and_corners: list[tuple[int, int, int]], side: int = 60) -> np.ndarray:
    """A 480 x 640 grey image with markers of the given ids with top-left corners (x, y)."""
    img = np.full((480, 640), 128, np.uint8)
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_250)
    for fid, x, y in ids_and_corners:
        img[y - 10 : y + side + 10, x - 10 : x + side + 10] = 255
        img[y : y + side, x : x + side] = cv2.aruco.generateImageMarker(d, fid, side)
    return img


def test_detector_on_a_synthetic_image():
    det = MarkerDetector.for_camera(CAM_640).detect(_synthetic([(5, 100, 100), (200, 400, 300)]),
                                                    stamp_ns=99)
    assert det.ids.tolist() == [5, 200] and det.stamp_ns == 99
    # marker pixels x..x+59: the square's outline runs from x - 0.5 to x + 59.5, centre x + 29.5
    np.testing.assert_allclose(det.centres_px, [[129.5, 129.5], [429.5, 329.5]], atol=0.3)
    assert det.bearings.shape == (2, 3) and det.corners_px.shape == (2, 4, 2)


def test_duplicate_ids_are_dropped_and_counted():
    det = MarkerDetector.for_camera(CAM_640).detect(
        _synthetic([(5, 100, 100), (5, 400, 300), (9, 100, 300)]))
    assert det.ids.tolist() == [9] and det.duplicates == 2


def test_empty_and_invalid_images():
    detector = MarkerDetector.for_camera(CAM_320)
    det = detector.detect(np.zeros((240, 320), np.uint8), stamp_ns=3)
    assert len(det) == 0 and det.bearings.shape == (0, 3) and det.stamp_ns == 3
    assert isinstance(det, Detections)
    with pytest.raises(ValueError):
        detector.detect(np.zeros((240, 320), np.float32))
    with pytest.raises(ValueError):
        detector.detect(np.zeros((240, 320, 4), np.uint8))
    with pytest.raises(ValueError, match="dictionary"):
        MarkerDetector.for_camera(CAM_320, DetectorConfig(dictionary="DICT_NOPE"))
    with pytest.raises(ValueError, match="corner_refinement"):
        MarkerDetector.for_camera(CAM_320, DetectorConfig(corner_refinement="magic"))


def test_vision_node_passes_stamps_and_rejects_wrong_sizes(small_world):
    node = VisionNode(CAM_320)
    image = small_world.render(UAV_POS, CAM_320)
    out = node.on_image(42, image)
    assert out.stamp_ns == 42 and set(out.ids.tolist()) == IN_VIEW_IDS
    with pytest.raises(ValueError, match="320x240"):
        node.on_image(43, np.zeros((480, 640, 3), np.uint8))
    assert (node.stats.frames, node.stats.markers, node.stats.rejected_images) == (1, 5, 1)

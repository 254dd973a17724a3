"""The ray-cast marker world against pybullet's: the same image, pixel for pixel.

pybullet's MarkerWorld is the reference whose projection and texture conventions
test_render_vision.py pins to the pinhole (edges to a fraction of a pixel, bearings within a
pixel's angle). The ray caster must give the same frames: then everything proven there holds
for it, and the stack may fly on it.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from activeteleop.services.uav_sim import world
from activeteleop.services.uav_sim.camera import CameraConfig
from activeteleop.services.uav_sim.marker_scene import (
    AMBIENT,
    MarkerStyle,
    marker_texture,
    open_world,
)
from activeteleop.services.uav_sim.raycast_render import RaycastWorld
from activeteleop.services.uav_sim.render import MarkerWorld
from activeteleop.services.vision.detector import MarkerDetector

CAM_320 = CameraConfig(width=320, height=240)
CAM_ODD = CameraConfig(width=321, height=241, hfov_deg=70.0)  # a column and a row on the axis
CAM_640 = CameraConfig()

#: The worlds the stack flies (its default cluster, the explore field) and awkward cases: a
#: pillar reaching up to 1.5 m below the camera, the camera straight above a pillar's edge,
#: overlapping top faces of a uniform draw.
CLUSTER = world.feature_cluster(np.random.default_rng(7), 25, 20.0)
GRID = world.jittered_grid(np.random.default_rng(3))
AWKWARD = np.array([[0.0, 0.0, 15.5], [2.0, 0.0, 3.0], [6.0, 1.0, 8.0], [9.0, -9.0, 0.0],
                    [-12.0, 4.0, 12.0], [-10.0, 6.0, 2.0], [0.0, -15.0, 0.5]])


def _poses(rng: np.random.Generator, n: int, spread: float, altitude: float) -> list[np.ndarray]:
    return [np.array([*rng.uniform(-spread, spread, 2), altitude]) for _ in range(n)]


def _differing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    assert a.shape == b.shape and a.dtype == b.dtype
    return (a != b).reshape(a.shape[0], a.shape[1], -1).any(2)


def _labels(img: np.ndarray) -> np.ndarray:
    """Each pixel's rank among the image's distinct colours."""
    _, inverse = np.unique(img.reshape(-1, img.shape[-1]), axis=0, return_inverse=True)
    return inverse.reshape(img.shape[:2])


@pytest.mark.parametrize("cfg", [CAM_320, CAM_ODD, CAM_640], ids=["320", "321odd", "640"])
@pytest.mark.parametrize("name", ["cluster", "grid", "awkward"])
def test_the_same_image_as_pybullet(name, cfg):
    feats = {"cluster": CLUSTER, "grid": GRID, "awkward": AWKWARD}[name]
    rng = np.random.default_rng(len(name) + cfg.width)
    poses = _poses(rng, 4, 20.0, 32.0)
    if name == "awkward":
        # (pybullet mis-draws the pillar 4.5 m below a camera at (2, 2, 20): the ground turns
        # white; test_close_pillars_as_a_ray_by_ray_oracle sees them)
        poses += [np.array([0.0, 0.0, 17.0]), np.array([-2.0, 0.0, 32.0])]
    with MarkerWorld(feats) as reference:
        fast = RaycastWorld(feats)
        for pose in poses:
            expected = reference.render(pose, cfg)
            got = fast.render(pose, cfg)
            differing = _differing(got, expected)
            if cfg.width % 2 == 0 and cfg.height % 2 == 0:
                # the stack's sizes: identical but for pixel centres that fall on a texel's
                # edge (a camera and a pillar at whole metres), rounded either way, in colour
                # and in grey (what vision reads)
                assert differing.mean() <= 1e-3, pose
                gray = _differing(fast.render(pose, cfg, gray=True),
                                  reference.render(pose, cfg, gray=True))
                assert gray.mean() <= 1e-3, pose
            else:
                # the same surfaces, but pybullet shades white 234 at odd sizes, and its edges
                # are a fraction of a pixel off the pinhole's (test_render_vision): only
                # pixels beside an edge may differ
                labels = _labels(expected)
                differing = _labels(got) != labels
                assert not (differing & ~_near_an_edge(labels)).any(), pose
                assert differing.mean() <= 5e-3, pose


def _near_an_edge(labels: np.ndarray) -> np.ndarray:
    """Pixels within one pixel of an edge between two labels."""
    edge = np.zeros(labels.shape, np.uint8)
    edge[1:] |= labels[1:] != labels[:-1]
    edge[:-1] |= labels[1:] != labels[:-1]
    edge[:, 1:] |= labels[:, 1:] != labels[:, :-1]
    edge[:, :-1] |= labels[:, 1:] != labels[:, :-1]
    return cv2.dilate(edge, np.ones((3, 3), np.uint8)).astype(bool)


def _oracle(feats: np.ndarray, pose: np.ndarray, cfg: CameraConfig) -> np.ndarray:
    """The image ray by ray: each pixel's ray against each pillar as a box (slab method), the
    nearest entry wins; its colour by the face it enters (top: the texel, side: grey)."""
    st = MarkerStyle()
    textures = [marker_texture(i, st) for i in range(len(feats))]
    n = textures[0].shape[1] if textures else 0
    side = np.floor(AMBIENT * np.round(255 * np.asarray(st.side_rgb)))
    K, _ = cfg.intrinsics()
    img = np.empty((cfg.height, cfg.width, 3), np.uint8)
    for v in range(cfg.height):
        for u in range(cfg.width):
            ray = np.array([(u - K[0, 2]) / K[0, 0], -(v - K[1, 2]) / K[1, 1], -1.0])
            best, colour = np.inf, np.floor(255 * np.asarray(st.ground_rgb))
            for j, (x, y, h) in enumerate(feats):
                lo = np.array([x - st.top_side_m / 2, y - st.top_side_m / 2, st.ground_z])
                hi = np.array([x + st.top_side_m / 2, y + st.top_side_m / 2, h])
                with np.errstate(divide="ignore"):
                    t0, t1 = (lo - pose) / ray, (hi - pose) / ray
                near, far = np.minimum(t0, t1), np.maximum(t0, t1)
                enter = near.max()
                if enter <= far.min() and 0 < enter < best:
                    best = enter
                    if near.argmax() == 2:  # through the top
                        p = pose + enter * ray
                        col = int((p[0] - lo[0]) / st.top_side_m * n)
                        row = int((hi[1] - p[1]) / st.top_side_m * n)
                        colour = textures[j][min(row, n - 1), min(col, n - 1)]
                    else:
                        colour = side
            img[v, u] = colour
    return img


def test_close_pillars_as_a_ray_by_ray_oracle():
    cfg = CameraConfig(width=96, height=72)
    fast = RaycastWorld(AWKWARD)
    for pose in ([2.0, 2.0, 20.0], [0.5, -0.5, 17.0], [-9.0, 5.0, 13.0], [8.0, -8.0, 32.0]):
        pose = np.array(pose)
        expected = _oracle(AWKWARD, pose, cfg)
        assert _differing(fast.render(pose, cfg), expected).mean() <= 3e-3, pose


def test_vision_finds_the_same_markers_at_the_same_corners():
    detector = MarkerDetector.for_camera(CAM_320)
    rng = np.random.default_rng(11)
    found = 0
    with MarkerWorld(GRID) as reference:
        fast = RaycastWorld(GRID)
        for pose in _poses(rng, 6, 40.0, 32.0):
            a = detector.detect(reference.render(pose, CAM_320, gray=True))
            b = detector.detect(fast.render(pose, CAM_320, gray=True))
            assert np.array_equal(a.ids, b.ids)
            np.testing.assert_allclose(b.corners_px, a.corners_px, atol=1e-3)
            np.testing.assert_allclose(b.bearings, a.bearings, atol=1e-6)
            found += len(a.ids)
    assert found >= 6 * 15  # the grid fills the view: the comparison is not of empty frames


def test_an_empty_world_is_the_ground():
    img = RaycastWorld(np.zeros((0, 3))).render(np.array([0.0, 0.0, 32.0]), CAM_320)
    assert img.shape == (240, 320, 3)
    assert (img == np.floor(255 * np.asarray(MarkerStyle().ground_rgb))).all()


def test_a_higher_pillar_hides_a_lower_one_in_any_order():
    """Two pillars whose tops overlap (x in 6..7 m): the higher top covers the lower one in
    both orders of the world, as the ray-by-ray oracle sees it."""
    low_then_high = np.array([[8.0, 0.0, 1.0], [5.0, 0.0, 15.0]])
    pose = np.array([2.0, 0.0, 32.0])
    cfg = CameraConfig(width=96, height=72)
    a = RaycastWorld(low_then_high).render(pose, cfg)
    b = RaycastWorld(low_then_high[::-1], ids=np.array([1, 0])).render(pose, cfg)
    assert np.array_equal(a, b)
    assert _differing(a, _oracle(low_then_high, pose, cfg)).mean() <= 3e-3


def test_open_world_gives_either_renderer_and_names_a_bad_one():
    with open_world("raycast", CLUSTER) as w:
        assert isinstance(w, RaycastWorld)
    with open_world("pybullet", CLUSTER) as w:
        assert isinstance(w, MarkerWorld)
    with pytest.raises(ValueError, match="renderer"):
        open_world("opengl", CLUSTER)


@pytest.mark.parametrize("renderer", ["raycast", "pybullet"])
def test_bad_worlds_are_refused_by_either_renderer(renderer):
    with pytest.raises(ValueError, match="marker ids"):
        open_world(renderer, np.zeros((1, 3)), ids=np.array([250]))
    with pytest.raises(ValueError, match="unique"):
        open_world(renderer, np.zeros((2, 3)), ids=np.array([4, 4]))
    with pytest.raises(ValueError, match="above the ground"):
        open_world(renderer, np.array([[0.0, 0.0, -1.0]]))


def test_the_simulator_and_the_sitl_camera_name_a_bad_renderer(tmp_path):
    from activeteleop.services.camera import service as camera_service
    from activeteleop.services.runtime.settings import SettingsError, load_checked
    from activeteleop.services.uav_sim import service as uav_sim

    assert uav_sim.UavSimSettings().renderer == "raycast"
    bad = tmp_path / "bad.toml"
    bad.write_text('[uav-sim]\nrenderer = "opengl"\n')
    with pytest.raises(SettingsError, match=r"bad.toml: uav-sim.renderer must be one of "
                                            r"raycast, pybullet, got 'opengl'"):
        load_checked(bad, "uav-sim", uav_sim.UavSimSettings(), uav_sim.check_settings)
    bad.write_text('[camera]\nsource = "render"\nrenderer = "opengl"\n')
    with pytest.raises(SettingsError, match="camera.renderer must be one of raycast, pybullet"):
        load_checked(bad, "camera", camera_service.CameraSettings(),
                     camera_service.check_settings)

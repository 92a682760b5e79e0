"""The camera: frames are the scene sampled at the pose, by the documented formula."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from uwmap.mission.paths import Pose
from uwmap.mosaic_source.camera import Camera, frame_to_world
from uwmap.mosaic_source.scene_cache import cached_scene

N = 128


@pytest.fixture(scope="session")
def scene(tmp_path_factory: pytest.TempPathFactory) -> np.ndarray:
    directory = tmp_path_factory.getbasetemp() / "uwmap-cache"
    return cached_scene(width_px=640, height_px=512, seed=3, directory=directory)


def plain() -> Camera:
    return Camera(frame_px=N)


def test_frame_matches_the_pixel_to_world_formula_on_a_ramp() -> None:
    ys, xs = np.mgrid[0:512, 0:512]
    ramp = np.round(0.25 * xs + 0.2 * ys).astype(np.uint8)
    for pose in [
        Pose(250.3, 240.7, 0.6, 1.0),
        Pose(260.0, 255.2, -2.4, 1.3),
        Pose(240, 250, 3.0, 0.7),
    ]:
        frame = plain().render(ramp, pose, robot=1, step=0).astype(float)
        v, u = np.mgrid[0:N, 0:N] - (N - 1) / 2
        cos, sin = pose.scale * math.cos(pose.heading_rad), pose.scale * math.sin(pose.heading_rad)
        x = pose.x_px + cos * u - sin * v
        y = pose.y_px + sin * u + cos * v
        assert np.abs(frame - (0.25 * x + 0.2 * y)).max() <= 1.0


def test_frame_equals_the_scene_warped_by_the_pose(scene: np.ndarray) -> None:
    for pose in [
        Pose(320.25, 250.6, 0.0, 1.0),
        Pose(300.7, 270.1, 1.1, 1.0),
        Pose(330, 240, -0.4, 0.8),
    ]:
        frame = plain().render(scene, pose, robot=2, step=5)
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        expected = cv2.warpAffine(
            scene.astype(np.float32), frame_to_world(pose, N), (N, N), flags=flags
        )
        expected = np.clip(expected + 0.5, 0, 255).astype(np.uint8)
        diff = np.abs(frame.astype(int) - expected)
        assert diff.max() <= 1 and diff.mean() < 0.02


def test_heading_sign_and_axes_on_whole_pixels(scene: np.ndarray) -> None:
    # heading 0 at a pixel-corner centre: an exact crop, +u along +x
    frame = plain().render(scene, Pose(300.5, 200.5, 0.0, 1.0), robot=1, step=0)
    assert np.array_equal(frame, scene[137:265, 237:365])
    # heading +pi/2 turns +u onto +y (clockwise on screen): frame[v, u] = scene[137 + u, 364 - v]
    frame = plain().render(scene, Pose(300.5, 200.5, math.pi / 2, 1.0), robot=1, step=0)
    assert np.array_equal(frame, scene[137:265, 237:365].T[::-1, :])


def test_imperfections_are_seeded_and_vignetting_darkens_corners() -> None:
    flat = np.full((512, 512), 160, np.uint8)
    camera = Camera(frame_px=N, noise_std_dn=2.0, blur_sigma_px=0.5, vignetting=0.25, seed=7)
    pose = Pose(256.0, 256.0, 0.3, 1.0)
    first = camera.render(flat, pose, robot=1, step=4)
    assert np.array_equal(first, camera.render(flat, pose, robot=1, step=4))
    assert not np.array_equal(first, camera.render(flat, pose, robot=1, step=5))
    corners = np.mean([first[:8, :8].mean(), first[-8:, -8:].mean()])
    assert first[60:68, 60:68].mean() - corners > 0.15 * 160

"""The photomosaic puts every frame back where the camera took it."""

import cv2
import numpy as np

from uwmap.common.vertex import VertexRef
from uwmap.mission.paths import Pose
from uwmap.mosaic_source.camera import Camera
from uwmap.robot_agent.mosaic import render_mosaic


def test_frames_rendered_at_true_poses_rebuild_the_scene():
    rng = np.random.default_rng(2)
    # smooth texture so that interpolation differences stay small
    noise = rng.normal(0, 1, (40, 50)).astype(np.float32)
    scene = np.clip(128 + 60 * np.kron(noise, np.ones((16, 16))), 0, 255).astype(np.uint8)
    scene = cv2.GaussianBlur(scene, (0, 0), 4)
    camera = Camera(frame_px=64)
    frames, poses = {}, {}
    for vertex, (x, y, heading) in enumerate([(200, 200, 0.3), (300, 220, 1.2), (420, 400, -2.0)]):
        ref = VertexRef(1, vertex)
        frames[ref] = camera.render(scene, Pose(x, y, heading, 1.0), robot=1, step=vertex)
        poses[ref] = (float(x), float(y), float(heading))
    mosaic = render_mosaic(
        frames, poses, scales={1: 1.0}, scene_size_px=(scene.shape[1], scene.shape[0]), zoom=1.0
    )
    covered = mosaic > 0
    assert covered.sum() > 0.8 * 3 * 64 * 64  # three footprints, little overlap
    difference = np.abs(mosaic.astype(float) - scene.astype(float))[covered]
    assert np.median(difference) < 2.0
    # a tile lands at its pose: the centre pixel of the rotated frame is the pose's pixel
    assert abs(int(mosaic[400, 420]) - int(scene[400, 420])) < 4
    assert not covered[10, 10] and not covered[600, 780 - 1]
    assert mosaic.shape == scene.shape

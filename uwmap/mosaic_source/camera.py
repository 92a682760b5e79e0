"""The downward camera: a square grey frame cut from the scene at a robot's pose, plus what a
real camera adds (blur, vignetting, uneven light, sensor noise).

World frame and the pixel-to-world formula: ``uwmap.common.frames`` (origin at the CENTRE
of the top-left pixel, OpenCV's convention, so no half-pixel shifts anywhere). Heading as in
``paths.py``: radians from +x towards +y. The frame's +u axis points along the heading
(the direction of travel) and the frame centre is exactly the pose's (x, y). ``s`` is the
footprint's scale: the frame covers ``N * s`` world pixels (altitude 1.0 = frame_px).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from uwmap.common import frames
from uwmap.mission.model import CameraConfig
from uwmap.mission.paths import Pose


def frame_to_world(pose: Pose, frame_px: int) -> np.ndarray:
    """The 2x3 affine matrix taking frame pixel (u, v, 1) to world (x, y): the formula above."""
    return frames.frame_to_world(pose.x_px, pose.y_px, pose.heading_rad, pose.scale, frame_px)


class Camera:
    """Renders frames; every imperfection is off at 0 and seeded, so frames repeat."""

    def __init__(
        self,
        *,
        frame_px: int,
        noise_std_dn: float = 0.0,
        blur_sigma_px: float = 0.0,
        vignetting: float = 0.0,
        light_gradient: float = 0.0,
        seed: int = 0,
    ) -> None:
        self.frame_px = frame_px
        self.noise_std_dn = noise_std_dn
        self.blur_sigma_px = blur_sigma_px
        self.vignetting = vignetting
        self.light_gradient = light_gradient
        self.seed = seed
        self._gains: dict[int, np.ndarray] = {}

    def gain(self, robot: int) -> np.ndarray:
        """Light reaching each pixel relative to the centre: vignetting times a gradient whose
        direction is fixed on each robot (its lamp), so it moves with the frame."""
        if robot not in self._gains:
            n, c = self.frame_px, (self.frame_px - 1) / 2
            v, u = np.mgrid[0:n, 0:n].astype(np.float32) - np.float32(c)
            r2 = (u * u + v * v) / np.float32(2 * c * c)  # 1 at the corners
            gain = 1 - np.float32(self.vignetting) * r2
            angle = np.random.default_rng([self.seed, robot, 0xA11]).uniform(0, 2 * math.pi)
            along = (u * math.cos(angle) + v * math.sin(angle)) / np.float32(2 * c)
            gain *= 1 + np.float32(self.light_gradient) * along  # edge to edge: light_gradient
            self._gains[robot] = gain
        return self._gains[robot]

    def render(self, scene: np.ndarray, pose: Pose, *, robot: int, step: int) -> np.ndarray:
        """The uint8 frame of ``robot`` at ``step`` seen from ``pose``."""
        n = self.frame_px
        m = frame_to_world(pose, n)
        # cut the footprint's bounding box (+ margin) so the warp works on a small float copy
        reach = 0.5 * n * pose.scale * math.sqrt(2) + 3
        x0, y0 = max(int(pose.x_px - reach), 0), max(int(pose.y_px - reach), 0)
        x1 = min(int(pose.x_px + reach) + 2, scene.shape[1])
        y1 = min(int(pose.y_px + reach) + 2, scene.shape[0])
        patch = scene[y0:y1, x0:x1].astype(np.float32)
        if pose.scale > 1.0:  # higher than nominal: low-pass before sampling, against aliasing
            cv2.GaussianBlur(patch, (0, 0), 0.5 * math.sqrt(pose.scale**2 - 1), dst=patch)
        m[:, 2] -= (x0, y0)
        # OpenCV quantises sample positions to 1/32 px: an unbiased error below 0.016 px
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        frame = cv2.warpAffine(patch, m, (n, n), flags=flags, borderMode=cv2.BORDER_REFLECT)
        if self.blur_sigma_px > 0:
            cv2.GaussianBlur(frame, (0, 0), self.blur_sigma_px, dst=frame)
        if self.vignetting > 0 or self.light_gradient > 0:
            frame *= self.gain(robot)
        if self.noise_std_dn > 0:
            rng = np.random.default_rng([self.seed, robot, step])
            frame += np.float32(self.noise_std_dn) * rng.standard_normal((n, n), np.float32)
        frame += np.float32(0.5)
        return np.clip(frame, 0, 255, out=frame).astype(np.uint8)


def camera_from_config(config: CameraConfig) -> Camera:
    """The mission's camera."""
    return Camera(
        frame_px=config.frame_px,
        noise_std_dn=config.noise_std_dn,
        blur_sigma_px=config.blur_sigma_px,
        vignetting=config.vignetting,
        light_gradient=config.light_gradient,
        seed=config.seed,
    )

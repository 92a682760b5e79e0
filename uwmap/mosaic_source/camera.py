"""The downward camera: a square grey frame cut from the scene at a robot's pose, plus what a
real camera adds (blur, vignetting, uneven light, sensor noise) and, as mission options, what
a real survey camera under water adds (docs/world.md): a tilted view (a homography of the
floor), lamps, water, marine snow, motion blur, a sensor with shot and read noise, and
auto-exposure.

World frame and the pixel-to-world formula: ``uwmap.common.frames`` (origin at the CENTRE
of the top-left pixel, OpenCV's convention, so no half-pixel shifts anywhere). Heading as in
``paths.py``: radians from +x towards +y. The frame's +u axis points along the heading
(the direction of travel) and the frame centre is exactly the pose's (x, y), tilted or not.
``s`` is the footprint's scale: the frame covers ``N * s`` world pixels (altitude 1.0 =
frame_px), 1 world pixel = 1 frame pixel at the nominal altitude.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from uwmap.common import frames
from uwmap.mission.model import (
    AutoExposureConfig,
    CameraConfig,
    SensorConfig,
    VehicleConfig,
)
from uwmap.mission.paths import Pose
from uwmap.mosaic_source.optics import Optics

_SNOW, _SHOT = 0x5A0, 0x5E5  # generator tags beside (seed, robot, step)


def frame_to_world(pose: Pose, frame_px: int) -> np.ndarray:
    """The 2x3 affine matrix taking frame pixel (u, v, 1) to world (x, y): the formula above."""
    return frames.frame_to_world(pose.x_px, pose.y_px, pose.heading_rad, pose.scale, frame_px)


@dataclass
class _Exposure:
    """One robot's auto-exposure: the gain each step was taken with, and the next one."""

    used: dict[int, float] = field(default_factory=dict)
    last_step: int = -1
    next_gain: float = 1.0


class Camera:
    """Renders frames; every imperfection is off at 0 (or None) and seeded, so frames repeat.
    With auto-exposure a robot's gain depends on its frames before: render them in step
    order (a step rendered again is rendered with the gain it had)."""

    def __init__(
        self,
        *,
        frame_px: int,
        noise_std_dn: float = 0.0,
        blur_sigma_px: float = 0.0,
        vignetting: float = 0.0,
        light_gradient: float = 0.0,
        seed: int = 0,
        optics: Optics | None = None,
        sensor: SensorConfig | None = None,
        auto_exposure: AutoExposureConfig | None = None,
        exposure_steps: float = 0.0,
        focal_length_px: float | None = None,
    ) -> None:
        self.frame_px = frame_px
        self.noise_std_dn = noise_std_dn
        self.blur_sigma_px = blur_sigma_px
        self.vignetting = vignetting
        self.light_gradient = light_gradient
        self.seed = seed
        self._gains: dict[int, np.ndarray] = {}
        self.optics = optics
        self.sensor = sensor
        self.auto_exposure = auto_exposure
        self.exposure_steps = exposure_steps  # exposure time / step time
        self.focal_length_px = focal_length_px or frames.focal_px(frame_px, 60.0)
        # any of the realistic options: the frame is light through a sensor (``_expose``)
        self.physical = exposure_steps > 0 or any(
            part is not None for part in (optics, sensor, auto_exposure)
        )
        if sensor is not None:
            self._e_per_dn = sensor.gain_e_per_dn or sensor.white_e / 255.0
            self._dn_per_light = sensor.white_e / self._e_per_dn
        else:
            self._dn_per_light = 255.0
        self._exposures: dict[int, _Exposure] = {}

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

    def render(
        self,
        scene: np.ndarray,
        pose: Pose,
        *,
        robot: int,
        step: int,
        roll_rad: float = 0.0,
        pitch_rad: float = 0.0,
        velocity_px: tuple[float, float] = (0.0, 0.0),
    ) -> np.ndarray:
        """The uint8 frame of ``robot`` at ``step`` seen from ``pose`` (the point where the
        optical axis meets the floor), tilted by roll and pitch, moving at ``velocity_px``
        world pixels per step (for motion blur)."""
        n = self.frame_px
        vx, vy = velocity_px
        smear = (vx * self.exposure_steps, vy * self.exposure_steps)  # world px while exposed
        frame = self._floor(scene, pose, roll_rad, pitch_rad, smear)
        if self.blur_sigma_px > 0:
            cv2.GaussianBlur(frame, (0, 0), self.blur_sigma_px, dst=frame)
        if self.physical:
            return self._expose(frame, pose, robot, step, roll_rad, pitch_rad)
        if self.vignetting > 0 or self.light_gradient > 0:
            frame *= self.gain(robot)
        if self.noise_std_dn > 0:
            rng = np.random.default_rng([self.seed, robot, step])
            frame += np.float32(self.noise_std_dn) * rng.standard_normal((n, n), np.float32)
        frame += np.float32(0.5)
        return np.clip(frame, 0, 255, out=frame).astype(np.uint8)

    def _floor(
        self,
        scene: np.ndarray,
        pose: Pose,
        roll: float,
        pitch: float,
        smear: tuple[float, float] = (0.0, 0.0),
    ) -> np.ndarray:
        """The floor as the frame sees it, float32 grey levels: an affine warp when level, a
        homography when tilted. Moving by ``smear`` world pixels while exposed, it is the
        mean of views taken along that line (motion blur: the scene as sampled, shifted,
        so a sub-pixel smear is not blurred by any interpolation on top)."""
        n = self.frame_px
        length = math.hypot(*smear)  # world px
        views = 1 if length < 1e-3 else min(max(3, math.ceil(2 * length / pose.scale) + 1), 16)
        tilted = roll != 0 or pitch != 0
        if tilted:
            m = frames.floor_homography(
                pose.x_px,
                pose.y_px,
                pose.heading_rad,
                pose.scale,
                n,
                roll_rad=roll,
                pitch_rad=pitch,
                focal_length_px=self.focal_length_px,
            )
            seen = m @ np.array([[0, n - 1, n - 1, 0], [0, 0, n - 1, n - 1], [1, 1, 1, 1]])
            xs, ys = seen[0] / seen[2], seen[1] / seen[2]
            margin = 0.5 * length
            x0, y0 = max(int(xs.min() - margin) - 3, 0), max(int(ys.min() - margin) - 3, 0)
            x1 = min(int(xs.max() + margin) + 5, scene.shape[1])
            y1 = min(int(ys.max() + margin) + 5, scene.shape[0])
        else:
            m = frame_to_world(pose, n)
            # cut the footprint's bounding box (+ margin) so the warp works on a small copy
            reach = 0.5 * n * pose.scale * math.sqrt(2) + 3
            if views > 1:
                reach += 0.5 * length
            x0, y0 = max(int(pose.x_px - reach), 0), max(int(pose.y_px - reach), 0)
            x1 = min(int(pose.x_px + reach) + 2, scene.shape[1])
            y1 = min(int(pose.y_px + reach) + 2, scene.shape[0])
        patch = scene[y0:y1, x0:x1].astype(np.float32)
        if pose.scale > 1.0:  # higher than nominal: low-pass before sampling, against aliasing
            cv2.GaussianBlur(patch, (0, 0), 0.5 * math.sqrt(pose.scale**2 - 1), dst=patch)
        if not tilted:
            m = np.vstack([m, [0.0, 0.0, 1.0]])
        m = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]]) @ m

        def warp(matrix: np.ndarray) -> np.ndarray:
            # OpenCV quantises sample positions to 1/32 px: an unbiased error below 0.016 px
            flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
            if tilted:
                return cv2.warpPerspective(
                    patch, matrix, (n, n), flags=flags, borderMode=cv2.BORDER_REFLECT
                )
            return cv2.warpAffine(
                patch, matrix[:2], (n, n), flags=flags, borderMode=cv2.BORDER_REFLECT
            )

        if views == 1:
            return warp(m)
        frame = np.zeros((n, n), np.float32)
        for k in range(views):  # midpoints of equal parts of the exposure
            t = (k + 0.5) / views - 0.5
            frame += warp(
                np.array([[1.0, 0.0, t * smear[0]], [0.0, 1.0, t * smear[1]], [0, 0, 1]]) @ m
            )
        frame *= np.float32(1 / views)
        return frame

    def _expose(
        self,
        floor: np.ndarray,
        pose: Pose,
        robot: int,
        step: int,
        roll: float,
        pitch: float,
    ) -> np.ndarray:
        """The floor (grey levels as reflectance) lit, through the water, snow, lens, sensor
        and exposure, as 8 bits."""
        n = self.frame_px
        light = floor
        optics = self.optics
        if optics is not None:
            lamps, veil, sigma = optics.light(pose.scale, roll, pitch)
            if sigma > 0.05:  # forward scatter
                cv2.GaussianBlur(light, (0, 0), sigma, dst=light)
            light *= np.float32(1 / 255)
            if lamps is not None:
                light *= lamps
            if veil is not None:
                light += veil
            optics.add_snow(light, np.random.default_rng([self.seed, robot, step, _SNOW]))
            if optics.cos4 is not None:
                light *= optics.cos4
        else:
            light *= np.float32(1 / 255)
        if self.vignetting > 0 or self.light_gradient > 0:
            light *= self.gain(robot)
        gain, advance = self._gain_for(robot, step, light)
        if self.sensor is not None:
            sensor = self.sensor
            electrons = light * np.float32(sensor.white_e)
            np.minimum(electrons, np.float32(sensor.full_well_e), out=electrons)
            rng = np.random.default_rng([self.seed, robot, step, _SHOT])
            std = np.sqrt(electrons + np.float32(sensor.read_noise_e**2))
            electrons += std * rng.standard_normal((n, n), np.float32)
            np.minimum(electrons, np.float32(sensor.full_well_e), out=electrons)
            frame = electrons * np.float32(gain / self._e_per_dn)
        else:
            frame = light * np.float32(255.0 * gain)
        if self.noise_std_dn > 0:
            rng = np.random.default_rng([self.seed, robot, step])
            frame += np.float32(self.noise_std_dn) * rng.standard_normal((n, n), np.float32)
        frame += np.float32(0.5)
        np.clip(frame, 0, 255, out=frame)
        if advance:
            self._advance(robot, step, gain, float(frame.mean()) - 0.5)
        return frame.astype(np.uint8)

    def _gain_for(self, robot: int, step: int, light: np.ndarray) -> tuple[float, bool]:
        """The exposure gain for this frame (1 = the fixed exposure) and whether this frame
        moves the robot's auto-exposure on: a step seen before keeps its gain, the next one
        takes the gain the frame before asked for, the first is metered on its own light."""
        ae = self.auto_exposure
        if ae is None:
            return 1.0, False
        state = self._exposures.get(robot)
        if state is not None and step in state.used:
            return state.used[step], False
        if state is not None and step > state.last_step:
            return state.next_gain, True
        expected = self._dn_per_light * float(light.mean())
        metered = ae.target_dn / max(expected, 1e-6)
        return min(max(metered, ae.min_gain), ae.max_gain), state is None

    def _advance(self, robot: int, step: int, gain: float, mean_dn: float) -> None:
        ae = self.auto_exposure
        assert ae is not None
        state = self._exposures.setdefault(robot, _Exposure())
        state.used[step] = gain
        state.last_step = step
        wanted = gain * (ae.target_dn / max(mean_dn, 1.0)) ** ae.rate
        state.next_gain = min(max(wanted, ae.min_gain), ae.max_gain)


def camera_from_config(
    config: CameraConfig, vehicle: VehicleConfig | None = None, *, step_s: float = 1.0
) -> Camera:
    """The mission's camera on its vehicle (default: the nominal one); ``step_s`` is the
    mission time of a step, which turns the exposure time into a share of a step's travel."""
    vehicle = vehicle or VehicleConfig()
    lit = bool(config.lamps) or config.lens_cos4
    optics = Optics(config, vehicle) if lit or config.water or config.snow else None
    return Camera(
        frame_px=config.frame_px,
        noise_std_dn=config.noise_std_dn,
        blur_sigma_px=config.blur_sigma_px,
        vignetting=config.vignetting,
        light_gradient=config.light_gradient,
        seed=config.seed,
        optics=optics,
        sensor=config.sensor,
        auto_exposure=config.auto_exposure,
        exposure_steps=config.exposure_ms / 1000.0 / step_s,
        focal_length_px=frames.focal_px(config.frame_px, vehicle.opening_deg),
    )

"""Own frames made fit for registration, as mosaicking pipelines do before they register.

A camera that carries its own lamps sees the floor through a pattern that stays put in the
frame while the floor moves: the lamp's beam and the lens's fall-off multiply the floor, the
lit water in front of the lens adds a veil, and the auto-exposure scales it all from frame
to frame. Anything fixed in the frame pulls phase correlation towards zero shift. Marine
snow (bright, out-of-focus specks near the lens, new in every frame) and saturated pixels
are not the floor at all: in a dim, low-contrast frame they take over the band-passed
spectrum.

``FrameConditioner`` learns the fixed part from the robot's own frames and removes it:

- each frame is brought to a common exposure first: as the learnt mean pattern (veil plus
  lit floor) times a gain, plus the learnt floor pattern times an offset (this frame's
  floor brighter or darker than the average one); a median would not do, as it would
  scale the fixed veil with the floor's brightness and leave part of it in the frame;
- specks are found by a white top-hat (bright and small against their surroundings) far
  above the frame's own top-hat spread, saturated pixels by their value; both are grown by
  a margin and filled from their surroundings (normalised convolution), so that they are
  flat, featureless patches after the band-pass;
- every pixel's mean and spread over the frames seen so far (masked pixels left out) give
  the veil and the lamp's gain: the floor moves, so its texture averages out and what is
  left is the pattern. The spread holds the pixel noise too, which is what the dim corners
  mostly show; the noise's share is learnt from each pixel's difference to its neighbours
  (white noise has most of its power there, the floor little), and the frame is flattened
  to (value - mean) / the floor's own spread. So the floor has the same contrast all over
  the frame: a contrast that changed across the frame would differ between two frames at
  the same floor point, which biases a least-squares registration (on the realistic
  mission by about -0.1 px along track and +2 mrad of rotation a step). Until enough
  frames are in, the frame's own smooth background and local spread stand in, weighted by
  how many frames the learnt statistics hold.

The output is a uint8 frame at mid-grey with the raw frame's own contrast (so that its JPEG
costs about what the raw frame's would): what is registered, kept and sent to the peers
(they do not know this robot's lamps).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

SATURATED_DN = 250  # at or above: the sensor clipped
SPECK_KERNEL_PX = 9  # top-hat opening: specks up to about this diameter
SPECK_SPREADS = 8.0  # a speck stands this many robust spreads above the top-hat's median
SPECK_MIN_DN = 12.0  # ... and at least this much (a flat frame's spread is near zero)
MASK_MARGIN_PX = 2  # the out-of-focus rim around a speck
FILL_SIGMA_PX = 3.0
# The learnt pattern is smoothed only a little: a lamp and a lens fall off steeply towards
# the corners, and a smoother pattern left part of that in the frame (realistic mission,
# robot 2: 6 px gave -0.12 px along track and +2.0 mrad a step, 1 px -0.007 px and +1.0).
PATTERN_SIGMA_PX = 1.0
LOCAL_SIGMA_PX = 12.0  # the stand-in before enough frames are in
FRAMES_TO_TRUST = 20  # learnt statistics weigh n / (n + this) against the stand-in
MEMORY_FRAMES = 400  # the pattern follows slow changes (altitude, water) over this many
# Flattening lifts the noise of the dim corners to the centre's level: a light low-pass
# takes the pixel noise back down (bench/registration.py --only-realistic: the realistic
# mission's consecutive frames trusted 96.6% -> 100%, murky's 8.5% -> 33%).
DENOISE_SIGMA_PX = 1.0
OUTPUT_MEAN_DN = 128.0
MIN_SPREAD = 1e-3
NOISE_SIGMA_PX = 1.0  # the high-pass that measures the pixel noise: f - blur(f, this)
MIN_FLOOR_SHARE = 0.05  # of a pixel's variance at least taken as the floor's (caps the gain)


def _high_pass_noise_gain(sigma: float) -> float:
    """The variance of white noise of unit variance after f - blur(f, sigma) (OpenCV's
    kernel), which turns the measured high-pass variance into the noise's."""
    impulse = np.zeros((33, 33), np.float32)
    impulse[16, 16] = 1.0
    response = impulse - cv2.GaussianBlur(impulse, (0, 0), sigma)
    return float((response**2).sum())


HIGH_PASS_NOISE_GAIN = _high_pass_noise_gain(NOISE_SIGMA_PX)


@dataclass
class ConditionerCounters:
    frames: int = 0
    masked_px: int = 0  # pixels filled (specks and saturation), summed over frames
    saturated_px: int = 0
    dark_frames: int = 0  # frames with nothing above the noise: passed through unflattened


class FrameConditioner:
    """Learns and removes the fixed pattern of one camera's frames; masks specks."""

    def __init__(self, shape: tuple[int, int]) -> None:
        self.shape = tuple(shape)
        self._count = np.zeros(self.shape, np.float32)  # unmasked frames per pixel
        self._mean = np.zeros(self.shape, np.float32)
        self._mean_sq = np.zeros(self.shape, np.float32)
        self._high_sq = np.zeros(self.shape, np.float32)  # mean squared high-pass
        self._kernel = cv2.getStructuringElement(
            cv2.MORPH_ELLIPSE, (SPECK_KERNEL_PX, SPECK_KERNEL_PX)
        )
        self._grow = cv2.getStructuringElement(
            cv2.MORPH_ELLIPSE, (2 * MASK_MARGIN_PX + 1, 2 * MASK_MARGIN_PX + 1)
        )
        self.counters = ConditionerCounters()

    def mask(self, image: np.ndarray) -> np.ndarray:
        """The pixels that are not the floor: specks and saturation, grown by a margin."""
        tophat = cv2.morphologyEx(image, cv2.MORPH_TOPHAT, self._kernel).astype(np.float32)
        median = float(np.median(tophat))
        spread = 1.4826 * float(np.median(np.abs(tophat - median)))
        threshold = median + max(SPECK_SPREADS * spread, SPECK_MIN_DN)
        bad = (tophat > threshold) | (image >= SATURATED_DN)
        if not bad.any():
            return bad
        return cv2.dilate(bad.view(np.uint8), self._grow).astype(bool)

    def condition(self, image: np.ndarray) -> np.ndarray:
        """The frame flattened and masked, uint8 of the same shape."""
        if image.shape != self.shape or image.dtype != np.uint8:
            raise ValueError(f"need a uint8 frame of {self.shape}, got {image.dtype} {image.shape}")
        self.counters.frames += 1
        bad = self.mask(image)
        good = ~bad
        self.counters.masked_px += int(bad.sum())
        self.counters.saturated_px += int((image >= SATURATED_DN).sum())
        f = image.astype(np.float32)
        median = float(np.median(f[good])) if good.any() else 0.0
        contrast = float(f[good].std()) if good.any() else 0.0
        if median < 1.0:
            self.counters.dark_frames += 1
            return image.copy()
        if bad.any():
            f = _fill(f, good)
        level, offset = self._exposure(f, good, median)
        f *= np.float32(1.0 / level)
        high = f - cv2.GaussianBlur(f, (0, 0), NOISE_SIGMA_PX)
        self._learn(f, high, good)
        mean, spread = self._pattern(f, high, offset)
        z = cv2.GaussianBlur((f - mean) / spread, (0, 0), DENOISE_SIGMA_PX)
        out = z * np.float32(contrast) + np.float32(OUTPUT_MEAN_DN + 0.5)
        return np.clip(out, 0, 255).astype(np.uint8)

    def _learn(self, f: np.ndarray, high: np.ndarray, good: np.ndarray) -> None:
        weight = good.astype(np.float32)
        self._count += weight
        rate = weight / np.maximum(np.minimum(self._count, MEMORY_FRAMES), 1.0)
        self._mean += rate * (f - self._mean)
        self._mean_sq += rate * (f * f - self._mean_sq)
        self._high_sq += rate * (high * high - self._high_sq)

    def _learnt(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The learnt mean, variance and high-pass (noise) variance, smoothed."""
        mean = cv2.GaussianBlur(self._mean, (0, 0), PATTERN_SIGMA_PX)
        var = cv2.GaussianBlur(self._mean_sq, (0, 0), PATTERN_SIGMA_PX) - mean * mean
        noise = cv2.GaussianBlur(self._high_sq, (0, 0), PATTERN_SIGMA_PX)
        return mean, np.maximum(var, 0), noise * np.float32(1 / HIGH_PASS_NOISE_GAIN)

    def _exposure(
        self, f: np.ndarray, good: np.ndarray, median: float
    ) -> tuple[float, np.ndarray | None]:
        """(gain, floor offset): ``f`` ~ gain * (mean pattern + offset), the offset a
        multiple of the floor's spread pattern; the median and no offset while nothing is
        learnt yet, or when the fit makes no sense."""
        if float(self._count.min()) < 2:
            return median, None
        mean, var, noise = self._learnt()
        floor = np.sqrt(_floor_variance(var, noise))
        a = np.stack([mean[good], floor[good]], axis=1).astype(np.float64)
        try:
            (gain, shift), *_ = np.linalg.lstsq(a, f[good].astype(np.float64), rcond=None)
        except np.linalg.LinAlgError:
            return median, None
        if not (np.isfinite(gain) and np.isfinite(shift)) or gain <= 0.05 * median / max(
            float(mean.mean()), 1e-6
        ):
            return median, None
        return float(gain), floor * np.float32(shift / gain)

    def _pattern(
        self, f: np.ndarray, high: np.ndarray, offset: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Mean and the floor's spread to flatten ``f`` with: the learnt ones (the mean
        moved by this frame's floor ``offset``), blended with the frame's own smooth
        background while few frames are in."""
        learnt_mean, learnt_var, learnt_noise = self._learnt()
        if offset is not None:
            learnt_mean = learnt_mean + offset
        local_mean = cv2.GaussianBlur(f, (0, 0), LOCAL_SIGMA_PX)
        local_var = cv2.GaussianBlur((f - local_mean) ** 2, (0, 0), LOCAL_SIGMA_PX)
        local_noise = cv2.GaussianBlur(high * high, (0, 0), LOCAL_SIGMA_PX)
        # the pixel with the fewest frames decides, so the blend is smooth across the frame
        n = float(self._count.min())
        w = np.float32(n / (n + FRAMES_TO_TRUST)) if n > 1 else np.float32(0.0)
        mean = w * learnt_mean + (1 - w) * local_mean
        var = w * learnt_var + (1 - w) * local_var
        local_noise *= np.float32(1 / HIGH_PASS_NOISE_GAIN)
        noise = w * learnt_noise + (1 - w) * local_noise
        return mean, np.sqrt(np.maximum(_floor_variance(var, noise), MIN_SPREAD**2))


def _floor_variance(var: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """The floor's own variance: a pixel's less its noise's, at least ``MIN_FLOOR_SHARE``
    of it (which caps the gain in the noisiest corners)."""
    return np.maximum(var - noise, np.float32(MIN_FLOOR_SHARE) * var)


def _fill(f: np.ndarray, good: np.ndarray) -> np.ndarray:
    """``f`` with the pixels outside ``good`` replaced by their good surroundings' mean
    (normalised convolution; a wider one where a patch is too big for the first)."""
    weight = good.astype(np.float32)
    out = f.copy()
    for sigma in (FILL_SIGMA_PX, 4 * FILL_SIGMA_PX):
        num = cv2.GaussianBlur(out * weight, (0, 0), sigma)
        den = cv2.GaussianBlur(weight, (0, 0), sigma)
        hole = ~good & (den > 1e-3)
        out[hole] = num[hole] / den[hole]
        weight = weight.copy()
        weight[hole] = 1.0
        good = weight > 0
        if good.all():
            break
    out[~good] = float(out[good].mean()) if good.any() else 0.0
    return out

"""Validation and one-off preparation of a frame for `registration.register`.

Everything a frame contributes to any registration (band-passed image at full and half
resolution, whitened spectrum at quarter resolution, the angle spectrum of its log-polar
magnitude, the band that carries signal) is computed here once, so that a frame registered
against its predecessor, loop candidates and received images pays for it once. What only some
registrations need is computed on first use: the log-polar spectrum (the rotation search,
which a guided registration skips) and the half-resolution spectrum (the fallback search).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import cv2
import numpy as np
import scipy.fft as sfft

import uwmap.robot_agent.registration.spectral as spectral
from uwmap.common.errors import UwmapError

MIN_SIDE_PX = 32
# Signal band: rings whose (band-pass corrected) power is above BAND_SNR times the noise floor,
# the floor being the median power of the rings in the outer part of the spectrum: the band is
# chosen from each frame's own spectrum (sand carries little beyond radius ~20 of 64).
BAND_SNR = 30.0
BAND_FLOOR_RINGS = (0.6, 0.95)  # fraction of the short side's Nyquist radius
BAND_MIN_RADIUS = 8.0


class RegistrationInputError(UwmapError, ValueError):
    """A frame cannot be registered. ``reason`` is a short stable tag to count by."""

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason}: {detail}" if detail else reason)


@dataclass(frozen=True, eq=False)
class PreparedFrame:
    """A frame's band-passed image, spectra and log-polar magnitude, computed once.

    Build it with `prepare_frame`; register it against as many frames as needed. Treat the
    arrays as read-only.
    """

    shape: tuple[int, int]
    featureless: bool  # constant image: every match against it is rejected
    band_radius: float  # highest ring carrying signal, in frequency bins of the short side
    image: np.ndarray = field(repr=False)  # band-passed, zero mean, unit std, float32
    half: np.ndarray = field(repr=False)  # `image` at half resolution
    quarter_windowed: np.ndarray = field(repr=False)  # `image` at quarter res., windowed
    quarter_spectrum: np.ndarray = field(repr=False)  # whitened rfft2 of `quarter_windowed`
    magnitude: np.ndarray = field(repr=False)  # |rfft2| of the round-windowed `image`

    # Computed on first use (cached_property writes the instance __dict__, so it works on a
    # frozen dataclass).
    @cached_property
    def lp_spectrum(self) -> np.ndarray:
        """(log-radius, angle frequency) spectrum of the log-polar magnitude: the rotation
        search's input (`search.rotation_scale_surface`)."""
        geo = spectral.geometry(self.shape)
        lp = spectral.log_polar(self.magnitude, geo)
        # Normalise each radius (row), then weight it by sqrt(radius): a ring holds a number
        # of independent bins proportional to its radius, so in the product of two frames
        # each ring votes for the rotation in proportion to its information. This also stands
        # in for the high-pass emphasis filter of the textbook method.
        lp -= lp.mean(axis=1, keepdims=True)
        norm = np.sqrt(np.einsum("ij,ij->i", lp, lp) / lp.shape[1]) + 1e-12
        lp *= (geo.lp_radii_sqrt / norm).astype(np.float32)[:, None]
        return sfft.rfft(lp, axis=1, workers=1)

    @cached_property
    def half_windowed(self) -> np.ndarray:
        """`half` times its phase-correlation window."""
        return self.half * spectral.geometry(self.half.shape).pc_window

    @cached_property
    def half_spectrum(self) -> np.ndarray:
        """Whitened rfft2 of `half_windowed`."""
        return spectral.whiten(spectral.rfft2(self.half_windowed))


def _validate(image: object, expected_shape: tuple[int, int] | None) -> np.ndarray:
    if not isinstance(image, np.ndarray):
        raise RegistrationInputError("not_an_array", type(image).__name__)
    if image.ndim != 2:
        raise RegistrationInputError("wrong_shape", f"need a 2-D grey image, got {image.shape}")
    if image.dtype.kind not in "uif" or image.dtype.itemsize > 8:
        raise RegistrationInputError("wrong_dtype", f"need integer or float, got {image.dtype}")
    if min(image.shape) < MIN_SIDE_PX:
        raise RegistrationInputError("too_small", f"{image.shape} < {MIN_SIDE_PX} px")
    if expected_shape is not None and tuple(image.shape) != tuple(expected_shape):
        raise RegistrationInputError("wrong_shape", f"{image.shape} != {tuple(expected_shape)}")
    f = image.astype(np.float32)
    # The sum is a cheap first test; only a non-finite sum needs the full one.
    if image.dtype.kind == "f" and not np.isfinite(f.sum()) and not np.isfinite(f).all():
        raise RegistrationInputError("non_finite", "image holds NaN or infinity")
    return f


def _smooth_background(img: np.ndarray) -> np.ndarray:
    """The uneven light: a Gaussian blur of sigma BANDPASS_SIGMA_HIGH_PX cut at 1.5 sigma.

    Cut short because a full 49-tap blur would dominate `prepare_frame`; it must stay a
    convolution (shift-invariant), or it would bias the refinement.
    """
    sigma = spectral.BANDPASS_SIGMA_HIGH_PX
    size = 2 * int(1.5 * sigma) + 1
    return cv2.GaussianBlur(img, (size, size), sigma)


def _signal_band(power: np.ndarray, geo: spectral.Geometry) -> float:
    """Highest ring whose power, corrected for the band-pass, stands above the noise floor."""
    ring_power = np.bincount(geo.ring_index, power.ravel(), minlength=geo.ring_count.size)
    ring_power = ring_power / geo.ring_count / geo.ring_gain
    nyq = min(geo.shape) / 2
    lo, hi = (int(x * nyq) for x in BAND_FLOOR_RINGS)
    outer = np.sort(ring_power[lo:hi])
    floor = float(outer[outer.size // 2]) + 1e-30
    strong = np.flatnonzero(ring_power[: int(nyq)] > BAND_SNR * floor)
    band = float(strong.max()) if strong.size else BAND_MIN_RADIUS
    return min(max(band, BAND_MIN_RADIUS), float(geo.lp_radii[-1]))


def prepare_frame(
    image: np.ndarray, *, expected_shape: tuple[int, int] | None = None
) -> PreparedFrame:
    """Validate a grey frame and compute everything `register` needs from it, once.

    Accepts any 2-D integer or float array of at least 32x32 px (tuned for 128x128). Raises
    RegistrationInputError (a ValueError) with `reason` not_an_array, wrong_shape (not 2-D or
    not `expected_shape`), wrong_dtype, too_small or non_finite. A constant image is accepted
    and marked featureless: every registration against it comes back untrusted.
    """
    f = _validate(image, expected_shape)
    rows, cols = f.shape
    geo = spectral.geometry((rows, cols))
    half_geo = spectral.geometry(geo.half_shape)
    q_geo = spectral.geometry(half_geo.half_shape)

    # Band-pass, then normalise so that every threshold is independent of contrast.
    low = cv2.GaussianBlur(f, (0, 0), spectral.BANDPASS_SIGMA_LOW_PX)
    g = low - _smooth_background(low)
    mean, std = (float(x.ravel()[0]) for x in cv2.meanStdDev(g))
    featureless = not std > 1e-4 * max(1.0, float(np.abs(f).max()))
    g = (g - np.float32(mean)) * np.float32(1.0 / std) if not featureless else np.zeros_like(g)

    # Magnitude spectrum of the round-windowed frame: its rings give the signal band, its
    # log-polar resampling the rotation search (`lp_spectrum`).
    spec = spectral.rfft2(g * geo.window)
    power = spec.real**2 + spec.imag**2

    half = cv2.resize(g, half_geo.shape[::-1], interpolation=cv2.INTER_AREA)
    quarter = cv2.resize(half, q_geo.shape[::-1], interpolation=cv2.INTER_AREA)
    quarter_windowed = quarter * q_geo.pc_window
    return PreparedFrame(
        shape=(rows, cols),
        featureless=featureless,
        band_radius=_signal_band(power, geo),
        image=g,
        half=half,
        quarter_windowed=quarter_windowed,
        quarter_spectrum=spectral.whiten(spectral.rfft2(quarter_windowed)),
        magnitude=np.sqrt(power),
    )

"""Spectral building blocks of the Fourier-Mellin registration: per-shape geometry (windows,
log-polar sampling maps, frequency rings), whitened spectra and sub-pixel correlation peaks.

Pure numpy/scipy/OpenCV; every array that depends only on the frame shape is built once per
shape (lazily, on first use) and cached.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
import scipy.fft as sfft

# Log-polar grid of the magnitude spectrum. The magnitude of a real image is point-symmetric,
# so angles cover half a turn; that is the source of the 180-degree ambiguity.
N_ANGLES = 128  # 1.4 degrees per sample: the final angle comes from the refinement stage
N_RADII = 64
LP_RADIUS_MIN = 1.6  # in frequency bins of the shorter side; below it the window leaks
LP_RADIUS_MAX_FRACTION = 0.85  # of the shorter side's Nyquist radius
MAX_LOG_SCALE_SHIFT = 4  # log-radius samples each way (0.056 each at 128 px): scale 0.8..1.25
# Radial Tukey window: flat over the inner half of the inscribed circle, then a cosine taper.
# Round (not separable) so that its leakage does not pin the rotation to the pixel axes.
WINDOW_FLAT_FRACTION = 0.5
# Translation phase correlation windows each frame in its own frame before resampling it, so a
# square window with short tapers keeps most of the overlap (frames may overlap by only half).
PC_TAPER_FRACTION = 0.15  # of each side, at each end
# Band-pass applied to every frame first: the small Gaussian calms noise and JPEG blocks and
# keeps the bilinear resampling of the refinement unbiased; the large one removes uneven light.
BANDPASS_SIGMA_LOW_PX = 1.0
BANDPASS_SIGMA_HIGH_PX = 8.0


@dataclass(frozen=True, eq=False)
class Geometry:
    """Everything that depends only on a frame shape (rows, cols)."""

    shape: tuple[int, int]
    half_shape: tuple[int, int]
    window: np.ndarray  # float32 (H, W)
    pc_window: np.ndarray  # float32 (H, W): separable Tukey for translation phase correlation
    # Log-polar sampling maps (N_RADII, N_ANGLES) into the rfft2 magnitude (H, W//2+1) with
    # its rows rolled by lp_row_offset (negative row frequencies first), in OpenCV's
    # fixed-point form (remap would convert float maps on every call).
    lp_map_xy: np.ndarray
    lp_map_frac: np.ndarray
    lp_row_offset: int
    lp_log_step: float  # natural-log radius step between log-polar columns
    lp_radii: np.ndarray  # float64 (N_RADII,): radius of each column, in bins of the short side
    lp_radii_sqrt: np.ndarray  # its square root: the per-ring weight of the log-polar rows
    ring_index: np.ndarray  # int (H * (W//2+1),): integer radius of each rfft2 bin
    ring_count: np.ndarray  # float64: bins per ring
    ring_gain: np.ndarray  # float64: power gain of the band-pass on each ring
    half_band_weight_radius: np.ndarray  # float32 (H/2, W/4+1): radius of half-res rfft bins
    u: np.ndarray  # float32 (H, W): x - cx, centred pixel coordinates
    v: np.ndarray  # float32 (H, W): y - cy


def _radial_tukey(rows: int, cols: int) -> np.ndarray:
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float64)
    # Normalised so that the inscribed ellipse has radius 1.
    r = np.hypot((x - (cols - 1) / 2) / (cols / 2), (y - (rows - 1) / 2) / (rows / 2))
    a = WINDOW_FLAT_FRACTION
    w = np.where(r < a, 1.0, 0.5 * (1 + np.cos(np.pi * np.clip((r - a) / (1 - a), 0, 1))))
    return w.astype(np.float32)


def _tukey(n: int) -> np.ndarray:
    x = (np.arange(n) + 0.5) / n  # (0, 1)
    edge = np.minimum(x, 1 - x) / PC_TAPER_FRACTION
    return np.where(edge >= 1, 1.0, 0.5 * (1 - np.cos(np.pi * np.clip(edge, 0, 1))))


def _bin_radius(rows: int, cols: int, short: int) -> np.ndarray:
    """Radius of every rfft2 bin, in frequency bins of the shorter side (physical units)."""
    fy = sfft.fftfreq(rows)[:, None] * short
    fx = sfft.rfftfreq(cols)[None, :] * short
    return np.hypot(fy, fx)


@lru_cache(maxsize=8)
def geometry(shape: tuple[int, int]) -> Geometry:
    """Build (once per shape) the windows, log-polar maps and grids for frames of `shape`."""
    rows, cols = shape
    short = min(rows, cols)
    half = (rows // 2, cols // 2)

    # Log-polar samples at physical frequency r (bins of the short side) and angle theta in
    # [-pi/2, pi/2): kx = r cos(theta) >= 0 stays inside the rfft2 half-plane.
    r_max = LP_RADIUS_MAX_FRACTION * short / 2
    radii = np.exp(np.linspace(np.log(LP_RADIUS_MIN), np.log(r_max), N_RADII))
    theta = -np.pi / 2 + np.pi * np.arange(N_ANGLES) / N_ANGLES
    kx = np.cos(theta)[None, :] * radii[:, None] * (cols / short)
    # Negative row frequencies are read through BORDER_WRAP, so no fftshift is needed.
    row_offset = min(rows // 2, int(np.ceil(r_max * rows / short)) + 2)
    ky = np.sin(theta)[None, :] * radii[:, None] * (rows / short) + row_offset
    radius = _bin_radius(rows, cols, short)
    ring = np.rint(radius).astype(np.intp).ravel()
    counts = np.bincount(ring).astype(np.float64)

    f2 = (np.arange(counts.size) / short) ** 2 * 2 * np.pi**2  # 2 pi^2 f^2, f in cycles/px
    gain = np.exp(-f2 * BANDPASS_SIGMA_LOW_PX**2) * (1 - np.exp(-f2 * BANDPASS_SIGMA_HIGH_PX**2))
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float32)
    map_xy, map_frac = cv2.convertMaps(kx.astype(np.float32), ky.astype(np.float32), cv2.CV_16SC2)
    return Geometry(
        shape=(rows, cols),
        half_shape=half,
        window=_radial_tukey(rows, cols),
        pc_window=np.outer(_tukey(rows), _tukey(cols)).astype(np.float32),
        lp_map_xy=map_xy,
        lp_map_frac=map_frac,
        lp_row_offset=row_offset,
        lp_log_step=float(np.log(radii[1] / radii[0])),
        lp_radii=radii,
        lp_radii_sqrt=np.sqrt(radii),
        ring_index=ring,
        ring_count=np.maximum(counts, 1.0),
        ring_gain=np.maximum(gain**2, 1e-12),
        half_band_weight_radius=_bin_radius(*half, short / 2).astype(np.float32),
        u=x - np.float32((cols - 1) / 2),
        v=y - np.float32((rows - 1) / 2),
    )


def rfft2(a: np.ndarray) -> np.ndarray:
    """Real 2-D FFT on one thread (the robot agent owns the other cores)."""
    return sfft.rfft2(a, workers=1)


def whiten(spectrum: np.ndarray) -> np.ndarray:
    """Unit-magnitude spectrum (phase only): phase correlation's normalised cross-power."""
    gain = np.abs(spectrum)
    np.maximum(gain, np.float32(1e-30), out=gain)
    np.reciprocal(gain, out=gain)
    return spectrum * gain


def band_weight(radius: np.ndarray, r_max: float) -> np.ndarray:
    """Smooth low-pass weight: 1 up to r_max, Gaussian fall-off above (keeps the PC peak clean)."""
    over = np.maximum(radius - r_max, 0) / max(0.25 * r_max, 1.0)
    return np.exp(-0.5 * over * over).astype(np.float32)


def peak_1d_parabolic(ym: float, y0: float, yp: float) -> float:
    """Offset in [-0.5, 0.5] of a peak from its three samples (parabola through them)."""
    den = ym - 2 * y0 + yp
    return 0.0 if den >= 0 else min(0.5, max(-0.5, 0.5 * float(ym - yp) / float(den)))


def correlation_peak(surface: np.ndarray) -> tuple[float, float, float]:
    """Highest value of a periodic 2-D correlation surface and its sub-pixel (row, col) shift.

    Shifts are wrapped to [-n/2, n/2). A parabola per axis is enough here: the refinement stage
    removes the residual, this peak only has to start it inside its basin.
    """
    rows, cols = surface.shape
    i, j = np.unravel_index(int(np.argmax(surface)), surface.shape)
    peak = float(surface[i, j])
    di = peak_1d_parabolic(surface[i - 1, j], peak, surface[(i + 1) % rows, j])
    dj = peak_1d_parabolic(surface[i, j - 1], peak, surface[i, (j + 1) % cols])
    si = (i + rows // 2) % rows - rows // 2 + di
    sj = (j + cols // 2) % cols - cols // 2 + dj
    return peak, float(si), float(sj)


def log_polar(magnitude: np.ndarray, geo: Geometry) -> np.ndarray:
    """Sample an rfft2 magnitude (H, W//2+1) on the (log-radius, angle) grid."""
    k = geo.lp_row_offset
    # Rows -k..k-1 of the frequency plane, contiguous (cv2's BORDER_WRAP path is 4x slower).
    rolled = np.concatenate((magnitude[-k:], magnitude[:k]))
    return cv2.remap(
        rolled, geo.lp_map_xy, geo.lp_map_frac, cv2.INTER_LINEAR, None, cv2.BORDER_REPLICATE
    )

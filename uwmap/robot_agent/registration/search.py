"""The spectral stage: from two prepared frames to a starting similarity for the refinement.

Rotation and scale come from the correlation of the log-polar magnitudes, which cannot tell a
rotation from the same plus half a turn, and on soft sand often ranks a side lobe first
(90 and 180 degree ambiguities). So each of the strongest rotation peaks is tried
with and without half a turn by translation phase correlation, and the highest translation peak
decides. `exhaustive_start` is the fallback when that answer is not trusted.
"""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np
import scipy.fft as sfft

import uwmap.robot_agent.registration.spectral as spectral
from uwmap.common.frames import wrap_angle
from uwmap.robot_agent.registration.frame import PreparedFrame
from uwmap.robot_agent.registration.warp import sampling_affine

N_ROTATION_PEAKS = 3  # each tried at rot and rot + pi
EXHAUSTIVE_ROTATIONS_PER_HALF_TURN = 64  # fallback search: 2.8 degree steps, and + pi
EXHAUSTIVE_SCALES = (0.9, 1.0, 1.11)  # with the log-polar one; +-5% is inside the basin
EXHAUSTIVE_KEEP = 4  # fallback hypotheses re-scored at half resolution

IDENTITY_TOLERANCE_PX = 0.05  # quarter-res px: a guess this close to identity skips its warp

Start = tuple[float, float, float, float]  # dx_px, dy_px, rotation_rad, log-scale


def rotation_scale_surface(ref: PreparedFrame, mov: PreparedFrame) -> np.ndarray:
    """Log-polar correlation over (log-scale shift, rotation mod pi), shape (2S+1, N_ANGLES).

    surface[s, k] = sum over radii r of ref(r, phi + k) * mov(r + s, phi), restricted to the
    band both frames carry: it peaks at the pair's (log-scale, rotation) because the moving
    magnitude spectrum is the reference's turned and stretched, |M(rho, phi)| =
    |R(rho / scale, phi + rotation)|.
    """
    geo = spectral.geometry(ref.shape)
    shift = spectral.MAX_LOG_SCALE_SHIFT
    r_band = min(ref.band_radius, mov.band_radius)
    hi = min(int(np.searchsorted(geo.lp_radii, r_band, side="right")), spectral.N_RADII - shift)
    lo = shift + 1
    rows = np.arange(lo, max(hi, lo + 4))
    shifts = np.arange(-shift, shift + 1)
    b = mov.lp_spectrum[rows[None, :] + shifts[:, None]]  # a copy: multiplied in place
    b *= ref.lp_spectrum[rows].conj()
    cross = b.sum(axis=1)  # conj(sum of ref conj(mov)), conjugated below (3x einsum's speed)
    return sfft.irfft(cross.conj(), n=spectral.N_ANGLES, axis=1, workers=1)


def _column_estimate(surface: np.ndarray, k: int, log_step: float) -> tuple[float, float]:
    """(rotation mod pi, log-scale) of the best scale in column k, sub-sample in both axes."""
    n, shift = spectral.N_ANGLES, spectral.MAX_LOG_SCALE_SHIFT
    s = int(np.argmax(surface[:, k]))
    dk = spectral.peak_1d_parabolic(surface[s, k - 1], surface[s, k], surface[s, (k + 1) % n])
    ds = 0.0
    if 0 < s < surface.shape[0] - 1:
        ds = spectral.peak_1d_parabolic(surface[s - 1, k], surface[s, k], surface[s + 1, k])
    return np.pi * (k + dk) / n, (s - shift + ds) * log_step


def rotation_scale_peaks(surface: np.ndarray, log_step: float) -> list[tuple[float, float]]:
    """The N_ROTATION_PEAKS strongest local maxima of the surface over rotation."""
    profile = surface.max(axis=0)
    ring = np.concatenate((profile[-1:], profile, profile[:1]))  # rotation is periodic
    order = np.flatnonzero((profile > ring[:-2]) & (profile >= ring[2:]))
    order = order[np.argsort(profile[order])[::-1][:N_ROTATION_PEAKS]]
    return [_column_estimate(surface, int(k), log_step) for k in order]


def _flip_shift(ty: float, tx: float, shape: tuple[int, int]) -> tuple[float, float]:
    """The shift of a flipped frame's surface (R W, see translation_peaks) as that of R conj(W)
    moved by one pixel in each axis, wrapped to [-n/2, n/2)."""
    rows, cols = shape
    return (ty + 1 + rows / 2) % rows - rows / 2, (tx + 1 + cols / 2) % cols - cols / 2


def translation_peaks(
    ref_spectrum: np.ndarray,
    moving: np.ndarray,
    geo: spectral.Geometry,
    hypotheses: list[tuple[float, float]],
    weight: np.ndarray,
    keep: int = 1,
    flips: bool = True,
) -> list[tuple[float, float, float, float, float]]:
    """Phase-correlate `moving`, undone by each (rotation, log-scale), against the reference.

    Each hypothesis is also tried turned by half a turn (if `flips`): that is a flip of the
    same resampled image about its centre. Returns the `keep` best tries, best first, as
    (peak, dx, dy, rotation, log-scale) with dx, dy in this level's pixels.
    """
    rows, cols = geo.shape
    n = len(hypotheses)
    warped = np.empty((n, rows, cols), np.float32)
    for i, (rot, log_s) in enumerate(hypotheses):
        cv2.warpAffine(
            moving,
            sampling_affine(geo.shape, 0.0, 0.0, rot, log_s),
            (cols, rows),
            dst=warped[i],
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,  # the frame is windowed: it fades to zero
        )
    spec = spectral.whiten(sfft.rfft2(warped, axes=(-2, -1), workers=1))
    ref_weighted = ref_spectrum * weight
    cross = np.empty((2 * n if flips else n, *spec.shape[1:]), spec.dtype)
    np.multiply(ref_weighted, np.conjugate(spec, out=cross[:n]), out=cross[:n])
    if flips:
        # The flip w'[p] = w[N-1-p] has spectrum e^(2 pi i k/N) conj(W): its cross-power with R
        # is R W e^(-2 pi i k/N), whose surface is that of R W moved by one pixel in each axis.
        np.multiply(ref_weighted, spec, out=cross[n:])
        hypotheses = hypotheses + [(rot + np.pi, log_s) for rot, log_s in hypotheses]
    surfaces = sfft.irfft2(cross, s=geo.shape, workers=1)
    heights = surfaces.reshape(len(hypotheses), -1).max(axis=1)
    out = []
    for i in np.argsort(heights)[::-1][:keep]:
        # IFFT(R conj(W)) peaks at the shift t with W(p) = R(p + t): the translation of T.
        peak, ty, tx = spectral.correlation_peak(surfaces[i])
        if i >= n:
            ty, tx = _flip_shift(ty, tx, geo.shape)
        out.append((peak, tx, ty, *hypotheses[i]))
    return out


@lru_cache(maxsize=64)
def _weights(shape: tuple[int, int], r_band: float) -> tuple[np.ndarray, np.ndarray]:
    """Band weights of the half- and quarter-resolution phase correlations."""
    geo = spectral.geometry(shape)
    half_geo = spectral.geometry(geo.half_shape)
    q_geo = spectral.geometry(half_geo.half_shape)
    # Normalised so that a peak reads roughly as the windowed overlap fraction.
    w_half = spectral.band_weight(geo.half_band_weight_radius, r_band)
    w_quarter = spectral.band_weight(2 * half_geo.half_band_weight_radius, r_band)
    return (
        w_half * np.float32(half_geo.pc_window.mean()),
        w_quarter * np.float32(q_geo.pc_window.mean()),
    )


def _lower_geometries(shape: tuple[int, int]) -> tuple[spectral.Geometry, spectral.Geometry]:
    half_geo = spectral.geometry(spectral.geometry(shape).half_shape)
    return half_geo, spectral.geometry(half_geo.half_shape)


def spectral_start(ref: PreparedFrame, mov: PreparedFrame, surface: np.ndarray) -> Start:
    """The strongest rotation peaks, with and without half a turn, scored at quarter
    resolution. The winner's quarter-resolution translation (error up to ~1 px) is what the
    refinement's half-resolution steps start from: measuring it again at half resolution
    cost as much as those steps."""
    _, q_geo = _lower_geometries(ref.shape)
    _, w_quarter = _weights(ref.shape, min(ref.band_radius, mov.band_radius))
    _, tx, ty, rot, log_s = translation_peaks(
        ref.quarter_spectrum,
        mov.quarter_windowed,
        q_geo,
        rotation_scale_peaks(surface, spectral.geometry(ref.shape).lp_log_step),
        w_quarter,
    )[0]
    return 4 * tx, 4 * ty, rot, log_s


def guided_start(
    ref: PreparedFrame, mov: PreparedFrame, rotation_rad: float, log_scale: float
) -> Start:
    """The translation at a guessed rotation and scale, and whether half a turn more fits
    better (the log-polar stage's ambiguity, which a guess from a pose graph can carry too),
    from quarter-resolution phase correlation; no rotation search. A guess that moves no
    quarter-res pixel by more than IDENTITY_TOLERANCE_PX reuses the moving frame's spectrum."""
    _, q_geo = _lower_geometries(ref.shape)
    _, w_quarter = _weights(ref.shape, min(ref.band_radius, mov.band_radius))
    rotation_rad = wrap_angle(rotation_rad)
    corner = 0.5 * math.hypot(*q_geo.shape)
    if corner * (abs(rotation_rad) + abs(log_scale)) > IDENTITY_TOLERANCE_PX:
        _, tx, ty, rot, log_s = translation_peaks(
            ref.quarter_spectrum,
            mov.quarter_windowed,
            q_geo,
            [(rotation_rad, log_scale)],
            w_quarter,
        )[0]
        return 4 * tx, 4 * ty, rot, log_s
    # Near identity: the moving frame's own spectrum, and its flip (see translation_peaks).
    ref_weighted = ref.quarter_spectrum * w_quarter
    cross = np.empty((2, *ref_weighted.shape), ref_weighted.dtype)
    np.multiply(ref_weighted, mov.quarter_spectrum.conj(), out=cross[0])
    np.multiply(ref_weighted, mov.quarter_spectrum, out=cross[1])
    surfaces = sfft.irfft2(cross, s=q_geo.shape, workers=1)
    flip = int(surfaces[1].max() > surfaces[0].max())
    _, ty, tx = spectral.correlation_peak(surfaces[flip])
    if flip:
        ty, tx = _flip_shift(ty, tx, q_geo.shape)
    return 4 * tx, 4 * ty, rotation_rad + flip * math.pi, log_scale


def exhaustive_start(ref: PreparedFrame, mov: PreparedFrame, surface: np.ndarray) -> Start:
    """Every rotation (each with its log-polar scale and a grid of scales) at quarter
    resolution, the best few again at half resolution."""
    half_geo, q_geo = _lower_geometries(ref.shape)
    w_half, w_quarter = _weights(ref.shape, min(ref.band_radius, mov.band_radius))
    step = max(1, spectral.N_ANGLES // EXHAUSTIVE_ROTATIONS_PER_HALF_TURN)
    log_step = spectral.geometry(ref.shape).lp_log_step
    hyps = []
    for k in range(0, spectral.N_ANGLES, step):
        rot, log_s = _column_estimate(surface, k, log_step)
        # Where the rotation was weak, so is the log-polar scale: also try a grid of scales.
        hyps += [(rot, log_s)] + [(rot, float(np.log(x))) for x in EXHAUSTIVE_SCALES]
    coarse = translation_peaks(
        ref.quarter_spectrum, mov.quarter_windowed, q_geo, hyps, w_quarter, keep=EXHAUSTIVE_KEEP
    )
    _, tx, ty, rot, log_s = translation_peaks(
        ref.half_spectrum,
        mov.half_windowed,
        half_geo,
        [(rot, log_s) for _, _, _, rot, log_s in coarse],
        w_half,
        flips=False,
    )[0]
    return 2 * tx, 2 * ty, rot, log_s

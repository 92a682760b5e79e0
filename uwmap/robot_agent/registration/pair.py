"""Spectral (Fourier-Mellin) registration of two grey frames, with a calibrated covariance.

Convention (written once, here). `register(reference, moving)` returns the similarity T that
maps moving-frame pixels onto reference-frame pixels. With pixel coordinates (x = column to the
right, y = row downwards) measured from each frame's centre ((cols-1)/2, (rows-1)/2):

    p_reference = scale * R(rotation_rad) @ p_moving + (dx_px, dy_px)
    R(a) = [[cos a, -sin a], [sin a, cos a]]

So (dx_px, dy_px) is where the moving frame's centre lies in the reference frame, rotation_rad
is the moving frame's heading relative to the reference (positive turns +x towards +y, which is
clockwise on a screen whose y axis points down), and scale is the ratio of footprints
(moving / reference: > 1 when the moving camera sees more ground, e.g. flies higher).
This is the pose of the moving camera in the reference camera's pixel frame.
cv2.getRotationMatrix2D(centre, angle_deg, s) has the opposite sign: its linear part is
s R(-radians(angle_deg)). So with reference = a frame and moving = that frame passed through
cv2.warpAffine with it, register() gives rotation_rad = +radians(angle_deg) and scale = 1/s
(tests/test_registration.py checks this).

Method: improved Fourier-Mellin (iFMI). Band-pass and window each frame, FFT, resample the band
of the magnitude spectrum that carries signal on a log-polar grid, normalise each radius,
correlate along angle and log-radius for rotation and scale (`frame`,
`search`); try the strongest rotation peaks with and without half a turn by
translation phase correlation, undoing rotation and scale first; then polish all four
parameters by Gauss-Newton on the overlap, which is unbiased at sub-pixel level and gives the
shape of the error surface for the covariance (`refine`), calibrated by
Monte-Carlo (`calibration`). An untrusted first answer triggers an exhaustive
rotation search at quarter resolution before the pair is given up.

A caller that expects a rotation and scale (from its pose graph and the known altitudes) can
pass them as a `Guess`: the rotation search is then skipped, one phase correlation at the
guess (and at half a turn more) starts the polish, and only if that fit is not trusted does
the full search run. The same trust gates apply, so a wrong guess usually costs only time; on
strongly self-similar texture (ripples, grids) a guess a quarter turn off can lock onto a
trusted alias that the full search would have ranked below the truth.

Constant frames are accepted by `prepare_frame` and always give an untrusted match.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

import uwmap.robot_agent.registration.calibration as calib
import uwmap.robot_agent.registration.spectral as spectral
from uwmap.robot_agent.registration.frame import (
    PreparedFrame,
    RegistrationInputError,
)
from uwmap.robot_agent.registration.refine import (
    ITERATIONS_FROM_COARSE,
    Level,
    Refined,
    refine,
)
from uwmap.robot_agent.registration.search import (
    exhaustive_start,
    guided_start,
    rotation_scale_surface,
    spectral_start,
)

# A match is trusted only if the aligned overlap covers at least this fraction of the frame
# (chosen: below it the few pixels left cannot tell a match from chance) ...
MIN_OVERLAP_FRACTION = 0.15
# ... and its scale lies in this range (the spectral search covers 0.8..1.25).
SCALE_RANGE = (0.7, 1.45)
UNTRUSTED_VARIANCE = (1e6, 1e6, 10.0, 1.0)  # (px^2, px^2, rad^2, log-scale^2)


class Guess(NamedTuple):
    """The rotation and scale the caller expects (same convention as `Registration`)."""

    rotation_rad: float
    scale: float


@dataclass(frozen=True)
class Registration:
    """The similarity mapping the moving frame onto the reference (see the module docstring).

    covariance is 4x4 over (dx_px, dy_px, rotation_rad, log(scale)), symmetric positive
    definite, calibrated by Monte-Carlo; quality is the normalised cross-correlation of the
    aligned overlap (0..1); reason says why when trusted is False (empty when trusted).
    An untrusted result keeps the best estimate found (for diagnostics) but carries the huge
    covariance diag(UNTRUSTED_VARIANCE), so an edge made from it by mistake weighs nothing.
    search names the stage that gave the fit (empty when none ran).
    """

    dx_px: float
    dy_px: float
    rotation_rad: float
    scale: float
    covariance: np.ndarray
    quality: float
    trusted: bool
    reason: str = ""
    search: str = ""  # the stage whose fit this is: "guess", "spectral" or "exhaustive"


def _rejected(reason: str, quality: float = 0.0) -> Registration:
    return Registration(
        dx_px=0.0,
        dy_px=0.0,
        rotation_rad=0.0,
        scale=1.0,
        covariance=np.diag(UNTRUSTED_VARIANCE),
        quality=quality,
        trusted=False,
        reason=reason,
    )


def _levels(ref: PreparedFrame, mov: PreparedFrame) -> list[Level]:
    geo = spectral.geometry(ref.shape)
    half_geo = spectral.geometry(geo.half_shape)
    return [
        Level(ref.half, mov.half, half_geo, 0.5),
        Level(ref.image, mov.image, geo, 1.0),
    ]


def _verdict(fit: Refined, min_ncc: float = calib.MIN_NCC) -> str:
    """Why a fit is not trusted, or "" when it is."""
    scale = float(np.exp(fit.log_scale))
    if not np.all(np.isfinite(fit.covariance_raw)):
        return "singular fit"
    if fit.overlap_fraction < MIN_OVERLAP_FRACTION:
        return f"overlap {fit.overlap_fraction:.2f} < {MIN_OVERLAP_FRACTION}"
    if fit.ncc < min_ncc:
        return f"ncc {fit.ncc:.2f} < {min_ncc}"
    if not fit.converged:
        return "refinement did not converge"
    if not SCALE_RANGE[0] <= scale <= SCALE_RANGE[1]:
        return f"scale {scale:.2f} outside {SCALE_RANGE}"
    return ""


Attempt = tuple[Refined, str, str]  # fit, verdict ("" when trusted), search stage


def _attempt(fit: Refined, search: str, min_ncc: float = calib.MIN_NCC) -> Attempt:
    return fit, _verdict(fit, min_ncc), search


def _better(a: Attempt, b: Attempt) -> Attempt:
    """The trusted fit, or of two untrusted ones the better correlated (a on ties)."""
    if not a[1]:
        return a
    return b if not b[1] or b[0].ncc > a[0].ncc else a


def _checked_guess(guess: object) -> tuple[float, float] | None:
    """(rotation, log-scale) of a guess, None for one outside SCALE_RANGE (not tried: the
    polish could not start there); raises on anything that is not two finite numbers."""
    if isinstance(guess, (str, bytes)):
        raise RegistrationInputError("bad_guess", f"need (rotation_rad, scale), got {guess!r}")
    try:
        rotation, scale = (float(x) for x in guess)  # type: ignore[union-attr]
    except (TypeError, ValueError) as exc:
        raise RegistrationInputError("bad_guess", f"need (rotation_rad, scale): {exc}") from None
    if not (math.isfinite(rotation) and math.isfinite(scale) and scale > 0):
        raise RegistrationInputError("bad_guess", f"rotation {rotation}, scale {scale}")
    if not SCALE_RANGE[0] <= scale <= SCALE_RANGE[1]:
        return None
    return rotation, math.log(scale)


def register(
    reference: PreparedFrame,
    moving: PreparedFrame,
    *,
    guess: Guess | None = None,
    min_ncc: float | None = None,
    search: bool = True,
    every_rotation: bool = True,
) -> Registration:
    """Similarity mapping `moving` onto `reference`, with covariance, quality and trust.

    p_reference = scale R(rotation_rad) p_moving + (dx_px, dy_px), pixels from frame centres
    (module docstring). `guess`, if given, is the expected (rotation_rad, scale): tried first
    (with half a turn more), and the full search runs only if it does not lead to a trusted
    fit; a guessed scale outside SCALE_RANGE is not tried. `min_ncc` lowers (or raises) the
    correlation the trust gate asks for (default calibration.MIN_NCC): for a caller that
    checks the answer against a prior of its own, as the agent does with its motion.
    `search=False` polishes the guess only, with no rotation search after it: for a caller
    that tries several guesses near its own (a turn it knows only roughly).
    `every_rotation=False` stops the search after its spectral start: for a caller whose
    guess is good enough that the every-rotation search never pays (an own loop). Raises
    RegistrationInputError only when the shapes differ or the guess is not a finite rotation
    and positive scale; any other pair gives a Registration, untrusted (with its reason) when
    it cannot be relied on.
    """
    if reference.shape != moving.shape:
        raise RegistrationInputError("shape_mismatch", f"{reference.shape} vs {moving.shape}")
    guessed = None if guess is None else _checked_guess(guess)
    gate = calib.MIN_NCC if min_ncc is None else float(min_ncc)
    if reference.featureless or moving.featureless:
        return _rejected("featureless frame")
    levels = _levels(reference, moving)
    best: Attempt | None = None

    # 0. The caller's guess replaces the rotation search when it leads to a trusted fit.
    #    (Its correlation peak cannot tell a right guess from a wrong one on soft sand, so
    #    every guess is polished; a wrong one costs one polish.)
    if guessed is not None:
        start = guided_start(reference, moving, *guessed)
        best = _attempt(refine(levels, start), "guess", gate)

    if best is None and not search:
        return _rejected("no guess to polish")
    if best is None or (best[1] and search):
        surface = rotation_scale_surface(reference, moving)
        # 1. Spectral start (log-polar peaks, 180-degree twins, phase correlation), polished.
        start = spectral_start(reference, moving, surface)
        found = _attempt(refine(levels, start), "spectral", gate)
        best = found if best is None else _better(best, found)
        # 2. Soft texture and JPEG can hide the true rotation among the log-polar side
        #    lobes: if no answer is trusted yet, search every rotation before giving up.
        if best[1] and every_rotation:
            fit = refine(
                levels, exhaustive_start(reference, moving, surface), ITERATIONS_FROM_COARSE
            )
            best = _better(best, _attempt(fit, "exhaustive", gate))
    fit, reason, search = best
    if reason == "singular fit":
        return _rejected(reason, max(fit.ncc, 0.0))
    if reason:
        cov = np.diag(UNTRUSTED_VARIANCE)
    else:
        # Calibrate (per-parameter factors from Monte-Carlo); symmetric positive definite.
        d = np.asarray(calib.COVARIANCE_STD_SCALE)
        cov = fit.covariance_raw * np.outer(d, d)
        try:
            np.linalg.cholesky(cov)
        except np.linalg.LinAlgError:  # not expected (H is SPD); clamp the eigenvalues
            w, vec = np.linalg.eigh(cov)
            cov = (vec * np.maximum(w, 1e-12)) @ vec.T
    return Registration(
        dx_px=fit.dx_px,
        dy_px=fit.dy_px,
        rotation_rad=fit.rotation_rad,
        scale=float(np.exp(fit.log_scale)),
        covariance=cov,
        quality=max(fit.ncc, 0.0),
        trusted=not reason,
        reason=reason,
        search=search,
    )

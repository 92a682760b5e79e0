"""Gauss-Newton polish of a similarity between two band-passed frames, and its raw covariance.

The spectral stage (log-polar and translation phase correlation) finds the right basin; this
stage makes the estimate unbiased and precise by minimising the intensity difference over the
frames' overlap, in the frame of the reference. Its normal matrix is also the shape of the
error surface, from which the covariance is derived (calibrated in `calibration`).

Parameters are those of `registration.Registration`: moving-frame pixel q and reference-frame
pixel p, both measured from their frame's centre, correspond when
    p = exp(log_scale) * R(rotation_rad) @ q + (dx, dy),   R(a) = [[cos a, -sin a], [sin a, cos a]].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np

from uwmap.common.frames import wrap_angle
from uwmap.robot_agent.registration.spectral import Geometry
from uwmap.robot_agent.registration.warp import gradient, overlap_box, sampling_affine, warp_box

# Iterations per pyramid level, half resolution first; a level stops once its last step moves
# every frame corner by less than its tolerance (full-res pixels). Starts from the spectral
# stage (quarter-resolution phase correlation: < 1 px, < 1 degree) take two cheap steps at half
# resolution, then 1.5 full-resolution steps on average. The full-resolution tolerance is what
# leaves the half-resolution fit's own bias behind: along a straight leg of frames (bench),
# 0.25 px left -0.012 px per step on the generated sea floor, 0.15 px leaves -0.006 for 0.2
# more steps (0.1 px: -0.004 for 0.4). Starts from the exhaustive search are rougher and take
# more half-resolution steps, which widens the basin.
ITERATIONS = (2, 4)
ITERATIONS_FROM_COARSE = (6, 3)
STEP_TOLERANCE_PX = (0.25, 0.15)
# Edges bias the fit: near a frame's edge its band-pass saw the reflected border (the 1 px
# Gaussian reaches 4 px in), and at the overlap box's edge the 5-tap derivative sees
# replicated pixels. Along a straight leg every consecutive pair has the same sub-pixel shift,
# so such a bias adds up: bench/registration.py's straight legs gave -0.013 to -0.026 px per
# 30 px step with the edges in, -0.004 to -0.006 now (with STEP_TOLERANCE_PX), spread halved.
EDGE_MARGIN_PX = 5.5  # moving-frame pixels this close to its edge are left out
REFERENCE_MARGIN = 3  # ... and reference pixels this close to its edge
GRADIENT_BORDER = 2  # the box's outermost pixels carry no gradient (derivative support)


@dataclass(frozen=True)
class Refined:
    """Result of `refine`: the parameters, the raw (uncalibrated) covariance and fit figures."""

    dx_px: float
    dy_px: float
    rotation_rad: float
    log_scale: float
    covariance_raw: np.ndarray  # 4x4 over (dx, dy, rotation, log-scale), not yet calibrated
    ncc: float  # normalised cross-correlation of the aligned overlap
    overlap_fraction: float  # overlap pixels / frame pixels
    converged: bool


@dataclass(frozen=True)
class Level:
    """One pyramid level of a frame pair: reference image and moving image."""

    ref: np.ndarray
    moving: np.ndarray
    geo: Geometry
    px_per_full_px: float  # 0.5 at half resolution


Params = tuple[float, float, float, float]  # (dx, dy, rotation, log-scale)


class _Resampled(NamedTuple):
    """The moving frame resampled on the overlap box of the reference grid under T."""

    warped: np.ndarray  # float32, the box's shape
    mask: np.ndarray | None  # float32 0/1 overlap mask; None: all of the box
    box: tuple[slice, slice]  # (rows, cols) of the reference grid
    n: float  # overlap pixels


def refine(
    levels: list[Level],
    start: tuple[float, float, float, float],
    iterations: tuple[int, ...] | None = None,
) -> Refined:
    """Polish (dx, dy, rotation, log-scale) from `start` by Gauss-Newton, coarse to fine.

    Each step resamples the moving frame on the reference grid (W), models the reference as W
    under a small similarity S^-1 about the centre, and composes T <- S o T. The Jacobian is
    W's own gradient, so the fixed point is the least-squares optimum of sum (W - R)^2; mixing
    in the reference's gradient (ESM) converges in as many steps but to a point biased by the
    frames' blur difference (bench: 0.08 -> 0.06 px RMS on sand). Translations are in
    full-resolution pixels.
    """
    iterations = ITERATIONS if iterations is None else iterations
    params = start
    for level, n_iter, tol in zip(levels, iterations, STEP_TOLERANCE_PX, strict=True):
        k = level.px_per_full_px
        extent = 0.5 * float(max(level.geo.shape)) / k  # full-res px from centre to corner
        converged = False
        for _ in range(n_iter):
            # 1. Resample the moving frame on the reference grid under the current T.
            sample = _resample(level, params)
            if sample is None:
                return _failed(start)
            # 2. Linearise the residual W - R in S: the normal equations H s = g.
            resid = sample.warped - level.ref[sample.box]
            hess, grad = _normal_equations(_jacobian(sample, level), resid)
            # 3. Solve for the step S and compose it in front of T.
            ok, step = cv2.solve(hess, grad)
            if not ok or _step_runs_away(step):
                return _failed(start)
            params, moved = _compose(params, step, k, extent)
            # 4. Stop once every corner moved less than the tolerance; give up if T ran away.
            if moved < tol:
                converged = True
                break
            if _ran_away(params, extent):
                return _failed(start)
    # 5. Fit figures and covariance of the last step.
    ncc, area, resid_var = _fit_figures(sample.warped, sample.mask, resid, sample.n)
    cov = _covariance(hess, area * resid_var, params, k)
    if cov is None:
        return _failed(start)
    dx, dy, rot, log_s = params
    return Refined(
        dx_px=float(dx),
        dy_px=float(dy),
        rotation_rad=wrap_angle(rot),
        log_scale=float(log_s),
        covariance_raw=cov,
        ncc=ncc,
        overlap_fraction=sample.n / level.geo.u.size,
        converged=converged,
    )


def _resample(level: Level, params: Params) -> _Resampled | None:
    """W and its overlap mask under T at this level; None when under 5% of the frame overlaps."""
    dx, dy, rot, log_s = params
    k = level.px_per_full_px
    shape = level.geo.shape
    affine = sampling_affine(shape, dx * k, dy * k, rot, log_s)
    box = overlap_box(affine, shape, EDGE_MARGIN_PX, REFERENCE_MARGIN)
    if box is None:
        return None
    warped, mask = warp_box(level.moving, affine, box, EDGE_MARGIN_PX)
    n = float(warped.size if mask is None else cv2.sumElems(mask)[0])
    if n < 0.05 * level.geo.u.size:
        return None
    return _Resampled(warped, mask, box, n)


def _jacobian(sample: _Resampled, level: Level) -> np.ndarray:
    """(4, rows, cols) float32 masked Jacobian of the residual w.r.t. S = (dt_x, dt_y, rot, ds)."""
    # From the resampled moving frame's gradient: d/d rot of S(u) is (-v, u), of log-scale
    # (u, v). u varies along columns only, v along rows only.
    warped, mask, box = sample.warped, sample.mask, sample.box
    jm = np.empty((4, *warped.shape), np.float32)
    gradient(warped, jm[0], jm[1])
    g = jm[:2]
    b = GRADIENT_BORDER
    g[:, :b] = 0
    g[:, -b:] = 0
    g[:, :, :b] = 0
    g[:, :, -b:] = 0
    if mask is not None:
        g *= mask
    gu = g * level.geo.u[0, box[1]]
    gv = g * level.geo.v[box[0], :1]
    np.subtract(gu[1], gv[0], out=jm[2])
    np.add(gu[0], gv[1], out=jm[3])
    return jm


def _normal_equations(jm: np.ndarray, resid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(J J^T, J r) as float64 (4, 4) and (4, 1), from ten dot products (2x one sgemm here)."""
    hess, grad = np.empty((4, 4)), np.empty((4, 1))
    flat = jm.reshape(4, -1)
    r_flat = resid.reshape(-1)
    for i in range(4):
        grad[i, 0] = float(np.dot(flat[i], r_flat))
        for j in range(i, 4):
            hess[i, j] = hess[j, i] = float(np.dot(flat[i], flat[j]))
    return hess, grad


def _compose(params: Params, step: np.ndarray, k: float, extent: float) -> tuple[Params, float]:
    """T <- S o T, S(u) = exp(ds) R(dr) u + dt (dt: level px), and a bound on S's corner motion."""
    dx, dy, rot, log_s = params
    sdx, sdy, sdr, sds = step.ravel().tolist()
    sdx, sdy = sdx / k, sdy / k
    c, s, e = math.cos(sdr), math.sin(sdr), math.exp(sds)
    dx, dy = e * (c * dx - s * dy) + sdx, e * (s * dx + c * dy) + sdy
    moved = abs(sdx) + abs(sdy) + extent * (abs(sdr) + abs(sds))
    return (dx, dy, rot + sdr, log_s + sds), moved


def _step_runs_away(step: np.ndarray) -> bool:
    """Whether a step cannot be composed into a plausible T: not finite, or a change of
    log-scale of 2 or more (from |log-scale| < 1 it leaves the range, and a nearly
    singular H of a garbled frame gave one of 5e4, which overflowed exp)."""
    return not (np.all(np.isfinite(step)) and abs(float(step[3, 0])) < 2.0)


def _ran_away(params: Params, extent: float) -> bool:
    """Whether T has left the plausible range: |log-scale| >= 1 or a shift of 4 extents."""
    dx, dy, _, log_s = params
    return not abs(log_s) < 1.0 or not abs(dx) + abs(dy) < 4 * extent


def _covariance(hess: np.ndarray, var: float, params: Params, k: float) -> np.ndarray | None:
    """Symmetrised raw covariance of T's parameters from the last step's H; None if singular."""
    # sigma^2 H^-1 of the step (level pixels -> full-res pixels), carried to (dx, dy,
    # rotation, log-scale) of the composed T: t' = t + dt + dr (-ty, tx) + ds (tx, ty).
    dx, dy, _, _ = params
    ok, inv = cv2.invert(hess, flags=cv2.DECOMP_CHOLESKY)
    if not ok:
        return None
    cov_step = var * inv
    jac = np.diag([1 / k, 1 / k, 1.0, 1.0])
    jac[0, 2], jac[1, 2], jac[0, 3], jac[1, 3] = -dy, dx, dx, dy
    cov = jac @ cov_step @ jac.T
    return 0.5 * (cov + cov.T)


def _fit_figures(
    warped: np.ndarray, mask: np.ndarray | None, resid: np.ndarray, n: float
) -> tuple[float, float, float]:
    """(ncc, correlation area, residual variance) of the last residual over the mask (None:
    all of it)."""
    rm = resid if mask is None else resid * mask
    wm = warped if mask is None else warped * mask
    f_rm, f_r, f_wm = rm.reshape(-1), resid.reshape(-1), wm.reshape(-1)
    energy = float(np.dot(f_rm, f_r)) + 1e-30
    # Moments of W and R = W - resid over the mask, from products with W and the residual.
    s_w, s_ww = float(f_wm.sum()), float(np.dot(f_wm, warped.reshape(-1)))
    s_wr = s_ww - float(np.dot(f_wm, f_r))
    s_r, s_rr = s_w - float(f_rm.sum()), energy - s_ww + 2 * s_wr
    ma, mb = s_w / n, s_r / n
    cov_ab, var_a, var_b = s_wr / n - ma * mb, s_ww / n - ma * ma, s_rr / n - mb * mb
    ncc = cov_ab / math.sqrt(max(var_a * var_b, 1e-30))
    # The residual is spatially correlated (texture scale, band-pass, JPEG blocks), so it holds
    # fewer independent samples than pixels: inflate sigma^2 H^-1 by its correlation area,
    # from the lag-1 correlations along x and y (separable AR(1) model). Along x, the flat
    # product also pairs each row's last pixel with the next row's first: taken out.
    cols = rm.shape[1]
    lag_x = float(np.dot(f_rm[1:], f_rm[:-1])) - float(np.dot(rm[:-1, -1], rm[1:, 0]))
    lag_y = float(np.dot(f_rm[cols:], f_rm[:-cols]))
    area = 1.0
    for lag in (lag_x, lag_y):
        rho = min(max(lag / energy, 0.0), 0.95)
        area *= (1 + rho) / (1 - rho)
    return float(ncc), area, energy / max(n - 4.0, 1.0)


def _failed(start: tuple[float, float, float, float]) -> Refined:
    dx, dy, rot, log_s = start
    return Refined(dx, dy, rot, log_s, np.full((4, 4), np.inf), 0.0, 0.0, False)

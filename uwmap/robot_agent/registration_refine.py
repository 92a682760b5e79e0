"""Gauss-Newton polish of a similarity between two band-passed frames, and its raw covariance.

The spectral stage (log-polar and translation phase correlation) finds the right basin; this
stage makes the estimate unbiased and precise by minimising the intensity difference over the
frames' overlap, in the frame of the reference. Its normal matrix is also the shape of the
error surface, from which the covariance is derived (calibrated in `registration_calibration`).

Parameters are those of `registration.Registration`: moving-frame pixel q and reference-frame
pixel p, both measured from their frame's centre, correspond when
    p = exp(log_scale) * R(rotation_rad) @ q + (dx, dy),   R(a) = [[cos a, -sin a], [sin a, cos a]].
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from uwmap.robot_agent.spectral import Geometry

# Iterations per pyramid level, half resolution first; a level stops once its last step moves
# every frame corner by less than its tolerance (full-res pixels). Starts from the spectral
# stage (< 0.3 px, < 1 degree) go straight to full resolution: with an exact derivative the
# second step is already below tolerance. Starts from the exhaustive search are rougher and
# begin at half resolution, which widens the basin.
ITERATIONS = (0, 4)
ITERATIONS_FROM_COARSE = (6, 3)
STEP_TOLERANCE_PX = (0.25, 0.25)
# Pixels this close to the moving frame's edge are left out (bilinear and derivative support);
# the overlap mask is kept while the estimate moves less than MASK_SLACK_PX.
EDGE_MARGIN_PX = 3.0
MASK_SLACK_PX = 1.0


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


# Five-tap central derivative, within 1% up to 0.12 cycles/px. A 3x3 Sobel underestimates
# the gradient of this band by ~15%, which made every Gauss-Newton step overshoot.
_DERIVATIVE = np.array([1.0, -8.0, 0.0, 8.0, -1.0], np.float32) / 12
_IDENTITY = np.array([1.0], np.float32)


def gradient(
    img: np.ndarray, out_x: np.ndarray | None = None, out_y: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(d/dx, d/dy) of a float32 image, edges replicated."""
    gx = cv2.sepFilter2D(
        img, cv2.CV_32F, _DERIVATIVE, _IDENTITY, dst=out_x, borderType=cv2.BORDER_REPLICATE
    )
    gy = cv2.sepFilter2D(
        img, cv2.CV_32F, _IDENTITY, _DERIVATIVE, dst=out_y, borderType=cv2.BORDER_REPLICATE
    )
    return gx, gy


def sampling_affine(
    shape: tuple[int, int], dx: float, dy: float, rot: float, log_s: float
) -> np.ndarray:
    """2x3 matrix taking reference pixel (col, row) to moving pixel (col, row) under T^-1.

    It is the matrix cv2.warpAffine needs with WARP_INVERSE_MAP to resample the moving frame
    on the reference grid: reference-centred u maps to moving-centred exp(-log_s) R(-rot)(u - t).
    """
    rows, cols = shape
    c, s, k = np.cos(rot), np.sin(rot), np.exp(-log_s)
    a00, a01, a10, a11 = k * c, k * s, -k * s, k * c
    cx, cy = (cols - 1) / 2, (rows - 1) / 2
    return np.array(
        [
            [a00, a01, cx - a00 * (cx + dx) - a01 * (cy + dy)],
            [a10, a11, cy - a10 * (cx + dx) - a11 * (cy + dy)],
        ]
    )


def resample(moving: np.ndarray, affine: np.ndarray) -> np.ndarray:
    """Bilinear resampling of `moving` through a `sampling_affine` matrix (same size out)."""
    rows, cols = moving.shape
    return cv2.warpAffine(
        moving,
        affine,
        (cols, rows),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )


def overlap_box(
    affine: np.ndarray, geo: Geometry, margin: float
) -> tuple[np.ndarray, tuple[slice, slice]]:
    """Reference pixels whose moving-frame position lies `margin` px inside the moving frame.

    Returns the mask (float32 0/1) cropped to its bounding box, and that box as slices.
    """
    rows, cols = geo.shape
    cx, cy = (cols - 1) / 2, (rows - 1) / 2
    # Bounding box of the moving frame's corners in the reference, clipped to the reference
    # less its outermost pixels. The inverse of q = A p + b is p = A^-1 (q - b).
    a00, a01, a10, a11 = (float(x) for x in affine[:, :2].ravel())
    det = a00 * a11 - a01 * a10
    i00, i01, i10, i11 = a11 / det, -a01 / det, -a10 / det, a00 / det
    xs, ys = [], []
    for qx in (margin - affine[0, 2], cols - 1 - margin - affine[0, 2]):
        for qy in (margin - affine[1, 2], rows - 1 - margin - affine[1, 2]):
            xs.append(i00 * qx + i01 * qy)
            ys.append(i10 * qx + i11 * qy)
    c0, c1 = max(1, int(np.ceil(min(xs)))), min(cols - 1, int(np.floor(max(xs))) + 1)
    r0, r1 = max(1, int(np.ceil(min(ys)))), min(rows - 1, int(np.floor(max(ys))) + 1)
    if c1 - c0 < 2 or r1 - r0 < 2:
        return np.zeros((0, 0), np.float32), (slice(0, 0), slice(0, 0))
    box = (slice(r0, r1), slice(c0, c1))
    u, v = geo.u[box], geo.v[box]
    # Centred moving coordinates of the box's reference pixels.
    f = np.float32
    qx = f(a00) * u + (f(a01) * v + f(affine[0, 2] - cx + a00 * cx + a01 * cy))
    qy = f(a10) * u + (f(a11) * v + f(affine[1, 2] - cy + a10 * cx + a11 * cy))
    inside = (np.abs(qx) <= cx - margin) & (np.abs(qy) <= cy - margin)
    return inside.astype(np.float32), box


def _warp_box(moving: np.ndarray, affine: np.ndarray, box: tuple[slice, slice]) -> np.ndarray:
    # Sample only the box: its pixel (c, r) is reference pixel (c + c0, r + r0).
    r0, c0 = box[0].start, box[1].start
    shifted = affine.copy()
    shifted[:, 2] += affine[:, 0] * c0 + affine[:, 1] * r0
    rows, cols = box[0].stop - r0, box[1].stop - c0
    return cv2.warpAffine(
        moving,
        shifted,
        (cols, rows),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )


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
    dx, dy, rot, log_s = start
    converged = False
    hess, grad = np.eye(4), np.zeros(4)
    for level, n_iter, tol in zip(levels, iterations, STEP_TOLERANCE_PX, strict=True):
        k = level.px_per_full_px
        extent = 0.5 * float(max(level.geo.shape)) / k  # full-res px from centre to corner
        mask_at = None
        converged = False
        for _ in range(n_iter):
            affine = sampling_affine(level.geo.shape, dx * k, dy * k, rot, log_s)
            if mask_at is None or _moved_px(mask_at, (dx, dy, rot, log_s), extent) > MASK_SLACK_PX:
                mask, box = overlap_box(affine, level.geo, EDGE_MARGIN_PX)
                mask_at = (dx, dy, rot, log_s)
                n = float(mask.sum())
                if n < 0.05 * level.geo.u.size:
                    return _failed(start)
                u, v = level.geo.u[box], level.geo.v[box]
                ref = level.ref[box]
                jm = np.empty((4, *mask.shape), np.float32)
                tmp = np.empty(mask.shape, np.float32)
            warped = _warp_box(level.moving, affine, box)
            # Masked Jacobian of the residual w.r.t. S = (dt_x, dt_y, rotation, log-scale),
            # from the resampled moving frame's gradient: d/d rot of S(u) is (-v, u), of
            # log-scale (u, v).
            gx, gy, jr, js = jm
            gradient(warped, gx, gy)
            gx *= mask
            gy *= mask
            np.multiply(gy, u, out=jr)
            jr -= np.multiply(gx, v, out=tmp)
            np.multiply(gx, u, out=js)
            js += np.multiply(gy, v, out=tmp)
            resid = warped - ref
            # Ten dot products beat one (4, N) x (N, 4) sgemm here by 2x.
            flat = jm.reshape(4, -1)
            r_flat = resid.reshape(-1)
            for i in range(4):
                grad[i] = float(np.dot(flat[i], r_flat))
                for j in range(i, 4):
                    hess[i, j] = hess[j, i] = float(np.dot(flat[i], flat[j]))
            try:
                step = np.linalg.solve(hess, grad)
            except np.linalg.LinAlgError:
                return _failed(start)
            # Compose the small similarity S(u) = exp(ds) R(dr) u + dt in front of T
            # (dt is in this level's pixels).
            sdx, sdy, sdr, sds = step
            sdx, sdy = sdx / k, sdy / k
            c, s, e = np.cos(sdr), np.sin(sdr), np.exp(sds)
            dx, dy = e * (c * dx - s * dy) + sdx, e * (s * dx + c * dy) + sdy
            rot += sdr
            log_s += sds
            if abs(sdx) + abs(sdy) + extent * (abs(sdr) + abs(sds)) < tol:
                converged = True
                break
            if not abs(log_s) < 1.0 or not abs(dx) + abs(dy) < 4 * extent:
                return _failed(start)

    # Fit figures from the last residual (its step was below tolerance when converged).
    rm = resid * mask
    energy = float(np.dot(rm.reshape(-1), resid.reshape(-1))) + 1e-30
    resid_var = energy / max(n - 4.0, 1.0)
    flat_w, flat_r, flat_m = warped.reshape(-1), ref.reshape(-1), mask.reshape(-1)
    wm = warped * mask
    ma, mb = float(wm.sum()) / n, float(np.dot(flat_r, flat_m)) / n
    cov_ab = float(np.dot(wm.reshape(-1), flat_r)) / n - ma * mb
    var_a = float(np.dot(wm.reshape(-1), flat_w)) / n - ma * ma
    var_b = float(np.dot(flat_r * flat_m, flat_r)) / n - mb * mb
    ncc = cov_ab / np.sqrt(max(var_a * var_b, 1e-30))
    overlap = n / level.geo.u.size
    # The residual is spatially correlated (texture scale, band-pass, JPEG blocks), so it holds
    # fewer independent samples than pixels: inflate sigma^2 H^-1 by its correlation area,
    # from the lag-1 correlations along x and y (separable AR(1) model).
    area = 1.0
    for lag in (float((rm[:, 1:] * rm[:, :-1]).sum()), float((rm[1:] * rm[:-1]).sum())):
        rho = min(max(lag / energy, 0.0), 0.95)
        area *= (1 + rho) / (1 - rho)

    # Covariance of the last step (sigma^2 H^-1, level pixels -> full-res pixels), carried to
    # (dx, dy, rotation, log-scale) of the composed T: t' = t + dt + dr (-ty, tx) + ds (tx, ty).
    k = levels[-1].px_per_full_px
    try:
        cov_step = area * resid_var * np.linalg.inv(hess)
    except np.linalg.LinAlgError:
        return _failed(start)
    unit = np.diag([1 / k, 1 / k, 1.0, 1.0])
    g = np.eye(4)
    g[0, 2], g[1, 2], g[0, 3], g[1, 3] = -dy, dx, dx, dy
    cov = g @ unit @ cov_step @ unit @ g.T
    return Refined(
        dx_px=float(dx),
        dy_px=float(dy),
        rotation_rad=float(np.angle(np.exp(1j * rot))),
        log_scale=float(log_s),
        covariance_raw=0.5 * (cov + cov.T),
        ncc=float(ncc),
        overlap_fraction=overlap,
        converged=converged,
    )


def _moved_px(a: tuple[float, ...], b: tuple[float, ...], extent: float) -> float:
    return abs(a[0] - b[0]) + abs(a[1] - b[1]) + extent * (abs(a[2] - b[2]) + abs(a[3] - b[3]))


def _failed(start: tuple[float, float, float, float]) -> Refined:
    dx, dy, rot, log_s = start
    return Refined(dx, dy, rot, log_s, np.full((4, 4), np.inf), 0.0, 0.0, False)

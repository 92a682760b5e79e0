"""Resampling of the moving frame on the reference grid, for the refinement and the search.

Parameters are those of `registration.Registration`: moving-frame pixel q and reference-frame
pixel p, both measured from their frame's centre, correspond when
    p = exp(log_scale) * R(rotation_rad) @ q + (dx, dy),   R(a) = [[cos a, -sin a], [sin a, cos a]].
"""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np

Box = tuple[slice, slice]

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
    k = math.exp(-log_s)
    c, s = k * math.cos(rot), k * math.sin(rot)
    cx, cy = (cols - 1) / 2, (rows - 1) / 2
    px, py = cx + dx, cy + dy
    return np.array([[c, s, cx - c * px - s * py], [-s, c, cy + s * px - c * py]])


def overlap_box(
    affine: np.ndarray, shape: tuple[int, int], margin: float, reference_margin: int = 1
) -> Box | None:
    """Bounding box (row, col slices) of the reference pixels whose moving-frame position lies
    `margin` px inside the moving frame, clipped to the reference less `reference_margin` px;
    None when it is (nearly) empty."""
    rows, cols = shape
    (a00, a01, b0), (a10, a11, b1) = affine.tolist()
    # The inverse of q = A p + b is p = A^-1 (q - b); the box spans the moving frame's corners.
    det = a00 * a11 - a01 * a10
    i00, i01, i10, i11 = a11 / det, -a01 / det, -a10 / det, a00 / det
    xs, ys = [], []
    for qx in (margin - b0, cols - 1 - margin - b0):
        for qy in (margin - b1, rows - 1 - margin - b1):
            xs.append(i00 * qx + i01 * qy)
            ys.append(i10 * qx + i11 * qy)
    m = reference_margin
    c0, c1 = max(m, math.ceil(min(xs))), min(cols - m, math.floor(max(xs)) + 1)
    r0, r1 = max(m, math.ceil(min(ys))), min(rows - m, math.floor(max(ys)) + 1)
    if c1 - c0 < 2 or r1 - r0 < 2:
        return None
    return slice(r0, r1), slice(c0, c1)


@lru_cache(maxsize=16)
def _inside(shape: tuple[int, int], margin: float) -> np.ndarray:
    """float32 moving-frame image: 1 on the pixels `margin` px or more inside the frame."""
    rows, cols = shape
    m = np.zeros(shape, np.float32)
    m[
        math.ceil(margin) : rows - math.ceil(margin), math.ceil(margin) : cols - math.ceil(margin)
    ] = 1
    return m


def _box_inside(
    shifted: np.ndarray, size: tuple[int, int], shape: tuple[int, int], margin: float
) -> bool:
    """Whether every pixel of the box (cols, rows = size) samples the moving frame at least
    `margin` px inside its edge (then the overlap mask is all ones). The map is affine and
    the region convex, so checking the box's corners is enough; the bound is kept a hair
    inside so that nearest-pixel rounding can never disagree with the mask warp."""
    rows, cols = shape
    lo_x, hi_x = math.ceil(margin) - 0.49, cols - math.ceil(margin) - 0.51
    lo_y, hi_y = math.ceil(margin) - 0.49, rows - math.ceil(margin) - 0.51
    (a00, a01, b0), (a10, a11, b1) = shifted.tolist()
    for c in (0, size[0] - 1):
        for r in (0, size[1] - 1):
            x, y = a00 * c + a01 * r + b0, a10 * c + a11 * r + b1
            if not (lo_x <= x <= hi_x and lo_y <= y <= hi_y):
                return False
    return True


def warp_box(
    moving: np.ndarray, affine: np.ndarray, box: Box, margin: float
) -> tuple[np.ndarray, np.ndarray | None]:
    """The moving frame resampled (bilinear) on `box` of the reference grid, and the overlap
    mask there (float32 0/1): box pixels whose nearest moving pixel lies `margin` px or more
    inside the moving frame (a nearest-neighbour warp of a precomputed image). The mask is
    None when it would be all ones (the box lies wholly inside, as for a pure translation)."""
    # Sample only the box: its pixel (c, r) is reference pixel (c + c0, r + r0).
    r0, c0 = box[0].start, box[1].start
    shifted = affine.copy()
    shifted[:, 2] += affine[:, 0] * c0 + affine[:, 1] * r0
    size = (box[1].stop - c0, box[0].stop - r0)
    warped = cv2.warpAffine(
        moving,
        shifted,
        size,
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )
    if _box_inside(shifted, size, moving.shape, margin):
        return warped, None
    mask = cv2.warpAffine(
        _inside(moving.shape, margin),
        shifted,
        size,
        flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
    )
    return warped, mask

"""The generated sea floor: sand with ripples and grain, rubble, rocks, shells, algae and
uneven light, as one grey uint8 image whose pixel grid is the world frame.

Built as a relief (height, px) lit from one side plus an albedo (grey level), both sums of
band-limited noise (small random grids enlarged by cv2.resize) and drawn objects. Features
are clustered by large-scale masks so that wide stretches hold nothing but sand. Everything
is drawn from one ``numpy`` generator seeded by ``seed``: the same seed gives the same bytes.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from uwmap.common.errors import MissionError

GENERATOR_VERSION = 1  # bump when the picture changes: it keys the on-disk cache


class SceneError(MissionError):
    """The scene a mission names cannot be read or used; the message says which file and why
    (a bad mission, as the user gave it: exit code 2)."""


def smooth_noise(
    rng: np.random.Generator,
    shape: tuple[int, int],
    cell_px: float,
    amplitude: float = 1.0,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Noise of standard deviation ~``amplitude`` with no detail finer than about ``cell_px``
    (float32), written into ``out`` if given: a random grid enlarged by cubic interpolation,
    coarse grids in two stages (cubic to 4 px cells, then linear) to save time."""
    h, w = shape
    out = np.empty(shape, np.float32) if out is None else out
    if cell_px < 16:
        small = rng.standard_normal((math.ceil(h / cell_px) + 1, math.ceil(w / cell_px) + 1))
        small = small.astype(np.float32)
        cv2.resize(small, (w, h), dst=out, interpolation=cv2.INTER_CUBIC)
        out *= np.float32(amplitude / max(float(out[::16, ::16].std()), 1e-6))
        return out
    stage = cell_px / 4
    grid = rng.standard_normal((int(h / cell_px) + 4, int(w / cell_px) + 4)).astype(np.float32)
    size = (round(grid.shape[1] * cell_px / 4), round(grid.shape[0] * cell_px / 4))
    middle = cv2.resize(grid, size, interpolation=cv2.INTER_CUBIC)
    middle *= np.float32(amplitude / max(float(middle.std()), 1e-6))
    # dst pixel (x, y) samples middle at (x / 4 + offset): the grid's first cells are margin
    m = np.float32([[0.25, 0, 1.5 * stage], [0, 0.25, 1.5 * stage]])
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    cv2.warpAffine(middle, m, (w, h), dst=out, flags=flags, borderMode=cv2.BORDER_REFLECT)
    return out


def _ramp(field: np.ndarray, low: float, high: float) -> np.ndarray:
    """In place: 0 below ``low``, 1 above ``high``, linear between (noise to patch masks)."""
    field -= np.float32(low)
    field *= np.float32(1.0 / (high - low))
    return np.clip(field, 0.0, 1.0, out=field)


def generate_scene(*, width_px: int, height_px: int, seed: int) -> np.ndarray:
    """The sea floor as a (height_px, width_px) uint8 image."""
    rng = np.random.default_rng([GENERATOR_VERSION, seed])
    shape = (height_px, width_px)
    scratch = np.empty(shape, np.float32)
    rubble = _ramp(smooth_noise(rng, shape, 420.0), 0.5, 1.1)  # ~22% of the floor
    algae_zone = _ramp(smooth_noise(rng, shape, 520.0), 0.8, 1.6)
    relief = _sand_relief(rng, shape, scratch)
    _add_pebbles(rng, relief, rubble, scratch)
    albedo = _sand_albedo(rng, rubble, scratch)
    _draw_rocks(rng, relief, albedo, rubble)
    _draw_shells(rng, albedo, rubble)
    _draw_algae(rng, albedo, algae_zone, scratch)
    image = _lit(relief, albedo, scratch)
    image *= _illumination(rng, shape, out=relief)
    cv2.GaussianBlur(image, (0, 0), 0.6, dst=image)  # optics of the survey camera
    image += np.float32(0.5)
    return np.clip(image, 0, 255, out=image).astype(np.uint8)


def _sand_relief(rng: np.random.Generator, shape: tuple[int, int], scratch) -> np.ndarray:
    """Ripples whose crests bend, break and fade, over a soft undulating bed (height, px)."""
    h, w = shape
    theta = rng.uniform(0, math.pi)
    k = 2 * math.pi / 30.0  # ripple wavelength 30 px
    xs = np.arange(w, dtype=np.float32) * np.float32(k * math.cos(theta))
    ys = np.arange(h, dtype=np.float32) * np.float32(k * math.sin(theta))
    phase = np.add(xs[None, :], ys[:, None])
    phase += smooth_noise(rng, shape, 600.0, 9.0, out=scratch)  # crests bend
    phase += smooth_noise(rng, shape, 90.0, 1.3, out=scratch)  # and wander
    relief = np.sin(phase)
    phase *= 2
    phase += np.float32(0.8)
    np.sin(phase, out=phase)
    phase *= np.float32(0.3)
    relief += phase  # a steeper lee side
    strength = _ramp(smooth_noise(rng, shape, 700.0, out=phase), -0.7, 1.0)
    strength *= smooth_noise(rng, shape, 45.0, 0.5, out=scratch) + np.float32(1.6)
    relief *= strength  # ripples come and go; wide stretches are flat
    relief += smooth_noise(rng, shape, 160.0, 2.5, out=scratch)
    relief += smooth_noise(rng, shape, 14.0, 0.5, out=scratch)
    return relief


def _add_pebbles(rng: np.random.Generator, relief, rubble, scratch) -> None:
    """Gravel in the rubble patches: rounded bumps where band-limited noise is high."""
    bumps = smooth_noise(rng, relief.shape, 6.0, out=scratch)
    bumps -= np.float32(0.5)
    np.maximum(bumps, 0, out=bumps)
    bumps *= rubble
    bumps *= np.float32(2.2)
    relief += bumps


def _sand_albedo(rng: np.random.Generator, rubble, scratch) -> np.ndarray:
    """Grey level of the bed: sediment patches, mottling and grain, rougher in rubble."""
    shape = rubble.shape
    albedo = smooth_noise(rng, shape, 300.0, 9.0)
    albedo += np.float32(138.0)
    albedo += smooth_noise(rng, shape, 45.0, 4.0, out=scratch)
    grain = smooth_noise(rng, shape, 3.0, out=scratch)
    grain *= rubble * np.float32(14.0) + np.float32(5.0)
    albedo += grain
    gravel = smooth_noise(rng, shape, 8.0, 14.0, out=scratch)
    gravel -= np.float32(8.0)
    gravel *= rubble
    albedo += gravel
    return albedo


def _draw_rocks(rng: np.random.Generator, relief, albedo, rubble) -> None:
    """Rocks and cobbles: lumpy domes with their own tone and a shadow, mostly in rubble."""
    h, w = relief.shape
    for _ in range(int(h * w / 20_000)):
        x, y = rng.uniform(0, w), rng.uniform(0, h)
        if rubble[int(y), int(x)] < rng.uniform(0.0, 1.0) and rng.uniform() > 0.03:
            continue
        r = float(np.clip(rng.lognormal(math.log(9), 0.6), 4, 70))
        x0, x1 = max(int(x - 1.6 * r), 0), min(int(x + 1.8 * r) + 2, w)
        y0, y1 = max(int(y - 1.6 * r), 0), min(int(y + 1.8 * r) + 2, h)
        yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
        dx, dy = xx - np.float32(x), yy - np.float32(y)
        ang = np.arctan2(dy, dx)
        lumps = sum(
            rng.uniform(-0.15, 0.15) * np.cos(n * ang + rng.uniform(0, 6.3)) for n in (2, 3, 5)
        )
        dist2 = (dx * dx + dy * dy) / (r * (1 + lumps)) ** 2
        dome = np.sqrt(np.clip(1 - dist2, 0, 1))
        cover = np.clip(dome * 5, 0, 1)  # a soft rim, not a cut-out
        # the shadow falls away from the light (upper left): the dome moved down-right
        shift = np.float32([[1, 0, 0.35 * r], [0, 1, 0.35 * r]])
        shadow = cv2.warpAffine(cover, shift, cover.shape[::-1])
        shadow = cv2.GaussianBlur(shadow, (0, 0), 0.15 * r + 1)
        texture = cv2.GaussianBlur(rng.standard_normal(dome.shape).astype(np.float32), (0, 0), 1.5)
        tone = np.float32(rng.uniform(90, 185)) + np.float32(30) * texture
        patch = albedo[y0:y1, x0:x1]
        patch *= 1 - np.float32(0.45) * shadow * (1 - cover)
        patch += cover * (tone - patch)
        relief[y0:y1, x0:x1] += dome * np.float32(0.5 * r)


def _draw_shells(rng: np.random.Generator, albedo, rubble) -> None:
    """Shell fragments (bright) and debris (dark): small ellipses, denser in rubble."""
    h, w = albedo.shape
    density = _ramp(smooth_noise(rng, (h // 64 + 1, w // 64 + 1), 4.0), -1.0, 1.5)
    count = int(h * w / 1100)
    xs, ys = rng.uniform(0, w, count), rng.uniform(0, h, count)
    gx, gy = (xs // 64).astype(int), (ys // 64).astype(int)
    here = np.maximum(density[gy, gx], rubble[ys.astype(int), xs.astype(int)])
    keep = rng.uniform(0, 1, count) < 0.1 + 0.9 * here
    for x, y in zip(xs[keep], ys[keep], strict=True):
        big = rng.uniform() < 0.03
        a = rng.uniform(3, 8) if big else rng.uniform(0.6, 2.4)
        b = a * rng.uniform(0.4, 1.0)
        bright = rng.uniform() < 0.75
        tone = rng.uniform(165, 235) if bright else rng.uniform(60, 100)
        # 2 bits of sub-pixel position and size keep the small ones round
        centre, axes = (round(x * 4), round(y * 4)), (max(round(a * 4), 2), max(round(b * 4), 2))
        cv2.ellipse(albedo, centre, axes, rng.uniform(0, 180), 0, 360, tone, -1, cv2.LINE_AA, 2)
        if big:  # a whole shell: a shaded hollow and a rib
            inner = (axes[0] * 2 // 3, axes[1] * 2 // 3)
            offset = (centre[0] + axes[0] // 6, centre[1] + axes[1] // 6)
            cv2.ellipse(albedo, offset, inner, 0, 0, 360, tone - 35, -1, cv2.LINE_AA, 2)
            cv2.ellipse(albedo, centre, axes, 0, 200, 340, tone - 80, 1, cv2.LINE_AA, 2)


def _draw_algae(rng: np.random.Generator, albedo, zone, scratch) -> None:
    """Dark fuzzy algae clumps and blades of seagrass, only in a few zones."""
    h, w = albedo.shape
    clumps = smooth_noise(rng, albedo.shape, 60.0, out=scratch)
    clumps += smooth_noise(rng, albedo.shape, 6.0, 0.5)  # ragged edges
    _ramp(clumps, 0.6, 1.8)
    clumps *= zone
    hair = smooth_noise(rng, albedo.shape, 2.5, 0.3)  # filaments
    hair += np.float32(0.7)
    clumps *= hair
    clumps *= np.float32(-0.5)
    clumps += 1
    albedo *= clumps
    for _ in range(int(h * w / 20_000)):
        x, y = rng.uniform(0, w), rng.uniform(0, h)
        if zone[int(y), int(x)] < rng.uniform(0.05, 1.0):
            continue
        length, ang = rng.uniform(15, 70), rng.uniform(0, 2 * math.pi)
        bend = rng.uniform(-0.03, 0.03)
        s = np.linspace(0, length, 8)
        pts = np.column_stack([x + s * np.cos(ang + bend * s), y + s * np.sin(ang + bend * s)])
        tone = rng.uniform(60, 100)
        thick = int(rng.integers(1, 3))
        cv2.polylines(
            albedo, [np.round(pts * 4).astype(np.int32)], False, tone, thick, cv2.LINE_AA, 2
        )


def _lit(relief: np.ndarray, albedo: np.ndarray, scratch) -> np.ndarray:
    """Shade the relief by light from the upper left: slopes facing it are brighter."""
    slope = cv2.Sobel(relief, cv2.CV_32F, 1, 0, ksize=3)
    slope += cv2.Sobel(relief, cv2.CV_32F, 0, 1, ksize=3, dst=scratch)
    slope *= np.float32(-0.125 * 0.35)  # Sobel sums 8 px differences; light from -x, -y
    np.clip(slope, -0.6, 0.6, out=slope)
    slope += np.float32(1)
    slope *= albedo
    return slope


def _illumination(rng: np.random.Generator, shape: tuple[int, int], out) -> np.ndarray:
    """Uneven light over the survey: broad bright and dim zones and a gentle gradient."""
    light = smooth_noise(rng, shape, 1400.0, 0.1, out=out)
    light += np.linspace(0.94, 1.06, shape[1], dtype=np.float32)[None, :]
    return light

"""Spectral registration: known similarities, the sign convention, trust, covariance, bad input."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uwmap.robot_agent.registration import (
    Guess,
    PreparedFrame,
    Registration,
    RegistrationInputError,
    prepare_frame,
    register,
)
from uwmap.robot_agent.registration import refine as registration_refine
from uwmap.robot_agent.registration import warp as registration_warp

N = 128
SAND_PHOTO = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
SAND_PHOTO = SAND_PHOTO / "seabed_sand_1920x1080.png"


# ---------------------------------------------------------------- synthetic factory


def texture(seed: int = 0, size: int = 512) -> np.ndarray:
    """Sand-like grey texture: smooth noise at two scales plus a few blobs (float32, 0..255)."""
    rng = np.random.default_rng(seed)

    def noise(sigma: float) -> np.ndarray:
        n = cv2.GaussianBlur(rng.standard_normal((size, size)).astype(np.float32), (0, 0), sigma)
        return n / n.std()

    img = noise(1.5) + 0.8 * noise(5.0)
    y, x = np.mgrid[0:size, 0:size]
    for _ in range(12):
        cx, cy, r = rng.uniform(0, size), rng.uniform(0, size), rng.uniform(4, 14)
        img += rng.choice([-2.0, 2.0]) * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * r * r))
    return np.clip(128 + 30 * img / img.std(), 0, 255).astype(np.float32)


TEXTURE = texture()


def render(
    tex: np.ndarray,
    centre: tuple[float, float],
    heading: float,
    scale: float,
    shape: tuple[int, int] = (N, N),
    interpolation: int = cv2.INTER_CUBIC,
) -> np.ndarray:
    """Frame whose centred pixel q sees texture point centre + scale R(heading) q."""
    rows, cols = shape
    c, s = np.cos(heading), np.sin(heading)
    a = scale * np.array([[c, -s], [s, c]])
    t = np.asarray(centre) - a @ np.array([(cols - 1) / 2, (rows - 1) / 2])
    m = np.hstack([a, t[:, None]])
    return cv2.warpAffine(
        tex,
        m,
        (cols, rows),
        flags=interpolation | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REFLECT,
    )


def similar_pair(
    dx: float,
    dy: float,
    rot: float,
    scale: float,
    heading: float = 0.3,
    shape: tuple[int, int] = (N, N),
    tex: np.ndarray = TEXTURE,
) -> tuple[np.ndarray, np.ndarray]:
    """(reference, moving) with p_reference = scale R(rot) p_moving + (dx, dy), as uint8."""
    centre = np.array(tex.shape[::-1], float) / 2
    c, s = np.cos(heading), np.sin(heading)
    centre_moving = centre + np.array([c * dx - s * dy, s * dx + c * dy])
    ref = render(tex, tuple(centre), heading, 1.0, shape)
    mov = render(tex, tuple(centre_moving), heading + rot, scale, shape)
    return (
        np.clip(np.rint(ref), 0, 255).astype(np.uint8),
        np.clip(np.rint(mov), 0, 255).astype(np.uint8),
    )


def reg(ref: np.ndarray, mov: np.ndarray) -> Registration:
    return register(prepare_frame(ref), prepare_frame(mov))


def wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def assert_close(
    r: Registration,
    dx: float,
    dy: float,
    rot: float,
    scale: float,
    tol_px: float = 0.1,
    tol_rad: float = 0.002,
    tol_scale: float = 0.003,
) -> None:
    assert r.trusted, r.reason
    assert abs(r.dx_px - dx) < tol_px and abs(r.dy_px - dy) < tol_px, (r, dx, dy)
    assert abs(wrap(r.rotation_rad - rot)) < tol_rad, (r.rotation_rad, rot)
    assert abs(r.scale / scale - 1) < tol_scale, (r.scale, scale)


# ---------------------------------------------------------------- known similarities


@pytest.mark.parametrize(
    ("dx", "dy", "rot_deg", "scale"),
    [
        (0.0, 0.0, 0.0, 1.0),
        (12.3, -7.6, 0.0, 1.0),
        (-35.0, 28.0, 0.0, 1.0),
        (5.5, 3.25, 30.0, 1.0),
        (-20.0, 10.0, -120.0, 1.1),
        (15.0, 25.0, 179.0, 0.9),
        (-3.0, -30.0, -179.5, 1.0),
        (8.0, -12.0, 90.0, 0.86),
        (-10.0, 4.0, 45.0, 1.15),
        (60.0, 5.0, 0.0, 1.0),  # translation up to half a frame
        (-10.0, 58.0, 20.0, 1.0),
        (3.0, -4.0, 12.0, 0.8),  # the ends of the scale range
        (-6.0, 2.0, -160.0, 1.25),
    ],
)
def test_recovers_known_similarity(dx: float, dy: float, rot_deg: float, scale: float) -> None:
    rot = np.radians(rot_deg)
    assert_close(reg(*similar_pair(dx, dy, rot, scale)), dx, dy, rot, scale)


def test_sign_convention_matches_cv2_get_rotation_matrix() -> None:
    # warpAffine with getRotationMatrix2D(c, +angle, s) turns content the other way to our
    # R(rotation): between the original (reference) and the warped frame (moving) we report
    # rotation = +radians(angle), scale = 1/s, and the shift t added to the matrix shows up
    # as -(1/s) R(angle) t.
    big = TEXTURE[64:448, 64:448].copy()  # 384 x 384, centre 191.5 = centre of the crop
    centre = ((big.shape[1] - 1) / 2, (big.shape[0] - 1) / 2)
    angle_deg, s, t = 25.0, 1.08, np.array([6.0, -4.0])
    m = cv2.getRotationMatrix2D(centre, angle_deg, s)
    m[:, 2] += t
    warped = cv2.warpAffine(big, m, big.shape[::-1], flags=cv2.INTER_CUBIC)
    crop = (slice(128, 256), slice(128, 256))
    r = reg(big[crop].astype(np.uint8), warped[crop].astype(np.uint8))
    a = np.radians(angle_deg)
    rot_a = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    expect = -(rot_a @ t) / s
    assert_close(r, expect[0], expect[1], a, 1 / s)


def test_result_maps_moving_onto_reference() -> None:
    # Resampling the moving frame through the returned similarity reproduces the reference.
    ref, mov = similar_pair(14.0, -9.0, np.radians(40.0), 1.07)
    r = reg(ref, mov)
    c = (N - 1) / 2
    a = r.scale * np.array(
        [
            [np.cos(r.rotation_rad), -np.sin(r.rotation_rad)],
            [np.sin(r.rotation_rad), np.cos(r.rotation_rad)],
        ]
    )
    m = np.hstack([a, (np.array([c, c]) + [r.dx_px, r.dy_px] - a @ [c, c])[:, None]])
    back = cv2.warpAffine(mov.astype(np.float32), m, (N, N), flags=cv2.INTER_CUBIC)
    inside = cv2.warpAffine(np.ones((N, N), np.float32), m, (N, N)) > 0.999
    inside = cv2.erode(inside.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    diff = back[inside] - ref.astype(np.float32)[inside]
    assert inside.mean() > 0.4
    assert np.sqrt(np.mean(diff**2)) < 0.15 * ref.std()


def test_swapping_frames_inverts_the_similarity() -> None:
    ref, mov = similar_pair(-18.0, 11.0, np.radians(-65.0), 0.92)
    ab, ba = reg(ref, mov), reg(mov, ref)
    assert abs(wrap(ab.rotation_rad + ba.rotation_rad)) < 0.002
    assert abs(ab.scale * ba.scale - 1) < 0.003
    # t_ba = -(1/s) R(-rot) t_ab
    c, s = np.cos(-ab.rotation_rad), np.sin(-ab.rotation_rad)
    t = -np.array([c * ab.dx_px - s * ab.dy_px, s * ab.dx_px + c * ab.dy_px]) / ab.scale
    assert np.allclose([ba.dx_px, ba.dy_px], t, atol=0.1)


def test_any_frame_size() -> None:
    shape = (96, 160)
    dx, dy, rot, scale = 9.0, -6.0, np.radians(-150.0), 1.05
    r = reg(*similar_pair(dx, dy, rot, scale, shape=shape))
    assert_close(r, dx, dy, rot, scale)


def test_dtypes_agree() -> None:
    ref, mov = similar_pair(7.0, 3.0, 0.5, 1.02)
    base = reg(ref, mov)
    for conv in (np.float32, np.float64, lambda a: a.astype(np.uint16) * 200):
        other = reg(
            conv(ref) if callable(conv) else ref.astype(conv),
            conv(mov) if callable(conv) else mov.astype(conv),
        )
        assert abs(other.dx_px - base.dx_px) < 1e-3 and abs(other.scale - base.scale) < 1e-5


def test_noisy_jpeg_pair_still_registers() -> None:
    rng = np.random.default_rng(5)
    dx, dy, rot, scale = -22.0, 17.0, np.radians(100.0), 1.08

    def degrade(img: np.ndarray) -> np.ndarray:
        noisy = np.clip(img + rng.normal(0, 0.05 * img.std(), img.shape), 0, 255)
        ok, buf = cv2.imencode(".jpg", noisy.astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 30])
        return cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)

    ref, mov = similar_pair(dx, dy, rot, scale)
    assert_close(
        reg(degrade(ref), degrade(mov)),
        dx,
        dy,
        rot,
        scale,
        tol_px=0.3,
        tol_rad=0.005,
        tol_scale=0.006,
    )


@pytest.mark.skipif(not SAND_PHOTO.exists(), reason="shared sand photo not present")
def test_real_sand_photo() -> None:
    sand = cv2.imread(str(SAND_PHOTO), cv2.IMREAD_GRAYSCALE).astype(np.float32)
    dx, dy, rot, scale = 21.0, -13.0, np.radians(-70.0), 0.93
    r = reg(*similar_pair(dx, dy, rot, scale, heading=1.1, tex=sand))
    assert_close(r, dx, dy, rot, scale, tol_px=0.2, tol_rad=0.003, tol_scale=0.004)


SIMILARITY = st.tuples(
    st.floats(-35, 35), st.floats(-35, 35), st.floats(-np.pi, np.pi), st.floats(0.87, 1.13)
)
BATCH = 10


@settings(max_examples=12, deadline=None)
@given(cases=st.lists(SIMILARITY, min_size=BATCH, max_size=BATCH))
def test_trusted_results_are_right(cases: list[tuple[float, float, float, float]]) -> None:
    trusted = 0
    for dx, dy, rot, scale in cases:
        r = reg(*similar_pair(dx, dy, rot, scale, heading=0.7))
        if r.trusted:  # never trusted and wrong
            trusted += 1
            assert_close(r, dx, dy, rot, scale, tol_px=0.3, tol_rad=0.005, tol_scale=0.006)
    # ... and not right by trusting nothing: 300 random draws from this range and the 243
    # corners of its grid (dx, dy in {-35, 0, 35}, 9 angles, 3 scales) are all trusted
    assert trusted >= BATCH - 1, f"only {trusted} of {BATCH} trusted: {cases}"


# ---------------------------------------------------------------- covariance and trust


def test_covariance_is_symmetric_psd_and_small_for_a_good_match() -> None:
    r = reg(*similar_pair(10.0, 5.0, 0.4, 1.03))
    cov = r.covariance
    assert cov.shape == (4, 4) and np.all(np.isfinite(cov))
    assert np.allclose(cov, cov.T)
    assert np.linalg.eigvalsh(cov).min() > 0
    assert np.sqrt(cov[0, 0]) < 0.2 and np.sqrt(cov[2, 2]) < 0.005


def test_covariance_is_consistent_with_errors() -> None:
    # Mean NEES per dimension over a small Monte-Carlo (the bench runs the big one).
    rng = np.random.default_rng(11)
    nees = []
    for _ in range(25):
        dx, dy = rng.uniform(-30, 30, 2)
        rot, scale = rng.uniform(-np.pi, np.pi), rng.uniform(0.88, 1.12)
        r = reg(*similar_pair(dx, dy, rot, scale, heading=rng.uniform(-3, 3)))
        if r.trusted:
            e = np.array(
                [r.dx_px - dx, r.dy_px - dy, wrap(r.rotation_rad - rot), np.log(r.scale / scale)]
            )
            nees.append(e @ np.linalg.solve(r.covariance, e) / 4)
    assert len(nees) >= 23
    assert 0.25 < np.mean(nees) < 4.0


def test_non_overlapping_frames_are_rejected() -> None:
    rng = np.random.default_rng(3)
    for i in range(6):
        a = render(TEXTURE, (110.0, 110.0 + 40 * i % 300), rng.uniform(-3, 3), 1.0)
        b = render(TEXTURE, (400.0, 400.0 - 40 * i % 300), rng.uniform(-3, 3), 1.0)
        r = reg(a.astype(np.uint8), b.astype(np.uint8))
        assert not r.trusted and r.reason


def test_constant_frame_gives_a_rejected_match() -> None:
    flat = prepare_frame(np.full((N, N), 77, np.uint8))
    assert isinstance(flat, PreparedFrame) and flat.featureless
    good = prepare_frame(similar_pair(0, 0, 0, 1)[0])
    for r in (register(flat, good), register(good, flat), register(flat, flat)):
        assert not r.trusted and "featureless" in r.reason
        assert np.all(np.isfinite(r.covariance)) and np.linalg.eigvalsh(r.covariance).min() > 0


def test_no_bias_adds_up_along_a_straight_leg() -> None:
    # Consecutive frames 30.68 px apart (the default mission's step), rendered exactly
    # (Lanczos): every pair has the same sub-pixel shift, so a per-pair bias would add up
    # along the leg. Before the polish left the frames' edges out it was -0.016 px per step.
    step = 30.68
    errors = []
    for heading in (0.0, 0.3, 2.0, -1.2):
        forward = np.array([np.cos(heading), np.sin(heading)])
        frames = []
        for k in range(8):
            centre = tuple(256.0 + (k - 3.5) * step * forward)
            img = render(TEXTURE, centre, heading, 1.0, interpolation=cv2.INTER_LANCZOS4)
            frames.append(prepare_frame(np.clip(np.rint(img), 0, 255).astype(np.uint8)))
        for ref, mov in zip(frames[:-1], frames[1:], strict=True):
            r = register(ref, mov, guess=Guess(0.0, 1.0))
            assert r.trusted, r.reason
            errors.append((r.dx_px - step, r.dy_px))
    e = np.array(errors)
    assert abs(e[:, 0].mean()) < 0.012 and abs(e[:, 1].mean()) < 0.005, e.mean(axis=0)
    assert np.sqrt(np.mean(e**2)) < 0.02


# ---------------------------------------------------------------- guided registration


@pytest.mark.parametrize(
    ("dx", "dy", "rot_deg", "scale", "guess_rot_deg", "guess_scale"),
    [
        (12.3, -7.6, 0.0, 1.0, 0.0, 1.0),  # what a translation-only method assumes
        (-20.0, 10.0, -120.0, 1.1, -117.0, 1.1),  # a pose graph's guess, 3 degrees off
        (15.0, 25.0, 179.0, 0.9, -179.0, 0.905),  # across the +-180 degree seam
        (8.0, -12.0, 90.0, 0.86, 90.0 + 360.0, 0.86),  # a full turn more is the same guess
    ],
)
def test_a_good_guess_skips_the_rotation_search_and_agrees(
    dx: float, dy: float, rot_deg: float, scale: float, guess_rot_deg: float, guess_scale: float
) -> None:
    ref, mov = (prepare_frame(x) for x in similar_pair(dx, dy, np.radians(rot_deg), scale))
    guided = register(ref, mov, guess=Guess(np.radians(guess_rot_deg), guess_scale))
    # The log-polar spectrum is computed on first use, by the rotation search only.
    assert "lp_spectrum" not in vars(ref) and "lp_spectrum" not in vars(mov)
    assert_close(guided, dx, dy, np.radians(rot_deg), scale)
    # The same optimum as the full search, to well within its own uncertainty (both stop
    # at the polish's step tolerance, from different starts).
    plain = register(ref, mov)
    diff = [
        guided.dx_px - plain.dx_px,
        guided.dy_px - plain.dy_px,
        wrap(guided.rotation_rad - plain.rotation_rad),
        np.log(guided.scale / plain.scale),
    ]
    assert np.all(np.abs(diff) < np.sqrt(np.diag(plain.covariance))), (diff, plain.covariance)


@pytest.mark.parametrize("guess_rot_deg", [180.0, 90.0, -60.0])
def test_a_wrong_guess_costs_the_search_not_the_answer(guess_rot_deg: float) -> None:
    dx, dy, rot, scale = -10.0, 4.0, np.radians(45.0), 1.15
    ref, mov = (prepare_frame(x) for x in similar_pair(dx, dy, rot, scale))
    r = register(ref, mov, guess=Guess(rot + np.radians(guess_rot_deg), 1.0))
    assert "lp_spectrum" in vars(ref)  # the full search ran
    assert_close(r, dx, dy, rot, scale)


def test_a_guess_half_a_turn_off_is_resolved_without_the_search() -> None:
    dx, dy, rot, scale = -10.0, 4.0, np.radians(45.0), 1.15
    ref, mov = (prepare_frame(x) for x in similar_pair(dx, dy, rot, scale))
    r = register(ref, mov, guess=Guess(rot + np.pi, scale))
    assert r.search == "guess" and "lp_spectrum" not in vars(ref)
    assert_close(r, dx, dy, rot, scale)


def test_without_search_only_the_guess_is_polished() -> None:
    dx, dy, rot, scale = -10.0, 4.0, np.radians(45.0), 1.15
    ref, mov = (prepare_frame(x) for x in similar_pair(dx, dy, rot, scale))
    wrong = register(ref, mov, guess=Guess(rot + np.radians(60.0), scale), search=False)
    assert not wrong.trusted and "lp_spectrum" not in vars(ref)  # no rotation search ran
    right = register(ref, mov, guess=Guess(rot + np.radians(1.0), scale), search=False)
    assert right.search == "guess"
    assert_close(right, dx, dy, rot, scale)
    nothing = register(ref, mov, guess=Guess(rot, 3.0), search=False)  # a scale not tried
    assert not nothing.trusted and nothing.reason == "no guess to polish"


def test_without_the_every_rotation_search_a_wrong_guess_still_gets_the_spectral_start(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from uwmap.robot_agent.registration import pair

    def not_searched(*args: object) -> None:
        raise AssertionError("the every-rotation search ran")

    monkeypatch.setattr(pair, "exhaustive_start", not_searched)
    dx, dy, rot, scale = -10.0, 4.0, np.radians(45.0), 1.15
    ref, mov = (prepare_frame(x) for x in similar_pair(dx, dy, rot, scale))
    r = register(ref, mov, guess=Guess(rot + np.radians(60.0), scale), every_rotation=False)
    assert r.search == "spectral"
    assert_close(r, dx, dy, rot, scale)
    a = prepare_frame(render(TEXTURE, (110.0, 110.0), 0.4, 1.0).astype(np.uint8))
    b = prepare_frame(render(TEXTURE, (400.0, 400.0), -1.9, 1.0).astype(np.uint8))
    assert not register(a, b, guess=Guess(0.4, 1.0), every_rotation=False).trusted


@pytest.mark.parametrize("scale", [1e-300, 0.5, 3.0, 1e300])
def test_a_guessed_scale_out_of_range_is_not_tried(scale: float) -> None:
    dx, dy, rot = 5.5, 3.25, np.radians(30.0)
    ref, mov = (prepare_frame(x) for x in similar_pair(dx, dy, rot, 1.0))
    r = register(ref, mov, guess=Guess(rot, scale))
    assert r.search != "guess"
    assert_close(r, dx, dy, rot, 1.0)


def test_a_guess_does_not_make_disjoint_frames_match() -> None:
    a = prepare_frame(render(TEXTURE, (110.0, 110.0), 0.4, 1.0).astype(np.uint8))
    b = prepare_frame(render(TEXTURE, (400.0, 400.0), -1.9, 1.0).astype(np.uint8))
    for rot in (0.0, -2.3, 1.0):
        assert not register(a, b, guess=Guess(rot, 1.0)).trusted


@pytest.mark.parametrize(
    "guess", [(float("nan"), 1.0), (0.0, 0.0), (0.0, -1.0), (0.0, float("inf")), "ab", (1, 2, 3)]
)
def test_a_bad_guess_is_a_clear_error(guess: object) -> None:
    a = prepare_frame(similar_pair(0, 0, 0, 1)[0])
    with pytest.raises(RegistrationInputError, match="bad_guess"):
        register(a, a, guess=guess)  # type: ignore[arg-type]


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-30, 30),
    st.floats(-30, 30),
    st.floats(-0.2, 0.2) | st.just(0.0),
    st.floats(-0.1, 0.1) | st.just(0.0),
    st.sampled_from(
        [(3.5, 1), (registration_refine.EDGE_MARGIN_PX, registration_refine.REFERENCE_MARGIN)]
    ),
)
def test_the_overlap_mask_is_skipped_only_when_it_is_all_ones(
    dx: float, dy: float, rot: float, log_s: float, margins: tuple[float, int]
) -> None:
    moving = np.zeros((N, N), np.float32)
    margin, reference_margin = margins
    affine = registration_warp.sampling_affine((N, N), dx, dy, rot, log_s)
    box = registration_warp.overlap_box(affine, (N, N), margin, reference_margin)
    if box is None:
        return
    _, mask = registration_warp.warp_box(moving, affine, box, margin)
    if mask is None:
        # What the mask would have been: the nearest-neighbour warp of the inside image.
        r0, c0 = box[0].start, box[1].start
        shifted = affine.copy()
        shifted[:, 2] += affine[:, 0] * c0 + affine[:, 1] * r0
        full = cv2.warpAffine(
            registration_warp._inside((N, N), margin),
            shifted,
            (box[1].stop - c0, box[0].stop - r0),
            flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
        )
        assert full.min() == 1.0
    elif rot == 0.0 and log_s == 0.0:
        # A pure translation needs none, unless a box edge samples the moving frame exactly
        # half-way between pixels, where nearest-pixel rounding may fall either side.
        half_way = [abs(v % 1 - 0.5) < 0.02 for v in (dx, dy)]
        assert any(half_way), "a pure translation needs no mask"


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("image", "reason"),
    [
        ([[1, 2], [3, 4]], "not_an_array"),
        (np.zeros((N, N, 3), np.uint8), "wrong_shape"),
        (np.zeros(N, np.uint8), "wrong_shape"),
        (np.zeros((N, N), complex), "wrong_dtype"),
        (np.zeros((N, N), bool), "wrong_dtype"),
        (np.zeros((16, 16), np.uint8), "too_small"),
        (np.where(np.eye(N) > 0, np.nan, 1.0), "non_finite"),
        (np.where(np.eye(N) > 0, np.inf, 1.0).astype(np.float32), "non_finite"),
    ],
)
def test_bad_input_raises_a_clear_error(image: object, reason: str) -> None:
    with pytest.raises(RegistrationInputError) as info:
        prepare_frame(image)  # type: ignore[arg-type]
    assert info.value.reason == reason
    assert isinstance(info.value, ValueError)


def test_expected_shape_is_checked() -> None:
    with pytest.raises(RegistrationInputError, match="wrong_shape"):
        prepare_frame(np.ones((N, N + 2), np.uint8), expected_shape=(N, N))


def test_frames_of_different_sizes_are_refused() -> None:
    a = prepare_frame(similar_pair(0, 0, 0, 1)[0])
    b = prepare_frame(similar_pair(0, 0, 0, 1, shape=(96, 160))[0])
    with pytest.raises(RegistrationInputError, match="shape_mismatch"):
        register(a, b)


def test_untrusted_results_carry_no_weight() -> None:
    a = render(TEXTURE, (110.0, 110.0), 0.4, 1.0).astype(np.uint8)
    b = render(TEXTURE, (400.0, 400.0), -1.9, 1.0).astype(np.uint8)
    r = reg(a, b)
    assert not r.trusted
    assert np.linalg.eigvalsh(r.covariance).min() >= 1.0


def test_a_runaway_gauss_newton_step_is_a_failed_polish_not_an_exception(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A nearly singular normal matrix (a garbled peer image) solved to a log-scale step of
    5e4, and composing it overflowed exp(): the agent's step raised. Such a step is a
    failed polish, and the registration goes on to its other starts or says why not."""
    real_solve = registration_refine.cv2.solve

    def runaway(hess, grad):
        ok, step = real_solve(hess, grad)
        return ok, np.array([[1.5e6], [1.4e6], [-1.2e3], [5.4e4]])

    monkeypatch.setattr(registration_refine.cv2, "solve", runaway)
    ref, mov = (prepare_frame(x) for x in similar_pair(5.0, 3.0, 0.2, 1.0))
    r = register(ref, mov, guess=Guess(0.2, 1.0))
    assert not r.trusted

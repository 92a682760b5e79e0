"""Benchmark of the spectral registration against its Python peers, on one core.

    python bench/registration.py --json bench/results/registration.json

Pairs of 128x128 frames are cut from three textures (`generated`, `sand_photo`, `gravel`) with a
known similarity, under two conditions (`clean`; `noisy`: Gaussian noise of 5% of the frame's
std, then JPEG quality 30). The same pairs go through every method. Prints a table and writes
results[method][texture][condition] = {trans_rms_px, rot_rms_deg, scale_rms_pct, success_rate,
ms_prepared, ms_cold, nees_ratio, false_accept_rate}, null where a figure does not apply.

The `realistic` condition (``--realistic MISSION ...``, default the `realistic` and `murky`
missions) takes every robot's frames as the source renders them for a built-in mission (its
camera, water, lamps, snow and vehicle motion) through the agent's own frontend, in order:
consecutive registration guided by the last motion and the DVL altitudes, skip and bridge
edges when it fails. It scores the chain's edges against the truth, with the frames raw and
conditioned (``robot_agent.conditioning``), under realistic[mission][raw|conditioned].
``--only-realistic`` runs it alone.
"""

from __future__ import annotations

import os

# Single-threaded, set before numpy is imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / ".." / "shared" / "data"
sys.path.insert(0, str(REPO))  # run from a source tree without installing

from figures import emit  # noqa: E402

from uwmap.robot_agent.registration import Guess, prepare_frame, register  # noqa: E402

cv2.setNumThreads(1)

FRAME_PX = 128
MAX_SHIFT_PX = 40.0
SCALE_RANGE = (0.85, 1.15)
NOISE_FRACTION = 0.05
JPEG_QUALITY = 30
# A pair is a success when (ours: trusted and) within all of these.
SUCCESS_TRANS_PX = 2.0
SUCCESS_ROT_DEG = 1.0
SUCCESS_SCALE_PCT = 2.0
# The guided runs: what the translation-only peers assume (no rotation, no scale change) on
# their pairs, and on similarity pairs a guess as rough as a robot's pose graph gives.
GUESS_ROT_SD_DEG = 2.0
# Straight legs: consecutive frames at the default mission's step (30.68 px) and heading,
# where a registration bias adds up step after step: drift comes from bias, not noise, so
# the bias is measured apart from the spread.
LEG_STEP_PX = 30.68
LEGS, LEG_FRAMES = 12, 8
GUESS_LOG_SCALE_SD = 0.005
DEFINITIONS = {
    "success": (
        f"|translation error| < {SUCCESS_TRANS_PX} px and |rotation error| < "
        f"{SUCCESS_ROT_DEG} deg and |scale error| < {SUCCESS_SCALE_PCT} %; for ours also "
        "trusted; translation-only peers: the translation test only, on pure-translation pairs"
    ),
    "trans_rms_px, rot_rms_deg, scale_rms_pct": "RMS over the successful pairs",
    "scale error": "100 * (scale_estimated / scale_true - 1)",
    "ms_prepared": (
        "median over pairs of register() on two prepared frames (CPU time, fastest of repeats)"
    ),
    "ms_cold": "median over pairs of prepare_frame() on both raw frames plus register() (same)",
    "ms_one_new_frame": "(details) prepare_frame() on the moving frame only, plus register()",
    "guided": (
        "(details) register(..., guess=Guess(rotation, scale)): on the pure-translation pairs "
        "the guess is (0, 1), what the translation-only peers assume; on the similarity pairs "
        f"the true rotation and scale off by N(0, {GUESS_ROT_SD_DEG} deg) and "
        f"N(0, {GUESS_LOG_SCALE_SD}) in log-scale, as a robot's pose graph would guess"
    ),
    "straight_leg": (
        f"(details) {LEGS} straight legs of {LEG_FRAMES} clean frames, {LEG_STEP_PX} px apart "
        "at a random heading, consecutive pairs registered as the agent does (guess: no turn): "
        "bias = mean along-track error (px per step, what adds up), rms over all pairs"
    ),
    "head_to_head": (
        "per peer, on the pairs that peer can do: ours unguided and guided against the peer, "
        f"trans_rms_px over the pairs both got within {SUCCESS_TRANS_PX} px (ours also "
        "trusted), ms_cold of each"
    ),
    "nees_ratio": "mean over trusted pairs of e' C^-1 e / 4, e = (dx, dy, rot, log scale) error",
    "false_accept_rate": "trusted results among random pairs whose footprints do not overlap",
    "pairs": "similarity pairs: shift +-40 px, rotation +-180 deg, scale 0.85..1.15",
    "convention": "p_reference = scale R(rot) p_moving + (dx, dy), pixels from frame centres",
}


# ---------------------------------------------------------------- textures and pair factory


def generated_texture(seed: int = 0, size: int = 1024) -> np.ndarray:
    """Procedural sea-floor stand-in: sinuous sand ripples, grain and a few blobs (float32)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:size, 0:size].astype(np.float32)

    def smooth_noise(sigma: float) -> np.ndarray:
        n = cv2.GaussianBlur(rng.standard_normal((size, size)).astype(np.float32), (0, 0), sigma)
        return n / n.std()

    # Ripples: wavelength ~26 px, crests bent by a slow displacement field.
    bend = 25.0 * smooth_noise(60.0)
    direction = 0.35
    phase = (x * np.cos(direction) + y * np.sin(direction) + bend) * (2 * np.pi / 26.0)
    ripples = np.sin(phase) * (0.6 + 0.4 * smooth_noise(90.0))
    grain = smooth_noise(1.2)
    patches = smooth_noise(12.0)
    img = 0.8 * ripples + 0.45 * grain + 0.5 * patches
    for _ in range(40):  # stones and algae
        cx, cy = rng.uniform(0, size, 2)
        r = rng.uniform(4, 22)
        img += rng.choice([-1.5, 1.2]) * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * r * r))
    img = (img - img.mean()) / img.std()
    return np.clip(128 + 28 * img, 0, 255).astype(np.float32)


def load_textures(seed: int) -> dict[str, np.ndarray]:
    """The three textures of the benchmark, as float32 grey images."""
    sand = cv2.imread(str(DATA / "seabed_sand_1920x1080.png"), cv2.IMREAD_GRAYSCALE)
    if sand is None:
        raise SystemExit(f"cannot read {DATA / 'seabed_sand_1920x1080.png'}")
    import skimage.data

    return {
        "generated": generated_texture(seed),
        "sand_photo": sand.astype(np.float32),
        "gravel": skimage.data.gravel().astype(np.float32),
    }


def render(texture: np.ndarray, centre: np.ndarray, heading: float, scale: float) -> np.ndarray:
    """Frame whose centred pixel q sees texture point centre + scale R(heading) q.

    Lanczos-4, so that the truth itself is right to ~0.02 px (cubic is off by up to 0.05 px
    on gravel, coherently over an axis-aligned frame).
    """
    c, s = np.cos(heading), np.sin(heading)
    a = scale * np.array([[c, -s], [s, c]])
    mid = (FRAME_PX - 1) / 2
    t = centre - a @ np.array([mid, mid])
    m = np.hstack([a, t[:, None]])
    return cv2.warpAffine(
        texture,
        m,
        (FRAME_PX, FRAME_PX),
        flags=cv2.INTER_LANCZOS4 | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REFLECT,
    )


@dataclass(frozen=True)
class Pair:
    reference: np.ndarray
    moving: np.ndarray
    truth: tuple[float, float, float, float]  # dx_px, dy_px, rotation_rad, scale


def _half_diagonal(scale: float) -> float:
    return scale * FRAME_PX / np.sqrt(2)


def random_pair(texture: np.ndarray, rng: np.random.Generator, translation_only: bool) -> Pair:
    """Reference at a random place and heading; moving at a random similarity from it."""
    rows, cols = texture.shape
    margin = _half_diagonal(SCALE_RANGE[1]) + MAX_SHIFT_PX * np.sqrt(2) + 2
    centre = np.array([rng.uniform(margin, cols - margin), rng.uniform(margin, rows - margin)])
    dx, dy = rng.uniform(-MAX_SHIFT_PX, MAX_SHIFT_PX, 2)
    if translation_only:
        heading, rot, scale = 0.0, 0.0, 1.0
    else:
        heading = rng.uniform(-np.pi, np.pi)
        rot = rng.uniform(-np.pi, np.pi)
        scale = rng.uniform(*SCALE_RANGE)
    c, s = np.cos(heading), np.sin(heading)
    centre_moving = centre + np.array([c * dx - s * dy, s * dx + c * dy])
    return Pair(
        render(texture, centre, heading, 1.0),
        render(texture, centre_moving, heading + rot, scale),
        (float(dx), float(dy), float(rot), float(scale)),
    )


def disjoint_pair(texture: np.ndarray, rng: np.random.Generator) -> Pair:
    """Two frames whose footprints cannot overlap (centres further apart than both radii)."""
    rows, cols = texture.shape
    margin = _half_diagonal(SCALE_RANGE[1]) + 2
    while True:
        scales = rng.uniform(*SCALE_RANGE, 2)
        centres = rng.uniform([margin, margin], [cols - margin, rows - margin], (2, 2))
        if np.hypot(*(centres[0] - centres[1])) > _half_diagonal(scales[0] + scales[1]) + 4:
            break
    headings = rng.uniform(-np.pi, np.pi, 2)
    return Pair(
        render(texture, centres[0], headings[0], scales[0]),
        render(texture, centres[1], headings[1], scales[1]),
        (np.nan, np.nan, np.nan, np.nan),
    )


def apply_condition(frame: np.ndarray, condition: str, rng: np.random.Generator) -> np.ndarray:
    """uint8 frame as a camera (clean) or a robot's received JPEG (noisy) would give it."""
    if condition == "noisy":
        frame = frame + rng.normal(0, NOISE_FRACTION * frame.std(), frame.shape)
    img = np.clip(np.rint(frame), 0, 255).astype(np.uint8)
    if condition == "noisy":
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        img = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    return img


def make_pairs(texture: np.ndarray, condition: str, n: int, seed: int, kind: str) -> list[Pair]:
    """n pairs of `kind` (similarity, translation, disjoint) under `condition`, deterministic."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        if kind == "disjoint":
            p = disjoint_pair(texture, rng)
        else:
            p = random_pair(texture, rng, translation_only=kind == "translation")
        out.append(
            Pair(
                apply_condition(p.reference, condition, rng),
                apply_condition(p.moving, condition, rng),
                p.truth,
            )
        )
    return out


# ---------------------------------------------------------------- methods


@dataclass(frozen=True)
class Estimate:
    dx: float
    dy: float
    rot: float | None  # None for translation-only methods
    scale: float | None
    trusted: bool | None = None
    covariance: np.ndarray | None = None


def run_ours(ref: np.ndarray, mov: np.ndarray, guess: Guess | None = None) -> Estimate:
    r = register(prepare_frame(ref), prepare_frame(mov), guess=guess)
    return Estimate(r.dx_px, r.dy_px, r.rotation_rad, r.scale, r.trusted, r.covariance)


def identity_guesses(pairs: list[Pair]) -> list[Guess]:
    return [Guess(0.0, 1.0)] * len(pairs)


def rough_guesses(pairs: list[Pair], seed: int) -> list[Guess]:
    """The true rotation and scale with errors like a pose graph's (see GUESS_*)."""
    rng = np.random.default_rng(seed)
    return [
        Guess(
            p.truth[2] + np.radians(rng.normal(0, GUESS_ROT_SD_DEG)),
            p.truth[3] * float(np.exp(rng.normal(0, GUESS_LOG_SCALE_SD))),
        )
        for p in pairs
    ]


_HANNING = cv2.createHanningWindow((FRAME_PX, FRAME_PX), cv2.CV_64F)


def run_cv2(ref: np.ndarray, mov: np.ndarray) -> Estimate:
    (sx, sy), _ = cv2.phaseCorrelate(ref.astype(np.float64), mov.astype(np.float64), _HANNING)
    return Estimate(-sx, -sy, None, None)  # cv2 reports the shift of ref relative to mov


def run_skimage(ref: np.ndarray, mov: np.ndarray) -> Estimate:
    from skimage.registration import phase_cross_correlation

    shift, _, _ = phase_cross_correlation(ref, mov, upsample_factor=20)
    return Estimate(float(shift[1]), float(shift[0]), None, None)  # (row, col)


def run_imreg(ref: np.ndarray, mov: np.ndarray) -> Estimate:
    import imreg_dft

    r = imreg_dft.similarity(ref.astype(np.float64), mov.astype(np.float64))
    # imreg_dft: tvec is (row, col) and its angle (degrees) turns the other way; its scale is
    # ours (checked on known pairs).
    return Estimate(
        float(r["tvec"][1]), float(r["tvec"][0]), -np.radians(r["angle"]), float(r["scale"])
    )


# ---------------------------------------------------------------- scoring


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def _timed(fn: Callable[[], object], repeats: int) -> float:
    """CPU time of the fastest of `repeats` calls, in ms: the machine may be shared with other
    work, and the fastest CPU-time run is the figure least disturbed by that."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return float(best) * 1e3


def score(pairs: list[Pair], estimates: list[Estimate], ours: bool) -> dict:
    """Accuracy figures of one method on one set of pairs (see DEFINITIONS)."""
    rows = []
    for p, e in zip(pairs, estimates, strict=True):
        dx, dy, rot, scale = p.truth
        et = np.hypot(e.dx - dx, e.dy - dy)
        er = float(np.degrees(_wrap(np.array(e.rot - rot)))) if e.rot is not None else 0.0
        es = 100 * (e.scale / scale - 1) if e.scale is not None else 0.0
        ok = et < SUCCESS_TRANS_PX and abs(er) < SUCCESS_ROT_DEG and abs(es) < SUCCESS_SCALE_PCT
        if ours:
            ok = ok and bool(e.trusted)
        rows.append((ok, e.dx - dx, e.dy - dy, er, es))
    a = np.array(rows, dtype=np.float64)
    good = a[a[:, 0] > 0]
    out = {"success_rate": float(a[:, 0].mean()), "n_pairs": len(pairs)}
    if len(good):
        out["trans_rms_px"] = float(np.sqrt(np.mean(good[:, 1] ** 2 + good[:, 2] ** 2)))
        out["trans_bias_px"] = [float(good[:, 1].mean()), float(good[:, 2].mean())]
        if estimates[0].rot is not None:
            out["rot_rms_deg"] = float(np.sqrt(np.mean(good[:, 3] ** 2)))
            out["rot_bias_deg"] = float(good[:, 3].mean())
            out["scale_rms_pct"] = float(np.sqrt(np.mean(good[:, 4] ** 2)))
            out["scale_bias_pct"] = float(good[:, 4].mean())
    if ours:
        nees = []
        for p, e in zip(pairs, estimates, strict=True):
            if e.trusted:
                dx, dy, rot, scale = p.truth
                err = np.array(
                    [e.dx - dx, e.dy - dy, _wrap(np.array(e.rot - rot)), np.log(e.scale / scale)]
                )
                nees.append(float(err @ np.linalg.solve(e.covariance, err)) / 4)
        if nees:
            out["nees_ratio"] = float(np.mean(nees))
            out["nees_ratio_median"] = float(np.median(nees))
    return out


def straight_leg(texture: np.ndarray, seed: int) -> dict:
    """Along-track bias and spread of consecutive registrations on straight legs."""
    rng = np.random.default_rng(seed)
    rows, cols = texture.shape
    reach = (LEG_FRAMES - 1) * LEG_STEP_PX / 2
    margin = _half_diagonal(1.0) + reach + 2
    along, across, untrusted = [], [], 0
    for _ in range(LEGS):
        mid = np.array([rng.uniform(margin, cols - margin), rng.uniform(margin, rows - margin)])
        heading = rng.uniform(-np.pi, np.pi)
        forward = np.array([np.cos(heading), np.sin(heading)])
        frames = [
            prepare_frame(
                apply_condition(
                    render(texture, mid + (k * LEG_STEP_PX - reach) * forward, heading, 1.0),
                    "clean",
                    rng,
                )
            )
            for k in range(LEG_FRAMES)
        ]
        for a, b in zip(frames[:-1], frames[1:], strict=True):
            r = register(a, b, guess=Guess(0.0, 1.0))
            if not r.trusted:
                untrusted += 1
                continue
            along.append(r.dx_px - LEG_STEP_PX)
            across.append(r.dy_px)
    e = np.array([along, across])
    return {
        "pairs": int(e.shape[1]),
        "untrusted": untrusted,
        "bias_along_px": float(e[0].mean()),
        "bias_across_px": float(e[1].mean()),
        "rms_along_px": float(np.sqrt(np.mean(e[0] ** 2))),
        "rms_across_px": float(np.sqrt(np.mean(e[1] ** 2))),
    }


def time_ours(
    pairs: list[Pair], repeats: int, guesses: list[Guess] | None = None, full: bool = True
) -> dict:
    """Timings of ours (see DEFINITIONS); `full` adds the one-new-frame and prepare figures."""
    guesses = guesses or [None] * len(pairs)
    prepared = [(prepare_frame(p.reference), prepare_frame(p.moving)) for p in pairs]
    cases = list(zip(prepared, pairs, guesses, strict=True))
    warm = [_timed(lambda a=a, b=b: register(a, b), 1) for a, b in prepared[:5]]
    del warm
    reg = [_timed(lambda a=a, b=b, g=g: register(a, b, guess=g), repeats) for (a, b), _, g in cases]
    cold = [
        _timed(
            lambda p=p, g=g: register(prepare_frame(p.reference), prepare_frame(p.moving), guess=g),
            repeats,
        )
        for _, p, g in cases
    ]
    if not full:
        return {"ms_prepared": float(np.median(reg)), "ms_cold": float(np.median(cold))}
    # The agent's usual case: the new frame is raw, its partner already prepared.
    one_new = [
        _timed(lambda a=a, p=p, g=g: register(a, prepare_frame(p.moving), guess=g), repeats)
        for (a, _), p, g in cases
    ]
    prep = [_timed(lambda p=p: prepare_frame(p.reference), repeats) for p in pairs]
    return {
        "ms_prepared": float(np.median(reg)),
        "ms_prepared_mean": float(np.mean(reg)),
        "ms_prepared_p95": float(np.percentile(reg, 95)),
        "ms_cold": float(np.median(cold)),
        "ms_one_new_frame": float(np.median(one_new)),
        "ms_prepare_frame": float(np.median(prep)),
    }


def time_peer(fn: Callable, pairs: list[Pair], repeats: int) -> tuple[list[Estimate], float]:
    estimates, times = [], []
    for p in pairs:
        estimates.append(fn(p.reference, p.moving))
        times.append(_timed(lambda p=p: fn(p.reference, p.moving), repeats))
    return estimates, float(np.median(times))


def _common_rms(pairs: list[Pair], a: list[Estimate], b: list[Estimate]) -> tuple[float, float]:
    """Translation RMS of a and of b over the pairs both got within SUCCESS_TRANS_PX."""
    ea, eb = [], []
    for p, x, y in zip(pairs, a, b, strict=True):
        dx, dy = p.truth[:2]
        da, db = np.hypot(x.dx - dx, x.dy - dy), np.hypot(y.dx - dx, y.dy - dy)
        if da < SUCCESS_TRANS_PX and db < SUCCESS_TRANS_PX and x.trusted is not False:
            ea.append(da)
            eb.append(db)
    if not ea:
        return float("nan"), float("nan")
    return float(np.sqrt(np.mean(np.square(ea)))), float(np.sqrt(np.mean(np.square(eb))))


def head_to_head(
    pairs: list[Pair],
    peer: list[Estimate],
    peer_ms: float,
    ours: dict[str, tuple[list[Estimate], float]],
) -> dict:
    """Ours (each variant: its estimates and ms_cold) against one peer on that peer's pairs:
    translation RMS over the pairs both got right, and ms_cold."""
    out = {}
    for label, (est, ms) in ours.items():
        ours_rms, peer_rms = _common_rms(pairs, est, peer)
        out[label] = {
            "ours_trans_rms_px": ours_rms,
            "peer_trans_rms_px": peer_rms,
            "ours_ms_cold": ms,
            "peer_ms_cold": peer_ms,
            "more_accurate": bool(ours_rms < peer_rms),
            "faster": bool(ms < peer_ms),
        }
    return out


def false_accept_rate(pairs: list[Pair]) -> float:
    return float(np.mean([run_ours(p.reference, p.moving).trusted for p in pairs]))


# ---------------------------------------------------------------- main

FIGURES = (
    "trans_rms_px", "rot_rms_deg", "scale_rms_pct", "success_rate",
    "ms_prepared", "ms_cold", "nees_ratio", "false_accept_rate",
)  # fmt: skip
METHODS = ("ours", "imreg_dft", "cv2_phasecorrelate", "skimage_pcc")


def _blank() -> dict:
    return dict.fromkeys(FIGURES)


def run(args: argparse.Namespace) -> dict:
    textures = load_textures(args.seed)
    results = {m: {} for m in METHODS}
    details = {m: {} for m in METHODS}
    for ti, (tname, tex) in enumerate(textures.items()):
        for m in METHODS:
            results[m][tname], details[m][tname] = {}, {}
        leg = straight_leg(tex, args.seed * 1000 + 10 * ti + 900)
        for ci, cond in enumerate(("clean", "noisy")):
            seed = args.seed * 1000 + 10 * ti + ci
            sim = make_pairs(tex, cond, args.pairs, seed, "similarity")
            trans = make_pairs(tex, cond, args.pairs, seed + 500, "translation")
            t0 = time.perf_counter()
            ours_sim = [run_ours(p.reference, p.moving) for p in sim]
            ours_trans = [run_ours(p.reference, p.moving) for p in trans]
            s = score(sim, ours_sim, ours=True)
            s.update(time_ours(sim, args.repeats))
            if args.false_pairs:
                s["false_accept_rate"] = false_accept_rate(
                    make_pairs(tex, cond, args.false_pairs, seed + 700, "disjoint")
                )
            s["straight_leg"] = leg
            s["on_translation_pairs"] = score(trans, ours_trans, ours=True)
            s["on_translation_pairs"].update(time_ours(trans, args.repeats, full=False))
            for name, pairs, guesses in (
                ("guided_on_translation_pairs", trans, identity_guesses(trans)),
                ("guided_on_similarity_pairs", sim, rough_guesses(sim, seed + 900)),
            ):
                est = [
                    run_ours(p.reference, p.moving, g) for p, g in zip(pairs, guesses, strict=True)
                ]
                s[name] = score(pairs, est, ours=True)
                s[name].update(time_ours(pairs, args.repeats, guesses, full=False))
                if name == "guided_on_translation_pairs":
                    ours_trans_guided = est
            on_trans = {
                "unguided": (ours_trans, s["on_translation_pairs"]["ms_cold"]),
                "guided": (ours_trans_guided, s["guided_on_translation_pairs"]["ms_cold"]),
            }
            peers = {}
            for name, fn, pairs in (
                ("cv2_phasecorrelate", run_cv2, trans),
                ("skimage_pcc", run_skimage, trans),
                ("imreg_dft", run_imreg, sim if not args.no_imreg else []),
            ):
                if not pairs:
                    continue
                try:
                    est, ms = time_peer(fn, pairs, args.repeats if name != "imreg_dft" else 1)
                except Exception as exc:  # a peer that cannot run is recorded, not fatal
                    peers[name] = {"error": f"{type(exc).__name__}: {exc}"}
                    continue
                ps = score(pairs, est, ours=False)
                ps["ms_cold"] = ms
                ours_variants = (
                    {"unguided": (ours_sim, s["ms_cold"])} if name == "imreg_dft" else on_trans
                )
                ps["head_to_head"] = head_to_head(pairs, est, ms, ours_variants)
                peers[name] = ps
            for name, fig in [("ours", s), *peers.items()]:
                row = _blank()
                row.update({k: fig.get(k) for k in FIGURES})
                results[name][tname][cond] = row
                details[name][tname][cond] = fig
            print(f"  {tname}/{cond}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return {
        "results": results,
        "details": details,
        "definitions": DEFINITIONS,
        "config": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
    }


# ---------------------------------------------------------------- the realistic condition

REALISTIC_WRONG_PX = 2.0  # a trusted registration further off than this is trusted-but-wrong


def realistic_chains(mission_name: str, steps: int) -> dict[str, dict]:
    """Every robot's own frames of a built-in mission, as the source renders them, through
    the agent's own frontend (its consecutive registration with the motion prior, its scale
    from the DVL), raw and conditioned: figures of the incremental edges against the truth."""
    import gtsam

    from uwmap.mission.loading import load_mission
    from uwmap.mosaic_source.world import World
    from uwmap.robot_agent import pose as P
    from uwmap.robot_agent.conditioning import FrameConditioner
    from uwmap.robot_agent.frontend import Frontend

    mission = load_mission(mission_name)
    world = World.from_mission(mission)
    scales = {r.id: r.path.altitude for r in mission.robots}
    kinds = ("raw", "conditioned")
    calibration = mission.registration

    def frontend(robot: int) -> Frontend:  # as the mission's agent has it
        return Frontend(
            robot,
            scales=scales,
            covariance_scale=calibration.covariance_scale,
            min_ncc=calibration.min_ncc,
        )

    fronts = {k: {r: frontend(r) for r in scales} for k in kinds}
    conditioners = {r: FrameConditioner((mission.camera.frame_px,) * 2) for r in scales}
    truth_of: dict[tuple[int, int], gtsam.Pose2] = {}
    rows: dict[str, list] = {k: [] for k in kinds}
    held: dict[str, list] = {k: [] for k in kinds}  # (x, y, frame) for the disjoint pairs
    for step in range(min(steps, world.frame_steps)):
        for frame, truth in world.render(step, float(step)):
            robot, vertex = frame.robot, truth.vertex
            truth_of[robot, vertex] = gtsam.Pose2(
                truth.x_px, truth.y_px, P.camera_angle_from_heading(truth.heading_rad)
            )
            images = {"raw": frame.image, "conditioned": conditioners[robot].condition(frame.image)}
            for kind in kinds:
                if vertex % 3 == 0:
                    held[kind].append((truth.x_px, truth.y_px, images[kind]))
                proposal, _ = fronts[kind][robot].own_frame(
                    vertex, images[kind], frame.altitude_scale
                )
                edge = proposal.edge
                if vertex == 0 or edge is None:
                    continue
                if edge.kind == "bridge":
                    rows[kind].append(None)
                    continue
                a, b = edge.from_ref.vertex, edge.to_ref.vertex
                rel = truth_of[robot, a].between(truth_of[robot, b])
                err = np.array(edge.measurement) - (rel.x(), rel.y(), rel.theta())
                err[2] = float(_wrap(np.array(err[2])))
                rows[kind].append((edge.kind, err, np.asarray(edge.covariance)))
    gate = mission.registration.min_ncc
    out = {kind: score_chain(items) for kind, items in rows.items()}
    for kind in kinds:
        out[kind].update(disjoint_figures(held[kind], mission.camera.frame_px, gate))
    return out | {
        "motion_checked": {
            k: sum(f.counters.motion_checked for f in fronts[k].values()) for k in kinds
        }
    }


REALISTIC_FALSE_PAIRS = 1000


def disjoint_figures(held: list, frame_px: int, gate: float | None) -> dict:
    """Frames of the mission that cannot overlap, registered as loop candidates are (a
    rotation guess, no motion prior) at the mission's trust gate: how well they correlate
    and how many are trusted (false accepts)."""
    rng = np.random.default_rng(7)
    quality, trusted = [], 0
    apart = frame_px * np.sqrt(2) * 1.3
    tries = 0
    while len(quality) < REALISTIC_FALSE_PAIRS and tries < 20 * REALISTIC_FALSE_PAIRS:
        tries += 1
        i, j = rng.choice(len(held), 2, replace=False)
        (xa, ya, a), (xb, yb, b) = held[i], held[j]
        if np.hypot(xa - xb, ya - yb) < apart:
            continue
        r = register(
            prepare_frame(a), prepare_frame(b), guess=Guess(rng.uniform(-3, 3), 1.0), min_ncc=gate
        )
        quality.append(r.quality)
        trusted += r.trusted
    q = np.array(quality)
    return {
        "disjoint_pairs": len(q),
        "disjoint_ncc_p999": float(np.percentile(q, 99.9)) if len(q) else None,
        "false_accept_rate": trusted / len(q) if len(q) else None,
        "trust_gate": gate,
    }


def score_chain(rows: list) -> dict:
    """Share of own frames linked by a registration (incremental or skip, not a bridge),
    trusted-but-wrong share, and the accuracy and NEES per degree of freedom (x, y, theta)
    of the right ones."""
    n = len(rows)
    linked = [r for r in rows if r is not None]
    errors = np.array([r[1] for r in linked]) if linked else np.zeros((0, 3))
    wrong = (
        np.hypot(errors[:, 0], errors[:, 1]) > REALISTIC_WRONG_PX if linked else np.zeros(0, bool)
    )
    right = [r for r, w in zip(linked, wrong, strict=True) if not w]
    nees = [float(e @ np.linalg.solve(c, e)) / 3 for _, e, c in right]
    e = np.array([r[1] for r in right]) if right else np.zeros((0, 3))
    return {
        "frames": n,
        "trusted_rate": len(linked) / n if n else None,
        "incremental_rate": sum(r[0] == "incremental" for r in linked) / n if n else None,
        "trusted_but_wrong_rate": float(wrong.sum()) / n if n else None,
        "trans_rms_px": float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))) if len(e) else None,
        "trans_bias_px": e[:, :2].mean(axis=0).round(4).tolist() if len(e) else None,
        "nees_per_dof_mean": float(np.mean(nees)) if nees else None,
        "nees_per_dof_median": float(np.median(nees)) if nees else None,
    }


def run_realistic(missions: list[str], steps: int) -> dict:
    out = {}
    for name in missions:
        t0 = time.perf_counter()
        out[name] = realistic_chains(name, steps)
        print(f"  realistic/{name}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return out


def print_realistic(realistic: dict) -> None:
    print(
        "\nrealistic (consecutive frames as the source renders them; wrong: trusted and "
        f"> {REALISTIC_WRONG_PX} px off):"
    )
    print(
        f"  {'mission':<11}{'frames as':<13}{'pairs':>6}{'trusted':>9}{'wrong':>8}"
        f"{'trans_px':>9}{'nees/dof':>9}{'median':>8}"
    )
    for name, kinds in realistic.items():
        for kind in ("raw", "conditioned"):
            r = kinds[kind]
            print(
                f"  {name:<11}{kind:<13}{r['frames']:>6}{_fmt(r['trusted_rate'], '9.3f')}"
                f"{_fmt(r['trusted_but_wrong_rate'], '8.3f')}{_fmt(r['trans_rms_px'], '9.3f')}"
                f"{_fmt(r['nees_per_dof_mean'], '9.2f')}{_fmt(r['nees_per_dof_median'], '8.2f')}"
            )
        for kind in ("raw", "conditioned"):
            r = kinds[kind]
            print(
                f"  {name} {kind}: disjoint pairs {r['disjoint_pairs']}, NCC 99.9th pct "
                f"{_fmt(r['disjoint_ncc_p999'], '.3f')}, false accepts "
                f"{_fmt(r['false_accept_rate'], '.4f')} at gate {r['trust_gate'] or 'default'}"
            )
        print(
            f"  {name}: trusted on the motion prior below the default gate "
            f"{kinds['motion_checked']}"
        )


def _fmt(v: object, spec: str) -> str:
    if v is None:
        width = "".join(ch for ch in spec.split(".")[0] if ch.isdigit())
        return "-".rjust(int(width or 0))
    return format(v, spec)


def print_table(out: dict) -> None:
    res, det = out["results"], out["details"]
    head = (
        f"{'method':<19}{'texture':<11}{'cond':<6}{'trans_px':>9}{'rot_deg':>8}"
        f"{'scale_%':>8}{'success':>8}{'ms_prep':>8}{'ms_cold':>8}{'nees/4':>7}{'FA':>7}"
    )
    print(head)
    print("-" * len(head))
    for m in METHODS:
        for t, conds in res[m].items():
            for c, r in conds.items():
                print(
                    f"{m:<19}{t:<11}{c:<6}{_fmt(r['trans_rms_px'], '9.3f')}"
                    f"{_fmt(r['rot_rms_deg'], '8.3f')}{_fmt(r['scale_rms_pct'], '8.3f')}"
                    f"{_fmt(r['success_rate'], '8.3f')}{_fmt(r['ms_prepared'], '8.2f')}"
                    f"{_fmt(r['ms_cold'], '8.2f')}{_fmt(r['nees_ratio'], '7.2f')}"
                    f"{_fmt(r['false_accept_rate'], '7.3f')}"
                )
    print("\nours on the peers' pure-translation pairs (trans_rms_px / success_rate):")
    for t, conds in det["ours"].items():
        for c, d in conds.items():
            tp = d["on_translation_pairs"]
            print(
                f"  {t:<11}{c:<6}{_fmt(tp.get('trans_rms_px'), '.3f'):>7} / "
                f"{tp['success_rate']:.3f}   ms_prepared mean {d['ms_prepared_mean']:.2f}, "
                f"p95 {d['ms_prepared_p95']:.2f}, prepare_frame {d['ms_prepare_frame']:.2f}, "
                f"nees/4 median {_fmt(d.get('nees_ratio_median'), '.2f')}, bias t "
                f"{np.round(d.get('trans_bias_px', [np.nan] * 2), 3).tolist()} px, rot "
                f"{_fmt(d.get('rot_bias_deg'), '.3f')} deg, scale "
                f"{_fmt(d.get('scale_bias_pct'), '.3f')} %"
            )
    print("\nstraight legs (details): along-track bias / rms, across-track bias / rms (px)")
    for t, conds in det["ours"].items():
        g = conds["clean"]["straight_leg"]
        print(
            f"  {t:<11}{g['bias_along_px']:+.4f} / {g['rms_along_px']:.4f}   "
            f"{g['bias_across_px']:+.4f} / {g['rms_across_px']:.4f}   "
            f"({g['pairs']} pairs, {g['untrusted']} untrusted)"
        )
    print("\nguided (details): success / trans_rms_px / ms_prepared / ms_cold")
    for t, conds in det["ours"].items():
        for c, d in conds.items():
            parts = []
            for key in ("guided_on_translation_pairs", "guided_on_similarity_pairs"):
                g = d[key]
                parts.append(
                    f"{key.removeprefix('guided_on_')} {g['success_rate']:.3f} / "
                    f"{_fmt(g.get('trans_rms_px'), '.3f')} / {g['ms_prepared']:.2f} / "
                    f"{g['ms_cold']:.2f}"
                )
            print(f"  {t:<11}{c:<6}" + "   ".join(parts))
    print("\nhead to head on each peer's pairs: trans_rms_px ours vs peer, ms_cold ours vs peer")
    for m in METHODS[1:]:
        for t, conds in det[m].items():
            for c, d in conds.items():
                for label, h in d.get("head_to_head", {}).items():
                    print(
                        f"  {m:<19}{t:<11}{c:<6}{label:<9}"
                        f"{h['ours_trans_rms_px']:7.3f} vs {h['peer_trans_rms_px']:6.3f} px"
                        f"{' (more accurate)' if h['more_accurate'] else ' (LESS accurate)':<17}"
                        f"{h['ours_ms_cold']:6.2f} vs {h['peer_ms_cold']:6.2f} ms"
                        f"{' (faster)' if h['faster'] else ' (SLOWER)'}"
                    )
    print("\nsuccess: " + DEFINITIONS["success"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", type=Path, help="write the figures here")
    ap.add_argument("--pairs", type=int, default=200, help="pairs per texture and condition")
    ap.add_argument("--false-pairs", type=int, default=1000, help="non-overlapping pairs")
    ap.add_argument("--repeats", type=int, default=5, help="timing repeats per pair")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--no-imreg", action="store_true", help="skip imreg_dft (slow)")
    ap.add_argument(
        "--realistic",
        nargs="*",
        default=["realistic", "murky"],
        metavar="MISSION",
        help="built-in missions for the realistic condition (none: skip it)",
    )
    ap.add_argument("--realistic-steps", type=int, default=120, help="steps of each mission")
    ap.add_argument("--only-realistic", action="store_true", help="the realistic condition only")
    args = ap.parse_args()
    config = {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}
    out = {"config": config} if args.only_realistic else run(args)
    if args.realistic:
        out["realistic"] = run_realistic(args.realistic, args.realistic_steps)
    if not args.only_realistic:
        print_table(out)
    if args.realistic:
        print_realistic(out["realistic"])
    emit(out, args.json, show=False)


if __name__ == "__main__":
    main()

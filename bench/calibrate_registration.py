"""Derive the measured constants of `uwmap.robot_agent.registration.calibration`.

    python bench/calibrate_registration.py

Monte-Carlo on the benchmark's pair factory, but on its own texture (the `generated` sea floor
with another seed) and its own pair seeds, so that the benchmark stays a held-out check:
- COVARIANCE_STD_SCALE: per parameter, the RMS over correct pairs (clean and noisy pooled) of
  error / sigma of the uncalibrated covariance (dx and dy pooled), then one common factor that
  brings the geometric mean of the clean and the noisy mean NEES per dimension to 1.
- MIN_NCC: the trust gate, from the quality of non-overlapping pairs (their 99.9th percentile
  plus a margin) against that of true pairs.
Prints the figures and the constants to paste; writes nothing.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

_spec = importlib.util.spec_from_file_location(
    "bench_registration", Path(__file__).resolve().parent / "registration.py"
)
bench = importlib.util.module_from_spec(_spec)
sys.modules["bench_registration"] = bench
_spec.loader.exec_module(bench)

import numpy as np  # noqa: E402

from uwmap.robot_agent.registration import calibration as calib  # noqa: E402
from uwmap.robot_agent.registration import prepare_frame, register  # noqa: E402

TEXTURE_SEED = 7
PAIRS = 300
DISJOINT_PAIRS = 1000
NCC_MARGIN = 0.15  # the sand photo's chance correlations run ~0.05 higher than generated


def main() -> None:
    tex = bench.generated_texture(TEXTURE_SEED)
    nees, ncc_true = [], {}
    for ci, cond in enumerate(("clean", "noisy")):
        pairs = bench.make_pairs(tex, cond, PAIRS, 9000 + ci, "similarity")
        q = []
        for p in pairs:
            r = register(prepare_frame(p.reference), prepare_frame(p.moving))
            dx, dy, rot, scale = p.truth
            err = np.array(
                [
                    r.dx_px - dx,
                    r.dy_px - dy,
                    bench._wrap(np.array(r.rotation_rad - rot)),
                    np.log(r.scale / scale),
                ]
            )
            ok = (
                np.hypot(*err[:2]) < bench.SUCCESS_TRANS_PX
                and abs(np.degrees(err[2])) < bench.SUCCESS_ROT_DEG
                and abs(100 * np.expm1(err[3])) < bench.SUCCESS_SCALE_PCT
            )
            if ok:
                q.append(r.quality)
                d = np.asarray(calib.COVARIANCE_STD_SCALE)
                nees.append((cond, err, r.covariance / np.outer(d, d)))
        ncc_true[cond] = np.array(q)
        print(
            f"{cond}: {len(q)}/{PAIRS} correct; quality of correct pairs: "
            f"1st pct {np.percentile(q, 1):.3f}, 5th {np.percentile(q, 5):.3f}, "
            f"median {np.median(q):.3f}"
        )
    disjoint = []
    for ci, cond in enumerate(("clean", "noisy")):
        for p in bench.make_pairs(tex, cond, DISJOINT_PAIRS // 2, 9100 + ci, "disjoint"):
            disjoint.append(register(prepare_frame(p.reference), prepare_frame(p.moving)).quality)
    disjoint = np.array(disjoint)
    print(
        f"disjoint pairs: quality 99th pct {np.percentile(disjoint, 99):.3f}, "
        f"99.9th {np.percentile(disjoint, 99.9):.3f}, max {disjoint.max():.3f}"
    )
    z = np.array([e / np.sqrt(np.diag(c)) for _, e, c in nees])
    rms = np.sqrt(np.mean(z**2, axis=0))
    d = np.array([np.hypot(rms[0], rms[1]) / np.sqrt(2)] * 2 + [rms[2], rms[3]])

    def nees_of(cond: str | None, scale: np.ndarray) -> np.ndarray:
        return np.array(
            [
                float(e @ np.linalg.solve(c * np.outer(scale, scale), e)) / 4
                for k, e, c in nees
                if cond in (None, k)
            ]
        )

    # One common factor: the clean and the noisy mean NEES end up the same factor either side
    # of 1 (the raw covariance grows less with JPEG noise than the errors do; the benchmark's
    # clean target is NEES/4 in [0.5, 2], and pooling both into one mean left clean at 0.42).
    d *= (nees_of("clean", d).mean() * nees_of("noisy", d).mean()) ** 0.25
    print(f"raw RMS of error/sigma (dx, dy, rot, log-scale): {np.round(rms, 3).tolist()}")
    for cond in ("clean", "noisy"):
        v = nees_of(cond, d)
        print(f"calibrated NEES/4 {cond}: mean {v.mean():.2f}, median {np.median(v):.2f}")
    min_ncc = float(np.percentile(disjoint, 99.9)) + NCC_MARGIN
    for cond, q in ncc_true.items():
        print(f"with MIN_NCC {min_ncc:.3f}: {np.mean(q >= min_ncc):.3f} of correct {cond} kept")
    print(f"\nCOVARIANCE_STD_SCALE = ({', '.join(f'{x:.3g}' for x in d)})\nMIN_NCC = {min_ncc:.2f}")


if __name__ == "__main__":
    main()

"""Lean JPEG benchmark: full JPEG bytes vs the stripped scan, frames of the real sand photo.

    .venv/bin/python bench/lean_jpeg.py --json bench/results/lean_jpeg.json

The frames are the non-overlapping 128x128 tiles of the grey photo (15 x 8 = 120), and the
same tiles downsampled to 64x64 with cv2.INTER_AREA. Every strip is checked to rebuild the
JPEG bit for bit.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from figures import emit

from uwmap.robot_agent.codec import encode_jpeg
from uwmap.robot_agent.lean_jpeg import EOI_BYTES, header_template, rebuild, strip_header

PHOTO = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "seabed_sand_1920x1080.png"
QUALITIES = (20, 30, 50)
TILE = 128


def tiles(photo: np.ndarray, side: int = TILE) -> list[np.ndarray]:
    rows, cols = photo.shape[0] // side, photo.shape[1] // side
    return [
        photo[r * side : (r + 1) * side, c * side : (c + 1) * side]
        for r in range(rows)
        for c in range(cols)
    ]


def sizes(frames: list[np.ndarray], quality: int) -> dict:
    shape = frames[0].shape
    full, lean = [], []
    for frame in frames:
        jpeg = encode_jpeg(frame, quality)
        scan = strip_header(jpeg, shape, quality)
        assert rebuild(scan, shape, quality) == jpeg
        full.append(len(jpeg))
        lean.append(len(scan))
    full_mean, lean_mean = float(np.mean(full)), float(np.mean(lean))
    return {
        "full_mean_bytes": round(full_mean, 1),
        "lean_mean_bytes": round(lean_mean, 1),
        "saved_bytes": len(header_template(shape, quality)) + EOI_BYTES,
        "saved_fraction": round(1.0 - lean_mean / full_mean, 4),
        "full_min_bytes": min(full),
        "full_max_bytes": max(full),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, help="write the figures here")
    args = parser.parse_args()
    photo = cv2.imread(str(PHOTO), cv2.IMREAD_GRAYSCALE)
    if photo is None:
        print(f"cannot read {PHOTO}", file=sys.stderr)
        return 1

    start = time.perf_counter()
    frames = tiles(photo)
    small = [cv2.resize(f, (TILE // 2, TILE // 2), interpolation=cv2.INTER_AREA) for f in frames]
    figures: dict = {"frames": len(frames)}
    for quality in QUALITIES:
        figures[f"q{quality}_128"] = sizes(frames, quality)
        figures[f"q{quality}_64"] = sizes(small, quality)
    figures["bench_s"] = round(time.perf_counter() - start, 3)

    for key, value in figures.items():
        if isinstance(value, dict):
            full, lean = value["full_mean_bytes"], value["lean_mean_bytes"]
            saved, fraction = value["saved_bytes"], value["saved_fraction"]
            print(
                f"{key:<8} full {full:7.1f} B  lean {lean:7.1f} B"
                f"  saved {saved} B ({100 * fraction:.1f} %)"
            )
    emit(figures, args.json, show=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())

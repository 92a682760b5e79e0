"""Wire codec benchmark: message sizes, encode/decode rates, and what the compact form loses.

python bench/codec.py --json OUT
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
from figures import emit

from uwmap.common.vertex import VertexRef
from uwmap.robot_agent.codec import IMAGE_OVERHEAD_BYTES, MessageCodec, encode_jpeg
from uwmap.robot_agent.messages import ImageMessage, StartMessage, similarity_update

ROBOTS = (1, 2, 3, 4)


def edges(count: int, seed: int = 0) -> list:
    """Registration edges with realistic magnitudes and full 4x4 covariances."""
    rng = np.random.default_rng(seed)
    result = []
    for index in range(count):
        sigmas = np.array([0.08, 0.08, 1.5e-3, 4e-3]) * rng.uniform(0.5, 4.0, 4)
        # every pair correlated a little (|rho| <= 0.3, diagonally dominant, so positive
        # definite): a registration edge's 4x4 covariance has 10 distinct entries
        upper = np.triu(rng.uniform(-0.3, 0.3, (4, 4)), 1)
        correlation = np.eye(4) + upper + upper.T
        robot = int(rng.choice(ROBOTS))
        consecutive = index % 3 != 0  # about a third are loop or inter-robot edges
        to_ref = (
            VertexRef(robot, index + 1)
            if consecutive
            else VertexRef(int(rng.choice(ROBOTS)), int(rng.integers(0, 400)))
        )
        result.append(
            similarity_update(
                VertexRef(robot, index),
                to_ref,
                dx_px=float(rng.normal(25, 15)),
                dy_px=float(rng.normal(0, 15)),
                rotation_rad=float(rng.uniform(-math.pi, math.pi)),
                log_scale=float(rng.normal(0, 0.03)),
                covariance=correlation * np.outer(sigmas, sigmas),
            )
        )
    return result


def rate(function, items: list, repeats: int = 3) -> float:
    """Best-of-``repeats`` calls per second of ``function`` over ``items``."""
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        for item in items:
            function(item)
        best = min(best, time.perf_counter() - start)
    return len(items) / best


def compact_precision(codec: MessageCodec, samples: list) -> dict:
    errors = {"dx_px": 0.0, "dy_px": 0.0, "rotation_rad": 0.0, "log_scale": 0.0, "cov_rel": 0.0}
    for message in samples:
        dx, dy, rot, log_scale, cov = message.similarity()
        dx2, dy2, rot2, log_scale2, cov2 = codec.decode(codec.encode(message)).similarity()
        sigmas = np.sqrt(np.diag(cov))
        errors["dx_px"] = max(errors["dx_px"], abs(dx2 - dx))
        errors["dy_px"] = max(errors["dy_px"], abs(dy2 - dy))
        errors["rotation_rad"] = max(
            errors["rotation_rad"], abs(math.remainder(rot2 - rot, math.tau))
        )
        errors["log_scale"] = max(errors["log_scale"], abs(log_scale2 - log_scale))
        errors["cov_rel"] = max(
            errors["cov_rel"], float(np.max(np.abs(cov2 - cov) / np.outer(sigmas, sigmas)))
        )
    return {f"max_{key}": value for key, value in errors.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, help="write the figures here")
    parser.add_argument("--count", type=int, default=20000)
    args = parser.parse_args()

    codec = MessageCodec(robot_ids=ROBOTS, frame_shape=(128, 128))
    compact = MessageCodec(robot_ids=ROBOTS, frame_shape=(128, 128), compact_updates=True)
    samples = edges(args.count)
    consecutive = next(m for m in samples if m.to_ref.vertex == m.from_ref.vertex + 1)
    start = StartMessage(1, (1000.0, 800.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    rng = np.random.default_rng(1)
    jpeg = encode_jpeg(rng.normal(128, 25, (128, 128)).clip(0, 255).astype(np.uint8), 30)
    image = ImageMessage(VertexRef(1, 1), jpeg)
    encoded = [codec.encode(m) for m in samples]
    compact_sizes = [len(compact.encode(m)) for m in samples]

    figures = {
        "start_bytes": len(codec.encode(start)),
        "update_sparse_bytes": len(codec.encode(consecutive)),
        "update_dense_bytes": len(codec.encode(consecutive, dense=True)),
        "update_compact_bytes": len(compact.encode(consecutive)),
        "update_compact_bytes_explicit": max(compact_sizes),
        "update_compact_bytes_mean": float(np.mean(compact_sizes)),
        "image_overhead_bytes": len(codec.encode(image)) - len(jpeg),
        "encode_per_s": rate(codec.encode, samples),
        "decode_per_s": rate(codec.decode, encoded),
        "compact_encode_per_s": rate(compact.encode, samples),
        "compact_precision": compact_precision(compact, samples[:5000]),
    }
    assert figures["image_overhead_bytes"] == IMAGE_OVERHEAD_BYTES
    for key, value in figures.items():
        if isinstance(value, dict):
            for sub, number in value.items():
                print(f"{key}.{sub:<22} {number:.3g}")
        else:
            print(f"{key:<32} {value:,.1f}" if isinstance(value, float) else f"{key:<32} {value}")
    emit(figures, args.json, show=False)


if __name__ == "__main__":
    main()

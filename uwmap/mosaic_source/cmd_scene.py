"""``uwmap scene [--mission FILE] --out paths.png``: draw the scene with every robot's path."""

from __future__ import annotations

import argparse
from pathlib import Path

from uwmap.common.cli_args import add_mission_args, mission_from_args
from uwmap.common.errors import UwmapError, exit_codes_epilog

EPILOG = exit_codes_epilog({0: "the picture is written", 1: "it cannot be written", 2: None})


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The mission, its overrides, the output file and its width."""
    add_mission_args(parser)
    parser.add_argument("--out", required=True, metavar="PNG", help="picture to write")
    parser.add_argument("--width", type=int, default=1600, help="picture width in px")


def run(args: argparse.Namespace) -> int:
    """Draw and write the picture."""
    import cv2

    from uwmap.mission.paths import mission_paths
    from uwmap.mosaic_source.picture import draw_paths
    from uwmap.mosaic_source.scene_cache import scene_from_config

    mission = mission_from_args(args)
    frame_px = mission.camera.frame_px
    scene = scene_from_config(mission.scene, frame_px=frame_px)
    paths = list(mission_paths(mission, (scene.shape[1], scene.shape[0])).values())
    picture = draw_paths(scene, paths, frame_px=frame_px, width_px=args.width)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), picture):
        raise UwmapError(f"cannot write {out}")
    print(f"wrote {out} ({picture.shape[1]}x{picture.shape[0]} px, {len(paths)} paths)")
    return 0

"""``uwmap mission show [FILE] [--set key=value ...]``: print the resolved mission;
``uwmap mission random --seed N``: write a valid random one."""

from __future__ import annotations

import argparse

from uwmap.common.cli_args import add_mission_args, mission_from_args
from uwmap.common.errors import exit_codes_epilog
from uwmap.mission.loading import mission_to_toml

EPILOG = exit_codes_epilog({0: "the mission is valid (printed)", 2: None})


def add_arguments(parser: argparse.ArgumentParser) -> None:
    actions = parser.add_subparsers(dest="action", metavar="ACTION")
    actions.required = True
    show = actions.add_parser(
        "show",
        help="print the mission as it would be used (TOML)",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_mission_args(show, positional=True)
    random = actions.add_parser(
        "random",
        help="write a valid random mission: 2-16 robots, every path kind, random sizes, "
        "rotations, speeds, start steps and altitudes, all within the scene",
        epilog=exit_codes_epilog({0: "the mission is written", 2: None}),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    random.add_argument("--seed", type=int, required=True, metavar="N", help="the draw")
    random.add_argument(
        "--robots", type=int, metavar="K", help="team size, 2 to 16 (default: drawn)"
    )
    random.add_argument("--scene", metavar="FILE", help="a photo (default: the generated floor)")
    random.add_argument(
        "--frames", type=int, default=400, metavar="N", help="at most N frames a robot"
    )
    random.add_argument("--out", metavar="FILE", help="write it there (default: print it)")
    fit = actions.add_parser(
        "fit",
        help="the mission with its paths fitted to a photo, written out in the photo's "
        "pixels (positions and sizes scaled, speeds kept, frames cut to what fits)",
        epilog=exit_codes_epilog({0: "the mission is written", 2: None}),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    fit.add_argument("photo", metavar="PHOTO", help="PNG, JPEG or TIFF of the sea floor")
    add_mission_args(fit)
    fit.add_argument("--out", metavar="FILE", help="write it there (default: print it)")


def run(args: argparse.Namespace) -> int:
    if args.action == "random":
        return _random(args)
    if args.action == "fit":
        return _fit(args)
    print(mission_to_toml(mission_from_args(args)), end="")
    return 0


def _random(args: argparse.Namespace) -> int:
    from pathlib import Path

    from uwmap.common.errors import UsageError
    from uwmap.mission.model import SceneConfig
    from uwmap.mission.random_mission import random_mission
    from uwmap.mission.scene_size import scene_size_px

    if args.frames < 1:
        raise UsageError(f"--frames {args.frames}: at least 1")
    size = None
    scene = str(Path(args.scene).expanduser().resolve()) if args.scene else None
    if scene is not None:
        size = scene_size_px(SceneConfig(kind="file", path=scene))
    mission = random_mission(
        args.seed, robots=args.robots, scene_path=scene, scene_size_px=size, max_frames=args.frames
    )
    text = mission_to_toml(mission)
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
        print(f"mission {mission.name}: {len(mission.robots)} robots, written to {args.out}")
    else:
        print(text, end="")
    return 0


def _fit(args: argparse.Namespace) -> int:
    from pathlib import Path

    from uwmap.mission.model import Mission
    from uwmap.mission.paths import fitted_robots, mission_paths
    from uwmap.mission.scene_size import scene_size_px

    mission = mission_from_args(args)
    scene = mission.scene
    photo = scene.model_copy(
        update={"kind": "file", "path": str(Path(args.photo).expanduser().resolve())}
    )
    size = scene_size_px(photo)
    # paths written in pixels are fitted from the size of the mission's own scene
    source = scene.paths_fit_from_px or (scene.width_px, scene.height_px)
    robots = fitted_robots(mission, size, from_px=source)
    data = mission.model_dump()
    data["robots"] = [robot.model_dump() for robot in robots]
    data["scene"] = {**photo.model_dump(), "width_px": size[0], "height_px": size[1]}
    data["scene"]["paths_fit_from_px"] = None  # now written for the photo
    fitted = Mission.model_validate(data)
    mission_paths(fitted, size)  # inside the photo, or a MissionError naming the robot
    text = mission_to_toml(fitted)
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
        frames = ", ".join(str(r.path.frames) for r in fitted.robots)
        print(
            f"mission {fitted.name} fitted to {size[0]}x{size[1]} px (frames {frames}): {args.out}"
        )
    else:
        print(text, end="")
    return 0

"""What every benchmark does with its figures: print them, and save them as JSON if asked."""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def emit(figures: dict, path: Path | None, *, show: bool = True) -> None:
    """Print ``figures`` as JSON (if ``show``) and write them to ``path`` (if given)."""
    text = json.dumps(figures, indent=2)
    if show:
        print(text)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text + "\n", encoding="utf-8")
        if not show:
            print(f"wrote {path}")


def mission_parser(description: str) -> argparse.ArgumentParser:
    """The flags of a benchmark that runs a mission once per seed: --mission (default
    realistic), --set, --strategy, --seeds (default 0) and --json."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--mission", default="realistic", help="a built-in mission or a file")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--strategy", default=None, help="none, full, multi or gain")
    parser.add_argument("--seeds", default="0", help="e.g. 0,1,2: one run per seed")
    parser.add_argument("--json", type=Path, metavar="OUT", help="also write the figures here")
    return parser


def missions_by_seed(args: argparse.Namespace) -> Iterator[tuple[int, Any]]:
    """(seed, mission) for each of ``--seeds``: the mission with ``--set`` and the seed's
    overrides, and ``--strategy`` applied as ``uwmap run`` applies it."""
    from uwmap.launch.run import mission_for_strategy
    from uwmap.launch.sweep import seed_overrides
    from uwmap.mission.loading import builtin_missions, load_mission

    path = builtin_missions().get(args.mission, args.mission)
    for seed in (int(s) for s in args.seeds.split(",")):
        mission = load_mission(path, [*args.set, *seed_overrides(seed)])
        yield seed, mission_for_strategy(mission, args.strategy)

"""A run's Rerun recording: merge the per-process ``.rrd`` files, and ``uwmap view DIR``.

Headless, every process of a run writes ``DIR/<process>.rrd`` into the same recording id
(``uwmap.viewer``); ``merge_recordings`` joins them (and the launcher's blueprint) into
``DIR/recording.rrd`` with the wheel's own ``rerun rrd merge``.
"""

from __future__ import annotations

import os
import subprocess
from collections.abc import Sequence
from pathlib import Path

from uwmap.common.errors import UwmapError
from uwmap.common.run_layout import RECORDING_FILE
from uwmap.viewer.recording import rerun_executable


def rerun_command() -> str:
    executable = rerun_executable()
    if executable is None:
        raise UwmapError("the `rerun` command is not installed (it ships with rerun-sdk)")
    return executable


def process_recordings(run_dir: Path) -> list[Path]:
    """The per-process ``.rrd`` files of a run folder (everything but the merged one)."""
    return sorted(p for p in Path(run_dir).glob("*.rrd") if p.name != RECORDING_FILE)


def merge_recordings(
    run_dir: Path, parts: Sequence[Path] | None = None, *, remove_parts: bool = False
) -> Path:
    """Merge ``parts`` (default: every per-process ``.rrd`` of ``run_dir``) into
    ``run_dir/recording.rrd`` and return its path; ``remove_parts`` deletes them after."""
    run_dir = Path(run_dir)
    parts = list(parts) if parts is not None else process_recordings(run_dir)
    if not parts:
        raise UwmapError(f"{run_dir}: no .rrd files to merge")
    output = run_dir / RECORDING_FILE
    partial = output.with_suffix(".rrd.partial")  # never leave a half-written recording
    result = subprocess.run(
        [rerun_command(), "rrd", "merge", *map(str, parts), "--output", str(partial)],
        capture_output=True,
        text=True,
        check=False,
    )
    if result.returncode != 0:
        partial.unlink(missing_ok=True)
        lines = (result.stderr or result.stdout).strip().splitlines()
        raise UwmapError(f"rerun rrd merge failed: {lines[-1] if lines else result.returncode}")
    os.replace(partial, output)
    if remove_parts:
        for part in parts:
            Path(part).unlink(missing_ok=True)
    return output


def recording_path(run_dir: Path) -> Path:
    """``run_dir/recording.rrd``, merged first if only the per-process files are there."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise UwmapError(f"{run_dir}: no such run folder")
    path = run_dir / RECORDING_FILE
    if path.is_file():
        return path
    if process_recordings(run_dir):
        return merge_recordings(run_dir)
    raise UwmapError(f"{run_dir}: no {RECORDING_FILE} (was the run logged to Rerun?)")

"""The Rerun flags every logging process takes, and the viewer they ask for."""

from __future__ import annotations

import argparse
from pathlib import Path

from uwmap.viewer.protocol import NullViewer, Viewer
from uwmap.viewer.recording import recording_id_for


def add_viewer_args(parser: argparse.ArgumentParser) -> None:
    """The Rerun flags every logging process takes (headless by default).

    Modelled on ``rr.script_add_args``, which we cannot call as is: its ``--connect`` flag
    would collide with the Zenoh ``--connect ENDPOINT`` of ``add_connection_args``, and it
    spawns a viewer by default where a mission of many processes wants headless.
    """
    group = parser.add_argument_group("rerun viewer")
    group.add_argument(
        "--viewer",
        action="store_true",
        help="spawn a native Rerun viewer (or reuse the one listening on the default port)",
    )
    group.add_argument(
        "--viewer-url",
        metavar="URL",
        help="stream to a running viewer or server, e.g. rerun+http://127.0.0.1:9876/proxy",
    )
    group.add_argument("--viewer-save", metavar="PATH", help="also write the log to this .rrd")
    group.add_argument(
        "--viewer-save-dir",
        metavar="DIR",
        type=Path,
        help="also write the log to DIR/<process>.rrd, e.g. a run folder, whose parts "
        "`uwmap report DIR` merges into DIR/recording.rrd",
    )
    group.add_argument(
        "--viewer-off", action="store_true", help="log nothing, not even to the run folder"
    )
    group.add_argument(
        "--run-id",
        metavar="ID",
        help="run this process belongs to; every process of a run passes the same value",
    )


def viewer_from_args(
    args: argparse.Namespace, *, mission: str, process: str, recording_dir: Path | None
) -> Viewer:
    """The viewer the command line asks for.

    Sinks: a spawned viewer (``--viewer``), a running one (``--viewer-url``), a file
    (``--viewer-save``) and, when ``recording_dir`` is given, ``<recording_dir>/<process>.rrd``
    (headless runs are merged into one recording afterwards, so this part is written
    without the footer the merge writes). No sink, or ``--viewer-off``, gives a
    ``NullViewer``.
    """
    if getattr(args, "viewer_off", False):
        return NullViewer()
    save_paths = [Path(args.viewer_save)] if getattr(args, "viewer_save", None) else []
    recording_dir = recording_dir or getattr(args, "viewer_save_dir", None)
    part_paths = [Path(recording_dir) / f"{process}.rrd"] if recording_dir is not None else []
    spawn = bool(getattr(args, "viewer", False))
    url = getattr(args, "viewer_url", None)
    if not (spawn or url or save_paths or part_paths):
        return NullViewer()
    from uwmap.viewer.background import BackgroundViewer
    from uwmap.viewer.rerun_viewer import RerunViewer  # rerun is heavy: only when used

    return BackgroundViewer(
        RerunViewer(
            recording_id_for(mission, getattr(args, "run_id", None)),
            process=process,
            spawn=spawn,
            url=url,
            save_paths=save_paths,
            part_paths=part_paths,
            recording_name=f"{mission} {args.run_id}" if getattr(args, "run_id", None) else mission,
        )
    )

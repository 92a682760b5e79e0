"""What keeps an agent's resident memory down over a long mission (docs/results.md, "What
a team of 16 costs an agent"): free C heap handed back every ``TRIM_EVERY`` steps and
after the outputs, the prepared-frame cache dropped once the outputs are written, a run's
part recordings written without the per-chunk footer Rerun otherwise holds in memory until
the file closes, and no Zenoh shared-memory pools in the mission's children."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from helpers import rrd_rows

from uwmap.common.vertex import VertexRef
from uwmap.launch.run import child_connection
from uwmap.robot_agent import process
from uwmap.robot_agent.frontend import Frontend


def test_free_memory_goes_back_every_trim_every_steps(monkeypatch: pytest.MonkeyPatch) -> None:
    pads: list[int] = []
    monkeypatch.setattr(process, "_MALLOC_TRIM", lambda pad: pads.append(pad) or 1)
    every = process.TRIM_EVERY
    due = [k for k in range(3 * every + 7) if process.trim_after_step(k)]
    assert due == [every - 1, 2 * every - 1, 3 * every - 1]
    assert pads == [0, 0, 0]  # malloc_trim(0): no padding kept at the top of the heap


def test_without_malloc_trim_nothing_is_trimmed(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(process, "_MALLOC_TRIM", None)  # musl, macOS
    assert process.release_free_memory() is False
    assert process.trim_after_step(process.TRIM_EVERY - 1) is False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc_trim")
def test_malloc_trim_is_found_in_glibc() -> None:
    assert process._MALLOC_TRIM is not None
    assert isinstance(process.release_free_memory(), bool)


def test_dropped_prepared_frames_are_prepared_again() -> None:
    prepared: list[VertexRef] = []

    def prepare(image: np.ndarray) -> float:
        prepared.append(ref)
        return float(image.sum())

    front = Frontend(1, prepare=prepare, register=lambda *args, **kwargs: None)
    ref = VertexRef(1, 0)
    front.add_frame(ref, np.full((4, 4), 3, np.uint8))
    first = front.prepared(ref)
    assert front.prepared(ref) == first and len(prepared) == 1  # from the cache
    front.drop_prepared()
    assert front.prepared(ref) == first and len(prepared) == 2  # prepared again, the same


def test_the_prepared_frame_cache_keeps_the_most_recently_used() -> None:
    from uwmap.robot_agent.frontend import PREPARED_CACHE

    prepared: list[VertexRef] = []
    front = Frontend(1, prepare=lambda image: prepared.append(image) or image.copy(),
                     register=lambda *args, **kwargs: None)  # fmt: skip
    refs = [VertexRef(1, k) for k in range(PREPARED_CACHE + 2)]
    for k, ref in enumerate(refs):
        front.add_frame(ref, np.full((4, 4), k, np.uint8))
    front.prepared(refs[0])
    for ref in refs[2:]:
        front.prepared(ref)
        front.prepared(refs[0])  # used every time: kept
    assert len(prepared) == PREPARED_CACHE + 1
    front.prepared(refs[0])
    front.prepared(refs[-1])
    assert len(prepared) == PREPARED_CACHE + 1  # both still held
    front.prepared(refs[2])  # the least recently used: prepared again
    assert len(prepared) == PREPARED_CACHE + 2


def test_a_logging_process_takes_arrow_buffers_from_the_c_heap() -> None:
    import pyarrow

    import uwmap.viewer.rerun_viewer  # noqa: F401

    # the heap an agent trims every TRIM_EVERY steps, not mimalloc's, which keeps them
    assert pyarrow.default_memory_pool().backend_name == "system"


@pytest.mark.parametrize("access", [False, True])
def test_children_use_no_zenoh_shared_memory(tmp_path: Path, access: bool) -> None:
    import json

    from uwmap.common.access import AccessFolder
    from uwmap.common.session import zenoh_config

    folder = None
    if access:  # a client with credentials: the flags are applied to its file
        folder = AccessFolder(tmp_path, ("agent-1",), {})
        folder.credentials("agent-1").write_text("{}\n")
    options = child_connection("tcp/127.0.0.1:7447", folder, "agent-1")
    args = options.to_args()
    assert args[args.index("--cfg") + 1] == "transport/shared_memory/enabled:false"
    config = zenoh_config(options)
    assert json.loads(config.get_json("transport/shared_memory/enabled")) is False


def test_part_recordings_have_no_footer_and_merge_into_one_with_it(tmp_path: Path) -> None:
    import rerun.chunk as rc

    from uwmap.common.run_layout import RECORDING_FILE
    from uwmap.launch.recording import merge_recordings
    from uwmap.viewer.flags import add_viewer_args, viewer_from_args

    parser = __import__("argparse").ArgumentParser()
    add_viewer_args(parser)
    args = parser.parse_args(["--run-id", "r1", "--viewer-save", str(tmp_path / "own.rrd")])
    viewer = viewer_from_args(args, mission="m", process="agent_1", recording_dir=tmp_path)
    for step in range(3):
        viewer.set_step(step, float(step))
        viewer.log_pose(1, 10.0 * step, 0.0, 0.0)
    viewer.close()

    def read(path: Path) -> tuple[dict, list[str]]:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            reader = rc.RrdReader(path)
            (store,) = reader.recordings()
            rows = rrd_rows(reader, store)
        return rows, [str(w.message) for w in caught if "footer" in str(w.message)]

    part_rows, part_warnings = read(tmp_path / "agent_1.rrd")
    assert part_warnings, "the run folder's part is written without a footer"
    own_rows, own_warnings = read(tmp_path / "own.rrd")
    assert not own_warnings, "--viewer-save PATH is a recording of its own: with its footer"
    merged = merge_recordings(tmp_path, [tmp_path / "agent_1.rrd"])
    assert merged == tmp_path / RECORDING_FILE
    merged_rows, merged_warnings = read(merged)
    assert not merged_warnings, "the merge writes the footer"
    assert merged_rows["/robot_1/pose"]["Arrows2D:vectors"] == 3
    assert part_rows["/robot_1/pose"] == own_rows["/robot_1/pose"] == merged_rows["/robot_1/pose"]

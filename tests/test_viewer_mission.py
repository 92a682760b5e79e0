"""The live map of a real mission: ``uwmap run`` (every process, headless) leaves ONE merged
``recording.rrd`` whose entities match what the agents, the shaper and the source did.

90 steps, as the launch end-to-end test: robots 2 and 3 are flying by then and trade
images, so received tiles and inter-robot edges are in the recording too.
"""

from __future__ import annotations

import json
import re
from collections import Counter
from itertools import combinations
from pathlib import Path

import pytest
from helpers import rrd_rows, run_uwmap

from uwmap.common.run_layout import COUNTERS_FILE, RECORDING_FILE, robot_dir
from uwmap.viewer.recording import APPLICATION_ID

pytestmark = pytest.mark.slow

STEPS = 90
TILE = re.compile(r"^/robot_(\d+)/mosaic/robot_(\d+)/(\d+)$")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out_dir = tmp_path_factory.mktemp("viewer_mission") / "run"
    result = run_uwmap(
        "run", "--out", str(out_dir), "--quiet", "--set", f"clock.max_steps={STEPS}", timeout_s=300
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert "recording:" in result.stdout
    return out_dir


@pytest.fixture(scope="module")
def recording(run_dir: Path) -> dict:
    """entity path -> non-null rows per column, and every event text by process."""
    import rerun.chunk as rc

    reader = rc.RrdReader(run_dir / RECORDING_FILE)
    (store,) = reader.recordings()  # every process landed in ONE recording
    assert store.application_id == APPLICATION_ID == "uwmap"
    rows = rrd_rows(reader, store)
    events: dict[str, list[str]] = {}
    for chunk in reader.stream(store=store):
        if chunk.entity_path.startswith("/events/"):
            texts = chunk.to_record_batch().column("TextLog:text").to_pylist()
            events.setdefault(chunk.entity_path, []).extend(t[0] for t in texts if t)
    assert reader.blueprints(), "the launcher's blueprint is in the merged recording"
    return {"rows": rows, "events": events}


def _counters(run_dir: Path, robot: int) -> dict:
    return json.loads((robot_dir(run_dir, robot) / COUNTERS_FILE).read_text())


def test_the_parts_are_merged_into_one_file(run_dir: Path) -> None:
    assert (run_dir / RECORDING_FILE).stat().st_size > 0
    assert sorted(p.name for p in run_dir.glob("*.rrd")) == [RECORDING_FILE]


def test_every_image_held_is_one_tile(run_dir: Path, recording: dict) -> None:
    rows = recording["rows"]
    tiles: Counter[tuple[int, bool]] = Counter()  # (holder, own?) -> tiles
    for path, columns in rows.items():
        match = TILE.match(path)
        if match:
            holder, owner = int(match[1]), int(match[2])
            assert columns["EncodedImage:blob"] == 1, f"{path}: one image, logged once"
            assert columns["Transform3D:translation"] >= 1, f"{path}: placed"
            assert columns["step"] > 0 and columns["mission_time"] == columns["step"]
            tiles[holder, owner == holder] += 1
    received_somewhere = 0
    for robot in (1, 2, 3, 4):
        counters = _counters(run_dir, robot)
        # an image is a tile once its vertex is placed; expired images never were
        received = counters["images_received"] - counters["images_expired"]
        assert tiles[robot, True] == counters["frames"], f"robot {robot}: own tiles"
        assert tiles[robot, False] == received, f"robot {robot}: received tiles"
        received_somewhere += received
    assert tiles[1, True] == STEPS  # robot 1 flies from step 0
    assert received_somewhere > 0, "the mission traded images: received tiles are tested"
    # Every tile is placed; whether re-solves then move any by more than the view's
    # tolerance depends on how good the map already is (which tiles move is tested in
    # test_agent_flow.py).
    moves = sum(c["Transform3D:translation"] for p, c in rows.items() if TILE.match(p))
    assert moves >= sum(tiles.values()), "every tile is placed"


def test_graph_pose_peers_and_truth(run_dir: Path, recording: dict) -> None:
    rows = recording["rows"]
    for part in ("vertices", "incremental", "loop", "inter_robot"):
        assert rows[f"/robot_1/graph/{part}"]["step"] > 0, part
    assert rows["/robot_1/graph/incremental"]["LineStrips2D:strips"] > 0
    assert rows["/robot_1/pose"]["Arrows2D:vectors"] == STEPS + 1  # a step, and the final map
    for peer in (2, 3, 4):
        assert rows[f"/robot_1/peers/robot_{peer}"]["LineStrips2D:strips"] > 0
    for robot in (1, 2, 3):  # flown within the 90 steps; logged by the source
        assert rows[f"/robot_{robot}/truth"]["LineStrips2D:strips"] > 0
    assert rows["/scene"]["EncodedImage:blob"] == 1


def test_link_series_for_every_channel(recording: dict) -> None:
    rows = recording["rows"]
    for a, b in combinations((1, 2, 3, 4), 2):  # the full mesh
        for series in ("bytes", "capacity", "backlog"):
            columns = rows[f"/link/{series}/{a}_{b}"]
            assert columns["Scalars:scalars"] >= STEPS, (series, a, b)
            assert columns["step"] == columns["mission_time"] == columns["Scalars:scalars"]


def test_events_match_the_counters(run_dir: Path, recording: dict) -> None:
    events = recording["events"]
    for robot in (1, 2, 3, 4):
        counters = _counters(run_dir, robot)
        texts = events.get(f"/events/agent_{robot}", [])
        assert sum(" sent to " in t for t in texts) == counters["images_sent"], robot
        found = sum("inter-robot edge" in t for t in texts)
        assert found == counters["inter_robot_edges_found"], robot
        rejected = sum(counters["bad_messages_by_reason"].values())
        assert (rejected == 0) == (not any("rejected" in t for t in texts)), robot
    assert sum(len(t) for t in events.values()) > 0

"""The shared channel under TDMA and the hub, end to end through ``uwmap run``: every
robot's map holds the other robots' vertices (over one channel in turn, or relayed by the
hub), no step carries more than a channel allows, and every byte is accounted for."""

import json
from collections import Counter

import pytest
from helpers import run_uwmap

from uwmap.common.g2o import ref_of_g2o_id
from uwmap.common.run_layout import LINK_STATS_FILE, LINK_TOTALS_FILE, METRICS_FILE, robot_dir

pytestmark = pytest.mark.slow

ROBOTS = (1, 2, 3, 4)
TOPOLOGIES = {
    "shared_tdma": ["--set", "link.topology=shared", "--set", "link.mac=tdma"],
    "hub": ["--set", "link.topology=hub", "--set", "link.hub_robot=1"],
}


def vertices_by_robot(path) -> Counter:
    lines = path.read_text().splitlines()
    ids = [int(line.split()[1]) for line in lines if line.startswith("VERTEX_SE2")]
    return Counter(ref_of_g2o_id(i).robot for i in ids)


@pytest.mark.parametrize("topology", sorted(TOPOLOGIES))
def test_every_robot_maps_the_others(tmp_path, topology: str) -> None:
    out = tmp_path / "run"
    args = [*TOPOLOGIES[topology], "--set", "clock.max_steps=120"]
    result = run_uwmap("run", "--out", str(out), "--quiet", "--no-recording", *args, timeout_s=900)
    assert result.returncode == 0, result.stderr[-3000:]
    held = {r: vertices_by_robot(robot_dir(out, r) / "graph.g2o") for r in ROBOTS}
    for robot in ROBOTS:
        for other in ROBOTS:
            # a peer's chain reaches every robot (on a slow link as composed odometry: its
            # newer vertices, not all of them)
            assert held[robot][other] >= min(held[other][other], 10) > 0, (robot, other, held)
    metrics = json.loads((out / METRICS_FILE).read_text())
    assert metrics["images_sent"] > 0
    # each image counted once: on the shared channel every peer hears it (images_useful
    # counts receptions)
    assert metrics["images_sent_useful"] <= metrics["images_sent"]
    if topology == "hub":  # the shared channel's first edges come later (60 in 513 steps)
        assert metrics["inter_robot_edges"] > 0
    assert metrics["link"]["over_capacity_steps"] == 0
    assert metrics["position_error_px"]["mean"] < 2.0  # No Comms: about 1.7 to 3.2 px
    rows = [json.loads(line) for line in (out / LINK_STATS_FILE).read_text().splitlines()]
    channels = {row["channel"] for row in rows} - {"unrouted"}
    assert channels == ({"shared"} if topology == "shared_tdma" else {"1-2", "1-3", "1-4"})
    # from the shaper's rows: metrics.json's link block reads pair channels only
    assert all(row["sent_bytes"] <= row["capacity_bytes"] + 1 for row in rows)
    assert sum(row["sent_bytes"] for row in rows) > 0
    totals = json.loads((out / LINK_TOTALS_FILE).read_text())
    e2e = totals["end_to_end"]
    assert e2e["offered_bytes"] == (
        e2e["delivered_bytes"]
        + e2e["lost_bytes"]
        + e2e["dropped_bytes"]
        + e2e["refused_bytes"]
        + totals["in_flight_at_end_bytes"]
    )

"""The exchange on a slow, lossy link, end to end: at 1200 bit/s with 10% of the modem
frames lost, inter-robot edges form, nothing is lost for good (the graph is complete after
the drain) and no step carries more than the line allows, recovery included."""

import json

import pytest
from helpers import run_uwmap

from uwmap.common.run_layout import COUNTERS_FILE, METRICS_FILE, robot_dir

pytestmark = pytest.mark.slow

LINK = [
    "--set", "link.rate_bps=1200",
    "--set", "link.loss.model=bernoulli",
    "--set", "link.loss.probability=0.1",
    "--set", "clock.max_steps=220",
    "--set", "clock.drain_steps=160",
]  # fmt: skip


def test_a_slow_lossy_link_still_builds_one_complete_joint_graph(tmp_path) -> None:
    out = tmp_path / "run"
    result = run_uwmap("run", "--out", str(out), "--quiet", "--no-recording", *LINK, timeout_s=900)
    assert result.returncode == 0, result.stderr[-3000:]
    metrics = json.loads((out / METRICS_FILE).read_text())
    assert metrics["inter_robot_edges"] > 0
    assert metrics["images_useful"] > 0
    assert metrics["resent_msgs"] > 0 and metrics["recovery_bytes"] > 0  # losses were made good
    assert metrics["graph_completeness"]["after_drain"] == 1.0
    assert metrics["frames"] < 4 * 220  # the frames stopped at clock.max_steps: no drain frames
    assert metrics["link"]["over_capacity_steps"] == 0
    for robot in (1, 2, 3, 4):
        counters = json.loads((robot_dir(out, robot) / COUNTERS_FILE).read_text())
        assert counters["bad_messages_by_reason"] == {}

"""``uwmap sweep``: the flags, the grid and its names, each cell's overrides, the figures, the
gain, the aggregates and the table (pure, fast); the command's bookkeeping with stand-in
children (failures, resume, interrupt); and one real tiny sweep (slow)."""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import textwrap
import threading
import time
import uuid
from pathlib import Path

import pytest
from helpers import crossing_mission, run_uwmap, wait_until

from uwmap.cli import main
from uwmap.common.errors import EXIT_FAILURE, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE, UsageError
from uwmap.common.run_layout import (
    METRICS_FILE,
    RUN_LOG_FILE,
    SWEEP_FILE,
    SWEEP_LOSS_PLOT,
    SWEEP_RATE_PLOT,
    SWEEP_TABLE_FILE,
    sweep_cell_dir,
)
from uwmap.launch import cmd_sweep
from uwmap.launch import sweep as S
from uwmap.mission.loading import load_mission


@pytest.fixture
def mission_file(tmp_path: Path) -> Path:
    path = tmp_path / "mission.toml"
    name = f"sweep{uuid.uuid4().hex[:8]}"
    path.write_text(
        crossing_mission(name, tmp_path / "cache", speed_px_per_step=18.0, frames=40),
        encoding="utf-8",
    )
    return path


def facts(
    *, robots: tuple[int, ...] = (1, 2), steps: int = 40, outages: tuple = ()
) -> S.MissionFacts:
    loss = {
        "model": "none",
        "probability": 0.0,
        "good_to_bad": 0.01,
        "bad_to_good": 0.3,
        "loss_good": 0.0,
        "loss_bad": 0.5,
    }
    return S.MissionFacts("m", 4800.0, robots, steps, 1.0, loss, outages)


# --- the flags -------------------------------------------------------------------------


def test_rates_are_positive_numbers_without_repeats() -> None:
    assert S.parse_rates("4800, 2400,300.5") == [4800.0, 2400.0, 300.5]
    for bad in ("abc", "0", "-300", "4800,,2400", "4800,4800.0", "inf", "2e9"):
        with pytest.raises(UsageError, match="--rates"):
            S.parse_rates(bad)


def test_loss_models_and_their_parameters() -> None:
    assert S.parse_loss("none") == S.LossSpec("none")
    assert S.parse_loss("bernoulli:0.1") == S.LossSpec("bernoulli", probability=0.1)
    assert S.parse_loss("gilbert_elliott") == S.LossSpec("gilbert_elliott")
    ge = S.parse_loss("gilbert_elliott:0.02:0.4:0.6")
    assert (ge.good_to_bad, ge.bad_to_good, ge.loss_bad) == (0.02, 0.4, 0.6)
    assert ge.text == "gilbert_elliott:0.02:0.4:0.6"
    assert [loss.text for loss in S.parse_losses(S.DEFAULT_LOSS)] == S.DEFAULT_LOSS.split(",")
    for bad in (
        "bernoulli",
        "bernoulli:1.5",
        "bernoulli:x",
        "gilbert_elliott:0.1:0.2",
        "none:0.1",
        "burst",
        "none,none",
    ):
        with pytest.raises(UsageError, match="--loss"):
            S.parse_losses(bad)


def test_outages_strategies_seeds_and_jobs() -> None:
    assert S.parse_outage("60") == S.OutageSpec(60.0, None)
    assert S.parse_outage("30@100") == S.OutageSpec(30.0, 100.0)
    for bad in ("0", "-5", "x", "60@-1", "60@"):
        with pytest.raises(UsageError, match="--outage"):
            S.parse_outage(bad)
    with pytest.raises(UsageError, match="twice"):
        S.parse_outages(["60", "60.0"])
    assert S.parse_strategies("multi,none", ("none", "full", "multi")) == ["multi", "none"]
    with pytest.raises(UsageError, match="unknown strategy 'best'"):
        S.parse_strategies("multi,best", ("none", "full", "multi"))
    assert S.parse_seeds("3") == [0, 1, 2]
    assert S.parse_seeds("4,7") == [4, 7]
    for bad in ("0", "a", "1,1", "-1,2", "1,x"):
        with pytest.raises(UsageError, match="--seeds"):
            S.parse_seeds(bad)
    assert S.parse_jobs(None, 0) == 1
    with pytest.raises(UsageError, match="--jobs"):
        S.parse_jobs(0, 4)


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--rates", "fast"], "--rates: 'fast' is not a number"),
        (["--loss", "bernoulli:2"], "not a probability"),
        (["--outage", "0"], "--outage"),
        (["--strategies", "best"], "unknown strategy"),
        (["--seeds", "none"], "--seeds"),
        (["--jobs", "0"], "--jobs 0: at least 1"),
        (["--jobs", "many"], "--jobs 'many'"),
        (["--strategies", "multi,none", "--baseline", "full"], "--baseline 'full'"),
    ],
)
def test_a_bad_flag_is_exit_2_and_one_line(flags: list[str], message: str, capsys) -> None:
    assert main(["sweep", *flags]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("uwmap sweep: error: ") and message in err, err


def test_an_outage_on_a_one_robot_mission_is_a_usage_error() -> None:
    with pytest.raises(UsageError, match="one robot"):
        S.link_settings(facts(robots=(1,)), [4800.0], [S.LossSpec("none")], [S.OutageSpec(10)])


# --- the grid --------------------------------------------------------------------------


def test_the_grid_is_rates_by_losses_plus_outages_by_strategies_by_seeds_plus_references():
    f = facts(steps=50)
    rates = S.parse_rates("4800,1200,300")
    losses = S.parse_losses("none,bernoulli:0.1")
    outages = S.parse_outages(["60", "30@5"])
    settings = S.link_settings(f, rates, losses, outages)
    assert len(settings) == 3 * 2 + 2
    cells = S.expand_grid(f, settings, ["multi", "full"], [0, 1, 2])
    assert len(cells) == 3 * (2 + 8 * 2)
    # the references of every seed first: every gain needs them
    assert [(c.strategy, c.seed) for c in cells[:6]] == [
        ("none", 0),
        ("full", 0),
        ("none", 1),
        ("full", 1),
        ("none", 2),
        ("full", 2),
    ]
    assert all(c.reference for c in cells[:6]) and not any(c.reference for c in cells[6:])
    names = [c.name for c in cells]
    assert len(set(names)) == len(names)
    assert all(name.replace("-", "").replace("_", "").replace(".", "").isalnum() for name in names)
    assert "ref_full_s2" in names and "r1200-bern0.1_multi_s1" in names
    outage = settings[6].outage
    assert settings[6].rate_bps == f.rate_bps and settings[6].loss is None
    assert outage.robots == (1, 2)
    assert (outage.start_s, outage.end_s) == (20.0, 80.0)  # 40% of 50 steps of 1 s
    assert (settings[7].outage.start_s, settings[7].outage.end_s) == (5.0, 35.0)
    assert settings[6].token == "r4800-out60s-at20s"


def test_cell_overrides_make_the_cells_mission(mission_file: Path) -> None:
    base = load_mission(mission_file, ["link.outages=[{start_s = 1.0, end_s = 2.0}]"])
    f = S.MissionFacts.from_mission(base, steps=40)
    assert f.outages == ({"start_s": 1.0, "end_s": 2.0},)
    settings = S.link_settings(
        f,
        [1200.0],
        S.parse_losses("bernoulli:0.3,gilbert_elliott:0.02:0.4:0.6"),
        [S.OutageSpec(10)],
    )
    cells = {c.name: c for c in S.expand_grid(f, settings, ["multi"], [3])}
    user = ["link.outages=[{start_s = 1.0, end_s = 2.0}]"]

    def mission(name: str):
        return load_mission(mission_file, [*user, *S.cell_overrides(cells[name], f)])

    bern = mission("r1200-bern0.3_multi_s3")
    assert bern.strategy.name == "multi" and not bern.link.unlimited
    assert bern.link.rate_bps == 1200 and bern.link.seed == 3 and bern.camera.seed == 3
    assert (bern.link.loss.model, bern.link.loss.probability) == ("bernoulli", 0.3)
    ge = mission("r1200-ge0.02-0.4-0.6_multi_s3").link.loss
    assert (ge.model, ge.good_to_bad, ge.bad_to_good, ge.loss_bad) == (
        "gilbert_elliott",
        0.02,
        0.4,
        0.6,
    )
    outage = mission("r4800-out10s-at16s_multi_s3").link
    assert outage.rate_bps == base.link.rate_bps and outage.loss.model == "none"
    assert [(o.robots, o.start_s, o.end_s) for o in outage.outages] == [
        (None, 1.0, 2.0),  # the mission's own outage stays
        ((1, 2), 16.0, 26.0),
    ]
    full = mission("ref_full_s3")
    assert full.strategy.name == "full" and full.link.unlimited
    assert full.link.loss.model == "none" and full.link.outages == []
    none = mission("ref_none_s3")
    assert none.strategy.name == "none" and not none.link.unlimited and none.link.outages == []


def test_mean_loss_of_gilbert_elliott_is_its_stationary_rate() -> None:
    assert S.mean_loss_probability({"model": "none", "probability": 0.5}) == 0.0
    assert S.mean_loss_probability({"model": "bernoulli", "probability": 0.3}) == 0.3
    ge = {"model": "gilbert_elliott", "good_to_bad": 0.1, "bad_to_good": 0.3}
    ge |= {"loss_good": 0.0, "loss_bad": 0.5}
    assert S.mean_loss_probability(ge) == pytest.approx(0.25 * 0.5)


# --- figures, gain, aggregates, table ---------------------------------------------------


def test_figures_take_what_is_there_and_none_for_the_rest() -> None:
    metrics = {
        "position_error_px": {"mean": 3.0, "std": 1.0},
        "inter_robot_edges": 7,
        "link": {"times_capacity_mean": 0.5, "over_capacity_steps": 0},
        "graph_completeness": {"at_last_frame": 0.9, "after_drain": 1.0},
    }
    figures = S.cell_figures(metrics)
    assert figures["position_error_mean_px"] == 3.0 and figures["position_error_std_px"] == 1.0
    assert figures["link"] == metrics["link"] and figures["inter_robot_edges"] == 7
    assert figures["graph_completeness"] == {"at_last_frame": 0.9, "after_drain": 1.0}
    for key in ("heading_error_mean_rad", "images_sent", "recovery_bytes", "resent_msgs"):
        assert figures[key] is None
    assert set(S.cell_figures({})) == set(figures)
    assert all(value is None for value in S.cell_figures({"position_error_px": 3}).values())


def test_cooperation_gain() -> None:
    assert S.cooperation_gain(2.0, 4.0, 1.0) == pytest.approx(2 / 3)
    assert S.cooperation_gain(4.0, 4.0, 1.0) == 0.0
    assert S.cooperation_gain(1.0, 4.0, 1.0) == 1.0
    assert S.cooperation_gain(0.5, 4.0, 1.0) > 1.0  # better than full: possible
    assert S.cooperation_gain(2.0, 3.0, 3.0) is None  # E_none == E_full
    assert S.cooperation_gain(None, 4.0, 1.0) is None
    assert S.cooperation_gain(2.0, None, 1.0) is None
    assert S.cooperation_gain(math.nan, 4.0, 1.0) is None


def _record(setting: str, strategy: str, seed: int, error: float | None, **extra) -> dict:
    kind = "reference" if setting == "ref" else "grid"
    figures = None if error is None else {**S.cell_figures({}), "position_error_mean_px": error}
    figures = figures and {**figures, **extra}
    status = S.DONE if error is not None else S.FAILED
    return {
        "cell": f"{setting}_{strategy}_s{seed}",
        "kind": kind,
        "setting": setting,
        "strategy": strategy,
        "seed": seed,
        "folder": f"cells/{setting}_{strategy}_s{seed}",
        "status": status,
        "exit_code": 0 if error is not None else 1,
        "figures": figures,
    }


def sample_records() -> list[dict]:
    refs = {0: (4.0, 1.0), 1: (5.0, 2.0), 2: (3.0, 3.0)}  # seed 2: E_none == E_full
    records = []
    for seed, (e_none, e_full) in refs.items():
        records += [_record("ref", "none", seed, e_none), _record("ref", "full", seed, e_full)]
    completeness = [
        {"at_last_frame": 0.8, "after_drain": 1.0},
        {"at_last_frame": {"1": 0.7, "2": 0.9}, "after_drain": 0.95},
    ]
    records += [
        _record("r4800-lossless", "multi", 0, 2.0, graph_completeness=completeness[0]),
        _record("r4800-lossless", "multi", 1, 3.0, graph_completeness=completeness[1]),
        _record("r4800-lossless", "multi", 2, 3.0),
        _record("r300-lossless", "multi", 0, None),
        _record("r300-lossless", "multi", 1, 4.0, link={"times_capacity_mean": 0.25}),
    ]
    records[-1]["status"] = S.SKIPPED
    return records


def test_gains_pair_by_seed_and_aggregates_run_over_seeds() -> None:
    records = S.with_gains(sample_records())
    gains = {r["cell"]: r["gain"] for r in records}
    assert gains["r4800-lossless_multi_s0"] == pytest.approx(2 / 3)
    assert gains["r4800-lossless_multi_s1"] == pytest.approx(2 / 3)
    assert gains["r4800-lossless_multi_s2"] is None
    assert gains["ref_none_s0"] == 0.0 and gains["ref_full_s1"] == 1.0
    assert gains["r300-lossless_multi_s0"] is None  # failed
    rows = {(row["setting"], row["strategy"]): row for row in S.aggregate(records)}
    assert list(rows)[:2] == [("ref", "none"), ("ref", "full")]
    row = rows[("r4800-lossless", "multi")]
    assert row["error_mean_px"] == pytest.approx(8 / 3)
    assert row["error_std_px"] == pytest.approx(math.sqrt(1 / 3))  # sample std over seeds
    assert row["gain_mean"] == pytest.approx(2 / 3)
    assert row["gain_by_seed"] == {"0": pytest.approx(2 / 3), "1": pytest.approx(2 / 3), "2": None}
    assert row["completeness_min"] == {"at_last_frame": 0.7, "after_drain": 0.95}
    assert row["failed_seeds"] == []
    slow = rows[("r300-lossless", "multi")]
    assert slow["failed_seeds"] == [0] and slow["seeds_done"] == [1]
    assert slow["error_mean_px"] == 4.0 and slow["error_std_px"] is None
    assert slow["gain_mean"] == pytest.approx(1 / 3) and slow["times_capacity_mean"] == 0.25
    assert slow["completeness_min"] == {"at_last_frame": None, "after_drain": None}
    assert S.reference_means(records) == {"none": 4.0, "full": 2.0}
    assert S.counts(records) == {"cells": 11, "done": 9, "skipped": 1, "failed": 1, "not_run": 0}


def test_the_table_has_a_row_per_setting_and_strategy() -> None:
    f = facts()
    settings = {
        s.token: s.describe(f)
        for s in [
            S.reference_setting(f),
            S.LinkSetting("grid", 4800.0, S.LossSpec("none")),
            S.LinkSetting("grid", 300.0, S.LossSpec("none")),
        ]
    }
    records = S.with_gains(sample_records())
    aggregates = S.aggregate(records)
    table = S.markdown_table(f, settings, aggregates, records, plots=[SWEEP_RATE_PLOT])
    rows = [line for line in table.splitlines() if line.startswith("| ") and "---" not in line]
    body = [row for row in rows if row.count("|") == S.TABLE_HEADER.splitlines()[0].count("|")]
    assert len(body) == 1 + len(aggregates)  # the header and one row per aggregate
    assert "| unlimited | none | - | full (reference) |" in table
    assert "| 4800 | none | - | multi | 2.67 ± 0.58 | 0.67 (0.67, 0.67, n/a) |" in table
    assert "0.70 → 0.95" in table
    assert "| 300 | none | - | multi | 4.00 | 0.33 |" in table
    assert "25%" in table and "| 0 |" in table  # link use; failed seed 0
    assert "`r300-lossless_multi_s0`: exit code 1" in table
    assert f"![{SWEEP_RATE_PLOT}]({SWEEP_RATE_PLOT})" in table


def test_plots_are_written_even_with_nothing_to_show(tmp_path: Path) -> None:
    from uwmap.launch.sweep_plots import plot_error_vs_loss, plot_error_vs_rate

    f = facts()
    settings_list = [S.reference_setting(f)] + [
        S.LinkSetting("grid", rate, loss)
        for rate in (4800.0, 300.0)
        for loss in S.parse_losses("none,bernoulli:0.2,gilbert_elliott")
    ]
    settings = {s.token: s.describe(f) for s in settings_list}
    records = [
        _record(token, "multi", seed, 2.0 + seed + (token.count("3") * 0.5))
        for token in settings
        if token != "ref"
        for seed in (0, 1)
    ]
    records = S.with_gains(sample_records()[:4] + records)
    aggregates = S.aggregate(records)
    refs = S.reference_means(records)
    for plot in (plot_error_vs_rate, plot_error_vs_loss):
        path = tmp_path / f"{plot.__name__}.png"
        plot(path, aggregates, settings, refs, "title")
        assert path.stat().st_size > 10_000
        empty = tmp_path / f"empty_{plot.__name__}.png"
        plot(empty, [], settings, {"none": None, "full": None}, "nothing")
        assert empty.stat().st_size > 0


def test_progress_line_counts_cells_and_gives_an_eta() -> None:
    progress = cmd_sweep.SweepProgress(10, "sweep m", stream=_NotATty())
    line = progress.line(4, 1, 2, 125.0)
    assert "cell 4/10 done, 1 failed, 2 running" in line
    assert "elapsed 2m05s" in line and "eta 3m08s" in line
    assert "eta ?" in progress.line(0, 0, 2, 3.0)
    for done in range(11):
        progress.update(done, 0, 1)
    assert len(progress.stream.lines) == 11  # every tenth, not every update
    quiet = cmd_sweep.SweepProgress(10, "sweep m", stream=_NotATty(), enabled=False)
    quiet.update(5, 0, 1)
    quiet.note("a cell failed")
    assert quiet.stream.lines == ["a cell failed\n"]


class _NotATty:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def isatty(self) -> bool:
        return False

    def write(self, text: str) -> None:
        self.lines.append(text)

    def flush(self) -> None:
        pass


# --- the command with stand-in children ---------------------------------------------------

# A stand-in for `uwmap run`: writes the cell's mission.toml and a metrics.json whose error
# depends on the strategy and seed; the 1200 bit/s cell of seed 1 fails; at 600 bit/s it
# waits (for the interrupt).
FAKE_RUN = textwrap.dedent(
    """
    import argparse, json, sys, time
    from pathlib import Path
    from uwmap.mission.loading import load_mission, mission_to_toml

    parser = argparse.ArgumentParser()
    parser.add_argument("command")
    parser.add_argument("--out", type=Path)
    parser.add_argument("--mission")
    parser.add_argument("--set", action="append", default=[])
    parser.add_argument("--quiet", action="store_true")
    parser.add_argument("--no-recording", action="store_true")
    args = parser.parse_args()
    mission = load_mission(args.mission, args.set)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "mission.toml").write_text(mission_to_toml(mission))
    (args.out / "started").touch()
    seed, rate = mission.link.seed, mission.link.rate_bps
    print("fake run of", args.out.name)
    if rate == 600 and mission.strategy.name == "multi":
        try:
            time.sleep(60)
        except KeyboardInterrupt:
            print("stopped")
            sys.exit(130)
    if rate == 1200 and seed == 1 and mission.strategy.name == "multi":
        print("boom: the agent fell over")
        sys.exit(1)
    error = {"none": 4.0, "full": 1.0}.get(mission.strategy.name, 2.0) + 0.5 * seed
    metrics = {
        "position_error_px": {"mean": error, "std": 0.1},
        "heading_error_rad": {"mean": 0.01},
        "inter_robot_edges": 3, "images_sent": 4, "images_useful": 2,
        "link": {"times_capacity_mean": 0.5, "over_capacity_steps": 0},
        "realtime_factor": 10.0,
    }
    (args.out / "metrics.json").write_text(json.dumps(metrics))
    """
)


@pytest.fixture
def fake_children(tmp_path: Path, monkeypatch) -> None:
    script = tmp_path / "fake_run.py"
    script.write_text(FAKE_RUN, encoding="utf-8")
    monkeypatch.setattr(cmd_sweep, "uwmap_argv", lambda *args: [sys.executable, str(script), *args])


def test_a_failed_cell_is_recorded_and_the_sweep_resumes(
    tmp_path: Path, mission_file: Path, fake_children, capsys
) -> None:
    out = tmp_path / "sweep"
    flags = ["--mission", str(mission_file), "--rates", "4800,1200", "--loss", "none"]
    flags += ["--seeds", "2", "--jobs", "2", "--out", str(out)]
    assert main(["sweep", *flags]) == EXIT_FAILURE
    captured = capsys.readouterr()
    assert "cell r1200-lossless_multi_s1 failed (exit code 1)" in captured.err
    assert "1 cells failed: r1200-lossless_multi_s1" in captured.err
    data = json.loads((out / SWEEP_FILE).read_text())
    assert data["counts"] == {"cells": 8, "done": 7, "skipped": 0, "failed": 1, "not_run": 0}
    cells = {c["cell"]: c for c in data["cells"]}
    failed = cells["r1200-lossless_multi_s1"]
    assert failed["status"] == "failed" and failed["exit_code"] == 1
    assert "boom: the agent fell over" in failed["log_tail"]
    assert (out / failed["folder"] / RUN_LOG_FILE).exists()
    assert cells["r4800-lossless_multi_s0"]["gain"] == pytest.approx(2 / 3)
    assert cells["r4800-lossless_multi_s1"]["figures"]["position_error_mean_px"] == 2.5
    assert data["references"] == {"0": {"none": 4.0, "full": 1.0}, "1": {"none": 4.5, "full": 1.5}}
    rows = {(a["setting"], a["strategy"]): a for a in data["aggregates"]}
    assert rows[("r1200-lossless", "multi")]["failed_seeds"] == [1]
    assert rows[("r4800-lossless", "multi")]["error_mean_px"] == 2.25
    assert "| 1200 | none | - | multi | 2.00 | 0.67 |" in (out / SWEEP_TABLE_FILE).read_text()
    for plot in (SWEEP_RATE_PLOT, SWEEP_LOSS_PLOT):
        assert (out / plot).stat().st_size > 0

    # again into the same folder: only the failed cell runs (and fails again)
    marker = sweep_cell_dir(out, "r4800-lossless_multi_s0") / METRICS_FILE
    before = marker.stat().st_mtime_ns
    assert main(["sweep", *flags, "--quiet"]) == EXIT_FAILURE
    err = capsys.readouterr().err
    assert f"resuming in {out}: 7 of 8 cells already have their {METRICS_FILE}" in err
    assert marker.stat().st_mtime_ns == before
    data = json.loads((out / SWEEP_FILE).read_text())
    assert data["counts"] == {"cells": 8, "done": 0, "skipped": 7, "failed": 1, "not_run": 0}

    # and with another mission: refused before anything runs
    other = [*flags, "--set", "camera.noise_std_dn=3"]
    assert main(["sweep", *other]) == EXIT_USAGE
    assert "holds a finished run of another mission (camera.noise_std_dn differs)" in (
        capsys.readouterr().err
    )


def test_an_interrupt_stops_the_running_cells_and_writes_what_finished(
    tmp_path: Path, mission_file: Path, fake_children, capsys
) -> None:
    out = tmp_path / "sweep"
    waiting = sweep_cell_dir(out, "r600-lossless_multi_s0") / "started"

    def interrupt() -> None:
        if wait_until(waiting.exists, 60):
            time.sleep(0.5)  # the other cells end meanwhile
            os.kill(os.getpid(), signal.SIGINT)

    thread = threading.Thread(target=interrupt, daemon=True)
    thread.start()
    flags = ["--mission", str(mission_file), "--rates", "4800,600", "--loss", "none"]
    code = main(["sweep", *flags, "--seeds", "1", "--jobs", "1", "--out", str(out), "--quiet"])
    thread.join(5)
    assert code == EXIT_INTERRUPTED
    assert "interrupted; stopping 1 running cells" in capsys.readouterr().err
    data = json.loads((out / SWEEP_FILE).read_text())
    assert data["interrupted"] is True
    statuses = {c["cell"]: (c["status"], c["exit_code"]) for c in data["cells"]}
    assert statuses == {
        "ref_none_s0": ("done", 0),
        "ref_full_s0": ("done", 0),
        "r4800-lossless_multi_s0": ("done", 0),
        "r600-lossless_multi_s0": ("interrupted", 130),
    }
    assert "stopped" in (sweep_cell_dir(out, "r600-lossless_multi_s0") / RUN_LOG_FILE).read_text()
    assert (out / SWEEP_RATE_PLOT).exists() and (out / SWEEP_TABLE_FILE).exists()


# --- the real thing ----------------------------------------------------------------------


@pytest.mark.slow
def test_a_tiny_sweep_end_to_end(tmp_path: Path, mission_file: Path) -> None:
    out = tmp_path / "sweep"
    started = time.monotonic()
    done = run_uwmap(
        "sweep",
        "--mission",
        str(mission_file),
        "--rates",
        "4800,1200",
        "--loss",
        "none",
        "--seeds",
        "1",
        "--jobs",
        "2",
        "--out",
        str(out),
        cwd=tmp_path,
        timeout_s=300,
    )
    assert done.returncode == EXIT_OK, done.stderr[-3000:]
    assert f"table: {out / SWEEP_TABLE_FILE}" in done.stdout
    assert "cell 4/4 done" in done.stderr  # the progress line (not a terminal: every tenth)
    for name in (SWEEP_FILE, SWEEP_TABLE_FILE, SWEEP_RATE_PLOT, SWEEP_LOSS_PLOT):
        assert (out / name).stat().st_size > 0, name
    data = json.loads((out / SWEEP_FILE).read_text())
    assert data["counts"] == {"cells": 4, "done": 4, "skipped": 0, "failed": 0, "not_run": 0}
    assert {c["cell"] for c in data["cells"]} == {
        "ref_none_s0",
        "ref_full_s0",
        "r4800-lossless_multi_s0",
        "r1200-lossless_multi_s0",
    }
    for cell in data["cells"]:
        figures = cell["figures"]
        assert cell["exit_code"] == 0 and figures is not None, cell
        assert math.isfinite(figures["position_error_mean_px"]), cell
        assert figures["link"]["channels"] == 1, cell
        assert (out / cell["folder"] / RUN_LOG_FILE).exists()
        assert (out / cell["folder"] / METRICS_FILE).exists()
        gain = cell["gain"]
        assert gain is None or math.isfinite(gain), cell
    refs = data["references"]["0"]
    cells = {c["cell"]: c for c in data["cells"]}
    if refs["none"] != refs["full"]:
        assert cells["r4800-lossless_multi_s0"]["gain"] is not None
    assert cells["ref_full_s0"]["figures"]["link"]["unlimited"] is True
    assert (
        cells["r1200-lossless_multi_s0"]["figures"]["link"]["capacity_bytes_per_channel_step"]
        == 150
    )
    table = (out / SWEEP_TABLE_FILE).read_text()
    assert "| 1200 | none | - | multi |" in table and "full (reference)" in table
    assert time.monotonic() - started < 120

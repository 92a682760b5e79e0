"""The sweep's fair-comparison figures on hand-made records: the bytes, edges per kB and
false edges kept and aggregated, the paired comparison with a baseline, the error over
time averaged over seeds, and the two plots they draw."""

from __future__ import annotations

from pathlib import Path

import pytest
from test_sweep import facts

from uwmap.common.errors import UsageError
from uwmap.launch import sweep as S
from uwmap.launch import sweep_compare as C


def record(setting: str, strategy: str, seed: int, error: float | None, **figures) -> dict:
    kind = "reference" if setting == "ref" else "grid"
    done = error is not None
    return {
        "cell": f"{setting}_{strategy}_s{seed}",
        "kind": kind,
        "setting": setting,
        "strategy": strategy,
        "seed": seed,
        "status": S.DONE if done else S.FAILED,
        "figures": {**S.cell_figures({}), "position_error_mean_px": error, **figures}
        if done
        else None,
    }


def series(*points: tuple[float, float]) -> dict:
    return {
        "mission_s": [t for t, _ in points],
        "position_error_mean_px": [e for _, e in points],
    }


def sample() -> list[dict]:
    return [
        record("ref", "none", 0, 9.0, bytes_sent=500),
        record("ref", "full", 0, 1.0, bytes_sent=90_000),
        record(
            "r1200-lossless",
            "multi",
            0,
            4.0,
            bytes_sent=20_000,
            error_over_time=series((0, 1), (25, 3)),
        ),
        record(
            "r1200-lossless",
            "multi",
            1,
            5.0,
            bytes_sent=22_000,
            error_over_time=series((0, 2), (25, 5)),
        ),
        record("r1200-lossless", "multi", 2, 2.0),
        record("r1200-lossless", "gain", 0, 2.0, bytes_sent=21_000, error_over_time=series((0, 1))),
        record("r1200-lossless", "gain", 1, 4.0, bytes_sent=23_000),
        record("r1200-lossless", "gain", 2, None),  # failed: seed 2 does not pair
        record("r300-lossless", "gain", 0, 3.0),  # no multi on this setting
        record("r300-lossless", "multi", 0, None),
    ]


def test_the_baseline_is_multi_when_it_runs_or_one_asked_for() -> None:
    assert C.choose_baseline(None, ["multi", "gain"]) == "multi"
    assert C.choose_baseline(None, ["gain", "none"]) is None
    assert C.choose_baseline("gain", ["multi", "gain"]) == "gain"
    with pytest.raises(UsageError, match="--baseline 'full'"):
        C.choose_baseline("full", ["multi", "gain"])


def test_ratios_pair_by_seed_on_the_same_setting() -> None:
    comparison = C.paired_comparison(sample(), "multi")
    assert comparison["baseline"] == "multi"
    rows = {(r["setting"], r["strategy"]): r for r in comparison["rows"]}
    assert set(rows) == {("r1200-lossless", "gain"), ("r300-lossless", "gain")}  # no refs
    row = rows[("r1200-lossless", "gain")]
    assert row["ratio_by_seed"] == {"0": 0.5, "1": 0.8, "2": None}
    assert row["ratio_mean"] == pytest.approx(0.65) and row["seeds_paired"] == 2
    unpaired = rows[("r300-lossless", "gain")]
    assert unpaired["ratio_by_seed"] == {"0": None} and unpaired["ratio_mean"] is None
    assert C.ratio_text(row) == "0.65 (0.50, 0.80, n/a)"
    assert C.paired_comparison(sample(), None)["rows"] == []


def test_the_comparison_section_of_the_table() -> None:
    f = facts()
    settings = {
        s.token: s.describe(f)
        for s in (S.LinkSetting("grid", rate, S.LossSpec("none")) for rate in (1200.0, 300.0))
    }
    lines = C.comparison_markdown(C.paired_comparison(sample(), "multi"), settings)
    assert "| 1200 | none | - | gain/multi | 0.65 (0.50, 0.80, n/a) |" in lines
    assert "| 300 | none | - | gain/multi | n/a |" in lines
    only = C.comparison_markdown(C.paired_comparison(sample()[:5], "multi"), settings)
    assert any("nothing to compare" in line for line in only)
    none = C.comparison_markdown(C.paired_comparison(sample(), None), settings)
    assert any("No baseline" in line for line in none)


def test_bytes_edges_per_kb_and_false_edges_are_kept_and_averaged() -> None:
    metrics = {
        "bytes_sent": 12_000,
        "inter_robot_edges_per_kb": 0.5,
        "false_inter_robot_edges": {"count": 2, "total": 6, "threshold_px": {"1": 6.4}},
        "link_airtime_bytes": 9_000,
        "error_over_time": series((0, 1.0)),
        "link": {"times_capacity_mean": 0.4},
    }
    figures = S.cell_figures(metrics)
    assert figures["bytes_sent"] == 12_000 and figures["inter_robot_edges_per_kb"] == 0.5
    assert figures["false_inter_robot_edges"] == 2 and figures["link_airtime_bytes"] == 9_000
    assert figures["error_over_time"] == series((0, 1.0)) and figures["link"] == metrics["link"]
    records = [
        record("r1200-lossless", "gain", seed, 2.0, **{**figures, "position_error_mean_px": 2.0})
        for seed in (0, 1)
    ]
    records[1]["figures"].update(bytes_sent=8_000, false_inter_robot_edges=0)
    (row,) = S.aggregate(records)
    assert row["bytes_sent_mean"] == 10_000 and row["false_edges_mean"] == 1.0
    assert row["edges_per_kb_mean"] == 0.5
    f = facts()
    setting = S.LinkSetting("grid", 1200.0, S.LossSpec("none")).describe(f)
    line = S.table_row(row, setting)
    assert "| 1 | 10.0 | 0.500 |" in line  # false edges, sent (kB), edges per kB
    assert line.count("|") == S.TABLE_HEADER.splitlines()[0].count("|")


def test_the_error_over_time_is_averaged_over_the_seeds_that_have_it() -> None:
    mean = C.mean_series([series((0, 1), (25, 3)), series((0, 2), (25, 5), (50, 4)), None])
    assert mean == {"mission_s": [0.0, 25.0, 50.0], "position_error_mean_px": [1.5, 4.0, 4.0]}
    rows = {
        (r["setting"], r["strategy"]): r for r in C.with_series(S.aggregate(sample()), sample())
    }
    assert rows[("r1200-lossless", "multi")]["error_over_time_mean"] == series((0, 1.5), (25, 4))
    assert rows[("r300-lossless", "multi")]["error_over_time_mean"] == series()


def test_the_bytes_and_time_plots_are_drawn(tmp_path: Path) -> None:
    from uwmap.launch.sweep_plots import plot_error_vs_bytes, plot_error_vs_time

    f = facts()
    settings = {
        s.token: s.describe(f)
        for s in [S.reference_setting(f)]
        + [S.LinkSetting("grid", rate, S.LossSpec("none")) for rate in (1200.0, 300.0)]
    }
    records = sample()
    aggregates = C.with_series(S.aggregate(records), records)
    plot_error_vs_bytes(tmp_path / "bytes.png", aggregates, records, settings, "title")
    plot_error_vs_time(tmp_path / "time.png", aggregates, settings, "title")
    assert (tmp_path / "bytes.png").stat().st_size > 10_000
    assert (tmp_path / "time.png").stat().st_size > 10_000
    plot_error_vs_bytes(tmp_path / "empty.png", [], [], settings, "nothing")
    plot_error_vs_time(tmp_path / "empty_time.png", [], settings, "nothing")
    assert (tmp_path / "empty.png").stat().st_size > 0


def test_each_setting_of_a_sweep_has_its_own_line_style() -> None:
    from uwmap.launch.sweep_plots import setting_style

    # five rates crossed with four losses: twenty lines per strategy, none drawn alike
    styles = [tuple(sorted(setting_style(i).items())) for i in range(24)]
    assert len(set(styles)) == 24
    assert setting_style(0) == {"ls": "-"} and setting_style(4)["ls"] == "-"

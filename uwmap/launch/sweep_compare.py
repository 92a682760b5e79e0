"""``uwmap sweep``'s comparison of strategies, paired by seed, and the error over mission
time averaged over seeds (pure: records in, values out; ``sweep`` holds the rest).

Paired comparison: on every link setting, for every strategy but the baseline, the ratio
E_strategy / E_baseline of the mean position errors of the two runs of the same seed (same
camera noise, same link draws), and the mean of those ratios; < 1 is better than the
baseline. A seed pairs only when both runs finished with an error.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Mapping, Sequence
from typing import Any

from uwmap.common.errors import UsageError
from uwmap.launch.sweep import FINISHED, number_text

DEFAULT_BASELINE = "multi"  # the seed's Algorithm 1: what a new strategy has to beat
RATIO_EPSILON_PX = 1e-9  # a baseline error below this: no ratio


def choose_baseline(text: str | None, strategies: Sequence[str]) -> str | None:
    """``--baseline``: one of the strategies run; by default ``multi`` when it runs, else
    none (no paired comparison)."""
    if text is None:
        return DEFAULT_BASELINE if DEFAULT_BASELINE in strategies else None
    if text not in strategies:
        raise UsageError(
            f"--baseline {text!r}: not among --strategies ({', '.join(strategies)}); "
            "the baseline runs on every link setting"
        )
    return text


def _error(record: Mapping[str, Any]) -> float | None:
    if record.get("status") not in FINISHED:
        return None
    value = (record.get("figures") or {}).get("position_error_mean_px")
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return None
    return float(value)


def paired_comparison(records: Sequence[Mapping[str, Any]], baseline: str | None) -> dict:
    """Per (setting, strategy) of the grid and outage settings, the error ratio to the
    ``baseline`` on the same setting, seed by seed, and its mean (None without a pair)."""
    rows: list[dict[str, Any]] = []
    if baseline is None:
        return {"baseline": None, "metric": "position_error_mean_px", "rows": rows}
    errors: dict[tuple[str, str], dict[int, float | None]] = {}
    for record in records:
        if record.get("kind") == "reference":
            continue
        key = (record["setting"], record["strategy"])
        errors.setdefault(key, {})[int(record["seed"])] = _error(record)
    for (setting, strategy), by_seed in errors.items():
        if strategy == baseline:
            continue
        base = errors.get((setting, baseline), {})
        ratios: dict[str, float | None] = {}
        for seed in sorted(by_seed):
            e, e_base = by_seed[seed], base.get(seed)
            paired = e is not None and e_base is not None and e_base > RATIO_EPSILON_PX
            ratios[str(seed)] = e / e_base if paired else None
        known = [r for r in ratios.values() if r is not None]
        rows.append(
            {
                "setting": setting,
                "strategy": strategy,
                "baseline": baseline,
                "ratio_by_seed": ratios,
                "ratio_mean": statistics.fmean(known) if known else None,
                "seeds_paired": len(known),
            }
        )
    return {"baseline": baseline, "metric": "position_error_mean_px", "rows": rows}


def ratio_text(row: Mapping[str, Any]) -> str:
    """``gain/multi: 0.71 (0.65, 0.74, 0.73)``'s figures: the mean, then seed by seed."""

    def fmt(value: float | None) -> str:
        return "n/a" if value is None else f"{value:.2f}"

    text = fmt(row["ratio_mean"])
    per_seed = list(row["ratio_by_seed"].values())
    if len(per_seed) > 1:
        text += " (" + ", ".join(fmt(r) for r in per_seed) + ")"
    return text


def comparison_markdown(
    comparison: Mapping[str, Any], settings: Mapping[str, Mapping[str, Any]]
) -> list[str]:
    """sweep.md's section of the paired comparison (``settings``: the link settings as
    ``LinkSetting.describe`` gives them)."""
    baseline = comparison["baseline"]
    lines = ["## Paired comparison", ""]
    if baseline is None:
        return [*lines, f"No baseline: `{DEFAULT_BASELINE}` did not run (see --baseline).", ""]
    if not comparison["rows"]:
        return [*lines, f"Only the baseline `{baseline}` ran: nothing to compare.", ""]
    lines += [
        f"Mean position error of each strategy over that of `{baseline}` on the same link "
        "setting and seed (< 1: better than the baseline); the mean over seeds, then seed "
        "by seed.",
        "",
        "| rate (bit/s) | loss | outage | comparison | error ratio, mean (per seed) |",
        "|---|---|---|---|---|",
    ]
    for row in comparison["rows"]:
        setting = settings[row["setting"]]
        cells = [
            number_text(setting["rate_bps"]),
            setting["loss_text"],
            setting["outage_text"] or "-",
            f"{row['strategy']}/{baseline}",
            ratio_text(row),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return [*lines, ""]


def mean_series(series: Sequence[Mapping[str, Any] | None]) -> dict[str, list[float]]:
    """The seeds' error-over-time series (metrics.json's ``error_over_time``) averaged at
    each mission time that any of them has, over the seeds that have it."""
    at: dict[float, list[float]] = {}
    for one in series:
        if not isinstance(one, Mapping):
            continue
        times, errors = one.get("mission_s") or [], one.get("position_error_mean_px") or []
        for time_s, error in zip(times, errors, strict=False):
            if error is not None and math.isfinite(error):
                at.setdefault(float(time_s), []).append(float(error))
    times = sorted(at)
    return {
        "mission_s": times,
        "position_error_mean_px": [statistics.fmean(at[t]) for t in times],
    }


def with_series(
    aggregates: Sequence[Mapping[str, Any]], records: Sequence[Mapping[str, Any]]
) -> list[dict[str, Any]]:
    """The aggregates, each with ``error_over_time_mean``: its finished seeds' series
    averaged (``mean_series``)."""
    series: dict[tuple[str, str], list[Any]] = {}
    for record in records:
        if record.get("status") in FINISHED and record.get("figures"):
            key = (record["setting"], record["strategy"])
            series.setdefault(key, []).append(record["figures"].get("error_over_time"))
    return [
        {
            **row,
            "error_over_time_mean": mean_series(series.get((row["setting"], row["strategy"]), [])),
        }
        for row in aggregates
    ]

"""Write the shaper's accounting into the run folder (the process's only file output)."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from uwmap.common.run_layout import LINK_STATS_FILE, LINK_TOTALS_FILE
from uwmap.link_shaper.accounting import Counters
from uwmap.link_shaper.stats_wire import StatsReport


def write_accounting(
    out_dir: Path, reports: list[StatsReport], totals: Counters, in_flight_bytes: int = 0
) -> None:
    """``link_stats.jsonl`` (every channel's row of every step) and ``link_totals.json``
    (``in_flight_at_end_bytes``: what was still on its way when the mission ended)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    refusals: dict[str, dict[str, int]] = {}
    with (out_dir / LINK_STATS_FILE).open("w", encoding="utf-8") as stream:
        for report in reports:
            for row in report.channels:
                record = {**row.to_dict(), "unlimited": report.unlimited}
                stream.write(json.dumps(record) + "\n")
            for refusal in report.refusals:
                entry = refusals.setdefault(refusal.reason, {"msgs": 0, "bytes": 0})
                entry["msgs"] += refusal.msgs
                entry["bytes"] += refusal.bytes
    summary = {
        "steps": len(reports),
        "end_to_end": asdict(totals),
        "in_flight_at_end_bytes": in_flight_bytes,
        "refusals": refusals,
    }
    (out_dir / LINK_TOTALS_FILE).write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")

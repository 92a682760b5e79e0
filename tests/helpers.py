"""Small helpers shared by the tests (imported as ``helpers``: pytest puts tests/ on the path)."""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable


def wait_until(condition: Callable[[], object], timeout_s: float) -> bool:
    """Poll ``condition`` until it holds or ``timeout_s`` passes; its last value, as bool."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.01)
    return bool(condition())


def rrd_rows(reader: object, store: object) -> dict[str, Counter[str]]:
    """entity path -> non-null rows per column, over every chunk of a recording store."""
    rows: dict[str, Counter[str]] = {}
    for chunk in reader.stream(store=store):  # type: ignore[attr-defined]
        batch = chunk.to_record_batch()
        per = rows.setdefault(chunk.entity_path, Counter())
        for name in batch.schema.names:
            per[name] += len(batch) - batch.column(name).null_count
    return rows


__all__ = ["rrd_rows", "wait_until"]

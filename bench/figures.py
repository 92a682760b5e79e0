"""What every benchmark does with its figures: print them, and save them as JSON if asked."""

from __future__ import annotations

import json
from pathlib import Path


def emit(figures: dict, path: Path | None, *, show: bool = True) -> None:
    """Print ``figures`` as JSON (if ``show``) and write them to ``path`` (if given)."""
    text = json.dumps(figures, indent=2)
    if show:
        print(text)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text + "\n", encoding="utf-8")
        if not show:
            print(f"wrote {path}")

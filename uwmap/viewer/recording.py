"""Which Rerun recording a process logs into, and where the Rerun tools are.

Every process of a mission logs into ONE Rerun recording: the same application id
(``uwmap``) and a recording id derived from the mission name and the run id, so the
viewer (live) or ``rerun rrd merge`` (afterwards) lays all processes' data side by side.
"""

from __future__ import annotations

import shutil
import sys
import uuid
from pathlib import Path

APPLICATION_ID = "uwmap"
RECORDING_NAMESPACE = uuid.uuid5(uuid.NAMESPACE_URL, "uwmap/recording")
DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"  # a native viewer on its default port


def rerun_executable() -> str | None:
    """The ``rerun`` CLI of the installed wheel (beside the interpreter, else on PATH)."""
    # a venv's bin/ is often not on PATH when its python is called by full path
    beside = Path(sys.executable).with_name("rerun")
    return str(beside) if beside.exists() else shutil.which("rerun")


def recording_id_for(mission: str, run_id: str | None) -> str:
    """The recording id every process of one run shares: a UUIDv5 of mission and run id.

    Deterministic, so processes started separately (by the launcher or by hand) agree
    without talking to each other; without a run id, the mission alone names it.
    """
    return str(uuid.uuid5(RECORDING_NAMESPACE, f"{mission}/{run_id or ''}"))

"""The agents' final graphs as g2o text: the vertex ids, and the edges read back.

A vertex id is ``robot * G2O_ID_STRIDE + index``; an ``EDGE_SE2 a b dx dy dtheta I...``
line is vertex b seen from vertex a, as ``pose_a^-1 * pose_b`` (x_px, y_px, theta_rad),
theta being the camera angle (``robot_agent/pose.py``). The writer is
``robot_agent/outputs.py``; the evaluation reads the edges back.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from uwmap.common.errors import UwmapError
from uwmap.common.vertex import VertexRef

G2O_ID_STRIDE = 1_000_000


def g2o_id(ref: VertexRef) -> int:
    return ref.robot * G2O_ID_STRIDE + ref.vertex


def ref_of_g2o_id(vertex_id: int) -> VertexRef:
    """Inverse of ``g2o_id``."""
    return VertexRef(vertex_id // G2O_ID_STRIDE, vertex_id % G2O_ID_STRIDE)


@dataclass(frozen=True)
class G2oEdge:
    """One EDGE_SE2 line: ``to_ref`` seen from ``from_ref``."""

    from_ref: VertexRef
    to_ref: VertexRef
    measurement: tuple[float, float, float]  # (x_px, y_px, theta_rad) in from_ref's frame

    @property
    def inter_robot(self) -> bool:
        return self.from_ref.robot != self.to_ref.robot


def parse_g2o_edges(text: str, source: str = "g2o") -> list[G2oEdge]:
    """The EDGE_SE2 lines of a g2o text (other lines skipped); ``source`` names it in
    errors."""
    edges = []
    for number, line in enumerate(text.splitlines(), start=1):
        parts = line.split()
        if not parts or parts[0] != "EDGE_SE2":
            continue
        try:
            a, b = int(parts[1]), int(parts[2])
            dx, dy, dtheta = (float(p) for p in parts[3:6])
        except (IndexError, ValueError):
            raise UwmapError(f"{source}:{number}: not an EDGE_SE2 line: {line!r}") from None
        edges.append(G2oEdge(ref_of_g2o_id(a), ref_of_g2o_id(b), (dx, dy, dtheta)))
    return edges


def read_g2o_edges(path: Path) -> list[G2oEdge]:
    """The edges of a g2o file."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise UwmapError(f"{path}: cannot read the graph: {exc}") from None
    return parse_g2o_edges(text, str(path))

"""Where things live in the recording (entity paths, colours) and the default layout.

Entity tree (world frame = scene pixels, x right, y down):

    /scene                                   the backdrop (static, reduced resolution)
    /robot_<i>/mosaic/robot_<j>/<vertex>     a tile robot i holds, made by robot j
    /robot_<i>/graph/vertices                robot i's graph vertices (points)
    /robot_<i>/graph/{incremental,loop,inter_robot}   its edges by kind (line strips)
    /robot_<i>/pose                          its current pose (arrow)
    /robot_<i>/peers/robot_<j>               its view of peer j's trajectory
    /robot_<i>/truth                         its true trajectory (display only)
    /link/{bytes,capacity,backlog}/<a>_<b>   the shaper's time series per channel
    /events/<process>                        text log
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun.blueprint as rrb

EDGE_KINDS = ("incremental", "loop", "inter_robot")
EDGE_COLORS = {
    "incremental": (90, 170, 255),  # blue: odometry chain
    "loop": (255, 200, 40),  # amber: own revisits
    "inter_robot": (255, 60, 200),  # magenta: what the link bought
}
ROBOT_COLORS = [(230, 80, 60), (60, 200, 90), (70, 140, 255), (240, 190, 40)]
TRUTH_COLOR = (255, 255, 255, 160)
CAPACITY_COLOR = (200, 200, 200)

# Draw orders: backdrop under tiles under graph under pose (higher is drawn on top).
SCENE_DRAW_ORDER = -100.0
TILE_DRAW_ORDER = -90.0  # + 1e-3 per tile, so later tiles cover earlier ones
TRUTH_DRAW_ORDER = 5.0
GRAPH_DRAW_ORDER = 10.0
POSE_DRAW_ORDER = 30.0

# The backdrop is dimmed: tiles show the same sea floor, and must stand out from it.
SCENE_OPACITY = 0.35

SCENE = "/scene"
LINK = "/link"
EVENTS = "/events"


def robot_color(robot: int) -> tuple[int, int, int]:
    return ROBOT_COLORS[(robot - 1) % len(ROBOT_COLORS)]


def robot_root(robot: int) -> str:
    return f"/robot_{robot}"


def tile_path(robot: int, owner_robot: int, owner_vertex: int) -> str:
    return f"/robot_{robot}/mosaic/robot_{owner_robot}/{owner_vertex}"


def graph_path(robot: int, part: str) -> str:
    """``part`` is ``vertices`` or an edge kind."""
    return f"/robot_{robot}/graph/{part}"


def pose_path(robot: int) -> str:
    return f"/robot_{robot}/pose"


def peer_path(robot: int, peer: int) -> str:
    return f"/robot_{robot}/peers/robot_{peer}"


def truth_path(robot: int) -> str:
    return f"/robot_{robot}/truth"


def link_path(series: str, channel: tuple[int, int]) -> str:
    """``series`` is ``bytes``, ``capacity`` or ``backlog``; a channel's ends in order."""
    a, b = sorted(channel)
    return f"{LINK}/{series}/{a}_{b}"


def event_path(process: str) -> str:
    return f"{EVENTS}/{process}"


def default_blueprint(
    robot_ids: Sequence[int], scene_size_px: tuple[int, int] | None = None
) -> rrb.Blueprint:
    """One 2D view per robot, a team view, the link plots and the event log."""
    bounds = None
    if scene_size_px is not None:
        width, height = scene_size_px
        bounds = rrb.VisualBounds2D(x_range=[0.0, float(width)], y_range=[0.0, float(height)])
    robot_views = [
        rrb.Spatial2DView(
            name=f"robot {robot}",
            origin="/",
            contents=[f"+ {SCENE}", f"+ {robot_root(robot)}/**"],
            visual_bounds=bounds,
        )
        for robot in robot_ids
    ]
    team = rrb.Spatial2DView(
        name="team",
        origin="/",
        contents=[f"+ {SCENE}"]
        + [f"+ {pose_path(r)}" for r in robot_ids]
        + [f"+ {truth_path(r)}" for r in robot_ids]
        + [f"+ {graph_path(r, 'inter_robot')}" for r in robot_ids],
        visual_bounds=bounds,
    )
    airtime = rrb.TimeSeriesView(
        name="link: bytes per step vs capacity",
        origin=LINK,
        contents=[f"+ {LINK}/bytes/**", f"+ {LINK}/capacity/**"],
    )
    backlog = rrb.TimeSeriesView(name="link: queued bytes", origin=f"{LINK}/backlog")
    events = rrb.TextLogView(name="events", origin=EVENTS)
    columns = 2 if len(robot_views) > 1 else 1
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Grid(*robot_views, grid_columns=columns, name="robots"),
            rrb.Vertical(team, airtime, backlog, events, row_shares=[3, 2, 1, 2]),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="step"),
        collapse_panels=False,
    )

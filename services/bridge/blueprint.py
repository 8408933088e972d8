"""The viewer layout the bridge ships with every recording and live stream.

Without a blueprint Rerun lays out a grid by heuristics: a small 3D view and one plot per
scalar entity. Kobo's layout (entity paths as in :mod:`kobo.services.bridge.mapping`)::

    +--------------------------------------+---------------------------+
    |                                      | Joints (q1..q7, one plot) |
    |  World (3D): robot links, ee path,   +---------------------------+
    |  people (wrist, trail, arm), goals,  | Skills and belief         |
    |  particles, planned/adapted paths    +---------------------------+
    |                                      | Safety (clearance, S_p)   |
    |                                      +---------------------------+
    |                                      | Learner: plot | its log   |
    +--------------------------------------+---------------------------+
    | Events (text logs of every service, collapsed time panel below)  |
    +------------------------------------------------------------------+

Entity filters can only end in ``/**`` (no wildcards inside a path), so each panel picks
top-level subtrees; a 3D view ignores the scalars and text logs in them.

Every plot shows the last ``plot_window_s`` seconds on both timelines, not the whole
history: a plot over all of an hour's samples costs the viewer more each second, and was
measured as the main reason a live web viewer fell tens of seconds behind
(``benchmarks/bridge_viewer_lag.py``).
"""

from __future__ import annotations

import rerun.blueprint as rrb

__all__ = ["NOT_SHOWN", "VIEW_NAMES", "kobo_blueprint", "shown"]

PLOT_WINDOW_S = 30.0

# Entities no view of the blueprint shows -- scalars outside every plot's origin, and the
# bridge's own counters (left out of Events too): the live stream leaves them out (each is
# a chunk the viewer ingests every batch), the recording keeps them. Path prefixes.
NOT_SHOWN = (
    "bridge/",
    "sim/status/",
    "adaptation/status/",
    "adaptation/phase",  # and phase_velocity
    "adaptation/solve_time_ms",
    "adaptation/min_predicted_distance_m",
)

VIEW_NAMES = ("World", "Joints", "Skills and belief", "Safety", "Learner", "Learner log", "Events")


def _recent(window_s: float) -> list[rrb.VisibleTimeRange]:
    from kobo.services.bridge.mapping import SIM_TIMELINE, WALL_TIMELINE

    return [
        rrb.VisibleTimeRange(
            timeline,
            start=rrb.TimeRangeBoundary.cursor_relative(seconds=-window_s),
            end=rrb.TimeRangeBoundary.cursor_relative(),
        )
        for timeline in (WALL_TIMELINE, SIM_TIMELINE)
    ]


def kobo_blueprint(plot_window_s: float = PLOT_WINDOW_S, world: bool = True) -> rrb.Blueprint:
    """The bridge's blueprint (see the module docstring); ``world=False`` leaves out the 3D
    view (a browser without GPU rasterises it on the CPU, see ``BridgeConfig.view_3d``)."""
    recent = _recent(plot_window_s)
    world_view = rrb.Spatial3DView(
        name="World",
        origin="/",
        contents=[
            "+ /robot/**",
            "+ /mocap/**",
            "+ /perception/**",
            "+ /adaptation/**",
            "+ /sim/command/**",
            "+ /skills/demonstrations/**",
        ],
    )
    joints = rrb.TimeSeriesView(name="Joints", origin="/robot/joint_state", time_ranges=recent)
    skills = rrb.TimeSeriesView(
        name="Skills and belief",
        origin="/",
        contents=["+ /skills/**", "+ /perception/**"],
        time_ranges=recent,
    )
    safety = rrb.TimeSeriesView(name="Safety", origin="/adaptation/safety", time_ranges=recent)
    learner = rrb.Horizontal(
        rrb.TimeSeriesView(name="Learner", origin="/learner", time_ranges=recent),
        rrb.TextLogView(name="Learner log", origin="/learner"),
        name="Learner",
    )
    events = rrb.TextLogView(
        name="Events",
        origin="/",
        contents=["+ /**", "- /learner/**", "- /bridge/**"],
    )
    right = rrb.Vertical(joints, skills, safety, learner)
    top = rrb.Horizontal(world_view, right, column_shares=[3, 2]) if world else right
    return rrb.Blueprint(
        rrb.Vertical(
            top,
            events,
            row_shares=[4, 1],
        ),
        rrb.TimePanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        auto_views=False,
        auto_layout=False,
    )


def shown(path: str) -> bool:
    """Whether the blueprint shows entity ``path`` (as logged, without a leading ``/``)."""
    return not path.startswith(NOT_SHOWN)

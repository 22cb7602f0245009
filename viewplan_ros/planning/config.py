"""The viewpoint search's tuning, :class:`PlannerConfig`, apart from the search itself.

The planner node declares its parameters with these defaults before it imports the search
(scipy and shapely: most of its start-up), so that it joins the DDS graph first. The search
re-exports it: ``viewplan_ros.planning.viewpoint.PlannerConfig`` is the same class.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PlannerConfig:
    """Tuning of the viewpoint search; lengths in metres.

    ``s_min``: the shortest step worth commanding; below it the plan is a stop.
    ``s_step``: the decrement of 3.2.2 step (2); also the resolution of the answer.
    ``goal_tolerance``: the goal counts as reached when the estimate is this close to it and no
    safe step ends on the goal point itself; ``goal_settle``: closer than this, no step is tried.
    ``goal_sigma``: beyond the paper, the goal is declared only when the *worst position*, the
    estimate plus ``goal_sigma`` times the largest standard deviation of its position, is within
    ``goal_tolerance`` of the goal; otherwise the robot stops there and observes (0: the
    estimate alone decides).
    ``k_sigma``: the k of the prior's k-sigma ellipse in the worst positions (the paper's 3
    for the whole spread; 4 here, the input's part bounded by its truncation box; see the
    module docstring); ``visibility_k_sigma``: the k of the landmarks' image
    areas in the visibility test of 3.3 (the paper's 3).
    ``table_step``: spacing of the tabulated trajectory (the chord error of a 1 m radius arc
    sampled every 1 cm is 12 um).
    ``sweep_fractions``: fractions of the step at which the swept region is checked.
    ``arc_samples``: points per arc polyline in the collision checks.
    """

    s_min: float = 0.05
    s_step: float = 0.01
    k_sigma: float = 4.0
    visibility_k_sigma: float = 3.0
    goal_tolerance: float = 0.4
    goal_settle: float = 0.1
    goal_landing: float = 0.2
    goal_sigma: float = 3.0
    table_step: float = 0.01
    sweep_fractions: tuple[float, ...] = (0.0, 1.0 / 3.0, 2.0 / 3.0)
    arc_samples: int = 12

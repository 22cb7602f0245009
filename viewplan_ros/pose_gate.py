"""Which ``pose`` messages the planner plans from: one plan, one command, per viewpoint.

The localizer publishes the estimate for a viewpoint more than once
(:mod:`viewplan_ros.localizer`): again with the same stamp when late detections are folded in,
and again with a *new* stamp when the camera trigger re-anchors the viewpoint to its real
capture instant (the base arrived later than predicted because it waited for a command; the
detector needs a pose stamped near the capture). A planner that took the re-anchored pose for a
new viewpoint planned a second command for one viewpoint: the base, already holding the first,
replaced it or queued it for the next cycle, while the localizer applied both, one cycle each.
The estimate then ran ahead of the robot by a step it never made (measured: two robots at once
on a loaded 2-core machine, the localizer one viewpoint ahead of the base; in CI the planner
reported the goal 5.25 m before it).

The rule (:meth:`PoseGate.classify`), from what the localizer can publish: the command leaving
a viewpoint is stamped with that viewpoint's pose stamp ``s``, and the localizer predicts the
next viewpoint no earlier than ``s + T``; anchoring a prediction to a capture moves it earlier by
at most its ``stamp_tolerance``, and re-anchoring the viewpoint before it moves it once more, so
the next viewpoint's pose is stamped at least ``T - 2 * stamp_tolerance`` after ``s`` (1.5 s at
the defaults, T/2). A newer pose inside that window is the same viewpoint re-published: it is
not planned from (``restamped``), and its stamp becomes the one later poses are compared with.
Beyond the window a pose is the same viewpoint too when its state and covariance are exactly
those planned from after a command that moved the robot (re-anchoring changes the stamp only;
any motion changes the state): that covers a base that waited longer than the window. After a
stop (no travel) an identical state is what the next viewpoint looks like when nothing was
observed, so there only the window decides.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from viewplan_ros.localizer import LocalizerConfig

FloatArray = NDArray[np.float64]

# stamps this close count as equal (the localizer re-publishes a pose with its exact stamp)
STAMP_EPS = 1e-6


def restamp_window(cycle_time: float, stamp_tolerance: float) -> float:
    """The shortest stamp gap between the poses of two successive viewpoints the localizer
    publishes (see the module text) [s]; 0 when the tolerance is half a cycle or more."""
    return max(0.0, float(cycle_time) - 2.0 * float(stamp_tolerance))


@dataclass
class PoseGate:
    """The planner's rule for incoming poses; ``last_stamp`` is the newest stamp of the viewpoint
    planned from (kept in the planner's hand-over file)."""

    cycle_time: float
    stamp_tolerance: float = LocalizerConfig.stamp_tolerance  # the localizer's
    last_stamp: float | None = None
    _state: tuple[FloatArray, FloatArray] | None = field(default=None, repr=False)
    _moved: bool = False

    @property
    def window(self) -> float:
        """See :func:`restamp_window`."""
        return restamp_window(self.cycle_time, self.stamp_tolerance)

    def classify(self, stamp: float, xyt: FloatArray, cov3: FloatArray) -> str:
        """``'new'`` (a viewpoint to plan from), ``'stale'`` (not newer than the last) or
        ``'restamped'`` (the viewpoint planned from, published again with a newer stamp)."""
        if self.last_stamp is None:
            return 'new'
        if stamp <= self.last_stamp + STAMP_EPS:
            return 'stale'
        if stamp - self.last_stamp < self.window:
            return 'restamped'
        if (
            self._moved
            and self._state is not None
            and np.array_equal(np.asarray(xyt, dtype=float), self._state[0])
            and np.array_equal(np.asarray(cov3, dtype=float), self._state[1])
        ):
            return 'restamped'
        return 'new'

    def planned(self, stamp: float, xyt: FloatArray, cov3: FloatArray, travel: float) -> None:
        """A command of ``travel`` [m] (0 for a stop) left the viewpoint of this pose."""
        self.last_stamp = float(stamp)
        self._state = (np.array(xyt, dtype=float), np.array(cov3, dtype=float))
        self._moved = travel != 0.0

    def restamped(self, stamp: float) -> None:
        """The viewpoint planned from was re-published at ``stamp`` (its capture instant)."""
        self.last_stamp = float(stamp)

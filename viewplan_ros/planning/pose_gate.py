"""Which ``pose`` messages the planner plans from: one plan, one command, per viewpoint.

The localizer publishes the estimate for a viewpoint more than once
(:mod:`viewplan_ros.estimation.localizer`): again with the same stamp when late detections are
folded in, and again with a *new* stamp when the camera trigger re-anchors the viewpoint to its
real capture instant (the base arrived later than predicted because it waited for a command; the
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

The capture instant can also be *earlier* than the stamp planned from: a command that reached
the localizer late (a loaded machine; a planner restarted while the base waited) makes it
predict the next viewpoint from its own receipt, after the base's real arrival, and the trigger
then moves that viewpoint back (measured in CI: planned from a prediction stamped 137.0 s, the
viewpoint re-anchored to 135.4 s, the next one captured at 138.4 s, 1.4 s after the stamp
planned from and inside the window: it was taken for a re-stamp and never planned from, and the
robot waited for ever). An older pose with exactly the state and covariance planned from is
that re-anchored viewpoint (if less than a cycle older: a pose older than that is stale): its
stamp becomes the one later poses are compared with, so the next viewpoint counts from the real
capture instant (and one stamped before the late prediction is not taken for stale).

Neither rule can be sure: when the localizer learns of a command late, it can also shift the
*next* viewpoint's stamp back into the window before the planner ever sees the earlier capture
instant (the event simulation of ``test_pose_gate`` finds it: planned from a late prediction
stamped 16.5 s, a stop; the next viewpoint published at 17.6 s). Taken for a re-stamp, it is
never planned from and the robot waits for ever. So a re-stamped pose is held
(:meth:`PoseGate.hold`), and if no new viewpoint follows within a timeout (the planner node's
``restamp_timeout``, two cycles by default: a genuine re-stamp is followed by the next
viewpoint's estimate within ``detection_timeout`` of the capture), it is planned from after
all (:meth:`PoseGate.overdue`): a robot that stands waiting gets its command late rather than
never.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from viewplan_ros.core.types import FloatArray
from viewplan_ros.estimation.localizer import LocalizerConfig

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
    # the newest re-stamped pose (stamp, state, covariance) and when it came (see overdue)
    _held: tuple[float, FloatArray, FloatArray] | None = field(default=None, repr=False)
    _held_at: float = 0.0

    @property
    def window(self) -> float:
        """See :func:`restamp_window`."""
        return restamp_window(self.cycle_time, self.stamp_tolerance)

    def classify(self, stamp: float, xyt: FloatArray, cov3: FloatArray) -> str:
        """``'new'`` (a viewpoint to plan from), ``'stale'`` (not newer than the last) or
        ``'restamped'`` (the viewpoint planned from, published again with a newer stamp)."""
        if self.last_stamp is None:
            return 'new'
        same = (
            self._state is not None
            and np.array_equal(np.asarray(xyt, dtype=float), self._state[0])
            and np.array_equal(np.asarray(cov3, dtype=float), self._state[1])
        )
        if self.last_stamp - self.cycle_time < stamp < self.last_stamp - STAMP_EPS and same:
            return 'restamped'  # re-anchored to an earlier capture instant than planned from
        if stamp <= self.last_stamp + STAMP_EPS:
            return 'stale'
        if stamp - self.last_stamp < self.window:
            return 'restamped'
        if self._moved and same:
            return 'restamped'
        return 'new'

    def planned(self, stamp: float, xyt: FloatArray, cov3: FloatArray, travel: float) -> None:
        """A command of ``travel`` [m] (0 for a stop) left the viewpoint of this pose."""
        self.last_stamp = float(stamp)
        self._state = (np.array(xyt, dtype=float), np.array(cov3, dtype=float))
        self._moved = travel != 0.0
        self._held = None

    def hold(self, stamp: float, xyt: FloatArray, cov3: FloatArray, now: float) -> None:
        """Keep a pose classified ``restamped`` that came at clock time ``now`` (see
        :meth:`overdue`; :meth:`restamped` calls it when given the pose); one
        older than the stamp planned from (re-anchored earlier, the very estimate planned from)
        is not held: it is certainly no new viewpoint."""
        if self.last_stamp is not None and stamp < self.last_stamp - STAMP_EPS:
            return
        if self._held is None or stamp >= self._held[0]:
            self._held = (float(stamp), np.array(xyt, dtype=float), np.array(cov3, dtype=float))
            self._held_at = float(now)

    def overdue(self, now: float, timeout: float) -> tuple[float, FloatArray, FloatArray] | None:
        """The held pose, once ``timeout`` has passed since it came without a new viewpoint
        (the robot would wait for ever if it was one); it is then no longer held."""
        if self._held is None or now - self._held_at < timeout:
            return None
        held, self._held = self._held, None
        return held

    def restamped(
        self,
        stamp: float,
        xyt: FloatArray | None = None,
        cov3: FloatArray | None = None,
        now: float | None = None,
    ) -> None:
        """The viewpoint planned from was re-published at ``stamp`` (its capture instant, later
        or earlier than the stamp planned from): later poses are compared with it. Given the
        pose and the clock time ``now`` it came at, it is also held (:meth:`hold`)."""
        if xyt is not None and cov3 is not None and now is not None:
            self.hold(stamp, xyt, cov3, now)  # before the stamp moves: hold compares with it
        self.last_stamp = float(stamp)

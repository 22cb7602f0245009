"""What the planner does when no normal step is safe (beyond the paper).

The paper's planner stops when no candidate step is safe, and observes again. That ends a
failure of the *estimate*; a *geometric* failure (a pose from which no single arc rejoins the
trajectory, a wall nearer than the turning circle, a goal passed beside it) it never ends.
:class:`Manoeuvres` holds the answers of :mod:`viewplan_ros.planning.viewpoint` (module
docstring, "When no step is safe"), each a constant-steering step that passes the checks of a
normal step (:class:`~viewplan_ros.planning.search.Evaluator`):

* the recovery turn (:meth:`Manoeuvres.recovery_turns`, :meth:`Manoeuvres.turn_score`): fixed
  steering towards the trajectory;
* the approach to the goal disc (:meth:`Manoeuvres.approach_goal`);
* the re-join manoeuvre (:meth:`Manoeuvres.rejoin`): the first piece of a Dubins path onto the
  trajectory or the goal;
* the back-up manoeuvre (:meth:`Manoeuvres.back_up`): a reverse step after which a forward plan
  exists;

and the rules that pick them after a failed search (:meth:`Manoeuvres.fallback`) and after
stops in a row without progress (:meth:`Manoeuvres.unstick`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from viewplan_ros.core.angles import wrap_angle
from viewplan_ros.core.dubins import Piece, sample, shortest_path
from viewplan_ros.core.motion_batch import arc_points
from viewplan_ros.core.types import FloatArray
from viewplan_ros.planning.reach import Reach
from viewplan_ros.planning.search import OK, Evaluation

if TYPE_CHECKING:
    from viewplan_ros.planning.plans import Plan
    from viewplan_ros.planning.viewpoint import StopCounter, ViewpointPlanner


# Re-join manoeuvre (see Manoeuvres.rejoin): Dubins paths of the rear axle with this
# multiple of the smallest rear radius d / tan(lambda_max) (the rest of the steering range is
# left for the corrections of later cycles), to trajectory points this far [m] ahead of the
# robot's projection, or to the goal with the final tangent or one of REJOIN_GOAL_HEADINGS
# evenly spaced headings (the goal asks for no heading).
REJOIN_RADIUS_FACTOR = 1.25
REJOIN_AHEAD = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0)
REJOIN_GOAL_HEADINGS = 8
REJOIN_NEAR_PENALTY = 3.0
# position [m] and heading [rad] standard deviations below which a stop's observation is
# not expected to help (Manoeuvres.fallback)
FALLBACK_FLOOR_XY = 0.005
FALLBACK_FLOOR_THETA = 0.005
# largest heading error [rad] at the end of a recovery turn (Manoeuvres.turn_score)
RECOVERY_MAX_HEADING_ERROR = math.radians(45.0)
# steering values of the last approach to the goal disc (Manoeuvres.approach_goal)
APPROACH_STEERINGS = 13
# Back-up manoeuvre (Manoeuvres.back_up): reverse travels as fractions of s_max, shortest
# first, and steering angles as fractions of max_steering, straight first
BACKUP_TRAVELS = (0.1, 0.2, 0.35, 0.5, 0.75, 1.0)
BACKUP_STEERINGS = (0.0, -0.5, 0.5, -1.0, 1.0)
# stops in a row without progress (StopCounter) after which a stop backs up instead, if it can,
# provided the last stop's observation still tightened the estimate (its x-y variance at most
# this fraction of the stop before): a robot that observes nothing (vision lost) stands still
# (Manoeuvres.unstick)
BACKUP_AFTER_STOPS = 4
BACKUP_TIGHTENING = 0.99


def heading_error(heading: float, tangent: float) -> float:
    """``heading - tangent`` wrapped to ``[-pi, pi)`` [rad]."""
    return wrap_angle(heading - tangent)


class Manoeuvres:
    """The manoeuvres of one planner: they plan through its evaluator and build plans with
    it, and the back-up manoeuvre asks its goal rule and search for the forward plan from a
    reverse step's end."""

    def __init__(self, planner: ViewpointPlanner) -> None:
        self.planner = planner
        self._backing = False  # inside back_up's forward test (no back-up from its ends)

    def approach_goal(self, x: FloatArray, cov: FloatArray) -> Plan | None:
        """Beyond the paper, the last approach to the goal *disc*: when no safe arc ends on
        the goal (or on the trajectory's continuation within half the tolerance past it), the
        safe constant-steering arc (:data:`APPROACH_STEERINGS` steering values over the whole
        range, travels on the candidate grid) whose end comes nearest the goal, if that is at
        least 1 cm nearer than the estimate is now; None otherwise. The goal asks for no
        heading, and the goal rule accepts the estimate anywhere within ``goal_tolerance``: a
        robot that arrives beside the goal, or passes it, a little outside the tolerance
        cannot end on the goal point itself (it lies inside the turning circle), but it can
        come nearer."""
        vp = self.planner
        dist0 = vp.goal_distance(x)
        best: tuple[float, Evaluation, int] | None = None
        s_all = vp.candidates
        for lam in np.linspace(-vp.lam_max, vp.lam_max, APPROACH_STEERINGS):
            ends = arc_points(
                np.asarray(x[:3])[None], np.array([lam]), np.array([1.0]), s_all, vp.d
            )
            gap = np.hypot(*(ends[0] - vp.goal).T)
            order = np.argsort(gap, kind='stable')
            order = order[gap[order] < dist0 - 0.01]
            if best is not None:
                order = order[gap[order] < best[0]]
            if not len(order):
                continue
            res = vp.evaluator.evaluate(x, cov, s_all[order], turn=float(lam))
            ok = np.flatnonzero(res.code == OK)
            if len(ok):
                best = (float(gap[order[ok[0]]]), res, int(ok[0]))
        if best is None:
            return None
        return vp._step(x, best[1], best[2], reason='approach to the goal disc')

    def fallback(
        self, x: FloatArray, cov: FloatArray, search: Callable[[FloatArray], Plan]
    ) -> Plan | None:
        """After a failed search: the re-join manoeuvre, but only when a perfect estimate
        would not help either (the same search with a zero covariance finds no step): then the
        failure is geometric (a pose from which no single arc rejoins the trajectory), and
        standing still to observe could never end it. Otherwise None: stop and observe."""
        vp = self.planner
        c = np.asarray(cov, dtype=float)
        # an estimate already at the floor an observation reaches cannot improve much: then
        # the failure counts as geometric without the test (else the robot would stand there)
        if max(c[0, 0], c[1, 1]) > FALLBACK_FLOOR_XY**2 or c[2, 2] > FALLBACK_FLOOR_THETA**2:
            ideal = np.zeros_like(c)
            # cheap first: a normal step that is safe for a perfect estimate (most stops)
            if (vp.evaluator.evaluate(x, ideal, vp.candidates).code == OK).any():
                return None
            if search(ideal).status == 'step':
                return None
        if vp.near_goal(x):
            closer = self.approach_goal(x, cov)
            if closer is not None:
                return closer
        return self.rejoin(x, cov) or self.back_up(x, cov)

    def unstick(self, x: FloatArray, cov: FloatArray, plan: Plan, stops: StopCounter) -> Plan:
        """The stop ``plan`` after :data:`BACKUP_AFTER_STOPS` or more stops in a row without
        progress (``stops``, :class:`~viewplan_ros.planning.viewpoint.StopCounter`: observing
        where the robot stands no longer shrinks the estimate by 10 %): the back-up manoeuvre
        (:meth:`back_up`) if one is safe, else ``plan`` itself. From elsewhere other landmarks
        are in view (gap_field, seed 0, run 39 stood in the gap, each stop's observation
        tightening the estimate by under 10 %, until the run was declared stuck). Only while
        the stops still tighten the estimate a little (by 1 %, :data:`BACKUP_TIGHTENING`): a
        robot that observes nothing at all (its detector dead) stands still rather than wander
        on motion-only uncertainty (measured over DDS, corridor_8m with the detector killed:
        without this condition it backed up and stopped in turns for 160 viewpoints)."""
        tightened = (
            stops.before is not None
            and stops.last is not None
            and stops.last <= BACKUP_TIGHTENING * stops.before
        )
        if not tightened:
            return plan
        back = self.back_up(np.asarray(x, dtype=float), np.asarray(cov, dtype=float))
        if back is None:
            return plan
        return dataclasses.replace(
            back,
            reason=f'{back.reason} after {stops.count} stops without progress; {plan.reason}',
        )

    def _path_clearance(self, start: FloatArray, pieces: list[Piece], radius: float) -> float:
        """Smallest distance [m] of the front wheel's path along a rear-axle Dubins path from
        the obstacle regions (0 if it touches one)."""
        vp = self.planner
        poses = sample(start, pieces, radius, 0.05)
        front = poses[:, :2] + vp.d * np.column_stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])])
        return vp.obstacles.distance(front)

    def rejoin(self, x: FloatArray, cov: FloatArray, goal_only: bool = False) -> Plan | None:
        """Beyond the paper, the re-join manoeuvre: the first piece of the shortest Dubins path
        (:mod:`viewplan_ros.core.dubins`, planned for the rear axle, which moves along the body
        heading) from the estimate onto the target trajectory with its tangent, a few metres
        ahead (:data:`REJOIN_AHEAD`), or onto the goal (with ``goal_only``, the goal alone),
        commanded as one constant-steering step of at most ``s_max`` that passes every check
        of a normal step (worst positions, swept region and end ellipse, recovery
        trajectories). Paths are tried by their length plus the trajectory left after them;
        None if no first piece is safe. A robot that lags or overshoots a curve, or passes the
        goal beside it, reaches poses from which no single arc rejoins the trajectory: the
        paper's planner then stops for ever."""
        vp = self.planner
        d = vp.d
        radius = REJOIN_RADIUS_FACTOR * d / math.tan(vp.lam_max)
        lam_r = math.atan(d / radius)
        th = float(x[2])
        start = np.array([x[0] - d * math.cos(th), x[1] - d * math.sin(th), th])
        length = vp.table.length
        u0 = vp.project(x)
        # (arc length, heading, the point when it is not the trajectory's at that arc length)
        targets: list[tuple[float, float, FloatArray | None]] = []
        if not goal_only:
            targets += [(u0 + a, float(vp.table.tangent_at(np.array([u0 + a]))[0]), None)
                        for a in REJOIN_AHEAD if u0 + a < length]  # fmt: skip
        h_goal = float(vp.table.tan[vp.table.n_goal - 1])
        targets += [
            (length, h_goal + 2.0 * math.pi * j / REJOIN_GOAL_HEADINGS, None)
            for j in range(REJOIN_GOAL_HEADINGS)
        ]
        if goal_only or vp.near_goal(x):
            # the goal asks for no heading and the goal rule accepts half the tolerance around
            # it: the goal and points on that circle, with the headings along the trajectory
            # and from the robot towards them
            r_g = 0.5 * vp.config.goal_tolerance
            for j in range(REJOIN_GOAL_HEADINGS):
                a = 2.0 * math.pi * j / REJOIN_GOAL_HEADINGS
                g = vp.goal + r_g * np.array([math.cos(a), math.sin(a)])
                h_to = math.atan2(g[1] - x[1], g[0] - x[0])
                targets += [(length, h_goal, g), (length, h_to, g)]
        paths = []
        for u, h, point in targets:
            q = point if point is not None else vp.trajectory.point(min(u, length))
            rear = np.array([q[0] - d * math.cos(h), q[1] - d * math.sin(h), h])
            pieces = shortest_path(start, rear, radius)
            if pieces:
                paths.append((sum(p[1] for p in pieces) + length - u, pieces))
        # a path into an obstacle region is never begun; one that comes within the safety
        # margin of one costs REJOIN_NEAR_PENALTY [m] more (it may lead where no step is safe)
        scored = []
        for cost, pieces in paths:
            clear = self._path_clearance(start, pieces, radius)
            if clear > 0.0:
                near = clear < vp.map.safety_margin
                scored.append((cost + (REJOIN_NEAR_PENALTY if near else 0.0), pieces))
        scored.sort(key=lambda p: p[0])
        tried: set[tuple[int, float]] = set()
        for _, pieces in scored:
            first = next(
                ((t, ln) for t, ln in pieces if ln / math.cos(t * lam_r) >= vp.config.s_min),
                None,
            )
            if first is None:
                continue
            lam = first[0] * lam_r
            s_top = min(first[1] / math.cos(lam), vp.s_max)
            key = (first[0], round(s_top, 2))
            if key in tried:
                continue
            tried.add(key)
            cand = vp.candidates[vp.candidates <= s_top + 1e-9]
            if not len(cand):
                continue
            res = vp.evaluator.evaluate(x, cov, cand, turn=lam)
            ok = np.flatnonzero(res.code == OK)
            if len(ok):
                return vp._step(x, res, int(ok[0]), reason='re-join manoeuvre')
        return None

    def back_up(self, x: FloatArray, cov: FloatArray) -> Plan | None:
        """Beyond the paper, the back-up manoeuvre: a reverse step (negative travel) for a robot
        that no forward plan moves. :meth:`fallback` calls it when no normal step, recovery
        turn, approach or re-join manoeuvre is safe and a perfect estimate would not change
        that; :meth:`~viewplan_ros.planning.viewpoint.ViewpointPlanner.plan` when stops in a
        row no longer shrink the estimate.

        Candidates: the travels :data:`BACKUP_TRAVELS` (fractions of ``s_max``), shortest
        first, each at the steering angles :data:`BACKUP_STEERINGS` (fractions of
        ``max_steering``), kept if the step passes the checks of a normal step (worst
        positions, swept region and end ellipse under Eq. 3 and the input box; the travel error
        of a reverse step is that of a forward one of the same length). No recovery trajectory
        is asked for: the robot backs away from where no forward recovery exists, and the check
        that it gets out is the forward plan from the end. The choice:

        * past the goal, the candidate that ends nearest the goal, if at least 1 cm nearer than
          the estimate is now (the goal asks for no heading);
        * else the first candidate from whose predicted end a perfect estimate has a normal
          step (an arc onto the trajectory) that ends past the robot's projection and heads
          within :data:`RECOVERY_MAX_HEADING_ERROR` of the trajectory (:meth:`clears`);
        * else, of the candidates whose end heads nearest the trajectory's direction (the
          longest of equals), the first from whose end a perfect estimate has any forward plan.

        None if no candidate qualifies; the plan is then a stop.

        Why: a front-steering robot turns only while it moves, so a pose facing an obstacle
        region nearer than its turning circle, or beside a goal it has passed, is left only
        backwards. Measured, seed 0, 1000 online runs per shipped scenario before this: 12 of
        5000 runs stood for ever, 11 with a sub-centimetre estimate and no forward plan, one
        (gap_field run 39) in the gap, each stop tightening its estimate by under 10 %; from
        each of the 12, a 0.2 m reverse gave a perfect estimate a forward plan. Two simpler
        choices looped on gap_field (to the cycle limit): the shortest reverse with any forward
        plan (back 0.1 m, a 6 cm recovery turn that leaves the body more crooked, back again;
        runs 164, 505, 693), and the reverse whose end has the farthest normal step (it turned
        the body by a radian; run 693). Past the goal, the heading rule took open_hall run 170
        to 151 viewpoints with 23 reverses; the nearest-to-the-goal rule, to 46.
        """
        vp = self.planner
        if self._backing:
            return None
        zero = np.zeros((4, 4))
        u0 = vp.project(x)
        passed = u0 >= vp.table.length - 1e-9
        safe: list[tuple[float, float, Evaluation]] = []
        self._backing = True
        try:
            for f_s in BACKUP_TRAVELS:
                s = np.array([-f_s * vp.s_max])
                for f_l in BACKUP_STEERINGS:
                    res = vp.evaluator.evaluate(x, cov, s, turn=f_l * vp.lam_max, recovery=False)
                    if int(res.code[0]) != OK:
                        continue
                    end = np.array(res.mean[0], dtype=float)
                    if passed:
                        safe.append((vp.goal_distance(end), -f_s, res))
                        continue
                    if self.clears(end, zero, u0):
                        return vp._step(x, res, 0, reason='back-up manoeuvre')
                    i = vp.table.nearest(end[:2])
                    err = heading_error(float(end[2]), float(vp.table.tan[i[0]]))
                    safe.append((abs(err), -f_s, res))
            if passed:
                # past the goal: the safe reverse that ends nearest it (the goal asks for no
                # heading), if at least 1 cm nearer than the estimate is now
                near = min(safe, key=lambda c: c[0], default=None)
                if near is not None and near[0] < vp.goal_distance(x) - 0.01:
                    return vp._step(x, near[2], 0, reason='back-up manoeuvre to the goal')
                return None
            # none clears: the safe reverse whose end heads nearest the trajectory's direction,
            # the longest of equals, from whose end a perfect estimate has a forward plan
            safe.sort(key=lambda c: (round(c[0], 3), c[1]))
            for _, _, res in safe:
                end = np.array(res.mean[0], dtype=float)
                if vp.with_goal(end, zero, vp._search).status != 'stop':
                    return vp._step(x, res, 0, reason='back-up manoeuvre')
        finally:
            self._backing = False
        return None

    def clears(self, x: FloatArray, cov: FloatArray, u0: float) -> bool:
        """From ``(x, cov)`` the farthest normal step (an arc onto the trajectory) is safe, ends
        past the arc length ``u0`` and heads within :data:`RECOVERY_MAX_HEADING_ERROR` of the
        trajectory's tangent there (see :meth:`back_up`)."""
        vp = self.planner
        ahead = vp.evaluator.evaluate(x, cov, vp.candidates)
        ok = np.flatnonzero(ahead.code == OK)
        if not len(ok):
            return False
        reach = ahead.reach
        i = int(ok[0])
        if float(reach.u[i]) <= u0:
            return False
        tan = float(vp.table.tangent_at(reach.u[i : i + 1])[0])
        heading = float(ahead.mean[i][2])
        return abs(heading_error(heading, tan)) <= RECOVERY_MAX_HEADING_ERROR

    def recovery_turns(self, x: FloatArray) -> tuple[float, ...]:
        """Steering angles of the recovery turn: full and half steering towards the trajectory
        (by the side the estimate lies on, else against the heading error)."""
        vp = self.planner
        i = vp.table.nearest(x[:2])
        lat = float(vp.table.lateral(np.asarray(x[:2])[None], i)[0])
        err = float(x[2] - vp.table.tan[i[0]])
        toward = -math.copysign(vp.lam_max, lat if abs(lat) > 1e-6 else err)
        return (toward, 0.5 * toward)

    def turn_score(self, x: FloatArray, reach: Reach, i: int) -> float | None:
        """Progress of a recovery turn: arc length gained minus the end's distance from the
        trajectory; None if it gains nothing, does not end nearer the trajectory, or ends past
        the goal outside half the goal tolerance, or (beyond the first version) ends heading
        more than :data:`RECOVERY_MAX_HEADING_ERROR` off the trajectory's tangent there: a
        full-steering metre turns the body by 60 degrees, and a robot that crosses the
        trajectory at such an angle is where no single arc rejoins it (lab_13m, seed 0,
        run 121: 81 degrees off at the corridor's mouth, stuck). The re-join manoeuvre, which
        plans the heading too, is tried instead."""
        vp = self.planner
        i0 = vp.table.nearest(x[:2])
        u0 = float(vp.table.u[i0[0]])
        lat0 = abs(float(vp.table.lateral(np.asarray(x[:2])[None], i0)[0]))
        j = vp.table.nearest(reach.point[i][None])
        lat = abs(float(vp.table.lateral(reach.point[i][None], j)[0]))
        gain = float(reach.u[i]) - u0
        if gain <= 0.0 or lat >= lat0:
            return None
        past = float(reach.u[i]) > vp.table.length
        if past and float(np.hypot(*(reach.point[i] - vp.goal))) > 0.5 * vp.config.goal_tolerance:
            return None  # never turn past the goal, except into its tolerance
        s_i, lam_i = float(reach.s[i]), float(reach.steering[i])
        heading = float(x[2]) + s_i * math.sin(lam_i) / vp.d  # Eq. (1)
        if abs(heading_error(heading, float(vp.table.tan[j[0]]))) > RECOVERY_MAX_HEADING_ERROR:
            return None
        return gain - lat

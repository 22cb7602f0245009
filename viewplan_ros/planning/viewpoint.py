"""On-line viewpoint and motion planning (section 3.2) with landmark planning (section 3.3).

Every cycle, from the current estimate ``X^_t, Sigma_t`` (e4 of Fig. 9),
:meth:`ViewpointPlanner.plan` chooses the farthest *safe* viewpoint on the target trajectory and
the input ``U = [s, lambda, psi]`` that reaches it (3.2.2):

1. Candidate travels ``s_k = s_max, s_max - s_step, ...`` down to ``s_min`` (the paper's
   "decrease s_t by a certain value"). For each, the *viewpoint* is the point of the target
   trajectory reached from ``X^_t`` by one constant-steering arc of length ``s_k``: among the
   trajectory points ahead of the robot's projection whose single arc needs ``|lambda| <=
   max_steering``, the one farthest along the trajectory with arc length ``<= s_k`` (the arc
   length grows with the distance along the trajectory, so this is where it equals ``s_k``, or
   the goal when the goal is nearer). The trajectory is tabulated every ``table_step`` [m] and
   the crossing is interpolated linearly; ``(s, lambda)`` are then recomputed exactly for that
   point with the closed form of :func:`viewplan_ros.core.motion.steering_for_chord`.
2. ``Sigma_{t+1}`` is predicted with Eq. (3) through that input *without* the pending
   observation (e2 of Fig. 9). The two *worst positions* (3.2.1) are the extreme points of its
   spread along the trajectory normal at the viewpoint (the paper's 3-sigma ellipse; here the
   prior's k-sigma ellipse plus the exact image of the truncated input box, see *k* below).
   Reject if either lies in an obstacle region.
3. Beyond the paper, the *swept* region is checked too: the mean arc and, on each side, the
   polyline through the worst positions at ``0, 1/3, 2/3, 1`` of the step (each predicted with
   Eq. 3 for that fraction of the travel) must not touch an obstacle region, and no region may
   lie wholly inside the band between the two polylines or inside the end ring (an obstacle
   there touches none of the lines: open_hall ideal run 325, seed 0, collided with a 1.1 m table
   that lay wholly inside the end ring of its last step).
4. The *recovery trajectory* (3.2.2 step 3) from each worst position ``P``: the robot is put at
   ``P`` with the *outmost 3-sigma heading* and must get back to the target trajectory by one
   constant-steering arc of length ``s_max`` within the steering limit, without touching an
   obstacle region. The outmost heading is ``theta^_{t+1} + 3 sigma_theta`` when ``P`` lies left
   of the trajectory and ``theta^_{t+1} - 3 sigma_theta`` when it lies right, ``sigma_theta^2 =
   Sigma_{t+1}[theta, theta]``: the heading of the 3-sigma range that points most *away* from
   the trajectory. Pairing the extreme position with the extreme heading is a corner of the
   bounding box of the 3-sigma ellipsoid, so it is at least as hard as any single state inside
   the ellipsoid. The recovery trajectory is ``s_max`` long: the *shortest* single arc within
   the steering limit that gets back onto the trajectory (or its straight continuation past the
   goal), followed by the target trajectory itself for the rest of ``s_max`` (the trajectory
   planner keeps that part clear, so only the arc is checked); if no such arc of at most
   ``s_max`` exists, ``s_max`` of full steering towards the trajectory. Reject if it touches an
   obstacle region. (An arc that rejoins the trajectory only after exactly ``s_max``, the
   literal reading, runs along the wall for a metre and makes every gap with a few centimetres
   to spare impassable, however well localised the robot is.)
5. The first candidate that passes is the step. If none does down to ``s_min`` the plan is a
   *stop* (``s = 0``) with the reason; it never returns an unsafe step. A stop costs one cycle:
   the robot observes again where it stands, which shrinks ``Sigma``, and re-plans.

Beyond the paper (each measured on the shipped scenarios, seed 0; docs/planning.md):

* *End ellipse.* The whole k-sigma ellipse at the viewpoint (16 points of its boundary) must
  clear the obstacle regions, not only its two worst positions across the trajectory: a short
  step's travel error is large (Eq. 4: ``sigma_s`` grows with ``sqrt(s)``), and a step that
  overshoots *along* its travel past a gap's post collided (gap_field, run 39, the truth at
  Mahalanobis 3.97 inside the 4-sigma ellipse, but off its two worst positions).
* *Landing.* A step whose viewpoint lies within ``goal_tolerance`` of the goal needs a 3-sigma
  error across the trajectory of at most ``goal_landing``; otherwise the robot lands short of
  the goal, observes, and takes a shorter last step. A robot that lands beside the goal has it
  inside its turning circle, and no arc ends on it (most of the stuck runs on open_hall).
* *When no step is safe.* If the same search with a perfect estimate (zero covariance) finds a
  step, the plan is a stop, as in the paper (an observation will help). Otherwise the failure is
  geometric (or the estimate is already at the floor an observation reaches, 5 mm): near the goal,
  the safe arc whose end comes nearest the goal (:meth:`Manoeuvres.approach_goal`); else the
  *re-join manoeuvre* (:meth:`Manoeuvres.rejoin`), the first piece of the shortest rear-axle Dubins
  path onto the trajectory a few metres ahead, or onto the goal, as one constant-steering step that
  passes every check above. A robot that lags or overshoots a curve reaches poses from which no
  single arc rejoins the trajectory; the paper's planner then stops for ever. If that fails too,
  the *back-up manoeuvre* (:meth:`Manoeuvres.back_up`): a reverse step (negative travel) after
  which a forward plan exists; a front-steering robot turns only while it moves, and a pose facing
  an obstacle region nearer than its turning circle is left only backwards.

The goal is the last viewpoint: the step that reaches it ends exactly on it; the plan reports
``status == 'goal'`` once the estimate lies within ``goal_tolerance`` of the goal.

k. The paper's worst positions are those of the 3-sigma ellipse of Eq. (3). Here the two sources of
that spread are bounded apart, each by what it is. The *prior* (the estimate's error, ``F_X Sigma
F_X^T``) is Gaussian and unbounded: its ``k_sigma``-sigma ellipse (k = 4). The *input* error of
this step is not: the simulator and base_sim draw each input error from a Gaussian truncated at the
scenario's ``noise.truncate_sigma`` (docs/interfaces.md), so the executed input lies in a box, and
the box's image is computed with Eq. (1) itself at its corners and edge midpoints
(:func:`~viewplan_ros.core.motion_batch.predict_parts`), not linearised: at a corner the travel and
steering errors multiply (a 0.1 m step with both at 3 sigma ends 18 mm farther across than Eq. 3
predicts). A worst position is the Minkowski sum's extreme across the trajectory
(:func:`~viewplan_ros.planning.bounds.support_across`); the end ring is its support points in 16
directions; the outmost heading adds the box's largest heading change to the prior's k-sigma.
Measured (seed 0, online): with one k = 4 ellipse of the whole Eq. (3) covariance, 5 collisions in
5000 runs (doorway_turn runs 301 and 392, gap_field 746, lab_13m 392 and 739), each with the truth
4.2-4.7 sigma from the planned mean (a heavy-tailed prior after a steering error near 3 sigma, or a
box corner made worse by the nonlinearity), and an empirical tail of the planned end position like
a Gaussian one (2 of 5782 lab_13m steps beyond 4 sigma); a single larger k does not fit the paper's
corridor (k = 5 forbids the s_max step of a perfectly localised robot there). Without truncation
(``truncate_sigma: null``) the plain k-sigma ellipse of Eq. (3) is used.

Search. :meth:`ViewpointPlanner.plan` evaluates the same predicate on the same grid as the
paper's loop taken literally (one candidate at a time with the scalar functions and shapely
geometry objects: the test oracle, test/unit/planning/planner_oracle.py) and returns its first
passing candidate, so the answers are identical by construction (tests compare them): it
evaluates all candidates at once (:data:`~viewplan_ros.planning.search.SEARCH_CHUNKS`), every
step vectorised (arc solution, Eq. 3, worst positions, shapely STRtree queries), the
swept-region and recovery checks in batches of survivors, in order, stopping at the first batch
that holds a safe candidate.
Bisection would be faster still, but safety is not monotone in ``s`` near curves and corners,
Modules. :class:`ViewpointPlanner` is the facade: it builds the parts of one scenario and
trajectory, keeps the state of a run (the stops in a row) and answers ``plan``; the parts are
:mod:`viewplan_ros.planning.reach` (the table and the single arcs of steps 1 and 4),
:mod:`viewplan_ros.planning.bounds` (worst positions and end rings),
:mod:`viewplan_ros.planning.collision` (the obstacle regions as a collision index),
:mod:`viewplan_ros.planning.search` (the candidate travels, the predicate on many candidates,
the search and the goal rule around it), :mod:`viewplan_ros.planning.manoeuvres` (what happens
when no normal step is safe, or the stops make no progress) and
:mod:`viewplan_ros.planning.plans` (:class:`Plan` and how a step or a stop becomes one), over
the batched motion model :mod:`viewplan_ros.core.motion_batch`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# the `name as name` imports are re-exported: callers (viewplan_ros.evaluation.monte_carlo,
# viewplan_ros.planning.command_policy, the tests, docs) import them here
from viewplan_ros.core.motion import ellipse_axes
from viewplan_ros.core.motion import worst_positions as worst_positions
from viewplan_ros.core.motion_batch import arc_points as arc_points
from viewplan_ros.core.motion_batch import predict_many as predict_many
from viewplan_ros.core.motion_batch import predict_parts as predict_parts
from viewplan_ros.core.regions import PlanningMap
from viewplan_ros.core.scenario import Scenario
from viewplan_ros.core.types import FloatArray
from viewplan_ros.planning.collision import ObstacleIndex as ObstacleIndex
from viewplan_ros.planning.config import PlannerConfig as PlannerConfig
from viewplan_ros.planning.landmarks import LandmarkChoice as LandmarkChoice
from viewplan_ros.planning.landmarks import LandmarkPlanner
from viewplan_ros.planning.manoeuvres import BACKUP_AFTER_STOPS as BACKUP_AFTER_STOPS
from viewplan_ros.planning.manoeuvres import BACKUP_TIGHTENING as BACKUP_TIGHTENING
from viewplan_ros.planning.manoeuvres import Manoeuvres
from viewplan_ros.planning.plans import Plan as Plan
from viewplan_ros.planning.plans import look_elsewhere, step_plan, stop_plan
from viewplan_ros.planning.reach import SingleArcs, Table
from viewplan_ros.planning.search import GOAL_IMPRECISE as GOAL_IMPRECISE
from viewplan_ros.planning.search import OK as OK
from viewplan_ros.planning.search import RECOVERY_COLLIDES as RECOVERY_COLLIDES
from viewplan_ros.planning.search import SWEPT_COLLIDES as SWEPT_COLLIDES
from viewplan_ros.planning.search import UNKNOWN as UNKNOWN
from viewplan_ros.planning.search import UNREACHABLE as UNREACHABLE
from viewplan_ros.planning.search import WORST_IN_REGION as WORST_IN_REGION
from viewplan_ros.planning.search import Evaluation, Evaluator, candidate_travels, search
from viewplan_ros.planning.search import with_goal as _with_goal
from viewplan_ros.planning.trajectory import TargetTrajectory

# a stop whose estimate's position variance is at most this fraction of the previous stop's
# made progress (StopCounter)
STOP_PROGRESS = 0.9


@dataclass
class StopCounter:
    """Stops in a row *without progress*, the test of a robot that is stuck.

    A stop observes where the robot stands; when that shrinks the estimate, the next stop is
    not the same situation again. A stop counts as progress when the position variance (trace
    of the x-y covariance) it plans from is at most ``progress`` times that of the previous
    stop in the row, and then the count starts again at 1; a step ends the row. Measured
    (open_hall, seed 0, runs 11 and 170): both stood beside the goal after 8 stops in a row,
    each observation still tightening the estimate; counted this way they went on and reached
    the goal in 35 and 95 viewpoints. The evaluation and the
    planner node count alike; ``max_cycles`` (evaluation) and the node's own stop limit bound a
    robot whose estimate creeps."""

    progress: float = STOP_PROGRESS
    count: int = 0
    last: float | None = None  # position variance of the last stop in the row
    before: float | None = None  # and of the stop before it (None: the row is one stop long)

    def update(self, status: str, cov: FloatArray) -> int:
        """Record one plan's ``status`` and the covariance it planned from; the count."""
        self.before = None
        if status != 'stop':
            self.count, self.last = 0, None
            return 0
        self.before = self.last
        var = float(np.trace(np.asarray(cov, dtype=float)[:2, :2]))
        if self.last is not None and var <= self.progress * self.last:
            self.count = 1
        else:
            self.count += 1
        self.last = var
        return self.count


class ViewpointPlanner:
    """Sections 3.2 and 3.3 for one scenario and target trajectory (no ROS)."""

    def __init__(
        self,
        scenario: Scenario,
        trajectory: TargetTrajectory,
        config: PlannerConfig | None = None,
        planning_map: PlanningMap | None = None,
    ) -> None:
        self.scenario = scenario
        self.trajectory = trajectory
        self.config = cfg = config or PlannerConfig()
        self.map = planning_map or PlanningMap.from_scenario(scenario)
        self.noise = scenario.motion_noise
        self.d = float(scenario.robot.wheelbase)
        self.s_max = float(scenario.robot.s_max)
        self.lam_max = float(scenario.robot.max_steering)
        self.goal = np.array(scenario.goal, dtype=float)
        self.landmarks = LandmarkPlanner(scenario, k_sigma=cfg.visibility_k_sigma)
        # landmarks looked at by the stops in a row so far (see plan); empty after a step
        self._tried: set[int] = set()
        self._stops = StopCounter()  # stops in a row without progress (see plan)
        self.table = Table(trajectory, cfg.table_step, 2.0 * self.s_max)
        self.candidates = candidate_travels(self.s_max, cfg.s_min, cfg.s_step)
        self.arcs = SingleArcs(self.table, self.d, self.lam_max, self.s_max)
        self.obstacles = ObstacleIndex(self.map)
        # the simulator's (and base_sim's) bound on each input error, in sigmas (module
        # docstring, k)
        trunc = scenario.noise.truncate_sigma
        self.evaluator = Evaluator(
            cfg,
            self.table,
            self.arcs,
            self.obstacles,
            self.d,
            self.noise,
            None if trunc is None else float(trunc),
        )
        self.manoeuvres = Manoeuvres(self)

    def plan(self, x: FloatArray, cov: FloatArray) -> Plan:
        """The farthest safe step from the estimate ``(x, cov)`` and the landmarks to observe.

        Beyond the paper: a stop that follows a stop looks at other landmarks. The planner only
        stops again when the observation at the first stop did not make a step safe, most often
        because it saw nothing (the landmark chosen from the estimate is out of the real image, or
        its edge does not show against the background); looking at the same landmarks again sees
        the same nothing, cycle after cycle (measured: lab_13m over DDS, seeds 3, 5 and 6 stopped
        five times on one view and gave up). So the landmarks of the stops in a row are avoided
        (:func:`~viewplan_ros.planning.plans.look_elsewhere`) until a step is taken; when every
        nearby landmark has been tried, the choice starts afresh. And after
        :data:`~viewplan_ros.planning.manoeuvres.BACKUP_AFTER_STOPS` stops in a row without
        progress (:class:`StopCounter`), the stop becomes the back-up manoeuvre if one is safe
        (:meth:`Manoeuvres.unstick`). Stateful: :meth:`reset` before a new run.
        """
        plan = self.with_goal(x, cov, self._search)
        if self._stops.update(plan.status, cov) >= BACKUP_AFTER_STOPS:
            plan = self.manoeuvres.unstick(x, cov, plan, self._stops)
            if plan.status == 'step':
                self._stops.update('step', cov)  # backed up: the row ends
        if plan.status != 'stop':
            self._tried.clear()
            return plan
        if self._tried:
            other = look_elsewhere(self, plan, x, cov, frozenset(self._tried))
            if other is None:
                self._tried.clear()  # every landmark in view tried: start afresh
            else:
                plan = other
        self._tried.update(plan.landmarks)
        return plan

    def reset(self) -> None:
        """Forget the stops of a previous run (see :meth:`plan`)."""
        self._tried.clear()
        self._stops = StopCounter()

    def with_goal(
        self, x: FloatArray, cov: FloatArray, search: Callable[[FloatArray, FloatArray], Plan]
    ) -> Plan:
        """The goal rule around a search (:func:`viewplan_ros.planning.search.with_goal`)."""
        return _with_goal(self, x, cov, search)

    def goal_distance(self, x: FloatArray) -> float:
        """Distance of the estimate from the goal [m]."""
        return float(np.hypot(*(np.asarray(x[:2]) - self.goal)))

    def goal_worst(self, x: FloatArray, cov: FloatArray) -> float:
        """The worst position's distance from the goal [m]: the estimate's distance plus
        ``goal_sigma`` times the largest standard deviation of the position."""
        major, _, _ = ellipse_axes(np.asarray(cov, dtype=float)[:2, :2], self.config.goal_sigma)
        return self.goal_distance(x) + major

    def at_goal(self, x: FloatArray) -> bool:
        """The estimate is within ``goal_tolerance`` of the goal."""
        return self.goal_distance(x) <= self.config.goal_tolerance

    def near_goal(self, x: FloatArray) -> bool:
        """The goal disc is within one step: the final approach may end anywhere on the
        trajectory's continuation inside the goal tolerance when the goal itself is not safely
        reachable (a single arc cannot always end exactly on the goal from an offset pose)."""
        gap = float(np.hypot(*(np.asarray(x[:2]) - self.goal)))
        return gap <= self.s_max + self.config.goal_tolerance

    def reach(self, x: FloatArray, s: float) -> tuple[float, float, float] | None:
        """For the baselines (no safety check): :meth:`SingleArcs.reach_one`."""
        return self.arcs.reach_one(x, s)

    def project(self, p: FloatArray) -> float:
        """Arc length of the table point nearest to ``p`` [m]."""
        return self.table.project(p)

    def _search(self, x: FloatArray, cov: FloatArray) -> Plan:
        """The search without the goal rule (:func:`viewplan_ros.planning.search.search`)."""
        return search(self, x, cov)

    def _step(
        self,
        x: FloatArray,
        res: Evaluation,
        i: int,
        recovery: bool = False,
        reason: str | None = None,
    ) -> Plan:
        """:func:`viewplan_ros.planning.plans.step_plan`."""
        return step_plan(self, x, res, i, recovery, reason)

    def _stop(self, x: FloatArray, cov: FloatArray, status: str, reason: str) -> Plan:
        """:func:`viewplan_ros.planning.plans.stop_plan`."""
        return stop_plan(self, x, cov, status, reason)

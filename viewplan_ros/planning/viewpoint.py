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
   Eq. 3 for that fraction of the travel) must not touch an obstacle region.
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
  step, the plan is a stop, as in the paper (an observation will help). Otherwise the failure
  is geometric (or the estimate is already at the floor an observation reaches, 5 mm): near
  the goal, the safe arc whose end comes nearest the goal (:meth:`_approach_goal`); else the
  *re-join manoeuvre* (:meth:`_rejoin`), the first piece of the shortest rear-axle Dubins path
  onto the trajectory a few metres ahead, or onto the goal, as one constant-steering step that
  passes every check above. A robot that lags or overshoots a curve reaches poses from which no
  single arc rejoins the trajectory; the paper's planner then stops for ever. If that fails
  too, the *back-up manoeuvre* (:meth:`_back_up`): a reverse step (negative travel) after which
  a forward plan exists; a front-steering robot turns only while it moves, and a pose facing an
  obstacle region nearer than its turning circle is left only backwards.

The goal is the last viewpoint: the step that reaches it ends exactly on it; the plan reports
``status == 'goal'`` once the estimate lies within ``goal_tolerance`` of the goal.

k. The paper's worst positions are those of the 3-sigma ellipse of Eq. (3). Here the two
sources of that spread are bounded apart, each by what it is. The *prior* (the estimate's error,
``F_X Sigma F_X^T``) is Gaussian and unbounded: its ``k_sigma``-sigma ellipse (k = 4). The
*input* error of this step is not: the simulator and base_sim draw each input error from a
Gaussian truncated at the scenario's ``noise.truncate_sigma`` (docs/interfaces.md), so the
executed input lies in a box, and the box's image is computed with Eq. (1) itself at its
corners and edge midpoints (:func:`predict_parts`), not linearised: at a corner the travel and
steering errors multiply (a 0.1 m step with both at 3 sigma ends 18 mm farther across than
Eq. 3 predicts). A worst position
is the Minkowski sum's extreme across the trajectory (:func:`_support_across`); the end ring is its
support points in 16 directions; the outmost heading adds the box's largest heading change to
the prior's k-sigma. Measured (seed 0, online): with one k = 4 ellipse of the whole Eq. (3)
covariance, 5 collisions in 5000 runs (doorway_turn runs 301 and 392, gap_field 746, lab_13m
392 and 739), each with the truth 4.2-4.7 sigma from the planned mean (a heavy-tailed prior after
a steering error near 3 sigma, or a box corner made worse by the nonlinearity), and an empirical
tail of the planned end position like a Gaussian one (2 of 5782 lab_13m steps beyond 4 sigma); a
single larger k does not fit the paper's corridor (k = 5 forbids the s_max step of a perfectly
localised robot there). Without truncation (``truncate_sigma: null``) the plain k-sigma ellipse
of Eq. (3) is used.

Search. :meth:`ViewpointPlanner.plan` evaluates the same predicate on the same grid as the
paper's loop taken literally (one candidate at a time with the scalar functions and shapely
geometry objects: the test oracle, test/unit/planning/planner_oracle.py) and returns its first
passing candidate, so the answers are identical by construction (tests compare them): it
evaluates all candidates at once (:data:`SEARCH_CHUNKS`), every step vectorised (arc solution,
Eq. 3, worst positions, shapely STRtree queries), the swept-region and recovery checks in
batches of survivors, in order, stopping at the first batch that holds a safe candidate.
Bisection would be faster still, but safety is not monotone in ``s`` near curves and corners,
and a bisection could return a different answer.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
import shapely
from numpy.typing import NDArray
from scipy.spatial import cKDTree
from shapely.geometry import LineString

from viewplan_ros.core.dubins import sample, shortest_path
from viewplan_ros.core.motion import ellipse_axes, worst_positions
from viewplan_ros.core.motion_batch import (
    CheckPrediction,
    CovarianceAt,
    arc_points,
    predict_checks,
    sinc_many,
)

# re-exported: callers (viewplan_ros.evaluation.monte_carlo, the tests) import them from here
from viewplan_ros.core.motion_batch import predict_many as predict_many
from viewplan_ros.core.motion_batch import predict_parts as predict_parts
from viewplan_ros.core.regions import PlanningMap
from viewplan_ros.core.scenario import Scenario
from viewplan_ros.planning.landmarks import LandmarkChoice, LandmarkPlanner
from viewplan_ros.planning.trajectory import TargetTrajectory

FloatArray = NDArray[np.float64]

# Failure codes of one candidate step, in the order the checks run.
OK = 0
UNREACHABLE = 1  # no trajectory point reachable by one arc within the steering limit
WORST_IN_REGION = 2  # a worst position lies in an obstacle region (3.2.2 step 2)
SWEPT_COLLIDES = 3  # the swept region of the step touches an obstacle region
RECOVERY_COLLIDES = 5  # a recovery trajectory touches an obstacle region (3.2.2 step 3)
GOAL_IMPRECISE = 6  # a step onto the goal whose predicted error exceeds goal_landing
UNKNOWN = -1  # not evaluated (a larger candidate already passed)

# Re-join manoeuvre (see ViewpointPlanner._rejoin): Dubins paths of the rear axle with this
# multiple of the smallest rear radius d / tan(lambda_max) (the rest of the steering range is
# left for the corrections of later cycles), to trajectory points this far [m] ahead of the
# robot's projection, or to the goal with the final tangent or one of REJOIN_GOAL_HEADINGS
# evenly spaced headings (the goal asks for no heading).
REJOIN_RADIUS_FACTOR = 1.25
REJOIN_AHEAD = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0)
REJOIN_GOAL_HEADINGS = 8
REJOIN_NEAR_PENALTY = 3.0
# position [m] and heading [rad] standard deviations below which a stop's observation is
# not expected to help (ViewpointPlanner._fallback)
FALLBACK_FLOOR_XY = 0.005
FALLBACK_FLOOR_THETA = 0.005
# largest heading error [rad] at the end of a recovery turn (ViewpointPlanner._turn_score)
RECOVERY_MAX_HEADING_ERROR = math.radians(45.0)
# steering values of the last approach to the goal disc (ViewpointPlanner._approach_goal)
APPROACH_STEERINGS = 13
# Back-up manoeuvre (ViewpointPlanner._back_up): reverse travels as fractions of s_max, shortest
# first, and steering angles as fractions of max_steering, straight first
BACKUP_TRAVELS = (0.1, 0.2, 0.35, 0.5, 0.75, 1.0)
BACKUP_STEERINGS = (0.0, -0.5, 0.5, -1.0, 1.0)
# stops in a row without progress (StopCounter) after which a stop backs up instead, if it can,
# provided the last stop's observation still tightened the estimate (its x-y variance at most
# this fraction of the stop before): a robot that observes nothing (vision lost) stands still
BACKUP_AFTER_STOPS = 4
BACKUP_TIGHTENING = 0.99

# largest number of obstacle-region components queried as one prepared union (more: STRtree)
PREPARED_UNION_MAX = 64

# survivors of the cheap checks whose swept region and recovery are checked together: the first
# batch and the factor of each next one (2, 6, 18, ...). Most cycles pass with the first
# survivor, and a batch's cost grows with its size; where many survivors fail, few batches
# still cover them. Measured against a constant 6 (the same plans; each timed next to the
# other, in alternating order): planning cycle on the corridor_8m benchmark states 0.93 of the
# time; closed-loop runs (16 seeds a map) corridor_8m 0.92, doorway_turn 0.99, gap_field 0.83,
# lab_13m 0.99, open_hall 0.81.
SURVIVOR_BATCHES = (2, 3)
# chunks of the candidate travels that ViewpointPlanner._search evaluates in turn (None: the
# rest). All at once is fastest: the fixed cost of an evaluation outweighs the candidates a
# chunk saves (measured, runs per CPU second, interleaved: corridor_8m 8.0 with (1, None) and
# 9.0 with (None,); open_hall 3.1 and 3.2; (1, 8, 24, None) 18 % slower than (1, None)), and
# the survivors' checks stop at the first batch holding a safe candidate anyway.
SEARCH_CHUNKS: tuple[int | None, ...] = (None,)

FAILURE_TEXT = {
    UNREACHABLE: 'no point of the target trajectory is reachable within the steering limit',
    WORST_IN_REGION: 'a worst position lies in an obstacle region',
    SWEPT_COLLIDES: 'the swept 3-sigma region of the step touches an obstacle region',
    RECOVERY_COLLIDES: 'a recovery trajectory touches an obstacle region',
    GOAL_IMPRECISE: 'the step would land near the goal with a lateral error above goal_landing',
}

# Recovery arcs scan every RS-th table point (4 cm with the default table) and interpolate: the
# recovery end point moves by under 0.2 mm on a 1 m radius arc, and the scan costs a quarter.
RS = 4


def _heading_error(heading: float, tangent: float) -> float:
    """``heading - tangent`` wrapped to ``[-pi, pi)`` [rad]."""
    return (heading - tangent + math.pi) % (2.0 * math.pi) - math.pi


def _pan_increment(choice: LandmarkChoice, phi: float) -> float:
    """The pan command that turns the head from ``phi`` to ``choice``'s direction (none
    without landmarks: the head keeps its direction)."""
    return 0.0 if choice.pan is None else choice.pan - phi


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


@dataclass(frozen=True)
class Plan:
    """One planning cycle's answer.

    ``status`` is ``'step'`` (move), ``'goal'`` (the estimate is at the goal: stop) or ``'stop'``
    (no safe step: stop and observe again; ``reason`` says why). ``s`` [m], ``steering`` [rad]
    and ``pan_increment`` [rad] are the command ``U = [s, lambda, psi]``; ``viewpoint`` (4,) and
    ``predicted_cov`` (4x4) the predicted state and its Eq. (3) covariance at the next viewpoint
    without its observation (e2); ``worst_positions`` (2, 2) the left and right worst positions
    there; ``landmarks`` the ids to observe from it; ``u`` the viewpoint's arc length on the
    target trajectory.
    """

    status: str
    s: float
    steering: float
    pan_increment: float
    viewpoint: FloatArray
    predicted_cov: FloatArray
    worst_positions: FloatArray
    landmarks: tuple[int, ...]
    reason: str
    u: float
    landmark_choice: LandmarkChoice | None = field(default=None, repr=False)

    @property
    def command(self) -> FloatArray:
        """``U = [s, lambda, psi]``."""
        return np.array([self.s, self.steering, self.pan_increment])


def _support_across(
    prior_xy: FloatArray, box_xy: FloatArray | None, nrm: FloatArray, k: float
) -> tuple[FloatArray, FloatArray]:
    """Offsets (n, 2) of the worst positions along the unit directions ``nrm`` (n, 2) and along
    ``-nrm`` (3.2.1; module docstring, k): the point of the prior's k-sigma ellipse
    (``prior_xy`` (n, 2, 2)) farthest along ``n``, ``k P n / sqrt(n^T P n)``, plus the input
    box's reach along ``n`` (``box_xy`` (n, m, 2), :func:`predict_parts`; ``None``: no box) put
    along ``n`` itself: the same reach, without the box corner's shift along the trajectory
    (the travel error's whole 3 sigma, 0.3 m for a 1 m step, for a heading a degree off the
    tangent). Both sides at once: the prior's offset is odd in ``n``, and the box's reach along
    ``-n`` is minus its smallest projection on ``n``. Written out elementwise (2-vectors; the
    test oracle's ``box_support`` is the einsum form)."""
    n0, n1 = nrm[:, 0:1], nrm[:, 1:2]
    sn = prior_xy[:, :, 0] * n0 + prior_xy[:, :, 1] * n1  # P n
    spread = np.sqrt(np.maximum(n0[:, 0] * sn[:, 0] + n1[:, 0] * sn[:, 1], 0.0))
    pos = spread > 0.0
    off = np.where(pos[:, None], k * sn / np.where(pos, spread, 1.0)[:, None], 0.0)
    if box_xy is None:
        return off, -off
    proj = n0 * box_xy[:, :, 0] + n1 * box_xy[:, :, 1]  # (n, m)
    return off + proj.max(axis=1)[:, None] * nrm, proj.min(axis=1)[:, None] * nrm - off


def _lateral_3sigma(cov_xy: FloatArray, direction: FloatArray) -> FloatArray:
    """3-sigma position errors [m] across the directions ``direction`` (n,) of the (n, 2, 2)
    covariances (along the normal of the trajectory)."""
    nx, ny = -np.sin(direction), np.cos(direction)
    var = cov_xy[:, 0, 0] * nx * nx + 2.0 * cov_xy[:, 0, 1] * nx * ny + cov_xy[:, 1, 1] * ny * ny
    return 3.0 * np.sqrt(np.clip(var, 0.0, None))


# points of the k-sigma ellipse ring of a step's end (16 and the closing point)
_RING = np.linspace(0.0, 2.0 * np.pi, 17)


def ellipse_rings(mean_xy: FloatArray, cov_xy: FloatArray, k: float) -> FloatArray:
    """Closed polylines (n, 17, 2) on the k-sigma ellipses of the (n, 2, 2) ``cov_xy`` around
    ``mean_xy`` (n, 2): ``mean + k L [cos t, sin t]`` with ``L`` the Cholesky factor."""
    a = cov_xy[:, 0, 0]
    b = cov_xy[:, 0, 1]
    c = cov_xy[:, 1, 1]
    l11 = np.sqrt(np.clip(a, 0.0, None))
    l21 = np.where(l11 > 0.0, b / np.where(l11 > 0.0, l11, 1.0), 0.0)
    l22 = np.sqrt(np.clip(c - l21 * l21, 0.0, None))
    cu, su = np.cos(_RING)[None, :], np.sin(_RING)[None, :]
    ox = k * l11[:, None] * cu
    oy = k * (l21[:, None] * cu + l22[:, None] * su)
    return np.stack([mean_xy[:, 0:1] + ox, mean_xy[:, 1:2] + oy], axis=-1)


# _Table.nearest computes all distances (instead of querying the tree) for up to this many
# query-table point pairs
NEAREST_BRUTE = 8192

# --- the trajectory as a table ----------------------------------------------------------------


class _Table:
    """The target trajectory sampled every ``step`` [m]: arc lengths, points, tangents.

    The table runs ``extension`` [m] past the goal along the final tangent: a recovery
    trajectory from a worst position near the goal returns to that straight continuation (the
    robot must be able to stop there safely, so obstacles beyond the goal still count). Steps
    never go past the goal (index ``n_goal``).
    """

    def __init__(self, trajectory: TargetTrajectory, step: float, extension: float) -> None:
        n = max(2, math.ceil(trajectory.length / step) + 1)
        u = np.linspace(0.0, trajectory.length, n)
        du = float(u[1] - u[0])
        pts = np.array([trajectory.point(v) for v in u], dtype=float)
        tan = np.array([trajectory.tangent(v) for v in u], dtype=float)
        m = max(1, math.ceil(extension / du))
        ext = du * np.arange(1, m + 1)
        h = float(tan[-1])
        self.u = np.concatenate([u, u[-1] + ext])
        self.pts = np.concatenate(
            [pts, pts[-1] + ext[:, None] * np.array([math.cos(h), math.sin(h)])]
        )
        self.tan = np.concatenate([tan, np.full(m, h)])
        self.du = du
        self.n_goal = n
        self.n = n + m
        self.length = float(trajectory.length)
        self.kd = cKDTree(self.pts)
        self._px, self._py = self.pts[:, 0].copy(), self.pts[:, 1].copy()
        self._last: tuple[bytes, NDArray[np.int_]] | None = None  # the last single query

    def nearest(self, p: FloatArray) -> NDArray[np.int_]:
        """Index of the nearest table point for each of the (m, 2) points."""
        q = np.asarray(p, dtype=float).reshape(-1, 2)
        if len(q) == 1:
            # one cycle asks for the estimate's projection several times
            key = q.tobytes()
            if self._last is not None and self._last[0] == key:
                return self._last[1].copy()
        i = None
        if len(q) * self.n <= NEAREST_BRUTE:
            # all squared distances, summed as the tree sums them; a tie is the tree's to order
            dx = self._px - q[:, 0:1]
            dy = self._py - q[:, 1:2]
            d2 = dx * dx + dy * dy
            two = np.partition(d2, 1, axis=1)[:, :2]
            if not (two[:, 0] == two[:, 1]).any():
                i = d2.argmin(axis=1)
        if i is None:
            _, i = self.kd.query(q)
            i = np.asarray(i, dtype=int)
        if len(q) == 1:
            self._last = (key, i.copy())
        return i

    def tangent_at(self, u: FloatArray) -> FloatArray:
        return np.interp(u, self.u, self.tan)

    def lateral(self, p: FloatArray, idx: NDArray[np.int_]) -> FloatArray:
        """Signed offset (+ left) of the points p (m, 2) from the table points idx."""
        t = self.tan[idx]
        rel = np.asarray(p, dtype=float).reshape(-1, 2) - self.pts[idx]
        return -np.sin(t) * rel[:, 0] + np.cos(t) * rel[:, 1]


@dataclass(frozen=True)
class _Reach:
    """Arcs from m start poses to the trajectory (see :meth:`ViewpointPlanner._reach`)."""

    ok: NDArray[np.bool_]
    u: FloatArray
    point: FloatArray
    s: FloatArray
    steering: FloatArray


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
        self.config = config or PlannerConfig()
        self.map = planning_map or PlanningMap.from_scenario(scenario)
        self.noise = scenario.motion_noise
        self.d = float(scenario.robot.wheelbase)
        self.s_max = float(scenario.robot.s_max)
        self.lam_max = float(scenario.robot.max_steering)
        self.goal = np.array(scenario.goal, dtype=float)
        self.landmarks = LandmarkPlanner(scenario, k_sigma=self.config.visibility_k_sigma)
        # the simulator's (and base_sim's) bound on each input error, in sigmas (module
        # docstring, k)
        trunc = scenario.noise.truncate_sigma
        self._trunc = None if trunc is None else float(trunc)
        # the last single-start tabulation of _reach (key, arrays)
        self._reach_cache: tuple[object, tuple] | None = None  # type: ignore[type-arg]
        self._scan_steps: dict[tuple[int, int], NDArray[np.int_]] = {}  # _tabulate's offsets
        # landmarks looked at by the stops in a row so far (see plan); empty after a step
        self._tried: set[int] = set()
        self._backing = False  # inside _back_up's forward test (no back-up from its ends)
        self._stops = StopCounter()  # stops in a row without progress (see plan)
        self.table = _Table(trajectory, self.config.table_step, 2.0 * self.s_max)
        cfg = self.config
        n = int(math.floor((self.s_max - cfg.s_min) / cfg.s_step + 1e-9)) + 1
        self.candidates = self.s_max - cfg.s_step * np.arange(n)
        # table points within reach of one step: the arc is at most s_max long, and the
        # trajectory between two points s_max apart is at most ~s_max * pi / 2 long
        self._window = int(math.ceil(2.0 * self.s_max / self.table.du)) + 2
        self._tree = self.map.tree
        self._regions = self.map.obstacle_regions
        # collision queries: against the prepared union of the obstacle regions on maps of a
        # few components (a quarter of the STRtree's time on the shipped maps), through the
        # STRtree on large ones (measured: 4x faster for lines with 700 components); both
        # answer the same predicate
        self._prepared_union = 0 < len(self.map.components) <= PREPARED_UNION_MAX
        if self._prepared_union:
            shapely.prepare(self._regions)
        # per-planner constants of _evaluate
        self._fractions = np.asarray(self.config.sweep_fractions, dtype=float)
        self._line_fr = np.linspace(0.0, 1.0, self.config.arc_samples)
        self._ring_dirs = np.column_stack([np.cos(_RING), np.sin(_RING)])

    # --- worst positions -------------------------------------------------------------------

    def _worst_fast(
        self, p: CheckPrediction, tan: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Left and right worst positions (n, 2) and the outmost heading offsets (n,) [rad] of
        the predictions ``p`` (:func:`predict_checks`) at the trajectory tangents ``tan``
        (module docstring, k), both sides from one prior spread."""
        k = self.config.k_sigma
        nrm = np.empty((len(tan), 2))
        nrm[:, 0] = -np.sin(tan)
        nrm[:, 1] = np.cos(tan)
        off_l, off_r = _support_across(p.prior, p.box, nrm, k)
        var = p.var_theta
        if isinstance(var, float):  # one prior for all (predict_checks): scalar arithmetic
            dth = k * math.sqrt(max(var, 0.0))
        else:
            dth = k * np.sqrt(np.maximum(var, 0.0))
        if p.box_theta is not None:
            dth = dth + np.abs(p.box_theta).max(axis=1)
        mean_xy = p.mean[:, :2]
        return mean_xy + off_l, mean_xy + off_r, dth

    def _rings_fast(self, p: CheckPrediction) -> FloatArray:
        """Closed polylines (n, 17, 2) around the end of each step of ``p``
        (:func:`predict_checks`): the k-sigma ellipse, or with truncated input noise the
        support points of the prior's k-sigma ellipse plus the input box in the directions of
        :data:`_RING` (module docstring, k), all candidates and directions in one broadcast."""
        k = self.config.k_sigma
        if p.box is None:
            return ellipse_rings(p.mean[:, :2], p.prior, k)
        u0, u1 = self._ring_dirs[:, 0], self._ring_dirs[:, 1]  # (m,)
        pr = p.prior[:, :, :, None]
        sn0 = pr[:, 0, 0] * u0 + pr[:, 0, 1] * u1  # P u, (n, m) each
        sn1 = pr[:, 1, 0] * u0 + pr[:, 1, 1] * u1
        spread = np.sqrt(np.maximum(u0 * sn0 + u1 * sn1, 0.0))
        pos = spread > 0.0
        sp = np.where(pos, spread, 1.0)
        bx, by = p.box[:, None, :, 0], p.box[:, None, :, 1]  # (n, 1, 8)
        j = (u0[:, None] * bx + u1[:, None] * by).argmax(axis=2)  # box point farthest along u
        rows = np.arange(len(j))[:, None]
        out = np.empty((*j.shape, 2))
        out[..., 0] = p.mean[:, 0:1] + (np.where(pos, k * sn0 / sp, 0.0) + p.box[rows, j, 0])
        out[..., 1] = p.mean[:, 1:2] + (np.where(pos, k * sn1 / sp, 0.0) + p.box[rows, j, 1])
        return out

    # --- geometry helpers ---------------------------------------------------------------------

    def _points_collide(self, pts: FloatArray) -> NDArray[np.bool_]:
        pts = np.asarray(pts, dtype=float).reshape(-1, 2)
        out = np.zeros(len(pts), dtype=bool)
        if not len(self.map.components):
            return out
        if self._prepared_union:
            return shapely.intersects_xy(self._regions, pts[:, 0], pts[:, 1])
        hit = self._tree.query(shapely.points(pts), predicate='intersects')
        out[hit[0]] = True
        return out

    def _lines_collide(self, *polylines: FloatArray) -> NDArray[np.bool_]:
        """Which polylines touch an obstacle region; each argument is an (m, n, 2) batch, the
        result is their concatenation."""
        batches = [p for p in polylines if len(p)]
        total = sum(len(p) for p in polylines)
        out = np.zeros(total, dtype=bool)
        if not batches or not len(self.map.components):
            return out
        geoms = np.concatenate([shapely.linestrings(p) for p in batches])
        if self._prepared_union:
            return shapely.intersects(self._regions, geoms)
        hit = self._tree.query(geoms, predicate='intersects')
        out[hit[0]] = True
        return out

    def _reach(
        self,
        starts: FloatArray,
        s_target: FloatArray,
        i0: NDArray[np.int_] | None = None,
        stride: int = 1,
        past_goal: float = 0.0,
        shortest: bool = False,
    ) -> _Reach:
        """For each start pose (m, 3) ``[x, y, theta]``: the trajectory point farthest along the
        trajectory, ahead of the start's projection, that one arc of length ``<= s_target[i]``
        within the steering limit reaches (step 1 of the module docstring).

        One start pose with many targets is solved once (the arc length along the trajectory is
        tabulated once and each target interpolated). ``i0`` are the starts' nearest table
        indices if known; ``stride`` > 1 scans every stride-th table point (recovery arcs);
        ``past_goal`` [m] lets the arc end that far on the straight continuation past the goal
        (``inf`` for recovery arcs; the goal tolerance for the final approach, see :meth:`plan`);
        ``shortest`` picks the reachable point with the *shortest* arc instead (recovery arcs).
        """
        st = np.asarray(starts, dtype=float).reshape(-1, 3)
        targets = np.atleast_1d(np.asarray(s_target, dtype=float))
        m = max(len(st), len(targets))
        row_of = np.zeros(m, dtype=int) if len(st) == 1 else np.arange(m)
        if len(targets) == 1 and m > 1:
            targets = np.full(m, targets[0])
        tb = self.table
        if i0 is None:
            i0 = tb.nearest(st[:, :2])
        w = self._window // stride + 2
        n_end = min(tb.n, tb.n_goal + int(math.floor(min(past_goal, 1e6) / tb.du + 1e-9)))
        key = None
        if len(st) == 1:
            # one start with many targets: the searches of one cycle (normal, final approach,
            # perfect estimate) start from the same estimate
            key = (st.tobytes(), int(np.asarray(i0)[0]), stride, n_end)
            if self._reach_cache is not None and self._reach_cache[0] == key:
                idx, s, lam, sufmin = self._reach_cache[1]
                return self._reach_pick(st, targets, row_of, idx, s, lam, sufmin, w, shortest)
        # the suffix minimum serves the farthest point (and the cache of one start) only
        idx, s, lam, sufmin = self._tabulate(
            st, i0, stride, n_end, w, suffix=not shortest or key is not None
        )
        if key is not None:
            self._reach_cache = (key, (idx, s, lam, sufmin))
        return self._reach_pick(st, targets, row_of, idx, s, lam, sufmin, w, shortest)

    def _tabulate(
        self,
        st: FloatArray,
        i0: NDArray[np.int_],
        stride: int,
        n_end: int,
        w: int,
        suffix: bool = True,
    ) -> tuple[NDArray[np.int_], FloatArray, FloatArray, FloatArray | None]:
        """Table indices (r, w) ahead of each start, the arc length of the single arc to each
        (inf where none within the steering limit), its steering, and (with ``suffix``) the
        suffix minimum of the arc lengths."""
        tb = self.table
        steps = self._scan_steps.get((stride, w))
        if steps is None:
            steps = self._scan_steps[(stride, w)] = stride * np.arange(w)[None, :]
        i0 = np.asarray(i0)
        idx = i0[:, None] + steps
        inside: NDArray[np.bool_] | None = None  # None: the whole scan is before n_end
        if int(i0.max()) + int(steps[0, -1]) >= n_end:
            inside = idx < n_end
            idx = np.minimum(idx, n_end - 1)
            # the last point of the trajectory (the goal) is always in reach of the scan
            last = np.argmax(~inside, axis=1)
            has_end = ~inside[:, -1] | (idx[:, -1] == n_end - 1)
            rr = np.flatnonzero(has_end & (last > 0))
            inside[rr, last[rr]] = True
        q = tb.pts[idx]  # (r, w, 2)
        rx = q[..., 0] - st[:, 0:1]
        ry = q[..., 1] - st[:, 1:2]
        chord = np.hypot(rx, ry)
        beta = np.arctan2(ry, rx) - st[:, 2:3]
        beta = (beta + np.pi) % (2.0 * np.pi) - np.pi
        d = self.d
        # steering_for_chord: tan(lambda) = 2 d sin(beta) / (c + 2 d cos(beta))
        lam = np.arctan2(2.0 * d * np.sin(beta), chord + 2.0 * d * np.cos(beta))
        half = beta - lam  # zeta / 2
        valid = (np.abs(lam) <= self.lam_max) & (np.abs(half) < 0.45 * np.pi)
        valid &= chord > 1e-9
        if inside is not None:
            valid &= inside
        s = np.where(valid, chord / sinc_many(half), np.inf)
        if not suffix:
            return idx, s, lam, None
        sufmin = np.minimum.accumulate(s[:, ::-1], axis=1)[:, ::-1]
        return idx, s, lam, sufmin

    def _reach_pick(
        self,
        st: FloatArray,
        targets: FloatArray,
        row_of: NDArray[np.int_],
        idx: NDArray[np.int_],
        s: FloatArray,
        lam: FloatArray,
        sufmin: FloatArray | None,
        w: int,
        shortest: bool,
    ) -> _Reach:
        """The point of each row for each target (see :meth:`_reach`).

        ``shortest`` picks a table point itself, no interpolation: its tabulated arc is the
        exact one (the same operations on the same numbers as the solution for an
        interpolated point below) and within the steering limit."""
        tb = self.table
        d = self.d
        single = len(st) == 1  # every target on the one row: plain indexing

        def at(a: NDArray, jj: NDArray[np.int_]) -> NDArray:  # type: ignore[type-arg]
            return a[0][jj] if single else a[row_of, jj]

        if shortest:
            j = np.argmin(s[row_of], axis=1)
            s_j = at(s, j)
            ok = s_j <= targets
            ia = at(idx, j)
            steer = np.where(ok, at(lam, j), 0.0)
            return _Reach(ok, tb.u[ia], tb.pts[ia], np.where(ok, s_j, 0.0), steer)
        # largest j with sufmin[j] <= target (sufmin is non-decreasing along each row)
        assert sufmin is not None
        if len(st) == 1:
            j = np.searchsorted(sufmin[0], targets, side='right') - 1
        else:
            j = np.sum(sufmin <= targets[:, None], axis=1) - 1
        ok = j >= 0
        j = np.maximum(j, 0)
        j1 = np.minimum(j + 1, w - 1)
        s0, s1 = at(s, j), at(s, j1)
        step_ok = np.isfinite(s1) & (s1 > s0) & (j1 > j)
        gap = np.where(step_ok, s1, 1.0) - np.where(step_ok, s0, 0.0)
        frac = np.where(step_ok, (targets - s0) / gap, 0.0)
        frac = np.minimum(np.maximum(frac, 0.0), 1.0)
        ia, ib = at(idx, j), at(idx, j1)
        point = tb.pts[ia] + frac[:, None] * (tb.pts[ib] - tb.pts[ia])
        u = tb.u[ia] + frac * (tb.u[ib] - tb.u[ia])
        # exact (s, lambda) for the interpolated point
        sx = st[0] if single else st[row_of].T  # (3,) or (3, m)
        rx = point[:, 0] - sx[0]
        ry = point[:, 1] - sx[1]
        c = np.hypot(rx, ry)
        b = (np.arctan2(ry, rx) - sx[2] + np.pi) % (2.0 * np.pi) - np.pi
        lam_e = np.arctan2(2.0 * d * np.sin(b), c + 2.0 * d * np.cos(b))
        s_e = c / sinc_many(b - lam_e)
        lam_e = np.minimum(np.maximum(lam_e, -self.lam_max), self.lam_max)
        return _Reach(ok, u, point, np.where(ok, s_e, 0.0), np.where(ok, lam_e, 0.0))

    # --- the safety predicate -----------------------------------------------------------------

    def _evaluate(
        self,
        x: FloatArray,
        cov: FloatArray,
        s_cand: FloatArray,
        first_only: bool = True,
        past_goal: float = 0.0,
        turn: float | None = None,
        recovery: bool = True,
    ) -> dict[str, object]:
        """Steps 1-4 of the module docstring for the candidate travels ``s_cand`` (k,), largest
        first: failure code per candidate (``OK`` = safe) and what the plan needs.

        Steps 1-2 (arc, Eq. 3, worst positions) run on all candidates at once; steps 3-4 (swept
        region, recovery) on the survivors in order, in batches (:data:`SURVIVOR_BATCHES`). With
        ``first_only`` the evaluation ends at the first batch holding a safe candidate, and the
        candidates after it are left at ``UNKNOWN``: the first safe candidate is the same.
        ``turn`` (a steering angle) replaces the arcs to the trajectory by arcs of that constant
        steering (the recovery turn of :meth:`plan`). Without ``recovery`` the recovery
        trajectories are not checked (the back-up manoeuvre, :meth:`_back_up`).
        """
        cfg = self.config
        k = len(s_cand)
        i_x = self.table.nearest(x[:2])
        if turn is None:
            reach = self._reach(np.asarray(x[:3])[None], s_cand, i0=i_x, past_goal=past_goal)
        else:
            reach = self._turn_arcs(x, s_cand, turn)
        code = np.where(reach.ok, OK, UNREACHABLE)
        s, lam = reach.s, reach.steering
        u0 = float(self.table.u[i_x[0]])
        # step 2 on every candidate: Eq. (3) at the viewpoint, the worst positions
        pred = predict_checks(x, cov, s, lam, self.d, self.noise, self._trunc)
        mean_v = pred.mean
        cov_v = CovarianceAt(x, cov, s, lam, self.d, self.noise)  # the plan's, when chosen
        tan_v = self.table.tangent_at(reach.u)
        wl, wr, dth_v = self._worst_fast(pred, tan_v)
        bad = self._points_collide(np.concatenate([wl, wr]))
        code = np.where((code == OK) & (bad[:k] | bad[k:]), WORST_IN_REGION, code)
        # landing at the goal: the 3-sigma ellipse's semi-major axis within goal_landing
        onto = ((reach.u >= self.table.length - cfg.goal_tolerance) & (code == OK)).nonzero()[0]
        if len(onto):
            lat = _lateral_3sigma(cov_v[onto][:, :2, :2], tan_v[onto])
            code[onto[lat > cfg.goal_landing]] = GOAL_IMPRECISE
        # identical steps (several candidates that all reach the goal) are checked once
        same = np.zeros(k, dtype=bool)
        same[1:] = np.abs(s[1:] - s[:-1]) < 1e-12
        survivors = ((code == OK) & ~same).nonzero()[0]
        fr = self._fractions
        nf = len(fr)
        line_fr = self._line_fr
        pose = np.asarray(x[:3], dtype=float)[None]
        batch = SURVIVOR_BATCHES[0] if first_only else max(1, len(survivors))
        a = 0
        while a < len(survivors):
            live = survivors[a : a + batch]
            n = len(live)
            # step 3: swept region, Eq. (3) at each fraction of the step
            s_f = (fr[:, None] * s[live]).ravel()  # (fraction, candidate)
            lam_f = np.broadcast_to(lam[live], (nf, n)).ravel()
            pred_f = predict_checks(x, cov, s_f, lam_f, self.d, self.noise, self._trunc)
            tan_f = self.table.tangent_at((u0 + fr[:, None] * (reach.u[live] - u0)).ravel())
            lf, rf, _ = self._worst_fast(pred_f, tan_f)
            # the left and the right worst positions along each step, (2 n, nf + 1, 2)
            sides = np.empty((2, nf + 1, n, 2))
            sides[0, :nf] = lf.reshape(nf, n, 2)
            sides[1, :nf] = rf.reshape(nf, n, 2)
            sides[0, nf] = wl[live]
            sides[1, nf] = wr[live]
            sides = sides.transpose(0, 2, 1, 3).reshape(2 * n, nf + 1, 2)
            rings = self._rings_fast(pred.take(live))
            # step 4: recovery trajectories from both worst positions (built for the whole
            # batch: one collision query with the swept region's polylines)
            wp = np.concatenate([wl[live], wr[live]])
            th = np.concatenate([mean_v[live, 2], mean_v[live, 2]])
            i_wp = self.table.nearest(wp)
            side = np.sign(self.table.lateral(wp, i_wp))
            zero = side == 0.0
            if zero.any():  # on the trajectory: the left worst position counts as left
                side[zero] = np.repeat([1.0, -1.0], n)[zero]
            heading = th + side * np.concatenate([dth_v[live], dth_v[live]])  # outmost
            # the step arcs (from the estimate) and the recovery arcs (from the worst
            # positions), one polyline batch
            starts = np.empty((3 * n, 3))
            starts[:n] = pose
            starts[n:, :2] = wp
            starts[n:, 2] = heading
            rec_lam, rec_s = self._recovery(starts[n:], side, i_wp)
            lines = arc_points(
                starts,
                np.concatenate([lam[live], rec_lam]),
                np.concatenate([s[live], rec_s]),
                line_fr,
                self.d,
            )
            # rows: left and right worst positions, step arc, the two recoveries, end ring
            hit = self._lines_collide(sides, lines, rings).reshape(6, n)
            swept = hit[0] | hit[1] | hit[2] | hit[5]
            code[live[swept]] = SWEPT_COLLIDES
            if recovery:
                code[live[~swept & (hit[3] | hit[4])]] = RECOVERY_COLLIDES
            live = live[~swept]
            passed = live[code[live] == OK]
            if first_only and len(passed):
                code[survivors[a + batch :]] = UNKNOWN
                break
            a += batch
            batch *= SURVIVOR_BATCHES[1]
        # duplicates share the verdict of the step they repeat
        for i in same.nonzero()[0].tolist():
            code[i] = code[i - 1]
        return {
            'code': code,
            'reach': reach,
            'mean': mean_v,
            'cov': cov_v,
            'left': wl,
            'right': wr,
        }

    # --- planning -----------------------------------------------------------------------------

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

    def _with_goal(self, x: FloatArray, cov: FloatArray, search: object) -> Plan:
        """The goal rule around a search: within ``goal_settle`` the plan is 'goal'; within
        ``goal_tolerance`` it is 'goal' unless a safe step ends exactly on the goal."""
        x = np.asarray(x, dtype=float)
        cov = np.asarray(cov, dtype=float)
        dist = self.goal_distance(x)
        if dist <= self.config.goal_tolerance:
            worst = self.goal_worst(x, cov)
            if worst > self.config.goal_tolerance and (
                dist <= self.config.goal_settle or self.project(x) >= self.table.length - 1e-9
            ):
                # where the estimate alone would declare the goal: observe until it is sure
                return self._stop(
                    x, cov, 'stop', f'at the goal, but the worst position is {worst:.3f} m from it'
                )
        if dist <= self.config.goal_settle:
            return self._stop(x, cov, 'goal', f'the estimate is {dist:.3f} m from the goal')
        passed = self.project(x) >= self.table.length - 1e-9
        if passed and dist <= self.config.goal_tolerance:
            # no forward arc ends on a goal behind the front wheel; the search would end in the
            # same 'goal' after its costliest path (45 ms of the final approach, recovery turns
            # and fallbacks: the planning cycle's 99th percentile on corridor_8m)
            return self._stop(
                x, cov, 'goal', f'past the goal, within the goal tolerance ({dist:.3f} m)'
            )
        if passed and dist > self.config.goal_tolerance:
            # beyond the paper: loop back to the goal (the re-join manoeuvre) rather than stand
            # there for ever
            back = (
                self._approach_goal(x, cov)
                or self._rejoin(x, cov, goal_only=True)
                or self._back_up(x, cov)
            )
            if back is not None:
                return back
            return self._stop(
                x, cov, 'stop', f'passed the goal outside the tolerance ({dist:.3f} m from it)'
            )
        plan: Plan = search(x, cov)  # type: ignore[operator]
        on_goal = plan.status == 'step' and abs(plan.u - self.table.length) < 1e-6
        if dist <= self.config.goal_tolerance and not on_goal:
            worst = self.goal_worst(x, cov)
            if worst > self.config.goal_tolerance:
                if plan.status == 'step':
                    return plan  # closer first
                return self._stop(
                    x,
                    cov,
                    'stop',
                    f'near the goal, but the worst position is {worst:.3f} m from it',
                )
            return self._stop(
                x,
                cov,
                'goal',
                f'within the goal tolerance ({dist:.3f} m) and no safe step onto it',
            )
        return plan

    def _near_goal(self, x: FloatArray) -> bool:
        """The goal disc is within one step: the final approach may end anywhere on the
        trajectory's continuation inside the goal tolerance when the goal itself is not safely
        reachable (a single arc cannot always end exactly on the goal from an offset pose)."""
        gap = float(np.hypot(*(np.asarray(x[:2]) - self.goal)))
        return gap <= self.s_max + self.config.goal_tolerance

    def plan(self, x: FloatArray, cov: FloatArray) -> Plan:
        """The farthest safe step from the estimate ``(x, cov)`` and the landmarks to observe.

        Beyond the paper: a stop that follows a stop looks at other landmarks. The planner only
        stops again when the observation at the first stop did not make a step safe, most often
        because it saw nothing (the landmark chosen from the estimate is out of the real image,
        or its edge does not show against the background); looking at the same landmarks again
        sees the same nothing, cycle after cycle (measured: lab_13m over DDS, seeds 3, 5 and 6
        stopped five times on one view and gave up). So the landmarks of the stops in a row are
        avoided until a step is taken; when every nearby landmark has been tried, the choice
        starts afresh. And after :data:`BACKUP_AFTER_STOPS` stops in a row without progress
        (:class:`StopCounter`: observing where it stands no longer shrinks the estimate by 10
        %), the stop becomes the back-up manoeuvre if one is safe (:meth:`_back_up`): from
        elsewhere other landmarks are in view (gap_field, seed 0, run 39 stood in the gap, each
        stop's observation tightening the estimate by under 10 %, until the run was declared
        stuck). Only while the stops still tighten the estimate a little (by 1 %,
        :data:`BACKUP_TIGHTENING`): a robot that observes nothing at all (its detector dead)
        stands still rather than wander on motion-only uncertainty (measured over DDS,
        corridor_8m with the detector killed: without this condition it backed up and stopped
        in turns for 160 viewpoints).
        Stateful: :meth:`reset` before a new run.
        """
        plan = self._with_goal(x, cov, self._search)
        stops = self._stops
        if (
            stops.update(plan.status, cov) >= BACKUP_AFTER_STOPS
            and stops.before is not None
            and stops.last is not None
            and stops.last <= BACKUP_TIGHTENING * stops.before
        ):
            back = self._back_up(np.asarray(x, dtype=float), np.asarray(cov, dtype=float))
            if back is not None:
                plan = dataclasses.replace(
                    back,
                    reason=f'{back.reason} after {stops.count} stops without '
                    f'progress; {plan.reason}',
                )
                stops.update('step', cov)
        if plan.status != 'stop':
            self._tried.clear()
            return plan
        if self._tried:
            x = np.asarray(x, dtype=float)
            choice = self.landmarks.select(x, np.asarray(cov, dtype=float), frozenset(self._tried))
            if choice.ids:
                psi = _pan_increment(choice, float(x[3]))
                view = np.array(plan.viewpoint, dtype=float)
                view[3] = float(x[3]) + psi
                plan = dataclasses.replace(
                    plan,
                    pan_increment=float(psi),
                    viewpoint=view,
                    landmarks=choice.ids,
                    landmark_choice=choice,
                    reason=f'{plan.reason}; landmarks (others than the last stops): '
                    f'{choice.reason}',
                )
            else:
                self._tried.clear()
        self._tried.update(plan.landmarks)
        return plan

    def reset(self) -> None:
        """Forget the stops of a previous run (see :meth:`plan`)."""
        self._tried.clear()
        self._stops = StopCounter()

    def _search(self, x: FloatArray, cov: FloatArray, fallback: bool = True) -> Plan:
        cand = self.candidates
        # chunks, in order (SEARCH_CHUNKS); the first safe candidate is the linear scan's
        codes = []
        start = 0
        for size in SEARCH_CHUNKS:
            stop = len(cand) if size is None else min(len(cand), start + size)
            if start >= stop:
                break
            res = self._evaluate(x, cov, cand[start:stop])
            codes.append(np.asarray(res['code']))
            safe = np.flatnonzero(codes[-1] == OK)
            if len(safe):
                break
            start = stop
        code = np.concatenate(codes)
        if not len(safe) and self._near_goal(x):
            # final approach: the goal is not safely reachable by one arc; end on the trajectory's
            # continuation at most half the goal tolerance past the goal (the other half absorbs
            # the travel error), as close to the goal as is safe
            res = self._evaluate(
                x, cov, cand, first_only=False, past_goal=0.5 * self.config.goal_tolerance
            )
            code = np.asarray(res['code'])
            reach_u = res['reach'].u  # type: ignore[attr-defined]
            ok = np.flatnonzero((code == OK) & (reach_u >= self.table.length - 1e-9))
            safe = ok[np.argsort(reach_u[ok], kind='stable')]
        if not len(safe):
            # recovery turn: no arc onto the trajectory is safe; try fixed steering towards it,
            # accepted only if it ends nearer the trajectory than the robot is now
            best: tuple[float, dict[str, object], int] | None = None
            for turn in self._recovery_turns(x):
                res_t = self._evaluate(x, cov, cand, turn=turn)
                ok = np.flatnonzero(np.asarray(res_t['code']) == OK)
                if len(ok):
                    score = self._turn_score(x, res_t['reach'], int(ok[0]))  # type: ignore[arg-type]
                    if score is not None and (best is None or score > best[0]):
                        best = (score, res_t, int(ok[0]))
            if best is not None:
                return self._step(x, best[1], best[2], recovery=True)
        if len(safe):
            return self._step(x, res, int(safe[0]))
        if fallback:
            alt = self._fallback(x, cov, lambda c: self._search(x, c, fallback=False))
            if alt is not None:
                return alt
        return self._stop(x, cov, 'stop', self._stop_reason(code))

    def _approach_goal(self, x: FloatArray, cov: FloatArray) -> Plan | None:
        """Beyond the paper, the last approach to the goal *disc*: when no safe arc ends on
        the goal (or on the trajectory's continuation within half the tolerance past it), the
        safe constant-steering arc (:data:`APPROACH_STEERINGS` steering values over the whole
        range, travels on the candidate grid) whose end comes nearest the goal, if that is at
        least 1 cm nearer than the estimate is now; None otherwise. The goal asks for no
        heading, and the goal rule accepts the estimate anywhere within ``goal_tolerance``: a
        robot that arrives beside the goal, or passes it, a little outside the tolerance
        cannot end on the goal point itself (it lies inside the turning circle), but it can
        come nearer."""
        dist0 = self.goal_distance(x)
        best: tuple[float, dict[str, object], int] | None = None
        s_all = self.candidates
        for lam in np.linspace(-self.lam_max, self.lam_max, APPROACH_STEERINGS):
            ends = arc_points(
                np.asarray(x[:3])[None], np.array([lam]), np.array([1.0]), s_all, self.d
            )
            gap = np.hypot(*(ends[0] - self.goal).T)
            order = np.argsort(gap, kind='stable')
            order = order[gap[order] < dist0 - 0.01]
            if best is not None:
                order = order[gap[order] < best[0]]
            if not len(order):
                continue
            res = self._evaluate(x, cov, s_all[order], turn=float(lam))
            ok = np.flatnonzero(np.asarray(res['code']) == OK)
            if len(ok):
                best = (float(gap[order[ok[0]]]), res, int(ok[0]))
        if best is None:
            return None
        return self._step(x, best[1], best[2], reason='approach to the goal disc')

    def _fallback(self, x: FloatArray, cov: FloatArray, search: object) -> Plan | None:
        """After a failed search: the re-join manoeuvre, but only when a perfect estimate
        would not help either (the same search with a zero covariance finds no step): then the
        failure is geometric (a pose from which no single arc rejoins the trajectory), and
        standing still to observe could never end it. Otherwise None: stop and observe."""
        c = np.asarray(cov, dtype=float)
        # an estimate already at the floor an observation reaches cannot improve much: then
        # the failure counts as geometric without the test (else the robot would stand there)
        if max(c[0, 0], c[1, 1]) > FALLBACK_FLOOR_XY**2 or c[2, 2] > FALLBACK_FLOOR_THETA**2:
            ideal = np.zeros_like(c)
            # cheap first: a normal step that is safe for a perfect estimate (most stops)
            if (np.asarray(self._evaluate(x, ideal, self.candidates)['code']) == OK).any():
                return None
            if search(ideal).status == 'step':  # type: ignore[operator]
                return None
        if self._near_goal(x):
            closer = self._approach_goal(x, cov)
            if closer is not None:
                return closer
        return self._rejoin(x, cov) or self._back_up(x, cov)

    def _path_clearance(self, start: FloatArray, pieces: list, radius: float) -> float:
        """Smallest distance [m] of the front wheel's path along a rear-axle Dubins path from
        the obstacle regions (0 if it touches one)."""
        if not len(self.map.components):
            return math.inf
        poses = sample(start, pieces, radius, 0.05)
        front = poses[:, :2] + self.d * np.column_stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])])
        return float(shapely.distance(self._regions, LineString(front)))

    def _rejoin(self, x: FloatArray, cov: FloatArray, goal_only: bool = False) -> Plan | None:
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
        d = self.d
        radius = REJOIN_RADIUS_FACTOR * d / math.tan(self.lam_max)
        lam_r = math.atan(d / radius)
        th = float(x[2])
        start = np.array([x[0] - d * math.cos(th), x[1] - d * math.sin(th), th])
        length = self.table.length
        u0 = self.project(x)
        targets: list[tuple[float, float]] = []
        if not goal_only:
            targets += [(u0 + a, float(self.table.tangent_at(np.array([u0 + a]))[0]))
                        for a in REJOIN_AHEAD if u0 + a < length]  # fmt: skip
        h_goal = float(self.table.tan[self.table.n_goal - 1])
        targets += [
            (length, h_goal + 2.0 * math.pi * j / REJOIN_GOAL_HEADINGS)
            for j in range(REJOIN_GOAL_HEADINGS)
        ]
        if goal_only or self._near_goal(x):
            # the goal asks for no heading and the goal rule accepts half the tolerance around
            # it: the goal and points on that circle, with the headings along the trajectory
            # and from the robot towards them
            r_g = 0.5 * self.config.goal_tolerance
            for j in range(REJOIN_GOAL_HEADINGS):
                a = 2.0 * math.pi * j / REJOIN_GOAL_HEADINGS
                g = self.goal + r_g * np.array([math.cos(a), math.sin(a)])
                h_to = math.atan2(g[1] - x[1], g[0] - x[0])
                targets += [(length, h_goal, g), (length, h_to, g)]  # type: ignore[list-item]
        paths = []
        for target in targets:
            u, h = target[0], target[1]
            q = target[2] if len(target) > 2 else self.trajectory.point(min(u, length))  # type: ignore[misc]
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
                near = clear < self.map.safety_margin
                scored.append((cost + (REJOIN_NEAR_PENALTY if near else 0.0), pieces))
        scored.sort(key=lambda p: p[0])
        tried: set[tuple[int, float]] = set()
        for _, pieces in scored:
            first = next(
                ((t, ln) for t, ln in pieces if ln / math.cos(t * lam_r) >= self.config.s_min),
                None,
            )
            if first is None:
                continue
            lam = first[0] * lam_r
            s_top = min(first[1] / math.cos(lam), self.s_max)
            key = (first[0], round(s_top, 2))
            if key in tried:
                continue
            tried.add(key)
            cand = self.candidates[self.candidates <= s_top + 1e-9]
            if not len(cand):
                continue
            res = self._evaluate(x, cov, cand, turn=lam)
            ok = np.flatnonzero(np.asarray(res['code']) == OK)
            if len(ok):
                return self._step(x, res, int(ok[0]), reason='re-join manoeuvre')
        return None

    def _back_up(self, x: FloatArray, cov: FloatArray) -> Plan | None:
        """Beyond the paper, the back-up manoeuvre: a reverse step (negative travel) for a robot
        that no forward plan moves. :meth:`_fallback` calls it when no normal step, recovery
        turn, approach or re-join manoeuvre is safe and a perfect estimate would not change
        that; :meth:`plan` when stops in a row no longer shrink the estimate.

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
          within :data:`RECOVERY_MAX_HEADING_ERROR` of the trajectory (:meth:`_clears`);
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
        if self._backing:
            return None
        zero = np.zeros((4, 4))
        u0 = self.project(x)
        passed = u0 >= self.table.length - 1e-9
        safe: list[tuple[float, float, dict[str, object]]] = []
        self._backing = True
        try:
            for f_s in BACKUP_TRAVELS:
                s = np.array([-f_s * self.s_max])
                for f_l in BACKUP_STEERINGS:
                    res = self._evaluate(x, cov, s, turn=f_l * self.lam_max, recovery=False)
                    if int(np.asarray(res['code'])[0]) != OK:
                        continue
                    end = np.array(res['mean'][0], dtype=float)  # type: ignore[index]
                    if passed:
                        safe.append((self.goal_distance(end), -f_s, res))
                        continue
                    if self._clears(end, zero, u0):
                        return self._step(x, res, 0, reason='back-up manoeuvre')
                    i = self.table.nearest(end[:2])
                    err = _heading_error(float(end[2]), float(self.table.tan[i[0]]))
                    safe.append((abs(err), -f_s, res))
            if passed:
                # past the goal: the safe reverse that ends nearest it (the goal asks for no
                # heading), if at least 1 cm nearer than the estimate is now
                near = min(safe, key=lambda c: c[0], default=None)
                if near is not None and near[0] < self.goal_distance(x) - 0.01:
                    return self._step(x, near[2], 0, reason='back-up manoeuvre to the goal')
                return None
            # none clears: the safe reverse whose end heads nearest the trajectory's direction,
            # the longest of equals, from whose end a perfect estimate has a forward plan
            safe.sort(key=lambda c: (round(c[0], 3), c[1]))
            for _, _, res in safe:
                end = np.array(res['mean'][0], dtype=float)  # type: ignore[index]
                if self._with_goal(end, zero, self._search).status != 'stop':
                    return self._step(x, res, 0, reason='back-up manoeuvre')
        finally:
            self._backing = False
        return None

    def _clears(self, x: FloatArray, cov: FloatArray, u0: float) -> bool:
        """From ``(x, cov)`` the farthest normal step (an arc onto the trajectory) is safe, ends
        past the arc length ``u0`` and heads within :data:`RECOVERY_MAX_HEADING_ERROR` of the
        trajectory's tangent there (see :meth:`_back_up`)."""
        ahead = self._evaluate(x, cov, self.candidates)
        ok = np.flatnonzero(np.asarray(ahead['code']) == OK)
        if not len(ok):
            return False
        reach: _Reach = ahead['reach']  # type: ignore[assignment]
        i = int(ok[0])
        if float(reach.u[i]) <= u0:
            return False
        tan = float(self.table.tangent_at(reach.u[i : i + 1])[0])
        heading = float(ahead['mean'][i][2])  # type: ignore[index]
        return abs(_heading_error(heading, tan)) <= RECOVERY_MAX_HEADING_ERROR

    def _recovery_turns(self, x: FloatArray) -> tuple[float, ...]:
        """Steering angles of the recovery turn: full and half steering towards the trajectory
        (by the side the estimate lies on, else against the heading error)."""
        i = self.table.nearest(x[:2])
        lat = float(self.table.lateral(np.asarray(x[:2])[None], i)[0])
        err = float(x[2] - self.table.tan[i[0]])
        toward = -math.copysign(self.lam_max, lat if abs(lat) > 1e-6 else err)
        return (toward, 0.5 * toward)

    def _turn_score(self, x: FloatArray, reach: _Reach, i: int) -> float | None:
        """Progress of a recovery turn: arc length gained minus the end's distance from the
        trajectory; None if it gains nothing, does not end nearer the trajectory, or ends past
        the goal outside half the goal tolerance, or (beyond the first version) ends heading
        more than :data:`RECOVERY_MAX_HEADING_ERROR` off the trajectory's tangent there: a
        full-steering metre turns the body by 60 degrees, and a robot that crosses the
        trajectory at such an angle is where no single arc rejoins it (lab_13m, seed 0,
        run 121: 81 degrees off at the corridor's mouth, stuck). The re-join manoeuvre, which
        plans the heading too, is tried instead."""
        i0 = self.table.nearest(x[:2])
        u0 = float(self.table.u[i0[0]])
        lat0 = abs(float(self.table.lateral(np.asarray(x[:2])[None], i0)[0]))
        j = self.table.nearest(reach.point[i][None])
        lat = abs(float(self.table.lateral(reach.point[i][None], j)[0]))
        gain = float(reach.u[i]) - u0
        if gain <= 0.0 or lat >= lat0:
            return None
        past = float(reach.u[i]) > self.table.length
        if (
            past
            and float(np.hypot(*(reach.point[i] - self.goal))) > 0.5 * self.config.goal_tolerance
        ):
            return None  # never turn past the goal, except into its tolerance
        s_i, lam_i = float(reach.s[i]), float(reach.steering[i])
        heading = float(x[2]) + s_i * math.sin(lam_i) / self.d  # Eq. (1)
        if abs(_heading_error(heading, float(self.table.tan[j[0]]))) > RECOVERY_MAX_HEADING_ERROR:
            return None
        return gain - lat

    def _turn_arcs(self, x: FloatArray, s: FloatArray, turn: float) -> _Reach:
        """Arcs of constant steering ``turn`` and travels ``s`` from ``x``, as a _Reach."""
        s = np.asarray(s, dtype=float)
        lam = np.full(len(s), float(turn))
        end = arc_points(np.asarray(x[:3])[None], np.array([turn]), np.array([1.0]), s, self.d)
        end = end[0]  # fractions of a unit travel = the travels themselves
        u = self.table.u[self.table.nearest(end)]
        return _Reach(np.ones(len(s), dtype=bool), u, end, s, lam)

    def _recovery(
        self, starts: FloatArray, side: FloatArray, i0: NDArray[np.int_]
    ) -> tuple[FloatArray, FloatArray]:
        """Steering and length of the recovery trajectory (3.2.2 step 3) from each start pose
        (worst position, outmost heading) lying on ``side`` (+1 left) of the trajectory: the
        shortest single arc within the steering limit that gets back onto the trajectory (then
        the robot follows the trajectory for the rest of ``s_max``), if one no longer than
        ``s_max`` exists, else ``s_max`` of full steering towards the trajectory."""
        rec = self._reach(
            starts,
            np.full(len(starts), self.s_max),
            i0=i0,
            stride=RS,
            past_goal=math.inf,
            shortest=True,
        )
        lam = np.where(rec.ok, rec.steering, -np.asarray(side) * self.lam_max)
        return lam, np.where(rec.ok, rec.s, self.s_max)

    # --- building plans -----------------------------------------------------------------------

    def _stop_reason(self, code: NDArray[np.int_] | int) -> str:
        codes = np.atleast_1d(np.asarray(code))
        first, last = FAILURE_TEXT.get(int(codes[0]), '?'), FAILURE_TEXT.get(int(codes[-1]), '?')
        return (
            f'no safe step between s_min = {self.config.s_min:g} m and s_max = {self.s_max:g} m '
            f'(at s_max: {first}; at s_min: {last})'
        )

    def _step(
        self,
        x: FloatArray,
        res: dict[str, object],
        i: int,
        recovery: bool = False,
        reason: str | None = None,
    ) -> Plan:
        reach: _Reach = res['reach']  # type: ignore[assignment]
        mean = np.array(res['mean'][i], dtype=float)  # type: ignore[index]
        cov_v = np.array(res['cov'][i], dtype=float)  # type: ignore[index]
        choice = self.landmarks.select(mean, cov_v)
        psi = _pan_increment(choice, float(x[3]))
        mean[3] = float(x[3]) + psi
        worst = np.array([res['left'][i], res['right'][i]], dtype=float)  # type: ignore[index]
        s = float(reach.s[i])
        goal = bool(reach.u[i] >= self.table.length - 1e-9)  # on the goal or past it, in tolerance
        why = 'safe step to the goal' if goal else 'farthest safe step'
        if s < self.s_max - 1e-9 and not goal:
            why = 'farthest safe step (shortened by uncertainty)'
        if recovery:
            why = 'recovery turn: no safe arc onto the trajectory, fixed steering towards it'
        if reason is not None:
            why = reason
        return Plan(
            status='step',
            s=s,
            steering=float(reach.steering[i]),
            pan_increment=float(psi),
            viewpoint=mean,
            predicted_cov=cov_v,
            worst_positions=worst,
            landmarks=choice.ids,
            reason=f'{why}; landmarks: {choice.reason}',
            u=float(reach.u[i]),
            landmark_choice=choice,
        )

    def _stop(self, x: FloatArray, cov: FloatArray, status: str, reason: str) -> Plan:
        choice = self.landmarks.select(x, cov)
        psi = _pan_increment(choice, float(x[3]))
        view = np.array(x, dtype=float)
        view[3] += psi
        u = float(self.table.u[self.table.nearest(x[:2])[0]])
        tan = float(np.interp(u, self.table.u, self.table.tan))
        wl, wr = worst_positions(view[:2], cov[:2, :2], tan, self.config.k_sigma)
        return Plan(
            status=status,
            s=0.0,
            steering=0.0,
            pan_increment=float(psi),
            viewpoint=view,
            predicted_cov=np.array(cov, dtype=float),
            worst_positions=np.array([wl, wr]),
            landmarks=choice.ids,
            reason=reason,
            u=u,
            landmark_choice=choice,
        )

    # --- helpers for the baselines (same arc solution, no safety check) ---------------------

    def reach(self, x: FloatArray, s: float) -> tuple[float, float, float] | None:
        """``(s, lambda, u)`` of the arc from ``x`` to the farthest trajectory point reachable with
        travel ``<= s`` (step 1), or None if nothing is reachable."""
        r = self._reach(np.asarray(x[:3], dtype=float)[None], np.array([s]))
        if not r.ok[0]:
            return None
        return float(r.s[0]), float(r.steering[0]), float(r.u[0])

    def project(self, p: FloatArray) -> float:
        """Arc length of the table point nearest to ``p`` [m]."""
        return float(self.table.u[self.table.nearest(p[:2])[0]])

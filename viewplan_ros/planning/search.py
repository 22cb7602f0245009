"""The safety predicate of section 3.2.2 on many candidate steps, and the search over them.

:class:`Evaluator` runs steps 1-4 of :mod:`viewplan_ros.planning.viewpoint`'s module docstring
(the arc onto the trajectory, Eq. 3 at the viewpoint, the worst positions and the landing test
on all candidates at once; the swept region, end ring and recovery trajectories on the
survivors in batches) and returns an :class:`Evaluation`. :func:`search` is the planner's
search: the candidate travels (:func:`candidate_travels`) from ``s_max`` down in
:data:`SEARCH_CHUNKS`, then the final approach, the recovery turns and the fall-backs
(:mod:`viewplan_ros.planning.manoeuvres`); :func:`with_goal` the goal rule around it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from viewplan_ros.core.motion import MotionNoise
from viewplan_ros.core.motion_batch import CovarianceAt, arc_points, predict_checks
from viewplan_ros.core.types import FloatArray
from viewplan_ros.planning.bounds import end_rings, lateral_3sigma, worst_positions
from viewplan_ros.planning.collision import ObstacleIndex
from viewplan_ros.planning.reach import Reach, SingleArcs, Table

if TYPE_CHECKING:
    from viewplan_ros.planning.config import PlannerConfig
    from viewplan_ros.planning.plans import Plan
    from viewplan_ros.planning.viewpoint import ViewpointPlanner


# Failure codes of one candidate step, in the order the checks run.
OK = 0
UNREACHABLE = 1  # no trajectory point reachable by one arc within the steering limit
WORST_IN_REGION = 2  # a worst position lies in an obstacle region (3.2.2 step 2)
SWEPT_COLLIDES = 3  # the swept region of the step touches an obstacle region
RECOVERY_COLLIDES = 5  # a recovery trajectory touches an obstacle region (3.2.2 step 3)
GOAL_IMPRECISE = 6  # a step onto the goal whose predicted error exceeds goal_landing
UNKNOWN = -1  # not evaluated (a larger candidate already passed)

# survivors of the cheap checks whose swept region and recovery are checked together: the first
# batch and the factor of each next one (2, 6, 18, ...). Most cycles pass with the first
# survivor, and a batch's cost grows with its size; where many survivors fail, few batches
# still cover them. Measured against a constant 6 (the same plans; each timed next to the
# other, in alternating order): planning cycle on the corridor_8m benchmark states 0.93 of the
# time; closed-loop runs (16 seeds a map) corridor_8m 0.92, doorway_turn 0.99, gap_field 0.83,
# lab_13m 0.99, open_hall 0.81.
SURVIVOR_BATCHES = (2, 3)
# chunks of the candidate travels that :func:`search` evaluates in turn (None: the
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


def candidate_travels(s_max: float, s_min: float, s_step: float) -> FloatArray:
    """The candidate travels ``s_max, s_max - s_step, ...`` down to ``s_min`` (3.2.2 step 2's
    "decrease s_t by a certain value"), largest first."""
    n = int(math.floor((s_max - s_min) / s_step + 1e-9)) + 1
    return s_max - s_step * np.arange(n)


@dataclass(frozen=True)
class Evaluation:
    """What :meth:`Evaluator.evaluate` found for k candidate travels: the failure code of each
    (``OK`` = safe, ``UNKNOWN`` = not evaluated), the arcs (:class:`Reach`), and at each
    viewpoint the Eq. (1) mean (k, 4), the Eq. (3) covariance (indexed: computed for the
    candidates the plan asks for, :class:`~viewplan_ros.core.motion_batch.CovarianceAt`, or an
    array (k, 4, 4)) and the left and right worst positions (k, 2)."""

    code: NDArray[np.int_]
    reach: Reach
    mean: FloatArray
    cov: CovarianceAt | FloatArray
    left: FloatArray
    right: FloatArray


class Evaluator:
    """The safety predicate for one planner: its configuration, trajectory table, arcs and
    collision index (owned by :class:`~viewplan_ros.planning.viewpoint.ViewpointPlanner`), the
    wheelbase ``d``, the motion noise and the input truncation ``trunc`` in sigmas (None:
    untruncated, the plain k-sigma ellipse of Eq. 3)."""

    def __init__(
        self,
        config: PlannerConfig,
        table: Table,
        arcs: SingleArcs,
        obstacles: ObstacleIndex,
        d: float,
        noise: MotionNoise,
        trunc: float | None,
    ) -> None:
        self.config = config
        self.table = table
        self.arcs = arcs
        self.obstacles = obstacles
        self.d = d
        self.noise = noise
        self.trunc = trunc
        self._fractions = np.asarray(config.sweep_fractions, dtype=float)
        self._line_fr = np.linspace(0.0, 1.0, config.arc_samples)

    def evaluate(
        self,
        x: FloatArray,
        cov: FloatArray,
        s_cand: FloatArray,
        first_only: bool = True,
        past_goal: float = 0.0,
        turn: float | None = None,
        recovery: bool = True,
    ) -> Evaluation:
        """Steps 1-4 of :mod:`viewplan_ros.planning.viewpoint` for the candidate travels
        ``s_cand`` (k,), largest first: failure code per candidate (``OK`` = safe) and what the
        plan needs.

        Steps 1-2 (arc, Eq. 3, worst positions) run on all candidates at once; steps 3-4 (swept
        region, recovery) on the survivors in order, in batches (:data:`SURVIVOR_BATCHES`). With
        ``first_only`` the evaluation ends at the first batch holding a safe candidate, and the
        candidates after it are left at ``UNKNOWN``: the first safe candidate is the same.
        ``turn`` (a steering angle) replaces the arcs to the trajectory by arcs of that constant
        steering (the recovery turns and manoeuvres). Without ``recovery`` the recovery
        trajectories are not checked (the back-up manoeuvre).
        """
        cfg = self.config
        k = len(s_cand)
        i_x = self.table.nearest(x[:2])
        if turn is None:
            reach = self.arcs.reach(np.asarray(x[:3])[None], s_cand, i0=i_x, past_goal=past_goal)
        else:
            reach = self.arcs.turn_arcs(x, s_cand, turn)
        code = np.where(reach.ok, OK, UNREACHABLE)
        s, lam = reach.s, reach.steering
        u0 = float(self.table.u[i_x[0]])
        # step 2 on every candidate: Eq. (3) at the viewpoint, the worst positions
        pred = predict_checks(x, cov, s, lam, self.d, self.noise, self.trunc)
        mean_v = pred.mean
        cov_v = CovarianceAt(x, cov, s, lam, self.d, self.noise)  # the plan's, when chosen
        tan_v = self.table.tangent_at(reach.u)
        wl, wr, dth_v = worst_positions(pred, tan_v, cfg.k_sigma)
        bad = self.obstacles.points_collide(np.concatenate([wl, wr]))
        code = np.where((code == OK) & (bad[:k] | bad[k:]), WORST_IN_REGION, code)
        # landing at the goal: the 3-sigma ellipse's semi-major axis within goal_landing
        onto = ((reach.u >= self.table.length - cfg.goal_tolerance) & (code == OK)).nonzero()[0]
        if len(onto):
            lat = lateral_3sigma(cov_v[onto][:, :2, :2], tan_v[onto])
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
            pred_f = predict_checks(x, cov, s_f, lam_f, self.d, self.noise, self.trunc)
            tan_f = self.table.tangent_at((u0 + fr[:, None] * (reach.u[live] - u0)).ravel())
            lf, rf, _ = worst_positions(pred_f, tan_f, cfg.k_sigma)
            # the left and the right worst positions along each step, (2 n, nf + 1, 2)
            by_side = np.empty((2, nf + 1, n, 2))
            by_side[0, :nf] = lf.reshape(nf, n, 2)
            by_side[1, :nf] = rf.reshape(nf, n, 2)
            by_side[0, nf] = wl[live]
            by_side[1, nf] = wr[live]
            sides = by_side.transpose(0, 2, 1, 3).reshape(2 * n, nf + 1, 2)
            rings = end_rings(pred.take(live), cfg.k_sigma)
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
            rec_lam, rec_s = self.arcs.recovery(starts[n:], side, i_wp)
            lines = arc_points(
                starts,
                np.concatenate([lam[live], rec_lam]),
                np.concatenate([s[live], rec_s]),
                line_fr,
                self.d,
            )
            # rows: left and right worst positions, step arc, the two recoveries, end ring
            hit = self.obstacles.lines_collide(sides, lines, rings).reshape(6, n)
            # and no region wholly inside the band between the sides or inside the end ring
            bands = np.concatenate([sides[:n], sides[n:, ::-1]], axis=1)
            held = self.obstacles.areas_hold(bands, rings).reshape(2, n)
            swept = hit[0] | hit[1] | hit[2] | hit[5] | held[0] | held[1]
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
        return Evaluation(code, reach, mean_v, cov_v, wl, wr)


def search(
    planner: ViewpointPlanner, x: FloatArray, cov: FloatArray, fallback: bool = True
) -> Plan:
    """The farthest safe step from ``(x, cov)`` (module docstring of
    :mod:`viewplan_ros.planning.viewpoint`): the candidates in :data:`SEARCH_CHUNKS`, the
    first safe one; else near the goal the final approach (the safe step that ends on the
    trajectory's continuation past the goal nearest to it); else the best recovery turn;
    else (with ``fallback``) the manoeuvres of :meth:`Manoeuvres.fallback
    <viewplan_ros.planning.manoeuvres.Manoeuvres.fallback>`; else a stop with the reason."""
    cand = planner.candidates
    # chunks, in order (SEARCH_CHUNKS); the first safe candidate is the linear scan's
    codes = []
    start = 0
    for size in SEARCH_CHUNKS:
        stop = len(cand) if size is None else min(len(cand), start + size)
        if start >= stop:
            break
        res = planner.evaluator.evaluate(x, cov, cand[start:stop])
        codes.append(res.code)
        safe = np.flatnonzero(codes[-1] == OK)
        if len(safe):
            break
        start = stop
    code = np.concatenate(codes)
    if not len(safe) and planner.near_goal(x):
        # final approach: the goal is not safely reachable by one arc; end on the trajectory's
        # continuation at most half the goal tolerance past the goal (the other half absorbs
        # the travel error), as close to the goal as is safe
        res = planner.evaluator.evaluate(
            x, cov, cand, first_only=False, past_goal=0.5 * planner.config.goal_tolerance
        )
        code = res.code
        reach_u = res.reach.u
        ok = np.flatnonzero((code == OK) & (reach_u >= planner.table.length - 1e-9))
        safe = ok[np.argsort(reach_u[ok], kind='stable')]
    if not len(safe):
        # recovery turn: no arc onto the trajectory is safe; try fixed steering towards it,
        # accepted only if it ends nearer the trajectory than the robot is now
        best: tuple[float, Evaluation, int] | None = None
        for turn in planner.manoeuvres.recovery_turns(x):
            res_t = planner.evaluator.evaluate(x, cov, cand, turn=turn)
            ok = np.flatnonzero(res_t.code == OK)
            if len(ok):
                score = planner.manoeuvres.turn_score(x, res_t.reach, int(ok[0]))
                if score is not None and (best is None or score > best[0]):
                    best = (score, res_t, int(ok[0]))
        if best is not None:
            return planner._step(x, best[1], best[2], recovery=True)
    if len(safe):
        return planner._step(x, res, int(safe[0]))
    if fallback:
        alt = planner.manoeuvres.fallback(x, cov, lambda c: search(planner, x, c, fallback=False))
        if alt is not None:
            return alt
    return planner._stop(x, cov, 'stop', stop_reason(code, planner.config.s_min, planner.s_max))


def with_goal(
    planner: ViewpointPlanner,
    x: FloatArray,
    cov: FloatArray,
    inner: Callable[[FloatArray, FloatArray], Plan],
) -> Plan:
    """The goal rule around the search ``inner`` (:func:`search`, or the test oracle's linear
    scan): within ``goal_settle`` of the goal the plan is 'goal'; within ``goal_tolerance`` it
    is 'goal' unless a safe step ends exactly on the goal; past the goal outside the tolerance,
    the manoeuvres back to it. Beyond the paper, the goal is declared only when the worst
    position (:meth:`~viewplan_ros.planning.viewpoint.ViewpointPlanner.goal_worst`) is within
    ``goal_tolerance`` too; until then the robot stops and observes."""
    cfg = planner.config
    x = np.asarray(x, dtype=float)
    cov = np.asarray(cov, dtype=float)
    dist = planner.goal_distance(x)
    if dist <= cfg.goal_tolerance:
        worst = planner.goal_worst(x, cov)
        if worst > cfg.goal_tolerance and (
            dist <= cfg.goal_settle or planner.project(x) >= planner.table.length - 1e-9
        ):
            # where the estimate alone would declare the goal: observe until it is sure
            return planner._stop(
                x, cov, 'stop', f'at the goal, but the worst position is {worst:.3f} m from it'
            )
    if dist <= cfg.goal_settle:
        return planner._stop(x, cov, 'goal', f'the estimate is {dist:.3f} m from the goal')
    passed = planner.project(x) >= planner.table.length - 1e-9
    if passed and dist <= cfg.goal_tolerance:
        # no forward arc ends on a goal behind the front wheel; the search would end in the
        # same 'goal' after its costliest path (45 ms of the final approach, recovery turns
        # and fallbacks: the planning cycle's 99th percentile on corridor_8m)
        return planner._stop(
            x, cov, 'goal', f'past the goal, within the goal tolerance ({dist:.3f} m)'
        )
    if passed and dist > cfg.goal_tolerance:
        # beyond the paper: loop back to the goal (the re-join manoeuvre) rather than stand
        # there for ever
        m = planner.manoeuvres
        back = m.approach_goal(x, cov) or m.rejoin(x, cov, goal_only=True) or m.back_up(x, cov)
        if back is not None:
            return back
        return planner._stop(
            x, cov, 'stop', f'passed the goal outside the tolerance ({dist:.3f} m from it)'
        )
    plan = inner(x, cov)
    on_goal = plan.status == 'step' and abs(plan.u - planner.table.length) < 1e-6
    if dist <= cfg.goal_tolerance and not on_goal:
        worst = planner.goal_worst(x, cov)
        if worst > cfg.goal_tolerance:
            if plan.status == 'step':
                return plan  # closer first
            return planner._stop(
                x, cov, 'stop', f'near the goal, but the worst position is {worst:.3f} m from it'
            )
        return planner._stop(
            x, cov, 'goal', f'within the goal tolerance ({dist:.3f} m) and no safe step onto it'
        )
    return plan


def stop_reason(code: NDArray[np.int_] | int, s_min: float, s_max: float) -> str:
    """The reason of a stop after no candidate passed: the failures at ``s_max`` and at
    ``s_min`` (the first and the last of ``code``)."""
    codes = np.atleast_1d(np.asarray(code))
    first, last = FAILURE_TEXT.get(int(codes[0]), '?'), FAILURE_TEXT.get(int(codes[-1]), '?')
    return (
        f'no safe step between s_min = {s_min:g} m and s_max = {s_max:g} m '
        f'(at s_max: {first}; at s_min: {last})'
    )

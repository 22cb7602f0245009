"""The reference planner the tests check the product against (no product code imports it).

The paper's loop of 3.2.2 taken literally: one candidate travel at a time from ``s_max`` down,
with the scalar library functions (:func:`viewplan_ros.core.motion_batch.predict_parts` for one
input, the einsum forms of the worst positions and end rings below) and shapely geometry
objects, where :meth:`viewplan_ros.planning.viewpoint.ViewpointPlanner.plan` evaluates all
candidates at once with the elementwise forms. The same predicate on the same grid, so the
answers are identical by construction; ``test_fast_search_equals_linear_scan`` and its
neighbours compare them. Slow.

The tests import it as ``planner_oracle``: pytest puts the folder of a test module that is not
in a package (test/unit/planning/ has no ``__init__.py``) on ``sys.path`` before importing it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import LineString, Point, Polygon

from viewplan_ros.core.motion_batch import arc_points, predict_parts
from viewplan_ros.planning.bounds import RING, ellipse_rings, lateral_3sigma
from viewplan_ros.planning.reach import Reach
from viewplan_ros.planning.search import (
    GOAL_IMPRECISE,
    OK,
    RECOVERY_COLLIDES,
    SWEPT_COLLIDES,
    UNREACHABLE,
    WORST_IN_REGION,
    Evaluation,
    stop_reason,
)
from viewplan_ros.planning.viewpoint import Plan, ViewpointPlanner

FloatArray = NDArray[np.float64]


def box_support(
    prior_xy: FloatArray, box_xy: FloatArray, nrm: FloatArray, k: float, across: bool = False
) -> FloatArray:
    """Offsets (n, 2) of the points farthest along the unit directions ``nrm`` (n, 2) of the
    prior's k-sigma ellipse (``prior_xy`` (n, 2, 2)) plus the input box's image (``box_xy``
    (n, m, 2), from :func:`predict_parts`): ``k P n / sqrt(n^T P n)`` plus the box point
    farthest along ``n``.

    With ``across`` the box's part is put along ``n`` itself: the same reach along ``n``,
    without the box corner's shift along the trajectory (the travel error's whole 3 sigma,
    0.3 m for a 1 m step, for a heading a degree off the tangent). The worst positions across
    the trajectory use it; the end ring keeps the corners."""
    sn = np.einsum('nij,nj->ni', prior_xy, nrm)
    spread = np.sqrt(np.clip(np.einsum('ni,ni->n', nrm, sn), 0.0, None))
    off = np.where(
        (spread > 0.0)[:, None], k * sn / np.where(spread > 0.0, spread, 1.0)[:, None], 0.0
    )
    proj = np.einsum('ni,nmi->nm', nrm, box_xy)
    j = np.argmax(proj, axis=1)
    if across:
        return off + proj[np.arange(len(j)), j][:, None] * nrm
    return off + box_xy[np.arange(len(j)), j]


def worst_positions_many(
    mean_xy: FloatArray, cov_xy: FloatArray, direction: FloatArray, k: float = 3.0
) -> tuple[FloatArray, FloatArray]:
    """:func:`viewplan_ros.core.motion.worst_positions` (3.2.1) for n ellipses: (left, right) (n,
    2)."""
    nrm = np.stack([-np.sin(direction), np.cos(direction)], axis=-1)
    sn = np.einsum('...ij,...j->...i', cov_xy, nrm)
    spread = np.sqrt(np.clip(np.einsum('...i,...i->...', nrm, sn), 0.0, None))
    off = k * sn / np.where(spread > 0.0, spread, 1.0)[..., None]
    off = np.where((spread > 0.0)[..., None], off, 0.0)
    return mean_xy + off, mean_xy - off


def worst(
    vp: ViewpointPlanner,
    mean: FloatArray,
    cov: FloatArray,
    prior: FloatArray,
    box: FloatArray,
    tan: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Left and right worst positions (n, 2) and the outmost heading offset (n,) [rad] of
    the predictions from :func:`predict_parts` (docs/planning.md, "k")."""
    k = vp.config.k_sigma
    if vp.evaluator.trunc is None:
        wl, wr = worst_positions_many(mean[:, :2], cov[:, :2, :2], tan, k)
        return wl, wr, k * np.sqrt(np.clip(cov[:, 2, 2], 0.0, None))
    nrm = np.stack([-np.sin(tan), np.cos(tan)], axis=-1)
    p2, b2 = prior[:, :2, :2], box[:, :, :2]
    left = mean[:, :2] + box_support(p2, b2, nrm, k, across=True)
    right = mean[:, :2] + box_support(p2, b2, -nrm, k, across=True)
    dth = k * np.sqrt(np.clip(prior[:, 2, 2], 0.0, None)) + np.abs(box[:, :, 2]).max(axis=1)
    return left, right, dth


def rings(
    vp: ViewpointPlanner, mean: FloatArray, cov: FloatArray, prior: FloatArray, box: FloatArray
) -> FloatArray:
    """Closed polylines (n, 17, 2) around the end of each step: the k-sigma ellipse, or with
    truncated input noise the support points of the prior's ellipse plus the input box in
    16 directions (docs/planning.md, "k")."""
    k = vp.config.k_sigma
    if vp.evaluator.trunc is None:
        return ellipse_rings(mean[:, :2], cov[:, :2, :2], k)
    n, m = len(mean), len(RING)
    nrm = np.tile(np.column_stack([np.cos(RING), np.sin(RING)]), (n, 1))
    off = box_support(
        np.repeat(prior[:, :2, :2], m, axis=0), np.repeat(box[:, :, :2], m, axis=0), nrm, k
    )
    return mean[:, None, :2] + off.reshape(n, m, 2)


@dataclass
class StepCheck:
    """What :func:`check_step` found for one candidate: the arc to the viewpoint, and once
    predicted its Eq. (3) mean (4,) and covariance (4, 4) and the two worst positions (2,); once
    safe, the two recovery trajectories ``(start pose, steering (1,), length (1,))``."""

    reach: Reach
    mean: FloatArray | None = None
    cov: FloatArray | None = None
    left: FloatArray | None = None
    right: FloatArray | None = None
    recoveries: list[tuple[FloatArray, FloatArray, FloatArray]] = field(default_factory=list)


def check_step(
    vp: ViewpointPlanner,
    x: FloatArray,
    cov: FloatArray,
    s_k: float,
    past_goal: float = 0.0,
    turn: float | None = None,
) -> tuple[int, StepCheck]:
    """The safety predicate for one candidate travel, scalar code path: ``(failure code,
    details)``."""
    cfg = vp.config
    if turn is None:
        reach = vp.arcs.reach(np.asarray(x[:3])[None], np.array([s_k]), past_goal=past_goal)
    else:
        reach = vp.arcs.turn_arcs(x, np.array([s_k]), turn)
    info = StepCheck(reach)
    if not reach.ok[0]:
        return UNREACHABLE, info
    s, lam = float(reach.s[0]), float(reach.steering[0])
    u0 = float(vp.table.u[vp.table.nearest(x[:2])[0]])
    parts = predict_parts(
        x, cov, np.array([s]), np.array([lam]), vp.d, vp.noise, vp.evaluator.trunc
    )
    mean, cov_v = parts[0][0], parts[1][0]  # Eq. (3)
    tan = float(np.interp(reach.u[0], vp.table.u, vp.table.tan))
    w = worst(vp, *parts, np.array([tan]))
    wl, wr, dth = w[0][0], w[1][0], float(w[2][0])
    info.mean, info.cov, info.left, info.right = mean, cov_v, wl, wr
    regions = vp.obstacles.regions
    if regions.intersects(Point(wl)) or regions.intersects(Point(wr)):
        return WORST_IN_REGION, info
    if reach.u[0] >= vp.table.length - cfg.goal_tolerance and (
        lateral_3sigma(cov_v[None, :2, :2], np.array([tan]))[0] > cfg.goal_landing
    ):
        return GOAL_IMPRECISE, info
    left_line, right_line = [], []
    for f in cfg.sweep_fractions:
        p_f = predict_parts(
            x, cov, np.array([f * s]), np.array([lam]), vp.d, vp.noise, vp.evaluator.trunc
        )
        u_f = u0 + f * (float(reach.u[0]) - u0)
        t_f = float(np.interp(u_f, vp.table.u, vp.table.tan))
        a, b, _ = worst(vp, *p_f, np.array([t_f]))
        left_line.append(a[0])
        right_line.append(b[0])
    left_line.append(wl)
    right_line.append(wr)
    arc = arc_points(
        np.asarray(x[:3])[None],
        np.array([lam]),
        np.array([s]),
        np.linspace(0, 1, cfg.arc_samples),
        vp.d,
    )[0]
    ring = rings(vp, *parts)[0]
    for line in (left_line, right_line, arc, ring):
        if regions.intersects(LineString(line)):
            return SWEPT_COLLIDES, info
    # the areas: the band between the sides and the end ring, as polygons
    for outline in (left_line + right_line[::-1], list(ring)):
        if regions.intersects(shapely.make_valid(Polygon(outline))):
            return SWEPT_COLLIDES, info
    recoveries = []
    for p in (wl, wr):
        i = vp.table.nearest(p)
        side = float(np.sign(vp.table.lateral(p, i)[0])) or (1.0 if p is wl else -1.0)
        start = np.array([p[0], p[1], mean[2] + side * dth])
        rec_lam, rec_s = vp.arcs.recovery(start[None], np.array([side]), i)
        recoveries.append((start, rec_lam, rec_s))
    for start, rec_lam, rec_s in recoveries:
        line = arc_points(start[None], rec_lam, rec_s, np.linspace(0, 1, cfg.arc_samples), vp.d)[0]
        if regions.intersects(LineString(line)):
            return RECOVERY_COLLIDES, info
    info.recoveries = recoveries
    return OK, info


def _single(info: StepCheck) -> Evaluation:
    """One safe candidate of :func:`check_step` as the planner's evaluation of it."""
    assert info.mean is not None and info.cov is not None
    assert info.left is not None and info.right is not None
    return Evaluation(
        np.array([OK]),
        info.reach,
        info.mean[None],
        info.cov[None],
        info.left[None],
        info.right[None],
    )


def plan_linear_scan(vp: ViewpointPlanner, x: FloatArray, cov: FloatArray) -> Plan:
    """:meth:`ViewpointPlanner.plan`'s goal rule around the literal loop (:func:`check_step`
    for each candidate from ``s_max`` down), the same final approach, recovery turns and
    fall-backs; the planner's stop counter is not involved (call it from fresh states)."""
    return vp.with_goal(x, cov, lambda x_, c_: _search_linear(vp, x_, c_))


def _search_linear(
    vp: ViewpointPlanner, x: FloatArray, cov: FloatArray, fallback: bool = True
) -> Plan:
    codes = []
    for s_k in vp.candidates:
        code, info = check_step(vp, x, cov, float(s_k))
        codes.append(code)
        if code == OK:
            return vp._step(x, _single(info), 0)
    if vp.near_goal(x):
        best: tuple[float, StepCheck] | None = None
        for s_k in vp.candidates:
            tol = 0.5 * vp.config.goal_tolerance
            code, info = check_step(vp, x, cov, float(s_k), tol)
            u = float(info.reach.u[0])
            if code == OK and u >= vp.table.length - 1e-9 and (best is None or u < best[0]):
                best = (u, info)
        if best is not None:
            return vp._step(x, _single(best[1]), 0)
    best_t: tuple[float, StepCheck] | None = None
    for turn in vp.manoeuvres.recovery_turns(x):
        for s_k in vp.candidates:
            code, info = check_step(vp, x, cov, float(s_k), turn=turn)
            if code == OK:
                score = vp.manoeuvres.turn_score(x, info.reach, 0)
                if score is not None and (best_t is None or score > best_t[0]):
                    best_t = (score, info)
                break
    if best_t is not None:
        return vp._step(x, _single(best_t[1]), 0, recovery=True)
    if fallback:
        alt = vp.manoeuvres.fallback(x, cov, lambda c: _search_linear(vp, x, c, fallback=False))
        if alt is not None:
            return alt
    return vp._stop(x, cov, 'stop', stop_reason(np.array(codes), vp.config.s_min, vp.s_max))

"""The planner's answer, :class:`Plan`, and how one is built (sections 3.2 and 3.3).

A plan is a step, candidate ``i`` of an :class:`~viewplan_ros.planning.search.Evaluation`
(:func:`step_plan`), or no motion, a stop or the goal (:func:`stop_plan`); each carries the
landmarks to observe from where it ends (3.3,
:meth:`~viewplan_ros.planning.landmarks.LandmarkPlanner.select`), the pan command that turns the
head to them and the reason in words. :func:`look_elsewhere` turns a stop's head to landmarks
other than those the stops before it looked at
(:meth:`~viewplan_ros.planning.viewpoint.ViewpointPlanner.plan`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from viewplan_ros.core.motion import worst_positions
from viewplan_ros.core.types import FloatArray
from viewplan_ros.planning.landmarks import LandmarkChoice

if TYPE_CHECKING:
    from viewplan_ros.planning.search import Evaluation
    from viewplan_ros.planning.viewpoint import ViewpointPlanner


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


def pan_increment(choice: LandmarkChoice, phi: float) -> float:
    """The pan command that turns the head from ``phi`` to ``choice``'s direction (none
    without landmarks: the head keeps its direction)."""
    return 0.0 if choice.pan is None else choice.pan - phi


def step_plan(
    planner: ViewpointPlanner,
    x: FloatArray,
    res: Evaluation,
    i: int,
    recovery: bool = False,
    reason: str | None = None,
) -> Plan:
    """The step to candidate ``i`` of the evaluation ``res`` from ``x``, with the landmarks
    to observe from its predicted viewpoint (3.3) and the reason in words (``reason``
    replaces it; ``recovery``: a recovery turn)."""
    reach = res.reach
    mean = np.array(res.mean[i], dtype=float)
    cov_v = np.array(res.cov[i], dtype=float)
    choice = planner.landmarks.select(mean, cov_v)
    psi = pan_increment(choice, float(x[3]))
    mean[3] = float(x[3]) + psi
    worst = np.array([res.left[i], res.right[i]], dtype=float)
    s = float(reach.s[i])
    goal = bool(reach.u[i] >= planner.table.length - 1e-9)  # on the goal or past it, in tolerance
    why = 'safe step to the goal' if goal else 'farthest safe step'
    if s < planner.s_max - 1e-9 and not goal:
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


def stop_plan(
    planner: ViewpointPlanner, x: FloatArray, cov: FloatArray, status: str, reason: str
) -> Plan:
    """A plan without motion (``status`` 'stop' or 'goal') at the estimate ``(x, cov)``,
    with its worst positions and the landmarks to observe from where the robot stands."""
    choice = planner.landmarks.select(x, cov)
    psi = pan_increment(choice, float(x[3]))
    view = np.array(x, dtype=float)
    view[3] += psi
    table = planner.table
    u = table.project(x)
    tan = float(np.interp(u, table.u, table.tan))
    wl, wr = worst_positions(view[:2], cov[:2, :2], tan, planner.config.k_sigma)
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


def look_elsewhere(
    planner: ViewpointPlanner, plan: Plan, x: FloatArray, cov: FloatArray, tried: frozenset[int]
) -> Plan | None:
    """The stop ``plan`` from the estimate ``(x, cov)`` with the head turned to landmarks other
    than ``tried`` (those the stops in a row so far looked at); None when no other landmark is
    in view (see :meth:`~viewplan_ros.planning.viewpoint.ViewpointPlanner.plan`)."""
    x = np.asarray(x, dtype=float)
    choice = planner.landmarks.select(x, np.asarray(cov, dtype=float), tried)
    if not choice.ids:
        return None
    psi = pan_increment(choice, float(x[3]))
    view = np.array(plan.viewpoint, dtype=float)
    view[3] = float(x[3]) + psi
    return dataclasses.replace(
        plan,
        pan_increment=float(psi),
        viewpoint=view,
        landmarks=choice.ids,
        landmark_choice=choice,
        reason=f'{plan.reason}; landmarks (others than the last stops): {choice.reason}',
    )

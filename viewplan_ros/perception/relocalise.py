"""Step 9 of the detector, beyond the paper: re-localisation when every search found nothing.

After a sharp turn the truth can lie 3-4 sigma from the predicted heading. The windows of
Eq. (14) are then centred on the wrong edges, and the wide search of step 8 does not help
much: five sigma of heading is 30-45 deg, where the linearisation of Eq. (14) means nothing and
the landmarks predicted in view are not the ones in view. Nothing is associated, the
prediction does not improve, and the robot stops and looks again with the same prior until it
is declared stuck.

The prior is split along its heading (:func:`heading_slices`): the Gaussian conditioned on a
heading ``k`` sigma from the predicted one, each slice with a small heading spread. Each slice
is searched as a prior of its own, where its windows are narrow and the landmarks predicted in
view are the right ones when the slice holds the truth. A slice whose search associates a
landmark pair gives a pose hypothesis (with ``min_support`` other landmarks confirming it;
none by default). The hypotheses of all slices must agree (chi-square on ``[x, y, rho]``
within ``agree_chi2``): two that disagree are two explanations of the same image, and nothing
is associated. The agreed pose, with its covariance, is then searched once more as the prior,
so that every landmark in view is searched and reported by the ordinary rules of steps 1-7.

Why a pair alone: the views this step exists for are the ones after a turn, and there two
landmarks in view at any pan are common (doorway_turn's second turn, the crates of
gap_field). Asking for a third left them unassociated until the robot was declared stuck
(rendered perception, seed 0: doorway_turn runs 33, 184, 263 and 286, gap_field run 284;
each reaches the goal with a pair alone; docs/evaluation.md has the 1000-run table). Where
some slice's pair has support, only the supported pairs count, so an unsupported pair in
another slice (an edge taken for a landmark) does not make a supported hypothesis ambiguous.
The slices' agreement is one check. The localizer is the other: it judges
the result as any other batch, fusing landmarks its gate rejects only under the input-box prior
(two landmarks, jointly compatible) or when three or more are jointly compatible
(``ekf.CONFIRMED_LANDMARKS``).

Plain numpy; imports no rclpy.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol, TypeVar

import numpy as np

from viewplan_ros.core.angles import wrap_angle
from viewplan_ros.core.chi2 import CHI2_3SIGMA_3DOF
from viewplan_ros.core.types import FloatArray

# heading index of the 4-state [x, y, theta, phi]
_THETA = 2


class PairResult(Protocol):
    """What :func:`relocalise` reads of a search's result (a ``DetectionResult``)."""

    mode: str
    support: int
    implied_pose: FloatArray | None
    implied_cov: FloatArray | None


R = TypeVar('R', bound=PairResult)


@dataclass(frozen=True)
class RelocaliseParams:
    """``offsets``: the slices' headings, in standard deviations of the predicted heading from
    it; ``spread``: each slice's heading standard deviation, as a fraction of the predicted
    one (with ``offsets`` 1.5 apart and ``spread`` 0.75 the 3-sigma windows of neighbouring
    slices overlap by half); ``min_support``: landmarks beyond the pair a slice's hypothesis
    needs (0: the pair alone, see the module text); ``agree_chi2``: how far two slices'
    hypotheses may be apart ([x, y, rho], their covariances summed)."""

    offsets: tuple[float, ...] = (-4.5, -3.0, -1.5, 0.0, 1.5, 3.0, 4.5)
    spread: float = 0.75
    min_support: int = 0
    agree_chi2: float = CHI2_3SIGMA_3DOF


def heading_slices(
    x: FloatArray, cov: FloatArray, offsets: Sequence[float], spread: float
) -> list[tuple[FloatArray, FloatArray]]:
    """The Gaussian ``(x, cov)`` (4-state) conditioned on headings ``offsets`` standard
    deviations from ``x``'s, each with a heading standard deviation ``spread`` times ``x``'s.

    With ``b = cov[:, theta] / cov[theta, theta]`` the regression of the state on the
    heading, the slice at heading offset ``d`` has mean ``x + b d`` and covariance
    ``cov - cov[:, theta] cov[theta, :] / cov[theta, theta] + s^2 b b^T`` (the conditional
    covariance plus the slice's own heading spread ``s`` carried through ``b``); offset 0
    with spread 1 is the prior itself. Empty when the heading has no variance.
    """
    x = np.asarray(x, dtype=float)
    cov = np.asarray(cov, dtype=float)
    var = float(cov[_THETA, _THETA])
    if not var > 0.0:
        return []
    sigma = math.sqrt(var)
    b = cov[:, _THETA] / var
    base = cov - np.outer(cov[:, _THETA], cov[_THETA, :]) / var
    spread_cov = (spread * sigma) ** 2 * np.outer(b, b)
    return [(x + b * (k * sigma), base + spread_cov) for k in offsets]


def state_from_camera(
    pose: FloatArray, pose_cov: FloatArray, pan: float
) -> tuple[FloatArray, FloatArray]:
    """The 4-state ``[x, y, theta, phi]`` and its covariance from a camera pose ``[x, y, rho]``
    (``rho = theta + phi - pi/2``, Eq. 9) at the known pan ``phi``."""
    x = np.array([pose[0], pose[1], wrap_angle(float(pose[2]) - pan + math.pi / 2), pan])
    cov = np.zeros((4, 4))
    cov[:3, :3] = pose_cov
    return x, cov


def _disagree(a: PairResult, b: PairResult, chi2: float) -> bool:
    assert a.implied_pose is not None and b.implied_pose is not None
    assert a.implied_cov is not None and b.implied_cov is not None
    d = np.asarray(b.implied_pose - a.implied_pose, dtype=float)
    d[2] = wrap_angle(float(d[2]))
    return float(d @ np.linalg.solve(a.implied_cov + b.implied_cov, d)) > chi2


def relocalise(
    search: Callable[[FloatArray, FloatArray], R],
    x: FloatArray,
    cov: FloatArray,
    params: RelocaliseParams,
) -> tuple[R | None, int]:
    """Search the heading slices of ``(x, cov)`` with ``search(x_slice, cov_slice)`` (steps 1-7
    at that prior), then from the pose they agree on; see the module docstring.

    Returns the last search's result when it associates a pair (None otherwise) and how many
    times slices disagreed (0 or 1; counted ``ambiguous`` by the caller).
    """
    found: list[tuple[float, R]] = []
    for k, (xs, cs) in zip(
        params.offsets, heading_slices(x, cov, params.offsets, params.spread), strict=True
    ):
        r = search(xs, cs)
        if r.mode == 'pair' and r.support >= params.min_support and r.implied_pose is not None:
            found.append((k, r))
    if not found:
        return None, 0
    # a pair alone counts only where no slice's pair has support: a supported hypothesis is
    # not made ambiguous by an unsupported one (an edge taken for a landmark in another slice)
    supported = [kr for kr in found if kr[1].support >= 1]
    if supported:
        found = supported
    # the most support, then the slice nearest the prediction
    best = max(found, key=lambda kr: (kr[1].support, -abs(kr[0])))[1]
    if any(_disagree(best, r, params.agree_chi2) for _, r in found):
        return None, 1
    assert best.implied_pose is not None and best.implied_cov is not None
    x2, c2 = state_from_camera(best.implied_pose, best.implied_cov, float(x[3]))
    again = search(x2, c2)
    if again.mode != 'pair':
        return None, 0
    return again, 0

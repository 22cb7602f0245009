"""The worst positions (3.2.1) and the end rings of many predicted steps at once.

A step's predicted spread has two sources, bounded apart (:mod:`viewplan_ros.planning.viewpoint`,
"k"): the prior's Gaussian error ``F_X Sigma F_X^T`` of Eq. (3) by its k-sigma ellipse, and the
step's truncated input error by the exact Eq. (1) image of its box
(:func:`viewplan_ros.core.motion_batch.predict_checks`). A worst position is the extreme point
of their Minkowski sum across the trajectory (:func:`worst_positions`), the end ring its support
points in the 16 directions of :data:`RING` (:func:`end_rings`). Without truncation the plain
k-sigma ellipse of the whole Eq. (3) covariance is used. The test oracle
(test/unit/planning/planner_oracle.py) computes the same bounds with einsums, candidate by
candidate.
"""

from __future__ import annotations

import math

import numpy as np

from viewplan_ros.core.motion_batch import CheckPrediction
from viewplan_ros.core.types import FloatArray

# points of the k-sigma ellipse ring of a step's end (16 and the closing point), and their
# directions
RING = np.linspace(0.0, 2.0 * np.pi, 17)
RING_DIRS = np.column_stack([np.cos(RING), np.sin(RING)])


def support_across(
    prior_xy: FloatArray, box_xy: FloatArray | None, nrm: FloatArray, k: float
) -> tuple[FloatArray, FloatArray]:
    """Offsets (n, 2) of the worst positions along the unit directions ``nrm`` (n, 2) and along
    ``-nrm`` (3.2.1; module docstring): the point of the prior's k-sigma ellipse
    (``prior_xy`` (n, 2, 2)) farthest along ``n``, ``k P n / sqrt(n^T P n)``, plus the input
    box's reach along ``n`` (``box_xy`` (n, m, 2), the input box of
    :func:`~viewplan_ros.core.motion_batch.predict_parts`; ``None``: no box) put along ``n``
    itself: the same reach, without the box corner's shift along the trajectory (the travel
    error's whole 3 sigma, 0.3 m for a 1 m step, for a heading a degree off the tangent). Both
    sides at once: the prior's offset is odd in ``n``, and the box's reach along ``-n`` is
    minus its smallest projection on ``n``. Written out elementwise (2-vectors; the test
    oracle's ``box_support`` is the einsum form)."""
    n0, n1 = nrm[:, 0:1], nrm[:, 1:2]
    sn = prior_xy[:, :, 0] * n0 + prior_xy[:, :, 1] * n1  # P n
    spread = np.sqrt(np.maximum(n0[:, 0] * sn[:, 0] + n1[:, 0] * sn[:, 1], 0.0))
    pos = spread > 0.0
    off = np.where(pos[:, None], k * sn / np.where(pos, spread, 1.0)[:, None], 0.0)
    if box_xy is None:
        return off, -off
    proj = n0 * box_xy[:, :, 0] + n1 * box_xy[:, :, 1]  # (n, m)
    return off + proj.max(axis=1)[:, None] * nrm, proj.min(axis=1)[:, None] * nrm - off


def worst_positions(
    p: CheckPrediction, tan: FloatArray, k: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Left and right worst positions (n, 2) and the outmost heading offsets (n,) [rad] of
    the predictions ``p`` (:func:`~viewplan_ros.core.motion_batch.predict_checks`) at the
    trajectory tangents ``tan``: the prior's k-sigma ellipse plus the input box, both sides
    from one prior spread."""
    nrm = np.empty((len(tan), 2))
    nrm[:, 0] = -np.sin(tan)
    nrm[:, 1] = np.cos(tan)
    off_l, off_r = support_across(p.prior, p.box, nrm, k)
    var = p.var_theta
    dth: float | FloatArray
    if isinstance(var, float):  # one prior for all (predict_checks): scalar arithmetic
        dth = k * math.sqrt(max(var, 0.0))
    else:
        dth = k * np.sqrt(np.maximum(var, 0.0))
    if p.box_theta is not None:
        dth = dth + np.abs(p.box_theta).max(axis=1)
    mean_xy = p.mean[:, :2]
    if isinstance(dth, float):  # a shared prior without an input box: one offset for all
        return mean_xy + off_l, mean_xy + off_r, np.full(len(tan), dth)
    return mean_xy + off_l, mean_xy + off_r, dth


def end_rings(p: CheckPrediction, k: float) -> FloatArray:
    """Closed polylines (n, 17, 2) around the end of each step of ``p``
    (:func:`~viewplan_ros.core.motion_batch.predict_checks`): the k-sigma ellipse, or with
    truncated input noise the support points of the prior's k-sigma ellipse plus the input box
    in the directions of :data:`RING`, all candidates and directions in one broadcast."""
    if p.box is None:
        return ellipse_rings(p.mean[:, :2], p.prior, k)
    u0, u1 = RING_DIRS[:, 0], RING_DIRS[:, 1]  # (m,)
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


def ellipse_rings(mean_xy: FloatArray, cov_xy: FloatArray, k: float) -> FloatArray:
    """Closed polylines (n, 17, 2) on the k-sigma ellipses of the (n, 2, 2) ``cov_xy`` around
    ``mean_xy`` (n, 2): ``mean + k L [cos t, sin t]`` with ``L`` the Cholesky factor."""
    a = cov_xy[:, 0, 0]
    b = cov_xy[:, 0, 1]
    c = cov_xy[:, 1, 1]
    l11 = np.sqrt(np.clip(a, 0.0, None))
    l21 = np.where(l11 > 0.0, b / np.where(l11 > 0.0, l11, 1.0), 0.0)
    l22 = np.sqrt(np.clip(c - l21 * l21, 0.0, None))
    cu, su = np.cos(RING)[None, :], np.sin(RING)[None, :]
    ox = k * l11[:, None] * cu
    oy = k * (l21[:, None] * cu + l22[:, None] * su)
    return np.stack([mean_xy[:, 0:1] + ox, mean_xy[:, 1:2] + oy], axis=-1)


def lateral_3sigma(cov_xy: FloatArray, direction: FloatArray) -> FloatArray:
    """3-sigma position errors [m] across the directions ``direction`` (n,) of the (n, 2, 2)
    covariances (along the normal of the trajectory)."""
    nx, ny = -np.sin(direction), np.cos(direction)
    var = cov_xy[:, 0, 0] * nx * nx + 2.0 * cov_xy[:, 0, 1] * nx * ny + cov_xy[:, 1, 1] * ny * ny
    return 3.0 * np.sqrt(np.clip(var, 0.0, None))

"""The motion model of section 2.1 for many inputs at once: Eq. (1) and Eq. (3) with Eq. (4).

:mod:`viewplan_ros.core.motion` is the scalar reference (one state, one input:
:func:`~viewplan_ros.core.motion.motion_model`, :func:`~viewplan_ros.core.motion.jacobians`,
:func:`~viewplan_ros.core.motion.predict`); the planner evaluates every candidate step of a cycle
at once, so it needs the same equations over arrays of inputs ``[s_i, lambda_i, 0]`` from one
state. This module holds them, with the Jacobians of Eq. (2) unrolled elementwise (no
n x 4 x 4 products where a closed form is shorter):

* :func:`arc_points`, :func:`arc_means`: Eq. (1) in the chord form, along and at the end of arcs;
* :func:`predict_many`, :func:`predict_with_prior`: Eq. (1) and Eq. (3) with Eq. (4);
* :func:`predict_parts`, :func:`input_box`, :func:`arc_box`: Eq. (3)'s two sources of spread kept
  apart, the prior's ``F_X Sigma F_X^T`` and the exact Eq. (1) image of the truncated input box
  (docs/planning.md, "k");
* :func:`box_covariance`, :func:`predict_with_box`: the localizer's use of that image, what
  its prior needs beyond Eq. (3) to hold the whole box;
* :func:`predict_checks` (:class:`CheckPrediction`): what the planner's checks need of
  :func:`predict_parts`, without the full covariance;
* :func:`cov_one`, :class:`CovarianceAt`: Eq. (3) for one input in closed form, and lazily for
  the candidate the plan chooses.

``test/unit/core/test_motion_batch.py`` checks each against the scalar functions of
:mod:`viewplan_ros.core.motion` (to 1e-12).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from viewplan_ros.core.motion import MotionNoise, input_jacobian, predict, sinc
from viewplan_ros.core.types import FloatArray

_SERIES = 1e-3
_EPS = float(np.finfo(float).eps)


def sinc_many(u: FloatArray) -> FloatArray:
    """``sin(u) / u``: :func:`numpy.sinc` of ``u / pi``, its operations inlined (it is called
    on every array of the motion model)."""
    y = np.pi * (np.asarray(u, dtype=float) / np.pi)
    y = np.where(y, y, _EPS)
    return np.sin(y) / y


def dsinc_many(u: FloatArray) -> FloatArray:
    """The derivative of :func:`sinc_many`, with its series below ``1e-3`` (as
    :func:`viewplan_ros.core.motion.dsinc`): the Jacobians of Eq. (2) use it."""
    u = np.asarray(u, dtype=float)
    small = np.abs(u) < _SERIES
    us = np.where(small, 1.0, u)
    out = (us * np.cos(us) - np.sin(us)) / (us * us)
    return np.where(small, -u / 3.0 + u**3 / 30.0, out)


def arc_points(
    starts: FloatArray, steering: FloatArray, s: FloatArray, fractions: FloatArray, d: float
) -> FloatArray:
    """Front-wheel positions (m, n, 2) after ``fractions * s`` of travel on each constant-steering
    arc (Eq. 1, chord form) from the poses ``starts`` (m, 3) = ``[x, y, theta]``."""
    st = np.asarray(starts, dtype=float).reshape(-1, 3)
    travel = np.asarray(s, dtype=float)[:, None] * np.asarray(fractions, dtype=float)[None, :]
    lam = np.asarray(steering, dtype=float)[:, None]
    z = travel * np.sin(lam) / d
    chord = travel * sinc_many(0.5 * z)
    alpha = st[:, 2:3] + lam + 0.5 * z
    out = np.empty((*chord.shape, 2))
    out[..., 0] = st[:, 0:1] + chord * np.cos(alpha)
    out[..., 1] = st[:, 1:2] + chord * np.sin(alpha)
    return out


def predict_many(
    x: FloatArray,
    cov: FloatArray,
    s: FloatArray,
    steering: FloatArray,
    d: float,
    noise: MotionNoise,
) -> tuple[FloatArray, FloatArray]:
    """:func:`viewplan_ros.core.motion.predict` (Eq. 1, 3, 4) for n inputs ``[s_i, lambda_i, 0]``
    from one state: means (n, 4) and covariances (n, 4, 4)."""
    mean, out, _ = predict_with_prior(x, cov, s, steering, d, noise)
    return mean, out


def arc_means(
    x: FloatArray, s: FloatArray, lam: FloatArray, d: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Eq. (1) in the chord form for n inputs ``[s_i, lambda_i]`` from one state: the means
    (n, 4), and of each arc ``zeta / 2``, ``sinc(zeta / 2)``, the chord and the cosine and sine
    of its direction (what the Jacobians of :func:`predict_with_prior` and the spreads of
    :func:`predict_checks` reuse)."""
    z = s * np.sin(lam) / d  # zeta
    half = 0.5 * z
    g = sinc_many(half)
    chord = s * g
    alpha = x[2] + lam + half
    ca, sa = np.cos(alpha), np.sin(alpha)
    mean = np.empty((s.size, 4))
    mean[:, 0] = x[0] + chord * ca
    mean[:, 1] = x[1] + chord * sa
    mean[:, 2] = x[2] + z
    mean[:, 3] = x[3]
    return mean, half, g, chord, ca, sa


def predict_with_prior(
    x: FloatArray,
    cov: FloatArray,
    s: FloatArray,
    steering: FloatArray,
    d: float,
    noise: MotionNoise,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`predict_many` and the prior's part ``F_X Sigma F_X^T`` (n, 4, 4)."""
    s = np.asarray(s, dtype=float)
    lam = np.asarray(steering, dtype=float)
    mean, half, g, chord, ca, sa = arc_means(x, s, lam, d)
    dg = dsinc_many(half)
    dz_ds = np.sin(lam) / d
    dz_dlam = s * np.cos(lam) / d
    dc_ds = g + s * dg * 0.5 * dz_ds
    dc_dlam = s * dg * 0.5 * dz_dlam
    da_ds = 0.5 * dz_ds
    da_dlam = 1.0 + 0.5 * dz_dlam
    n = s.size
    fx = np.zeros((n, 4, 4))
    fx[:, 0, 0] = fx[:, 1, 1] = fx[:, 2, 2] = fx[:, 3, 3] = 1.0
    fx[:, 0, 2] = -chord * sa
    fx[:, 1, 2] = chord * ca
    fu = np.zeros((n, 4, 3))
    fu[:, 0, 0] = dc_ds * ca - chord * sa * da_ds
    fu[:, 1, 0] = dc_ds * sa + chord * ca * da_ds
    fu[:, 0, 1] = dc_dlam * ca - chord * sa * da_dlam
    fu[:, 1, 1] = dc_dlam * sa + chord * ca * da_dlam
    fu[:, 2, 0] = dz_ds
    fu[:, 2, 1] = dz_dlam
    fu[:, 3, 2] = 1.0
    var = np.array([0.0, noise.sigma_lambda**2, noise.sigma_psi**2])
    sig_u = np.zeros((n, 3, 3))
    sig_u[:, 1, 1], sig_u[:, 2, 2] = var[1], var[2]
    sig_u[:, 0, 0] = noise.sigma_s**2 * np.abs(s) / noise.s_max  # Eq. (4)
    fxt = np.transpose(fx, (0, 2, 1))
    fu_s = fu * np.stack([sig_u[:, 0, 0], sig_u[:, 1, 1], sig_u[:, 2, 2]], axis=-1)[:, None, :]
    pxx = np.matmul(np.matmul(fx, cov), fxt)
    out = pxx + np.matmul(fu_s, np.transpose(fu, (0, 2, 1)))
    out = 0.5 * (out + np.transpose(out, (0, 2, 1)))  # Eq. (3)
    return mean, out, pxx


# the input-box points of predict_parts, in units of the truncation: corners, edge midpoints
BOX = np.array([[-1, -1], [-1, 1], [1, -1], [1, 1], [-1, 0], [1, 0], [0, -1], [0, 1]], dtype=float)


# the box points and the input itself (zero error), for predict_checks
BOX_AND_INPUT = np.vstack([BOX, [[0.0, 0.0]]])


def predict_parts(
    x: FloatArray,
    cov: FloatArray,
    s: FloatArray,
    steering: FloatArray,
    d: float,
    noise: MotionNoise,
    t: float | None = 3.0,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """:func:`predict_many` and the two sources of its Eq. (3) spread, kept apart: means (n, 4),
    covariances (n, 4, 4), the prior's part ``F_X Sigma F_X^T`` (n, 3, 3) on ``(x, y, theta)``,
    and the displacements (n, 8, 3) of ``(x, y, theta)`` by Eq. (1) itself (not linearised)
    when the travel and steering errors sit at the corners and edge midpoints of the box
    ``|e| <= t`` sigmas (the pan increment moves none of them). Exact Eq. (1) matters: at a
    corner of the box the travel and steering errors multiply (a 0.1 m step with 3 sigma of
    both ends 18 mm farther across than the linearised corner). ``t = None`` (untruncated
    input noise): no box, displacements (n, 0, 3)."""
    mean, out, pxx = predict_with_prior(x, cov, s, steering, d, noise)
    prior = pxx[:, :3, :3]
    if t is None:
        return mean, out, prior, np.zeros((len(mean), 0, 3))
    s, lam = np.asarray(s, dtype=float), np.asarray(steering, dtype=float)
    box = input_box(x, mean, s, lam, d, noise, t)
    return mean, out, prior, box


def input_box(
    x: FloatArray,
    mean: FloatArray,
    s: FloatArray,
    lam: FloatArray,
    d: float,
    noise: MotionNoise,
    t: float,
) -> FloatArray:
    """Displacements (n, 8, 3) of ``(x, y, theta)`` from the means (n, 4) by Eq. (1) itself
    when the travel and steering errors of the inputs ``[s_i, lambda_i]`` sit at the points
    :data:`BOX` of the box ``|e| <= t`` sigmas (see :func:`predict_parts`)."""
    px, py, z_c, _, _, _ = arc_box(x, s, lam, d, noise, t)
    return input_box_from(px, py, z_c, x, mean)


def input_box_from(
    px: FloatArray, py: FloatArray, z_c: FloatArray, x: FloatArray, mean: FloatArray
) -> FloatArray:
    """:func:`input_box` from :func:`arc_box`'s box columns and the means."""
    box = np.empty((len(mean), len(BOX), 3))
    box[:, :, 0] = px[:, :-1] - mean[:, 0:1]
    box[:, :, 1] = py[:, :-1] - mean[:, 1:2]
    box[:, :, 2] = z_c[:, :-1] - (mean[:, 2] - x[2])[:, None]
    return box


def arc_box(
    x: FloatArray, s: FloatArray, lam: FloatArray, d: float, noise: MotionNoise, t: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Eq. (1) in the chord form at the input-box points and, in the last column, at the input
    itself (:data:`BOX_AND_INPUT`) for n inputs ``[s_i, lambda_i]`` from one state: the front
    positions ``x``, ``y`` and the heading changes (n, 9) each, and of the input itself the
    chord and the cosine and sine of its direction (n,). The last column is the same numbers as
    :func:`arc_means` (the same operations on the same operands: a zero error leaves the input
    as it is)."""
    sig_s = noise.sigma_s * np.sqrt(np.abs(s) / noise.s_max)
    s_c = s[:, None] + t * BOX_AND_INPUT[None, :, 0] * sig_s[:, None]
    lam_c = lam[:, None] + t * BOX_AND_INPUT[None, :, 1] * noise.sigma_lambda
    z_c = s_c * np.sin(lam_c) / d
    chord_c = s_c * sinc_many(0.5 * z_c)
    alpha_c = x[2] + lam_c + 0.5 * z_c
    cos_c, sin_c = np.cos(alpha_c), np.sin(alpha_c)
    px = x[0] + chord_c * cos_c
    py = x[1] + chord_c * sin_c
    return px, py, z_c, chord_c[:, -1], cos_c[:, -1], sin_c[:, -1]


# the growths of box_covariance's residual covariance tried, smallest first
_BOX_GROWTHS = np.concatenate([[0.0], np.logspace(-2.0, 4.0, 61)])


def box_covariance(
    x: FloatArray,
    u: FloatArray,
    d: float,
    noise: MotionNoise,
    cov_next: FloatArray,
    t: float,
) -> FloatArray:
    """What to add to ``cov_next``, the prediction of Eq. (3) through ``u = [s, lambda, psi]``,
    so that no point of the input box lies farther from the prediction, in its Mahalanobis
    distance, than Eq. (3)'s linearisation puts the farthest (4x4, zero on the pan).

    The points are :data:`BOX`, the corners and edge midpoints of the box ``|e| <= t`` sigmas
    of the travel and steering errors (:func:`sample_input` truncates there, and the planner's
    worst case is the same box, :func:`input_box`). Each is carried through Eq. (1), ``D``,
    and through the linearisation ``dF/dU``, ``D_lin``; the addition is ``g R``, with ``R`` the
    second moment of the residuals ``D - D_lin`` and ``g`` the smallest growth of a log grid at
    which every point's squared distance is at most the largest linear one, or ``t^2`` (the
    box's own sigmas: well inside the detector's and the filter's gates) if that is larger.
    Zero where the motion is linear enough, or the prior wide enough.

    Why: on a short step the travel error is a large part of the step (its sigma grows with
    the square root of ``s``), and the product of travel and steering errors turns the body
    and moves it sideways by as much as one sigma of Eq. (3) near the box's corners. With a
    well-known state that put the truth at a squared distance of 22.6 where the linearisation
    says 12.0 (lab_13m, rendered perception, seed 0, run 380: a 0.35 m step at 2.3 and -2.6
    sigma), beyond the detector's 3-sigma windows and the localizer's gate.
    """
    out = np.zeros((4, 4))
    s, lam = float(u[0]), float(u[1])
    if s == 0.0:
        return out
    mean = arc_means(x, np.array([s]), np.array([lam]), d)[0]
    moved = input_box(x, mean, np.array([s]), np.array([lam]), d, noise, t)[0]  # (8, 3)
    # the box's sigmas as arc_box draws its points
    std = np.array([noise.sigma_s * math.sqrt(abs(s) / noise.s_max), noise.sigma_lambda])
    fu = input_jacobian(float(x[2]), s, lam, d)
    lin = (t * BOX * std) @ fu[:3, :2].T
    c3 = cov_next[:3, :3]
    chol = np.linalg.cholesky(c3)
    a = np.linalg.solve(chol, moved.T).T  # whitened
    b = np.linalg.solve(chol, lin.T).T
    target = max(float(np.max(np.einsum('ni,ni->n', b, b))), t * t)
    lam_r, vec = np.linalg.eigh((a - b).T @ (a - b) / len(a))
    proj2 = (a @ vec) ** 2
    d2 = np.einsum('ni,gi->gn', proj2, 1.0 / (1.0 + _BOX_GROWTHS[:, None] * lam_r[None, :]))
    ok = np.flatnonzero(np.all(d2 <= target, axis=1))
    g = float(_BOX_GROWTHS[ok[0]] if len(ok) else _BOX_GROWTHS[-1])
    if g > 0.0:
        r = moved - lin
        out[:3, :3] = g * (r.T @ r) / len(r)
    return out


def predict_with_box(
    x: FloatArray,
    cov: FloatArray,
    u: FloatArray,
    d: float,
    noise: MotionNoise,
    second_order: bool,
    t: float | None,
) -> tuple[FloatArray, FloatArray, FloatArray | None]:
    """:func:`viewplan_ros.core.motion.predict` and the prediction's :func:`box_covariance`
    (None without a box ``t``, or for a stop, which the input box does not move)."""
    x_next, cov_next, source = predict_with_box_source(x, cov, u, d, noise, second_order, t)
    return x_next, cov_next, None if source is None else source()


def predict_with_box_source(
    x: FloatArray,
    cov: FloatArray,
    u: FloatArray,
    d: float,
    noise: MotionNoise,
    second_order: bool,
    t: float | None,
) -> tuple[FloatArray, FloatArray, Callable[[], FloatArray] | None]:
    """:func:`predict_with_box` with the :func:`box_covariance` left to compute: a function of
    no arguments that returns it (on copies of the inputs), for a caller that needs it only
    sometimes (the localizer: only for a batch the gate rejects)."""
    x_next, cov_next = predict(x, cov, u, d, noise, second_order)
    if t is None or u[0] == 0.0:
        return x_next, cov_next, None
    source = functools.partial(
        box_covariance,
        np.array(x, dtype=float),
        np.array(u, dtype=float),
        d,
        noise,
        np.array(cov_next, dtype=float),
        float(t),
    )
    return x_next, cov_next, source


@dataclass(frozen=True)
class CheckPrediction:
    """What the planner's checks use of :func:`predict_parts` for n inputs from one state
    (:func:`predict_checks`): the means (n, 4) of Eq. (1), the prior's part of Eq. (3) on
    ``(x, y)`` (n, 2, 2) and its heading variance, and the input box's image ``(dx, dy)``
    (n, 8, 2) and ``dtheta`` (n, 8) (:func:`predict_parts`). Without truncation
    (``box is None``) ``prior`` is the whole Eq. (3) covariance on ``(x, y)``, ``var_theta``
    its heading variance (n,), and ``cov`` the whole covariance (n, 4, 4)."""

    mean: FloatArray
    prior: FloatArray
    var_theta: FloatArray | float
    box: FloatArray | None
    box_theta: FloatArray | None
    cov: FloatArray | None = None

    def take(self, idx: NDArray[np.int_]) -> CheckPrediction:
        """The predictions of the inputs ``idx``."""
        var = self.var_theta  # one prior for all (a float), or one per input
        return CheckPrediction(
            self.mean[idx],
            self.prior[idx],
            var if isinstance(var, float) else var[idx],
            None if self.box is None else self.box[idx],
            None if self.box_theta is None else self.box_theta[idx],
            None if self.cov is None else self.cov[idx],
        )


def predict_checks(
    x: FloatArray,
    cov: FloatArray,
    s: FloatArray,
    steering: FloatArray,
    d: float,
    noise: MotionNoise,
    t: float | None,
) -> CheckPrediction:
    """:func:`predict_parts` without the full covariance (the checks of all candidates need
    only the means, the prior's spread on ``(x, y, theta)`` and the input box).

    ``F_X = I + v e_theta^T`` with ``v = (-c sin(alpha), c cos(alpha), 0, 0)`` (Eq. 2, ``c``
    the chord, ``alpha`` its direction), so the prior's part of Eq. (3) is, elementwise,
    ``(F_X Sigma F_X^T)_ij = (Sigma_ij + v_i Sigma_thetaj) + v_j (Sigma_itheta + v_i
    Sigma_thetatheta)`` on ``(x, y)`` and ``Sigma_thetatheta`` on the heading: no n x 4 x 4
    products. The box is :func:`predict_parts`'s (:func:`input_box`), computed in one pass
    with the means."""
    s = np.asarray(s, dtype=float)
    lam = np.asarray(steering, dtype=float)
    if t is None:
        mean, out, _ = predict_with_prior(x, cov, s, lam, d, noise)
        return CheckPrediction(mean, out[:, :2, :2], out[:, 2, 2], None, None, out)
    # Eq. (1) at the box points and at the input itself (the mean) in one pass
    px, py, z_c, chord, ca, sa = arc_box(x, s, lam, d, noise, t)
    n = s.size
    mean = np.empty((n, 4))
    mean[:, 0] = px[:, -1]
    mean[:, 1] = py[:, -1]
    mean[:, 2] = x[2] + z_c[:, -1]
    mean[:, 3] = x[3]
    c = np.asarray(cov, dtype=float)
    c00, c01, c02 = float(c[0, 0]), float(c[0, 1]), float(c[0, 2])
    c10, c11, c12 = float(c[1, 0]), float(c[1, 1]), float(c[1, 2])
    c20, c21, c22 = float(c[2, 0]), float(c[2, 1]), float(c[2, 2])
    va, vb = -chord * sa, chord * ca  # F_X[0, 2], F_X[1, 2]
    r0 = c02 + va * c22  # (F_X Sigma)[0, 2], [1, 2]
    r1 = c12 + vb * c22
    prior = np.empty((n, 2, 2))
    prior[:, 0, 0] = (c00 + va * c20) + va * r0
    prior[:, 0, 1] = (c01 + va * c21) + vb * r0
    prior[:, 1, 0] = (c10 + vb * c20) + va * r1
    prior[:, 1, 1] = (c11 + vb * c21) + vb * r1
    box = input_box_from(px, py, z_c, x, mean)  # the input box of predict_parts
    return CheckPrediction(mean, prior, c22, box[:, :, :2], box[:, :, 2])


class CovarianceAt:
    """The Eq. (3) covariances (4 x 4) of one evaluation's candidates, computed when indexed
    (:func:`cov_one` for one, :func:`predict_many` for an index array): the checks of all
    candidates need only
    :func:`predict_checks`, the plan only the chosen candidate's covariance."""

    def __init__(
        self, x: FloatArray, cov: FloatArray, s: FloatArray, lam: FloatArray, d: float,
        noise: MotionNoise,
    ) -> None:  # fmt: skip
        self._args = (x, np.asarray(cov, dtype=float), s, lam, d, noise)

    def __getitem__(self, i: int | NDArray[np.int_]) -> FloatArray:
        x, cov, s, lam, d, noise = self._args
        if np.ndim(i):  # many (the landing test): vectorised
            return predict_with_prior(x, cov, s[i], lam[i], d, noise)[1]
        return cov_one(float(x[2]), cov, float(s[i]), float(lam[i]), d, noise)


def cov_one(
    theta: float, cov: FloatArray, s: float, lam: float, d: float, noise: MotionNoise
) -> FloatArray:
    """Eq. (3) with Eq. (4) for one input ``[s, lambda, 0]`` from a state of heading ``theta``
    and covariance ``cov``, in closed form: ``F_X = I + v e_theta^T`` with ``v = (-c sin alpha,
    c cos alpha, 0, 0)``, so ``F_X Sigma F_X^T = Sigma + v Sigma_theta^T + (Sigma_theta + v
    Sigma_thetatheta) v^T`` (``Sigma_theta`` the heading column), and ``F_U Sigma_U F_U^T =
    var_s f_s f_s^T + var_lambda f_l f_l^T + var_psi e_phi e_phi^T`` with ``f_s``, ``f_l`` the
    columns of Eq. (2) (:func:`viewplan_ros.core.motion.input_jacobian`)."""
    half = 0.5 * s * math.sin(lam) / d  # zeta / 2
    chord = s * sinc(half)
    alpha = theta + lam + half
    v = (-chord * math.sin(alpha), chord * math.cos(alpha), 0.0, 0.0)
    fu = input_jacobian(theta, s, lam, d).tolist()
    f_s, f_l = [r[0] for r in fu], [r[1] for r in fu]
    var_s = noise.sigma_s**2 * abs(s) / noise.s_max  # Eq. (4)
    var_l = noise.sigma_lambda**2
    # 4 x 4 in Python floats: the operations of the matrix expression
    # Sigma + v Sigma_theta^T + (Sigma_theta + v Sigma_thetatheta) v^T + F_U Sigma_U F_U^T,
    # element by element in its order (the same numbers; 17 us against 27 us a call)
    c = np.asarray(cov, dtype=float).tolist()
    w = [c[i][2] + v[i] * c[2][2] for i in range(4)]  # Sigma_theta + v Sigma_thetatheta
    out = [
        [
            ((c[i][j] + v[i] * c[2][j]) + w[i] * v[j])
            + (var_s * (f_s[i] * f_s[j]) + var_l * (f_l[i] * f_l[j]))
            for j in range(4)
        ]
        for i in range(4)
    ]
    out[3][3] += noise.sigma_psi**2
    return np.array([[0.5 * (out[i][j] + out[j][i]) for j in range(4)] for i in range(4)])

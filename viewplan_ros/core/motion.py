"""Motion model of the front-steering robot with a pan head, and its uncertainty (section 2.1).

State ``X = [x, y, theta, phi]``: position of the front wheel (the pan axis) in the map [m],
heading of the robot [rad], and viewing direction of the head *relative to the body* [rad]
(Eq. 9 rotates by ``theta + phi``). Input ``U = [s, lambda, psi]``: travel of the front wheel along
its arc [m], steering angle [rad], and pan increment [rad]. ``d`` is the wheelbase [m].

Eq. (1) divides by ``sin(lambda)`` and is singular at ``lambda = 0``. We use the chord form, which
is algebraically identical (``sin(A + zeta) - sin(A) = 2 cos(A + zeta/2) sin(zeta/2)``)::

    zeta  = s sin(lambda) / d                                    # rotation of the body
    x'    = x + s sinc(zeta/2) cos(theta + lambda + zeta/2)
    y'    = y + s sinc(zeta/2) sin(theta + lambda + zeta/2)
    theta'= theta + zeta
    phi'  = phi + psi

with ``sinc(u) = sin(u)/u`` (unnormalised). It is exact for every ``lambda`` and smooth through
``lambda = 0``, so a single set of analytic Jacobians serves the whole steering range.

Angles are kept continuous (not wrapped): the observation model only uses them inside sines and
cosines, and continuous angles keep the covariance algebra free of wrap-around discontinuities.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from viewplan_ros.core.types import FloatArray

STATE_DIM = 4
INPUT_DIM = 3

# Below this |u| the closed forms of sinc(u) and its derivative lose precision (cancellation in
# u cos u - sin u); the Taylor series to O(u^6) is exact to double precision there.
_SERIES_LIMIT = 1e-3


def sinc(u: float) -> float:
    """Unnormalised sinc, ``sin(u) / u``, with ``sinc(0) = 1``."""
    if abs(u) < _SERIES_LIMIT:
        u2 = u * u
        return 1.0 - u2 / 6.0 + u2 * u2 / 120.0
    return math.sin(u) / u


def dsinc(u: float) -> float:
    """Derivative of the unnormalised sinc, ``(u cos u - sin u) / u**2``."""
    if abs(u) < _SERIES_LIMIT:
        u2 = u * u
        return -u / 3.0 + u * u2 / 30.0
    return (u * math.cos(u) - math.sin(u)) / (u * u)


@dataclass(frozen=True)
class MotionNoise:
    """Control-error model of Eq. (4).

    ``sigma_s`` is the standard deviation of the travel error [m] for a step of ``s_max``; the
    variance grows in proportion to the step, ``sigma_s**2 * s / s_max`` (slippage accumulates
    with distance). ``sigma_lambda`` [rad] and ``sigma_psi`` [rad] are constant.
    """

    sigma_s: float
    sigma_lambda: float
    sigma_psi: float
    s_max: float

    def input_covariance(self, s: float) -> FloatArray:
        """Eq. (4): diagonal covariance of ``U = [s, lambda, psi]`` for a step of length s."""
        var_s = self.sigma_s**2 * abs(s) / self.s_max  # Eq. (4), sigma_s^2 proportional to s
        return np.diag([var_s, self.sigma_lambda**2, self.sigma_psi**2])


def zeta(s: float, steering: float, wheelbase: float) -> float:
    """Rotation of the body for travel s at steering angle lambda, ``s sin(lambda) / d`` [rad]."""
    rotation: float = s * np.sin(steering) / wheelbase  # np.float64, a float
    return rotation


def motion_model(x: FloatArray, u: FloatArray, wheelbase: float) -> FloatArray:
    """Eq. (1), ``X_{t+1} = F(X_t, U_t)``, in the chord form (see the module docstring)."""
    px, py, theta, phi = (float(v) for v in x)
    s, lam, psi = (float(v) for v in u)
    z = s * math.sin(lam) / wheelbase
    chord = s * sinc(0.5 * z)
    alpha = theta + lam + 0.5 * z  # direction of the chord
    return np.array(
        [px + chord * math.cos(alpha), py + chord * math.sin(alpha), theta + z, phi + psi]
    )


def jacobians(x: FloatArray, u: FloatArray, wheelbase: float) -> tuple[FloatArray, FloatArray]:
    """Eq. (2): ``(dF/dX, dF/dU)`` at ``(x, u)``.

    With ``c = s sinc(zeta/2)`` the chord length and ``alpha = theta + lambda + zeta/2`` its
    direction::

        dzeta/ds      = sin(lambda) / d                         [1/m]
        dzeta/dlambda = s cos(lambda) / d                       [-]
        dc/ds         = sinc(zeta/2) + s sinc'(zeta/2) dzeta/ds / 2
        dc/dlambda    = s sinc'(zeta/2) dzeta/dlambda / 2       [m]
        dalpha/ds     = dzeta/ds / 2,  dalpha/dlambda = 1 + dzeta/dlambda / 2
        dx'/dq        = dc/dq cos(alpha) - c sin(alpha) dalpha/dq      for q in (s, lambda)
        dy'/dq        = dc/dq sin(alpha) + c cos(alpha) dalpha/dq
        dx'/dtheta    = -c sin(alpha),   dy'/dtheta = c cos(alpha)
    """
    theta = float(x[2])
    s, lam = float(u[0]), float(u[1])
    half = 0.5 * (s * math.sin(lam) / wheelbase)  # zeta / 2
    chord = s * sinc(half)
    alpha = theta + lam + half
    fx = np.eye(STATE_DIM)
    fx[0, 2] = -chord * math.sin(alpha)
    fx[1, 2] = chord * math.cos(alpha)
    return fx, input_jacobian(theta, s, lam, wheelbase)


def input_jacobian(theta: float, s: float, lam: float, wheelbase: float) -> FloatArray:
    """``dF/dU`` (4x3) of :func:`jacobians` (Eq. 2) at heading ``theta`` and input
    ``[s, lam, .]``."""
    sl = math.sin(lam)
    z = s * sl / wheelbase
    half = 0.5 * z
    g = sinc(half)
    dg = dsinc(half)
    chord = s * g
    alpha = theta + lam + half
    ca, sa = math.cos(alpha), math.sin(alpha)

    dz_ds = sl / wheelbase
    dz_dlam = s * math.cos(lam) / wheelbase
    dc_ds = g + s * dg * 0.5 * dz_ds
    dc_dlam = s * dg * 0.5 * dz_dlam
    da_ds = 0.5 * dz_ds
    da_dlam = 1.0 + 0.5 * dz_dlam

    fu = np.zeros((STATE_DIM, INPUT_DIM))
    fu[0, 0] = dc_ds * ca - chord * sa * da_ds
    fu[1, 0] = dc_ds * sa + chord * ca * da_ds
    fu[0, 1] = dc_dlam * ca - chord * sa * da_dlam
    fu[1, 1] = dc_dlam * sa + chord * ca * da_dlam
    fu[2, 0] = dz_ds
    fu[2, 1] = dz_dlam
    fu[3, 2] = 1.0
    return fu


def input_hessians(x: FloatArray, u: FloatArray, wheelbase: float) -> FloatArray:
    """Second derivatives ``d2 F_i / dU_k dU_j`` (shape 4x3x3) at ``(x, u)``.

    Central differences of the analytic ``dF/dU`` (step 1e-5): the error is O(1e-10), far below
    the terms this is used for, and it keeps one analytic derivation (:func:`jacobians`) to check.
    """
    eps = 1e-5
    theta = float(x[2])
    out = np.empty((STATE_DIM, INPUT_DIM, INPUT_DIM))
    for j in range(INPUT_DIM):
        du = np.zeros(INPUT_DIM)
        du[j] = eps
        hi, lo = u + du, u - du
        out[:, :, j] = (
            input_jacobian(theta, float(hi[0]), float(hi[1]), wheelbase)
            - input_jacobian(theta, float(lo[0]), float(lo[1]), wheelbase)
        ) / (2.0 * eps)
    return out


def second_order_covariance(
    x: FloatArray, u: FloatArray, wheelbase: float, noise: MotionNoise
) -> FloatArray:
    """Covariance of the second-order terms of Eq. (1) in the input error (Gaussian inputs).

    With ``q_i = 1/2 e^T H_i e`` for ``e ~ N(0, Sigma_U)``, ``Cov(q_i, q_j) = 1/2 tr(H_i Sigma_U
    H_j Sigma_U)``. Eq. (3) drops it. It matters when the state is known far better than one
    step's input noise: the 3-deg steering error turns the body by ~5 deg a step, whose
    second-order effect on position (~3 mm) lies in a direction where Eq. (3)'s rank-2 input
    noise (sigma_psi = 0) puts almost no variance, so a filter using Eq. (3) alone becomes
    overconfident after precise observations (test_ekf: mean NEES 10.4 instead of 3).
    """
    h = input_hessians(x, u, wheelbase)
    sigma_u = noise.input_covariance(float(u[0]))
    hs = h @ sigma_u  # (4, 3, 3): H_i Sigma_U
    cov: FloatArray = 0.5 * np.einsum('ikj,ljk->il', hs, hs)
    return cov


def predict(
    x: FloatArray,
    cov: FloatArray,
    u: FloatArray,
    wheelbase: float,
    noise: MotionNoise,
    second_order: bool = False,
) -> tuple[FloatArray, FloatArray]:
    """Predict mean (Eq. 1) and covariance (Eq. 3 with Eq. 4) through one command.

    ``second_order`` adds :func:`second_order_covariance` to Eq. (3) (the localizer does; the
    planner's safety predictions use Eq. (3) as the paper does, which differs by millimetres).
    """
    fx, fu = jacobians(x, u, wheelbase)
    sigma_u = noise.input_covariance(float(u[0]))
    cov_next = fx @ cov @ fx.T + fu @ sigma_u @ fu.T  # Eq. (3)
    if second_order:
        cov_next = cov_next + second_order_covariance(x, u, wheelbase, noise)
    return motion_model(x, u, wheelbase), 0.5 * (cov_next + cov_next.T)


def sample_input(
    u: FloatArray,
    noise: MotionNoise,
    rng: np.random.Generator,
    truncate_sigma: float | None = 3.0,
) -> FloatArray:
    """Draw an executed input from Eq. (4)'s Gaussians around the commanded ``u``.

    Each component is drawn independently; with ``truncate_sigma`` set, a component beyond that
    many standard deviations is redrawn (a truncated Gaussian, the paper's 3-sigma worst case).
    The travel error is applied to ``s`` only when ``s > 0``: a robot told to stand still does not
    slip.
    """
    std = np.sqrt(np.diag(noise.input_covariance(float(u[0]))))
    e = rng.standard_normal(INPUT_DIM)
    if truncate_sigma is not None:
        bad = np.abs(e) > truncate_sigma
        while bad.any():
            e[bad] = rng.standard_normal(int(bad.sum()))
            bad = np.abs(e) > truncate_sigma
    executed: FloatArray = np.asarray(u, dtype=float) + std * e
    return executed


def steering_for_chord(chord: float, bearing: float, wheelbase: float) -> tuple[float, float]:
    """Steering lambda and travel s of the single arc from the origin (heading 0) to a point.

    The target lies at distance ``chord`` [m] and bearing ``bearing`` [rad] from the front wheel,
    relative to the body heading. The chord direction is ``lambda + zeta/2``, and the chord length
    is ``s sinc(zeta/2)`` with ``zeta = s sin(lambda)/d``. Given the bearing ``beta`` and the chord
    ``c`` this has the closed form: the front wheel's circle has radius ``R = d/sin(lambda)``, and
    ``c = 2 R sin(zeta/2)``, ``lambda + zeta/2 = beta``. Solving ``sin(lambda) = 2 d sin(beta -
    lambda) / c`` for lambda: ``tan(lambda) = 2 d sin(beta) / (c + 2 d cos(beta))``.
    Returns ``(s, lambda)``.
    """
    lam = float(
        np.arctan2(2.0 * wheelbase * np.sin(bearing), chord + 2.0 * wheelbase * np.cos(bearing))
    )
    z = 2.0 * (bearing - lam)
    s = chord / sinc(0.5 * z)
    return s, lam


def ellipse_axes(cov_xy: FloatArray, k: float = 3.0) -> tuple[float, float, float]:
    """Semi-axes and orientation of the k-sigma ellipse ``p^T cov^-1 p = k^2``.

    Returns ``(major, minor, angle)``: semi-axis lengths [m] and the major axis direction [rad].
    """
    w, v = np.linalg.eigh(cov_xy)
    w = np.clip(w, 0.0, None)
    return k * float(np.sqrt(w[1])), k * float(np.sqrt(w[0])), float(np.arctan2(v[1, 1], v[0, 1]))


def worst_positions(
    mean_xy: FloatArray, cov_xy: FloatArray, direction: float, k: float = 3.0
) -> tuple[FloatArray, FloatArray]:
    """The two worst positions of section 3.2.1: the extreme points of the k-sigma ellipse
    ``(p - mean)^T cov^-1 (p - mean) = k^2`` on each side of a trajectory whose tangent at the
    viewpoint points along ``direction`` [rad].

    The point of the ellipse farthest along the unit normal ``n`` is
    ``mean + k cov n / sqrt(n^T cov n)`` (maximise ``n^T p`` on the ellipse; Lagrange). Returns
    ``(left, right)``: left is on the side of ``+n = [-sin, cos](direction)``.
    """
    n = np.array([-np.sin(direction), np.cos(direction)])
    sn = cov_xy @ n
    spread = float(np.sqrt(max(n @ sn, 0.0)))
    if spread == 0.0:
        return np.array(mean_xy, dtype=float), np.array(mean_xy, dtype=float)
    offset = k * sn / spread
    return mean_xy + offset, mean_xy - offset

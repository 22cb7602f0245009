"""The prior's widening by the truncated input box (motion_batch.box_covariance)."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from viewplan_ros.core import motion
from viewplan_ros.core.chi2 import chi2_999
from viewplan_ros.core.motion_batch import BOX, box_covariance, predict_with_box

D = 0.5
NOISE = motion.MotionNoise(sigma_s=0.1, sigma_lambda=math.radians(3.0), sigma_psi=0.0, s_max=1.0)
T = 3.0
# lab_13m, rendered perception, seed 0, run 380: the posterior before the 0.35 m step, the
# command, and the executed input (2.26 and -2.62 sigma)
X380 = np.array([4.65, -0.06, 0.48, 0.0])
P380 = np.diag([0.00514**2, 0.0031**2, 0.00138**2, 0.0])
U380 = np.array([0.35, -0.218, 0.008])
E380 = np.array([0.13383041, -0.13700796, 0.0])


def _d2(e: np.ndarray, cov: np.ndarray) -> float:
    return float(e[:3] @ np.linalg.solve(cov[:3, :3], e[:3]))


def _box_points(x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (1)'s displacements at the box points, and the linearisation's (8, 4)."""
    std = np.sqrt(np.diag(NOISE.input_covariance(float(u[0]))))
    du = np.zeros((len(BOX), 3))
    du[:, :2] = T * BOX * std[:2]
    base = motion.motion_model(x, u, D)
    moved = np.array([motion.motion_model(x, u + d, D) for d in du]) - base
    _, fu = motion.jacobians(x, u, D)
    return moved, du @ fu.T


def test_the_measured_step_falls_inside_the_widened_prior() -> None:
    """Run 380's executed input lies at 22.6 under Eq. (3) (its linearisation says 12.0) and
    inside the 3-sigma pair gate (14.2) once the box is added."""
    x1, cov, box = predict_with_box(X380, P380, U380, D, NOISE, True, T)
    assert box is not None
    e = motion.motion_model(X380, U380 + E380, D) - x1
    _, fu = motion.jacobians(X380, U380, D)
    assert abs(_d2(fu @ E380, cov) - 12.0) < 0.3
    assert _d2(e, cov) > 20.0
    assert _d2(e, cov + box) < 14.16


@settings(max_examples=60, deadline=None)
@given(
    s=st.floats(0.05, 1.0),
    lam=st.floats(-0.5, 0.5),
    theta=st.floats(-math.pi, math.pi),
    sigma_xy=st.floats(0.002, 0.3),
    sigma_theta=st.floats(0.001, 0.2),
)
def test_no_box_point_lies_beyond_the_linear_bound(
    s: float, lam: float, theta: float, sigma_xy: float, sigma_theta: float
) -> None:
    """For any state, prior and step, every box point's squared distance under the widened
    prior is at most the largest the linearisation gives (or 3^2), the widening is symmetric
    positive semi-definite, leaves the pan alone, and is zero when Eq. (3) already holds."""
    x = np.array([1.0, -2.0, theta, 0.3])
    cov = np.diag([sigma_xy**2, (0.7 * sigma_xy) ** 2, sigma_theta**2, 0.0])
    u = np.array([s, lam, 0.0])
    _, cov_next = motion.predict(x, cov, u, D, NOISE, True)
    box = box_covariance(x, u, D, NOISE, cov_next, T)
    np.testing.assert_array_equal(box[3], 0.0)
    np.testing.assert_array_equal(box[:, 3], 0.0)
    np.testing.assert_allclose(box, box.T, atol=1e-15)
    assert np.linalg.eigvalsh(box[:3, :3]).min() > -1e-12
    moved, lin = _box_points(x, u)
    bound = max(max(_d2(v, cov_next) for v in lin), T * T)
    widened = cov_next + box
    assert max(_d2(v, widened) for v in moved) <= bound * (1 + 1e-9)
    if max(_d2(v, cov_next) for v in moved) <= bound:
        np.testing.assert_array_equal(box, 0.0)


def test_a_wide_prior_needs_no_widening_and_a_stop_has_no_box() -> None:
    """With a prior of decimetres the step's nonlinearity is lost in it; a stop does not move,
    and without a box nothing is computed."""
    wide = np.diag([0.2**2, 0.2**2, 0.1**2, 0.0])
    _, _, box = predict_with_box(X380, wide, U380, D, NOISE, True, T)
    assert box is not None
    np.testing.assert_array_equal(box, 0.0)
    stop = np.array([0.0, 0.3, 0.5])
    assert predict_with_box(X380, P380, stop, D, NOISE, True, T)[2] is None
    assert predict_with_box(X380, P380, U380, D, NOISE, True, None)[2] is None


def test_the_widened_prior_holds_the_truncated_draws() -> None:
    """Monte Carlo over the truncated input box (3 sigma each, as the simulators draw) from
    run 380's well-known state, over steps of 0.1-1 m: beyond the 99.9 % region of Eq. (3)
    lie several times the 0.1 % a Gaussian puts there; under the widened prior, no more than
    that."""
    rng = np.random.default_rng(7)
    limit = chi2_999(3)
    outside_eq3 = outside_box = n = 0
    for s in (0.1, 0.2, 0.35, 0.6, 1.0):
        for lam in (-0.3, 0.0, 0.2):
            u = np.array([s, lam, 0.0])
            x1, cov, box = predict_with_box(X380, P380, u, D, NOISE, True, T)
            assert box is not None
            inv_a = np.linalg.inv(cov[:3, :3])
            inv_b = np.linalg.inv((cov + box)[:3, :3])
            for _ in range(2000):
                e = motion.motion_model(X380, motion.sample_input(u, NOISE, rng, T), D) - x1
                e = e[:3]
                outside_eq3 += float(e @ inv_a @ e) > limit
                outside_box += float(e @ inv_b @ e) > limit
                n += 1
    assert outside_eq3 / n > 0.003
    assert outside_box / n <= 0.001

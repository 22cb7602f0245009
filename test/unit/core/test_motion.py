"""Motion model (Eq. 1), Jacobians (Eq. 2), covariance propagation (Eq. 3, 4), worst positions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from viewplan_ros.core import motion

from numerics import assert_cov_close, central_jacobian

D = 0.5
NOISE = motion.MotionNoise(sigma_s=0.1, sigma_lambda=np.radians(3.0), sigma_psi=0.0, s_max=1.0)

angles = st.floats(-np.pi, np.pi)
steer = st.one_of(st.just(0.0), st.floats(-0.6, 0.6), st.floats(-1e-6, 1e-6))


def paper_eq1(x: np.ndarray, u: np.ndarray, d: float) -> np.ndarray:
    """Eq. (1) exactly as printed (singular at lambda = 0)."""
    px, py, th, ph = x
    s, lam, psi = u
    z = s * np.sin(lam) / d
    return np.array(
        [
            px + d / np.sin(lam) * (np.sin(th + lam + z) - np.sin(th + lam)),
            py - d / np.sin(lam) * (np.cos(th + lam + z) - np.cos(th + lam)),
            th + z,
            ph + psi,
        ]
    )


@given(
    x=st.tuples(st.floats(-5, 5), st.floats(-5, 5), angles, angles),
    s=st.floats(0.01, 1.5),
    lam=st.floats(0.05, 0.6) | st.floats(-0.6, -0.05),
)
def test_chord_form_equals_paper_eq1(x, s, lam) -> None:
    """Away from lambda = 0 the chord form equals Eq. (1) as printed."""
    u = np.array([s, lam, 0.1])
    np.testing.assert_allclose(
        motion.motion_model(np.array(x), u, D), paper_eq1(np.array(x), u, D), atol=1e-10
    )


def test_straight_limit() -> None:
    """At lambda = 0 the robot moves s straight ahead."""
    out = motion.motion_model(np.array([1.0, 2.0, 0.3, 0.0]), np.array([2.0, 0.0, 0.0]), D)
    np.testing.assert_allclose(out, [1 + 2 * np.cos(0.3), 2 + 2 * np.sin(0.3), 0.3, 0.0])


@settings(max_examples=300)
@given(
    x=st.tuples(st.floats(-5, 5), st.floats(-5, 5), angles, angles),
    s=st.floats(0.0, 1.5),
    lam=steer,
    psi=st.floats(-1, 1),
)
def test_jacobians_match_central_differences(x, s, lam, psi) -> None:
    """Eq. (2): analytic dF/dX and dF/dU equal central differences, including lambda = 0."""
    x = np.array(x)
    u = np.array([s, lam, psi])
    fx, fu = motion.jacobians(x, u, D)
    nx = central_jacobian(lambda q: motion.motion_model(q, u, D), x)
    nu = central_jacobian(lambda q: motion.motion_model(x, q, D), u)
    np.testing.assert_allclose(fx, nx, atol=1e-7)
    np.testing.assert_allclose(fu, nu, atol=1e-7)


def test_sinc_derivative_is_continuous_at_series_switch() -> None:
    """sinc and its derivative agree on both sides of the series cut-off."""
    for u in (0.999e-3, 1.001e-3):
        assert abs(motion.dsinc(u) - (u * np.cos(u) - np.sin(u)) / u**2) < 1e-9
        assert abs(motion.sinc(u) - np.sin(u) / u) < 1e-15


@pytest.mark.parametrize('s', [0.1, 1.0])
@pytest.mark.parametrize('lam', [0.0, 0.3])
def test_eq3_matches_monte_carlo(s: float, lam: float) -> None:
    """Eq. (3) with Eq. (4) against the sample covariance of 20 000 draws through Eq. (1)."""
    rng = np.random.default_rng(7)
    x = np.array([0.5, -0.2, 0.4, 0.1])
    cov0 = np.diag([0.02, 0.01, np.radians(2) ** 2, np.radians(1) ** 2])
    u = np.array([s, lam, 0.05])
    noise = motion.MotionNoise(0.1, np.radians(3.0), np.radians(1.0), 1.0)
    _, cov = motion.predict(x, cov0, u, D, noise)
    xs = rng.multivariate_normal(x, cov0, size=20_000)
    us = rng.multivariate_normal(u, noise.input_covariance(s), size=20_000)
    out = np.array([motion.motion_model(a, b, D) for a, b in zip(xs, us, strict=True)])
    assert_cov_close(cov, out, rel=0.06)
    np.testing.assert_allclose(out.mean(axis=0), motion.motion_model(x, u, D), atol=0.01)


def test_eq4_variance_grows_with_distance() -> None:
    """Eq. (4): sigma_s^2 is proportional to s; steering and pan variances are constant."""
    a, b = NOISE.input_covariance(0.25), NOISE.input_covariance(1.0)
    assert b[0, 0] == pytest.approx(4 * a[0, 0]) and b[0, 0] == pytest.approx(0.01)
    assert a[1, 1] == b[1, 1] == pytest.approx(np.radians(3.0) ** 2)


def test_sample_input_is_truncated_and_matches_eq4() -> None:
    """Executed inputs have Eq. (4)'s spread and never exceed the truncation."""
    rng = np.random.default_rng(3)
    u = np.array([1.0, 0.1, 0.0])
    draws = np.array([motion.sample_input(u, NOISE, rng, 3.0) for _ in range(20_000)])
    std = np.sqrt(np.diag(NOISE.input_covariance(1.0)))
    assert np.all(np.abs(draws - u) <= 3.0 * std + 1e-12)
    # a Gaussian truncated at 3 sigma keeps 98.7 % of the variance
    np.testing.assert_allclose(draws[:, :2].std(axis=0), std[:2] * np.sqrt(0.9733), rtol=0.03)
    assert np.all(draws[:, 2] == 0.0)


@given(
    a=st.floats(0.001, 1.0),
    b=st.floats(0.001, 1.0),
    rot=angles,
    direction=angles,
)
def test_worst_positions_are_extreme_points_of_the_3sigma_ellipse(a, b, rot, direction) -> None:
    """Each worst position lies on the 3-sigma ellipse, the farthest point along the normal."""
    r = np.array([[np.cos(rot), -np.sin(rot)], [np.sin(rot), np.cos(rot)]])
    cov = r @ np.diag([a**2, b**2]) @ r.T
    mean = np.array([1.0, -2.0])
    left, right = motion.worst_positions(mean, cov, direction)
    inv = np.linalg.inv(cov)
    n = np.array([-np.sin(direction), np.cos(direction)])
    t = np.linspace(0, 2 * np.pi, 2000)
    major, minor, ang = motion.ellipse_axes(cov)
    ra = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    boundary = mean + (ra @ np.vstack([major * np.cos(t), minor * np.sin(t)])).T
    for p, sign in ((left, 1.0), (right, -1.0)):
        assert (p - mean) @ inv @ (p - mean) == pytest.approx(9.0, rel=1e-6)
        assert sign * (p - mean) @ n >= (sign * (boundary - mean) @ n).max() - 1e-6


def test_steering_for_chord_reaches_the_point() -> None:
    """The single arc returned by steering_for_chord ends at the requested point."""
    for chord, bearing in ((1.0, 0.0), (1.2, 0.3), (0.5, -0.4), (2.0, 0.05)):
        s, lam = motion.steering_for_chord(chord, bearing, D)
        end = motion.motion_model(np.zeros(4), np.array([s, lam, 0.0]), D)
        np.testing.assert_allclose(
            end[:2], chord * np.array([np.cos(bearing), np.sin(bearing)]), atol=1e-12
        )


def test_second_order_term_matches_monte_carlo_for_an_exact_start() -> None:
    """With an exactly known start, Eq. (3) plus the second-order term matches the sample
    covariance in every direction, including the one Eq. (3) alone nearly ignores."""
    rng = np.random.default_rng(9)
    x = np.array([0.0, 0.0, 0.0, 0.0])
    u = np.array([0.8, 0.1, 0.0])
    us = np.array([motion.sample_input(u, NOISE, rng, None) for _ in range(40_000)])
    out = np.array([motion.motion_model(x, q, D) for q in us])[:, :3]
    _, cov1 = motion.predict(x, np.zeros((4, 4)), u, D, NOISE)
    _, cov2 = motion.predict(x, np.zeros((4, 4)), u, D, NOISE, second_order=True)
    assert_cov_close(cov2[:3, :3] + 1e-12 * np.eye(3), out, rel=0.08)
    with pytest.raises(AssertionError):
        assert_cov_close(cov1[:3, :3] + 1e-12 * np.eye(3), out, rel=0.5)


def test_input_hessians_match_differences_of_the_model() -> None:
    """The Hessians agree with second central differences of Eq. (1) itself."""
    x = np.array([0.3, -0.1, 0.4, 0.2])
    u = np.array([0.7, 0.2, 0.1])
    h = motion.input_hessians(x, u, D)
    eps = 1e-4
    for k in range(3):
        for j in range(3):
            dk, dj = np.eye(3)[k] * eps, np.eye(3)[j] * eps
            f = lambda q: motion.motion_model(x, q, D)  # noqa: E731
            num = (f(u + dk + dj) - f(u + dk - dj) - f(u - dk + dj) + f(u - dk - dj)) / (
                4 * eps**2
            )
            np.testing.assert_allclose(h[:, k, j], num, atol=1e-5)

"""Stereo geometry: triangulation (Eq. 5, 7, 8), projection (Eq. 11-14), observation (Eq. 9-10)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from viewplan_ros.core import stereo

from numerics import assert_cov_close, central_jacobian

RIG = stereo.StereoRig(focal_length=400.0, half_baseline=0.15)

points = st.tuples(st.floats(-3.0, 3.0), st.floats(0.5, 8.0))
states = st.tuples(
    st.floats(-3, 3), st.floats(-3, 3), st.floats(-np.pi, np.pi), st.floats(-1.5, 1.5)
)


@given(o=points)
def test_triangulation_inverts_projection(o) -> None:
    """Eq. (5) undoes Eq. (11): Z(I(O)) = O."""
    np.testing.assert_allclose(
        stereo.triangulate(stereo.project_camera(np.array(o), RIG), RIG), o, atol=1e-9
    )


def test_disparity_is_depth() -> None:
    """x_l - x_r = 2 a f / c_y, and the left image sees a point further right than the right."""
    xl, xr = stereo.project_camera(np.array([0.4, 2.0]), RIG)
    assert xl - xr == pytest.approx(2 * 0.15 * 400 / 2.0)
    with pytest.raises(ValueError, match='disparity'):
        stereo.triangulate(np.array([10.0, 10.0]), RIG)


@given(o=points)
def test_triangulation_jacobian(o) -> None:
    """Eq. (7)'s dZ/dI equals central differences."""
    image = stereo.project_camera(np.array(o), RIG)
    np.testing.assert_allclose(
        stereo.triangulation_jacobian(image, RIG),
        central_jacobian(lambda i: stereo.triangulate(i, RIG), image, eps=1e-5),
        rtol=1e-5,
        atol=1e-9,
    )


@given(x=states, lm=st.tuples(st.floats(-3, 3), st.floats(-3, 3)))
def test_projection_and_constraint_jacobians(x, lm) -> None:
    """dJ/dX (Eq. 13) and dG/dX, dG/dO (Eq. A.1) equal central differences."""
    x = np.array(x)
    lm = np.array(lm)
    o = stereo.landmark_in_camera(x, lm)
    if o[1] < 0.3:  # behind or at the camera: Eq. (11) is undefined
        return
    np.testing.assert_allclose(
        stereo.projection_jacobian(x, lm, RIG),
        central_jacobian(lambda q: stereo.project(q, lm, RIG), x),
        rtol=1e-5,
        atol=1e-5,
    )
    gx, go = stereo.constraint_jacobians(x, o)
    np.testing.assert_allclose(
        gx, central_jacobian(lambda q: stereo.constraint(q, o, lm), x), atol=1e-7
    )
    np.testing.assert_allclose(
        go, central_jacobian(lambda q: stereo.constraint(x, q, lm), o), atol=1e-7
    )


@given(x=states, lm=st.tuples(st.floats(-3, 3), st.floats(-3, 3)))
def test_eq9_and_eq12_are_inverse(x, lm) -> None:
    """Eq. (12) then Eq. (9) returns the landmark, so G = 0 for a perfect observation."""
    x = np.array(x)
    o = stereo.landmark_in_camera(x, np.array(lm))
    np.testing.assert_allclose(stereo.landmark_in_world(x, o), lm, atol=1e-9)
    np.testing.assert_allclose(stereo.constraint(x, o, np.array(lm)), 0.0, atol=1e-9)


def test_camera_axes_follow_the_paper() -> None:
    """Looking along +x (theta + phi = 0), a landmark ahead and to the left has c_x < 0."""
    o = stereo.landmark_in_camera(np.array([0.0, 0.0, 0.3, -0.3]), np.array([2.0, 0.5]))
    np.testing.assert_allclose(o, [-0.5, 2.0], atol=1e-12)
    np.testing.assert_allclose(stereo.camera_to_ros(o), [2.0, 0.5])
    np.testing.assert_allclose(stereo.ros_to_camera(stereo.camera_to_ros(o)), o)
    cov = np.array([[1.0, 0.2], [0.2, 3.0]])
    back = stereo.covariance_ros_to_camera(stereo.covariance_camera_to_ros(cov))
    np.testing.assert_allclose(back, cov)
    np.testing.assert_allclose(stereo.covariance_camera_to_ros(cov), [[3.0, -0.2], [-0.2, 1.0]])


@pytest.mark.parametrize('o', [(0.3, 1.5), (-1.0, 4.0), (0.5, 7.0)])
def test_eq8_matches_monte_carlo(o) -> None:
    """Eq. (8) against 20 000 triangulations of noisy columns (sigma = 0.5 px)."""
    rng = np.random.default_rng(11)
    sigma = 0.5
    image = stereo.project_camera(np.array(o), RIG)
    noisy = image + sigma * rng.standard_normal((20_000, 2))
    samples = np.array([stereo.triangulate(i, RIG) for i in noisy])
    assert_cov_close(stereo.triangulation_covariance(image, RIG, sigma), samples, rel=0.08)


def test_eq14_matches_monte_carlo() -> None:
    """Eq. (14) against projections of 20 000 states drawn from the robot covariance."""
    rng = np.random.default_rng(5)
    x = np.array([0.0, 0.0, 0.2, 0.1])
    cov = np.diag([0.02**2, 0.03**2, np.radians(1.0) ** 2, np.radians(0.5) ** 2])
    lm = np.array([3.0, 1.0])
    xs = rng.multivariate_normal(x, cov, size=20_000)
    samples = np.array([stereo.project(q, lm, RIG) for q in xs])
    assert_cov_close(stereo.projection_covariance(x, cov, lm, RIG), samples, rel=0.06)

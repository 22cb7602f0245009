"""The batched motion model (Eq. 1, 3, 4 for many inputs) against the scalar motion module."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from viewplan_ros.core import motion
from viewplan_ros.core.motion_batch import (
    BOX,
    CovarianceAt,
    arc_points,
    cov_one,
    predict_checks,
    predict_many,
    predict_parts,
    predict_with_prior,
)

D = 0.5
FloatArray = NDArray[np.float64]


def _case(
    seed: int, n: int, sigma_psi: float = math.radians(1)
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, motion.MotionNoise]:
    """A random state, a random SPD covariance, n random inputs (one straight, one zero)."""
    rng = np.random.default_rng(seed)
    noise = motion.MotionNoise(0.1, math.radians(3), sigma_psi, 1.0)
    x = np.r_[rng.uniform(-2.0, 2.0, 2), rng.uniform(-math.pi, math.pi), rng.uniform(-1, 1)]
    a = rng.standard_normal((4, 4))
    cov = 1e-3 * a @ a.T
    s = rng.uniform(0.0, 1.0, n)
    lam = rng.uniform(-0.5, 0.5, n)
    s[0], lam[1] = 0.0, 0.0
    return x, cov, s, lam, noise


def test_predict_many_equals_predict() -> None:
    """Eq. (1)+(3) for many inputs equals motion.predict for each input, for random states,
    covariances and inputs (to 1e-12)."""
    for seed in range(1, 6):
        x, cov, s, lam, noise = _case(seed, 20)
        mean, cv = predict_many(x, cov, s, lam, D, noise)
        _, cv2, pxx = predict_with_prior(x, cov, s, lam, D, noise)
        np.testing.assert_array_equal(cv, cv2)
        still = motion.MotionNoise(0.0, 0.0, 0.0, 1.0)
        for i in range(len(s)):
            u = np.array([s[i], lam[i], 0.0])
            m1, c1 = motion.predict(x, cov, u, D, noise)
            np.testing.assert_allclose(mean[i], m1, atol=1e-12)
            np.testing.assert_allclose(cv[i], c1, atol=1e-12)
            np.testing.assert_allclose(pxx[i], motion.predict(x, cov, u, D, still)[1], atol=1e-12)


def test_cov_one_and_covariance_at_equal_predict() -> None:
    """The closed form of Eq. (3) for one input, and its lazy per-candidate form, equal
    motion.predict (to 1e-12)."""
    for seed in range(6, 11):
        x, cov, s, lam, noise = _case(seed, 12)
        lazy = CovarianceAt(x, cov, s, lam, D, noise)
        many = lazy[np.arange(len(s))]
        for i in range(len(s)):
            c1 = motion.predict(x, cov, np.array([s[i], lam[i], 0.0]), D, noise)[1]
            np.testing.assert_allclose(cov_one(float(x[2]), cov, s[i], lam[i], D, noise), c1,
                                       atol=1e-12)  # fmt: skip
            np.testing.assert_allclose(lazy[i], c1, atol=1e-12)
            np.testing.assert_allclose(many[i], c1, atol=1e-12)


def test_predict_parts_prior_and_exact_box() -> None:
    """The prior's part is F_X Sigma F_X^T (Eq. 3 with no input noise), and the box points
    are Eq. (1) at the box's corners and edge midpoints minus the mean."""
    rng = np.random.default_rng(4)
    noise = motion.MotionNoise(0.1, math.radians(3), 0.0, 1.0)
    x = np.array([0.3, -0.2, 0.4, 0.1])
    a = rng.standard_normal((4, 4))
    cov = 1e-3 * a @ a.T
    s = rng.uniform(0.05, 1.0, 12)
    lam = rng.uniform(-0.5, 0.5, 12)
    mean, total, prior, box = predict_parts(x, cov, s, lam, D, noise, 3.0)
    np.testing.assert_allclose(mean, predict_many(x, cov, s, lam, D, noise)[0])
    still = motion.MotionNoise(0.0, 0.0, 0.0, 1.0)
    for i in range(12):
        u = np.array([s[i], lam[i], 0.0])
        p1 = motion.predict(x, cov, u, D, still)[1]
        np.testing.assert_allclose(prior[i], p1[:3, :3], atol=1e-12)
        std = np.sqrt(np.diag(noise.input_covariance(s[i])))
        ends = [
            motion.motion_model(x, u + 3.0 * np.array([es * std[0], el * std[1], 0.0]), D)
            for es, el in BOX
        ]
        np.testing.assert_allclose(box[i], np.array(ends)[:, :3] - mean[i, :3], atol=1e-12)


def test_predict_checks_is_predict_parts() -> None:
    """What the planner's checks take (means, the prior's x-y part and heading variance, the
    input box) equals :func:`predict_parts`, truncated or not."""
    for seed in range(11, 14):
        x, cov, s, lam, noise = _case(seed, 15)
        for t in (3.0, None):
            mean, total, prior, box = predict_parts(x, cov, s, lam, D, noise, t)
            p = predict_checks(x, cov, s, lam, D, noise, t)
            np.testing.assert_allclose(p.mean, mean, atol=1e-12)
            if t is None:
                assert p.box is None and p.box_theta is None and p.cov is not None
                np.testing.assert_allclose(p.prior, total[:, :2, :2], atol=1e-12)
                np.testing.assert_allclose(p.var_theta, total[:, 2, 2], atol=1e-12)
                np.testing.assert_allclose(p.cov, total, atol=1e-12)
            else:
                assert p.box is not None and p.box_theta is not None
                np.testing.assert_allclose(p.prior, prior[:, :2, :2], atol=1e-12)
                assert p.var_theta == cov[2, 2]
                np.testing.assert_allclose(p.box, box[:, :, :2], atol=1e-12)
                np.testing.assert_allclose(p.box_theta, box[:, :, 2], atol=1e-12)
            sub = p.take(np.array([2, 0]))
            np.testing.assert_array_equal(sub.mean, p.mean[[2, 0]])


def test_arc_points_follow_the_motion_model() -> None:
    """Points along each arc are Eq. (1) for that fraction of the travel."""
    rng = np.random.default_rng(3)
    starts = np.column_stack([rng.uniform(-1, 1, (5, 2)), rng.uniform(-3, 3, 5)])
    lam, s = rng.uniform(-0.6, 0.6, 5), rng.uniform(0.0, 1.0, 5)
    lam[0] = 0.0
    fr = np.linspace(0.0, 1.0, 7)
    pts = arc_points(starts, lam, s, fr, D)
    for i in range(5):
        for j, f in enumerate(fr):
            end = motion.motion_model(np.r_[starts[i], 0.0], np.array([f * s[i], lam[i], 0.0]), D)
            np.testing.assert_allclose(pts[i, j], end[:2], atol=1e-12)

"""EKF of Appendix A: consistency over a long run, gating, simulated observations."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.stats import chi2

from viewplan_ros.core import ekf, motion, stereo

D = 0.5
RIG = stereo.StereoRig(focal_length=400.0, half_baseline=0.15)
NOISE = motion.MotionNoise(sigma_s=0.1, sigma_lambda=np.radians(3.0), sigma_psi=0.0, s_max=1.0)
# landmarks along both walls of a long corridor, every 1.5 m
LANDMARKS = [np.array([x, side]) for x in np.arange(1.0, 400.0, 1.5) for side in (0.9, -0.9)]


def visible(x: np.ndarray) -> list[np.ndarray]:
    """Landmarks in front of the camera and inside a 640 px wide image, nearest first."""
    out = []
    for lm in LANDMARKS:
        o = stereo.landmark_in_camera(x, lm)
        if 0.5 < o[1] < 6.0 and np.all(np.abs(stereo.project_camera(o, RIG)) < 319.5):
            out.append((o[1], lm))
    return [lm for _, lm in sorted(out, key=lambda t: t[0])]


def run_filter(steps: int, seed: int, second_order: bool = True) -> np.ndarray:
    """A long closed-loop run with known truth; returns the NEES (x, y, theta) of each step."""
    rng = np.random.default_rng(seed)
    x_true = np.array([0.0, 0.0, 0.0, 0.0])
    cov = np.diag([0.01**2, 0.01**2, np.radians(0.5) ** 2, 0.0])
    x_est = x_true + rng.multivariate_normal(np.zeros(4), cov)
    x_est[3] = 0.0
    nees = []
    for _ in range(steps):
        # keep to the corridor centre line with a proportional steering law on the estimate
        lam = float(np.clip(-1.5 * x_est[1] - 1.0 * x_est[2], -0.4, 0.4))
        pan = float(np.clip(0.6 * np.sin(len(nees)) - x_est[3], -0.5, 0.5))
        u = np.array([0.8, lam, pan])
        x_true = motion.motion_model(x_true, motion.sample_input(u, NOISE, rng, None), D)
        x_est, cov = motion.predict(x_est, cov, u, D, NOISE, second_order)
        obs = [
            o
            for lm in visible(x_true)[:2]
            if (o := ekf.simulate_observation(x_true, lm, RIG, 1.0, rng, image_width=640))
        ]
        result = ekf.update(x_est, cov, obs, gate_chi2=None)
        x_est, cov = result.x, result.cov
        e = (x_true - x_est)[:3]
        nees.append(float(e @ np.linalg.solve(cov[:3, :3], e)))
    return np.array(nees)


def test_ekf_is_consistent_over_a_long_run() -> None:
    """NEES stays inside its chi-square 95 % band for at least 90 % of 400 steps (x, y, theta)."""
    nees = run_filter(400, seed=2)
    lo, hi = chi2.ppf([0.025, 0.975], df=3)
    inside = np.mean((nees >= lo) & (nees <= hi))
    assert inside >= 0.90, f'only {inside:.1%} of steps inside [{lo:.2f}, {hi:.2f}]'
    assert 2.0 < nees.mean() < 4.0  # the mean NEES of a consistent filter is the dimension, 3


def test_eq3_alone_is_overconfident_once_observations_are_precise() -> None:
    """Why the localizer adds the second-order input term: without it the same run's NEES grows.

    This pins the reason for the choice documented in motion.second_order_covariance; if it ever
    stops failing, the extra term is no longer needed.
    """
    assert run_filter(300, seed=2, second_order=False).mean() > 6.0


def test_single_update_consistency_needs_iteration() -> None:
    """Monte Carlo of one update from a wide prior: iterated EKF consistent, single pass not."""
    x = np.array([0.0, 0.0, 0.0, 0.0])
    cov = np.diag([0.05**2, 0.05**2, np.radians(2) ** 2, 0.0])
    means = {}
    for iterations in (1, ekf.DEFAULT_ITERATIONS):
        rng = np.random.default_rng(0)
        nees = []
        for _ in range(2000):
            xt = x + rng.multivariate_normal(np.zeros(4), cov)
            obs = [
                o
                for lm in (np.array([2.5, 0.9]), np.array([4.0, -0.9]))
                if (o := ekf.simulate_observation(xt, lm, RIG, 1.0, rng))
            ]
            r = ekf.update(x, cov, obs, gate_chi2=None, iterations=iterations)
            e = (xt - r.x)[:3]
            nees.append(e @ np.linalg.solve(r.cov[:3, :3], e))
        means[iterations] = float(np.mean(nees))
    assert 2.8 < means[ekf.DEFAULT_ITERATIONS] < 3.25  # 2000 draws: standard error ~0.06
    assert means[1] > 3.6


def test_update_reduces_uncertainty_and_gate_rejects_outlier() -> None:
    """A correct observation shrinks the covariance; a 1 m wrong one is gated out."""
    rng = np.random.default_rng(0)
    x = np.array([0.0, 0.0, 0.0, 0.0])
    cov = np.diag([0.05**2, 0.05**2, np.radians(2) ** 2, 1e-8])
    good = ekf.simulate_observation(x, np.array([2.5, 0.9]), RIG, 1.0, rng, image_width=640)
    assert good is not None
    wrong = ekf.LandmarkObservation(np.array([3.5, -0.9]), good.o, good.cov)
    result = ekf.update(x, cov, [good, wrong])
    assert result.fused == (0,) and result.gated == (1,)
    assert np.trace(result.cov[:2, :2]) < np.trace(cov[:2, :2])
    assert np.all(np.linalg.eigvalsh(result.cov) > 0)
    empty = ekf.update(x, cov, [])
    np.testing.assert_array_equal(empty.cov, cov)


def test_simulated_observation_statistics() -> None:
    """Simulated observations are unbiased and their spread matches Eq. (8) (with rounding)."""
    rng = np.random.default_rng(4)
    x = np.array([0.0, 0.0, 0.0, 0.0])
    lm = np.array([3.0, 0.5])
    obs = [ekf.simulate_observation(x, lm, RIG, 1.0, rng) for _ in range(5000)]
    world = np.array([stereo.landmark_in_world(x, o.o) for o in obs])
    np.testing.assert_allclose(world.mean(axis=0), lm, atol=0.01)
    o_true = stereo.landmark_in_camera(x, lm)
    expected = stereo.triangulation_covariance(
        stereo.project_camera(o_true, RIG), RIG, ekf.pixel_sigma(1.0, True)
    )
    sample = np.cov(np.array([o.o for o in obs]), rowvar=False)
    assert np.diag(sample) == pytest.approx(np.diag(expected), rel=0.12)
    assert ekf.simulate_observation(x, np.array([-1.0, 0.0]), RIG, 1.0, rng) is None
    assert (
        ekf.simulate_observation(x, np.array([0.5, 3.0]), RIG, 1.0, rng, image_width=640) is None
    )


def _locked_case():  # noqa: ANN202
    """An estimate 0.15 m across from the truth with a 2 cm covariance: the truth's
    observations of two landmarks fail the gate."""
    rng = np.random.default_rng(3)
    truth = np.array([0.0, 0.15, 0.0, 0.0])
    est = np.array([0.0, 0.0, 0.0, 0.0])
    cov = np.diag([0.02**2, 0.02**2, np.radians(0.5) ** 2, 1e-8])
    obs = [
        ekf.simulate_observation(truth, lm, RIG, 1.0, rng, image_width=640)
        for lm in (np.array([2.5, 0.9]), np.array([3.0, -0.7]))
    ]
    assert all(o is not None for o in obs)
    return est, cov, obs


def test_gate_lock_inflation_lets_the_truth_back_in() -> None:
    """Without inflation every observation of a drifted estimate is gated; with it the update
    inflates the pose covariance until the observations pass, and reports the factor. One
    landmark alone is not enough under an inflated prior (:data:`ekf.INFLATED_MIN_LANDMARKS`)."""
    assert ekf.INFLATED_MIN_LANDMARKS == 2
    est, cov, obs = _locked_case()
    plain = ekf.update(est, cov, obs)
    assert plain.all_gated and plain.inflation == 1.0
    np.testing.assert_array_equal(plain.x, est)
    wide = ekf.update(est, cov, obs, inflate=ekf.GATE_LOCK_INFLATION)
    assert wide.fused == (0, 1) and not wide.all_gated and not wide.confirmed
    assert wide.inflation in ekf.GATE_LOCK_INFLATION and wide.inflation > 1.0
    assert abs(wide.x[1] - 0.15) < abs(est[1] - 0.15) / 2  # pulled towards the truth
    lone = ekf.update(est, cov, obs[:1], inflate=ekf.GATE_LOCK_INFLATION)
    assert lone.fused == () and lone.all_gated and lone.inflation == 1.0
    np.testing.assert_array_equal(lone.x, est)
    # a passing observation is never re-tried: inflation stays 1 (this one's NIS, 1 px of
    # noise on a 2 cm prior, is above the lone gate's 95 %: that gate is another test's)
    at_truth = np.array([0.0, 0.15, 0.0, 0.0])
    ok = ekf.update(at_truth, cov, obs[:1], inflate=ekf.GATE_LOCK_INFLATION, lone_gate_chi2=None)
    assert ok.fused == (0,) and ok.inflation == 1.0


def test_an_inflated_prior_needs_the_set_minimum() -> None:
    """With a minimum of two landmarks, one alone under a widened prior is not fused."""
    est, cov, obs = _locked_case()
    for one in obs:
        lone = ekf._update(est, 64.0 * cov, [one], ekf.GATE_CHI2_999, 3, min_landmarks=2)
        assert lone.fused == () and lone.all_gated
        np.testing.assert_array_equal(lone.x, est)
        assert ekf._update(est, 64.0 * cov, [one], ekf.GATE_CHI2_999, 3).fused == (0,)


def test_jointly_incompatible_landmarks_are_refused() -> None:
    """Two landmarks that each pass the gate but pull the estimate apart (each alone at NIS
    11, together far beyond the 4-dof gate) are refused, not fused, and counted as gated."""
    x = np.array([0.0, 0.0, 0.0, 0.0])
    cov = np.diag([0.05**2, 0.05**2, np.radians(2.0) ** 2, 0.0])
    lms = (np.array([3.0, 1.0]), np.array([3.0, -1.0]))
    base = [stereo.landmark_in_camera(x, lm) for lm in lms]
    covs = [stereo.triangulation_covariance(stereo.project_camera(o, RIG), RIG, 1.0) for o in base]

    def observed(scale: float) -> list[ekf.LandmarkObservation]:
        # landmark 1 seen 'scale' metres to the left of where it is, landmark 2 to the right
        return [
            ekf.LandmarkObservation(lms[0], base[0] + [-scale, 0.0], covs[0], 1),
            ekf.LandmarkObservation(lms[1], base[1] + [scale, 0.0], covs[1], 2),
        ]

    unit = [ekf.innovation_nis(x, cov, o) for o in observed(0.01)]
    scale = 0.01 * np.sqrt(11.0 / max(unit))
    obs = observed(scale)
    assert all(ekf.innovation_nis(x, cov, o) <= ekf.GATE_CHI2_999 for o in obs)
    res = ekf.update(x, cov, obs)
    assert res.refused == 'joint' and res.fused == () and res.all_gated
    np.testing.assert_array_equal(res.x, x)
    # the same two, consistent with one pose: fused
    agree = ekf.update(x, cov, observed(0.0))
    assert agree.refused == '' and agree.fused == (0, 1)


def test_consistent_batches_are_rarely_refused() -> None:
    """Observations of the truth drawn from the prior are refused about as often as the
    99.9 % gates say (here: under 1 %)."""
    rng = np.random.default_rng(12)
    cov = np.diag([0.08**2, 0.08**2, np.radians(4.0) ** 2, 0.0])
    lms = [np.array([3.0, 1.2]), np.array([4.0, -0.8]), np.array([2.5, -1.5])]
    refused = 0
    trials = 600
    for _ in range(trials):
        truth = np.zeros(4)
        truth[:3] = rng.multivariate_normal(np.zeros(3), cov[:3, :3])
        obs = [ekf.simulate_observation(truth, lm, RIG, 1.0, rng) for lm in lms]
        res = ekf.update(np.zeros(4), cov, [o for o in obs if o is not None])
        refused += bool(res.refused)
    assert refused / trials < 0.01


def _turned_case(n: int) -> tuple[np.ndarray, np.ndarray, list[ekf.LandmarkObservation]]:
    """The truth at the origin, the prediction's heading 3.9 sigma off (a sharp turn, the
    linearised prediction overconfident) and noise-free observations of ``n`` landmarks."""
    cov = np.diag([0.05**2, 0.05**2, np.radians(3.8) ** 2, 0.0])
    est = np.array([0.0, 0.0, 3.9 * np.radians(3.8), 0.0])
    lms = [np.array([3.0, 1.2]), np.array([4.0, -0.8]), np.array([2.5, -1.5])][:n]
    obs = []
    for i, lm in enumerate(lms):
        o = stereo.landmark_in_camera(np.zeros(4), lm)
        c = stereo.triangulation_covariance(stereo.project_camera(o, RIG), RIG, 1.0)
        obs.append(ekf.LandmarkObservation(lm, o, c, i))
    return est, cov, obs


def test_three_rejected_landmarks_are_fused_under_an_inflated_prior() -> None:
    """Three landmarks rejected against an overconfident prior (no gate lock) are retried under
    the inflated prior at once and fused, all three jointly compatible (``confirmed``)."""
    est, cov, obs = _turned_case(3)
    plain = ekf._update(est, cov, obs, ekf.GATE_CHI2_999, ekf.DEFAULT_ITERATIONS)
    assert plain.all_gated and plain.fused == ()
    res = ekf.update(est, cov, obs)
    assert res.confirmed and res.inflation in ekf.GATE_LOCK_INFLATION
    assert res.fused == (0, 1, 2) and not res.all_gated
    assert abs(res.x[2]) < 0.2 * abs(est[2])  # the heading comes back to the truth
    # with two landmarks the prior stands: no retry without a gate lock
    est2, cov2, two = _turned_case(2)
    kept = ekf.update(est2, cov2, two)
    assert kept.all_gated and not kept.confirmed and kept.inflation == 1.0
    np.testing.assert_array_equal(kept.x, est2)


def test_a_wrong_landmark_spoils_the_confirmed_retry() -> None:
    """The same three, one of them associated with the wrong map landmark (1.5 m along the
    wall): no inflated prior makes the set jointly compatible, and nothing is fused."""
    est, cov, obs = _turned_case(3)
    wrong = dataclasses.replace(obs[1], landmark=obs[1].landmark + np.array([1.5, 0.0]))
    res = ekf.update(est, cov, [obs[0], wrong, obs[2]])
    assert res.fused == () and res.all_gated and not res.confirmed
    np.testing.assert_array_equal(res.x, est)


def test_a_rejected_pair_is_fused_under_the_input_box() -> None:
    """A batch the gate rejects at the prior is tried again under the prior plus its input
    box, and fused there with two landmarks (``boxed``); one landmark is not enough, a box of
    zeros changes nothing, and a batch that passes at the prior never sees the box."""
    est, cov, obs = _locked_case()
    box = np.zeros((4, 4))
    box[:3, :3] = np.diag([0.1**2, 0.1**2, np.radians(1.0) ** 2])
    plain = ekf.update(est, cov, obs)
    assert plain.all_gated and not plain.boxed
    boxed = ekf.update(est, cov, obs, box=box)
    assert boxed.fused == (0, 1) and boxed.boxed and boxed.inflation == 1.0
    assert abs(boxed.x[1] - 0.15) < abs(est[1] - 0.15) / 2  # pulled towards the truth
    lone = ekf.update(est, cov, obs[:1], box=box)
    assert lone.fused == () and lone.all_gated and not lone.boxed
    np.testing.assert_array_equal(lone.x, est)
    zero = ekf.update(est, cov, obs, box=np.zeros((4, 4)))
    assert zero.all_gated and not zero.boxed
    near = np.array([0.0, 0.15, 0.0, 0.0])
    at_prior = ekf.update(near, cov, obs, box=box)
    assert at_prior.fused == (0, 1) and not at_prior.boxed
    np.testing.assert_array_equal(at_prior.x, ekf.update(near, cov, obs).x)


def _off_by(nis: float) -> tuple[np.ndarray, np.ndarray, list[ekf.LandmarkObservation]]:
    """A prior at the origin and noise-free observations of two landmarks from a truth shifted
    sideways so that the first landmark's innovation is ``nis`` at the prior."""
    cov = np.diag([0.05**2, 0.05**2, np.radians(2.0) ** 2, 0.0])
    lms = (np.array([3.0, 1.0]), np.array([3.5, -1.0]))

    def observations(dy: float) -> list[ekf.LandmarkObservation]:
        xt = np.array([0.0, dy, 0.0, 0.0])
        out = []
        for i, lm in enumerate(lms):
            o = stereo.landmark_in_camera(xt, lm)
            c = stereo.triangulation_covariance(stereo.project_camera(o, RIG), RIG, 1.0)
            out.append(ekf.LandmarkObservation(lm, o, c, i))
        return out

    x = np.zeros(4)
    unit = ekf.innovation_nis(x, cov, observations(0.01)[0])
    return x, cov, observations(0.01 * np.sqrt(nis / unit))


@pytest.mark.parametrize('nis', [3.0, 9.0])
def test_a_landmark_alone_must_pass_the_lone_gate(nis: float) -> None:
    """A landmark fused alone passes :data:`ekf.LONE_GATE_CHI2` (95 %) as well as the 99.9 %
    gate; beside a second landmark, or with the lone gate off, the 99.9 % gate alone judges."""
    x, cov, obs = _off_by(nis)
    got = ekf.innovation_nis(x, cov, obs[0])
    assert got == pytest.approx(nis, rel=0.1)  # noise-free, so only the linearisation differs
    above = got > ekf.LONE_GATE_CHI2
    assert above == (nis > ekf.LONE_GATE_CHI2) and got < ekf.GATE_CHI2_999
    alone = ekf.update(x, cov, obs[:1])
    if above:
        assert alone.fused == () and alone.gated == (0,) and alone.all_gated
        np.testing.assert_array_equal(alone.x, x)
    else:
        assert alone.fused == (0,)
    assert ekf.update(x, cov, obs[:1], lone_gate_chi2=None).fused == (0,)
    # a landmark seen again from a stop is exempt; another landmark's exemption is not its
    assert ekf.update(x, cov, obs[:1], lone_exempt=frozenset({0})).fused == (0,)
    other = ekf.update(x, cov, obs[:1], lone_exempt=frozenset({1}))
    assert other.fused == ((0,) if not above else ())
    assert ekf.update(x, cov, obs).fused == (0, 1)  # the pair: the joint check judges
    assert ekf.update(x, cov, obs[:1], gate_chi2=None).fused == (0,)  # no gate at all


def test_the_lone_gate_applies_to_the_landmark_left_alone() -> None:
    """A batch of two whose other landmark fails the 99.9 % gate leaves one to be fused
    alone: it must pass the lone gate, and the gated indices come back in order."""
    x, cov, obs = _off_by(9.0)
    far = dataclasses.replace(obs[1], landmark=obs[1].landmark + np.array([0.0, 1.0]))
    res = ekf.update(x, cov, [obs[0], far])
    assert res.fused == () and res.gated == (0, 1)
    near_x, near_cov, near = _off_by(2.0)
    far2 = dataclasses.replace(near[1], landmark=near[1].landmark + np.array([0.0, 1.0]))
    ok = ekf.update(near_x, near_cov, [near[0], far2])
    assert ok.fused == (0,) and ok.gated == (1,)


def _reference_is_finite(obs: ekf.LandmarkObservation) -> bool:
    """The check :meth:`ekf.LandmarkObservation.is_finite` makes, in NumPy."""
    arrays = (obs.landmark, obs.o, obs.cov)
    if not all(np.all(np.isfinite(a)) for a in arrays):
        return False
    if obs.landmark.shape != (2,) or obs.o.shape != (2,) or obs.cov.shape != (2, 2):
        return False
    if not np.allclose(obs.cov, obs.cov.T, atol=1e-12, rtol=1e-9):
        return False
    return bool(np.all(np.linalg.eigvalsh(obs.cov) > 0.0))


def test_is_finite_agrees_with_numpy() -> None:
    """Finite, symmetric and positive definite, as NumPy judges it, over random covariances
    (definite, indefinite, asymmetric within and beyond the tolerance) and bad entries."""
    rng = np.random.default_rng(5)
    cases = []
    for _ in range(3000):
        a, d = rng.uniform(-0.2, 1.0, 2) * 10.0 ** rng.integers(-6, 2)
        b = rng.uniform(-1.5, 1.5) * np.sqrt(abs(a * d))
        skew = rng.choice([0.0, 1e-13, 1e-10 * abs(b), 1e-7 * abs(b) + 1e-12])
        cases.append(np.array([[a, b + skew], [b, d]]))
    cases += [np.array([[np.nan, 0.0], [0.0, 1.0]]), np.array([[1.0, 0.0], [0.0, np.inf]])]
    cases += [np.eye(2), np.zeros((2, 2)), np.diag([1.0, -1.0])]
    verdicts = set()
    for c in cases:
        obs = ekf.LandmarkObservation(np.array([1.0, 2.0]), np.array([0.1, 3.0]), c)
        verdicts.add(obs.is_finite())
        assert obs.is_finite() == _reference_is_finite(obs), c
    assert verdicts == {True, False}
    bad = ekf.LandmarkObservation(np.array([np.nan, 2.0]), np.array([0.1, 3.0]), np.eye(2))
    assert not bad.is_finite() and not _reference_is_finite(bad)
    shaped = ekf.LandmarkObservation(np.zeros(3), np.array([0.1, 3.0]), np.eye(2))
    assert not shaped.is_finite() and not _reference_is_finite(shaped)


def test_a_turned_observation_is_the_same_constraint() -> None:
    """An observation turned to another pan from the same place puts the landmark where it
    was (Eq. 9), and its innovation and NIS at the turned state are the same."""
    x = np.array([1.0, 2.0, 0.3, 0.4])
    lm = np.array([4.0, 3.0])
    o = stereo.landmark_in_camera(x, lm)
    c = stereo.triangulation_covariance(stereo.project_camera(o, RIG), RIG, 1.0)
    obs = ekf.LandmarkObservation(lm, o + np.array([0.03, -0.05]), c, 5)
    y = x.copy()
    y[3] = -0.6
    t = ekf.turned(obs, x[3], y[3])
    assert t.landmark_id == 5
    np.testing.assert_allclose(
        stereo.landmark_in_world(y, t.o), stereo.landmark_in_world(x, obs.o), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.eigvalsh(t.cov), np.linalg.eigvalsh(c), rtol=1e-12)
    p = np.diag([0.05**2, 0.05**2, np.radians(2.0) ** 2, 0.0])
    assert ekf.innovation_nis(y, p, t) == pytest.approx(ekf.innovation_nis(x, p, obs), rel=1e-9)


def test_joined_keeps_the_own_batch_first_and_each_landmark_once() -> None:
    """``joined``: the own batch first and unchanged, then the carried landmarks it does not
    hold, turned to the new pan; ``seen_again`` says whether it holds one of them."""
    x = np.array([0.0, 0.0, 0.0, 0.2])
    lms = {1: np.array([3.0, 1.0]), 2: np.array([3.5, -1.0]), 3: np.array([2.0, 2.0])}

    def seen(i: int, pan: float) -> ekf.LandmarkObservation:
        at = x.copy()
        at[3] = pan
        o = stereo.landmark_in_camera(at, lms[i])
        c = stereo.triangulation_covariance(stereo.project_camera(o, RIG), RIG, 1.0)
        return ekf.LandmarkObservation(lms[i], o, c, i)

    carried = ekf.Carried((seen(1, 0.2), seen(3, 0.2)), 0.2)
    own = [seen(1, -0.3), seen(2, -0.3)]
    batch = ekf.joined(own, carried, -0.3)
    assert [o.landmark_id for o in batch] == [1, 2, 3]
    assert batch[0] is own[0] and batch[1] is own[1]
    np.testing.assert_allclose(batch[2].o, seen(3, -0.3).o, atol=1e-12)
    assert ekf.joined(own, None, -0.3) == tuple(own)
    assert ekf.seen_again(own, carried) == {1} and not ekf.seen_again(own[1:], carried)
    assert not ekf.seen_again(own, None)
    assert ekf.is_stop(np.array([0.0, 0.3, 1.0])) and not ekf.is_stop(np.array([0.1, 0.0, 0.0]))
    assert not ekf.is_stop(None)

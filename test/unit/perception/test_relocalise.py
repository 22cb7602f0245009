"""Step 9 of the detector: re-localisation along the heading slices of the prior.

The rendered view is doorway_turn, rendered perception, seed 0, run 160, 24 s: after a 50 deg
turn the prior was 28 deg and 1.1 m from the truth (3.0 sigma in heading), every search at the
prior found nothing, and before step 9 the robot stood there until declared stuck.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sim_nodes.render import landmark_views, render_pair
from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.perception.detector import DetectorConfig, SegmentDetector
from viewplan_ros.perception.relocalise import (
    RelocaliseParams,
    heading_slices,
    relocalise,
    state_from_camera,
)

PRIOR_COV = np.array(
    [
        [0.046679561074310066, -0.037153161388761013, -0.02488491810661109, 0.0],
        [-0.037153161388761013, 0.09470898103190462, 0.045597308466538464, 0.0],
        [-0.02488491810661109, 0.045597308466538464, 0.025749176145163193, 0.0],
        [0.0, 0.0, 0.0, 0.0],
    ]
)
PRIOR_X = np.array(
    [4.124701561773554, 2.8170580306276687, 0.5273765683644005, -1.3386724860104038]
)
TRUTH = np.array([3.67268012375659, 3.8122499943201777, 1.0137811313608442, -1.3386724860104038])


def test_slice_at_zero_with_full_spread_is_the_prior() -> None:
    ((x, cov),) = heading_slices(PRIOR_X, PRIOR_COV, [0.0], 1.0)
    np.testing.assert_allclose(x, PRIOR_X, rtol=0, atol=1e-15)
    np.testing.assert_allclose(cov, PRIOR_COV, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize('k', [-1.5, 0.0, 2.0])
def test_slices_are_the_prior_conditioned_on_heading(k: float) -> None:
    """Against Monte Carlo: the samples of the prior whose heading lies near the slice's have
    the slice's mean, and (narrowly binned) the conditional covariance of the position."""
    rng = np.random.default_rng(7)
    samples = rng.multivariate_normal(PRIOR_X[:3], PRIOR_COV[:3, :3], size=1_000_000)
    sigma = math.sqrt(PRIOR_COV[2, 2])
    near = np.abs(samples[:, 2] - (PRIOR_X[2] + k * sigma)) < 0.1 * sigma
    assert near.sum() > 200
    (x, cov), (_, cov0) = (
        heading_slices(PRIOR_X, PRIOR_COV, [k, k], 0.75)[0],
        heading_slices(PRIOR_X, PRIOR_COV, [k], 0.0)[0],
    )
    assert x[2] == pytest.approx(PRIOR_X[2] + k * sigma, abs=1e-12)
    assert cov[2, 2] == pytest.approx((0.75 * sigma) ** 2, rel=1e-12)
    sel = samples[near]
    std_err = np.sqrt(np.diag(cov0)[:2] / len(sel))
    assert np.all(np.abs(sel[:, :2].mean(axis=0) - x[:2]) < 5 * std_err + 1e-4)
    np.testing.assert_allclose(np.cov(sel[:, :2].T), cov0[:2, :2], rtol=0.15, atol=2e-4)
    assert np.all(np.linalg.eigvalsh(cov[:3, :3]) > -1e-15)


def test_no_heading_variance_no_slices() -> None:
    cov = PRIOR_COV.copy()
    cov[2, :] = cov[:, 2] = 0.0
    assert heading_slices(PRIOR_X, cov, [0.0, 1.0], 0.75) == []


@dataclasses.dataclass
class _Fake:
    mode: str
    support: int
    implied_pose: np.ndarray | None
    implied_cov: np.ndarray | None
    ambiguous: int = 0


def _searcher(by_heading: dict[int, _Fake], calls: list[np.ndarray]):  # noqa: ANN202
    """A search that answers by the slice's heading offset (rounded, in prior sigmas)."""
    sigma = math.sqrt(PRIOR_COV[2, 2])

    def search(x: np.ndarray, cov: np.ndarray) -> _Fake:
        calls.append(x)
        k = round((x[2] - PRIOR_X[2]) / sigma * 2)
        return by_heading.get(k, _Fake('none', 0, None, None))

    return search


def test_agreeing_slices_search_again_from_their_pose() -> None:
    pose = np.array([3.7, 3.8, 1.01 - 1.3386724860104038 - math.pi / 2])
    cov = np.diag([1e-3, 1e-3, 1e-4])
    calls: list[np.ndarray] = []
    found = {6: _Fake('pair', 2, pose, cov), 9: _Fake('pair', 1, pose + [0.01, 0.0, 0.0], cov)}
    search = _searcher(found, calls)
    result, disagreed = relocalise(search, PRIOR_X, PRIOR_COV, RelocaliseParams())
    assert disagreed == 0
    assert len(calls) == len(RelocaliseParams().offsets) + 1
    x2, c2 = state_from_camera(pose, cov, float(PRIOR_X[3]))
    np.testing.assert_allclose(calls[-1], x2)  # the last search is at the best slice's pose
    assert x2[2] == pytest.approx(1.01, abs=1e-12)  # rho = theta + phi - pi/2 (Eq. 9)
    assert x2[3] == PRIOR_X[3] and result is not None


def test_disagreeing_slices_associate_nothing() -> None:
    cov = np.diag([1e-3, 1e-3, 1e-4])
    a = np.array([3.7, 3.8, -1.9])
    found = {6: _Fake('pair', 2, a, cov), -6: _Fake('pair', 2, a + [0.5, 0.0, 0.0], cov)}
    calls: list[np.ndarray] = []
    result, disagreed = relocalise(_searcher(found, calls), PRIOR_X, PRIOR_COV, RelocaliseParams())
    assert result is None and disagreed == 1
    assert len(calls) == len(RelocaliseParams().offsets)  # no search from a pose


def test_a_pair_alone_is_a_hypothesis_unless_support_is_asked() -> None:
    cov = np.diag([1e-3, 1e-3, 1e-4])
    pose = np.array([3.7, 3.8, -1.9])
    found = {6: _Fake('pair', 0, pose, cov)}
    calls: list[np.ndarray] = []
    result, disagreed = relocalise(_searcher(found, calls), PRIOR_X, PRIOR_COV, RelocaliseParams())
    assert disagreed == 0 and len(calls) == len(RelocaliseParams().offsets) + 1
    np.testing.assert_allclose(calls[-1], state_from_camera(pose, cov, float(PRIOR_X[3]))[0])
    # the pair's pose has slice 6's heading: the search from it finds the pair again
    assert result is found[6]
    calls.clear()
    asked = RelocaliseParams(min_support=1)
    result, disagreed = relocalise(_searcher(found, calls), PRIOR_X, PRIOR_COV, asked)
    assert result is None and disagreed == 0
    assert len(calls) == len(asked.offsets)  # no hypothesis, no search from a pose


def test_a_supported_pair_outweighs_an_unsupported_one() -> None:
    cov = np.diag([1e-3, 1e-3, 1e-4])
    a = np.array([3.7, 3.8, -1.9])
    calls: list[np.ndarray] = []
    found = {6: _Fake('pair', 2, a, cov), -6: _Fake('pair', 0, a + [0.5, 0.0, 0.0], cov)}
    result, disagreed = relocalise(_searcher(found, calls), PRIOR_X, PRIOR_COV, RelocaliseParams())
    assert disagreed == 0 and result is not None
    np.testing.assert_allclose(calls[-1], state_from_camera(a, cov, float(PRIOR_X[3]))[0])


def test_two_unsupported_pairs_that_disagree_are_ambiguous() -> None:
    cov = np.diag([1e-3, 1e-3, 1e-4])
    a = np.array([3.7, 3.8, -1.9])
    found = {6: _Fake('pair', 0, a, cov), -6: _Fake('pair', 0, a + [0.5, 0.0, 0.0], cov)}
    calls: list[np.ndarray] = []
    result, disagreed = relocalise(_searcher(found, calls), PRIOR_X, PRIOR_COV, RelocaliseParams())
    assert result is None and disagreed == 1
    assert len(calls) == len(RelocaliseParams().offsets)


def test_rendered_view_three_sigma_off_is_relocalised(repo) -> None:  # noqa: ANN001
    sc = load_scenario(repo / 'config' / 'scenarios' / 'doorway_turn.yaml')
    views = {v.id: v for v in landmark_views(sc, TRUTH) if v.visible}
    assert len(views) >= 6  # the view is the one recorded: landmarks in plain sight
    base = DetectorConfig(sigma_pixel=float(sc.noise.sigma_pixel))
    det = SegmentDetector.from_scenario(sc, base)
    without = SegmentDetector.from_scenario(sc, dataclasses.replace(base, relocalise=None))
    relocalised = 0
    for seed in range(5):
        left, right = render_pair(sc, TRUTH, np.random.default_rng(seed))
        left, right = np.asarray(left), np.asarray(right)
        assert not without.detect(left, right, PRIOR_X, PRIOR_COV).associated
        result = det.detect(left, right, PRIOR_X, PRIOR_COV)
        if result.mode != 'relocalised':
            continue
        relocalised += 1
        assert len(result.associated) >= 3  # enough for the localizer's confirmed retry
        for d in result.associated:  # each at its landmark's true columns, to 3 px
            view = views[d.landmark_id]
            assert abs(d.xl + 320.0 - view.u_left) <= 3.0, (d.landmark_id, d.xl, view)
            assert abs(d.xr + 320.0 - view.u_right) <= 3.0, (d.landmark_id, d.xr, view)
    assert relocalised >= 4, relocalised

"""Rendered perception in the Monte Carlo: the node's detector configuration, the truth checks,
and seeded runs that go through the renderer, the detector and the localizer core."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from viewplan_ros.core import ekf, stereo
from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.evaluation import truth
from viewplan_ros.evaluation.monte_carlo import EvalConfig, Simulator, evaluate, run_seed
from viewplan_ros.evaluation.sim_perception import detector_config
from viewplan_ros.planning.trajectory import TargetTrajectory

SCENARIOS = Path(__file__).resolve().parents[3] / 'config' / 'scenarios'


def test_detector_config_is_the_nodes_default() -> None:
    """The Monte Carlo's detector is configured exactly as the node with default parameters."""
    from viewplan_ros.nodes.segment_detector_node import PARAMS, DetectorParams
    from viewplan_ros.nodes.segment_detector_node import detector_config as node_config

    sc = load_scenario(SCENARIOS / 'lab_13m.yaml')
    defaults = DetectorParams(**{p.name: p.default for p in PARAMS})
    assert node_config(defaults, sc.noise.sigma_pixel) == detector_config(sc)


def test_pose_nees_is_chi_square_3_for_a_consistent_estimate() -> None:
    """Errors drawn from the covariance give NEES with mean 3 (3 dof), the heading wrapped."""
    rng = np.random.default_rng(4)
    a = rng.standard_normal((3, 3))
    cov = a @ a.T * 0.01 + np.diag([1e-4, 1e-4, 1e-5])
    truth_pose = np.array([1.0, -2.0, math.pi - 0.01])
    errors = rng.multivariate_normal(np.zeros(3), cov, 4000)
    nees = [
        truth.pose_nees(truth_pose + e + [0.0, 0.0, 2 * math.pi], cov, truth_pose) for e in errors
    ]
    assert np.mean(nees) == pytest.approx(3.0, abs=0.15)
    assert np.mean(np.array(nees) > truth.NEES_CHI2_999_3DOF) < 0.004


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-3.0, 3.0),
    st.floats(-math.pi, math.pi),
    st.floats(-1.0, 1.0),
    st.floats(1.0, 7.0),
)
def test_a_right_association_is_not_wrong_and_another_landmark_is(
    y: float, theta: float, pan: float, rng_range: float
) -> None:
    """A landmark observed from the truth without noise is its own, from any pose, pan and
    range; the same detection labelled as a landmark 0.6 m away is wrong."""
    sc = load_scenario(SCENARIOS / 'corridor_8m.yaml')
    rig = sc.camera.rig
    x_true = np.array([0.0, y, theta, pan])
    bearing = theta + pan
    lm = x_true[:2] + rng_range * np.array([math.cos(bearing), math.sin(bearing)])
    o = ekf.simulate_observation(x_true, lm, rig, 0.0, np.random.default_rng(0), quantize=False)
    assert o is not None
    assert not truth.wrong_association(x_true, o.o, o.cov, lm)
    side = np.array([-math.sin(bearing), math.cos(bearing)])
    other = lm + 0.6 * side
    assert truth.wrong_association(x_true, o.o, o.cov, other)


@pytest.mark.parametrize('rng_range', [1.5, 4.0, 7.0])
def test_noisy_right_associations_are_called_wrong_at_the_chi2_rate(rng_range: float) -> None:
    """With pixel noise and quantisation, a right association is flagged wrong about as often
    as the chi-square tail beyond the threshold (0.1 %), not more: 4000 seeded draws."""
    sc = load_scenario(SCENARIOS / 'corridor_8m.yaml')
    rig = sc.camera.rig
    rng = np.random.default_rng(11)
    x_true = np.array([0.0, 0.3, 0.2, -0.4])
    bearing = 0.2 - 0.4
    lm = x_true[:2] + rng_range * np.array([math.cos(bearing), math.sin(bearing)])
    flagged = 0
    for _ in range(4000):
        o = ekf.simulate_observation(x_true, lm, rig, 1.0, rng)
        assert o is not None
        flagged += truth.wrong_association(x_true, o.o, o.cov, lm)
    assert flagged / 4000 < 0.005


def test_wrong_association_uses_the_true_camera_heading() -> None:
    """The check is made in the camera frame of the true pose, pan included."""
    x_true = np.array([0.0, 0.0, 0.3, 0.5])
    lm = np.array([2.0 * math.cos(0.8), 2.0 * math.sin(0.8)])
    o = stereo.landmark_in_camera(x_true, lm)
    cov = np.diag([1e-4, 1e-3])
    assert not truth.wrong_association(x_true, o, cov, lm)
    x_unpanned = np.array([0.0, 0.0, 0.3, 0.0])
    assert truth.wrong_association(x_unpanned, o, cov, lm)


@pytest.fixture(scope='module')
def corridor() -> Simulator:
    sc = load_scenario(SCENARIOS / 'corridor_8m.yaml')
    return Simulator(sc, TargetTrajectory.straight((sc.start.x, sc.start.y), sc.goal))


def test_rendered_is_the_default_and_fuses_detections(corridor: Simulator) -> None:
    """Rendered runs reach the goal, fuse at most viewpoints, and the NEES after a fusion is
    that of a consistent filter within reason; seeded runs repeat exactly."""
    assert EvalConfig().perception == 'rendered'
    summary, results = evaluate(corridor, 'online', 6, seed=3)
    assert summary['reached_goal'] == 6 and summary['collisions'] == 0
    assert summary['false_goals'] == 0
    for r in results:
        assert r.fusions + r.empty_batches == r.viewpoints
        assert r.fusions >= 0.8 * r.viewpoints
        assert r.max_nees is not None and r.max_nees >= 0.0
    # consistency: few fusions beyond the 99.9 % NEES bound (a consistent filter: 0.1 %)
    above = sum(r.nees_above for r in results)
    assert above <= 0.05 * sum(r.fusions for r in results)
    assert summary['max_nees'] == max(r.max_nees for r in results)
    again = corridor.run('online', run_seed(3, 4))
    assert again.as_dict() == results[4].as_dict()


def test_rendered_and_ideal_differ_only_in_perception(corridor: Simulator) -> None:
    """The same seed draws the same start and inputs; ideal perception makes no wrong
    associations by construction and its summary carries the same keys."""
    sc = corridor.scenario
    ideal = Simulator(sc, corridor.trajectory, config=EvalConfig(perception='ideal'))
    a = ideal.run('online', run_seed(0, 1))
    b = corridor.run('online', run_seed(0, 1))
    assert a.wrong_associations == 0
    assert set(a.as_dict()) == set(b.as_dict())
    assert a.reached_goal and b.reached_goal


def test_unknown_perception_is_refused(corridor: Simulator) -> None:
    with pytest.raises(ValueError, match='unknown perception'):
        Simulator(corridor.scenario, corridor.trajectory, config=EvalConfig(perception='x'))


def test_ideal_perception_fuses_at_the_viewpoint_and_predicts_through_the_command() -> None:
    """Ideal perception fuses through the localizer core: the observations of viewpoint k,
    arriving after the command leaving k, give ``ekf.update`` at k's prior, and the published
    estimate for k+1 is that posterior predicted through the command (Fig. 9, e3 and e4)."""
    from viewplan_ros.core import motion_batch
    from viewplan_ros.estimation.localizer import LocalizerConfig, prediction_box
    from viewplan_ros.evaluation.sim_perception import IdealPerception

    sc = load_scenario(SCENARIOS / 'corridor_8m.yaml')
    rng = np.random.default_rng(8)
    x0 = np.array([sc.start.x, sc.start.y, sc.start.theta, 0.0])
    cov0 = np.diag([0.05**2, 0.05**2, 0.02**2, 0.0])
    x_true = x0 + np.array([0.03, -0.02, 0.01, 0.0])
    seen = sorted(sc.landmarks, key=lambda lm: math.hypot(lm.x - x0[0], lm.y - x0[1]))[:3]
    ids = [lm.id for lm in seen]
    asked: list[list[int]] = []

    def observe(x: np.ndarray, which, gen) -> list[ekf.LandmarkObservation]:
        asked.append(list(which))
        return [
            o
            for lm in seen
            if lm.id in which
            and (o := ekf.simulate_observation(x, np.array([lm.x, lm.y]), sc.camera.rig, 1.0, gen))
        ]

    eye = IdealPerception(sc, x0, cov0, observe)
    u = np.array([0.8, 0.05, 0.0])
    eye.capture(0.0, x_true, x0, cov0, np.random.default_rng(8), ids)
    eye.command(0.0, u)
    view = eye.fuse()
    obs = observe(x_true, ids, rng)
    assert asked[0] == ids and len(obs) >= 2
    expected = ekf.update(x0, cov0, obs)
    assert view.fused == len(expected.fused) >= 2 and view.wrong == 0
    np.testing.assert_array_equal(view.prior_x, x0)
    np.testing.assert_array_equal(view.x, expected.x)
    np.testing.assert_array_equal(view.cov, expected.cov)
    x1, cov1 = eye.published(float(sc.robot.cycle_time))
    t = prediction_box(sc, LocalizerConfig())
    want = motion_batch.predict_with_box(expected.x, expected.cov, u, sc.robot.wheelbase,
                                         sc.motion_noise, True, t)  # fmt: skip
    np.testing.assert_array_equal(x1, want[0])
    np.testing.assert_array_equal(cov1, want[1])

"""Retroactive fusion of delayed observations (Fig. 9) over a bounded history."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from viewplan_ros.core import ekf, motion, stereo
from viewplan_ros.core.ekf import LandmarkObservation
from viewplan_ros.estimation.retroactive import RetroactiveEstimator

D = 0.5
T = 3.0
RIG = stereo.StereoRig(focal_length=400.0, half_baseline=0.15)
NOISE = motion.MotionNoise(sigma_s=0.1, sigma_lambda=np.radians(3.0), sigma_psi=0.0, s_max=1.0)
X0 = np.zeros(4)
P0 = np.diag([1e-4, 1e-4, 1e-4, 0.0])
LANDMARKS = [np.array([x, s]) for x in np.arange(1.0, 30.0, 1.0) for s in (0.9, -0.9)]


def scripted_run(
    steps: int, seed: int
) -> tuple[list[np.ndarray], list[list[LandmarkObservation]]]:
    """Commands and per-viewpoint observation batches of a simulated straight run."""
    rng = np.random.default_rng(seed)
    x = X0.copy()
    commands, batches = [], []
    for _ in range(steps):
        near = sorted(LANDMARKS, key=lambda lm: np.linalg.norm(lm - x[:2] - [2.0, 0.0]))[:2]
        batch = [o for lm in near if (o := ekf.simulate_observation(x, lm, RIG, 1.0, rng))]
        batches.append(batch)
        u = np.array([0.9, float(rng.uniform(-0.2, 0.2)), float(rng.uniform(-0.1, 0.1))])
        commands.append(u)
        x = motion.motion_model(x, motion.sample_input(u, NOISE, rng), D)
    return commands, batches


def estimator(**kwargs) -> RetroactiveEstimator:
    return RetroactiveEstimator(X0, P0, 0.0, D, NOISE, T, **kwargs)


def on_time(commands, batches) -> RetroactiveEstimator:
    est = estimator(history=16)
    for k, (u, batch) in enumerate(zip(commands, batches, strict=True)):
        assert est.apply_observations(k * T, batch) in ('fused', 'empty')
        est.apply_command(k * T, u)
    return est


@settings(max_examples=25, deadline=None)
@given(delays=st.lists(st.integers(0, 3), min_size=8, max_size=8), seed=st.integers(0, 1000))
def test_late_delivery_equals_on_time_delivery(delays, seed) -> None:
    """Batches delivered 0-3 cycles late give the on-time state and covariance to 1e-9."""
    commands, batches = scripted_run(8, seed)
    reference = on_time(commands, batches)
    # delivery cycle of each batch: at least its own cycle plus its delay, and never before an
    # older batch (the detector's output is in stamp order; reordering is another test)
    due = np.maximum.accumulate([k + d for k, d in enumerate(delays)])
    est = estimator(history=16)
    for k in range(8):
        for v in np.flatnonzero(due == k):
            est.apply_observations(v * T, batches[v])
        est.apply_command(k * T, commands[k])
    for v in np.flatnonzero(due >= 8):
        est.apply_observations(v * T, batches[v])
    c = est.counters
    assert c.fused + c.fused_late + c.empty == 8
    assert c.fused_late == sum(1 for v in range(8) if due[v] > v and batches[v])
    np.testing.assert_allclose(est.latest.x, reference.latest.x, atol=1e-9, rtol=0)
    np.testing.assert_allclose(est.latest.cov, reference.latest.cov, atol=1e-9, rtol=0)


def test_one_cycle_late_is_fig9() -> None:
    """Fig. 9: the batch of t-1 arrives after U_{t-1} started; e4 equals the on-time estimate,
    and the prediction without it (e2) is strictly less certain."""
    commands, batches = scripted_run(2, seed=3)
    ref = on_time(commands[:1], batches[:1])
    est = estimator()
    est.apply_command(0.0, commands[0])
    e2 = est.latest.cov.copy()
    assert est.apply_observations(0.0, batches[0]) == 'fused_late'
    np.testing.assert_allclose(est.latest.x, ref.latest.x, atol=1e-12)
    np.testing.assert_allclose(est.latest.cov, ref.latest.cov, atol=1e-12)
    assert np.trace(e2[:2, :2]) > np.trace(est.latest.cov[:2, :2])
    np.testing.assert_array_equal(est.latest.prior_cov, est.latest.cov)  # no obs at t yet


def test_faults_are_counted_and_ignored() -> None:
    """Too late, duplicate, out-of-order, non-finite, unmatched and stale inputs change nothing."""
    commands, batches = scripted_run(6, seed=5)
    est = estimator(history=3)
    for k in range(5):
        est.apply_command(k * T, commands[k])
    assert est.apply_observations(4 * T, batches[4]) == 'fused_late'
    snapshot = (est.latest.x.copy(), est.latest.cov.copy())
    assert est.apply_observations(0.0, batches[0]) == 'too_late'  # left the 3-viewpoint history
    assert est.apply_observations(4 * T, batches[4]) == 'duplicate'
    assert est.apply_observations(3 * T, batches[3]) == 'out_of_order'
    assert est.apply_observations(4.5 * T, batches[4]) == 'unmatched'
    assert est.apply_observations(9 * T, batches[4]) == 'unmatched'
    bad = LandmarkObservation(np.array([1.0, np.nan]), np.array([0.0, 1.0]), np.eye(2))
    assert est.apply_observations(5 * T, [bad]) == 'non_finite'
    not_pd = LandmarkObservation(np.array([1.0, 0.0]), np.array([0.0, 1.0]), -np.eye(2))
    assert est.apply_observations(5 * T, [not_pd]) == 'non_finite'
    assert est.apply_observations(float('nan'), batches[5]) == 'non_finite'
    assert not est.apply_command(2 * T, commands[5])  # not newer than the last command
    assert not est.apply_command(5 * T, np.array([np.inf, 0.0, 0.0]))
    c = est.counters
    assert (c.too_late, c.duplicate, c.out_of_order, c.unmatched, c.non_finite) == (1, 1, 1, 2, 3)
    assert (c.stale_commands, c.bad_commands, c.commands) == (1, 1, 5)
    np.testing.assert_array_equal(est.latest.x, snapshot[0])
    np.testing.assert_array_equal(est.latest.cov, snapshot[1])


def test_out_of_order_can_be_accepted_and_is_exact() -> None:
    """With accept_out_of_order, an older batch after a newer one still gives the on-time state."""
    commands, batches = scripted_run(4, seed=8)
    ref = on_time(commands, batches)
    est = estimator(accept_out_of_order=True)
    for k in range(4):
        est.apply_command(k * T, commands[k])
    for v in (3, 1, 2, 0):
        assert est.apply_observations(v * T, batches[v]) == 'fused_late'
    np.testing.assert_allclose(est.latest.x, ref.latest.x, atol=1e-9)
    np.testing.assert_allclose(est.latest.cov, ref.latest.cov, atol=1e-9)


def test_waiting_at_a_viewpoint_keeps_stamps_matched() -> None:
    """A late command (the base waited) shifts later capture stamps, and matching follows."""
    commands, batches = scripted_run(2, seed=1)
    est = estimator()
    est.apply_command(0.0, commands[0])
    est.apply_command(T + 1.7, commands[1])  # a command stamped when the base left, 1.7 s late
    assert [v.stamp for v in est.viewpoints] == pytest.approx([0.0, T, 2 * T + 1.7])
    assert est.apply_observations(T, batches[1]) == 'fused_late'
    assert est.find(2 * T + 1.7) is est.latest


def test_capture_instants_reanchor_after_a_wait() -> None:
    """The base waited 1.7 s for command 1 and started it on receipt: the trigger at the real
    arrival re-anchors viewpoint 2 (and the prediction after it), so its detections match."""
    commands, batches = scripted_run(3, seed=2)
    est = estimator()
    assert est.anchor(0.0)
    est.apply_command(0.0, commands[0])
    assert est.anchor(T)  # arrival at viewpoint 1 as predicted
    est.apply_command(T, commands[1])  # stamped with viewpoint 1, but it started at T + 1.7
    est.apply_command(2 * T, commands[2])  # planned ahead from the predicted viewpoint 2
    assert [v.stamp for v in est.viewpoints] == pytest.approx([0.0, T, 2 * T, 3 * T])
    assert est.apply_observations(2 * T + 1.7, batches[2]) == 'unmatched'  # before the trigger
    assert est.anchor(2 * T + 1.7)
    assert [v.stamp for v in est.viewpoints] == pytest.approx([0.0, T, 2 * T + 1.7, 3 * T + 1.7])
    assert est.apply_observations(2 * T + 1.7, batches[2]) == 'fused_late'
    assert not est.anchor(0.5)  # nothing unanchored is that old
    assert est.counters.captures == 3 and est.counters.unmatched_captures == 1


def test_a_command_received_while_waiting_predicts_from_its_receipt() -> None:
    """A waiting base starts a command on receipt: the next capture is predicted from then."""
    commands, _ = scripted_run(2, seed=4)
    est = estimator()
    est.apply_command(0.0, commands[0], received=0.2)  # on time: the base was at viewpoint 0
    assert est.latest.stamp == pytest.approx(0.2 + T)
    est.apply_command(0.2 + T, commands[1], received=0.2 + T + 5.0)  # 5 s late: the base waited
    assert est.latest.stamp == pytest.approx(0.2 + 2 * T + 5.0)


def test_history_must_hold_two() -> None:
    """A history shorter than two viewpoints could not fold anything in."""
    with pytest.raises(ValueError, match='history'):
        estimator(history=1)


def test_capture_before_the_predicted_receipt_arrival_still_anchors() -> None:
    """A waiting base starts a command on its own receipt; this node may receive it later, so
    the prediction (its receipt + T) can be after the real capture: the capture still anchors
    the viewpoint, as long as it is not before the arrival without a wait."""
    est = estimator()
    assert est.anchor(0.0)
    # the base waited at viewpoint 0 and got U_0 at 40.0; this node got it 2.5 s later
    assert est.apply_command(0.0, np.array([0.5, 0.0, 0.0]), received=42.5)
    assert est.latest.stamp == pytest.approx(45.5)
    assert est.anchor(43.0)  # the real capture: 40.0 + T
    assert est.latest.stamp == pytest.approx(43.0) and est.latest.anchored
    assert est.counters.unmatched_captures == 0
    est2 = estimator()
    assert est2.anchor(0.0)
    assert est2.apply_command(0.0, np.array([0.5, 0.0, 0.0]), received=42.5)
    assert not est2.anchor(1.0)  # before any possible arrival (T after the command): no


def test_gate_lock_inflates_at_the_second_gated_viewpoint() -> None:
    """Every observation gated at two viewpoints in a row: the second is fused with the pose
    covariance inflated (counted) when two landmarks agree; one gated viewpoint alone is not."""
    rng = np.random.default_rng(3)
    truth = np.array([0.0, 0.15, 0.0, 0.0])
    lms = (np.array([2.5, 0.9]), np.array([3.0, -0.7]))
    tight = np.diag([0.02**2, 0.02**2, np.radians(0.5) ** 2, 0.0])
    est = RetroactiveEstimator(X0, tight, 0.0, D, NOISE, T)

    def obs() -> list[LandmarkObservation]:
        out = [ekf.simulate_observation(truth, lm, RIG, 1.0, rng, image_width=640) for lm in lms]
        assert all(o is not None for o in out)
        return out  # type: ignore[return-value]

    assert est.apply_observations(0.0, obs()) == 'fused'
    assert est.counters.gated == 2 and est.counters.gate_lock_inflations == 0
    np.testing.assert_array_equal(est.latest.x, X0)
    est.apply_command(0.0, np.zeros(3))  # a stop: the next viewpoint is the same place
    assert est.apply_observations(T, obs()) == 'fused'
    assert est.counters.gate_lock_inflations == 1
    assert est.latest.x[1] > 0.03  # pulled towards the truth (0 without the rule)


def test_a_batch_rejected_after_a_box_corner_step_is_fused_under_the_box() -> None:
    """A step executed near its input box's corner from a well-known state: its landmarks fail
    the gate at Eq. (3)'s prior, and the estimator with ``box_sigma`` fuses them under the
    prior widened by the box (counted ``box_fusions``); without it they stay rejected."""
    p0 = np.diag([0.005**2, 0.003**2, 0.0015**2, 0.0])
    u = np.array([0.6, 0.0, 0.0])
    std = np.sqrt(np.diag(NOISE.input_covariance(0.6)))
    # at 2.5 and -2.5 sigma: a squared distance of 35.6 from Eq. (3)'s prior, 11.6 with the box
    truth = motion.motion_model(X0, u + np.array([2.5, -2.5, 0.0]) * std, D)
    rng = np.random.default_rng(5)
    near = sorted(LANDMARKS, key=lambda lm: np.linalg.norm(lm - truth[:2] - [2.0, 0.0]))[:2]
    batch = [o for lm in near if (o := ekf.simulate_observation(truth, lm, RIG, 1.0, rng))]
    assert len(batch) == 2
    outcome = {}
    for sigma in (None, 3.0):
        est = RetroactiveEstimator(X0, p0, 0.0, D, NOISE, T, box_sigma=sigma)
        est.apply_command(0.0, u)
        view = est.latest
        assert (view.prior_box is None) == (sigma is None)
        est.apply_observations(T, batch)
        e = (truth - est.latest.x)[:3]
        outcome[sigma] = (est.counters.gated, est.counters.box_fusions, float(np.hypot(*e[:2])))
    assert outcome[None][:2] == (2, 0)
    assert outcome[3.0][:2] == (0, 1)
    assert outcome[3.0][2] < 0.5 * outcome[None][2]  # the estimate moved towards the truth


def _lone_case(pans: tuple[float, float]):  # noqa: ANN202
    """A prior at the origin and a truth beside it so that each of two landmarks, seen alone
    and noise-free at its pan, has its NIS between the lone gate and the 99.9 % gate."""
    cov = np.diag([0.05**2, 0.05**2, np.radians(2.0) ** 2, 0.0])
    lms = (np.array([3.0, 0.8]), np.array([2.6, 2.2]))

    def seen(dy: float) -> list[LandmarkObservation]:
        out = []
        for i, (lm, pan) in enumerate(zip(lms, pans, strict=True)):
            xt = np.array([0.0, dy, 0.0, pan])
            o = stereo.landmark_in_camera(xt, lm)
            c = stereo.triangulation_covariance(stereo.project_camera(o, RIG), RIG, 1.0)
            out.append(LandmarkObservation(lm, o, c, i))
        return out

    for dy in np.linspace(0.05, 0.6, 551):
        obs = seen(float(dy))
        nis = [
            ekf.innovation_nis(np.array([0.0, 0.0, 0.0, pan]), cov, o)
            for o, pan in zip(obs, pans, strict=True)
        ]
        if all(ekf.LONE_GATE_CHI2 + 1.0 < n < ekf.GATE_CHI2_999 - 2.0 for n in nis):
            return cov, obs
    raise AssertionError('no offset puts both landmarks between the gates')


def test_a_stop_carries_a_batch_that_fused_nothing() -> None:
    """A landmark alone above the lone gate is not fused; after a stop that pans the head, the
    next lone landmark is fused together with it (``carried_fusions``), both jointly judged.
    After a step that moves the base nothing is carried."""
    pans = (0.0, 0.5)
    cov, (first, second) = _lone_case(pans)
    est = RetroactiveEstimator(X0, cov, 0.0, D, NOISE, T)
    assert est.apply_observations(0.0, [first]) == 'fused'
    assert est.counters.gated == 1 and est.latest.fused_count == 0
    np.testing.assert_array_equal(est.latest.x, X0)
    est.apply_command(0.0, np.array([0.0, 0.0, pans[1]]))  # a stop: the head pans
    assert est.apply_observations(T, [second]) == 'fused'
    assert est.latest.fused_count == 2 and est.counters.carried_fusions == 1
    assert est.counters.gated == 1  # the carried landmark is not counted twice
    assert est.latest.x[1] > 0.02  # towards the truth, beside the prior
    moving = RetroactiveEstimator(X0, cov, 0.0, D, NOISE, T)
    moving.apply_observations(0.0, [first])
    moving.apply_command(0.0, np.array([0.2, 0.0, pans[1]]))
    moving.apply_observations(T, [second])
    assert moving.counters.carried_fusions == 0 and moving.latest.fused_count <= 1


def test_a_lone_landmark_seen_again_from_a_stop_passes_the_wide_gate() -> None:
    """The same landmark alone, refused by the lone gate, seen again from where the robot
    stood: the 99.9 % gate judges it, and it is fused."""
    cov, (first, _) = _lone_case((0.0, 0.5))
    est = RetroactiveEstimator(X0, cov, 0.0, D, NOISE, T)
    est.apply_observations(0.0, [first])
    assert est.latest.fused_count == 0
    est.apply_command(0.0, np.zeros(3))
    est.apply_observations(T, [first])
    assert est.latest.fused_count == 1 and est.counters.gated == 1


def test_an_empty_batch_at_a_stop_passes_the_carried_batch_on() -> None:
    """A stop whose image associated nothing: the batch carried to it goes on to the next
    stop, where the same lone landmark, seen again, is judged by the 99.9 % gate."""
    cov, (first, _) = _lone_case((0.0, 0.5))
    est = RetroactiveEstimator(X0, cov, 0.0, D, NOISE, T)
    est.apply_observations(0.0, [first])
    est.apply_command(0.0, np.zeros(3))
    assert est.apply_observations(T, []) == 'empty'
    est.apply_command(T, np.zeros(3))
    est.apply_observations(2 * T, [first])
    assert est.latest.fused_count == 1
    moved = RetroactiveEstimator(X0, cov, 0.0, D, NOISE, T)
    moved.apply_observations(0.0, [first])
    moved.apply_command(0.0, np.array([0.2, 0.0, 0.0]))
    moved.apply_observations(T, [])
    moved.apply_command(T, np.zeros(3))
    assert moved.latest.carry is None or not moved.latest.carry.observations


def test_the_input_box_is_computed_only_for_a_rejected_batch() -> None:
    """A batch that passes at the prior never computes the prediction's box; asked for, the box
    is :func:`motion_batch.predict_with_box`'s, and a re-prediction replaces it."""
    from viewplan_ros.core import motion_batch

    calls = []
    real = motion_batch.box_covariance

    def counted(*args: object) -> np.ndarray:
        calls.append(1)
        return real(*args)  # type: ignore[arg-type]

    commands, batches = scripted_run(4, seed=3)
    mp = pytest.MonkeyPatch()
    mp.setattr(motion_batch, 'box_covariance', counted)
    try:
        est = estimator(box_sigma=3.0)
        for k, (u, batch) in enumerate(zip(commands, batches, strict=True)):
            est.apply_command(k * T, u)
            est.apply_observations(k * T, batch)
        assert est.counters.fused_late == 4 and est.counters.gated == 0  # (the non-stop cycle)
        assert not calls  # every batch passed at its prior
        before, view = est.viewpoints[-2], est.latest
        _, _, box = motion_batch.predict_with_box(
            before.x, before.cov, commands[-1], D, NOISE, True, 3.0
        )
        assert box is not None and view.prior_box is not None
        np.testing.assert_array_equal(view.prior_box, box)
    finally:
        mp.undo()

"""The localizer's cycle logic (section 3.2.4, Fig. 9) without ROS: when to publish which estimate.

:class:`LocalizerCore` wraps :class:`~viewplan_ros.estimation.retroactive.RetroactiveEstimator` and
decides what the ``localizer`` node publishes on ``pose``:

* Nothing before the first capture (the camera trigger, or the first detections or command,
  anchor viewpoint 0). Then the estimate for viewpoint 0 once the start image's detections are
  fused, or ``detection_timeout`` after the capture without them.
* After command ``U_k`` left viewpoint k, the estimate for viewpoint k+1 (e4) as soon as the
  detections of viewpoint k are fused, or, if they have not arrived ``detection_timeout`` seconds
  after ``t_k``, the prediction without them, so the planner can plan ``U_{k+1}`` in time and the
  robot never stops for vision. A batch that arrives after that is still folded in at k and the
  estimate for the newest viewpoint is published again with the same stamp.

Capture instants come from the camera trigger's stamp (``camera_trigger``; on a real robot the
trigger line or the image driver's strobe time): they anchor each viewpoint to when the base
really arrived, which differs from the prediction whenever the base had to wait for a command.

Resuming (:meth:`LocalizerCore.resume`, a restarted ``localizer`` node): the history starts
from the last estimate the previous instance published (the viewpoint, its stamp, state and
covariance), not from the scenario's start pose. That estimate is marked published (the planner
has it already). Commands older than its stamp are ones the previous instance had applied (a
transient-local ``command`` history delivers them again) and are skipped (``old_commands``);
the command leaving the resumed viewpoint is applied without its receipt time (the base got it
when it was sent, not now), so its arrival prediction is not later than the real one. A capture
that arrives before the command that leads to its viewpoint (after a restart, the latched
trigger may come first) is kept and anchors that viewpoint when the command comes
(``early_captures``; it is not counted as unmatched then).

Detections arrive in the ROS ``stereo_camera`` frame (x forward, y left) and are converted here,
once, to the paper's camera axes. Detections with ``landmark_id < 0`` (unassociated) and ids not in
the map are counted and left out.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from viewplan_ros.core import stereo
from viewplan_ros.core.chi2 import CHI2_999_2DOF
from viewplan_ros.core.ekf import GATE_LOCK_INFLATION, LONE_GATE_CHI2, LandmarkObservation
from viewplan_ros.core.scenario import Scenario
from viewplan_ros.core.types import FloatArray
from viewplan_ros.estimation.retroactive import RetroactiveEstimator


@dataclass(frozen=True)
class RosDetection:
    """One detection as carried on ``detections``: ROS camera frame position and covariance."""

    landmark_id: int
    xy: FloatArray  # [x forward, y left] [m]
    cov: FloatArray  # 2x2 [m^2]


@dataclass(frozen=True)
class Estimate:
    """What to publish on ``pose``: the estimate at a viewpoint and its capture stamp."""

    index: int
    stamp: float
    x: FloatArray
    cov: FloatArray
    prior_cov: FloatArray
    fused: bool  # the detections of the previous viewpoint (or of this one, at 0) are in
    anchored: bool = False  # the stamp is the capture instant (the trigger came), not predicted


@dataclass
class LocalizerConfig:
    """Localizer settings (the node's parameters)."""

    history: int = 8
    detection_timeout: float = 1.5
    stamp_tolerance: float = 0.75
    initial_sigma_xy: float = 0.01
    initial_sigma_theta: float = 0.0087
    gate_chi2: float | None = CHI2_999_2DOF
    lone_gate_chi2: float | None = LONE_GATE_CHI2
    accept_out_of_order: bool = False
    second_order: bool = True
    box_covariance: bool = True
    # the library's only (not a node parameter): the ideal Monte Carlo can switch it off
    gate_lock_inflation: tuple[float, ...] = GATE_LOCK_INFLATION


def prediction_box(scenario: Scenario, config: LocalizerConfig) -> float | None:
    """The input box the localizer's prediction covers
    (:func:`viewplan_ros.core.motion_batch.box_covariance`): the scenario's ``truncate_sigma``
    (3, the paper's worst case, when untruncated), or None with ``box_covariance`` off."""
    if not config.box_covariance:
        return None
    trunc = scenario.noise.truncate_sigma
    return 3.0 if trunc is None else float(trunc)


@dataclass
class LocalizerCore:
    """Retroactive EKF plus the publishing rule of the module docstring."""

    scenario: Scenario
    config: LocalizerConfig = field(default_factory=LocalizerConfig)
    unknown_landmarks: int = 0
    unassociated: int = 0
    old_commands: int = 0
    early_captures: int = 0

    def __post_init__(self) -> None:
        st = self.scenario.start
        self.x0 = np.array([st.x, st.y, st.theta, 0.0])
        c = self.config
        self.cov0 = np.diag(
            [c.initial_sigma_xy**2, c.initial_sigma_xy**2, c.initial_sigma_theta**2, 0.0]
        )
        self.landmarks = {lm.id: np.array([lm.x, lm.y]) for lm in self.scenario.landmarks}
        self.estimator: RetroactiveEstimator | None = None
        self._published: dict[int, tuple[float, float, bool]] = {}
        self.index_base = 0  # viewpoint number of the history's first viewpoint (resume)
        self.resumed_stamp: float | None = None
        self._early_capture: float | None = None

    # --- inputs ------------------------------------------------------------------------------

    def resume(
        self,
        index: int,
        stamp: float,
        x: FloatArray,
        cov: FloatArray,
        anchored: bool = True,
    ) -> None:
        """Start the history from a previously published estimate (see the module text):
        viewpoint ``index`` at ``stamp`` (a capture instant if ``anchored``, else a prediction
        its trigger will correct) with state ``x`` (4) and covariance ``cov`` (4x4). Raises
        ValueError for a non-finite or ill-shaped state."""
        x = np.asarray(x, dtype=float).reshape(-1)
        cov = np.asarray(cov, dtype=float)
        if x.shape != (4,) or cov.shape != (4, 4) or not np.isfinite(stamp):
            raise ValueError('resume: expected a 4-state and a 4x4 covariance at a finite stamp')
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(cov))):
            raise ValueError('resume: the state or covariance is not finite')
        if self.estimator is not None:
            raise ValueError('resume: the history has started already')
        self.x0, self.cov0 = x.copy(), cov.copy()
        est = self._ensure(float(stamp))
        est.latest.anchored = bool(anchored)
        self.index_base = int(index)
        self.resumed_stamp = float(stamp)

    @property
    def viewpoint(self) -> int | None:
        """The newest viewpoint's number (counted from the run's start, across a resume)."""
        return None if self.estimator is None else self.index_base + self.estimator.latest.index

    def _ensure(self, stamp: float) -> RetroactiveEstimator:
        """Anchor viewpoint 0 at the first stamp seen (the start image or the first command)."""
        if self.estimator is None:
            r = self.scenario.robot
            self.estimator = RetroactiveEstimator(
                self.x0,
                self.cov0,
                stamp,
                r.wheelbase,
                self.scenario.motion_noise,
                r.cycle_time,
                history=self.config.history,
                stamp_tolerance=self.config.stamp_tolerance,
                gate_chi2=self.config.gate_chi2,
                lone_gate_chi2=self.config.lone_gate_chi2,
                gate_lock_inflation=tuple(self.config.gate_lock_inflation),
                accept_out_of_order=self.config.accept_out_of_order,
                second_order=self.config.second_order,
                box_sigma=self.box_sigma,
            )
        return self.estimator

    @property
    def box_sigma(self) -> float | None:
        """The input box the prediction covers (:func:`prediction_box`)."""
        return prediction_box(self.scenario, self.config)

    def on_capture(self, stamp: float) -> bool:
        """An image pair was captured at ``stamp`` (the camera trigger): anchor its viewpoint.

        A capture after the newest viewpoint (its command has not come yet) is kept for that
        viewpoint and counted unmatched only if another capture replaces it. The resumed
        viewpoint, if its stamp was a prediction, takes only a capture within the tolerance:
        a later one is the latched trigger of the next viewpoint, which the base reached while
        this node was down (anchoring the resumed one there would predict every later
        viewpoint a cycle late)."""
        est = self._ensure(stamp)
        latest = est.latest
        later = bool(np.isfinite(stamp)) and stamp > latest.stamp + est.tolerance
        resumed = self.resumed_stamp is not None and latest.index == 0
        if later and (latest.anchored or resumed):
            if self._early_capture is not None:
                est.counters.unmatched_captures += 1  # replaced: that one matched nothing
            self._early_capture = float(stamp)
            return True
        return est.anchor(stamp)

    def on_command(self, stamp: float, u: FloatArray, received: float | None = None) -> bool:
        """A command left the newest viewpoint at ``stamp`` (arrived at ``received``); False if
        it was refused."""
        est = self._ensure(stamp)
        if self.resumed_stamp is not None and np.isfinite(stamp):
            tol = est.stamp_tolerance or 0.0
            if stamp < self.resumed_stamp - tol:
                self.old_commands += 1  # applied by the previous instance already
                return True
            if est.latest.index == 0 and abs(stamp - self.resumed_stamp) <= tol:
                received = None  # the base got it when it was sent, before this restart
        ok = est.apply_command(stamp, u, received)
        if ok and self._early_capture is not None:
            early, self._early_capture = self._early_capture, None
            if est.anchor(early):
                self.early_captures += 1
        return ok

    def on_detections(self, stamp: float, detections: Sequence[RosDetection]) -> str:
        """Fuse a batch of detections captured at ``stamp``; returns the estimator's outcome."""
        est = self._ensure(stamp)
        observations = []
        for d in detections:
            if d.landmark_id < 0:
                self.unassociated += 1
                continue
            landmark = self.landmarks.get(d.landmark_id)
            if landmark is None:
                self.unknown_landmarks += 1
                continue
            o = stereo.ros_to_camera(np.asarray(d.xy, dtype=float))
            cov = stereo.covariance_ros_to_camera(np.asarray(d.cov, dtype=float))
            observations.append(LandmarkObservation(landmark, o, cov, d.landmark_id))
        return est.apply_observations(stamp, observations)

    # --- output ------------------------------------------------------------------------------

    def due(self, now: float) -> Estimate | None:
        """The estimate to publish now, or None if nothing new is due."""
        if self.estimator is None:
            return None
        latest = self.estimator.latest
        views = self.estimator.viewpoints
        if latest.index == 0:
            if self.resumed_stamp is not None:
                return None  # the previous instance published it (the planner has it)
            source = latest
        elif len(views) >= 2:
            source = views[-2]
        else:
            return None
        fused = source.observations is not None
        timed_out = now >= source.stamp + self.config.detection_timeout
        if not (fused or timed_out):
            return None
        key = (latest.stamp, round(float(latest.cov.trace()), 15), fused)
        if self._published.get(latest.index) == key:
            return None
        self._published = {latest.index: key}
        return Estimate(
            self.index_base + latest.index,
            latest.stamp,
            latest.x.copy(),
            latest.cov.copy(),
            latest.prior_cov.copy(),
            fused,
            latest.anchored,
        )

    def counters(self) -> dict[str, int]:
        """Every counter, for diagnostics."""
        base = self.estimator.counters.as_dict() if self.estimator else {}
        return {
            **base,
            'unassociated': self.unassociated,
            'unknown_landmarks': self.unknown_landmarks,
            'old_commands': self.old_commands,
            'early_captures': self.early_captures,
        }

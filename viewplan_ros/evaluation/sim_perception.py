"""The product's perception and fusion inside the Monte Carlo, in one process (no rclpy, no DDS).

``viewplan-evaluate --perception rendered`` (:mod:`viewplan_ros.evaluation.monte_carlo`) runs at
every viewpoint what the nodes run over DDS:

* ``stereo_camera_sim``: the stereo pair rendered from the *true* state with the simulator's
  renderer (:class:`sim_nodes.render.StereoRenderer`, pixel noise drawn from the run's generator);
* ``segment_detector``: :class:`~viewplan_ros.perception.detector.SegmentDetector` with the node's
  default configuration (:func:`detector_config`), given the pose the localizer published for
  that viewpoint and the true pan (the head's encoder is exact, ``sigma_pan_deg = 0``);
* ``localizer``: :class:`~viewplan_ros.estimation.localizer.LocalizerCore`, the class the node
  wraps, fed the capture (the camera trigger), the command leaving the viewpoint and then the
  detections, converted to the ROS camera frame and back as on the ``detections`` topic. Its
  published estimate for the next viewpoint (:meth:`LocalizerCore.due`) is what the planner plans
  from.

This is the non-stop cycle of section 3.2.4 (Fig. 9): the command leaving viewpoint k is planned
from the estimate at k, which holds the observations up to k-1; the detections of k are fused
at k while the robot moves and predicted through that command. Viewpoint 0 is no different:
over DDS the detector needs the localizer's pose of viewpoint 0, which comes after
``detection_timeout`` without detections, so the first command is planned from the start
estimate and the start image is fused at 0 afterwards. The head starts at pan 0.

``viewplan-evaluate --perception ideal`` fuses through the same localizer core
(:class:`IdealPerception`): only the observations differ, the landmarks the plan chose, seen from
the truth with their right ids, and viewpoint 0's pan is the one chosen for them.

The simulation knows which landmark each segment came from, so it counts associations that are
wrong (:func:`viewplan_ros.evaluation.truth.wrong_association`) and the NEES of every fused
estimate.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from sim_nodes.render import StereoRenderer
from viewplan_ros.core import stereo
from viewplan_ros.core.ekf import LandmarkObservation
from viewplan_ros.core.scenario import Scenario
from viewplan_ros.core.types import FloatArray
from viewplan_ros.estimation.localizer import LocalizerConfig, LocalizerCore, RosDetection
from viewplan_ros.evaluation import truth
from viewplan_ros.perception.detector import DetectorConfig, SegmentDetector

PERCEPTIONS = ('rendered', 'ideal')


def detector_config(scenario: Scenario) -> DetectorConfig:
    """The ``segment_detector`` node's configuration with its default parameters: the library
    defaults and the scenario's pixel noise (``sigma_pixel: -1``); ``test_sim_perception``
    checks the node's parameter defaults against this."""
    return DetectorConfig(sigma_pixel=float(scenario.noise.sigma_pixel))


@dataclass(frozen=True)
class Fused:
    """What one viewpoint's batch did: the prior and posterior at the viewpoint, and counts."""

    prior_x: FloatArray
    prior_cov: FloatArray
    x: FloatArray
    cov: FloatArray
    fused: int  # observations the filter took (0: an empty batch)
    wrong: int  # associations of a segment with a landmark it did not come from


# The observations of one viewpoint from the true state: (x_true, landmark ids, generator).
Observe = Callable[[FloatArray, Sequence[int], np.random.Generator], list[LandmarkObservation]]


class _Fusion:
    """The localizer core of one run and what both perceptions do with it: the capture's
    anchor, the command, the batch's outcome, the published estimate (build per run: the core
    keeps state)."""

    def __init__(self, scenario: Scenario, localizer: LocalizerConfig | None) -> None:
        self.scenario = scenario
        self.core = LocalizerCore(scenario, localizer or LocalizerConfig())

    @property
    def initial(self) -> tuple[FloatArray, FloatArray]:
        """The localizer's start state and covariance (the scenario's start, its sigmas)."""
        return self.core.x0.copy(), self.core.cov0.copy()

    def command(self, stamp: float, u: FloatArray) -> None:
        """The command leaving the viewpoint captured at ``stamp``."""
        self.core.on_command(stamp, np.asarray(u, dtype=float))

    def _fused(self, stamp: float, wrong: int) -> Fused:
        est = self.core.estimator
        assert est is not None
        view = est.find(stamp)
        assert view is not None, 'the capture left the history'
        fused = view.fused_count if view.observations else 0
        return Fused(
            view.prior_x.copy(),
            view.prior_cov.copy(),
            view.x.copy(),
            view.cov.copy(),
            fused,
            wrong,
        )

    def published(self, now: float) -> tuple[FloatArray, FloatArray]:
        """The estimate the localizer publishes by ``now`` (the newest viewpoint's)."""
        e = self.core.due(now)
        if e is None:  # nothing new: the newest viewpoint as it stands
            est = self.core.estimator
            assert est is not None
            return est.latest.x.copy(), est.latest.cov.copy()
        return e.x, e.cov


class IdealPerception(_Fusion):
    """``ideal``: the landmarks the plan chose, observed from the truth with their right ids by
    ``observe``, fused by the localizer core as the rendered detections are (the same gates,
    stops and carried batches); the start state ``x0``/``cov0`` is the Monte Carlo's."""

    def __init__(
        self,
        scenario: Scenario,
        x0: FloatArray,
        cov0: FloatArray,
        observe: Observe,
        localizer: LocalizerConfig | None = None,
    ) -> None:
        super().__init__(scenario, localizer)
        self.core.x0 = np.array(x0, dtype=float)
        self.core.cov0 = np.array(cov0, dtype=float)
        self.observe = observe
        self._pending: tuple[float, list[LandmarkObservation]] | None = None

    def capture(
        self,
        stamp: float,
        x_true: FloatArray,
        x_pred: FloatArray,
        cov_pred: FloatArray,
        rng: np.random.Generator,
        landmarks: Sequence[int] = (),
    ) -> None:
        """The landmarks ``landmarks`` observed at ``stamp`` from the truth (the prediction is
        not used: the association is perfect)."""
        self.core.on_capture(stamp)
        self._pending = (stamp, self.observe(x_true, landmarks, rng))

    def fuse(self) -> Fused:
        """The observations of the last capture fused at its viewpoint."""
        assert self._pending is not None, 'fuse() before capture()'
        stamp, observations = self._pending
        self._pending = None
        est = self.core.estimator
        assert est is not None
        est.apply_observations(stamp, observations)
        return self._fused(stamp, 0)


class RenderedPerception(_Fusion):
    """Renderer, detector and localizer core of one run (build per run: the core keeps state)."""

    def __init__(
        self,
        scenario: Scenario,
        renderer: StereoRenderer,
        detector: SegmentDetector,
        localizer: LocalizerConfig | None = None,
    ) -> None:
        super().__init__(scenario, localizer)
        self.renderer = renderer
        self.detector = detector
        self.landmarks = {lm.id: np.array([lm.x, lm.y]) for lm in scenario.landmarks}
        self._pending: tuple[float, list[RosDetection], int] | None = None

    def capture(
        self,
        stamp: float,
        x_true: FloatArray,
        x_pred: FloatArray,
        cov_pred: FloatArray,
        rng: np.random.Generator,
        landmarks: Sequence[int] = (),
    ) -> None:
        """The camera captures at ``stamp`` from the truth; the detector searches with the
        published prediction ``(x_pred, cov_pred)`` (4-state; its pan is the true one) for the
        landmarks it finds in the map (not ``landmarks``, the plan's choice)."""
        self.core.on_capture(stamp)
        left, right = self.renderer.render(x_true, rng)
        prior = np.array([x_pred[0], x_pred[1], x_pred[2], x_true[3]], dtype=float)
        cov = np.zeros((4, 4))
        cov[:3, :3] = np.asarray(cov_pred, dtype=float)[:3, :3]
        result = self.detector.detect(left, right, prior, cov)
        dets = []
        wrong = 0
        for d in result.associated:
            lm = self.landmarks.get(d.landmark_id)
            if lm is not None and truth.wrong_association(x_true, d.o, d.cov, lm):
                wrong += 1
            dets.append(
                RosDetection(
                    d.landmark_id,
                    stereo.camera_to_ros(d.o),
                    stereo.covariance_camera_to_ros(d.cov),
                )
            )
        self._pending = (stamp, dets, wrong)

    def fuse(self) -> Fused:
        """The detections of the last capture reach the localizer and are fused there."""
        assert self._pending is not None, 'fuse() before capture()'
        stamp, dets, wrong = self._pending
        self._pending = None
        self.core.on_detections(stamp, dets)
        return self._fused(stamp, wrong)

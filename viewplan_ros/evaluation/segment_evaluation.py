"""Measure the detector on rendered stereo pairs (used by the tests and ``viewplan-bench``).

For a scenario, :func:`evaluate` draws predicted viewpoints in free space, a predicted covariance
from one motion step (Eq. 3) of a well-localized robot, and the *true* pose from that Gaussian
(untruncated, so the tails are exercised). It renders the pair the true pose sees
(``sim_nodes.render``), runs :class:`~viewplan_ros.perception.detector.SegmentDetector` with the
predicted pose and covariance, and scores each associated detection against the renderer's
ground truth (``landmark_views``):

* *correct*: the detection's columns are within ``match_tolerance_px`` (3 px, three times the
  paper's pixel error) of the associated landmark's true columns in both images;
* *false*: anything else (a wrong landmark, a distractor edge, an invisible landmark);
* *in region*: the detected columns lie inside the landmark's predicted 3-sigma interval in both
  images (``wide_sigma`` for an association of the wide search, ``mode == 'wide'``), recomputed
  here from Eq. (13), (14) independently of the detector's own window;
* *truth in region*: for every visible landmark the detector searched, whether its true columns
  lie inside that interval (the check that Eq. 14's covariance is right);
* *recall*: correct associations / landmarks visible in both images whose whole extent is in the
  image and that the detector searched with the whole search interval inside both images (the
  paper's visibility, section 3.3).

No rclpy here.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np
from numpy.typing import NDArray
from shapely.geometry import Point
from shapely.ops import unary_union

from viewplan_ros.core import motion, stereo
from viewplan_ros.core.types import FloatArray
from viewplan_ros.perception.detector import DetectionResult, DetectorConfig, SegmentDetector
from viewplan_ros.perception.segments import ImageGeometry

if TYPE_CHECKING:
    from viewplan_ros.core.scenario import Scenario

# bins of the predicted position 3-sigma (semi-major axis of the x-y ellipse) [m]
UNCERTAINTY_BINS = (0.0, 0.2, 0.4, 0.8)


class Detector(Protocol):
    """What :func:`evaluate` runs: :meth:`SegmentDetector.detect` or a stand-in."""

    def detect(
        self,
        left: NDArray[np.uint8],
        right: NDArray[np.uint8],
        x: FloatArray,
        cov: FloatArray,
        geometry: ImageGeometry | None = None,
    ) -> DetectionResult: ...


def position_3sigma(cov: FloatArray) -> float:
    """Semi-major axis of the 3-sigma ellipse of the x-y block of ``cov`` [m]."""
    return 3.0 * math.sqrt(max(float(np.linalg.eigvalsh(np.asarray(cov)[:2, :2])[-1]), 0.0))


@dataclass
class EvaluationReport:
    """Counts and rates of one :func:`evaluate` run."""

    scenario: str
    pairs: int = 0
    associated: int = 0
    correct: int = 0
    false: int = 0
    in_region: int = 0
    visible: int = 0
    found: int = 0
    truth_checked: int = 0
    truth_in_region: int = 0
    in_view: int = 0
    in_view_found: int = 0
    frames_in_view: int = 0
    frames_found: int = 0
    times: list[float] = field(default_factory=list)
    false_examples: list[str] = field(default_factory=list)
    # per pair: position 3-sigma [m], visible, found, associated, false, in view, in view found
    per_pair: list[tuple[float, int, int, int, int, int, int]] = field(default_factory=list)

    @property
    def in_region_rate(self) -> float:
        """Fraction of associated detections inside their predicted 3-sigma region."""
        return self.in_region / self.associated if self.associated else float('nan')

    @property
    def false_rate(self) -> float:
        """Fraction of associated detections that are false."""
        return self.false / self.associated if self.associated else float('nan')

    @property
    def recall(self) -> float:
        """Fraction of visible, searched landmarks that were correctly associated."""
        return self.found / self.visible if self.visible else float('nan')

    @property
    def recall_in_view(self) -> float:
        """Fraction of the searched landmarks wholly in view in both images (whatever the
        reporting rules say) that were correctly associated."""
        return self.in_view_found / self.in_view if self.in_view else float('nan')

    @property
    def frames_found_rate(self) -> float:
        """Fraction of the pairs with a searched landmark wholly in view that got at least one
        correct association (a pair with none leaves the robot without an update)."""
        return self.frames_found / self.frames_in_view if self.frames_in_view else float('nan')

    @property
    def truth_in_region_rate(self) -> float:
        """Fraction of visible landmarks whose true columns are inside the predicted region."""
        return self.truth_in_region / self.truth_checked if self.truth_checked else float('nan')

    def by_uncertainty(self, edges: tuple[float, ...] = UNCERTAINTY_BINS) -> list[UncertaintyBin]:
        """The counts per bin of position 3-sigma ``[edges[i], edges[i+1])`` [m] (the last
        bin is open above)."""
        out = []
        hi_edges = (*edges[1:], math.inf)
        for lo, hi in zip(edges, hi_edges, strict=True):
            rows = [r for r in self.per_pair if lo <= r[0] < hi]
            visible, found, associated, false, in_view, in_view_found = (
                int(sum(r[k] for r in rows)) for k in range(1, 7)
            )
            frames = sum(1 for r in rows if r[5] > 0)
            frames_found = sum(1 for r in rows if r[5] > 0 and r[6] > 0)
            out.append(
                UncertaintyBin(
                    lo,
                    hi,
                    len(rows),
                    visible,
                    found,
                    associated,
                    false,
                    in_view,
                    in_view_found,
                    frames,
                    frames_found,
                )
            )
        return out

    def uncertainty_table(self, edges: tuple[float, ...] = UNCERTAINTY_BINS) -> str:
        """Recall, in-view recall, pairs with an association and false rate per bin."""
        lines = []
        for b in self.by_uncertainty(edges):
            lines.append(
                f'{self.scenario} 3sigma {b.lo:.1f}-{b.hi:.1f} m ({b.pairs} pairs): '
                f'recall={_rate(b.found, b.visible)} in_view={_rate(b.in_view_found, b.in_view)} '
                f'pairs_found={_rate(b.frames_found, b.frames_in_view)} '
                f'false={_rate(b.false, b.associated, 4)}'
            )
        return '\n'.join(lines)

    def summary(self) -> str:
        """One line with the figures."""
        t = np.array(self.times) * 1e3 if self.times else np.array([np.nan])
        return (
            f'{self.scenario}: pairs={self.pairs} associated={self.associated} '
            f'in3sigma={self.in_region_rate:.4f} false={self.false_rate:.4f} '
            f'recall={self.recall:.3f} ({self.found}/{self.visible}) '
            f'in_view={self.recall_in_view:.3f} ({self.in_view_found}/{self.in_view}) '
            f'pairs_found={self.frames_found_rate:.3f} '
            f'truth_in_region={self.truth_in_region_rate:.4f} '
            f'detect_ms median={np.median(t):.2f} p95={np.percentile(t, 95):.2f}'
        )


@dataclass(frozen=True)
class UncertaintyBin:
    """Counts of the pairs whose predicted position 3-sigma lies in ``[lo, hi)`` [m]."""

    lo: float
    hi: float
    pairs: int
    visible: int
    found: int
    associated: int
    false: int
    in_view: int
    in_view_found: int
    frames_in_view: int
    frames_found: int


def _rate(num: int, den: int, digits: int = 3) -> str:
    return f'{num / den:.{digits}f} ({num}/{den})' if den else 'nan (0/0)'


def predicted_covariance(
    rng: np.random.Generator, scenario: Scenario, wide: bool = False
) -> FloatArray:
    """A covariance predicted through one step (Eq. 3) from a small post-update covariance.

    With ``wide``, the prior is drawn from a range (position sigma 1-8 cm, heading sigma
    0.5-3 deg) and predicted through zero to three steps of random length: the predicted
    position 3-sigma then spans about 0.03-1.2 m, as between fusions in a narrow passage.
    """
    robot = scenario.robot
    sigma_pan = scenario.noise.sigma_pan
    if wide:
        sp = float(rng.uniform(0.01, 0.08))
        sh = math.radians(float(rng.uniform(0.5, 3.0)))
        cov = np.diag([sp**2, sp**2, sh**2, sigma_pan**2])
        steps = int(rng.integers(0, 4))
    else:
        cov = np.diag([0.03**2, 0.03**2, math.radians(1.5) ** 2, sigma_pan**2])
        steps = 1
    x = np.zeros(4)
    for _ in range(steps):
        s = float(rng.uniform(0.3, robot.s_max))
        lam = float(rng.uniform(-0.15, 0.15))
        x, cov = motion.predict(
            x,
            cov,
            np.array([s, lam, 0.0]),
            robot.wheelbase,
            scenario.motion_noise,
        )
    return cov


def sample_viewpoints(
    scenario: Scenario, n: int, rng: np.random.Generator, wide: bool = False
) -> list[tuple[FloatArray, FloatArray]]:
    """``n`` predicted viewpoints ``(x_hat, cov)`` in free space, looking at a landmark.

    The position is uniform in free space (clear of the obstacle regions by 0.1 m) within the
    bounding box of the start, the goal and the landmarks; the viewing direction points at a
    random landmark within 6 m, within the pan limit of a random heading, like the planner's pan
    toward its chosen landmarks (section 3.3).
    """
    regions = unary_union(scenario.obstacle_regions()).buffer(0.1)
    lms = np.array([[lm.x, lm.y] for lm in scenario.landmarks])
    pts = np.vstack([lms, [[scenario.start.x, scenario.start.y]], [scenario.goal]])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pan_limit = float(scenario.camera.pan_limit)
    out: list[tuple[FloatArray, FloatArray]] = []
    while len(out) < n:
        p = rng.uniform(lo, hi)
        if regions.contains(Point(*p)):
            continue
        rel = lms - p
        dist = np.hypot(rel[:, 0], rel[:, 1])
        near = np.flatnonzero((dist > 0.8) & (dist < 6.0))
        if near.size == 0:
            continue
        k = int(rng.choice(near))
        view = math.atan2(rel[k, 1], rel[k, 0]) + float(rng.normal(0.0, 0.15))
        phi = float(rng.uniform(-min(pan_limit, 0.8), min(pan_limit, 0.8)))
        theta = view - phi
        cov = predicted_covariance(rng, scenario, wide)
        out.append((np.array([p[0], p[1], theta, phi]), cov))
    return out


def evaluate(
    scenario: Scenario,
    n: int,
    seed: int = 0,
    config: DetectorConfig | None = None,
    match_tolerance_px: float = 3.0,
    wide: bool = False,
    detector: Detector | None = None,
) -> EvaluationReport:
    """Run the detector on ``n`` rendered pairs and score it (see the module docstring).

    ``wide``: predicted covariances from :func:`predicted_covariance` with ``wide=True`` (for
    recall against the size of the uncertainty, :meth:`EvaluationReport.by_uncertainty`);
    ``detector``: a ready detector with ``detect`` (default: a :class:`SegmentDetector` for the
    scenario with ``config``).
    """
    from sim_nodes import render  # the simulator's renderer: same geometry as the camera node

    rng = np.random.default_rng(seed)
    cam = scenario.camera
    if config is None:
        config = DetectorConfig(sigma_pixel=float(scenario.noise.sigma_pixel))
    if detector is None:
        detector = SegmentDetector.from_scenario(scenario, config)
    geometry = ImageGeometry.centred(cam.image_width, cam.image_height, cam.height)
    rig = cam.rig
    report = EvaluationReport(scenario=scenario.name)
    by_id = {lm.id: lm for lm in scenario.landmarks}
    for x_hat, cov in sample_viewpoints(scenario, n, rng, wide):
        x_true = rng.multivariate_normal(x_hat, cov + 1e-12 * np.eye(4))
        left, right = render.render_pair(scenario, x_true, rng)
        views = {v.id: v for v in render.landmark_views(scenario, x_true)}
        t0 = time.perf_counter()
        result = detector.detect(left, right, x_hat, cov, geometry)
        report.times.append(time.perf_counter() - t0)
        report.pairs += 1
        before = (report.visible, report.found, report.associated, report.false)
        searched = {r.landmark_id for r in result.regions if r.inside or config.associate_border}
        correct_ids: set[int] = set()
        for d in result.associated:
            report.associated += 1
            lm = by_id[d.landmark_id]
            xy = np.array([lm.x, lm.y])
            image = stereo.project(x_hat, xy, rig)  # Eq. (13)
            cov_i = stereo.projection_covariance(x_hat, cov, xy, rig)  # Eq. (14)
            sig = np.sqrt(np.diag(cov_i) + config.sigma_pixel**2)
            # the region of the search that made the association: the wide one's for 'wide'
            k = config.wide_sigma if result.mode == 'wide' else config.region_sigma
            if np.all(np.abs(np.array([d.xl, d.xr]) - image) <= k * sig):
                report.in_region += 1
            v = views[d.landmark_id]
            u_l, u_r = d.xl + geometry.cx_left, d.xr + geometry.cx_right
            # At the landmark's true projection in both images (within the tolerance) is correct,
            # whatever the renderer's visibility flag says (it is strict at image borders and
            # occluding edges); anything else -- another landmark's edge, a distractor -- is not.
            ok = bool(
                np.isfinite(v.u_left)
                and abs(u_l - v.u_left) <= match_tolerance_px
                and abs(u_r - v.u_right) <= match_tolerance_px
            )
            if ok:
                report.correct += 1
                correct_ids.add(d.landmark_id)
            else:
                report.false += 1
                if len(report.false_examples) < 20:
                    report.false_examples.append(
                        f'id={d.landmark_id} det=({u_l:.1f},{u_r:.1f}) '
                        f'true=({v.u_left:.1f},{v.u_right:.1f}) vis={v.visible} '
                        f'x_hat={np.round(x_hat, 3).tolist()} x={np.round(x_true, 3).tolist()}'
                    )
        for lid in searched:
            v = views[lid]
            whole = v.visible and v.v_top >= 0.0 and v.v_bottom <= cam.image_height - 1
            if not whole:
                continue
            lm = by_id[lid]
            xy = np.array([lm.x, lm.y])
            image = stereo.project(x_hat, xy, rig)
            cov_i = stereo.projection_covariance(x_hat, cov, xy, rig)
            sig = np.sqrt(np.diag(cov_i) + config.sigma_pixel**2)
            true_i = np.array([v.u_left - geometry.cx_left, v.u_right - geometry.cx_right])
            report.truth_checked += 1
            if np.all(np.abs(true_i - image) <= config.region_sigma * sig):
                report.truth_in_region += 1
            report.visible += 1
            if lid in correct_ids:
                report.found += 1
        # in view: searched, wholly visible in both images, whatever the reporting rules say
        in_view = in_view_found = 0
        for region in result.regions:
            v = views[region.landmark_id]
            if v.visible and v.v_top >= 0.0 and v.v_bottom <= cam.image_height - 1:
                in_view += 1
                in_view_found += region.landmark_id in correct_ids
        report.in_view += in_view
        report.in_view_found += in_view_found
        report.frames_in_view += in_view > 0
        report.frames_found += in_view > 0 and in_view_found > 0
        after = (report.visible, report.found, report.associated, report.false)
        visible, found, associated, false = (
            int(b - a) for a, b in zip(before, after, strict=True)
        )
        report.per_pair.append(
            (position_3sigma(cov), visible, found, associated, false, in_view, in_view_found)
        )
    return report

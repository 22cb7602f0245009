"""Benchmark: the section-4 detector per 640x480 pair, and OpenCV's LSD on the same images.

For every shipped scenario, predicted viewpoints and covariances are drawn as in
:mod:`viewplan_ros.evaluation.segment_evaluation` (free space, one motion step of uncertainty, the
true pose drawn from it), the pair is rendered by ``sim_nodes.render`` and

* our detector (horizontal derivative, segments in the search regions, DP stereo matching,
  triangulation, association) is timed per pair;
* ``cv2.createLineSegmentDetector`` runs over both full frames, timed per pair; its *recall* is
  the fraction of visible landmarks (whole extent in the image, and whose whole search interval
  is predicted inside both images, the ones our detector reports) for which
  it returns, in both images, a segment within 10 degrees of vertical, within 3 px of the
  landmark's true column at the landmark's middle row, and covering at least half of its rows.
  LSD has no stereo matching or association: that is a generous test for it.

Two recall figures of ours: of the landmarks reported by the visibility rule of section 3.3 at
the predicted pose (as for LSD), and *in view*: of every searched landmark wholly visible in both
images, whatever the reporting rules say. The last rows: the in-view recall on lab_13m with
predicted covariances drawn wide (``segment_evaluation.predicted_covariance(wide=True)``), for a
predicted position 3-sigma of 0.4 m or more, and the fraction of those pairs that get at least
one correct association.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from viewplan_ros.cli.benchmarks import Row
from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.evaluation.segment_evaluation import evaluate, sample_viewpoints
from viewplan_ros.perception.detector import DetectorConfig, SegmentDetector
from viewplan_ros.perception.segments import ImageGeometry

SCENARIOS = Path(__file__).resolve().parents[3] / 'config' / 'scenarios'
TARGET_MS = 5.0


def _lsd_hits(lines: np.ndarray | None, u: float, v_top: float, v_bottom: float) -> bool:
    """Whether LSD found the vertical segment at column ``u`` spanning ``v_top..v_bottom``."""
    if lines is None or len(lines) == 0:
        return False
    seg = np.asarray(lines, dtype=float).reshape(-1, 4)  # (N, 1, 4) in OpenCV 4, (N, 4) in 5
    x1, y1, x2, y2 = seg.T
    dy = y2 - y1
    vertical = np.abs(x2 - x1) <= np.tan(np.radians(10.0)) * np.abs(dy)
    v_mid = 0.5 * (v_top + v_bottom)
    with np.errstate(divide='ignore', invalid='ignore'):
        x_at = x1 + (x2 - x1) * (v_mid - y1) / dy
    lo, hi = np.minimum(y1, y2), np.maximum(y1, y2)
    overlap = np.minimum(hi, v_bottom) - np.maximum(lo, v_top)
    ok = vertical & (np.abs(x_at - u) <= 3.0) & (overlap >= 0.5 * (v_bottom - v_top))
    return bool(ok.any())


def run(quick: bool = False) -> list[Row]:
    """Per-pair time of our detector and of LSD, and both recalls, over every scenario."""
    from sim_nodes import render

    n = 10 if quick else 60
    ours: list[float] = []
    lsd_times: list[float] = []
    visible = found = lsd_found = in_view = in_view_found = 0
    lsd = cv2.createLineSegmentDetector()
    for path in sorted(SCENARIOS.glob('*.yaml')):
        scenario = load_scenario(path)
        cam = scenario.camera
        detector = SegmentDetector.from_scenario(
            scenario, DetectorConfig(sigma_pixel=scenario.noise.sigma_pixel)
        )
        geometry = ImageGeometry.centred(cam.image_width, cam.image_height, cam.height)
        rng = np.random.default_rng(7)
        for x_hat, cov in sample_viewpoints(scenario, n, rng):
            x_true = rng.multivariate_normal(x_hat, cov + 1e-12 * np.eye(4))
            left, right = render.render_pair(scenario, x_true, rng)
            detector.detect(left, right, x_hat, cov, geometry)  # warm caches
            t0 = time.perf_counter()
            result = detector.detect(left, right, x_hat, cov, geometry)
            ours.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            lines_l = lsd.detect(left)[0]
            lines_r = lsd.detect(right)[0]
            lsd_times.append(time.perf_counter() - t0)
            views = {v.id: v for v in render.landmark_views(scenario, x_true)}
            got = {
                d.landmark_id
                for d in result.associated
                if abs(d.xl + geometry.cx_left - views[d.landmark_id].u_left) <= 3.0
                and abs(d.xr + geometry.cx_right - views[d.landmark_id].u_right) <= 3.0
            }
            for region in result.regions:
                v = views[region.landmark_id]
                if v.visible and v.v_top >= 0.0 and v.v_bottom <= cam.image_height - 1:
                    in_view += 1
                    in_view_found += region.landmark_id in got
                if not region.inside:  # not reported: wholly visible regions only (section 3.3)
                    continue
                v = views[region.landmark_id]
                if not (v.visible and v.v_top >= 0.0 and v.v_bottom <= cam.image_height - 1):
                    continue
                visible += 1
                found += region.landmark_id in got
                lsd_found += _lsd_hits(lines_l, v.u_left, v.v_top, v.v_bottom) and _lsd_hits(
                    lines_r, v.u_right, v.v_top, v.v_bottom
                )
    med = float(np.median(ours)) * 1e3
    lab = load_scenario(SCENARIOS / 'lab_13m.yaml')
    wide = evaluate(lab, 40 if quick else 200, seed=23, wide=True)
    big = [b for b in wide.by_uncertainty() if b.lo >= 0.4]
    big_in_view = sum(b.in_view for b in big)
    big_frames = sum(b.frames_in_view for b in big)
    return [
        Row(
            'detector',
            'detect+match+triangulate+associate per 640x480 pair, median',
            med,
            'ms',
            f'<= {TARGET_MS:g} ms',
            med <= TARGET_MS,
        ),
        Row('detector', 'same, 95th percentile', float(np.percentile(ours, 95)) * 1e3, 'ms'),
        Row('detector', 'recall of visible landmarks (ours)', found / max(visible, 1), ''),
        Row(
            'detector',
            'recall of searched landmarks in view (ours)',
            in_view_found / max(in_view, 1),
            '',
        ),
        Row(
            'detector',
            'lab_13m, predicted 3-sigma >= 0.4 m: recall of landmarks in view',
            sum(b.in_view_found for b in big) / max(big_in_view, 1),
            '',
        ),
        Row(
            'detector',
            'lab_13m, predicted 3-sigma >= 0.4 m: pairs with an association',
            sum(b.frames_found for b in big) / max(big_frames, 1),
            '',
        ),
        Row(
            'detector',
            'cv2 LSD over both full frames, median',
            float(np.median(lsd_times)) * 1e3,
            'ms',
        ),
        Row(
            'detector',
            'recall of visible landmarks (LSD, both images)',
            lsd_found / max(visible, 1),
            '',
        ),
    ]

"""Step 7 of the detector: which associations are reported.

Step 1's visibility rules (section 3.3: whole window in both images, no occluder within the
lateral uncertainty, corners, range) decide which landmarks' associations are reported at the
predicted pose. :func:`reported` applies them, and, when a landmark pair was associated
(``report_from_pair``), judges the landmarks they held back again from the pose the pair
implies fused with the prediction (:meth:`SearchWindows.visible_from`): with a large predicted
uncertainty the windows leave the image although the landmarks are in plain view. Not for
corners, and only when a third landmark supports the pair or one of the pair passed step 1.
When nothing passes, ``report_when_empty`` reports the associations of landmarks on faces all
the same.

Used by :class:`viewplan_ros.perception.detector.SegmentDetector`; imports no rclpy.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from viewplan_ros.core.types import FloatArray
from viewplan_ros.perception.segments import ImageGeometry, SearchRegion
from viewplan_ros.perception.windows import SearchWindows

if TYPE_CHECKING:  # the detector module imports this one
    from viewplan_ros.perception.detector import DetectionResult, MapLandmark


def reported(
    assignment: dict[int, int],
    x: FloatArray,
    regions: list[tuple[MapLandmark, SearchRegion]],
    geometry: ImageGeometry,
    result: DetectionResult,
    windows: SearchWindows,
) -> tuple[dict[int, int], list[int]]:
    """Step 7: the associations (pair index -> landmark id) the reporting rules let through,
    and the landmark ids they let through, for the association step's ``result`` (its mode,
    pair, support and implied pose) at the predicted pose ``x``."""
    cfg = windows.config
    if cfg.associate_border:
        return assignment, sorted(r.landmark_id for _, r in regions)
    by_id = {lm.id: lm for lm, _ in regions}
    inside = {r.landmark_id for _, r in regions if r.inside}
    if (
        cfg.report_from_pair
        and result.mode == 'pair'
        and result.implied_pose is not None
        and result.implied_cov is not None
        and result.pair_landmarks is not None
        and (result.support >= 1 or inside.intersection(result.pair_landmarks))
    ):
        # Section 3.3's visibility again, from the pose the pair established: with a
        # large predicted uncertainty the predicted windows leave the image or reach an
        # occluding edge, although the landmark is plainly in view. Only when a third
        # landmark supports the pair or one of the pair is reported anyway, and not for
        # corners (measured: those are where the false associations came from).
        extra = sorted(v for v in set(assignment.values()) - inside if not by_id[v].corner)
        inside |= windows.visible_from(
            result.implied_pose, result.implied_cov, float(x[3]), extra, geometry
        )
    ids = sorted(inside)
    kept = {k: v for k, v in assignment.items() if v in inside}
    if not kept and cfg.report_when_empty:
        # nothing passed the reporting rules: report the associations of landmarks on
        # faces anyway (not corners), and let the filter's gates judge them
        kept = {k: v for k, v in assignment.items() if not by_id[v].corner}
        ids = sorted(set(kept.values()))
    return kept, ids

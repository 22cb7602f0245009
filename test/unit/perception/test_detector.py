"""SegmentDetector on its own: the search regions of a known pose (step 1), a rendered pair
associated with the right landmarks (steps 1-8), and the invariants of the association
(step 6, :func:`viewplan_ros.perception.association.associate`)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_nodes.render import StereoRenderer
from viewplan_ros.core import stereo
from viewplan_ros.core.chi2 import CHI2_3SIGMA_2DOF, CHI2_3SIGMA_3DOF
from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.evaluation import truth
from viewplan_ros.evaluation.sim_perception import detector_config
from viewplan_ros.perception.association import (
    AssociationParams,
    Triangulated,
    associate,
)
from viewplan_ros.perception.detector import DetectorConfig, MapLandmark, SegmentDetector
from viewplan_ros.perception.matching import SegmentPair
from viewplan_ros.perception.segments import ImageGeometry, Segment, heading_state

SCENARIOS = Path(__file__).resolve().parents[3] / 'config' / 'scenarios'
RIG = stereo.StereoRig(400.0, 0.15)
GEOM = ImageGeometry.centred(640, 480, 1.0)

# a wall in front of the camera (its face at x = 4), a box between the camera and the wall
WALL = [(4.0, -3.0), (4.1, -3.0), (4.1, 3.0), (4.0, 3.0)]
BOX = [(2.0, 0.7), (2.2, 0.7), (2.2, 0.9), (2.0, 0.9)]


def _wall_detector() -> SegmentDetector:
    lms = [
        MapLandmark(1, np.array([4.0, -0.5]), 0.2, 1.8),  # in plain view
        MapLandmark(2, np.array([2.0, 0.8]), 0.2, 1.8),  # on the box's front face, nearer
        MapLandmark(3, np.array([4.0, 1.6]), 0.2, 1.8),  # behind the box
        MapLandmark(4, np.array([4.0, 1.25]), 0.2, 1.8),  # the box within its uncertainty
        MapLandmark(9, np.array([-3.0, 0.0]), 0.2, 1.8),  # behind the camera
    ]
    return SegmentDetector(lms, [WALL, BOX], RIG, 1.0, DetectorConfig())


def test_regions_of_a_known_pose() -> None:
    """From the origin looking along +x: the landmark behind the box (line of sight) and the
    one behind the camera have no region; the one whose lateral 3-sigma reaches the box is
    searched but not reported (``inside`` false); regions come nearest first."""
    det = _wall_detector()
    x = np.zeros(4)
    cov = np.diag([0.05**2, 0.05**2, math.radians(2.0) ** 2, 0.0])
    regions = det.regions(x, cov, GEOM)
    by_id = {lm.id: r for lm, r in regions}
    assert set(by_id) == {1, 2, 4}
    assert by_id[1].inside and by_id[2].inside
    assert not by_id[4].inside
    assert det.occluded(x, det.landmarks[2])
    assert det.maybe_occluded(x, det.landmarks[3], by_id[4])
    assert not det.maybe_occluded(x, det.landmarks[0], by_id[1])
    assert [lm.id for lm, _ in regions][0] == 2  # nearest first
    assert [r.depth for _, r in regions] == sorted(r.depth for _, r in regions)
    # the predicted columns are Eq. (11) at the mean: x_l = f (c_x + a) / c_y
    o = np.array([0.5, 4.0])  # landmark 1 in camera axes [c_x (right), c_y (forward)]
    assert np.allclose(by_id[1].image, [400 * (o[0] + 0.15) / o[1], 400 * (o[0] - 0.15) / o[1]])


def test_a_rendered_pair_associates_the_right_landmarks() -> None:
    """corridor_8m, rendered from the true pose with a tight prior at the truth: a landmark pair
    is associated, every association is the right landmark (truth.wrong_association) and its
    triangulated position lies on the map landmark."""
    sc = load_scenario(SCENARIOS / 'corridor_8m.yaml')
    x_true = np.array([2.0, 0.05, 0.05, 0.3])
    cov = np.diag([0.02**2, 0.02**2, math.radians(1.0) ** 2, 0.0])
    left, right = StereoRenderer(sc).render(x_true, np.random.default_rng(0))
    det = SegmentDetector.from_scenario(sc, detector_config(sc))
    result = det.detect(left, right, x_true, cov)
    assert result.mode == 'pair'
    assert len(result.associated) >= 2
    lms = {lm.id: np.array([lm.x, lm.y]) for lm in sc.landmarks}
    rho = stereo.camera_angle(x_true)
    for d in result.associated:
        assert d.landmark_id in result.reported
        assert not truth.wrong_association(x_true, d.o, d.cov, lms[d.landmark_id])
        world = x_true[:2] + stereo.rotation(rho) @ d.o  # Eq. (9)
        assert np.hypot(*(world - lms[d.landmark_id])) < 0.15, (d.landmark_id, world)


_SEGMENT = Segment(0.0, 0.0, 0.0, 0.0, 1.0, 1, 1.0)
_PAIR = SegmentPair(_SEGMENT, _SEGMENT, 1.0, 0.0)
PARAMS = AssociationParams(
    gate_chi2=CHI2_3SIGMA_2DOF,
    pair_gate_chi2=CHI2_3SIGMA_3DOF,
    sigma_pixel=1.0,
    pair_landmarks=5,
    min_pair_separation=0.2,
    single_fallback=False,
)


def _observed(p: np.ndarray, world: np.ndarray) -> Triangulated | None:
    """The triangulated pair of a landmark at ``world`` seen from camera pose ``p`` (Eq. 11,
    5, 8); None behind the camera or at zero disparity."""
    o = stereo.rotation(p[2]).T @ (world - p[:2])  # Eq. (12)
    if o[1] <= 0.3:
        return None
    a, f = RIG.half_baseline, RIG.focal_length
    image = np.array([f * (o[0] + a) / o[1], f * (o[0] - a) / o[1]])
    return Triangulated(
        _PAIR,
        stereo.triangulate(image, RIG),
        stereo.triangulation_covariance(image, RIG, 1.0),
        float(image[0]),
        float(image[1]),
    )


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n_landmarks=st.integers(2, 6),
    n_clutter=st.integers(0, 4),
)
def test_association_invariants(seed: int, n_landmarks: int, n_clutter: int) -> None:
    """Every pair is a candidate of every landmark (the hardest case for the association):

    * a pair goes to at most one landmark and a landmark to at most one pair, and only to a
      landmark it was a candidate of;
    * ``mode == 'pair'`` names a landmark pair that is associated, with a symmetric positive
      definite fused covariance; ``'none'`` associates nothing;
    * without clutter, from the true pose, every association is the true landmark, and the
      pair is found (landmarks on distinct bearings)."""
    rng = np.random.default_rng(seed)
    x = np.array([0.0, 0.0, 0.0, 0.0])  # camera along +x (rho = theta + phi - pi/2 = -pi/2)
    cov = np.diag([0.03**2, 0.03**2, math.radians(1.5) ** 2, 0.0])
    p_hat, cov3 = heading_state(x, cov)
    while True:
        world = np.column_stack(
            [rng.uniform(1.5, 7.0, n_landmarks), rng.uniform(-2, 2, n_landmarks)]
        )
        gaps = np.hypot(*(world[:, None] - world[None]).transpose(2, 0, 1))
        # bearings 3 heading sigmas apart: two landmarks on nearly one ray from the camera can
        # be swapped by a pose inside the prior, and the association rightly refuses that
        # (13 of 3000 seeded maps without this, 0 with it)
        bearing = np.arctan2(world[:, 1], world[:, 0])
        apart = np.abs(bearing[:, None] - bearing[None]) > 3 * math.radians(1.5)
        upper = np.triu_indices(n_landmarks, 1)
        if (gaps[upper] > 0.5).all() and apart[upper].all():
            break
    positions = {i + 1: world[i] for i in range(n_landmarks)}
    pairs: list[Triangulated] = []
    truth_of: dict[int, int] = {}
    for lid, w in positions.items():
        tri = _observed(p_hat, w)
        if tri is not None:
            truth_of[len(pairs)] = lid
            pairs.append(tri)
    for _ in range(n_clutter):
        tri = _observed(p_hat, np.array([rng.uniform(1.5, 7.0), rng.uniform(-2, 2)]))
        if tri is not None:
            pairs.append(tri)
    gated = {lid: [(k, float(k)) for k in range(len(pairs))] for lid in positions}
    found = associate(pairs, gated, positions, p_hat, cov3, RIG, PARAMS)
    lids = list(found.assignment.values())
    assert len(lids) == len(set(lids))
    for idx, lid in found.assignment.items():
        assert any(idx == k for k, _ in gated[lid])
    if found.mode == 'pair':
        assert found.pair_landmarks is not None and found.implied_cov is not None
        assert set(found.pair_landmarks) <= set(lids)
        c = found.implied_cov
        assert np.allclose(c, c.T) and np.all(np.linalg.eigvalsh(c) > 0.0)
    else:
        assert found.mode == 'none' and not found.assignment
    if n_clutter == 0 and len(truth_of) >= 2:
        assert found.mode == 'pair'
        assert all(truth_of[idx] == lid for idx, lid in found.assignment.items())

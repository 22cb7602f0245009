"""The detector under a prior that is wrong beyond its 3 sigma, on rendered images: the cases of
the rendered Monte Carlo where it associated nothing, or the wrong edge (seed 0; the states are
those of the runs, the images rendered again from the truth)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from sim_nodes.render import StereoRenderer
from viewplan_ros.core.scenario import Scenario, load_scenario
from viewplan_ros.evaluation import truth
from viewplan_ros.evaluation.sim_perception import detector_config
from viewplan_ros.perception.detector import DetectionResult, SegmentDetector

SCENARIOS = Path(__file__).resolve().parents[3] / 'config' / 'scenarios'


def _cov(rows: list[list[float]]) -> np.ndarray:
    cov = np.zeros((4, 4))
    cov[:3, :3] = rows
    return cov


def _detect(
    sc: Scenario, x_true: np.ndarray, prior: np.ndarray, cov: np.ndarray, **overrides: object
) -> DetectionResult:
    left, right = StereoRenderer(sc).render(x_true, np.random.default_rng(0))
    config = dataclasses.replace(detector_config(sc), **overrides)
    return SegmentDetector.from_scenario(sc, config).detect(left, right, prior, cov)


def _wrong(sc: Scenario, x_true: np.ndarray, result: DetectionResult) -> list[bool]:
    lms = {lm.id: np.array([lm.x, lm.y]) for lm in sc.landmarks}
    return [
        truth.wrong_association(x_true, d.o, d.cov, lms[d.landmark_id]) for d in result.associated
    ]


def test_the_wide_search_finds_landmarks_beyond_the_3_sigma_windows() -> None:
    """corridor_8m run 33, t = 39 s: the heading 12.9 deg off against a 3.8 deg sigma. The
    3-sigma windows catch nothing; the wide search associates three landmarks, all right."""
    sc = load_scenario(SCENARIOS / 'corridor_8m.yaml')
    x_true = np.array([6.5765, 0.1717, 0.2809, 0.3927])
    prior = np.array([6.5194, -0.019, 0.0555, 0.3927])
    cov = _cov(
        [
            [6.34809e-03, 2.22420e-04, -9.06300e-05],
            [2.22420e-04, 3.00499e-03, 3.62626e-03],
            [-9.06300e-05, 3.62626e-03, 4.42716e-03],
        ]
    )
    narrow = _detect(sc, x_true, prior, cov, wide_sigma=0.0)
    assert narrow.mode == 'none' and not narrow.associated
    wide = _detect(sc, x_true, prior, cov)
    assert wide.mode == 'wide'
    assert len(wide.associated) >= 2
    assert not any(_wrong(sc, x_true, wide))


@pytest.mark.parametrize(
    ('name', 'x_true', 'prior', 'rows'),
    [
        (  # corridor_8m run 33, t = 42 s: took landmark 18 for its neighbour's edge
            'corridor_8m',
            [6.9043, 0.3297, 0.3705, -0.4907],
            [6.8688, 0.0, 0.0549, -0.4907],
            [[0.009846, 0.000247, -0.000232], [0.000247, 0.006729, 0.006111],
             [-0.000232, 0.006111, 0.005809]],
        ),
        (  # doorway_turn run 184, t = 48 s: landmark 14 for landmark 15's edge
            'doorway_turn',
            [8.001, 1.2589, -0.565, -0.9382],
            [7.5047, 1.2974, -1.0036, -0.9382],
            [[0.017633, 0.002899, 0.015786], [0.002899, 0.012995, 0.003802],
             [0.015786, 0.003802, 0.014925]],
        ),
        (  # doorway_turn run 78, t = 51 s: two edges in the one landmark's window
            'doorway_turn',
            [7.1648, 1.1549, -1.4602, -0.6791],
            [7.4504, 1.2883, -1.228, -0.6791],
            [[0.017772, 0.004181, 0.015914], [0.004181, 0.014388, 0.004443],
             [0.015914, 0.004443, 0.014987]],
        ),
        (  # open_hall run 505, t = 24 s: landmark 2's edge for landmark 3, while landmark 4,
            # predicted wholly in view, is not in the image (_unseen_in_view)
            'open_hall',
            [5.33095, 3.19905, -0.55254, -1.2238],
            [5.3205, 3.57434, -0.18069, -1.2238],
            [[0.009634, -0.000789, -0.000473], [-0.000789, 0.011622, 0.011632],
             [-0.000473, 0.011632, 0.011703]],
        ),
    ],
)  # fmt: skip
def test_a_lone_landmark_that_could_be_another_edge_is_not_associated(
    name: str, x_true: list[float], prior: list[float], rows: list[list[float]]
) -> None:
    """One landmark given, and another edge of the map (a corner, a landmark) predicted in its
    window, or two edges found there: nothing is associated (counted ambiguous). Each of these
    was a wrong association fused, then a false goal or a collision. Steps 1-8 associate
    nothing; the re-localisation of step 9 (every slice searched with the same rules) may then
    find the landmarks in view, and what it reports is right (corridor_8m run 33: landmarks 17,
    18 and 19)."""
    sc = load_scenario(SCENARIOS / f'{name}.yaml')
    x, p, c = np.array(x_true), np.array(prior), _cov(rows)
    result = _detect(sc, x, p, c, relocalise=None)
    assert result.associated == []
    # refused as ambiguous, or (corridor_8m run 33) the other edge outside the candidate gate
    assert result.ambiguous >= 1 or result.candidates == 0
    full = _detect(sc, x, p, c)
    assert full.associated == [] or full.mode == 'relocalised'
    assert not any(_wrong(sc, x, full))


def test_aliased_sees_the_corner_beside_a_landmark() -> None:
    """A window that holds another map edge is aliased; shrunk to a pixel, it is not."""
    sc = load_scenario(SCENARIOS / 'doorway_turn.yaml')
    det = SegmentDetector.from_scenario(sc, detector_config(sc))
    x = np.array([7.4504, 1.2883, -1.228, -0.6791])
    cov = _cov([[0.017772, 0.004181, 0.015914], [0.004181, 0.014388, 0.004443],
                [0.015914, 0.004443, 0.014987]])  # fmt: skip
    geometry = None
    from viewplan_ros.perception.segments import ImageGeometry

    cam = sc.camera
    geometry = ImageGeometry.centred(cam.image_width, cam.image_height, cam.height)
    regions = det.regions(x, cov, geometry)
    assert regions
    lm, region = regions[0]
    assert det.aliased(x, lm, region)
    tiny = dataclasses.replace(region, cov=np.eye(2) * 1e-6)
    assert not det.aliased(x, lm, tiny)


def test_the_wide_search_looks_beyond_the_image_edge() -> None:
    """doorway_turn run 26, t = 21 s: 0.52 m and 16.8 deg off after a sharp turn. Of the seven
    landmarks in view five are predicted outside the image and were never searched; the wide
    search takes them in up to ``wide_outside_px`` beyond the edge, and its pair, confirmed by a
    third landmark, is one of them; what it reports is right."""
    sc = load_scenario(SCENARIOS / 'doorway_turn.yaml')
    x_true = np.array([4.7812, 3.8308, 0.9778, -1.5708])
    prior = np.array([4.9209, 3.328, 0.6853, -1.5708])
    cov = _cov(
        [
            [0.02096, -0.003348, -0.009126],
            [-0.003348, 0.024899, 0.015335],
            [-0.009126, 0.015335, 0.012789],
        ]
    )
    inside = _detect(sc, x_true, prior, cov, wide_outside_px=0.0, relocalise=None)
    assert not inside.associated
    # step 9 finds them too, from the heading slices, and right
    sliced = _detect(sc, x_true, prior, cov, wide_outside_px=0.0)
    assert sliced.mode == 'relocalised' and len(sliced.associated) >= 3
    assert not any(_wrong(sc, x_true, sliced))
    wide = _detect(sc, x_true, prior, cov)
    assert wide.mode == 'wide' and wide.associated and wide.support >= 1
    assert not any(_wrong(sc, x_true, wide))
    assert wide.pair_landmarks is not None
    assert set(wide.pair_landmarks) - {r.landmark_id for r in inside.regions}


def test_the_disparity_interval_reaches_a_landmark_nearer_than_predicted(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """doorway_turn run 373, t = 3 s: 0.28 m and 11.9 deg off after the first step. The prior
    puts landmark 2 at 69.3 px of disparity, sd 3.2 px; it is at 80.0 px. The linearised
    interval 69.3 -+ 3 sd stops at 78.9 px and nothing was associated (the run then stopped
    empty until declared stuck); taken in depth it reaches 80.5 px, and the landmarks found are
    the right ones."""
    from viewplan_ros.perception import segments

    sc = load_scenario(SCENARIOS / 'doorway_turn.yaml')
    x_true = np.array([2.108863, 1.199041, 0.194351, -1.110259])
    prior = np.array([1.904421, 1.383412, 0.401530, -1.110259])
    cov = _cov(
        [
            [0.008809850, 0.000511612, -0.001184888],
            [0.000511612, 0.012177266, 0.012021882],
            [-0.001184888, 0.012021882, 0.012287954],
        ]
    )
    # without step 10, whose heading slices find the view's landmarks either way
    found = _detect(sc, x_true, prior, cov, relocalise=None)
    assert 2 in {d.landmark_id for d in found.associated}
    assert not any(_wrong(sc, x_true, found))

    def linearised(d: np.ndarray, sd: np.ndarray, k: float) -> tuple[np.ndarray, np.ndarray]:
        return d - k * sd, d + k * sd

    # the regions' depth interval, which is also the detector's disparity search range
    monkeypatch.setattr(segments, 'disparity_interval', linearised)
    assert segments.disparity_interval is linearised
    linear = _detect(sc, x_true, prior, cov, relocalise=None)
    assert 2 not in {d.landmark_id for d in linear.associated}


def test_the_candidate_gate_holds_a_near_landmark_the_image_gate_refused() -> None:
    """doorway_turn run 474, t = 51 s: after the second turn, 0.5 m and 16 deg off (inside the
    prior's 3 sigma, d2 = 3.0), the head on landmark 12 about 1 m away. Its window holds the
    true edge in both images, but the image columns of Eq. (13) are far from linear in a
    depth uncertain by 40 %: the true disparity is 127 px against 82 px predicted, and the
    chi-square gate on the columns (11.83) refused it. The robot stood there, nothing
    associated, until declared stuck. The gate on the landmark's position in the map
    (``ekf.innovation_nis_many``, the localizer's own innovation) passes it."""
    from sim_nodes.render import landmark_views

    sc = load_scenario(SCENARIOS / 'doorway_turn.yaml')
    x_true = np.array([7.00217, 1.45392, -1.60024, -1.27488])
    prior = np.array([7.40899, 1.77463, -1.31514, -1.27488])
    cov = _cov(
        [
            [0.061238, 0.036392, 0.036527],
            [0.036392, 0.043521, 0.030348],
            [0.036527, 0.030348, 0.027712],
        ]
    )
    found = _detect(sc, x_true, prior, cov)
    assert [d.landmark_id for d in found.associated] == [12]
    assert not any(_wrong(sc, x_true, found))
    # the columns found, 3 px or less from the true ones, fail the gate on the columns
    region = next(r for r in found.regions if r.landmark_id == 12)
    view = next(v for v in landmark_views(sc, x_true) if v.id == 12)
    cx = 0.5 * sc.camera.image_width  # the renderer's principal point
    seen = np.array([found.associated[0].xl, found.associated[0].xr])
    assert np.abs(seen - [view.u_left - cx, view.u_right - cx]).max() <= 3.0
    e = seen - region.image
    assert float(e @ np.linalg.solve(region.cov, e)) > detector_config(sc).gate_chi2

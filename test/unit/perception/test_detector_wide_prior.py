"""Regression: the detector at the large prior uncertainty of a real lab_13m run over DDS.

The two views below are viewpoints 2 and 3 of ``viewplan-bringup --scenario lab_13m --seed 1``
(recorded, replayed with ``viewplan-replay``): the true pose, and the localizer's prior for it
(position 3-sigma 0.31 m and 0.59 m, heading sigma 5.8 and 7.7 deg). In both, the landmarks in
view were found, matched and triangulated, but associated with nothing, and the run ended with
``no_safe_step`` after six stops that repeated the same view:

* viewpoint 3: landmark 8 in the middle of the image was inside its gate, but so was a segment
  in the window of landmark 11, whose predicted column lies 780 px left of the image with a
  512 px sigma (the bearing is near 90 deg off the axis, where Eq. 14's linearisation means
  nothing). The pair hypothesis (11, 8) then failed and nothing was reported;
* viewpoint 2: landmark 3 at 1 m is taller than the image, and its occluding edge flips
  polarity against a wall, a window and the floor behind it; only the middle piece (56 % of the
  image height) matched in stereo, under ``min_coverage`` (60 %), and landmark 1's 3-sigma
  window reaches past the image edge, so it was not reported alone.

Fixed: a landmark whose predicted column lies outside the image is not searched
(``SegmentDetector.regions``); the pieces of one edge count together in the extent check; and a
landmark taller than the image needs ``min_coverage_clipped`` (35 %). In one render of five at
viewpoint 2 only the bottom piece of landmark 3 (74 rows) matches, and nothing is reported.

The images are rendered here from the true pose with the simulator's renderer, so the test
needs no bag.
"""

from __future__ import annotations

import numpy as np
import pytest

from sim_nodes.render import landmark_views, render_pair
from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.perception.detector import DetectorConfig, SegmentDetector
from viewplan_ros.perception.matching import MatchParams

VIEWS = {
    3: (
        [3.1137880946553684, -0.37766204409524334, 0.25234085835531295, -1.2772299033020476],
        [3.327805219899428, -0.47218179924038917, 0.1209156504141023, -1.2772299033020476],
        [
            [0.01818165494354586, -0.004471245564016464, -0.007591250213013433, 0.0],
            [-0.004471245564016464, 0.03717203405053935, 0.023844912215184175, 0.0],
            [-0.007591250213013433, 0.023844912215184175, 0.018136823755034778, 0.0],
            [0.0, 0.0, 0.0, 0.0],
        ],
    ),
    2: (
        [2.3895578189441493, -0.5320144693975504, 0.49222314405626266, 1.5707963267948155],
        [2.5433023877097796, -0.5346835701845594, 0.4235392723151767, 1.5707963267948966],
        [
            [0.009788367841254454, 0.0003084988051071147, -0.0035926452469517652, 0.0],
            [0.0003084988051071147, 0.010393896987920535, 0.00950679043184833, 0.0],
            [-0.0035926452469517652, 0.00950679043184833, 0.01030082679849063, 0.0],
            [0.0, 0.0, 0.0, 0.0],
        ],
    ),
}


def _renders(repo, view, matching: MatchParams | None = None, **overrides):  # noqa: ANN001, ANN003, ANN202
    """The detector's results on five noisy renders from the view's true pose, with its prior,
    and the landmarks truly visible there (by id); ``overrides`` replace DetectorConfig fields."""
    sc = load_scenario(repo / 'config' / 'scenarios' / 'lab_13m.yaml')
    truth, prior_x, prior_cov = (np.array(v, dtype=float) for v in view)
    det = SegmentDetector.from_scenario(
        sc,
        DetectorConfig(
            sigma_pixel=float(sc.noise.sigma_pixel),
            matching=matching or MatchParams(),
            **overrides,
        ),
    )
    true_cols = {v.id: v for v in landmark_views(sc, truth) if v.visible}
    results = []
    for seed in range(5):
        left, right = render_pair(sc, truth, np.random.default_rng(seed))
        results.append(det.detect(np.asarray(left), np.asarray(right), prior_x, prior_cov))
    return results, true_cols


# Viewpoint 3 associates nothing now: landmark 8 is the one landmark given, and its window
# (189 px at 3 sigma) holds two obstacle corners, so a lone edge there could be either
# (SegmentDetector.aliased); a stop, not a wrong fusion.
@pytest.mark.parametrize(('k', 'least'), [(2, 4), (3, 0)])
def test_wide_prior_associates_a_landmark_in_view(repo, k: int, least: int) -> None:
    results, true_cols = _renders(repo, VIEWS[k])
    found = 0
    for result in results:
        for d in result.associated:
            assert d.landmark_id in true_cols, (d.landmark_id, sorted(true_cols))
        found += bool(result.associated)
    assert found >= least, f'viewpoint {k}: an associated landmark in {found} of 5 renders'


# Viewpoint 1 of lab_13m seed 6 over DDS: the truth lies 2.2 sigma off in heading, and two pair
# hypotheses pass the implied-pose check: the truth's (landmarks 3 and 5, 4.65 from the
# prediction) and a wrong one (4 and 10, 3.26). The paper's rule takes the nearer, the wrong one;
# the fusion then put the estimate 0.37 m off with a 0.14 m 3-sigma and the robot hit the wall.
AMBIGUOUS = (
    [1.6700308278286855, -0.7947293151477827, 0.5021335652836921, 0.7708538515111234],
    [1.6601090234925042, -1.0319632228484283, 0.271431582519447, 0.7708538515111121],
    [
        [0.009477388387215005, 0.0005478893470576318, -0.0006909927037587977, 0.0],
        [0.0005478893470576318, 0.011702834103577144, 0.011540229893715127, 0.0],
        [-0.0006909927037587977, 0.011540229893715127, 0.011611147117764361, 0.0],
        [0.0, 0.0, 0.0, 0.0],
    ],
)


# The stereo matching now takes the pieces of an edge together (matching.columns): the
# truth's pair then has the support of landmark 3 and wins in every render. The rule is checked
# with the matching as the paper has it (collinear_px < 0), which reproduces the case recorded.
def test_ambiguous_pair_hypotheses_associate_nothing_wrong(repo) -> None:
    results, true_cols = _renders(repo, AMBIGUOUS, MatchParams(collinear_px=-1.0), relocalise=None)
    ambiguous = 0
    for result in results:
        ambiguous += result.ambiguous_pairs
        for d in result.associated:  # whatever is reported is the right landmark, to 3 px
            view = true_cols[d.landmark_id]
            assert abs(d.xl + 320.0 - view.u_left) <= 3.0, (d.landmark_id, d.xl, view)
    assert ambiguous >= 1  # the case is still the one recorded
    # with step 9 the ambiguous views are searched again along the heading; still nothing wrong
    for result in _renders(repo, AMBIGUOUS, MatchParams(collinear_px=-1.0))[0]:
        for d in result.associated:
            view = true_cols[d.landmark_id]
            assert abs(d.xl + 320.0 - view.u_left) <= 3.0, (d.landmark_id, d.xl, view)


def test_pieces_of_edges_resolve_the_ambiguous_view(repo) -> None:
    """With the default matching the same view associates the truth's landmarks in every
    render, each at its true columns."""
    results, true_cols = _renders(repo, AMBIGUOUS)
    for result in results:
        assert result.associated, result.mode
        for d in result.associated:
            view = true_cols[d.landmark_id]
            assert abs(d.xl + 320.0 - view.u_left) <= 3.0, (d.landmark_id, d.xl, view)
            assert abs(d.xr + 320.0 - view.u_right) <= 3.0, (d.landmark_id, d.xr, view)

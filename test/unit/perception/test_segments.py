"""Unit and property tests of the detector library: regions, extraction, matching, association."""

from __future__ import annotations

import math
import subprocess
import sys

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from viewplan_ros.core import stereo
from viewplan_ros.perception import segments
from viewplan_ros.perception.association import (
    camera_jacobian,
    implied_cov,
    implied_pose,
    implied_poses,
    support_d2,
    support_d2_many,
)
from viewplan_ros.perception.detector import (
    DetectorConfig,
    MapLandmark,
    SegmentDetector,
)
from viewplan_ros.perception.matching import MatchParams, MatchTables, match_segments, similarity
from viewplan_ros.perception.segments import (
    ExtractionParams,
    ImageGeometry,
    Segment,
    extract_segments,
    horizontal_gradient,
    row_of,
    search_region,
)

RIG = stereo.StereoRig(400.0, 0.15)
GEOM = ImageGeometry.centred(640, 480, 1.0)


def _edge_image(
    u_edge: float, top: int, bottom: int, rng: np.random.Generator, contrast: float = 60.0
) -> np.ndarray:
    """A vertical step at continuous column ``u_edge`` (pixel centres at integers), rows
    ``top..bottom``, area-sampled so the step has sub-pixel position, plus noise of 1 level."""
    cols = np.arange(640, dtype=float)
    frac = np.clip(cols + 0.5 - u_edge, 0.0, 1.0)  # fraction of pixel right of the edge
    img = np.full((480, 640), 100.0)
    img[top : bottom + 1] += contrast * frac[None, :]
    img += rng.normal(0.0, 1.0, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


@pytest.mark.integration  # starts a process
def test_library_imports_no_rclpy() -> None:
    """The detector modules are plain library code (STYLE.md rule 1)."""
    code = (
        'import sys\n'
        'import viewplan_ros.perception.segments, viewplan_ros.perception.matching\n'
        'import viewplan_ros.perception.detector, viewplan_ros.evaluation.segment_evaluation\n'
        'assert "rclpy" not in sys.modules, "rclpy imported"\n'
    )
    subprocess.run([sys.executable, '-c', code], check=True, timeout=60)


@settings(max_examples=30, deadline=None)
@given(st.floats(20.0, 600.0), st.integers(10, 200), st.integers(60, 300), st.integers(0, 99))
def test_extraction_subpixel_column_and_extent(u: float, top: int, length: int, seed: int) -> None:
    """A step edge is found at its sub-pixel column (< 0.2 px), with its rows and polarity."""
    bottom = min(top + length, 479)
    img = _edge_image(u, top, bottom, np.random.default_rng(seed))
    params = ExtractionParams()
    segs = extract_segments(img, (0, 639), (0, 479), params)
    assert len(segs) == 1, segs
    (s,) = segs
    assert abs(s.column_at(0.5 * (top + bottom)) - u) < 0.2
    # the rows next to the ends see the horizontal end edge too; rows are sampled every row_step
    tol = params.row_step + 1
    assert abs(s.top - top) <= tol and abs(s.bottom - bottom) <= tol
    assert s.polarity == 1 and abs(s.slope) < 0.02
    assert s.strength == pytest.approx(60.0, rel=0.1)


def test_extraction_respects_the_window_and_threshold() -> None:
    """Only edges inside the window count; weak edges are not edges; slanted lines are not."""
    rng = np.random.default_rng(1)
    img = _edge_image(300.4, 50, 400, rng)
    assert extract_segments(img, (310, 400), (0, 479), ExtractionParams()) == []
    assert len(extract_segments(img, (290, 310), (0, 479), ExtractionParams())) == 1
    weak = _edge_image(300.4, 50, 400, rng, contrast=8.0)
    assert extract_segments(weak, (0, 639), (0, 479), ExtractionParams(edge_threshold=20)) == []
    slanted = np.full((480, 640), 100, np.uint8)
    for v in range(480):
        slanted[v, 100 + v // 2 :] = 180  # a 27-degree line (|du/dv| = 0.5)
    assert extract_segments(slanted, (0, 639), (0, 479), ExtractionParams()) == []


def test_horizontal_gradient_reads_in_grey_levels() -> None:
    """The Sobel x operator, scaled so a step of c grey levels reads c."""
    img = np.zeros((20, 20), np.uint8)
    img[:, 10:] = 80
    g = horizontal_gradient(img)
    assert g[10, 9] == pytest.approx(80.0) and g[10, 10] == pytest.approx(80.0)
    assert np.all(g[:, :8] == 0.0)


def _seg(u: float, top: float, bottom: float, pol: int = 1) -> Segment:
    return Segment(u, 0.5 * (top + bottom), 0.0, top, bottom, pol, 50.0, 100.0, 150.0)


def test_similarity_terms() -> None:
    """Identical segments score 1; polarity, no overlap and unequal contrast score 0."""
    p = MatchParams()
    assert similarity(_seg(10, 0, 100), _seg(5, 0, 100), p) == pytest.approx(1.0)
    assert similarity(_seg(10, 0, 100), _seg(5, 0, 100, -1), p) == 0.0
    assert similarity(_seg(10, 0, 100), _seg(5, 200, 300), p) == 0.0
    half = similarity(_seg(10, 0, 100), _seg(5, 50, 100), p)
    assert 0.0 < half < 1.0


def test_dp_matching_keeps_order_and_disparity() -> None:
    """DP pairs segments in column order within the disparity range, maximising similarity."""
    p = MatchParams()
    left = [_seg(100, 0, 200), _seg(150, 50, 250), _seg(220, 0, 100)]
    right = [_seg(80, 0, 200), _seg(131, 50, 250), _seg(199, 0, 100)]
    pairs = match_segments(left, right, (10.0, 30.0), p)
    assert [(pr.left.u, pr.right.u) for pr in pairs] == [(100, 80), (150, 131), (220, 199)]
    # a crossing assignment is impossible even if similar: ordering constraint
    crossing = match_segments(
        [_seg(100, 0, 200), _seg(150, 0, 200)], [_seg(145, 0, 200)], (-50.0, 50.0), p
    )
    assert len(crossing) == 1
    # nothing in range
    assert match_segments(left, right, (40.0, 60.0), p) == []


def test_dp_matches_the_pieces_of_an_edge_whatever_their_sub_pixel_columns() -> None:
    """The upper and lower pieces of one edge (another polarity each, as at an occluding edge
    whose background changes) make one pair spanning both, although the sub-pixel columns
    order them upper-first in one image and lower-first in the other: pieces that share no row
    do not constrain each other's order."""
    p = MatchParams()
    left = [_seg(100.1, 150, 300, 1), _seg(100.3, 0, 146, -1)]
    right = [_seg(80.1, 0, 146, -1), _seg(80.3, 150, 300, 1)]
    pairs = match_segments(left, right, (10.0, 30.0), p)
    assert [(pr.left.top, pr.left.bottom, pr.right.top, pr.right.bottom) for pr in pairs] == [
        (0, 300, 0, 300)
    ]
    assert pairs[0].u_left - pairs[0].u_right == pytest.approx(20.0, abs=0.2)
    # two edges a few pixels apart that share their rows keep the column order
    two = match_segments(
        [_seg(100, 0, 200), _seg(104, 0, 200)],
        [_seg(84, 0, 200), _seg(80, 0, 200)],
        (10.0, 30.0),
        p,
    )
    assert [(pr.left.u, pr.right.u) for pr in two] == [(100, 80), (104, 84)]


def test_pieces_split_at_other_rows_in_each_image_match_as_one_edge() -> None:
    """An edge of rows 0..300 whose polarity flips at row 100 in the left image and at row 150
    in the right one (the cameras see the background change at different rows) is one pair,
    scored on the edge's rows, although the pieces alone differ too much to match. A piece of
    the column that matches no piece of the other image stays out of the edge."""
    p = MatchParams()
    left = [_seg(100.0, 0, 98, -1), _seg(100.2, 102, 300, 1)]
    right = [_seg(80.0, 0, 148, -1), _seg(80.1, 152, 300, 1)]
    assert similarity(left[0], right[0], p) < p.min_similarity  # the pieces alone differ
    pairs = match_segments(left, right, (10.0, 30.0), p)
    assert [(pr.left.top, pr.left.bottom, pr.right.top, pr.right.bottom) for pr in pairs] == [
        (0, 300, 0, 300)
    ]
    assert pairs[0].similarity >= p.min_similarity
    apart = match_segments(
        [_seg(100.0, 0, 98, -1)], [_seg(80.0, 102, 300, -1), _seg(80.2, 0, 0, 1)], (10.0, 30.0), p
    )
    assert apart == []
    stray = [_seg(80.2, 400, 440, -1), _seg(80.0, 0, 300, 1)]  # another edge above, one column
    (pr,) = match_segments([_seg(100.0, 0, 300, 1)], stray, (10.0, 30.0), p)
    assert pr.right is stray[1]


def test_an_edge_is_the_same_pair_in_every_window() -> None:
    """The detector matches inside many windows and tells pairs apart by their segments'
    identity: an edge matched in two windows gives the same segment objects, so that its two
    pieces cannot be associated with two landmarks."""
    p = MatchParams()
    left = [_seg(100.0, 0, 98, -1), _seg(100.2, 102, 300, 1), _seg(200.0, 0, 300, 1)]
    right = [_seg(80.0, 0, 148, -1), _seg(80.1, 152, 300, 1), _seg(180.0, 0, 300, 1)]
    tables = MatchTables(left, right, p)
    one = tables.match(np.arange(3), np.arange(3), (10.0, 30.0))
    two = tables.match(np.array([0, 1]), np.array([0, 1]), (10.0, 30.0))
    assert len(one) == 2 and len(two) == 1
    assert one[0].left is two[0].left and one[0].right is two[0].right


@settings(max_examples=50, deadline=None)
@given(
    st.floats(-2.0, 2.0),
    st.floats(1.0, 8.0),
    st.floats(-3.0, 3.0),
    st.floats(1.0, 8.0),
    st.floats(-5.0, 5.0),
    st.floats(-5.0, 5.0),
    st.floats(-np.pi, np.pi),
)
def test_implied_pose_inverts_eq9(
    ax: float, ay: float, bx: float, by: float, px: float, py: float, rho: float
) -> None:
    """Two landmarks seen at O_a, O_b from [p, rho] give back [p, rho] (Eq. 9 inverted)."""
    o_a, o_b = np.array([ax, ay]), np.array([bx, by])
    if np.hypot(*(o_b - o_a)) < 0.1:
        return
    r = stereo.rotation(rho)
    p = np.array([px, py])
    pose = implied_pose(o_a, o_b, r @ o_a + p, r @ o_b + p)
    assert pose is not None
    assert np.allclose(pose[:2], p, atol=1e-9)
    assert abs((pose[2] - rho + np.pi) % (2 * np.pi) - np.pi) < 1e-9


def test_implied_poses_match_the_single_pair_functions() -> None:
    """The stacked implied poses and covariances equal implied_pose and implied_cov."""
    rng = np.random.default_rng(3)
    n = 200
    o_a, o_b = rng.uniform([-2, 1], [2, 8], (n, 2)), rng.uniform([-2, 1], [2, 8], (n, 2))
    l_a, l_b = rng.uniform(-6, 6, (n, 2)), rng.uniform(-6, 6, (n, 2))
    m = rng.normal(0.0, 0.05, (2, n, 2, 2))
    cov_a, cov_b = m[0] @ m[0].transpose(0, 2, 1), m[1] @ m[1].transpose(0, 2, 1)
    o_b[0] = o_a[0]  # coincident observations: undefined
    pose, cov, valid = implied_poses(o_a, o_b, l_a, l_b, cov_a, cov_b)
    assert not valid[0] and valid[1:].all()
    for k in range(1, n):
        ref = implied_pose(o_a[k], o_b[k], l_a[k], l_b[k])
        assert ref is not None
        assert np.allclose(pose[k], ref, rtol=0, atol=1e-12)
        ref_cov = implied_cov(o_a[k], o_b[k], cov_a[k], cov_b[k], ref)
        assert np.allclose(cov[k], ref_cov, rtol=1e-12, atol=1e-15)


def test_support_for_many_hypotheses_matches_one_at_a_time() -> None:
    """support_d2_many row by row equals support_d2 (image Mahalanobis)."""
    rng = np.random.default_rng(5)
    c_l = rng.uniform([2, -3], [8, 3], (30, 2))
    c_i = rng.uniform(-200, 200, (30, 2))
    pose = np.column_stack([rng.uniform(-1, 1, (12, 2)), rng.uniform(-0.5, 0.5, 12)])
    m = rng.normal(0.0, 0.05, (12, 3, 3))
    cov = m @ m.transpose(0, 2, 1)
    many = support_d2_many(pose, cov, c_i, c_l, RIG, 1.0)
    for k in range(12):
        one = support_d2(pose[k], cov[k], c_i, c_l, RIG, 1.0)
        finite = np.isfinite(one)
        assert np.array_equal(finite, np.isfinite(many[k]))
        # x_l and x_r errors are strongly correlated (the heading moves both): the determinant
        # cancels, and the two evaluation orders differ in the sixth digit
        assert np.allclose(many[k][finite], one[finite], rtol=1e-5)


@settings(max_examples=15, deadline=None)
@given(
    st.integers(0, 600),
    st.integers(2, 640),
    st.integers(0, 400),
    st.integers(10, 480),
    st.integers(1, 3),
    st.floats(0.2, 1.0),
    st.integers(0, 1000),
)
def test_sparse_edge_point_tests_equal_the_dense_definition(
    u0: int, width: int, v0: int, height: int, step: int, ratio: float, seed: int
) -> None:
    """extract_segments tests maxima, threshold and slant at the candidate points only; the
    segments equal those from dense Sobel x/y images, a 1x3 maximum filter and full masks."""
    rng = np.random.default_rng(seed)
    img = _edge_image(float(rng.uniform(20, 620)), 40, 400, rng)
    img = cv2.line(img, (0, int(rng.integers(0, 480))), (639, int(rng.integers(0, 480))), 30, 2)
    img = np.clip(img.astype(int) + rng.integers(-40, 40, img.shape), 0, 255).astype(np.uint8)
    params = ExtractionParams(row_step=step, max_vertical_ratio=ratio, edge_threshold=15.0)
    cols, rows = (u0, min(u0 + width, 639)), (v0, min(v0 + height, 479))
    got = extract_segments(img, cols, rows, params)
    # dense reference
    a0, a1 = max(cols[0] - 1, 0), min(cols[1] + 1, 639)
    b0, b1 = max(rows[0] - 1, 0), min(rows[1] + 1, 479)
    patch = img[b0 : b1 + 1, a0 : a1 + 1]
    sel = slice(rows[0] - b0, rows[1] - b0 + 1, step)
    border = cv2.BORDER_REPLICATE
    gx = np.ascontiguousarray(cv2.Sobel(patch, cv2.CV_16S, 1, 0, ksize=3, borderType=border)[sel])
    gy = cv2.Sobel(patch, cv2.CV_16S, 0, 1, ksize=3, borderType=border)[sel]
    mag = np.abs(gx.astype(int))
    nb = np.maximum(np.roll(mag, 1, axis=1), np.roll(mag, -1, axis=1))
    mask = (mag >= nb) & (mag >= 4 * params.edge_threshold)
    mask &= np.rint(np.abs(gy.astype(int)) / ratio) <= mag
    mask[:, : cols[0] - a0 + (1 if cols[0] == a0 else 0)] = False
    mask[:, cols[1] - a0 + (0 if cols[1] == a1 else 1) :] = False
    mask[:, 0] = mask[:, -1] = False
    flat = np.flatnonzero(mask)
    if cols[1] - cols[0] < 2 or not len(flat):
        assert got == []
        return
    grey = patch[sel]
    chains = segments._chains(flat, gx.shape, gx, grey, a0, rows[0], step, params)
    assert got == segments._merge(chains, params)


def test_camera_jacobian_matches_finite_differences() -> None:
    """dO/d[x, y, rho] of Eq. (12), analytic against central differences."""
    p = np.array([0.3, -0.2, 0.7])
    lm = np.array([2.0, 1.5])

    def o_of(q: np.ndarray) -> np.ndarray:
        return stereo.rotation(q[2]).T @ (lm - q[:2])

    num = np.column_stack([(o_of(p + e) - o_of(p - e)) / 2e-6 for e in np.eye(3) * 1e-6])
    assert np.allclose(camera_jacobian(p, lm), num, atol=1e-6)


@settings(max_examples=40, deadline=None)
@given(st.floats(1.5, 6.0), st.floats(-1.5, 1.5), st.floats(0.0, 0.1), st.floats(0.0, 0.1))
def test_region_contains_the_projection_and_rows(
    depth: float, lateral: float, s_pos: float, s_ang: float
) -> None:
    """The region is centred on Eq. (13), 3 sigma wide per Eq. (14) + pixel noise, rows cover
    z_min..z_max over its depth interval."""
    x = np.array([0.0, 0.0, 0.0, 0.0])  # looking along +x: c_y = world x, c_x = -world y
    lm = np.array([depth, -lateral])
    cov = np.diag([s_pos**2, s_pos**2, s_ang**2, 0.0])
    region = search_region(x, cov, lm, (0.2, 1.8), 7, RIG, GEOM, 1.0)
    image = stereo.project(x, lm, RIG)
    if region is None:
        assert abs(image[0]) > 320 or abs(image[1]) > 320
        return
    assert np.allclose(region.image, image)
    sig = np.sqrt(np.diag(stereo.projection_covariance(x, cov, lm, RIG)) + 1.0)
    assert region.u_left[0] <= max(0, int(320 + image[0] - 3 * sig[0]) + 1)
    assert region.u_left[1] >= min(639, int(320 + image[0] + 3 * sig[0]))
    top, bottom = row_of(1.8, depth, GEOM, 400.0), row_of(0.2, depth, GEOM, 400.0)
    assert region.rows[0] <= max(0.0, top) + 1 and region.rows[1] >= min(479.0, bottom) - 1
    assert region.depth_range[0] <= depth <= region.depth_range[1]


@settings(max_examples=40, deadline=None)
@given(
    st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(-math.pi, math.pi), st.floats(-1.5, 1.5)
)
def test_project_many_is_eq13_and_its_jacobian(px: float, py: float, th: float, ph: float) -> None:
    """Per-landmark states at once, on ``q = [x, y, theta + phi - pi/2]``: the columns of
    Eq. (13), and the Jacobian of Eq. (14) against central differences, for landmarks at
    least 0.5 m in front; ``heading_state`` maps the 4-state covariance onto ``q``."""
    x = np.array([px, py, th, ph])
    ahead = np.array([math.cos(th + ph), math.sin(th + ph)])
    side = np.array([-ahead[1], ahead[0]])
    lms = np.array(
        [x[:2] + d * ahead + w * side for d, w in ((0.5, 0.1), (2.0, -0.8), (6.0, 2.0))]
    )
    xs = np.stack([x, x + [0.1, 0.0, 0.01, 0.0], x])
    qs = np.stack([segments.heading_state(xi, np.eye(4))[0] for xi in xs])
    image, jac, depth = segments.project_many(qs, lms, RIG)
    for i in range(3):
        assert np.allclose(image[i], stereo.project(xs[i], lms[i], RIG))
        num = np.column_stack(
            [
                (stereo.project(xs[i] + e, lms[i], RIG) - stereo.project(xs[i] - e, lms[i], RIG))
                / 2e-6
                for e in np.eye(4) * 1e-6
            ]
        )
        assert np.allclose(jac[i], num[:, :3], rtol=1e-5, atol=1e-3)
        assert np.allclose(num[:, 2], num[:, 3], rtol=1e-5, atol=1e-3)  # theta, phi as rho
    assert np.allclose(depth[[0, 2]], [0.5, 6.0])
    cov = np.diag([1.0, 2.0, 3.0, 4.0])
    cov[2, 3] = cov[3, 2] = 0.5
    assert np.allclose(segments.heading_state(x, cov)[1], np.diag([1.0, 2.0, 8.0]))


@settings(max_examples=60, deadline=None)
@given(
    st.floats(0.8, 6.0),
    st.floats(-1.0, 1.0),
    st.floats(0.02, 0.3),
    st.floats(0.01, 0.2),
    st.integers(0, 2**31 - 1),
)
def test_iterated_gate_is_the_prior_gate_linearised_and_no_more_than_the_truth(
    depth: float, lateral: float, s_pos: float, s_ang: float, seed: int
) -> None:
    """``iterated_gate_d2``: with no iteration, the Mahalanobis distance of Eq. (13), (14) at
    the prior; iterated, the cost of the best pose, so never more (to the convergence of three
    Gauss-Newton steps) than the prior's chi-square distance of a pose that explains the
    noise-free columns exactly."""
    rng = np.random.default_rng(seed)
    x = np.array([0.0, 0.0, 0.0, 0.3])
    cov = np.diag([s_pos**2, s_pos**2, s_ang**2, 0.0])
    lm = np.array([depth * math.cos(0.3) - lateral * math.sin(0.3),
                   depth * math.sin(0.3) + lateral * math.cos(0.3)])  # fmt: skip
    err = rng.normal(0.0, 1.0, 3) * np.array([s_pos, s_pos, s_ang])
    x_true = x + np.append(err, 0.0)
    if stereo.landmark_in_camera(x_true, lm)[1] < 0.3:
        return
    z = stereo.project(x_true, lm, RIG)
    region = search_region(x, cov, lm, (0.2, 1.8), 7, RIG, GEOM, 1.0)
    linear = segments.iterated_gate_d2(x, cov, lm[None], z[None], RIG, 1.0, iterations=0)
    image = stereo.project(x, lm, RIG)
    s = stereo.projection_covariance(x, cov, lm, RIG) + np.eye(2)
    assert linear[0] == pytest.approx(float((z - image) @ np.linalg.solve(s, z - image)))
    if region is not None:
        assert np.allclose(region.cov, s)
    pose_d2 = float(err @ (err / np.array([s_pos, s_pos, s_ang]) ** 2))
    iterated = segments.iterated_gate_d2(x, cov, lm[None], z[None], RIG, 1.0)
    assert iterated[0] <= pose_d2 * 1.05 + 1e-6


def _pair_image(views: list[tuple[float, float]], camera_x: float) -> np.ndarray:
    """Landmark step edges at world points seen from the origin along +x (one camera)."""
    rng = np.random.default_rng(int(camera_x * 1000) % 2**31)
    img = np.full((480, 640), 90.0)
    cols = np.arange(640, dtype=float)
    for wx, wy in views:
        cx, cy = -wy, wx
        u = 320 + 400.0 * (cx - camera_x) / cy
        top, bottom = int(np.ceil(240 - 400 * 0.8 / cy)), int(240 + 400 * 0.8 / cy)
        frac = np.clip(cols + 0.5 - u, 0.0, 1.0)
        img[top : bottom + 1] += 50.0 * frac[None, :] * (1 if int(u) % 2 else -1)
    img += rng.normal(0.0, 1.0, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def test_detector_associates_a_pair_of_landmarks() -> None:
    """Two landmarks in a synthetic pair: both associated, triangulated near the truth (Eq. 5),
    with the Eq. (8) covariance; a map landmark out of view is not searched."""
    world = [(3.0, 0.5), (4.0, -0.6)]
    lms = [MapLandmark(i + 1, np.array(p), 0.2, 1.8) for i, p in enumerate(world)]
    lms.append(MapLandmark(9, np.array([-3.0, 0.0]), 0.2, 1.8))  # behind the camera
    det = SegmentDetector(lms, [], RIG, 1.0, DetectorConfig())
    left = _pair_image(world, -0.15)
    right = _pair_image(world, 0.15)
    x_hat = np.array([0.02, -0.01, 0.01, 0.0])  # theta + phi = 0: looking along +x
    cov = np.diag([0.05**2, 0.05**2, np.radians(2) ** 2, 0.0])
    result = det.detect(left, right, x_hat, cov, GEOM)
    assert {r.landmark_id for r in result.regions} == {1, 2}
    got = {d.landmark_id: d for d in result.associated}
    assert set(got) == {1, 2}, result
    assert result.mode == 'pair'
    for lid, (wx, wy) in zip((1, 2), world, strict=True):
        d = got[lid]
        assert np.allclose(d.o, [-wy, wx], atol=[0.02, 0.1])
        expected = stereo.triangulation_covariance(np.array([d.xl, d.xr]), RIG, 1.0)
        assert np.allclose(d.cov, expected)


def test_detector_single_landmark_takes_the_nearest_segment() -> None:
    """With one landmark in view the nearest segment in its region is taken."""
    world = [(3.0, 0.3)]
    lms = [MapLandmark(5, np.array(world[0]), 0.2, 1.8)]
    det = SegmentDetector(lms, [], RIG, 1.0, DetectorConfig())
    x_hat = np.array([0.0, 0.0, 0.0, 0.0])
    cov = np.diag([0.03**2, 0.03**2, np.radians(1) ** 2, 0.0])
    result = det.detect(_pair_image(world, -0.15), _pair_image(world, 0.15), x_hat, cov, GEOM)
    assert result.mode == 'single'
    assert [d.landmark_id for d in result.associated] == [5]


def test_detector_rejects_garbage_images() -> None:
    """Mismatched shapes are a ValueError; blank images give no detections."""
    det = SegmentDetector([MapLandmark(1, np.array([3.0, 0.0]), 0.2, 1.8)], [], RIG, 1.0)
    x = np.array([0.0, 0.0, 0.0, 0.0])
    cov = np.eye(4) * 1e-3
    with pytest.raises(ValueError):
        det.detect(np.zeros((480, 640), np.uint8), np.zeros((480, 320), np.uint8), x, cov)
    blank = np.full((480, 640), 128, np.uint8)
    assert det.detect(blank, blank, x, cov).detections == []


def test_corner_seen_differently_by_the_two_cameras_is_flagged() -> None:
    """A box corner seen with one face edge-on (or from one camera only) is unreliable; seen
    squarely from the front diagonal it is not. Central occlusion hides the far corner."""
    box = [(2.0, -0.5), (3.0, -0.5), (3.0, 0.5), (2.0, 0.5)]
    corner = MapLandmark(1, np.array([2.0, 0.5]), 0.2, 1.8, corner=True)
    far = MapLandmark(2, np.array([3.0, 0.5]), 0.2, 1.8, corner=True)
    det = SegmentDetector([corner, far], [box], RIG, 1.0)
    diagonal = np.array([1.0, 1.5, -np.pi / 4, 0.0])  # looking at the corner at 45 degrees
    assert not det.corner_unreliable(diagonal, corner)
    edge_on = np.array([0.0, 0.5, 0.0, 0.0])  # in the plane of the north face
    assert det.corner_unreliable(edge_on, corner)
    assert det.occluded(np.array([1.0, 0.0, 0.0, 0.0]), far)
    assert not det.occluded(diagonal, corner)


@settings(max_examples=200, deadline=None)
@given(
    depth=st.floats(0.3, 12.0),
    depth_sd=st.floats(0.001, 2.0),
    k=st.floats(1.0, 5.0),
)
def test_disparity_interval_is_the_depth_interval(depth: float, depth_sd: float, k: float) -> None:
    """The disparity interval is the image of the depth interval c_y -+ k sigma_c (Eq. 5): it
    contains the predicted disparity, its near end is unbounded once the depth interval reaches
    the camera, and for a small sigma it is the linearised D -+ k sd."""
    two_af = 2.0 * 0.15 * 400.0  # a = 0.15 m, f = 400 px
    d = two_af / depth
    sd = d * depth_sd / depth  # first order: sigma_D = D sigma_c / c_y
    lo, hi = segments.disparity_interval(d, sd, k)
    assert lo <= d <= hi
    assert lo == pytest.approx(two_af / (depth + k * depth_sd), rel=1e-9)
    if abs(depth - k * depth_sd) < 1e-9 * depth:  # on the camera: rounding picks the side
        assert hi > 1e6 * d
    elif depth - k * depth_sd > 0:
        assert hi == pytest.approx(two_af / (depth - k * depth_sd), rel=1e-9)
    else:
        assert hi == math.inf
    small = 1e-4 * d
    lo_s, hi_s = segments.disparity_interval(d, small, k)
    assert lo_s == pytest.approx(d - k * small, rel=1e-6)
    assert hi_s == pytest.approx(d + k * small, rel=1e-6)

"""The stereo renderer (sim_nodes.render): Eq. (11) columns, disparity, rows, occlusion, poles,
distractors and noise. No DDS."""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_nodes.render import (
    CEILING_GREY,
    FLOOR_GREY,
    PANEL_CONTRAST,
    POLE_GREY,
    StereoRenderer,
    landmark_views,
    render_pair,
)
from viewplan_ros.core import stereo
from viewplan_ros.core.scenario import Scenario, paper_settings, parse_scenario

BASE: dict[str, Any] = {
    'name': 'render_test',
    **paper_settings(),
    'start': {'x': 0.0, 'y': 0.0, 'theta_deg': 0},
    'goal': {'x': 8.0, 'y': 0.0},
    'obstacles': [
        [[-1.0, 0.9], [9.0, 0.9], [9.0, 1.2], [-1.0, 1.2]],
        [[-1.0, -1.2], [9.0, -1.2], [9.0, -0.9], [-1.0, -0.9]],
        [[10.0, -3.0], [10.5, -3.0], [10.5, 3.0], [10.0, 3.0]],  # end wall
    ],
    'landmarks': [
        {'id': 1, 'x': 1.0, 'y': 0.9, 'z_min': 0.5, 'z_max': 1.5},
        {'id': 2, 'x': 2.5, 'y': -0.9, 'z_min': 0.2, 'z_max': 1.8},
        {'id': 3, 'x': 3.5, 'y': 0.9, 'z_min': 0.5, 'z_max': 1.5},
        {'id': 4, 'x': 5.0, 'y': -0.9, 'z_min': 0.2, 'z_max': 1.8},
        {'id': 5, 'x': 6.0, 'y': 0.9, 'z_min': 0.2, 'z_max': 1.8},
        {'id': 6, 'x': 7.5, 'y': -0.9, 'z_min': 0.3, 'z_max': 1.6},
        {'id': 7, 'x': 10.0, 'y': 0.4, 'z_min': 0.2, 'z_max': 1.8},
        {'id': 8, 'x': 9.5, 'y': 0.0, 'z_min': 0.2, 'z_max': 1.8},  # free space: a pole
    ],
}


def make(data: dict[str, Any] | None = None, **noise: Any) -> Scenario:
    """A scenario from a dict (BASE by default) with noise keys overridden."""
    d = copy.deepcopy(BASE if data is None else data)
    d['noise'].update(noise)
    return parse_scenario(d, '<render_test>')


def expected_columns(sc: Scenario, state: np.ndarray, lm: Any) -> tuple[float, float, float]:
    """(u_left, u_right, c_y) from the paper's model in viewplan_ros.core.stereo (Eq. 11, 12)."""
    rig = sc.camera.rig
    xl, xr = stereo.project(state, np.array([lm.x, lm.y]), rig)  # Eq. (13)
    c_y = stereo.landmark_in_camera(state, np.array([lm.x, lm.y]))[1]
    cx = 0.5 * sc.camera.image_width
    return cx + xl, cx + xr, float(c_y)


def edge_near(row: np.ndarray, u: float, min_step: float) -> float | None:
    """Sub-pixel position (midpoint between pixel centres) of the strongest horizontal step of at
    least ``min_step`` within 1.5 px of column ``u``, or None."""
    diff = np.abs(np.diff(row.astype(float)))
    pos = np.arange(len(diff)) + 0.5  # the step between pixels i and i + 1 sits at i + 0.5
    near = np.abs(pos - u) <= 1.5
    if not near.any() or diff[near].max() < min_step:
        return None
    return float(pos[near][np.argmax(diff[near])])


def distractor_columns(sc: Scenario, state: np.ndarray, skip: int) -> list[float]:
    """Columns of every other vertical edge source: polygon vertices and other landmarks."""
    rig, cx = sc.camera.rig, 0.5 * sc.camera.image_width
    pts = [np.array(v) for poly in sc.obstacles for v in poly]
    pts += [np.array([lm.x, lm.y]) for lm in sc.landmarks if lm.id != skip]
    out = []
    for p in pts:
        if stereo.landmark_in_camera(state, p)[1] > 0.05:
            out.extend(cx + stereo.project(state, p, rig))
    return out


def random_states(n: int, seed: int) -> list[np.ndarray]:
    """Poses inside the corridor looking in varied directions."""
    rng = np.random.default_rng(seed)
    return [
        np.array([rng.uniform(-0.5, 7.0), rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), phi])
        for phi in rng.uniform(-1.3, 1.3, n)
    ]


def test_landmark_columns_follow_eq11_and_disparity_the_depth() -> None:
    """Each visible landmark's edge lies within 1 px of Eq. (11) in both images; the measured
    disparity gives the depth 2 a f / D."""
    sc = make(sigma_pixel=0)
    r = StereoRenderer(sc)
    checked = 0
    for state in random_states(60, seed=1):
        left, right = r.render(state)
        views = {v.id: v for v in r.landmark_views(state)}
        for lm in sc.landmarks:
            view = views[lm.id]
            ul, ur, c_y = expected_columns(sc, state, lm)
            if not view.visible or not view.on_face:
                continue
            assert view.u_left == pytest.approx(ul) and view.u_right == pytest.approx(ur)
            assert view.depth == pytest.approx(c_y)
            others = distractor_columns(sc, state, lm.id)
            if any(abs(o - u) < 3.0 for o in others for u in (ul, ur)):
                continue  # another vertical edge within 3 px: ambiguous by construction
            if not (2 <= ul <= sc.camera.image_width - 3 and 2 <= ur <= sc.camera.image_width - 3):
                continue
            v = int(np.clip(round(0.5 * (view.v_top + view.v_bottom)), 0, 479))
            el = edge_near(left[v], ul, 0.7 * PANEL_CONTRAST)
            er = edge_near(right[v], ur, 0.7 * PANEL_CONTRAST)
            assert el is not None and er is not None, (state, lm.id)
            assert abs(el - ul) <= 1.0 and abs(er - ur) <= 1.0, (el, ul, er, ur)
            a, f = r.a, r.f
            depth = 2.0 * a * f / (el - er)  # Eq. (5)
            d_expected = ul - ur
            tol = c_y / (d_expected - 2.0) * 2.0  # a 2 px disparity error bound
            assert depth == pytest.approx(c_y, abs=tol)
            checked += 1
    assert checked >= 40


def test_landmark_edge_spans_z_min_to_z_max() -> None:
    """The first landmark on a face is an edge only between the rows of z_max and z_min."""
    sc = make(sigma_pixel=0)
    r = StereoRenderer(sc)
    state = np.array([-0.5, 0.0, 0.0, 0.4])
    left, _ = r.render(state)
    lm1 = next(v for v in r.landmark_views(state) if v.id == 1)
    assert lm1.visible
    cy_row, f = 240.0, 400.0
    c_y = lm1.depth
    assert lm1.v_top == pytest.approx(cy_row - f * (1.5 - 1.0) / c_y)
    assert lm1.v_bottom == pytest.approx(cy_row - f * (0.5 - 1.0) / c_y)
    inside = int(math.ceil(lm1.v_top)) + 2
    assert edge_near(left[inside], lm1.u_left, 0.7 * PANEL_CONTRAST) is not None
    for row in (int(math.floor(lm1.v_top)) - 2, int(math.ceil(lm1.v_bottom)) + 2):
        assert edge_near(left[row], lm1.u_left, 20) is None, row


def test_occluded_landmark_does_not_appear() -> None:
    """A box between the camera and a landmark hides it: no edge, and not reported visible.
    Without the box the same landmark is there."""
    data = copy.deepcopy(BASE)
    state = np.array([0.0, 0.0, 0.0, 0.0])
    sc_open = make(data, sigma_pixel=0)
    lm7 = next(lm for lm in sc_open.landmarks if lm.id == 7)
    ul, _, _ = expected_columns(sc_open, state, lm7)
    left, _ = StereoRenderer(sc_open).render(state)
    view = next(v for v in landmark_views(sc_open, state) if v.id == 7)
    assert view.visible
    row = int(round(0.5 * (view.v_top + view.v_bottom)))
    assert edge_near(left[row], ul, 0.7 * PANEL_CONTRAST) is not None

    data['obstacles'].append([[4.0, 0.1], [4.6, 0.1], [4.6, 0.7], [4.0, 0.7]])  # hides id 7
    sc_box = make(data, sigma_pixel=0)
    left, right = StereoRenderer(sc_box).render(state)
    view = next(v for v in landmark_views(sc_box, state) if v.id == 7)
    assert not view.visible_left and not view.visible_right
    assert edge_near(left[row], ul, 20) is None


def test_pole_in_free_space() -> None:
    """A landmark off every face is drawn as a dark pole centred on its Eq. (11) column."""
    sc = make(sigma_pixel=0)
    r = StereoRenderer(sc)
    state = np.array([0.0, 0.0, 0.0, 0.0])
    view = next(v for v in r.landmark_views(state) if v.id == 8)
    assert not view.on_face and view.visible
    left, right = r.render(state)
    row = int(round(0.5 * (view.v_top + view.v_bottom)))
    for img, u in ((left, view.u_left), (right, view.u_right)):
        assert img[row, int(round(u))] == POLE_GREY
        half = r.pole_radius * r.f / view.depth
        assert img[row, int(round(u + half + 2))] != POLE_GREY
        assert img[row, int(round(u - half - 2))] != POLE_GREY
    above = int(math.floor(view.v_top)) - 2
    assert left[above, int(round(view.u_left))] != POLE_GREY


def test_corners_appear_as_distractors() -> None:
    """Polygon corners that are not landmarks produce vertical edges too."""
    sc = make(sigma_pixel=0)
    r = StereoRenderer(sc)
    state = np.array([0.0, 0.0, 0.0, 0.0])
    left, _ = r.render(state)
    rig = sc.camera.rig
    corner = np.array([9.0, 0.9])  # end of the left wall, seen against the far end wall
    ul = 320.0 + stereo.project(state, corner, rig)[0]
    assert edge_near(left[240], ul, 10) is not None


def test_floor_ceiling_and_shape() -> None:
    """mono8 images of the scenario's size; nothing hit straight up or down is floor or ceiling."""
    sc = make(sigma_pixel=0)
    left, right = render_pair(sc, np.array([0.0, 0.0, 0.0, 0.0]), None)
    assert left.shape == right.shape == (480, 640)
    assert left.dtype == np.uint8 and right.dtype == np.uint8
    assert left[0, 320] == CEILING_GREY and left[479, 320] == FLOOR_GREY


def test_noise_is_gaussian_of_sigma_pixel_grey_levels() -> None:
    """Noisy minus clean is zero-mean with the scenario's sigma (plus rounding); the two images
    of a pair, and consecutive pairs, have different noise."""
    sc = make(sigma_pixel=2.0)
    r = StereoRenderer(sc)
    state = np.array([1.0, 0.0, 0.1, 0.3])
    clean_l, clean_r = r.render(state)
    rng = np.random.default_rng(0)
    noisy_l, noisy_r = r.render(state, rng)
    again_l, _ = r.render(state, rng)
    nl = noisy_l.astype(float) - clean_l
    nr = noisy_r.astype(float) - clean_r
    assert abs(nl.mean()) < 0.02
    assert nl.std() == pytest.approx(math.sqrt(4.0 + 1.0 / 12.0), rel=0.03)
    assert abs(np.corrcoef(nl.ravel(), nr.ravel())[0, 1]) < 0.02
    assert abs(np.corrcoef(nl.ravel(), (again_l.astype(float) - clean_l).ravel())[0, 1]) < 0.02
    # same seed, same images
    a = r.render(state, np.random.default_rng(5))
    b = r.render(state, np.random.default_rng(5))
    np.testing.assert_array_equal(a[0], b[0])


def test_large_noise_clips_instead_of_wrapping() -> None:
    """A noise sigma beyond the intensity margin takes the clipping path (no wrap-around)."""
    sc = make(sigma_pixel=40.0)
    r = StereoRenderer(sc)
    clean, _ = r.render(np.array([0.0, 0.0, 0.0, 0.0]))
    noisy, _ = r.render(np.array([0.0, 0.0, 0.0, 0.0]), np.random.default_rng(1))
    bright = clean >= 200
    # wrap-around would turn some bright pixels plus noise into very dark ones
    assert (noisy[bright] < 100).mean() < 0.01


def test_coincident_faces_do_not_flicker() -> None:
    """Two overlapping obstacles with collinear (sloped) sides: one face is drawn over the overlap
    in every column, so rounding creates no spurious edges."""

    def line(x: float) -> float:
        return 1.0 + 0.37 * x

    data = copy.deepcopy(BASE)
    data['obstacles'] = [
        [[0.0, line(0.0)], [2.0, line(2.0)], [2.0, line(2.0) + 0.3], [0.0, line(0.0) + 0.3]],
        [[3.0, line(3.0)], [3.0, line(3.0) + 0.5], [0.7, line(0.7) + 0.5], [0.7, line(0.7)]],
    ]
    data['landmarks'] = []
    data['goal'] = {'x': 1.0, 'y': -1.0}
    sc = make(data, sigma_pixel=0)
    r = StereoRenderer(sc)
    rig, cx = sc.camera.rig, 0.5 * sc.camera.image_width
    for x0 in np.linspace(0.0, 3.0, 13):
        state = np.array([x0, -1.0, 0.0, math.pi / 2])  # looking at the sloped faces
        for img, side in zip(r.render(state), (0, 1), strict=True):
            ends = [
                cx + stereo.project(state, np.array([x, line(x)]), rig)[side] for x in (0.8, 1.9)
            ]
            lo, hi = min(ends), max(ends)
            cols = slice(int(math.ceil(max(lo, 0))), int(math.floor(min(hi, 639))))
            steps = np.abs(np.diff(img[240, cols].astype(int)))
            assert steps.size == 0 or steps.max() < 15, (x0, side, steps.max())


@settings(max_examples=40, deadline=None)
@given(
    depth=st.floats(1.0, 8.0),
    lateral=st.floats(-0.5, 0.5),
    yaw=st.floats(-0.4, 0.4),
    pan=st.floats(-0.3, 0.3),
)
def test_property_single_landmark_edge_at_eq11(
    depth: float, lateral: float, yaw: float, pan: float
) -> None:
    """Property: a lone landmark on a wall facing the camera is an edge within 1 px of Eq. (11) in
    both images, with the disparity 2 a f / c_y."""
    data = copy.deepcopy(BASE)
    data['obstacles'] = [
        [[depth, -20.0], [depth + 0.3, -20.0], [depth + 0.3, 20.0], [depth, 20.0]]
    ]
    data['landmarks'] = [{'id': 1, 'x': depth, 'y': lateral * depth, 'z_min': 0.3, 'z_max': 1.7}]
    data['goal'] = {'x': 0.0, 'y': 1.0}
    sc = make(data, sigma_pixel=0)
    r = StereoRenderer(sc)
    state = np.array([0.0, 0.0, yaw, pan])
    view = r.landmark_views(state)[0]
    ul, ur, c_y = expected_columns(sc, state, sc.landmarks[0])
    assert view.u_left == pytest.approx(ul) and view.u_right == pytest.approx(ur)
    assert ul - ur == pytest.approx(2 * r.a * r.f / c_y)  # Eq. (5): disparity = 2 a f / c_y
    if not (2 <= ur and ul <= 637):
        return
    left, right = r.render(state)
    row = int(round(0.5 * (view.v_top + view.v_bottom)))
    el = edge_near(left[row], ul, 0.7 * PANEL_CONTRAST)
    er = edge_near(right[row], ur, 0.7 * PANEL_CONTRAST)
    assert el is not None and er is not None
    assert abs(el - ul) <= 1.0 and abs(er - ur) <= 1.0

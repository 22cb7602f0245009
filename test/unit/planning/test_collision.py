"""The planner's collision index: an area touches an obstacle region when its outline crosses one
or one lies wholly inside it (:meth:`ObstacleIndex.areas_hold` with :meth:`lines_collide`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from viewplan_ros.core.regions import PlanningMap
from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.planning import collision
from viewplan_ros.planning.bounds import ellipse_rings

SCENARIOS = Path(__file__).resolve().parents[3] / 'config' / 'scenarios'
MAPS = {name: PlanningMap.from_scenario(load_scenario(SCENARIOS / f'{name}.yaml'))
        for name in ('open_hall', 'gap_field')}  # fmt: skip


def _index(name: str, tree: bool, monkeypatch: pytest.MonkeyPatch) -> collision.ObstacleIndex:
    if tree:  # the large-map path: the STRtree instead of the prepared union
        monkeypatch.setattr(collision, 'PREPARED_UNION_MAX', 0)
    return collision.ObstacleIndex(MAPS[name])


@pytest.mark.parametrize('tree', [False, True])
def test_an_obstacle_wholly_inside_an_area_is_held(
    tree: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A ring around a whole table touches no region with its outline, and holds one."""
    index = _index('open_hall', tree, monkeypatch)
    table = min(MAPS['open_hall'].components, key=lambda c: c.area)
    (x0, y0, x1, y1), pad = table.bounds, 0.05
    around = np.array([[x0 - pad, y0 - pad], [x1 + pad, y0 - pad], [x1 + pad, y1 + pad],
                       [x0 - pad, y1 + pad], [x0 - pad, y0 - pad]])  # fmt: skip
    inside = np.array([[(x0 + x1) / 2, (y0 + y1) / 2]]) + 0.01 * np.array(
        [[-1, -1], [1, -1], [1, 1], [-1, 1], [-1, -1]]
    )
    beside = around + np.array([x1 - x0 + 1.0, 0.0])
    outlines = np.stack([around, beside])
    np.testing.assert_array_equal(index.lines_collide(outlines), [False, False])
    np.testing.assert_array_equal(index.areas_hold(outlines), [True, False])
    assert index.lines_collide(inside[None])[0]  # a small area inside the table: its outline


@settings(max_examples=150, deadline=None)
@given(
    name=st.sampled_from(sorted(MAPS)),
    tree=st.booleans(),
    centre=st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 1.0)),
    axes=st.tuples(st.floats(0.05, 2.0), st.floats(0.05, 2.0)),
    angle=st.floats(0.0, np.pi),
    on=st.integers(-1, 8),
)
def test_outline_or_held_is_the_area_touching_a_region(
    name: str,
    tree: bool,
    centre: tuple[float, float],
    axes: tuple[float, float],
    angle: float,
    on: int,
) -> None:
    """Over random ellipses on the map (anywhere, or about one of its components, where an
    ellipse can hold it whole): crossing or holding a region is shapely's intersection of the
    ellipse's polygon with the regions."""
    with pytest.MonkeyPatch.context() as mp:
        index = _index(name, tree, mp)
        parts = MAPS[name].components
        if on < 0:
            x0, y0, x1, y1 = MAPS[name].obstacle_regions.bounds
        else:
            x0, y0, x1, y1 = parts[on % len(parts)].bounds
        mean = np.array([[x0 + centre[0] * (x1 - x0), y0 + centre[1] * (y1 - y0)]])
        rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
        cov = rot @ np.diag(np.square(axes)) @ rot.T
        ring = ellipse_rings(mean, cov[None], 1.0)
        touches = bool(index.lines_collide(ring)[0] or index.areas_hold(ring)[0])
        assert touches == Polygon(ring[0]).intersects(MAPS[name].obstacle_regions)

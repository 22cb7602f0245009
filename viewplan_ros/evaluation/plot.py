"""The one map plotter of ``viewplan-plan``, ``viewplan-evaluate`` and ``viewplan-bringup``.

Each tool's picture is the same map (:func:`draw_map`: obstacles, obstacle regions, with a
planning map the enlarged regions and narrow spaces, landmarks, start and goal) and the same
target trajectory (:func:`draw_target_trajectory`), in one palette (:data:`STYLE`), with the
layers of its own on top: the true path, the viewpoints, the predicted and estimated 3-sigma
ellipses (:func:`draw_estimates`), the lines of sight to the observed landmarks, the speed chart
of Fig. 12 (:func:`draw_speed_chart`). The callers lay out their figures (:func:`new_figure`,
:func:`finish_map`, :func:`save_figure`) and keep their own titles, legends and file names.

Regions are drawn as one compound path per polygon, exterior and interior rings together
(:func:`region_paths`), so that a hole stays open: a room whose walls' obstacle regions close
around its inside shows that inside as free space, not as obstacle.

matplotlib is imported inside the functions, never when this module is imported, so that the
library stays light; the figures are plain :class:`matplotlib.figure.Figure` objects on the Agg
canvas, without pyplot, so plotting neither needs a display nor changes the backend of a caller
that uses pyplot itself.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np
from shapely.geometry.polygon import orient

from viewplan_ros.core import motion
from viewplan_ros.core.regions import _polygons
from viewplan_ros.core.types import FloatArray

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure
    from matplotlib.path import Path as MplPath
    from shapely.geometry.base import BaseGeometry

    from viewplan_ros.core.regions import PlanningMap
    from viewplan_ros.core.scenario import Scenario

# One palette for every tool: a colour means the same thing in each picture.
STYLE: dict[str, str] = {
    'obstacle': '#555555',
    'obstacle_region': '#f4b6b6',
    'enlarged_region': '#fff2b3',
    'narrow_space': '#f7c77e',
    'target': 'b',
    'narrow_span': 'tab:purple',
    'true_path': 'g',
    'predicted': 'tab:red',
    'estimated': 'tab:blue',
}


class EstimateMarks(Protocol):
    """One viewpoint's estimate (x, y, theta, ...) and its covariance, and the prediction made
    without that viewpoint's observation (``None`` where there is none, e.g. the first
    viewpoint). :class:`~viewplan_ros.evaluation.monte_carlo.Cycle` and
    :class:`~viewplan_ros.evaluation.run_summary.ViewpointEllipses` are both such marks."""

    @property
    def estimate(self) -> FloatArray: ...

    @property
    def estimate_cov(self) -> FloatArray: ...

    @property
    def predicted(self) -> FloatArray | None: ...

    @property
    def predicted_cov(self) -> FloatArray | None: ...


# --- figures ----------------------------------------------------------------------------------


def new_figure(
    figsize: tuple[float, float], height_ratios: Sequence[float] | None = None
) -> tuple[Figure, list[Axes]]:
    """A figure on the Agg canvas with one axes, or one per entry of ``height_ratios`` stacked
    top to bottom; no pyplot, so nothing global changes and nothing needs closing."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    if height_ratios is None:
        return fig, [fig.add_subplot()]
    axes = fig.subplots(len(height_ratios), 1, gridspec_kw={'height_ratios': list(height_ratios)})
    return fig, list(np.atleast_1d(axes))


def finish_map(ax: Axes, title: str) -> None:
    """Equal scales in metres, the view around everything drawn, a light grid, ``title``."""
    ax.set_aspect('equal')
    ax.autoscale_view()
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_title(title)


def save_figure(fig: Figure, path: str | Path, dpi: int) -> None:
    """Lay the figure out tightly and write it to ``path`` at ``dpi``, in the format its
    extension names (``--plot FILE.png``: a PNG; matplotlib's own choice, as the tools always
    did), at the figure's size whatever the map."""
    fig.tight_layout()
    fig.savefig(str(path), dpi=dpi)


# --- map ---------------------------------------------------------------------------------------


def region_paths(geom: BaseGeometry) -> list[MplPath]:
    """One matplotlib path per polygon of ``geom``: its exterior ring and each interior ring
    (hole) a closed sub-path, oriented against each other (:func:`shapely.geometry.polygon.orient`)
    so that filling leaves the holes open under either fill rule. Separate paths, because two
    overlapping polygons in one path would cancel where they overlap."""
    from matplotlib.path import Path as MplPath

    paths = []
    for poly in _polygons(geom):
        poly = orient(poly, 1.0)
        rings = [np.asarray(r.coords)[:, :2] for r in (poly.exterior, *poly.interiors)]
        codes = [
            np.array([MplPath.MOVETO] + [MplPath.LINETO] * (len(r) - 2) + [MplPath.CLOSEPOLY])
            for r in rings
        ]
        paths.append(MplPath(np.concatenate(rings), np.concatenate(codes)))
    return paths


def fill_region(
    ax: Axes, geom: BaseGeometry | Iterable[BaseGeometry], label: str | None, **style: object
) -> None:
    """Fill ``geom`` (one geometry, or several, e.g. a scenario's obstacles) with its holes
    open, one patch per polygon, the first labelled ``label`` in the legend; nothing for an
    empty geometry."""
    from matplotlib.patches import PathPatch
    from shapely.geometry.base import BaseGeometry

    geoms = [geom] if isinstance(geom, BaseGeometry) else list(geom)
    for path in (p for g in geoms for p in region_paths(g)):
        ax.add_patch(PathPatch(path, label=label, **style))
        label = None


def draw_map(
    ax: Axes,
    scenario: Scenario,
    planning_map: PlanningMap | None = None,
    landmark_ids: bool = False,
) -> None:
    """The scenario's map: with ``planning_map`` its enlarged regions, narrow spaces and
    (united) obstacle regions, otherwise each obstacle's region; then the obstacles, the
    landmarks (with their ids if ``landmark_ids``), the start and the goal."""
    if planning_map is not None:
        fill_region(
            ax, planning_map.enlarged_regions, 'enlarged region',
            facecolor=STYLE['enlarged_region'], edgecolor='none',
        )  # fmt: skip
        fill_region(
            ax, planning_map.narrow_space, 'narrow space',
            facecolor=STYLE['narrow_space'], edgecolor='none',
        )  # fmt: skip
        regions: BaseGeometry | list[BaseGeometry] = planning_map.obstacle_regions
    else:
        regions = list(scenario.obstacle_regions())
    fill_region(
        ax, regions, 'obstacle region', facecolor=STYLE['obstacle_region'], edgecolor='none'
    )
    fill_region(
        ax, scenario.obstacle_polygons(), 'obstacle',
        facecolor=STYLE['obstacle'], edgecolor='k',
    )  # fmt: skip
    if scenario.landmarks:
        ax.plot(
            [lm.x for lm in scenario.landmarks], [lm.y for lm in scenario.landmarks], 'k^', ms=5,
            label='landmarks',
        )  # fmt: skip
        if landmark_ids:
            for lm in scenario.landmarks:
                ax.annotate(
                    str(lm.id), (lm.x, lm.y), fontsize=7, xytext=(2, 2),
                    textcoords='offset points',
                )  # fmt: skip
    gx, gy = scenario.goal
    ax.plot([scenario.start.x], [scenario.start.y], 'ks', ms=6, label='start')
    ax.plot([gx], [gy], 'k*', ms=10, label='goal')


def draw_target_trajectory(
    ax: Axes,
    xy: FloatArray,
    narrow: Sequence[FloatArray] = (),
    joints: FloatArray | None = None,
) -> None:
    """The target trajectory through the points ``xy`` (N, 2), dashed; its narrow spans (each
    an (M, 2) run of points) drawn thick over it; its joints (K, 2) as dots."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if len(xy):
        ax.plot(xy[:, 0], xy[:, 1], '--', color=STYLE['target'], lw=1, label='target trajectory')
    for i, span in enumerate(narrow):
        span = np.asarray(span, dtype=float).reshape(-1, 2)
        ax.plot(
            span[:, 0], span[:, 1], color=STYLE['narrow_span'], lw=3,
            label='narrow span' if i == 0 else None,
        )  # fmt: skip
    if joints is not None and len(joints):
        j = np.asarray(joints, dtype=float).reshape(-1, 2)
        ax.plot(j[:, 0], j[:, 1], 'k.', ms=4, label='joints')


# --- run layers --------------------------------------------------------------------------------


def draw_true_path(ax: Axes, xy: FloatArray) -> None:
    """The true path through ``xy`` (N, 2); nothing without points."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if len(xy):
        ax.plot(xy[:, 0], xy[:, 1], '-', color=STYLE['true_path'], lw=1.2, label='true path')


def draw_true_viewpoints(ax: Axes, xy: FloatArray) -> None:
    """Where the images were really taken, ``xy`` (N, 2), as open circles."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if len(xy):
        ax.plot(
            xy[:, 0], xy[:, 1], 'o', color=STYLE['true_path'], ms=3, mfc='none',
            label='viewpoints (true)',
        )  # fmt: skip


def draw_ellipse(
    ax: Axes, mean: FloatArray, cov: FloatArray, color: str, lw: float, k: float = 3.0
) -> None:
    """The k-sigma ellipse of the (x, y) part of ``mean`` and ``cov``, unfilled."""
    from matplotlib.patches import Ellipse

    major, minor, angle = motion.ellipse_axes(np.asarray(cov, dtype=float)[:2, :2], k)
    ax.add_patch(
        Ellipse(
            (float(mean[0]), float(mean[1])), 2 * major, 2 * minor,
            angle=math.degrees(angle), fill=False, color=color, lw=lw,
        )
    )  # fmt: skip


def draw_estimates(ax: Axes, marks: Iterable[EstimateMarks]) -> None:
    """Per viewpoint: the predicted (outer, red) and estimated (inner, blue) 3-sigma ellipses,
    the estimate as a dot with an arrow along its heading; legend entries for all three even
    when there are no marks (the legend reads the same for every run)."""
    for i, m in enumerate(marks):
        if m.predicted is not None and m.predicted_cov is not None:
            draw_ellipse(ax, m.predicted, m.predicted_cov, STYLE['predicted'], 0.8)
        draw_ellipse(ax, m.estimate, m.estimate_cov, STYLE['estimated'], 1.0)
        x, y, theta = (float(v) for v in m.estimate[:3])
        ax.annotate(
            '', xy=(x + 0.25 * math.cos(theta), y + 0.25 * math.sin(theta)), xytext=(x, y),
            arrowprops={'arrowstyle': '->', 'color': 'k', 'lw': 0.8},
        )  # fmt: skip
        ax.plot([x], [y], 'ko', ms=2.5, label='viewpoint (estimate)' if i == 0 else None)
    ax.plot([], [], color=STYLE['predicted'], label='predicted 3σ (outer)')
    ax.plot([], [], color=STYLE['estimated'], label='estimated 3σ (inner)')


def draw_sight_lines(ax: Axes, lines: Iterable[tuple[FloatArray, FloatArray]]) -> None:
    """Dotted grey lines, each from a true viewpoint to a landmark observed there."""
    for a, b in lines:
        ax.plot([a[0], b[0]], [a[1], b[1]], ':', color='0.6', lw=0.5)


def draw_speed_chart(ax: Axes, t: FloatArray, speed: FloatArray, step: FloatArray) -> None:
    """Fig. 12: the speed s/T per cycle as steps over time ``t`` [s] and the step length s of
    each cycle as dots on a second axis, from 0; axes and grid even without cycles."""
    if len(t):
        ax.step(t, speed, where='post', color='tab:blue', label='speed s/T [m/s]')
        ax.set_ylabel('speed [m/s]')
        sx = ax.twinx()
        sx.plot(t, step, 'o', color='tab:orange', ms=4, label='step s [m]')
        sx.set_ylabel('step [m]')
        sx.set_ylim(bottom=0.0)
        lines, labels = ax.get_legend_handles_labels()
        more_lines, more_labels = sx.get_legend_handles_labels()
        ax.legend(lines + more_lines, labels + more_labels, loc='upper right', fontsize=8)
    ax.set_ylim(bottom=0.0)
    ax.set_xlabel('time [s] (simulated, from the first viewpoint)')
    ax.grid(True, alpha=0.3)

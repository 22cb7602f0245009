"""RViz and nav_msgs views of the plan: ``target_trajectory`` (Path) and ``markers``.

Node-boundary code (imports message types). Everything is in the ``map`` frame; marker
namespaces (``obstacle_regions``, ``enlarged_regions``, ``narrow_space``, ``viewpoints``,
``predicted_3sigma``, ``estimated_3sigma``) let a user toggle each layer in RViz.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

import numpy as np
from geometry_msgs.msg import Point, PoseStamped
from nav_msgs.msg import Path
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from viewplan_ros.core.motion import ellipse_axes
from viewplan_ros.core.types import FloatArray
from viewplan_ros.ros.convert import MAP_FRAME, header, yaw_quaternion

if TYPE_CHECKING:  # annotations only: the planner node imports this before the planning library
    from viewplan_ros.planning.trajectory import TargetTrajectory


def path_message(trajectory: TargetTrajectory, stamp: float, step: float = 0.05) -> Path:
    """The target trajectory sampled every ``step`` metres, with its tangent as orientation."""
    n = max(2, int(np.ceil(trajectory.length / step)) + 1)
    msg = Path(header=header(stamp, MAP_FRAME))
    for s in np.linspace(0.0, trajectory.length, n):
        pose = PoseStamped(header=msg.header)
        p = trajectory.point(float(s))
        pose.pose.position.x, pose.pose.position.y = float(p[0]), float(p[1])
        pose.pose.orientation = yaw_quaternion(trajectory.tangent(float(s)))
        msg.poses.append(pose)
    return msg


def _color(r: float, g: float, b: float, a: float = 1.0) -> ColorRGBA:
    return ColorRGBA(r=r, g=g, b=b, a=a)


def _polygons(geom: BaseGeometry) -> list[Polygon]:
    if isinstance(geom, Polygon):
        return [] if geom.is_empty else [geom]
    if isinstance(geom, MultiPolygon):
        return list(geom.geoms)
    return [g for g in getattr(geom, 'geoms', []) if isinstance(g, Polygon)]


def _outline(
    ns: str,
    ident: int,
    ring: Iterable[Sequence[float]],
    color: ColorRGBA,
    stamp: float,
    z: float = 0.0,
) -> Marker:
    m = Marker(
        header=header(stamp, MAP_FRAME), ns=ns, id=ident, type=Marker.LINE_STRIP, action=Marker.ADD
    )
    m.scale.x = 0.02
    m.color = color
    m.pose.orientation.w = 1.0
    m.points = [Point(x=float(x), y=float(y), z=z) for x, y in ring]
    return m


def region_markers(ns: str, geom: BaseGeometry, color: ColorRGBA, stamp: float) -> list[Marker]:
    """One LINE_STRIP per exterior and hole of every polygon of ``geom``."""
    out: list[Marker] = []
    for poly in _polygons(geom):
        for ring in (poly.exterior, *poly.interiors):
            out.append(_outline(ns, len(out), ring.coords, color, stamp))
    return out


def ellipse_points(
    mean: FloatArray, cov_xy: FloatArray, k: float = 3.0, n: int = 48
) -> FloatArray:
    """Points on the k-sigma ellipse of a 2x2 covariance around ``mean`` (closed polyline)."""
    major, minor, angle = ellipse_axes(cov_xy, k)
    t = np.linspace(0.0, 2.0 * np.pi, n + 1)
    c, s = np.cos(angle), np.sin(angle)
    ex, ey = major * np.cos(t), minor * np.sin(t)
    return np.column_stack([mean[0] + c * ex - s * ey, mean[1] + s * ex + c * ey])


def map_markers(planning_map, stamp: float) -> MarkerArray:
    """Obstacle regions (red), enlarged regions (orange) and narrow space (purple)."""
    markers = (
        region_markers(
            'obstacle_regions', planning_map.obstacle_regions, _color(0.8, 0.1, 0.1), stamp
        )
        + region_markers(
            'enlarged_regions', planning_map.enlarged_regions, _color(1.0, 0.6, 0.0, 0.8), stamp
        )
        + region_markers(
            'narrow_space', planning_map.narrow_space, _color(0.6, 0.2, 0.8, 0.8), stamp
        )
    )
    return MarkerArray(markers=markers)


def _add_ellipse(
    layer: list[Marker],
    ns: str,
    mean: FloatArray,
    cov_xy: FloatArray,
    color: ColorRGBA,
    stamp: float,
) -> None:
    """Append the 3-sigma outline of ``(mean, cov_xy)`` to ``layer``, its id the next index."""
    layer.append(_outline(ns, len(layer), ellipse_points(mean, cov_xy), color, stamp, z=0.01))


class ViewpointLayers:
    """The viewpoint layers of ``markers`` over a run, re-sent whole after every plan.

    Each 3-sigma outline is built once, when its viewpoint is planned, and keeps the stamp of
    the pose it was planned from; :meth:`message` rebuilds only the sphere list of the
    viewpoints. (Rebuilding every outline after every plan cost the planner node 15 ms of CPU a
    cycle by the end of a 28-viewpoint lab_13m run, growing with the run.)"""

    def __init__(self) -> None:
        self._viewpoints: list[Point] = []
        self._predicted: list[Marker] = []
        self._estimated: list[Marker] = []

    def add_estimate(self, stamp: float, mean: FloatArray, cov_xy: FloatArray) -> None:
        """The estimate a plan was made from (inner, green)."""
        _add_ellipse(
            self._estimated, 'estimated_3sigma', mean, cov_xy, _color(0.1, 0.7, 0.2), stamp
        )

    def add_viewpoint(self, stamp: float, viewpoint: FloatArray, cov_xy: FloatArray) -> None:
        """A planned viewpoint (sphere) and its predicted 3-sigma ellipse about it (outer,
        orange)."""
        self._viewpoints.append(Point(x=float(viewpoint[0]), y=float(viewpoint[1]), z=0.0))
        _add_ellipse(
            self._predicted, 'predicted_3sigma', viewpoint, cov_xy, _color(0.9, 0.5, 0.1), stamp
        )

    def message(self, stamp: float) -> MarkerArray:
        """Every layer so far; the sphere list stamped ``stamp``."""
        out: list[Marker] = []
        if self._viewpoints:
            m = Marker(
                header=header(stamp, MAP_FRAME),
                ns='viewpoints',
                id=0,
                type=Marker.SPHERE_LIST,
                action=Marker.ADD,
            )
            m.scale.x = m.scale.y = m.scale.z = 0.06
            m.color = _color(0.1, 0.4, 1.0)
            m.pose.orientation.w = 1.0
            m.points = list(self._viewpoints)
            out.append(m)
        return MarkerArray(markers=[*out, *self._predicted, *self._estimated])

"""Checks of perception and estimation against the simulated truth (no rclpy).

One definition each, shared by ``viewplan-evaluate`` (which knows the truth at every viewpoint)
and ``viewplan-bringup`` (which reads it from base_sim's ``ground_truth``):

* :func:`pose_nees`: the normalised estimation error squared of a pose ``(x, y, theta)``;
* :func:`wrong_association`: whether a triangulated segment associated with a landmark came from
  somewhere else than that landmark, seen from the true pose;
* :data:`WRONG_ASSOCIATION_CHI2` and :data:`WRONG_ASSOCIATION_FLOOR`: its bound.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from viewplan_ros.core import stereo
from viewplan_ros.core.angles import wrap_angle
from viewplan_ros.core.chi2 import CHI2_999_2DOF, CHI2_999_3DOF
from viewplan_ros.core.types import FloatArray

# a short vector (a pose, a point) as a sequence or an array
Vector = Sequence[float] | FloatArray

# chi-square quantile, 3 degrees of freedom, 99.9 %: the share of fused estimates above it is
# what a consistent filter would have by chance, 1 in 1000.
NEES_CHI2_999_3DOF = CHI2_999_3DOF
# A detection is wrong when its position, seen from the true pose, is farther from its landmark
# than this chi-square bound (2 dof, 99.9 %) under its own covariance (Eq. 8) plus an isotropic
# floor: the floor covers what Eq. (8) does not model, the half-pixel quantisation of the edge
# and a pole's radius (the edge of a pole is its silhouette, 2 cm from its centre).
WRONG_ASSOCIATION_CHI2 = CHI2_999_2DOF
WRONG_ASSOCIATION_FLOOR = 0.05  # m


wrap = wrap_angle  # the name run_summary and the tests know


def pose_nees(x: FloatArray, cov: FloatArray, truth: FloatArray) -> float:
    """``e^T P^-1 e`` over ``(x, y, theta)``, the heading error wrapped; ``x``/``truth`` hold at
    least 3 entries, ``cov`` at least 3x3 (its pose block is used)."""
    e = np.asarray(x, dtype=float)[:3] - np.asarray(truth, dtype=float)[:3]
    e[2] = wrap(float(e[2]))
    p = np.asarray(cov, dtype=float)[:3, :3]
    return float(e @ np.linalg.solve(p, e))


def association_distance2(
    camera: Vector, xy: FloatArray, cov: FloatArray, landmark: Vector
) -> float:
    """Squared Mahalanobis distance between a detection at ``xy`` (ROS ``stereo_camera`` frame,
    x forward, y left; covariance ``cov``) put into the map from the true camera pose
    ``camera = (x, y, yaw)`` (``yaw = theta + phi``) and the landmark ``(x, y)`` it was
    associated with, under the detection's covariance plus :data:`WRONG_ASSOCIATION_FLOOR`."""
    c, s = math.cos(camera[2]), math.sin(camera[2])
    rot = np.array([[c, -s], [s, c]])
    m = np.array(camera[:2], dtype=float) + rot @ np.asarray(xy, dtype=float)
    d = m - np.asarray(landmark, dtype=float)
    cv = rot @ np.asarray(cov, dtype=float) @ rot.T + WRONG_ASSOCIATION_FLOOR**2 * np.eye(2)
    return float(d @ np.linalg.solve(cv, d))


def wrong_association(
    x_true: FloatArray, o: FloatArray, cov: FloatArray, landmark: FloatArray
) -> bool:
    """Whether the detection at camera position ``o`` (paper axes ``[c_x, c_y]``, covariance
    ``cov``), taken from the true state ``x_true = [x, y, theta, phi]``, is *not* the landmark
    at ``landmark`` (map ``[x, y]``): :func:`association_distance2` beyond
    :data:`WRONG_ASSOCIATION_CHI2`."""
    x = np.asarray(x_true, dtype=float)
    camera = (float(x[0]), float(x[1]), float(x[2] + x[3]))
    d2 = association_distance2(
        camera, stereo.camera_to_ros(o), stereo.covariance_camera_to_ros(cov), landmark
    )
    return d2 > WRONG_ASSOCIATION_CHI2

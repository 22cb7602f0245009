"""Stereo geometry and the landmark observation model (sections 2.2, 2.3 and 3.3).

Coordinates follow the paper inside this module and nowhere else:

* camera coordinates ``O = [c_x, c_y]`` on the ground plane, ``c_y`` along the optical axis
  (forward) and ``c_x`` to the *right*; the left camera sits at ``c_x = -a``, the right at ``+a``;
* image positions ``I = [x_l, x_r]`` are horizontal pixel offsets from each principal point,
  positive to the right, so the disparity ``x_l - x_r = 2 a f / c_y`` is positive;
* ``2a`` is the baseline [m] and ``f`` the focal length [px].

ROS's ``stereo_camera`` frame (x forward, y left) is ``[c_y, -c_x]``; :func:`camera_to_ros` and
:func:`ros_to_camera` are the only conversions, used at the node boundary.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from viewplan_ros.core.types import FloatArray


@dataclass(frozen=True)
class StereoRig:
    """A rectified stereo pair: focal length ``f`` [px] and half baseline ``a`` [m]."""

    focal_length: float
    half_baseline: float


def rotation(rho: float) -> FloatArray:
    """2-D rotation matrix ``R[rho]``."""
    c, s = np.cos(rho), np.sin(rho)
    return np.array([[c, -s], [s, c]])


def _drotation(rho: float) -> FloatArray:
    """``dR[rho]/drho``."""
    c, s = np.cos(rho), np.sin(rho)
    return np.array([[-s, -c], [c, -s]])


def camera_angle(x: FloatArray) -> float:
    """``rho = (theta + phi) - pi/2``, the rotation from camera to world axes (Eq. 9)."""
    return float(x[2] + x[3] - 0.5 * np.pi)


# --- Eq. (5)-(8): triangulation and its uncertainty ------------------------------------------


def triangulate(image: FloatArray, rig: StereoRig) -> FloatArray:
    """Eq. (5): ``O = Z(I) = [a (x_l + x_r) / (x_l - x_r), 2 a f / (x_l - x_r)]`` [m].

    Raises ``ValueError`` for a non-positive disparity (a point at or behind infinity).
    """
    xl, xr = image
    disparity = xl - xr
    if not disparity > 0.0:
        raise ValueError(f'non-positive disparity {disparity!r} px')
    a, f = rig.half_baseline, rig.focal_length
    return np.array([a * (xl + xr) / disparity, 2.0 * a * f / disparity])


def triangulation_jacobian(image: FloatArray, rig: StereoRig) -> FloatArray:
    """``dZ/dI`` of Eq. (7), with ``D = x_l - x_r``::

    dc_x/dx_l = -2 a x_r / D^2,   dc_x/dx_r = 2 a x_l / D^2      [m/px]
    dc_y/dx_l = -2 a f / D^2,     dc_y/dx_r = 2 a f / D^2        [m/px]
    """
    xl, xr = image
    d2 = (xl - xr) ** 2
    a, f = rig.half_baseline, rig.focal_length
    return np.array(
        [[-2.0 * a * xr / d2, 2.0 * a * xl / d2], [-2.0 * a * f / d2, 2.0 * a * f / d2]]
    )


def triangulation_covariance(image: FloatArray, rig: StereoRig, sigma_pixel: float) -> FloatArray:
    """Eq. (8): ``Sigma_O = dZ/dI Sigma_I dZ/dI^T`` with Eq. (6)'s ``Sigma_I = sigma_px^2 I``."""
    jz = triangulation_jacobian(image, rig)
    return (sigma_pixel**2) * (jz @ jz.T)


# --- Eq. (9), (10), (12): observation geometry -----------------------------------------------


def landmark_in_camera(x: FloatArray, landmark: FloatArray) -> FloatArray:
    """Eq. (12): ``O = R^-1[(theta + phi) - pi/2] (L - X)`` [m]."""
    return rotation(camera_angle(x)).T @ (np.asarray(landmark) - x[:2])


def landmark_in_world(x: FloatArray, o: FloatArray) -> FloatArray:
    """Eq. (9): ``L = R[(theta + phi) - pi/2] O + X`` [m]."""
    return rotation(camera_angle(x)) @ np.asarray(o) + x[:2]


def constraint(x: FloatArray, o: FloatArray, landmark: FloatArray) -> FloatArray:
    """Eq. (10): ``G(X, O, L) = R[rho] O + X - L``, zero for a perfect observation [m]."""
    return landmark_in_world(x, o) - np.asarray(landmark)


def constraint_jacobians(x: FloatArray, o: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``(dG/dX, dG/dO)`` of Eq. (A.1)::

    dG/dx = [1, 0]^T,  dG/dy = [0, 1]^T,  dG/dtheta = dG/dphi = R'[rho] O   [m/rad]
    dG/dO = R[rho]
    """
    rho = camera_angle(x)
    dr_o = _drotation(rho) @ np.asarray(o)
    gx = np.zeros((2, 4))
    gx[0, 0] = gx[1, 1] = 1.0
    gx[:, 2] = dr_o
    gx[:, 3] = dr_o
    return gx, rotation(rho)


# --- Eq. (11), (13), (14): projection and the predicted image uncertainty --------------------


def project_camera(o: FloatArray, rig: StereoRig) -> FloatArray:
    """Eq. (11): ``I = [f (c_x + a) / c_y, f (c_x - a) / c_y]`` [px]."""
    cx, cy = o
    a, f = rig.half_baseline, rig.focal_length
    return np.array([f * (cx + a) / cy, f * (cx - a) / cy])


def project(x: FloatArray, landmark: FloatArray, rig: StereoRig) -> FloatArray:
    """Eq. (13): ``I = J(X, L)``, the image columns of a landmark seen from state X [px]."""
    return project_camera(landmark_in_camera(x, landmark), rig)


def projection_jacobian(x: FloatArray, landmark: FloatArray, rig: StereoRig) -> FloatArray:
    """``dJ/dX`` (2x4) by the chain rule ``dI/dO dO/dX``::

    dI/dO  = f / c_y^2 [[c_y, -(c_x + a)], [c_y, -(c_x - a)]]    [px/m]
    dO/dp  = -R^T[rho],   dO/dtheta = dO/dphi = R'^T[rho] (L - p)
    """
    rho = camera_angle(x)
    rel = np.asarray(landmark) - x[:2]
    cx, cy = rotation(rho).T @ rel
    a, f = rig.half_baseline, rig.focal_length
    di_do: FloatArray = (f / cy**2) * np.array([[cy, -(cx + a)], [cy, -(cx - a)]])
    do_dx = np.zeros((2, 4))
    do_dx[:, :2] = -rotation(rho).T
    dang = _drotation(rho).T @ rel
    do_dx[:, 2] = dang
    do_dx[:, 3] = dang
    return di_do @ do_dx


def projection_covariance(
    x: FloatArray, cov: FloatArray, landmark: FloatArray, rig: StereoRig
) -> FloatArray:
    """Eq. (14): ``Sigma_I = dJ/dX Sigma_X dJ/dX^T`` [px^2] (the map itself is exact)."""
    jx = projection_jacobian(x, landmark, rig)
    return jx @ cov @ jx.T


# --- the one conversion to ROS axes -----------------------------------------------------------


def camera_to_ros(o: FloatArray) -> FloatArray:
    """Paper camera ``[c_x, c_y]`` to ROS ``stereo_camera`` ``[x forward, y left]``."""
    return np.array([o[1], -o[0]])


def ros_to_camera(p: FloatArray) -> FloatArray:
    """ROS ``stereo_camera`` ``[x forward, y left]`` to paper camera ``[c_x, c_y]``."""
    return np.array([-p[1], p[0]])


def covariance_camera_to_ros(cov: FloatArray) -> FloatArray:
    """Transform a 2x2 covariance with :func:`camera_to_ros` (``T cov T^T``)."""
    t = np.array([[0.0, 1.0], [-1.0, 0.0]], dtype=np.float64)
    return t @ cov @ t.T


def covariance_ros_to_camera(cov: FloatArray) -> FloatArray:
    """Transform a 2x2 covariance with :func:`ros_to_camera` (``T cov T^T``)."""
    t = np.array([[0.0, -1.0], [1.0, 0.0]], dtype=np.float64)
    return t @ cov @ t.T

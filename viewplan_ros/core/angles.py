"""Angles wrapped to ``[-pi, pi)``, once: headings, bearings and their differences [rad]."""

from __future__ import annotations

import math

import numpy as np

from viewplan_ros.core.types import FloatArray

TWO_PI = 2.0 * math.pi


def wrap_angle(angle: float) -> float:
    """``angle`` wrapped to ``[-pi, pi)`` [rad]."""
    return (angle + math.pi) % TWO_PI - math.pi


def wrap_angles(angles: FloatArray) -> FloatArray:
    """Each of ``angles`` wrapped to ``[-pi, pi)`` [rad] (the same arithmetic, elementwise)."""
    wrapped: FloatArray = (np.asarray(angles, dtype=float) + np.pi) % TWO_PI - np.pi
    return wrapped

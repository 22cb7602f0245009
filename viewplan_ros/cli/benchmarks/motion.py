"""Benchmark: the motion model and covariance propagation (Eq. 1-4)."""

from __future__ import annotations

import numpy as np

from viewplan_ros.cli.benchmarks import Row, time_calls
from viewplan_ros.core import motion


def run(quick: bool = False) -> list[Row]:
    """Median time of one Eq. (1)+(3) prediction."""
    noise = motion.MotionNoise(0.1, np.radians(3.0), 0.0, 1.0)
    x = np.array([0.0, 0.0, 0.1, 0.0])
    cov = np.diag([1e-3, 1e-3, 1e-4, 0.0])
    u = np.array([0.8, 0.1, 0.05])
    t = time_calls(lambda: motion.predict(x, cov, u, 0.5, noise), 200 if quick else 5000)
    return [Row('motion', 'predict (Eq. 1 + 3), median', float(np.median(t)) * 1e6, 'us')]

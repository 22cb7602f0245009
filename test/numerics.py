"""Numerical helpers for the tests: central differences and Monte Carlo covariance checks."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def central_jacobian(
    f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, eps: float = 1e-6
) -> np.ndarray:
    """Jacobian of f at x by central differences, one column per component of x."""
    x = np.asarray(x, dtype=float)
    cols = []
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = eps
        cols.append((np.asarray(f(x + d)) - np.asarray(f(x - d))) / (2 * eps))
    return np.stack(cols, axis=-1)


def assert_cov_close(analytic: np.ndarray, samples: np.ndarray, rel: float) -> None:
    """The sample covariance of ``samples`` (n x k) agrees with ``analytic`` to ``rel``.

    Compared in the metric of the analytic covariance: the whitened sample covariance must be
    the identity within ``rel`` (spectral norm), which is scale- and correlation-aware.
    """
    sample = np.cov(samples, rowvar=False)
    w, v = np.linalg.eigh(analytic)
    keep = w > w.max() * 1e-12
    white = v[:, keep] / np.sqrt(w[keep])
    m = white.T @ sample @ white
    err = np.linalg.norm(m - np.eye(m.shape[0]), 2)
    assert err < rel, f'whitened sample covariance differs from identity by {err:.3f}:\n{m}'

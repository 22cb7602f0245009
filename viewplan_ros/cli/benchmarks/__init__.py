"""Benchmark sections for ``viewplan-bench``.

Each module here defines ``run(quick: bool) -> list[Row]``; :mod:`viewplan_ros.cli.bench` discovers
the modules, runs them in name order and prints one table. ``quick`` asks for fewer repetitions
(used by the test that checks that every section runs), never for different figures' meaning.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class Row:
    """One measured figure, its unit, and the target it is held to (empty if none)."""

    section: str
    metric: str
    value: float
    unit: str
    target: str = ''
    met: bool | None = None

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def time_calls(fn: Callable[[], object], repeats: int, warmup: int = 3) -> np.ndarray:
    """Wall time of ``repeats`` calls of ``fn`` [s], after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    out = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return out

"""The shipped maps as test parameters.

A sweep over every shipped map (rendered detector statistics, a closed-loop Monte Carlo per map)
runs its fast map, corridor_8m, in the fast tier and the other maps with the ``integration``
marker: ``pytest -m "not integration"`` stays under a minute, and the README's test command
still runs every map.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

FAST_MAP = 'corridor_8m'


def every_map(maps: list[Path] | list[str]) -> list[Any]:
    """``pytest.param`` per map (a scenario path or name), the ones but :data:`FAST_MAP` marked
    ``integration``; the test id is the map's name."""
    out = []
    for m in maps:
        name = m.stem if isinstance(m, Path) else m
        marks = () if name == FAST_MAP else (pytest.mark.integration,)
        out.append(pytest.param(m, id=name, marks=marks))
    return out

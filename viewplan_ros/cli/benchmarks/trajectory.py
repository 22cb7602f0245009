"""Benchmark: off-line target trajectory planning (section 3.1) on every shipped scenario.

Times the whole off-line step a node performs at start-up: building the regions
(:class:`~viewplan_ros.core.regions.PlanningMap`) and planning the trajectory. Also times the two
queries the on-line planner makes every cycle (``project`` and ``point``) on ``lab_13m``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from viewplan_ros.cli.benchmarks import Row, time_calls
from viewplan_ros.core.regions import PlanningMap
from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.planning.trajectory import plan_target_trajectory

SCENARIO_DIR = Path(__file__).resolve().parents[3] / 'config' / 'scenarios'
# Target of the tracker issue: lab_13m plans in under 200 ms on the 2-core CI machine.
LAB_TARGET_MS = 200.0


def _scenario_files() -> list[Path]:
    return sorted(SCENARIO_DIR.glob('*.yaml'))


def run(quick: bool = False) -> list[Row]:
    """Median planning time per shipped scenario, and the query times."""
    rows: list[Row] = []
    repeats = 3 if quick else 15
    for path in _scenario_files():
        sc = load_scenario(path)

        def plan(sc=sc) -> object:
            return plan_target_trajectory(sc, PlanningMap.from_scenario(sc))

        t = time_calls(plan, repeats, warmup=1)
        ms = float(np.median(t)) * 1e3
        if sc.name == 'lab_13m':
            rows.append(
                Row(
                    'trajectory',
                    f'plan {sc.name}, median',
                    ms,
                    'ms',
                    f'< {LAB_TARGET_MS:g}',
                    ms < LAB_TARGET_MS,
                )
            )
        else:
            rows.append(Row('trajectory', f'plan {sc.name}, median', ms, 'ms'))
    lab = SCENARIO_DIR / 'lab_13m.yaml'
    if lab.exists():
        sc = load_scenario(lab)
        traj = plan_target_trajectory(sc)
        rng = np.random.default_rng(0)
        pts = rng.uniform([0.0, -2.0], [12.0, 5.0], size=(64, 2))
        k = iter(range(10**9))
        n = 200 if quick else 5000
        t = time_calls(lambda: traj.project(pts[next(k) % 64]), n)
        rows.append(
            Row('trajectory', 'project (lab_13m), median', float(np.median(t)) * 1e6, 'us')
        )
        t = time_calls(lambda: traj.point(0.37 * (next(k) % 30)), n)
        rows.append(Row('trajectory', 'point (lab_13m), median', float(np.median(t)) * 1e6, 'us'))
    return rows

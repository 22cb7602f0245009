"""End to end over DDS on lab_13m: the paper's own experiment (Fig. 10-12), narrow space included.

corridor_8m (test_bringup_e2e) is open space; lab_13m has the 3.47 m narrow passage where the
estimate must be good enough for a safe step. The run must reach the goal without collision, and
take as many viewpoints as ``viewplan-evaluate`` on the same map within that Monte Carlo's spread.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from viewplan_ros.cli.bringup import NODES, missing_modules

pytestmark = pytest.mark.skipif(bool(missing_modules(NODES)), reason='node modules missing')

WALL_TIMEOUT = 240  # bringup's own --timeout [s]; the test's bound is above it


def test_lab_reaches_goal_with_evaluate_viewpoints(
    tmp_path: Path, repo: Path, ros_env: dict[str, str]
) -> None:
    scenario = repo / 'config' / 'scenarios' / 'lab_13m.yaml'
    summary = tmp_path / 's.json'
    cmd = [sys.executable, '-m', 'viewplan_ros.cli.bringup', '--scenario', str(scenario)]
    cmd += ['--summary', str(summary), '--seed', '0', '--timeout', str(WALL_TIMEOUT)]
    cmd += ['--log-dir', str(tmp_path / 'logs')]
    proc = subprocess.run(
        cmd, env=ros_env, cwd=tmp_path, capture_output=True, text=True, timeout=WALL_TIMEOUT + 60
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads(summary.read_text())
    assert s['reached_goal'] == 1 and s['collisions'] == 0
    run = s['per_run'][0]
    assert run['min_clearance_m'] > 0.0
    assert run['path_length_m'] > 11.0  # 12.69 m of trajectory, to within the goal tolerance
    diag = s['node_diagnostics']
    assert diag['localizer']['fused'] + diag['localizer']['fused_late'] >= 3
    assert diag['base_sim']['stale'] == diag['base_sim']['refused'] == 0

    from viewplan_ros.core.scenario import load_scenario
    from viewplan_ros.evaluation.monte_carlo import Simulator, evaluate

    _summary, results = evaluate(Simulator(load_scenario(scenario)), 'online', 30, seed=0)
    counts = [r.viewpoints for r in results if r.reached_goal]
    assert len(counts) >= 27
    n = run['viewpoints']
    assert min(counts) - 2 <= n <= max(counts) + 2, (n, sorted(counts))

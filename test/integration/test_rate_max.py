"""``--rate max`` against the timed mode: a **DDS integration test** of the product.

``viewplan-sweep`` runs corridor_8m and lab_13m with seeds 0-2 twice, every node as its own
process over DDS: once timed (``--rate 20``) and once ``--rate max`` (base_sim's
``skip_ahead``). Both must reach the goal on every run, without collision or false goal; and
every run's viewpoint count, in either mode, must lie within the spread of 30 rendered Monte
Carlo runs of the same library code on that map (``viewplan-evaluate``), widened by one
viewpoint. (The spread of three timed runs is too narrow a yardstick: a DDS run is not repeatable
to the viewpoint, a hundredth of a degree of steering apart at cycle 1 grows into another path;
measured under load, lab_13m seed 2 took 28 viewpoints timed and 31 with ``--rate max``, where
the timed runs of seeds 0-2 spanned 27-28.) A few minutes on a loaded 2-core machine.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from viewplan_ros.cli.bringup import NODES, missing_modules

MAPS = ('corridor_8m', 'lab_13m')
SEEDS = '0-2'

_MISSING = missing_modules(NODES)


def _sweep(repo: Path, out: Path, rate: str, domains: str, env: dict[str, str]) -> dict:
    cmd = [sys.executable, '-m', 'viewplan_ros.cli.sweep']
    cmd += [str(repo / 'config' / 'scenarios' / f'{m}.yaml') for m in MAPS]
    cmd += ['--seeds', SEEDS, '--rate', rate, '--domains', domains, '--timeout', '200']
    cmd += ['--out-dir', str(out), '--json', str(out / 'sweep.json')]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=6 * 200 + 300)
    logs = '\n'.join(p.read_text()[-1500:] for p in sorted(out.glob('*.log')))
    assert proc.returncode == 0, proc.stdout + proc.stderr + logs
    return json.loads((out / 'sweep.json').read_text())


@pytest.mark.skipif(bool(_MISSING), reason='node modules missing')
def test_both_modes_stay_within_the_monte_carlo_spread(
    tmp_path: Path, repo: Path, ros_env: dict[str, str]
) -> None:
    """Every run reaches the goal in both modes; --rate max really skips ahead (base_sim's
    ``skips``), the timed mode never does; every run's viewpoints lie within the rendered Monte
    Carlo's range on its map, widened by one."""
    domain = int(ros_env['ROS_DOMAIN_ID'])
    _lo, hi = (int(v) for v in os.environ.get('VIEWPLAN_TEST_DOMAINS', '100-199').split('-'))
    domains = f'{domain}-{domain + 1}' if domain < hi else f'{domain - 1}-{domain}'
    results = {}
    for rate in ('20', 'max'):
        out = tmp_path / rate
        results[rate] = _sweep(repo, out, rate, domains, ros_env)
        for m in results[rate]['maps']:
            assert m['reached_goal'] == m['runs'] == 3, m
            assert m['collisions'] == 0 and m['false_goals'] == 0, m
            for r in m['per_run']:
                own = json.loads((out / f'{m["scenario"]}_seed{r["seed"]}.json').read_text())
                base = own['node_diagnostics']['base_sim']
                assert (base['skips'] > 0) == (rate == 'max'), (rate, base)
                assert own['outcome'] == 'goal'
    from viewplan_ros.core.scenario import load_scenario
    from viewplan_ros.evaluation.monte_carlo import Simulator, evaluate

    for timed, fast in zip(results['20']['maps'], results['max']['maps'], strict=True):
        assert timed['scenario'] == fast['scenario']
        scenario = load_scenario(repo / 'config' / 'scenarios' / f'{timed["scenario"]}.yaml')
        _summary, mc = evaluate(Simulator(scenario), 'online', 30, seed=0)
        counts = [r.viewpoints for r in mc if r.reached_goal]
        assert len(counts) >= 28
        low, high = min(counts) - 1, max(counts) + 1
        for r in [*timed['per_run'], *fast['per_run']]:
            assert low <= r['viewpoints'] <= high, (fast['scenario'], r, sorted(counts))

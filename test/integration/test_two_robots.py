"""Two robots at once: two bringups side by side, each on its own DDS domain and namespace.

``/clock`` is global (base_sim publishes the absolute name, and every node's time source reads
it), so two simulators on one domain would both drive every node's clock: robots sharing a
domain cannot keep separate simulated times, whatever their namespaces. Isolation is by domain
id; the namespaces only make the topic names tell the robots apart.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from conftest import _domains, _hi, _lo

from ros_harness import probe_node

WALL_TIMEOUT = 85  # each bringup's own --timeout; the test's bound is above it


def _bringup(env: dict[str, str], ns: str, seed: int, tmp: Path) -> subprocess.Popen[str]:
    scenario = Path(__file__).resolve().parents[2] / 'config' / 'scenarios' / 'corridor_8m.yaml'
    cmd = [sys.executable, '-m', 'viewplan_ros.cli.bringup', '--scenario', str(scenario)]
    cmd += ['--namespace', ns, '--seed', str(seed), '--summary', str(tmp / f'{ns}.json')]
    cmd += ['--timeout', str(WALL_TIMEOUT), '--log-dir', str(tmp / ns)]
    return subprocess.Popen(
        cmd, env=env, cwd=tmp, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )


def test_two_robots_on_two_domains_both_reach_the_goal_and_do_not_hear_each_other(
    tmp_path: Path, ros_env: dict[str, str]
) -> None:
    """robot1 and robot2 (corridor_8m, different seeds) at the same time: both reach the goal;
    each base executed exactly its own planner's commands (viewpoints = commands + 1), and a
    probe on robot1's domain sees robot1's topics and none of robot2's."""
    env1 = ros_env
    env2 = dict(ros_env)
    env2['ROS_DOMAIN_ID'] = str(_lo + next(_domains) % (_hi - _lo + 1))
    assert env1['ROS_DOMAIN_ID'] != env2['ROS_DOMAIN_ID']
    procs = {
        'robot1': _bringup(env1, 'robot1', 0, tmp_path),
        'robot2': _bringup(env2, 'robot2', 1, tmp_path),
    }
    seen: set[str] = set()
    try:
        with probe_node(env1) as (node, spin_until):
            # while both drive: everything robot1's domain shows, for a few seconds
            def look() -> bool:
                seen.update(name for name, _types in node.get_topic_names_and_types())
                return any(p.poll() is not None for p in procs.values())

            spin_until(look, 15.0)
        errs = {}
        for name, p in procs.items():
            _out, errs[name] = p.communicate(timeout=WALL_TIMEOUT + 60)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    for name, p in procs.items():
        assert p.returncode == 0, (name, errs[name][-3000:])
    assert '/robot1/command' in seen and '/robot1/pose' in seen, sorted(seen)
    assert not [t for t in seen if 'robot2' in t], sorted(seen)
    for name in procs:
        s = json.loads((tmp_path / f'{name}.json').read_text())
        assert s['reached_goal'] == 1 and s['collisions'] == 0
        diag = s['node_diagnostics']
        planner = diag['planner']
        sent = planner['steps'] + planner['stops'] + planner['observe_stops']
        assert diag['base_sim']['commands'] == sent, (name, diag['base_sim'], planner)
        assert s['viewpoints'] == sent + 1, (name, s['viewpoints'], sent)

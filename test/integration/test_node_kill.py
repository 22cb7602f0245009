"""A node killed mid-run (SIGKILL at a viewpoint of corridor_8m), over DDS.

Without ``--respawn`` the run ends ``child_died`` naming the node, its exit code and where the
robot stopped (the true pose), exit 1, and the base never drives on a stale plan: it stops at a
viewpoint (no command comes) or, with the detector dead, takes only steps planned on
motion-only uncertainty. With ``--respawn`` the node comes back and the mission completes; a
restarted localizer resumes from its last estimate and a restarted planner issues no second
command for a viewpoint.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

WALL_TIMEOUT = 80  # bringup's own --timeout; each test's bound is above it
KILL_AT = 4  # viewpoint at which the node is killed


def _patient_params(repo: Path, tmp_path: Path) -> Path:
    """The repository's parameter file with a planner that keeps stopping to observe for 100
    cycles (5 by default: 15 s simulated, 0.75 s wall at 20x, less than a node's restart)."""
    params = yaml.safe_load((repo / 'config' / 'viewplan.yaml').read_text())
    params['/**/planner']['ros__parameters']['max_consecutive_stops'] = 100
    out = tmp_path / 'params.yaml'
    out.write_text(yaml.safe_dump(params))
    return out


def _run_and_kill(
    tmp_path: Path,
    repo: Path,
    env: dict[str, str],
    node: str,
    respawn: bool,
    params: Path | None = None,
) -> tuple[int, str, dict]:
    """corridor_8m; SIGKILL ``node`` when the progress line reaches viewpoint KILL_AT."""
    scenario = repo / 'config' / 'scenarios' / 'corridor_8m.yaml'
    summary = tmp_path / 's.json'
    cmd = [sys.executable, '-m', 'viewplan_ros.cli.bringup', '--scenario', str(scenario)]
    cmd += ['--params', str(params)] if params else []
    cmd += ['--seed', '0', '--summary', str(summary), '--timeout', str(WALL_TIMEOUT)]
    cmd += ['--log-dir', str(tmp_path / 'logs'), *(['--respawn', '1'] if respawn else [])]
    proc = subprocess.Popen(
        cmd, env=env, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    assert proc.stderr is not None
    seen: list[str] = []
    pid = None
    deadline = time.monotonic() + WALL_TIMEOUT
    try:
        while time.monotonic() < deadline:
            line = proc.stderr.readline()
            if not line:
                if proc.poll() is not None:
                    break
                continue
            seen.append(line)
            started = re.search(rf'started {node} \(pid (\d+)\)', line)
            if started:
                pid = int(started.group(1))
            vp = re.match(r'viewpoints +(\d+) ', line)
            if vp and int(vp.group(1)) >= KILL_AT and pid is not None:
                os.kill(pid, signal.SIGKILL)
                break
        else:
            raise AssertionError('never reached the viewpoint:\n' + ''.join(seen))
        out, err = proc.communicate(timeout=WALL_TIMEOUT + 30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = ''.join(seen) + err
    for name in ('planner', 'localizer', 'segment_detector'):  # for a failure's message
        log = tmp_path / 'logs' / f'{name}.log'
        if log.exists():
            err += f'--- {name}.log (end)\n' + log.read_text(errors='replace')[-1500:]
    assert pid is not None, err
    return proc.returncode, err, json.loads(summary.read_text()) if summary.exists() else {}


@pytest.mark.parametrize('node', ['segment_detector', 'localizer', 'planner'])
def test_killed_node_ends_child_died_with_where_the_robot_stopped(
    tmp_path: Path, repo: Path, ros_env: dict[str, str], node: str
) -> None:
    code, err, s = _run_and_kill(tmp_path, repo, ros_env, node, respawn=False)
    print(re.findall('ended: .*', err), json.dumps(s.get('child_died')))
    assert code == 1, err[-6000:]
    assert re.search(rf'ended: child_died: {node} exited with code -9;', err), err[-6000:]
    assert 'robot at x=' in err and '(true pose, base_sim' in err
    died = s['child_died']
    assert died['node'] == node and died['exit_code'] == -signal.SIGKILL
    assert s['collisions'] == 0
    diag = s['node_diagnostics']
    if node == 'segment_detector':
        # vision gone: the localizer predicts on motion only, the planner plans on that until
        # the goal or no safe step; every viewpoint after the kill went without detections
        assert died['then'] in ('goal', 'no_safe_step', 'stopped'), died
    else:
        # no estimate or no plan: the base stops at the next viewpoint and waits there
        assert died['then'] == 'stopped' and died['base_mode'] == 'waiting', died
        assert died['viewpoints'] <= KILL_AT + 2, died
    # the base never executed two commands for one viewpoint, nor one older than the last
    assert diag['base_sim']['stale'] == 0 and diag['base_sim']['refused'] == 0


@pytest.mark.parametrize('node', ['segment_detector', 'localizer', 'planner'])
def test_respawned_node_lets_the_mission_complete(
    tmp_path: Path, repo: Path, ros_env: dict[str, str], node: str
) -> None:
    # while a node restarts, the estimate lacks observations (the detector's, or those the
    # localizer missed): the planner may find no safe step and stop to observe until vision is
    # back, and must not give up before that (measured: with the default 5 stops the detector's
    # and once the localizer's restart ended in no_safe_step)
    params = _patient_params(repo, tmp_path)
    code, err, s = _run_and_kill(tmp_path, repo, ros_env, node, respawn=True, params=params)
    print(re.findall('ended: .*', err), json.dumps(s.get('node_diagnostics', {}).get(node)))
    assert f'{node} exited with code -9; restarting (1/1)' in err, err[-6000:]
    assert code == 0, err[-6000:]
    assert s['reached_goal'] == 1 and s['collisions'] == 0
    diag = s['node_diagnostics']
    assert diag['base_sim']['refused'] == 0
    if node == 'planner':
        # the restarted planner sends its last command again: the base ignores it (stale) if
        # it had it, or executes it if the kill came between the hand-over write and the
        # publish (the base then waited for ever before)
        assert diag[node]['resent_commands'] == 1
        assert diag['base_sim']['stale'] <= 1
    else:
        assert diag['base_sim']['stale'] == 0
    if node in ('localizer', 'planner'):
        assert diag[node]['resumed'] == 1  # from the hand-over file, not the start pose
    if node == 'localizer':
        assert diag[node]['viewpoint'] >= KILL_AT  # it did not count from viewpoint 0 again
        # every capture after the restart matched its viewpoint (a latched trigger of the next
        # one taken for the resumed one's put each prediction a cycle late: the robot stood)
        assert diag[node]['unmatched_captures'] == 0

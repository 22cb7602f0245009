"""End to end over DDS: viewplan-bringup runs every node on corridor_8m, records, summarises."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
import yaml
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from viewplan_ros.cli.bringup import NODES, missing_modules

_MISSING = missing_modules(NODES)
pytestmark = pytest.mark.skipif(
    bool(_MISSING),
    reason='node modules not written yet: ' + ', '.join(m.module for m in _MISSING),
)

WALL_TIMEOUT = 120  # bringup's own --timeout; the test's bound is above it


def test_corridor_reaches_goal_and_bag_matches_summary(
    tmp_path: Path, repo: Path, ros_env: dict[str, str]
) -> None:
    """corridor_8m: goal without collision (exit 0); the bag holds one image pair per viewpoint
    and one command per viewpoint left, with the documented joint names and units."""
    scenario = repo / 'config' / 'scenarios' / 'corridor_8m.yaml'
    bag, summary, plot = tmp_path / 'bag', tmp_path / 's.json', tmp_path / 'run.png'
    cmd = [sys.executable, '-m', 'viewplan_ros.cli.bringup', '--scenario', str(scenario)]
    cmd += ['--record', str(bag), '--summary', str(summary), '--plot', str(plot), '--seed', '0']
    cmd += ['--timeout', str(WALL_TIMEOUT), '--log-dir', str(tmp_path / 'logs')]
    proc = subprocess.run(
        cmd, env=ros_env, cwd=tmp_path, capture_output=True, text=True, timeout=WALL_TIMEOUT + 60
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads(summary.read_text())
    assert s == json.loads(proc.stdout)
    assert s['reached_goal'] == 1 and s['collisions'] == 0
    run = s['per_run'][0]
    assert run['min_clearance_m'] > 0.0
    assert run['path_length_m'] > 7.5  # 8 m of corridor, start to within the goal tolerance
    assert run['time_to_goal_s'] > 0.0
    assert plot.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'

    typestore = get_typestore(Stores.ROS2_JAZZY)
    counts: Counter[str] = Counter()
    with Reader(bag) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for conn, _t, raw in reader.messages():
            counts[conn.topic] += 1
            if conn.topic == '/command':
                m = typestore.deserialize_cdr(raw, conn.msgtype)
                assert list(m.name) == ['travel', 'steering', 'pan']
                s_m, lam, psi = m.position
                assert 0.0 <= s_m <= 1.0 + 1e-9  # s_max of corridor_8m [m]
                assert abs(lam) <= math.radians(30) + 1e-9  # steering limit [rad]
                assert m.velocity[0] == pytest.approx(s_m / 3.0)  # s/T [m/s]
                assert m.velocity[2] == pytest.approx(psi / 3.0)
    n = run['viewpoints']
    assert n >= 3
    # the DDS system takes as many viewpoints as the same library code in viewplan-evaluate,
    # within that Monte Carlo's spread (seeds differ: the two draw their noise differently)
    from viewplan_ros.core.scenario import load_scenario
    from viewplan_ros.evaluation.monte_carlo import Simulator, evaluate

    _summary, results = evaluate(Simulator(load_scenario(scenario)), 'online', 30, seed=0)
    counts_mc = [r.viewpoints for r in results if r.reached_goal]
    assert len(counts_mc) >= 28
    assert min(counts_mc) - 1 <= n <= max(counts_mc) + 1, (n, sorted(counts_mc))
    assert counts['/camera_trigger'] == n
    assert counts['/stereo/left/image_raw'] == counts['/stereo/right/image_raw'] == n
    assert counts['/stereo/left/camera_info'] == counts['/stereo/right/camera_info'] == n
    assert counts['/command'] == n - 1  # none from the goal viewpoint
    assert counts['/target_trajectory'] == 1
    for topic, msgtype in {
        '/command': 'sensor_msgs/msg/JointState',
        '/stereo/left/image_raw': 'sensor_msgs/msg/Image',
        '/detections': 'sensor_msgs/msg/PointCloud2',
        '/pose': 'geometry_msgs/msg/PoseWithCovarianceStamped',
        '/ground_truth': 'geometry_msgs/msg/PoseStamped',
        '/markers': 'visualization_msgs/msg/MarkerArray',
        '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
        '/clock': 'rosgraph_msgs/msg/Clock',
    }.items():
        assert types[topic] == msgtype
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['message_count'] == sum(counts.values())

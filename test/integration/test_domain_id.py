"""A ``ROS_DOMAIN_ID`` the RMW cannot use, given to a node started as ``ros2 run`` starts it.

On a domain above 232 Fast DDS has no ports, and creating the node's participant ends the process
with status 1 and nothing on stderr. Every node checks the value before rclpy starts and exits
with status 2 and one line that names it.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

NODES = (
    'viewplan_ros.nodes.planner_node',
    'viewplan_ros.nodes.localizer_node',
    'viewplan_ros.nodes.segment_detector_node',
    'sim_nodes.base_sim_node',
    'sim_nodes.stereo_camera_sim_node',
)


@pytest.mark.parametrize('module', NODES)
def test_node_refuses_an_unusable_domain_id(module: str) -> None:
    env = dict(os.environ, ROS_DOMAIN_ID='233', ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    proc = subprocess.run(
        [sys.executable, '-m', module], env=env, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert lines == [
        'error: ROS_DOMAIN_ID=233 is above 232, the largest domain Fast DDS has ports for '
        '(a node on it would end without an error)'
    ], proc.stderr

"""The planner node over DDS: latched trajectory and markers, one command per new pose."""

from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Path
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from viewplan_ros.ros import convert as ros_convert
from viewplan_ros.ros.node_common import LATCHED_QOS, RELIABLE_QOS

from ros_harness import REPO, describe, node_process, probe_node

SCENARIO = REPO / 'config' / 'scenarios' / 'corridor_8m.yaml'


def test_planner_publishes_trajectory_and_one_command_per_viewpoint(ros_env) -> None:
    """A separate process subscribing by name and type gets the latched trajectory, then one
    `command` [travel, steering, pan] per new pose, stamped with the pose's viewpoint time;
    a repeated pose is refused as stale, a re-stamped one is not planned from again."""
    with node_process(
        'viewplan_ros.nodes.planner_node', ros_env, '-p', f'scenario:={SCENARIO}'
    ) as proc:
        with probe_node(ros_env) as (node, spin_until):
            paths: list[Path] = []
            commands: list[JointState] = []
            markers: list[MarkerArray] = []
            node.create_subscription(Path, 'target_trajectory', paths.append, LATCHED_QOS)
            node.create_subscription(MarkerArray, 'markers', markers.append, LATCHED_QOS)
            node.create_subscription(JointState, 'command', commands.append, RELIABLE_QOS)
            pose_pub = node.create_publisher(PoseWithCovarianceStamped, 'pose', LATCHED_QOS)
            assert spin_until(lambda: paths and markers, 60.0), describe(proc)
            assert paths[0].poses[0].pose.position.x == 0.0
            assert math.isclose(paths[0].poses[-1].pose.position.x, 8.0, abs_tol=1e-6)

            cov = np.diag([1e-4, 1e-4, 1e-5, 0.0])
            now = node.get_clock().now().nanoseconds * 1e-9
            pose_pub.publish(ros_convert.pose_message(now, np.zeros(4), cov))
            assert spin_until(lambda: len(commands) == 1, 20.0), describe(proc)
            cmd = commands[0]
            assert list(cmd.name) == ['travel', 'steering', 'pan']
            s, lam, psi = cmd.position
            assert 0.0 < s <= 1.0 and abs(lam) <= math.radians(30) and abs(psi) <= math.pi / 2
            assert cmd.velocity[0] == np.float64(s / 3.0)
            assert ros_convert.from_time(cmd.header.stamp) == np.float64(
                ros_convert.from_time(ros_convert.to_time(now))
            )
            # the same viewpoint again: refused; again re-anchored to its capture 0.4 s later
            # (the localizer's re-publish), and again 4 s later with the very same state after
            # a step: not planned from (viewplan_ros.planning.pose_gate); a new viewpoint: planned
            pose_pub.publish(ros_convert.pose_message(now, np.zeros(4), cov))
            pose_pub.publish(ros_convert.pose_message(now + 0.4, np.zeros(4), cov))
            pose_pub.publish(ros_convert.pose_message(now + 4.0, np.zeros(4), cov))
            spin_until(lambda: len(commands) > 1, 1.0)
            assert len(commands) == 1, [c.header.stamp for c in commands]
            later = np.array([s, 0.0, 0.0, 0.0])
            pose_pub.publish(ros_convert.pose_message(now + 7.0, later, cov))
            assert spin_until(lambda: len(commands) == 2, 20.0)
            spin_until(lambda: False, 0.5)
            assert len(commands) == 2
            assert ros_convert.from_time(commands[1].header.stamp) > now + 6.9
        assert proc.poll() is None, proc.stdout.read()


def test_resumed_planner_sends_its_last_command_again(ros_env, tmp_path) -> None:
    """A planner resuming from a hand-over file whose last command may never have left (killed
    between writing the file and publishing) publishes that command again, with its stamp: the
    base ignores it if it had it, and does not wait for ever if it did not."""
    state = tmp_path / 'planner.json'
    u = [0.7, 0.05, -0.2]
    state.write_text(
        '{"last_stamp": 80.0, "phi": -0.3, "state": "running", "reason": "", '
        f'"consecutive_stops": 0, "commanded": true, "command": [80.0, {u}]}}',
        encoding='utf-8',
    )
    args = ('-p', f'scenario:={SCENARIO}', '-p', f'state_file:={state}')
    with node_process('viewplan_ros.nodes.planner_node', ros_env, *args) as proc:
        with probe_node(ros_env) as (node, spin_until):
            commands: list[JointState] = []
            node.create_subscription(JointState, 'command', commands.append, LATCHED_QOS)
            assert spin_until(lambda: commands, 60.0), describe(proc)
            cmd = commands[0]
            assert ros_convert.from_time(cmd.header.stamp) == 80.0
            np.testing.assert_allclose(cmd.position, u)
            spin_until(lambda: False, 0.5)
            assert len(commands) == 1
        assert proc.poll() is None, proc.stdout.read()


def test_trapped_planner_commands_a_reverse_step(ros_env) -> None:
    """Over DDS, a pose where no forward plan is safe (lab_13m, seed 0, run 312: facing a wall
    nearer than the turning circle) gets the back-up manoeuvre: a negative travel within
    s_max and the steering limit, its velocity s/T."""
    lab = REPO / 'config' / 'scenarios' / 'lab_13m.yaml'
    x = np.array([4.747530613689979, 0.281286546382384, 0.34832079958936285, -0.2610650346640222])
    cov = np.zeros((4, 4))
    cov[:3, :3] = [
        [9.716436923432626e-08, 4.122668364093832e-08, 5.050483133899468e-09],
        [4.122668364093832e-08, 8.649024511533054e-08, -2.4804494464975683e-08],
        [5.050483133899468e-09, -2.4804494464975683e-08, 7.312450368000865e-08],
    ]
    with node_process(
        'viewplan_ros.nodes.planner_node', ros_env, '-p', f'scenario:={lab}'
    ) as proc:
        with probe_node(ros_env) as (node, spin_until):
            paths: list[Path] = []
            commands: list[JointState] = []
            node.create_subscription(Path, 'target_trajectory', paths.append, LATCHED_QOS)
            node.create_subscription(JointState, 'command', commands.append, RELIABLE_QOS)
            pose_pub = node.create_publisher(PoseWithCovarianceStamped, 'pose', LATCHED_QOS)
            assert spin_until(lambda: paths, 60.0), describe(proc)
            now = node.get_clock().now().nanoseconds * 1e-9
            pose_pub.publish(ros_convert.pose_message(now, x, cov))
            assert spin_until(lambda: commands, 30.0), describe(proc)
            s, lam, _psi = commands[0].position
            assert -1.0 <= s <= -0.05 and abs(lam) <= math.radians(30) + 1e-12, (s, lam)
            assert commands[0].velocity[0] == np.float64(s / 3.0)
        assert proc.poll() is None, proc.stdout.read()


def test_a_re_stamp_no_new_viewpoint_follows_is_planned_from_after_the_timeout(ros_env) -> None:
    """Liveness (viewplan_ros.planning.pose_gate): a pose taken for a re-stamp of the viewpoint
    planned from, and followed by no new viewpoint for ``restamp_timeout``, is planned from: one
    more command, stamped with it, and no further one."""
    args = ('-p', f'scenario:={SCENARIO}', '-p', 'restamp_timeout:=1.5')
    with node_process('viewplan_ros.nodes.planner_node', ros_env, *args) as proc:
        with probe_node(ros_env) as (node, spin_until):
            commands: list[JointState] = []
            node.create_subscription(JointState, 'command', commands.append, RELIABLE_QOS)
            pose_pub = node.create_publisher(PoseWithCovarianceStamped, 'pose', LATCHED_QOS)
            assert spin_until(lambda: pose_pub.get_subscription_count() > 0, 60.0), describe(proc)
            cov = np.diag([1e-4, 1e-4, 1e-5, 0.0])
            now = node.get_clock().now().nanoseconds * 1e-9
            pose_pub.publish(ros_convert.pose_message(now, np.zeros(4), cov))
            assert spin_until(lambda: len(commands) == 1, 20.0), describe(proc)
            moved = np.array([0.3, 0.0, 0.0, 0.0])  # inside the window: taken for a re-stamp
            pose_pub.publish(ros_convert.pose_message(now + 1.0, moved, cov))
            spin_until(lambda: len(commands) > 1, 0.8)
            assert len(commands) == 1
            assert spin_until(lambda: len(commands) == 2, 10.0), describe(proc)
            assert ros_convert.from_time(commands[1].header.stamp) == np.float64(
                ros_convert.from_time(ros_convert.to_time(now + 1.0))
            )
            spin_until(lambda: False, 2.5)
            assert len(commands) == 2
        assert proc.poll() is None, proc.stdout.read()

"""``stereo_camera_sim``: renders a rectified stereo pair at every viewpoint trigger.

A thin layer over :class:`sim_nodes.render.StereoRenderer`. On each ``camera_trigger``
(geometry_msgs/PoseStamped from ``base_sim``: the true head pose, yaw = theta + phi, stamped with
the capture instant t_k) it renders the pair from that pose and publishes, all with the trigger's
stamp:

* ``stereo/left/image_raw``, ``stereo/right/image_raw`` (sensor_msgs/Image, mono8);
* ``stereo/left/camera_info``, ``stereo/right/camera_info`` (rectified, right ``P[3] = -f 2a``);
* ``diagnostics`` (pairs published, render time, bad and stale triggers ignored).

The stamps come from the trigger, not from this node's clock, so the node works with or without
``use_sim_time``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image

from sim_nodes import ros_messages as rm
from sim_nodes.render import POLE_RADIUS, WALL_HEIGHT, StereoRenderer
from viewplan_ros.core.errors import ParameterError
from viewplan_ros.core.scenario import load_scenario
from viewplan_ros.ros import contract
from viewplan_ros.ros.node_common import (
    IMAGE_QOS,
    LATCHED_READER_QOS,
    TELEMETRY_QOS,
    Param,
    declare_parameters,
    diagnostic_array,
    run_node,
    stamp_far_ahead,
)

PARAMS = (
    Param('scenario', '', 'path of the scenario YAML (map and camera); required', read_only=True),
    Param('seed', 1, 'seed of the pixel-noise generator', 0, 2**31 - 1, read_only=True),
    Param(
        'noise_sigma',
        -1.0,
        'image noise [grey levels]; negative: the scenario noise.sigma_pixel',
        -1.0,
        64.0,
        read_only=True,
    ),
    Param(
        'wall_height',
        WALL_HEIGHT,
        'height of every obstacle face [m] (must exceed the camera height)',
        0.1,
        100.0,
        read_only=True,
    ),
    Param(
        'pole_radius',
        POLE_RADIUS,
        'radius of the pole drawn for a landmark in free space [m]',
        0.001,
        0.5,
        read_only=True,
    ),
    Param(
        'frame_id',
        'stereo_camera_optical',
        'frame of both images (optical: z forward, x right, y down)',
        read_only=True,
    ),
)


@dataclass(frozen=True)
class StereoCameraParams:
    """The parameters of :data:`PARAMS`, read once."""

    scenario: str
    seed: int
    noise_sigma: float
    wall_height: float
    pole_radius: float
    frame_id: str


class StereoCameraSimNode(Node):
    """Renders and publishes one stereo pair per viewpoint trigger."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('stereo_camera_sim', **kwargs)
        self.params = declare_parameters(self, PARAMS, StereoCameraParams)
        if not self.params.scenario:
            raise ParameterError(
                'stereo_camera_sim: parameter scenario (a scenario YAML path) is required'
            )
        self.scenario = load_scenario(self.params.scenario)
        if self.params.wall_height <= self.scenario.camera.height:
            raise ParameterError(
                f'stereo_camera_sim: wall_height {self.params.wall_height:g} m must exceed the '
                f'camera height {self.scenario.camera.height:g} m'
            )
        sigma = self.params.noise_sigma
        self.renderer = StereoRenderer(
            self.scenario,
            wall_height=self.params.wall_height,
            noise_sigma=None if sigma < 0.0 else sigma,
            pole_radius=self.params.pole_radius,
            noise_seed=self.params.seed,
        )
        self.rng = np.random.default_rng(self.params.seed)
        self.pairs = 0
        self.last_render_ms = 0.0
        self.last_stamp: float | None = None
        self.bad_triggers = 0
        self.stale_triggers = 0
        self.last_problem = ''
        self.left_pub = self.create_publisher(Image, contract.LEFT_IMAGE, IMAGE_QOS)
        self.right_pub = self.create_publisher(Image, contract.RIGHT_IMAGE, IMAGE_QOS)
        self.left_info_pub = self.create_publisher(
            CameraInfo, contract.LEFT_CAMERA_INFO, IMAGE_QOS
        )
        self.right_info_pub = self.create_publisher(
            CameraInfo, contract.RIGHT_CAMERA_INFO, IMAGE_QOS
        )
        self.diag_pub = self.create_publisher(DiagnosticArray, contract.DIAGNOSTICS, TELEMETRY_QOS)
        self.create_subscription(
            PoseStamped, contract.CAMERA_TRIGGER, self._on_trigger, LATCHED_READER_QOS
        )
        cam = self.scenario.camera
        self.get_logger().info(
            f"scenario '{self.scenario.name}': {cam.image_width}x{cam.image_height} px, "
            f'f = {cam.focal_length_px:g} px, baseline {cam.baseline:g} m, '
            f'noise {self.renderer.noise_sigma:g} grey levels'
        )

    def _on_trigger(self, msg: PoseStamped) -> None:
        """Render the pair from the trigger's true head pose; publish it with its stamp.

        A trigger with a non-finite position or orientation, or an orientation that is not a
        unit quaternion, or stamped more than two cycles ahead of this node's clock (when it has
        one), is counted (``bad_triggers``) and ignored; so is one stamped at or before the last
        rendered one (``stale_triggers``: a repeated or out-of-order trigger)."""
        t = rm.from_time(msg.header.stamp)
        p, q = msg.pose.position, msg.pose.orientation
        values = [p.x, p.y, q.x, q.y, q.z, q.w]
        problem = ''
        if not all(math.isfinite(v) for v in values):
            problem = f'non-finite pose {values}'
        elif abs(math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w) - 1.0) > 1e-3:
            problem = f'orientation ({q.x}, {q.y}, {q.z}, {q.w}) is not a unit quaternion'
        elif self.last_stamp is not None and t <= self.last_stamp:
            self.stale_triggers += 1
            problem = f'stamp {t:.6f} s not after the last trigger ({self.last_stamp:.6f} s)'
        elif stamp_far_ahead(
            t, now := self.get_clock().now().nanoseconds * 1e-9, self.scenario.robot.cycle_time
        ):
            # far ahead of this node's clock: rendering it would make every real trigger stale
            problem = f'stamp {t:.6f} s is {t - now:.3f} s ahead of the clock'
        else:
            self._render(msg, t)
        if problem:
            if 'not after the last' not in problem:
                self.bad_triggers += 1
            self.last_problem = problem
            self.get_logger().warning(f'camera_trigger ignored: {problem}')
        arr = diagnostic_array(
            self,
            {
                'pairs': self.pairs,
                'last_stamp': '' if self.last_stamp is None else f'{self.last_stamp:.6f}',
                'render_ms': f'{self.last_render_ms:.3f}',
                'bad_triggers': self.bad_triggers,
                'stale_triggers': self.stale_triggers,
                'last_problem': self.last_problem,
            },
        )
        arr.header.stamp = msg.header.stamp
        self.diag_pub.publish(arr)

    def _render(self, msg: PoseStamped, t: float) -> None:
        p = msg.pose.position
        state = np.array([p.x, p.y, rm.quaternion_yaw(msg.pose.orientation), 0.0])
        t0 = time.perf_counter()
        left, right = self.renderer.render(state, self.rng)
        self.last_render_ms = 1e3 * (time.perf_counter() - t0)
        frame, cam = self.params.frame_id, self.scenario.camera
        self.left_info_pub.publish(rm.camera_info(t, frame, cam, right=False))
        self.right_info_pub.publish(rm.camera_info(t, frame, cam, right=True))
        self.left_pub.publish(rm.mono8(t, frame, left))
        self.right_pub.publish(rm.mono8(t, frame, right))
        self.pairs += 1
        self.last_stamp = t


def main(args: list[str] | None = None) -> int:
    """``ros2 run viewplan_ros stereo_camera_sim --ros-args -p scenario:=FILE``."""
    return run_node(StereoCameraSimNode, args)


if __name__ == '__main__':
    from viewplan_ros.ros.node_common import exit_process  # skips the interpreter's teardown

    exit_process(main())

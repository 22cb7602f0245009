"""viewplan_ros: on-line viewpoint and motion planning under uncertainty (Moon, Miura, Shirai).

One subpackage per layer. The library imports no rclpy: ``core`` (models, geometry, scenarios,
errors; no other layer), ``estimation``, ``perception`` and ``planning`` (built on ``core``;
planning also reads the localizer's configuration) and ``evaluation`` (the Monte Carlo without
DDS). Only ``ros`` (message conversions, node plumbing) and ``nodes`` (thin rclpy nodes) import
rclpy when imported; ``cli`` (bringup, plan, replay, sweep, bench) only inside functions.
test_package checks the rule folder by folder.
"""

__version__ = '0.1.0'

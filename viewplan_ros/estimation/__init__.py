"""Estimation: the retroactive EKF over the viewpoint history (Fig. 9) and the localizer core
that the ``localizer`` node wraps.

Imports viewplan_ros.core only; no rclpy.
"""

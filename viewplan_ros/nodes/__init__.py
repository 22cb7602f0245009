"""Thin rclpy nodes, each a ``main`` around a library core: segment_detector, localizer,
planner, fault_relay and the recorder.

May import rclpy, the message packages, viewplan_ros.ros and every library layer.
"""

"""Perception: vertical segments in the predicted search regions, their stereo matching, and
the segment detector that triangulates and associates them with the map's landmarks.

Imports viewplan_ros.core only (with numpy, OpenCV, shapely); no rclpy.
"""

"""The ROS boundary: message conversions (convert, detections, markers), the node plumbing
(node_common: QoS, parameters, diagnostics, signals) and the generated parameter reference.

May import rclpy and the message packages, and the library layers; imports no node at import.
"""

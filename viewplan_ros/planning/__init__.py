"""Planning: the off-line target trajectory (section 3.1), the on-line viewpoint planner (3.2),
the landmark choice (3.3), the planner's one-plan-per-viewpoint pose gate and its command
policy (command_policy: stale, held, resent commands, the hand-over file).

Imports viewplan_ros.core, and estimation for the localizer's stamp tolerance (pose_gate); no
rclpy.
"""

"""Simulated front-steer base with a pan stereo head, and its synthetic stereo camera.

* :mod:`sim_nodes.base_core` — the base: Eq. (1) execution with Eq. (4) noise, viewpoints,
  refusal, collision (no rclpy);
* :mod:`sim_nodes.render` — the rectified stereo pair of the known world (no rclpy);
* :mod:`sim_nodes.ros_messages` — message conversions at the node boundary;
* :mod:`sim_nodes.base_sim_node`, :mod:`sim_nodes.stereo_camera_sim_node` — the two nodes.

Imports viewplan_ros.core (the models) and viewplan_ros.ros (the topic and command contract)
only; the evaluation layer takes the renderer from here.

See docs/sim.md (the simulator), docs/interfaces.md (topics), docs/parameters.md (parameters).
"""

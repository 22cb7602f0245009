"""Command-line tools: bringup (the supervisor of ``viewplan-bringup``), plan, replay, sweep,
bench with its sections in benchmarks, and their shared ``common.run_cli``.

May import every layer; rclpy and the message packages only inside functions, so ``--help``
and validation start without ROS.
"""

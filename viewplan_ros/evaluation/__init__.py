"""Evaluation without DDS: the Monte Carlo of ``viewplan-evaluate`` and its tables, simulated
perception, seeded faults, run summaries, the truth checks and the detector's scoring.

Imports the library layers and the simulator's renderer (sim_nodes.render); no rclpy.
"""

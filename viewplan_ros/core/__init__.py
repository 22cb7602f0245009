"""The models of the paper and the types every layer shares: motion (Eq. 1-4), stereo geometry,
the EKF, obstacle regions, Dubins paths, corners, scenario files, chi-square gates and errors.

numpy, shapely, filterpy and PyYAML only; imports no other viewplan_ros layer, and no rclpy.
"""

"""Estimation core: numpy and numba only (no rclpy, no ROS message package)."""

"""Simulated sensors: the sensor and fault model, trajectories (no rclpy)."""

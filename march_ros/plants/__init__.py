"""Simulated plants without ROS: exact steps and watchdog laws (the plant nodes wrap them)."""

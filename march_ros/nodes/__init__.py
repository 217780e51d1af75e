"""ROS 2 nodes: thin adapters over the numerical core (the only place rclpy is imported)."""

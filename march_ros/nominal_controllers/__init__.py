"""Nominal (unsafe) controllers without ROS: the laws the nominal nodes publish and the simulations use."""

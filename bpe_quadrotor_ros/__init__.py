"""Bearing-based leader-follower formation tracking for PX4 quadrotors (ROS 2 Jazzy)."""

__version__ = "0.1.0"

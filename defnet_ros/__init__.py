"""Thin rclpy nodes over defnet_core and sim_bridge (parameters, QoS, message conversion)."""

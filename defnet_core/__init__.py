"""DeFNet core: everything of the method and the robot that does not need ROS."""

__version__ = "0.1.0"

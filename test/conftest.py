"""Suite-wide settings: ROS traffic stays on this machine, in a domain of this run's own."""

import os

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 200 + 1))
os.environ.setdefault("MUJOCO_GL", "egl")

"""sim_cloth: the simulated cell standing in for the Kinect, UR5 and PGE-50 drivers.

``ros2 run defnet_ros sim_cloth [--ros-args -p grid:=9 ...]``; parameters and their defaults are in
config/nodes.yaml (section ``sim_cloth``), the interfaces in :mod:`sim_bridge.ros_node`.
"""

from __future__ import annotations

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import ExternalShutdownException

from sim_bridge.ros_node import SimClothNode


def main(args=None):
    rclpy.init(args=args)
    node = SimClothNode()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        if rclpy.ok():
            raise
        # SIGINT / SIGTERM shut the context down while a callback was publishing
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()

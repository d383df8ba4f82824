"""``defnet goal``: set the graph's goal from a file or the goal library, or save the current
observation as a goal, on a running graph (e.g. after ``python -m defnet_ros.bringup``).

- ``defnet goal publish SOURCE [--timeout S]``: SOURCE is a ``.npy`` file (a 200x200 height map in
  metres, or a 512x424 Kinect depth image, uint16 mm or float m), a ``.png`` file (16-bit: a 200x200
  height map in units of 0.1 mm, or a 512x424 Kinect depth image in mm) or the name of a goal of the
  library (config/goals.yaml: its folds executed on the nominal towel in the simulator). Published on
  ``/defnet/goal_image`` (reliable, transient local); waits until iim_coordinator's
  ``/defnet/status`` names a new goal id (exit 0) or the reason it refused the goal (exit 1).
- ``defnet goal capture --out FILE [--timeout S]``: the next ``/defnet/observation`` saved as a goal
  height map (``.npy``: float32 metres; ``.png``: 16-bit, 0.1 mm).

Every wait is bounded by ``--timeout`` (wall seconds; exit 3 when it passes).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

PNG_HEIGHT_UNIT_M = 1e-4  # a 16-bit PNG height map counts 0.1 mm: 6.5 m full scale, far above any towel


def load_goal_image(source: str):
    """``source`` (see the module docstring) as the sensor_msgs/Image to publish; ValueError naming
    what is wrong."""
    from defnet_ros.conversions import numpy_to_image

    path = Path(source)
    if path.suffix == ".npy":
        array = np.load(path)
        if array.dtype == np.uint16:
            return numpy_to_image(array, "16UC1")
        if np.issubdtype(array.dtype, np.floating):
            return numpy_to_image(array.astype(np.float32), "32FC1")
        raise ValueError(f"{path}: a .npy goal is float (m) or uint16 (Kinect depth, mm), got {array.dtype}")
    if path.suffix == ".png":
        array = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if array is None or array.dtype != np.uint16 or array.ndim != 2:
            raise ValueError(f"{path}: a .png goal is a 16-bit grey image"
                             + ("" if array is None else f", got {array.dtype} of shape {array.shape}"))
        if array.shape == (424, 512):
            return numpy_to_image(array, "16UC1")
        return numpy_to_image((array * PNG_HEIGHT_UNIT_M).astype(np.float32), "32FC1")
    if path.suffix or path.exists():
        raise ValueError(f"{source}: a goal file is .npy or .png")
    from sim_bridge.goals import GoalLibrary
    from sim_bridge.oracle import make_goal_state, sim_config_for

    goal = GoalLibrary.load().get(source)  # ConfigError naming the goals there are
    return numpy_to_image(make_goal_state(goal, sim_config_for()).observation.height.astype(np.float32), "32FC1")


def save_goal(height: np.ndarray, out: Path) -> None:
    if out.suffix == ".npy":
        np.save(out, height.astype(np.float32))
    elif out.suffix == ".png":
        if not cv2.imwrite(str(out), np.clip(np.round(height / PNG_HEIGHT_UNIT_M), 0, 65535).astype(np.uint16)):
            raise ValueError(f"could not write {out}")
    else:
        raise ValueError(f"{out}: a goal file is .npy or .png")


class GoalClient:
    """A node that publishes goals and reads the coordinator's status and the observations."""

    def __init__(self, context=None):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import Image
        from std_msgs.msg import String

        from defnet_ros.graph_messages import GOAL_QOS, GOAL_TOPIC, OBSERVATION_TOPIC, STATUS_TOPIC

        self.node = rclpy.create_node("defnet_goal", context=context)
        self.statuses: list[str] = []
        self.observations: list[Image] = []
        self.goal_pub = self.node.create_publisher(Image, GOAL_TOPIC, GOAL_QOS)
        self.node.create_subscription(String, STATUS_TOPIC, lambda m: self.statuses.append(m.data), GOAL_QOS)
        self.node.create_subscription(Image, OBSERVATION_TOPIC, self.observations.append, qos_profile_sensor_data)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)

    def spin_until(self, condition, timeout_s: float):
        """``condition()`` once it is truthy; TimeoutError after ``timeout_s`` of wall time."""
        deadline = time.monotonic() + timeout_s
        while not (found := condition()):
            if time.monotonic() > deadline:
                raise TimeoutError
            self.executor.spin_once(timeout_sec=0.05)
        return found

    def publish(self, msg, timeout_s: float) -> tuple[bool, str]:
        """Publish the goal ``msg``; (taken, the coordinator's status line) once the status names a new
        goal id (taken) or a refused goal."""
        from defnet_ros.sim_graph import goal_status

        # the coordinator's latest status (transient local) names the last goal message it had
        try:
            self.spin_until(lambda: self.statuses, min(timeout_s, 2.0))
        except TimeoutError:
            pass
        before = goal_status(self.statuses[-1]) if self.statuses else None
        seen = len(self.statuses)
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.goal_pub.publish(msg)

        def answered():
            for status in self.statuses[seen:]:
                answer = goal_status(status)
                if answer is not None and (before is None or answer[0] != before[0]):
                    return answer[1], status
            return None

        return self.spin_until(answered, timeout_s)

    def capture(self, timeout_s: float) -> np.ndarray:
        from defnet_ros.conversions import image_to_numpy

        self.observations.clear()
        return image_to_numpy(self.spin_until(lambda: self.observations and self.observations[-1], timeout_s),
                              ("32FC1",))

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="defnet goal", description=__doc__.split("\n\n")[0])
    verbs = parser.add_subparsers(dest="action", required=True)
    publish = verbs.add_parser("publish", help="publish a goal (a .npy / .png file or a goal name of the library)")
    publish.add_argument("source", help="FILE.npy, FILE.png or a goal name (defnet goals)")
    publish.add_argument("--timeout", type=float, default=30.0, help="wall seconds to wait for the coordinator")
    capture = verbs.add_parser("capture", help="save the current observation as a goal height map")
    capture.add_argument("--out", required=True, help="FILE.npy (float32 m) or FILE.png (16-bit, 0.1 mm)")
    capture.add_argument("--timeout", type=float, default=30.0, help="wall seconds to wait for an observation")
    return parser.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    from defnet_core.config import ConfigError

    try:
        msg = load_goal_image(args.source) if args.action == "publish" else None
    except (ValueError, OSError, ConfigError) as exc:
        print(f"defnet goal: {exc}", file=sys.stderr)
        return 2
    import rclpy

    rclpy.init()
    client = GoalClient()
    try:
        if args.action == "publish":
            taken, status = client.publish(msg, args.timeout)
            print(f"defnet goal: {'taken' if taken else 'refused'}: {status}")
            return 0 if taken else 1
        save_goal(client.capture(args.timeout), Path(args.out))
        print(f"defnet goal: the observation saved as {args.out}")
        return 0
    except TimeoutError:
        print(f"defnet goal: no answer within {args.timeout:g} s: is the graph (iim_coordinator, kinect_ingest) "
              "running on this ROS_DOMAIN_ID?", file=sys.stderr)
        return 3
    except ValueError as exc:
        print(f"defnet goal: {exc}", file=sys.stderr)
        return 2
    finally:
        client.close()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())

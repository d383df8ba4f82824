"""kinect_ingest: Kinect V2 depth (kinect2_bridge topics) -> the observation the policy reads.

Subscribes ``/kinect2/sd/image_depth_rect`` (16UC1 mm, or 32FC1 m) and its ``camera_info``;
publishes ``/defnet/observation`` (32FC1 height map, metres above the table, over the workspace
ROI) and ``/defnet/observation_mask`` (mono8 0/255) with the depth frame's stamp. The height map is
made by defnet_core.perception.HeightMapper, the same code for the simulated and the real Kinect
(median-filtered; the cloth threshold is estimated from each frame's own noise, so nothing here
needs the sensor's sigma); the camera pose comes from config/camera.yaml (there is no tf2 on
PyPI). Stale or malformed frames are dropped with a throttled warning that says why.
``max_frame_age_s`` and ``warning_period_s`` are applied when set; the config files are read-only.
"""

from __future__ import annotations

import time

import rclpy
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from rclpy.time import Time
from sensor_msgs.msg import CameraInfo, Image

from defnet_core.perception import CameraIntrinsics, HeightMapper, KinectConfig, PerceptionInputError
from defnet_core.workspace import WorkspaceConfig
from defnet_ros.conversions import ImageFormatError, image_to_numpy, numpy_to_image
from defnet_ros.params import apply_when_set, declare, set_attribute

OBSERVATION_FRAME = "defnet_table"  # the table frame of config/workspace.yaml (ROI centre, z up)


class KinectIngest(Node):
    def __init__(self):
        super().__init__("kinect_ingest")
        self.workspace = WorkspaceConfig.load(declare(self, "workspace_file", "workspace.yaml",
                                                      "workspace YAML (table pose, ROI)", read_only=True))
        self.kinect = KinectConfig.load(declare(self, "camera_file", "camera.yaml",
                                                "camera YAML (intrinsics, mount in base_link, noise)", read_only=True))
        self.max_age_s = declare(self, "max_frame_age_s", 1.0, "depth frames older than this are dropped", 0.01, 60.0)
        self.warn_period_s = declare(self, "warning_period_s", 5.0, "at most one warning per reason per period",
                                     0.1, 3600.0)
        self.mapper = HeightMapper.from_config(self.kinect, self.workspace)
        self.frames_published = 0
        self.frames_dropped = 0
        self._last_warning: dict[str, float] = {}
        self.observation_pub = self.create_publisher(Image, "/defnet/observation", qos_profile_sensor_data)
        self.mask_pub = self.create_publisher(Image, "/defnet/observation_mask", qos_profile_sensor_data)
        self.create_subscription(CameraInfo, "/kinect2/sd/camera_info", self.on_camera_info, qos_profile_sensor_data)
        self.create_subscription(Image, "/kinect2/sd/image_depth_rect", self.on_depth, qos_profile_sensor_data)
        apply_when_set(self, {"max_frame_age_s": set_attribute(self, "max_age_s"),
                              "warning_period_s": set_attribute(self, "warn_period_s")})

    def on_camera_info(self, msg: CameraInfo) -> None:
        """Use the driver's intrinsics (the real Kinect's calibration) once they differ from ours."""
        try:
            intrinsics = CameraIntrinsics.from_camera_info(msg.k, msg.width, msg.height)
        except ValueError as exc:
            self.drop("camera_info", f"malformed camera_info: {exc}")
            return
        if intrinsics != self.mapper.intrinsics:
            self.mapper = HeightMapper(intrinsics, self.mapper.extrinsics, self.workspace, self.kinect.height_map)
            self.get_logger().info(f"using the intrinsics of camera_info: {intrinsics}")

    def on_depth(self, msg: Image) -> None:
        age = (self.get_clock().now() - Time.from_msg(msg.header.stamp)).nanoseconds * 1e-9
        if age > self.max_age_s:
            self.drop("stale", f"depth frame {age:.2f} s old (max_frame_age_s {self.max_age_s})")
            return
        try:
            depth = image_to_numpy(msg, expected_encodings=("16UC1", "32FC1"))
            observation = self.mapper(depth)
        except (ImageFormatError, PerceptionInputError) as exc:
            self.drop("malformed", f"depth frame dropped: {exc}")
            return
        header = msg.header
        header.frame_id = OBSERVATION_FRAME
        self.observation_pub.publish(numpy_to_image(observation.height, "32FC1", header))
        self.mask_pub.publish(numpy_to_image(observation.mask, "mono8", header))
        self.frames_published += 1

    def drop(self, reason: str, message: str) -> None:
        self.frames_dropped += 1
        now = time.monotonic()
        if now - self._last_warning.get(reason, -float("inf")) >= self.warn_period_s:
            self._last_warning[reason] = now
            self.get_logger().warning(f"{message} ({self.frames_dropped} dropped so far)")


def main(args=None):
    rclpy.init(args=args)
    node = KinectIngest()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()

"""kinect_ingest in-process: simulated Kinect depth in, the perception module's observation out."""

import time

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from scipy.spatial import ConvexHull
from sensor_msgs.msg import Image

from defnet_core.perception import HeightMapper, KinectConfig
from defnet_core.workspace import WorkspaceConfig
from defnet_ros.conversions import image_to_numpy, numpy_to_image
from defnet_ros.kinect_ingest import KinectIngest
from sim_bridge.cell import SimCell
from sim_bridge.oracle import sim_config_for


@pytest.fixture(scope="module")
def ros():
    rclpy.init()
    ingest = KinectIngest()
    peer = rclpy.create_node("kinect_ingest_test_peer")
    executor = SingleThreadedExecutor()
    executor.add_node(ingest)
    executor.add_node(peer)
    received = {"observation": [], "mask": []}
    peer.create_subscription(Image, "/defnet/observation", received["observation"].append, qos_profile_sensor_data)
    peer.create_subscription(Image, "/defnet/observation_mask", received["mask"].append, qos_profile_sensor_data)
    depth_pub = peer.create_publisher(Image, "/kinect2/sd/image_depth_rect", qos_profile_sensor_data)
    yield ingest, peer, executor, depth_pub, received
    executor.shutdown()
    ingest.destroy_node()
    peer.destroy_node()
    rclpy.shutdown()


def spin_until(executor, condition, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while not condition() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    return condition()


@pytest.fixture(scope="module")
def depth_frame():
    cell = SimCell(sim_config_for(9), seed=0)
    try:
        return cell.kinect.render_depth()
    finally:
        cell.close()


@pytest.fixture(scope="module")
def towel_px():
    """Pixels of the flat towel of depth_frame: the area its vertices span, in 2.5 mm pixels."""
    cell = SimCell(sim_config_for(9), seed=0)
    try:
        return ConvexHull(cell.particles()[:, :2]).volume / 0.0025 ** 2  # a 2-D hull's volume is its area
    finally:
        cell.close()


def test_depth_becomes_the_observation(ros, depth_frame, towel_px):
    ingest, peer, executor, depth_pub, received = ros
    assert spin_until(executor, lambda: depth_pub.get_subscription_count() > 0)
    msg = numpy_to_image(depth_frame, "16UC1")
    msg.header.stamp = peer.get_clock().now().to_msg()
    msg.header.frame_id = "kinect2_ir_optical_frame"
    depth_pub.publish(msg)
    assert spin_until(executor, lambda: received["observation"] and received["mask"])
    observation = image_to_numpy(received["observation"][-1], ("32FC1",))
    mask = image_to_numpy(received["mask"][-1], ("mono8",))
    expected = HeightMapper.from_config(KinectConfig.load(), WorkspaceConfig.load())(depth_frame)
    np.testing.assert_array_equal(observation, expected.height)
    np.testing.assert_array_equal(mask, expected.mask)
    # the towel covers its area in 2.5 mm pixels (the nominal 0.325 m towel: 130 x 130)
    assert np.count_nonzero(mask) == pytest.approx(towel_px, rel=0.1)
    assert received["observation"][-1].header.stamp == msg.header.stamp


def test_stale_and_malformed_frames_are_dropped(ros, depth_frame):
    ingest, peer, executor, depth_pub, received = ros
    before = (len(received["observation"]), ingest.frames_dropped)
    stale = numpy_to_image(depth_frame, "16UC1")
    stale.header.stamp = (peer.get_clock().now() - rclpy.duration.Duration(seconds=5.0)).to_msg()
    wrong_size = numpy_to_image(depth_frame[:100], "16UC1")
    wrong_size.header.stamp = peer.get_clock().now().to_msg()
    wrong_encoding = numpy_to_image(np.zeros((424, 512, 3), np.uint8), "bgr8")
    wrong_encoding.header.stamp = peer.get_clock().now().to_msg()
    for msg in (stale, wrong_size, wrong_encoding):
        depth_pub.publish(msg)
    assert spin_until(executor, lambda: ingest.frames_dropped >= before[1] + 3)
    assert len(received["observation"]) == before[0]

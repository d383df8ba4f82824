"""``defnet goal`` (defnet_ros.goal_tool): goal files as goal images, and publishing / capturing on a
graph: an in-process iim_coordinator answers the published goals, a peer publishes observations."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import rclpy
from rclpy.executors import MultiThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image

from defnet_core.bench_policy import synthetic_observations
from defnet_core.cli import main as defnet
from defnet_core.workspace import WorkspaceConfig
from defnet_ros.conversions import image_to_numpy, numpy_to_image
from defnet_ros.goal_tool import GoalClient, load_goal_image, save_goal
from defnet_ros.graph_messages import OBSERVATION_TOPIC
from defnet_ros.iim_coordinator import IimCoordinator, shutdown_executor
from defnet_ros.testing import header

FLAT, FOLDED = (o.height for o in synthetic_observations(WorkspaceConfig.load().image_size_px))


def test_goal_files_become_goal_images(tmp_path):
    np.save(tmp_path / "height.npy", FOLDED.astype(np.float64))
    msg = load_goal_image(str(tmp_path / "height.npy"))
    assert (msg.encoding, msg.width, msg.height) == ("32FC1", 200, 200)
    np.testing.assert_array_equal(image_to_numpy(msg), FOLDED)

    depth = np.full((424, 512), 1200, np.uint16)
    np.save(tmp_path / "depth.npy", depth)
    assert load_goal_image(str(tmp_path / "depth.npy")).encoding == "16UC1"

    save_goal(FOLDED, tmp_path / "height.png")  # 16-bit, 0.1 mm
    back = image_to_numpy(load_goal_image(str(tmp_path / "height.png")))
    assert np.abs(back - FOLDED).max() <= 0.5e-4 + 1e-7

    for bad, why in [("goal.txt", "a goal file is .npy or .png"), ("bool.npy", r"float \(m\) or uint16")]:
        np.save(tmp_path / "bool.npy", FOLDED > 0)
        with pytest.raises(ValueError, match=why):
            load_goal_image(str(tmp_path / bad))


def test_a_bad_source_exits_2_before_any_ros(tmp_path, capfd):
    assert defnet(["goal", "publish", str(tmp_path / "goal.txt")]) == 2
    assert "a goal file is .npy or .png" in capfd.readouterr().err
    assert defnet(["goal", "publish", "no_such_goal"]) == 2
    assert "unknown goal 'no_such_goal'" in capfd.readouterr().err


@pytest.fixture
def graph():
    """The coordinator spun in a thread, and a GoalClient in the same context."""
    context = rclpy.Context()
    rclpy.init(context=context)
    coordinator = IimCoordinator(context=context)
    executor = MultiThreadedExecutor(num_threads=2, context=context)
    executor.add_node(coordinator)
    stop = threading.Event()
    thread = threading.Thread(target=lambda: [executor.spin_once(timeout_sec=0.05) for _ in iter(stop.is_set, True)],
                              daemon=True)
    thread.start()
    client = GoalClient(context=context)
    yield coordinator, client, context
    stop.set()
    thread.join(timeout=10)
    client.close()
    shutdown_executor(executor)
    coordinator.destroy_node()
    rclpy.try_shutdown(context=context)


def test_publish_waits_for_the_coordinator_to_take_or_refuse_the_goal(graph):
    coordinator, client, _ = graph

    taken, status = client.publish(numpy_to_image(FOLDED, "32FC1"), timeout_s=20.0)
    assert taken and status.endswith(f"[goal {coordinator.goal.id} set]")
    first = coordinator.goal.id
    taken, _ = client.publish(numpy_to_image(FOLDED, "32FC1"), timeout_s=20.0)  # the same goal again: a new id
    assert taken and coordinator.goal.id == first + 1

    taken, status = client.publish(numpy_to_image(FOLDED[:100, :100].copy(), "32FC1"), timeout_s=20.0)
    assert not taken and f"[goal {first + 2} refused: goal image is 100x100" in status
    assert coordinator.goal is None


def test_capture_saves_the_next_observation(graph, tmp_path):
    _, client, context = graph
    camera = rclpy.create_node("camera", context=context)
    publisher = camera.create_publisher(Image, OBSERVATION_TOPIC, qos_profile_sensor_data)
    client.executor.add_node(camera)
    camera.create_timer(0.05, lambda: publisher.publish(numpy_to_image(FOLDED, "32FC1", header(7))))
    try:
        save_goal(client.capture(timeout_s=20.0), tmp_path / "captured.npy")
    finally:
        client.executor.remove_node(camera)
        camera.destroy_node()
    np.testing.assert_array_equal(np.load(tmp_path / "captured.npy"), FOLDED)

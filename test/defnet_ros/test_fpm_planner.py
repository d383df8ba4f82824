"""fpm_planner in-process: a peer node publishes goal and observations, the planner answers each
observation with plan info of the same stamp (and the plan's sub-goals, stacked, when there is a
step to take).

The model is a tiny random-weight one whose roadmap is a chain of one node per given height map
(defnet_ros.testing.build_tiny_model), so plans between those height
maps are known by hand: flat -> folded is one step whose sub-goal is the goal image itself; the chain
flat -> half -> folded makes it two, the decoded node over the goal.
"""

from __future__ import annotations

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from defnet_core.perception import HeightMapper, KinectConfig
from defnet_core.workspace import WorkspaceConfig
from defnet_ros.conversions import image_to_numpy, numpy_to_image
from defnet_ros.fpm_planner import FpmPlanner
from defnet_ros.graph_messages import (ACTION_INFO_TOPIC, FOLD_STEP_TOPIC, GOAL_QOS, GOAL_TOPIC, OBSERVATION_TOPIC,
                                       PLAN_IMAGE_TOPIC, PLAN_INFO_TOPIC, RELIABLE, SUBGOAL_TOPIC, PlanInfo,
                                       action_info_msg)
from defnet_ros.testing import Peer, build_tiny_model, header


def planner_graph(model_dir, **parameters) -> Peer:
    """The planner on ``model_dir`` and a peer publishing goals and observations, listening to its answers."""
    overrides = [Parameter("model_dir", value=str(model_dir))] + [Parameter(k, value=v) for k, v in parameters.items()]
    graph = Peer(lambda context: FpmPlanner(context=context, parameter_overrides=overrides))
    graph.goals = graph.peer.create_publisher(Image, GOAL_TOPIC, GOAL_QOS)
    graph.observations = graph.peer.create_publisher(Image, OBSERVATION_TOPIC, qos_profile_sensor_data)
    graph.subgoals = graph.listen(SUBGOAL_TOPIC, Image, RELIABLE)
    graph.infos = graph.listen(PLAN_INFO_TOPIC, DiagnosticArray, RELIABLE)
    graph.pictures = graph.listen(PLAN_IMAGE_TOPIC, Image, qos_profile_sensor_data)
    return graph


@pytest.fixture
def graph(model_dir):
    graph = planner_graph(model_dir)
    yield graph
    graph.close()


def set_goal(graph, msg: Image) -> None:
    graph.goals.publish(msg)
    graph.spin_until(lambda: graph.node.goal_stamp_ns == msg.header.stamp.sec * 10**9, what="the goal")


def ask(graph, height: np.ndarray, sec: int) -> PlanInfo:
    """Publish an observation stamped ``sec`` until the planner answers it; its PlanInfo."""
    msg = numpy_to_image(height, "32FC1", header(sec))

    def answered():
        graph.observations.publish(msg)  # best effort: repeat until one arrives
        return [i for i in graph.infos if i.header.stamp.sec == sec]

    graph.spin_until(answered, what=f"plan info stamped {sec}")
    return PlanInfo.from_msg(answered()[0])


def test_a_one_step_plan_gives_the_goal_as_sub_goal_with_the_observation_stamp(graph, towels):
    flat, folded = towels
    set_goal(graph, numpy_to_image(folded, "32FC1", header(1)))

    info = ask(graph, flat, sec=5)

    assert info.outcome == "planned" and info.ok
    assert (info.steps_remaining, info.n_shortest_paths, info.start_node, info.goal_node) == (1, 1, 0, 1)
    assert info.goal_stamp_ns == 10**9
    graph.spin_until(lambda: graph.subgoals and graph.pictures, what="the sub-goal and the plan image")
    subgoal = graph.subgoals[0]
    assert subgoal.header.stamp.sec == 5 and subgoal.encoding == "32FC1"
    np.testing.assert_array_equal(image_to_numpy(subgoal), folded)  # the last sub-goal is the goal itself
    picture = graph.pictures[0]
    assert (picture.encoding, picture.width, picture.height) == ("bgr8", 600, 200)


def test_the_sharpening_of_decoded_sub_goals_is_a_planner_parameter(graph, model_dir):
    assert graph.node.policy.config.sharpen_subgoals_m == 0.003  # PolicyConfig's, config/nodes.yaml's
    off = planner_graph(model_dir, sharpen_subgoals_m=0.0)
    try:
        assert off.node.policy.config.sharpen_subgoals_m == 0.0
    finally:
        off.close()


def test_the_goal_state_gives_the_empty_plan_and_no_sub_goal(graph, towels):
    _, folded = towels
    set_goal(graph, numpy_to_image(folded, "32FC1", header(2)))

    info = ask(graph, folded, sec=6)

    assert (info.outcome, info.steps_remaining, info.start_node, info.goal_node) == ("plan_empty", 0, 1, 1)
    assert graph.subgoals == []


def test_no_goal_and_bad_goals_are_reported_per_observation(graph, towels):
    flat, folded = towels
    info = ask(graph, flat, sec=7)
    assert (info.outcome, info.ok) == ("no_goal", False) and GOAL_TOPIC in info.message

    set_goal(graph, numpy_to_image(folded[:100, :100].copy(), "32FC1", header(3)))
    info = ask(graph, flat, sec=8)
    assert info.outcome == "bad_goal" and "100x100" in info.message

    nan_goal = folded.copy()
    nan_goal[50, 50] = np.nan
    set_goal(graph, numpy_to_image(nan_goal, "32FC1", header(4)))
    info = ask(graph, flat, sec=9)
    assert info.outcome == "bad_goal" and "NaN" in info.message

    set_goal(graph, numpy_to_image(np.zeros_like(folded), "32FC1", header(10)))
    assert "empty" in ask(graph, flat, sec=11).message

    set_goal(graph, numpy_to_image((folded * 1000).astype(np.uint16), "16UC1", header(12)))
    assert "encoding '16UC1'" in ask(graph, flat, sec=13).message
    assert graph.subgoals == []


def test_a_bad_observation_is_reported(graph, towels):
    flat, folded = towels
    set_goal(graph, numpy_to_image(folded, "32FC1", header(14)))
    info = ask(graph, flat[:50, :50].copy(), sec=15)
    assert info.outcome == "bad_observation" and "200x200" in info.message


def test_a_kinect_depth_goal_is_made_into_a_height_map(graph):
    """A 512x424 16UC1 depth image of a raised square (a synthetic towel seen by the configured
    Kinect): the planner's goal is HeightMapper's height map of it."""
    kinect, workspace = KinectConfig.load(), WorkspaceConfig.load()
    intrinsics, extrinsics = kinect.depth.intrinsics, kinect.mount.extrinsics
    # depth of the table plane (z = 0 in the table frame) along every pixel's ray, and 10 mm nearer
    # the camera where the ray meets the table inside the middle 0.2 m square
    u, v = np.meshgrid(np.arange(intrinsics.width), np.arange(intrinsics.height))  # pixel centres (cx convention)
    rays = np.stack([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, np.ones_like(u)], -1)
    rays_table = rays @ (workspace.table_rotation_in_base.T @ extrinsics.rotation).T
    origin = workspace.base_to_table(extrinsics.position)
    depth_m = -origin[2] / rays_table[..., 2]
    hit = origin[:2] + rays_table[..., :2] * depth_m[..., None]
    towel = np.all(np.abs(hit) < 0.1, axis=-1)
    depth_m = np.where(towel, (0.010 - origin[2]) / rays_table[..., 2], depth_m)
    depth = np.round(depth_m * 1000).astype(np.uint16)
    expected = HeightMapper.from_config(kinect, workspace)(depth).height
    assert 0.008 < expected.max() < 0.012

    set_goal(graph, numpy_to_image(depth, "16UC1", header(16)))

    np.testing.assert_array_equal(graph.node.goal, expected)
    assert graph.node.goal_error == ""


def test_the_planner_needs_a_model_folder(tmp_path, monkeypatch):
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        monkeypatch.setenv("DEFNET_MODEL_DIR", str(tmp_path / "default"))  # model_dir '': the default model
        with pytest.raises(ValueError, match=f"model folder '{tmp_path / 'default'}' not found"):
            FpmPlanner(context=context)
        with pytest.raises(ValueError, match="not found"):
            FpmPlanner(context=context, parameter_overrides=[Parameter("model_dir", value=str(tmp_path / "none"))])
    finally:
        rclpy.try_shutdown(context=context)


def test_a_two_step_plan_stacks_the_decoded_node_over_the_goal(tmp_path, towels):
    flat, folded = towels
    half = np.where(folded > 0, np.maximum(flat, folded) * 0.75, 0).astype(np.float32)  # a third chain state
    graph = planner_graph(build_tiny_model(tmp_path / "model", [flat, half, folded]))
    try:
        set_goal(graph, numpy_to_image(folded, "32FC1", header(20)))
        info = ask(graph, flat, sec=21)
        assert (info.outcome, info.steps_remaining, info.start_node, info.goal_node) == ("planned", 2, 0, 2)
        graph.spin_until(lambda: graph.subgoals, what="the sub-goals")
        stack = image_to_numpy(graph.subgoals[0])
        assert stack.shape == (400, 200)  # two 200 px sub-goals, top to bottom
        policy = graph.node.policy
        np.testing.assert_allclose(stack[:200], policy.decode(policy.roadmap.node_latents[1:2])[0], atol=1e-6)
        np.testing.assert_array_equal(stack[200:], folded)
    finally:
        graph.close()


def fold_step(graph, sec: int, acted_on: int | None = None) -> None:
    """The proposer's action info for ``sec`` (when ``acted_on`` is given), then the coordinator's fold
    step ``sec`` (0: a fold's start), once the planner has it."""
    if acted_on is not None:
        graph.action_infos.publish(action_info_msg(header(sec), acted_on, 2))
        graph.spin_until(lambda: sec * 10**9 in graph.node.acted_on, what=f"the action info of {sec}")
    graph.fold_steps.publish(header(sec))
    graph.spin_until(lambda: graph.node.fold_step_ns == sec * 10**9, what=f"fold step {sec}")


@pytest.mark.parametrize("keep", [True, False])
def test_after_an_action_a_longer_replan_gives_way_to_the_rest_of_its_plan(tmp_path, towels, keep):
    flat, folded = towels
    half = np.where(folded > 0, np.maximum(flat, folded) * 0.75, 0).astype(np.float32)
    graph = planner_graph(build_tiny_model(tmp_path / "model", [flat, half, folded]), keep_plan=keep)
    graph.fold_steps = graph.peer.create_publisher(Header, FOLD_STEP_TOPIC, GOAL_QOS)
    graph.action_infos = graph.peer.create_publisher(DiagnosticArray, ACTION_INFO_TOPIC, RELIABLE)
    try:
        set_goal(graph, numpy_to_image(folded, "32FC1", header(20)))
        first = ask(graph, flat, sec=21)
        assert (first.steps_remaining, first.kept, first.fold_step_stamp_ns) == (2, False, 0)
        fold_step(graph, 21, acted_on=0)  # the action towards the half-folded node; the towel stays flat
        after = ask(graph, flat, sec=22)  # the replan: 2 steps again, where the plan had 1 left
        assert after.fold_step_stamp_ns == 21 * 10**9
        if keep:
            assert (after.outcome, after.steps_remaining, after.kept, after.start_node) == ("planned", 1, True, 0)
            assert "the rest [0, 2] of fold step 21000000000's plan" in after.message
            graph.spin_until(lambda: [m for m in graph.subgoals if m.header.stamp.sec == 22], what="sub-goals 22")
            stack = image_to_numpy([m for m in graph.subgoals if m.header.stamp.sec == 22][0])
            np.testing.assert_array_equal(stack, folded)  # the rest: the goal image alone
        else:
            assert (after.steps_remaining, after.kept) == (2, False)
        fold_step(graph, 0)  # a new fold: no plan to keep
        again = ask(graph, flat, sec=23)
        assert (again.steps_remaining, again.kept, again.fold_step_stamp_ns) == (2, False, 0)
        fold_step(graph, 99)  # a step whose plan the planner never made: the replan, with a warning
        assert graph.node.last_step is None and ask(graph, flat, sec=24).steps_remaining == 2
    finally:
        graph.close()


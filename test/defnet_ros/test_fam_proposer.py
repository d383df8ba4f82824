"""fam_proposer in-process: observation + sub-goal of one stamp -> [grasp, place] in base_link.

The expected action is the policy's own (DeFNetPolicy.act on the same model folder and images), so
what is checked here is the node's part: matching by stamp in either order, the buffer, the table
-> base_link transform (workspace.yaml: table origin (0.45, 0, 0) in base_link, yaw 0, so base_link
= table + (0.45, 0, 0)) and the empty answer when no action can be proposed.
"""

from __future__ import annotations

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image

from defnet_core.policy import DeFNetPolicy, PolicyConfig
from defnet_ros.conversions import ImageFormatError, numpy_to_image, pose_array_to_points
from defnet_ros.fam_proposer import FamProposer
from defnet_ros.graph_messages import (ACTION_INFO_TOPIC, ACTION_TOPIC, OBSERVATION_TOPIC, RELIABLE, SUBGOAL_TOPIC,
                                       action_info_index, split_subgoals)
from defnet_ros.testing import Peer, header

BUFFER = 3


def proposer_graph(model_dir, **parameters) -> Peer:
    """The proposer on ``model_dir`` with ``parameters``, a peer publishing observations and sub-goals
    and listening to the actions, once the proposer subscribes."""
    overrides = [Parameter("model_dir", value=str(model_dir))] + [Parameter(k, value=v) for k, v in parameters.items()]
    graph = Peer(lambda context: FamProposer(context=context, parameter_overrides=overrides))
    graph.observations = graph.peer.create_publisher(Image, OBSERVATION_TOPIC, qos_profile_sensor_data)
    graph.subgoals = graph.peer.create_publisher(Image, SUBGOAL_TOPIC, RELIABLE)
    graph.actions = graph.listen(ACTION_TOPIC, PoseArray, RELIABLE)
    graph.action_infos = graph.listen(ACTION_INFO_TOPIC, DiagnosticArray, RELIABLE)
    graph.spin_until(lambda: graph.observations.get_subscription_count() and graph.subgoals.get_subscription_count(),
                     what="the proposer's subscriptions")
    return graph


@pytest.fixture
def graph(model_dir):
    graph = proposer_graph(model_dir, buffer_size=BUFFER)
    yield graph
    graph.close()


def send_observation(graph, height, sec: int) -> None:
    """Publish (best effort) until the proposer holds it, or used it."""
    msg = numpy_to_image(height, "32FC1", header(sec))
    key = sec * 10**9

    def held():
        graph.observations.publish(msg)
        return key in graph.node.observations or any(a.header.stamp.sec == sec for a in graph.actions)

    graph.spin_until(held, what=f"observation {sec} at the proposer")


def action_for(graph, sec: int) -> PoseArray:
    graph.spin_until(lambda: [a for a in graph.actions if a.header.stamp.sec == sec], what=f"action {sec}")
    return [a for a in graph.actions if a.header.stamp.sec == sec][0]


def test_the_action_is_the_policys_in_base_link_on_the_table(graph, model_dir, towels):
    flat, folded = towels
    send_observation(graph, flat, 1)
    graph.subgoals.publish(numpy_to_image(folded, "32FC1", header(1)))

    msg = action_for(graph, 1)

    expected = DeFNetPolicy.load(model_dir, PolicyConfig(min_action_px=0.0)).act(flat, folded)
    assert graph.node.policy.config.place_radius_px == 4.0  # the shipped place rule
    assert graph.node.policy.config.flip_average
    assert msg.header.frame_id == "base_link" and len(msg.poses) == 2
    grasp, place = pose_array_to_points(msg)
    # the grasp on the towel's top (8 mm), the place one layer (8 mm) above the surface under it
    (pu, pv), (qu, qv) = expected.pick_uv.astype(int), expected.place_uv.astype(int)
    assert flat[pv, pu] == pytest.approx(0.008)
    np.testing.assert_allclose(grasp, [expected.pick_xy[0] + 0.45, expected.pick_xy[1], 0.008], atol=1e-6)
    np.testing.assert_allclose(place, [expected.place_xy[0] + 0.45, expected.place_xy[1], flat[qv, qu] + 0.008],
                               atol=1e-6)


def test_the_place_rule_is_a_parameter(model_dir, towels):
    flat, folded = towels
    graph = proposer_graph(model_dir, place_radius_px=0.0, flip_average=False, goal_place=False)
    try:
        config = graph.node.policy.config
        assert config.place_radius_px == 0.0 and not config.flip_average and not config.goal_place
        expected = DeFNetPolicy.load(model_dir, PolicyConfig(min_action_px=0.0, place_radius_px=0.0,
                                                             flip_average=False)).act(flat, folded)
        assert graph.node.policy.act(flat, folded).place_uv.tolist() == expected.place_uv.tolist()
    finally:
        graph.close()


def test_a_sub_goal_before_its_observation_waits_for_it(graph, towels):
    flat, folded = towels
    graph.subgoals.publish(numpy_to_image(folded, "32FC1", header(2)))
    graph.spin_until(lambda: 2 * 10**9 in graph.node.subgoals, what="the sub-goal to be buffered")
    assert graph.actions == []

    send_observation(graph, flat, 2)

    assert len(action_for(graph, 2).poses) == 2


def test_only_the_latest_observations_are_kept(graph, towels):
    flat, folded = towels
    for sec in range(10, 10 + BUFFER + 2):
        send_observation(graph, flat, sec)
    assert list(graph.node.observations) == [sec * 10**9 for sec in range(12, 12 + BUFFER)]
    graph.subgoals.publish(numpy_to_image(folded, "32FC1", header(10)))  # its observation is gone
    graph.spin_until(lambda: 10 * 10**9 in graph.node.subgoals, what="the sub-goal to be buffered")
    assert graph.actions == []


def test_no_cloth_in_view_is_answered_with_an_empty_action(graph, towels):
    _, folded = towels
    send_observation(graph, np.zeros_like(folded), 3)
    graph.subgoals.publish(numpy_to_image(folded, "32FC1", header(3)))

    assert action_for(graph, 3).poses == []


@pytest.mark.parametrize("skip, towards", [(True, 1), (False, 0)])
def test_the_action_is_towards_the_first_sub_goal_not_reached(model_dir, towels, skip, towards):
    # a threshold no action reaches: every sub-goal counts as reached, so the node acts towards the
    # last one (the goal), or with the skip off towards the first
    flat, folded = towels
    subgoals = np.stack([np.roll(folded, 20, axis=1), folded])
    graph = proposer_graph(model_dir, min_action_px=1000.0, skip_reached_subgoals=skip)
    try:
        send_observation(graph, flat, 4)
        graph.subgoals.publish(numpy_to_image(np.concatenate(subgoals), "32FC1", header(4)))
        grasp, place = pose_array_to_points(action_for(graph, 4))
        policy = DeFNetPolicy.load(model_dir, PolicyConfig(min_action_px=0.0))
        expected, other = policy.act(flat, subgoals[towards]), policy.act(flat, subgoals[1 - towards])
        assert expected.place_xy.tolist() != other.place_xy.tolist()
        np.testing.assert_allclose(place[:2], [expected.place_xy[0] + 0.45, expected.place_xy[1]], atol=1e-6)
        # which sub-goal it went towards, for the planner's keep_plan, with the same stamp
        graph.spin_until(lambda: graph.action_infos, what="the action info")
        info = graph.action_infos[0]
        assert info.header.stamp.sec == 4 and action_info_index(info) == towards
        assert info.status[0].message == f"towards sub-goal {towards + 1} of 2"
    finally:
        graph.close()


def test_a_sub_goal_image_that_is_no_stack_of_squares_is_answered_with_an_empty_action(graph, towels):
    flat, folded = towels
    send_observation(graph, flat, 6)
    graph.subgoals.publish(numpy_to_image(np.concatenate([folded, folded[:50]]), "32FC1", header(6)))

    assert action_for(graph, 6).poses == []


def test_split_subgoals_names_an_image_that_is_no_stack():
    stack = np.arange(2 * 3 * 3, dtype=np.float32).reshape(6, 3)
    np.testing.assert_array_equal(split_subgoals(stack)[1], stack[3:])
    for shape in [(5, 3), (0, 3)]:
        with pytest.raises(ImageFormatError, match=rf"sub-goal image of {shape[0]}x3 px is not a stack of 3x3"):
            split_subgoals(np.zeros(shape, np.float32))

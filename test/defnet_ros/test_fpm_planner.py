"""fpm_planner in-process: a peer node plays the coordinator (the fold's goal with its goal id, the
fold steps) and the camera; while a fold runs the planner answers each observation with plan info
of the same stamp naming the goal id (and the plan's sub-goals, stacked, when there is a step to
take), and while none runs it plans nothing.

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

from defnet_ros.conversions import image_to_numpy, numpy_to_image
from defnet_ros.fpm_planner import FpmPlanner
from defnet_ros.graph_messages import (ACTION_INFO_TOPIC, FOLD_GOAL_TOPIC, FOLD_STEP_TOPIC, GOAL_QOS, OBSERVATION_TOPIC,
                                       PLAN_IMAGE_TOPIC, PLAN_INFO_TOPIC, RELIABLE, SUBGOAL_TOPIC, PlanInfo,
                                       action_info_msg)
from defnet_ros.testing import Peer, build_tiny_model, header


def planner_graph(model_dir, **parameters) -> Peer:
    """The planner on ``model_dir`` and a peer publishing goals and observations, listening to its answers."""
    overrides = [Parameter("model_dir", value=str(model_dir))] + [Parameter(k, value=v) for k, v in parameters.items()]
    graph = Peer(lambda context: FpmPlanner(context=context, parameter_overrides=overrides))
    graph.goals = graph.peer.create_publisher(Image, FOLD_GOAL_TOPIC, GOAL_QOS)
    graph.fold_steps = graph.peer.create_publisher(Header, FOLD_STEP_TOPIC, GOAL_QOS)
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


def set_goal(graph, msg: Image, goal_id: int | None = None) -> None:
    """Hand the planner ``msg`` as the goal of a fold that begins (goal id: the header's seconds)."""
    goal_id = goal_id or msg.header.stamp.sec
    msg.header.frame_id = str(goal_id)
    graph.goals.publish(msg)
    graph.spin_until(lambda: graph.node.goal_id == goal_id, what="the goal")
    fold_step(graph, 0, goal_id=goal_id)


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
    assert info.goal_id == 1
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


def test_nothing_is_planned_while_no_fold_runs(graph, towels):
    flat, folded = towels
    msg = numpy_to_image(flat, "32FC1", header(7))
    graph.spin_until(lambda: graph.observations.publish(msg) or graph.node.frames_idle >= 3, what="idle frames")
    set_goal(graph, numpy_to_image(folded, "32FC1", header(3)))
    assert ask(graph, flat, sec=8).outcome == "planned"
    fold_step(graph, 0, goal_id=0)  # the fold ends
    idle, planned = graph.node.frames_idle, graph.node.frames_planned
    graph.spin_until(lambda: graph.observations.publish(msg) or graph.node.frames_idle >= idle + 3, what="idle frames")
    assert {i.header.stamp.sec for i in graph.infos} == {8} and graph.node.frames_planned == planned


def test_a_fold_goal_not_yet_arrived_and_a_malformed_one_are_reported_per_observation(graph, towels):
    flat, folded = towels
    fold_step(graph, 0, goal_id=5)  # a fold to goal 5, whose image has not come
    info = ask(graph, flat, sec=7)
    assert (info.outcome, info.ok, info.goal_id) == ("no_goal", False, 0) and FOLD_GOAL_TOPIC in info.message

    set_goal(graph, numpy_to_image(folded[:100, :100].copy(), "32FC1", header(3)))
    info = ask(graph, flat, sec=8)
    assert (info.outcome, info.goal_id) == ("bad_goal", 3) and "100x100" in info.message

    nan_goal = folded.copy()
    nan_goal[50, 50] = np.nan
    set_goal(graph, numpy_to_image(nan_goal, "32FC1", header(4)))
    info = ask(graph, flat, sec=9)
    assert info.outcome == "bad_goal" and "finite 200x200" in info.message
    assert graph.subgoals == []


def test_a_bad_observation_is_reported(graph, towels):
    flat, folded = towels
    set_goal(graph, numpy_to_image(folded, "32FC1", header(14)))
    info = ask(graph, flat[:50, :50].copy(), sec=15)
    assert info.outcome == "bad_observation" and "200x200" in info.message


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


def fold_step(graph, sec: int, acted_on: int | None = None, goal_id: int | None = None) -> None:
    """The proposer's action info for ``sec`` (when ``acted_on`` is given), then the coordinator's fold
    step ``sec`` (0: a fold's start) of the fold to ``goal_id`` (default: the planner's goal; 0: no
    fold runs), once the planner has it."""
    if acted_on is not None:
        graph.action_infos.publish(action_info_msg(header(sec), acted_on, 2))
        graph.spin_until(lambda: sec * 10**9 in graph.node.acted_on, what=f"the action info of {sec}")
    goal_id = graph.node.goal_id if goal_id is None else goal_id
    step = header(sec)
    step.frame_id = str(goal_id) if goal_id else ""
    graph.fold_steps.publish(step)
    graph.spin_until(lambda: graph.node.fold_step_ns == sec * 10**9 and graph.node.fold_goal_id == (goal_id or None),
                     what=f"fold step {sec}")


@pytest.mark.parametrize("keep", [True, False])
def test_after_an_action_a_longer_replan_gives_way_to_the_rest_of_its_plan(tmp_path, towels, keep):
    flat, folded = towels
    half = np.where(folded > 0, np.maximum(flat, folded) * 0.75, 0).astype(np.float32)
    graph = planner_graph(build_tiny_model(tmp_path / "model", [flat, half, folded]), keep_plan=keep)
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



def test_parameters_are_applied_when_set_or_refused_as_read_only(graph, tmp_path, towels):
    """``ros2 param set`` on the planner (the same set_parameters path): a model folder that does not
    load is refused with the reason and the old model stays; one that loads is used from then on
    (between folds at once, during a fold from its end); keep_plan is applied; camera_file is
    read-only."""
    flat, folded = towels
    half = np.where(folded > 0, np.maximum(flat, folded) * 0.75, 0).astype(np.float32)
    three = build_tiny_model(tmp_path / "three", [flat, half, folded])  # flat -> folded takes 2 steps here
    old = graph.node.policy

    missing, read_only, keep = graph.node.set_parameters([
        Parameter("model_dir", value=str(tmp_path / "nonexistent")), Parameter("camera_file", value="other.yaml"),
        Parameter("keep_plan", value=False)])

    assert not missing.successful and "model_dir: " in missing.reason and "not found" in missing.reason
    assert not read_only.successful and "read-only" in read_only.reason
    assert keep.successful and graph.node.keep_plan is False
    assert graph.node.policy is old and graph.node.get_parameter("model_dir").value == str(graph.node.loader.values[
        "model_dir"])

    set_goal(graph, numpy_to_image(folded, "32FC1", header(30)))  # a fold runs: the swap waits for its end
    assert graph.node.set_parameters([Parameter("model_dir", value=str(three))])[0].successful
    assert ask(graph, flat, sec=31).steps_remaining == 1
    fold_step(graph, 0, goal_id=0)  # the fold ends
    set_goal(graph, numpy_to_image(folded, "32FC1", header(32)))
    assert ask(graph, flat, sec=33).steps_remaining == 2
    assert graph.node.get_parameter("model_dir").value == str(three)


def test_every_parameter_is_applied_when_set_or_read_only():
    """apply_when_set refuses a node that leaves a declared parameter neither handled nor read-only."""
    from defnet_ros.params import apply_when_set, declare

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("params_check", context=context)
    try:
        declare(node, "handled", 1, "applied", 0, 10)
        declare(node, "fixed", "a", "read-only", read_only=True)
        declare(node, "forgotten", 2.0, "neither", 0.0, 5.0)
        with pytest.raises(ValueError, match="parameter forgotten is neither read-only nor applied when set"):
            apply_when_set(node, {"handled": lambda value: (lambda: None)})
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)

"""fam_proposer: the FAM (pi_a) as a node: observation + sub-goals -> a pick-and-place in base_link.

A thin node over :meth:`defnet_core.policy.DeFNetPolicy.act_on_plan` (FlowNet + PickNet; paper,
Sec. "Foldable action module"): the action towards the plan's first sub-goal the towel has not
reached, one towards which the FAM moves it at least ``min_action_px`` (the coordinator's stop
threshold, set alike in config/nodes.yaml); when none does, the last one's, which the coordinator
then stops on. Interfaces (QoS in brackets):

- ``/defnet/observation`` sensor_msgs/Image 32FC1, in [sensor data]: the latest ``buffer_size``
  observations are kept by stamp (every one: the planner may plan any of them).
- ``/defnet/subgoal`` sensor_msgs/Image 32FC1, in [reliable, 10]: the plan's sub-goals stacked top
  to bottom (fpm_planner), matched with the observation of the same stamp (either may come first;
  unmatched ones wait in the buffer).
- ``/defnet/action`` geometry_msgs/PoseArray, out [reliable, 10]: [grasp, place] TCP positions in
  ``base_link``, ``header.stamp`` = the sub-goal's (= the observation's). Heights come from the
  observation: the grasp at the cloth's top at the pick pixel, the place at the top of whatever lies
  at the place pixel (table or cloth) plus ``layer_thickness_m``, where the held layer comes to
  rest (the driver refuses a TCP on the table plane itself: its minimum height over the table).
  Orientations are identity: the driver chooses the top-down grasp. An empty PoseArray of that
  stamp means no action could be proposed (the log says why), so the coordinator stops at once
  rather than waiting for its timeout.
- ``/defnet/action_info`` diagnostic_msgs/DiagnosticArray, out [reliable, 10]: which of the stacked
  sub-goals each action went towards (graph_messages.action_info_msg), published just before the
  action, same stamp: the planner keeps the rest of the plan after it (``keep_plan``).
- ``/defnet/fold_step`` std_msgs/Header, in [reliable, transient local, 1] (iim_coordinator): whether
  a fold runs (``frame_id`` not empty); a model reloaded during one is swapped in as it ends.

It works only on sub-goals, which fpm_planner makes only while a fold runs: between folds it keeps
the latest observations and nothing else. Its per-action log line is at DEBUG.

Parameters: see config/nodes.yaml, section ``fam_proposer``; each is applied when set (the model's
and the place rule's reload the policy, refused with the reason when it does not load), but the
config files, which are read-only.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from defnet_core.policy import Action, PolicyConfig, PolicyInputError
from defnet_core.workspace import WorkspaceConfig
from defnet_ros.conversions import ImageFormatError, image_to_numpy, points_to_pose_array
from defnet_ros.graph_messages import (ACTION_INFO_TOPIC, ACTION_TOPIC, BASE_FRAME, FOLD_STEP_TOPIC, GOAL_QOS,
                                       OBSERVATION_TOPIC, RELIABLE,
                                       SUBGOAL_TOPIC, PolicyLoader, action_info_msg, bounded_put, split_subgoals,
                                       stamp_ns)
from defnet_ros.params import apply_when_set, declare, set_attribute


def action_to_pose_array(action: Action, height: np.ndarray, layer_thickness_m: float, workspace: WorkspaceConfig,
                         header: Header) -> PoseArray:
    """[grasp, place] in base_link: the action's table-frame (x, y) at the heights of the observation
    ``height`` (metres above the table) at the pick and place pixels, the place one layer higher."""
    last = height.shape[0] - 1
    (pick_u, pick_v), (place_u, place_v) = (np.clip(np.floor(uv).astype(int), 0, last)
                                            for uv in (action.pick_uv, action.place_uv))
    z = [float(height[pick_v, pick_u]), float(height[place_v, place_u]) + layer_thickness_m]
    table_points = np.column_stack([np.stack([action.pick_xy, action.place_xy]), z])
    return points_to_pose_array(workspace.table_to_base(table_points), Header(stamp=header.stamp, frame_id=BASE_FRAME))


class FamProposer(Node):
    def __init__(self, **node_kwargs):
        super().__init__("fam_proposer", **node_kwargs)
        place_radius_px = declare(self, "place_radius_px", PolicyConfig.place_radius_px,
                                  "FAM: the place is the largest flow within this of the pick (observation px; "
                                  "0: the flow at the pick, FabricFlowNet's)", 0.0, 50.0)
        flip_average = declare(self, "flip_average", PolicyConfig.flip_average,
                               "FAM: average FlowNet over the image's mirror flips (false: the network's own flow)")
        skip_reached = declare(self, "skip_reached_subgoals", PolicyConfig.skip_reached_subgoals,
                               "FAM: act towards the first sub-goal the towel has not reached (false: the first)")
        goal_place = declare(self, "goal_place", PolicyConfig.goal_place,
                             "FAM: a corner fold the goal image shows left alone is placed by the goal's flow")
        min_action_px = declare(self, "min_action_px", PolicyConfig.min_action_px,
                                "FAM: a sub-goal it moves the towel less than this for (observation px) is reached; "
                                "iim_coordinator's min_action_px", 0.0, 1000.0)
        self.loader = PolicyLoader(self, place_radius_px=place_radius_px, flip_average=flip_average,
                                   skip_reached_subgoals=skip_reached, goal_place=goal_place,
                                   min_action_px=min_action_px)
        self.policy, self.workspace = self.loader.policy, self.loader.workspace
        self.pending_policy = None  # one reloaded during a fold: swapped in when the fold ends
        self.folding = False  # the coordinator's latest /defnet/fold_step names a fold
        self.layer_thickness_m = declare(self, "layer_thickness_m", 0.008,
                                         "the place is this far above the surface under it: one cloth layer (m)",
                                         0.0, 0.05)
        self.buffer_size = declare(self, "buffer_size", 10, "observations (and unmatched sub-goals) kept by stamp",
                                   1, 1000)
        self.observations: OrderedDict[int, Image] = OrderedDict()
        self.subgoals: OrderedDict[int, Image] = OrderedDict()
        self.actions_published = 0
        self.action_pub = self.create_publisher(PoseArray, ACTION_TOPIC, RELIABLE)
        self.action_info_pub = self.create_publisher(DiagnosticArray, ACTION_INFO_TOPIC, RELIABLE)
        self.create_subscription(Image, OBSERVATION_TOPIC, self.on_observation, qos_profile_sensor_data)
        self.create_subscription(Image, SUBGOAL_TOPIC, self.on_subgoal, RELIABLE)
        self.create_subscription(Header, FOLD_STEP_TOPIC, self.on_fold_step, GOAL_QOS)
        apply_when_set(self, {**self.loader.handlers(self.use_policy),
                              **{name: set_attribute(self, name) for name in ("layer_thickness_m", "buffer_size")}})
        self.get_logger().info(f"ready: actions on {ACTION_TOPIC} in {BASE_FRAME}")

    def use_policy(self, policy) -> None:
        """A policy reloaded for a parameter set: at once between folds, else when the fold ends."""
        if self.folding:
            self.pending_policy = policy
            self.get_logger().info("the reloaded policy is used from the end of the running fold on")
        else:
            self.policy = policy

    def on_fold_step(self, msg: Header) -> None:
        self.folding = bool(msg.frame_id)
        if not self.folding and self.pending_policy is not None:
            self.policy, self.pending_policy = self.pending_policy, None

    def on_observation(self, msg: Image) -> None:
        key = stamp_ns(msg.header.stamp)
        subgoal = self.subgoals.pop(key, None)
        if subgoal is not None:
            self.propose(msg, subgoal)
        else:
            bounded_put(self.observations, key, msg, self.buffer_size)

    def on_subgoal(self, msg: Image) -> None:
        key = stamp_ns(msg.header.stamp)
        observation = self.observations.pop(key, None)
        if observation is not None:
            self.propose(observation, msg)
        else:
            bounded_put(self.subgoals, key, msg, self.buffer_size)

    def propose(self, observation: Image, subgoal: Image) -> None:
        try:
            height = image_to_numpy(observation, ("32FC1",))
            subgoals = split_subgoals(image_to_numpy(subgoal, ("32FC1",)))
            index, action = self.policy.act_on_plan(height, subgoals)
        except (ImageFormatError, PolicyInputError) as exc:
            self.get_logger().warning(f"no action for stamp {stamp_ns(subgoal.header.stamp)}: {exc}")
            self.action_pub.publish(PoseArray(header=Header(stamp=subgoal.header.stamp, frame_id=BASE_FRAME)))
            return
        self.action_info_pub.publish(action_info_msg(subgoal.header, index, len(subgoals)))
        self.action_pub.publish(action_to_pose_array(action, height, self.layer_thickness_m, self.workspace,
                                                     subgoal.header))
        self.actions_published += 1
        self.get_logger().debug(f"action {action.pick_uv.tolist()} -> {action.place_uv.tolist()} px "
                               f"({action.length_px:.1f} px) towards sub-goal {index + 1} of {len(subgoals)}")


def main(args=None):
    rclpy.init(args=args)
    node = None
    try:  # (Ctrl-C while the model loads ends quietly too)
        node = FamProposer()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()

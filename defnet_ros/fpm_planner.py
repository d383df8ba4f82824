"""fpm_planner: the FPM (pi_p) as a node: observation + the fold's goal -> the plan's sub-goals.

A thin node over :meth:`defnet_core.policy.DeFNetPolicy.plan` (VAE + Latent Space Roadmap; paper,
Sec. "Foldable planning module"). It plans only while a fold runs, and only for that fold's goal:
the user's ``/defnet/goal_image`` is iim_coordinator's alone, which hands each fold's goal over with
a goal id of its own. Interfaces (QoS in brackets):

- ``/defnet/fold_goal`` sensor_msgs/Image, in [reliable, transient local, 1] (iim_coordinator): the
  fold's goal, a 32FC1 height map of the observation's size already checked by the coordinator,
  ``header.frame_id`` its goal id. One that is not such a height map is kept as its reason (plan
  info ``bad_goal``).
- ``/defnet/fold_step`` std_msgs/Header, in [reliable, transient local, 1] (iim_coordinator): the
  step of the fold the coordinator is at (stamp) and the fold's goal id (``frame_id``; empty: no
  fold runs, and observations are not planned at all).
- ``/defnet/observation`` sensor_msgs/Image 32FC1, in [sensor data, newest only].
- ``/defnet/subgoal`` sensor_msgs/Image 32FC1, out [reliable, 10]: the plan's sub-goals, the next
  one to the goal, stacked top to bottom (n S rows of S: the first S rows are the next sub-goal),
  with the observation's header (stamp), only when a non-empty plan was made. All of them, because
  the FAM acts towards the first one the towel has not reached (DeFNetPolicy.act_on_plan).
- ``/defnet/plan_info`` diagnostic_msgs/DiagnosticArray, out [reliable, 10]: one per observation
  planned during a fold, ``header.stamp`` = the observation's, naming the goal id planned for and
  the fold step (format in :mod:`defnet_ros.graph_messages`); ``no_goal`` while the fold's goal
  has not arrived.
- ``/defnet/plan_image`` sensor_msgs/Image bgr8, out [sensor data]: current | sub-goal | goal.
- ``/defnet/action_info`` (fam_proposer), in [reliable, 10]: which sub-goal each action went
  towards. After an action (a non-zero fold step) a replan longer than the rest of that action's
  plan gives way to the rest (``keep_plan``, defnet_core.iim.kept_plan), as in run_iim.

Parameters: see config/nodes.yaml, section ``fpm_planner``; each is applied when set (``model_dir``,
``device``, ``seed`` and ``sharpen_subgoals_m`` reload the policy, refused with the reason when it
does not load, and swapped in at once between folds, else when the fold ends), but the config files,
which are read-only.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from defnet_core.lsr import NoPathError
from defnet_core.iim import empty_plan_detail, kept_plan
from defnet_core.policy import PolicyConfig, PolicyInputError, PlanResult
from defnet_ros.conversions import ImageFormatError, image_to_numpy, numpy_to_image
from defnet_ros.graph_messages import (ACTION_INFO_TOPIC, FOLD_GOAL_TOPIC, FOLD_STEP_TOPIC, GOAL_QOS, LATEST_SENSOR,
                                       OBSERVATION_TOPIC, PLAN_IMAGE_TOPIC, PLAN_INFO_TOPIC, RELIABLE, SUBGOAL_TOPIC,
                                       PlanInfo, PolicyLoader, action_info_index, bounded_put, goal_id_of,
                                       panels_image, stamp_ns)
from defnet_ros.params import apply_when_set, declare, set_attribute


class FpmPlanner(Node):
    def __init__(self, **node_kwargs):
        super().__init__("fpm_planner", **node_kwargs)
        seed = declare(self, "seed", 0, "seed of the draw among shortest paths", 0, 2**31 - 1)
        sharpen_m = declare(self, "sharpen_subgoals_m", PolicyConfig.sharpen_subgoals_m,
                            "FPM: a decoded sub-goal takes the observation's, else the goal's, height wherever it "
                            "lies within this of it (m; 0: as decoded)", 0.0, 0.049)
        self.loader = PolicyLoader(self, seed=seed, sharpen_subgoals_m=sharpen_m)
        self.policy = self.loader.policy
        self.pending_policy = None  # one reloaded during a fold: swapped in when the fold ends
        self.image_size = self.loader.workspace.image_size_px
        self.keep_plan = declare(self, "keep_plan", PolicyConfig.keep_plan,
                                 "IIM: after an action, a replan longer than the rest of its plan gives way to "
                                 "the rest")
        self.buffer_size = declare(self, "buffer_size", 10, "plans and action infos kept by stamp for the fold step",
                                   1, 1000)
        self.publish_plan_image = declare(self, "publish_plan_image", True, "publish /defnet/plan_image")
        self.goal = None              # (S, S) height map of the coordinator's latest fold goal
        self.goal_id = 0              # its goal id (0: none yet)
        self.goal_error = f"no goal received on {FOLD_GOAL_TOPIC}"
        self.plans: OrderedDict[int, PlanResult] = OrderedDict()  # the non-empty plans published, by stamp
        self.acted_on: OrderedDict[int, int] = OrderedDict()  # the sub-goal each action went towards, by stamp
        self.fold_step_ns = 0  # the coordinator's latest fold step: 0 at a fold's start, else the executed stamp
        self.fold_goal_id: int | None = None  # the running fold's goal id; None: no fold runs
        self.last_step: tuple[PlanResult, int] | None = None  # that step's plan and the sub-goal acted on
        self.frames_planned = 0
        self.frames_idle = 0  # observations that came while no fold ran (not planned)
        self.subgoal_pub = self.create_publisher(Image, SUBGOAL_TOPIC, RELIABLE)
        self.plan_info_pub = self.create_publisher(DiagnosticArray, PLAN_INFO_TOPIC, RELIABLE)
        self.plan_image_pub = self.create_publisher(Image, PLAN_IMAGE_TOPIC, qos_profile_sensor_data)
        self.create_subscription(Image, FOLD_GOAL_TOPIC, self.on_goal, GOAL_QOS)
        self.create_subscription(Image, OBSERVATION_TOPIC, self.on_observation, LATEST_SENSOR)
        self.create_subscription(Header, FOLD_STEP_TOPIC, self.on_fold_step, GOAL_QOS)
        self.create_subscription(DiagnosticArray, ACTION_INFO_TOPIC, self.on_action_info, RELIABLE)
        apply_when_set(self, {**self.loader.handlers(self.use_policy),
                              **{name: set_attribute(self, name) for name in ("keep_plan", "buffer_size",
                                                                               "publish_plan_image")}})
        self.get_logger().info(f"ready: roadmap of {len(self.policy.roadmap.node_latents)} nodes")

    def use_policy(self, policy) -> None:
        """A policy reloaded for a parameter set: at once between folds, else when the fold ends."""
        if self.fold_goal_id is None:
            self.policy = policy
        else:
            self.pending_policy = policy
            self.get_logger().info("the reloaded policy is used from the end of the running fold on")

    def on_goal(self, msg: Image) -> None:
        try:
            goal_id = goal_id_of(msg.header.frame_id)
            if goal_id is None:
                raise ValueError("a fold goal names its goal id in header.frame_id, got none")
        except ValueError as exc:
            self.get_logger().warning(f"fold goal dropped: {exc}")
            return
        self.goal_id = goal_id
        try:
            goal = image_to_numpy(msg, expected_encodings=("32FC1",))
            if goal.shape != (self.image_size, self.image_size) or not np.all(np.isfinite(goal)):
                raise ImageFormatError(f"a fold goal is a finite {self.image_size}x{self.image_size} height map, "
                                       f"got {msg.width}x{msg.height}")
            self.goal, self.goal_error = goal, ""
            self.get_logger().info(f"goal {goal_id}: {int(np.count_nonzero(goal > 0))} pixels above the table")
        except ImageFormatError as exc:
            self.goal, self.goal_error = None, f"fold goal {goal_id} refused: {exc}"
            self.get_logger().warning(self.goal_error)

    def on_action_info(self, msg: DiagnosticArray) -> None:
        try:
            bounded_put(self.acted_on, stamp_ns(msg.header.stamp), action_info_index(msg), self.buffer_size)
        except ValueError as exc:
            self.get_logger().warning(str(exc))

    def on_fold_step(self, msg: Header) -> None:
        try:
            self.fold_goal_id = goal_id_of(msg.frame_id)
        except ValueError as exc:
            self.get_logger().warning(f"fold step dropped: {exc}")
            return
        self.fold_step_ns = stamp_ns(msg.stamp)
        self.last_step = None
        if self.fold_goal_id is None:
            if self.pending_policy is not None:
                self.policy, self.pending_policy = self.pending_policy, None
            self.get_logger().info("no fold runs: resting")
            return
        if self.fold_step_ns:
            plan, index = self.plans.get(self.fold_step_ns), self.acted_on.get(self.fold_step_ns)
            if plan is None or index is None:
                missing = "plan" if plan is None else "action info"
                self.get_logger().warning(f"fold step {self.fold_step_ns}: no {missing} of that stamp kept; the next "
                                          "plans follow the replan")
            else:
                self.last_step = (plan, index)

    def on_observation(self, msg: Image) -> None:
        if self.fold_goal_id is None:  # no fold runs: nothing to plan for
            self.frames_idle += 1
            return
        info, subgoals, current = self.plan(msg)
        self.frames_planned += 1
        if subgoals is not None:
            self.subgoal_pub.publish(numpy_to_image(np.concatenate(subgoals), "32FC1", msg.header))
        self.plan_info_pub.publish(info.to_msg(msg.header))
        if self.publish_plan_image and current is not None:
            subgoal = None if subgoals is None else subgoals[0]
            picture = panels_image([("current", current), ("sub-goal", subgoal), ("goal", self.goal)])
            self.plan_image_pub.publish(numpy_to_image(picture, "bgr8", msg.header))

    def plan(self, msg: Image):
        """(PlanInfo, the plan's (n, S, S) sub-goals or None, the observation's height map or None)."""
        stamps = dict(goal_id=self.goal_id, fold_step_stamp_ns=self.fold_step_ns)
        if self.goal_id != self.fold_goal_id:
            return PlanInfo("no_goal", f"the fold's goal {self.fold_goal_id} has not arrived on {FOLD_GOAL_TOPIC} "
                                       f"(the latest is goal {self.goal_id})", **stamps), None, None
        if self.goal is None:
            return PlanInfo("bad_goal", self.goal_error, **stamps), None, None
        try:
            current = image_to_numpy(msg, expected_encodings=("32FC1",))
            plan = self.policy.plan(current, self.goal)
        except (ImageFormatError, PolicyInputError) as exc:
            return PlanInfo("bad_observation", f"observation refused: {exc}", **stamps), None, None
        except NoPathError as exc:
            return PlanInfo("no_path", str(exc), **stamps), None, current
        if self.keep_plan and self.last_step is not None:
            plan = kept_plan(*self.last_step, plan)
        meta = dict(steps_remaining=len(plan), n_shortest_paths=plan.n_shortest_paths, start_node=plan.start_node,
                    goal_node=plan.goal_node, goal_distance=plan.goal_distance, kept=plan.kept, **stamps)
        if plan.is_empty:
            return PlanInfo("plan_empty", empty_plan_detail(plan.start_node), **meta), None, current
        bounded_put(self.plans, stamp_ns(msg.header.stamp), plan, self.buffer_size)
        what = (f"the rest {plan.path} of fold step {self.fold_step_ns}'s plan, kept over a longer replan" if plan.kept
                else f"path {plan.path}, one of {plan.n_shortest_paths} shortest")
        return PlanInfo("planned", what, **meta), plan.subgoals, current


def main(args=None):
    rclpy.init(args=args)
    node = None
    try:  # (Ctrl-C while the model loads ends quietly too)
        node = FpmPlanner()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()

"""The whole graph on the simulated cell, driven from outside like a user would: the main job
(``defnet demo``), the graph benchmark (``defnet bench graph``) and the multi-process tests.

:class:`SimGraph` starts the six nodes of bringup (each in its own process, on a ROS domain of its
own, localhost only) and a client node that publishes goals on ``/defnet/goal_image``, calls
``/fold`` and watches the status, the step timings, the debug pictures and the true particles
(``/sim/particles``).
"""

from __future__ import annotations

import os
import random
import re
import time
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image, JointState, PointCloud2
from std_msgs.msg import Bool, Header, String
from std_srvs.srv import Trigger

from defnet_core.config import resolve_config_path
from defnet_ros.bringup import ProcessGroup, node_commands
from defnet_ros.conversions import numpy_to_image
from defnet_ros.graph_messages import (ACTION_TOPIC, DEBUG_IMAGE_TOPIC, FOLD_CANCEL_SERVICE, FOLD_SERVICE, GOAL_QOS,
                                       GOAL_TOPIC, OBSERVATION_TOPIC, PLAN_INFO_TOPIC, RELIABLE, STATUS_TOPIC,
                                       STEP_TIMING_TOPIC, SUBGOAL_TOPIC)
from defnet_ros.iim_coordinator import StepTiming
from defnet_ros.ur5_driver import GRIPPER_COMMAND_TOPIC, HOME_TOPIC, LATCHED, REQUEST_TOPIC, RESULT_TOPIC
from sim_bridge.ros_node import PARTICLES_TOPIC, cloud_to_particles

REPO = Path(__file__).resolve().parents[1]


def goal_status(status: str) -> tuple[int, bool] | None:
    """(goal id, taken) of the latest goal message a /defnet/status line ends with ("... [goal <id>
    set]" or "... [goal <id> refused: <why>]"), None before any goal."""
    match = re.search(r"\[goal (\d+) (set|refused: .*)\]$", status, re.DOTALL)
    return (int(match[1]), match[2] == "set") if match else None


def goal_set_id(status: str) -> int | None:
    """The id of the goal a /defnet/status line says the coordinator holds, None when it has none."""
    answer = goal_status(status)
    return answer[0] if answer is not None and answer[1] else None


class GraphError(RuntimeError):
    """A wait on the graph timed out or a node exited; the message ends with the graph's log tail."""


def graph_environment(domain_id: int) -> dict:
    """The nodes' environment: their own domain, discovery on this machine only, DDS over UDP (with
    Fast DDS's shared memory, a SIGKILLed subscriber of the 424 KB depth images was seen to stop
    sim_cloth's depth stream for every later subscriber), unbuffered output."""
    return {**os.environ, "ROS_DOMAIN_ID": str(domain_id), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
            "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4", "PYTHONUNBUFFERED": "1",
            "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
            "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}


class SimGraph:
    """The six nodes (``params``: bringup's NODE:NAME:=VALUE overrides) and a client node.
    ``log_path``: the file the nodes' output goes to (they write a lot)."""

    def __init__(self, model_dir, log_path: str | os.PathLike, grid: int | None = None, params: list[str] = (),
                 domain_id: int | None = None, stop_timeout_s: float = 10.0):
        # a domain of its own (0-101: the ids whose DDS ports stay clear of Linux's ephemeral range)
        self.domain_id = domain_id if domain_id is not None else random.Random().randint(1, 101)
        self.log_path = Path(log_path)
        self.log = open(self.log_path, "w")
        commands = node_commands(resolve_config_path("nodes.yaml"), model_dir, grid, params=list(params))
        self.group = ProcessGroup(commands, env=graph_environment(self.domain_id), out=self.log,
                                  stop_timeout_s=stop_timeout_s)
        self.group.start()

        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # read when the context starts
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=self.domain_id)
        self.node = rclpy.create_node("defnet_sim_client", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.particles: list[PointCloud2] = []
        self.requests: list[PoseArray] = []
        self.statuses: list[str] = []
        self.observations: list[Image] = []
        self.diagnostics: list[DiagnosticArray] = []
        self.plan_infos: list[DiagnosticArray] = []
        self.actions: list[PoseArray] = []
        self.subgoals: list[Image] = []
        self.joint_states: list[JointState] = []
        self.timings: list[StepTiming] = []
        self.debug_images: list[Image] = []
        self.homes: list[Header] = []  # the coordinator's /ur5_driver/home requests
        self.gripper_commands: list[bool] = []  # /pge50/command (true = close)
        sub = self.node.create_subscription
        sub(Header, HOME_TOPIC, self.homes.append, RELIABLE)
        sub(Bool, GRIPPER_COMMAND_TOPIC, lambda m: self.gripper_commands.append(m.data), RELIABLE)
        sub(DiagnosticArray, PLAN_INFO_TOPIC, self.plan_infos.append, RELIABLE)
        sub(PoseArray, ACTION_TOPIC, self.actions.append, RELIABLE)
        sub(PointCloud2, PARTICLES_TOPIC, self.particles.append, LATCHED)
        sub(PoseArray, REQUEST_TOPIC, self.requests.append, RELIABLE)
        sub(String, STATUS_TOPIC, lambda m: self.statuses.append(m.data), GOAL_QOS)
        sub(Image, OBSERVATION_TOPIC, self.observations.append, qos_profile_sensor_data)
        sub(DiagnosticArray, "/diagnostics", self.diagnostics.append, RELIABLE)
        sub(Image, SUBGOAL_TOPIC, self.subgoals.append, RELIABLE)
        sub(JointState, "/joint_states", self.joint_states.append, RELIABLE)
        sub(DiagnosticArray, STEP_TIMING_TOPIC, lambda m: self.timings.append(StepTiming.from_msg(m)), RELIABLE)
        sub(Image, DEBUG_IMAGE_TOPIC, self.debug_images.append, qos_profile_sensor_data)
        self.action_pub = self.node.create_publisher(PoseArray, ACTION_TOPIC, RELIABLE)
        self.goal_pub = self.node.create_publisher(Image, GOAL_TOPIC, GOAL_QOS)
        self.fold_client = self.node.create_client(Trigger, FOLD_SERVICE)
        self.cancel_client = self.node.create_client(Trigger, FOLD_CANCEL_SERVICE)
        self.reset_client = self.node.create_client(Trigger, "/sim_cloth/reset")

    # --- waiting ---------------------------------------------------------------------------------------
    def spin_until(self, condition, timeout_s: float, what: str, killed: str | None = None, on_spin=None) -> None:
        """Spin until ``condition()``; GraphError on a timeout or on a node that exited (but ``killed``).
        ``on_spin()`` is called after every spin (e.g. to print progress)."""
        deadline = time.monotonic() + timeout_s
        while not condition():
            dead = next(((n, p.returncode) for n, p in self.group.processes.items()
                         if n != killed and p.poll() is not None), None)
            if dead is not None:
                raise GraphError(f"{dead[0]} exited with {dead[1]} while waiting for {what}:\n{self.tail()}")
            if time.monotonic() > deadline:
                raise GraphError(f"timed out after {timeout_s} s waiting for {what}\n{self.tail()}")
            self.executor.spin_once(timeout_sec=0.05)
            if on_spin is not None:
                on_spin()

    def tail(self, chars: int = 6000) -> str:
        self.log.flush()
        return self.log_path.read_text()[-chars:]

    def ready(self) -> bool:
        """Every node is up: /fold served, the planner, proposer and driver publishing, the camera and
        the particles flowing, the driver's diagnostics OK."""
        driver_ok = any(s.name == "ur5_driver" and s.level == DiagnosticStatus.OK
                        for d in self.diagnostics for s in d.status)
        return (self.fold_client.service_is_ready() and self.node.count_publishers(PLAN_INFO_TOPIC) > 0
                and self.node.count_publishers(ACTION_TOPIC) > 0 and self.node.count_publishers(RESULT_TOPIC) > 0
                and bool(self.particles) and bool(self.observations) and bool(self.statuses) and driver_ok)

    def wait_ready(self, timeout_s: float) -> None:
        self.spin_until(self.ready, timeout_s, "the six nodes to come up")

    def wait_settled(self, timeout_s: float = 60.0) -> None:
        """Until two particle messages of different stamps are the same: the towel is at rest, so the
        simulator skips physics and its clock runs at wall speed (while the towel moves it runs as
        fast as the CPU allows, and node-clock timeouts pass in a fraction of their wall time)."""
        def settled():
            clouds = self.particles[-2:]
            return (len(clouds) == 2 and clouds[0].header.stamp != clouds[1].header.stamp
                    and bytes(clouds[0].data) == bytes(clouds[1].data))

        self.particles.clear()
        self.spin_until(settled, timeout_s, "the towel to settle")

    def fresh_particles(self, killed: str | None = None) -> np.ndarray:
        """(N, 3) true particle positions in base_link, from a message received after this call."""
        self.particles.clear()
        self.spin_until(lambda: self.particles, 10.0, "a ground-truth particle message", killed)
        return cloud_to_particles(self.particles[-1])

    # --- using it --------------------------------------------------------------------------------------
    def set_goal(self, height: np.ndarray, timeout_s: float = 10.0) -> None:
        """Publish a goal height map (32FC1) and wait until the coordinator took it."""
        goal = numpy_to_image(np.asarray(height, dtype=np.float32), "32FC1")
        goal.header.stamp = self.node.get_clock().now().to_msg()
        before = goal_set_id(self.statuses[-1]) if self.statuses else None
        self.goal_pub.publish(goal)
        self.spin_until(lambda: self.statuses and goal_set_id(self.statuses[-1]) not in (None, before), timeout_s,
                        "the coordinator to take the goal")

    def fold(self, timeout_s: float, on_spin=None) -> Trigger.Response:
        future = self.fold_client.call_async(Trigger.Request())
        self.spin_until(future.done, timeout_s, "the answer of /fold", on_spin=on_spin)
        return future.result()

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.group.shutdown()  # SIGINT by pid, SIGKILL after stop_timeout_s
        self.log.close()

"""What the DeFNet nodes (fpm_planner, fam_proposer, iim_coordinator) share: topic names, QoS, the
plan-info message, goal-image decoding and the debug pictures.

Plan info (the FPM's meta, DESIGN.md "ROS 2 graph"): the planner answers every observation on
``/defnet/plan_info`` with a diagnostic_msgs/DiagnosticArray whose ``header.stamp`` is the
observation's stamp, so the coordinator matches it with the observation it asked about, as the
driver's results are matched with their requests. It holds one DiagnosticStatus named
``fpm_planner/plan``: level OK when a plan was made (``outcome`` ``planned`` or ``plan_empty``),
ERROR otherwise (``no_goal``, ``bad_goal``, ``bad_observation``, ``no_path``), ``message`` says
why, and values ``outcome``, ``steps_remaining`` (sub-goals left, 0 for the empty plan),
``n_shortest_paths``, ``start_node``, ``goal_node``, ``goal_distance`` (L1 latent distance of the
goal to its node), ``goal_id`` (the coordinator's id of the goal it planned for, below),
``fold_step_stamp`` (the latest fold step the planner had, below) and ``kept`` (``true`` when the
plan is the rest of the last step's plan, kept over a longer replan: defnet_core.iim.kept_plan). A ``planned`` answer comes with a
sub-goals (stacked) on ``/defnet/subgoal`` of the same stamp, published before the plan info.

Fold goals: only the coordinator reads the user's ``/defnet/goal_image``; it checks it (GoalDecoder),
gives it a goal id of its own (an integer, new for every goal message) and, when a fold begins,
hands it to the planner on ``/defnet/fold_goal`` (sensor_msgs/Image 32FC1, the S x S height map,
``header.frame_id`` the goal id in decimal; reliable, transient local, depth 1). The planner plans
for that goal only, and every plan info names its id.

Fold steps: the coordinator publishes a std_msgs/Header on ``/defnet/fold_step`` (reliable, transient
local, depth 1) when a fold begins (stamp zero) and before each action (the stamp of the
observation that action was planned from), ``header.frame_id`` the fold's goal id; when the fold
ends, one with an empty ``frame_id``: no fold runs, and the planner (so the proposer too) rests.
The coordinator acts only on plan info naming the latest fold step and its goal id: the
planner's plan after an action is the IIM's replan of that step, which may keep the rest of the
plan the action came from (``keep_plan``). The proposer says which sub-goal each action went towards
on ``/defnet/action_info`` (DiagnosticArray, one status named ``fam_proposer/action``, values
``subgoal_index`` and ``subgoals``, the observation's stamp).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from defnet_core.config import default_model_dir
from defnet_core.perception import HeightMapper, KinectConfig, PerceptionInputError
from defnet_core.policy import DeFNetPolicy, PolicyConfig, PolicyInputError, check_goal_image
from defnet_core.workspace import WorkspaceConfig
from defnet_ros.conversions import ImageFormatError, image_to_numpy
from defnet_ros.params import declare

OBSERVATION_TOPIC = "/defnet/observation"
GOAL_TOPIC = "/defnet/goal_image"
FOLD_GOAL_TOPIC = "/defnet/fold_goal"
SUBGOAL_TOPIC = "/defnet/subgoal"
PLAN_INFO_TOPIC = "/defnet/plan_info"
PLAN_IMAGE_TOPIC = "/defnet/plan_image"
ACTION_TOPIC = "/defnet/action"
STATUS_TOPIC = "/defnet/status"
DEBUG_IMAGE_TOPIC = "/defnet/debug_image"
STEP_TIMING_TOPIC = "/defnet/step_timing"
FOLD_STEP_TOPIC = "/defnet/fold_step"
ACTION_INFO_TOPIC = "/defnet/action_info"
FOLD_SERVICE = "/fold"
FOLD_CANCEL_SERVICE = "/fold_cancel"
BASE_FRAME = "base_link"
PLAN_STATUS_NAME = "fpm_planner/plan"
ACTION_STATUS_NAME = "fam_proposer/action"

# DESIGN.md: the goal is reliable + transient local, depth 1 (a late subscriber still gets it); so is
# the fold step.
GOAL_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
# Sensor data (best effort, volatile: compatible with qos_profile_sensor_data publishers) keeping only
# the newest image: a node that falls behind works on the latest frame, never on a backlog.
LATEST_SENSOR = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                           reliability=qos_profile_sensor_data.reliability,
                           durability=qos_profile_sensor_data.durability)

PLAN_OUTCOMES = ("planned", "plan_empty", "no_goal", "bad_goal", "bad_observation", "no_path")


class GoalImageError(ValueError):
    """A goal image that cannot be a goal; the message names the encoding, size or value."""


def stamp_ns(stamp) -> int:
    """A builtin_interfaces/Time as integer nanoseconds (the key stamps are matched by)."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def goal_id_of(frame_id: str) -> int | None:
    """The goal id a /defnet/fold_goal image or /defnet/fold_step header names (None: no fold / no
    id; ValueError for a frame_id that is neither empty nor a positive integer)."""
    if frame_id == "":
        return None
    if not frame_id.isdigit() or int(frame_id) == 0:
        raise ValueError(f"a goal id is a positive integer in header.frame_id, got {frame_id!r}")
    return int(frame_id)


def bounded_put(buffer: OrderedDict, key, value, size: int) -> None:
    """``buffer[key] = value``, dropping the oldest entries beyond ``size`` (a buffer by stamp)."""
    buffer[key] = value
    while len(buffer) > size:
        buffer.popitem(last=False)


@dataclass(frozen=True)
class PlanInfo:
    outcome: str
    message: str
    steps_remaining: int = 0
    n_shortest_paths: int = 0
    start_node: int = -1
    goal_node: int = -1
    goal_distance: float = float("nan")
    goal_id: int = 0
    fold_step_stamp_ns: int = 0
    kept: bool = False

    def __post_init__(self):
        if self.outcome not in PLAN_OUTCOMES:
            raise ValueError(f"plan outcome {self.outcome!r} is not one of {PLAN_OUTCOMES}")

    @property
    def ok(self) -> bool:
        return self.outcome in ("planned", "plan_empty")

    def to_msg(self, header: Header) -> DiagnosticArray:
        values = {"outcome": self.outcome, "steps_remaining": str(self.steps_remaining),
                  "n_shortest_paths": str(self.n_shortest_paths), "start_node": str(self.start_node),
                  "goal_node": str(self.goal_node), "goal_distance": repr(self.goal_distance),
                  "goal_id": str(self.goal_id), "fold_step_stamp": str(self.fold_step_stamp_ns),
                  "kept": str(self.kept).lower()}
        status = DiagnosticStatus(level=DiagnosticStatus.OK if self.ok else DiagnosticStatus.ERROR,
                                  name=PLAN_STATUS_NAME, message=self.message, hardware_id="defnet",
                                  values=[KeyValue(key=k, value=v) for k, v in values.items()])
        return DiagnosticArray(header=header, status=[status])

    @classmethod
    def from_msg(cls, msg: DiagnosticArray) -> "PlanInfo":
        statuses = [s for s in msg.status if s.name == PLAN_STATUS_NAME]
        if len(statuses) != 1:
            raise ValueError(f"plan info carries one DiagnosticStatus named {PLAN_STATUS_NAME!r}, "
                             f"got {[s.name for s in msg.status]}")
        values = {kv.key: kv.value for kv in statuses[0].values}
        try:
            return cls(outcome=values["outcome"], message=statuses[0].message,
                       steps_remaining=int(values["steps_remaining"]), n_shortest_paths=int(values["n_shortest_paths"]),
                       start_node=int(values["start_node"]), goal_node=int(values["goal_node"]),
                       goal_distance=float(values["goal_distance"]), goal_id=int(values["goal_id"]),
                       fold_step_stamp_ns=int(values["fold_step_stamp"]), kept=_flag(values["kept"]))
        except (KeyError, ValueError) as exc:
            raise ValueError(f"malformed plan info values {values}: {exc}") from exc


def _flag(text: str) -> bool:
    if text not in ("true", "false"):
        raise ValueError(f"a flag is 'true' or 'false', got {text!r}")
    return text == "true"


def action_info_msg(header: Header, subgoal_index: int, subgoals: int) -> DiagnosticArray:
    """The proposer's /defnet/action_info: the action of ``header.stamp`` went towards sub-goal
    ``subgoal_index`` (0-based) of ``subgoals``."""
    status = DiagnosticStatus(level=DiagnosticStatus.OK, name=ACTION_STATUS_NAME, hardware_id="defnet",
                              message=f"towards sub-goal {subgoal_index + 1} of {subgoals}",
                              values=[KeyValue(key="subgoal_index", value=str(subgoal_index)),
                                      KeyValue(key="subgoals", value=str(subgoals))])
    return DiagnosticArray(header=header, status=[status])


def action_info_index(msg: DiagnosticArray) -> int:
    """The sub-goal index of an /defnet/action_info message (ValueError naming what is wrong)."""
    statuses = [s for s in msg.status if s.name == ACTION_STATUS_NAME]
    values = {kv.key: kv.value for kv in statuses[0].values} if len(statuses) == 1 else {}
    try:
        return int(values["subgoal_index"])
    except (KeyError, ValueError) as exc:
        raise ValueError(f"malformed action info {[s.name for s in msg.status]} {values}: {exc}") from exc


class GoalDecoder:
    """A ``/defnet/goal_image`` message -> the goal's (S, S) float32 height map, checked.

    Accepted (issue 6 point 2): a 32FC1 height map of the observation's size (metres above the table),
    or a Kinect depth image at the depth stream's size (16UC1 mm or 32FC1 m, kinect2_bridge's
    encodings), turned into a height map by the same HeightMapper as kinect_ingest. The height map
    then passes the policy's goal checks (finite, non-negative, some cloth, inside the workspace).
    """

    def __init__(self, workspace: WorkspaceConfig, kinect: KinectConfig):
        self.image_size = workspace.image_size_px
        self.depth_size = (kinect.depth.intrinsics.width, kinect.depth.intrinsics.height)
        self.mask_threshold_m = kinect.mask_threshold_m
        self.mapper = HeightMapper.from_config(kinect, workspace)

    def __call__(self, msg: Image) -> np.ndarray:
        size = (msg.width, msg.height)
        try:
            if size == (self.image_size, self.image_size):
                height = image_to_numpy(msg, expected_encodings=("32FC1",))
            elif size == self.depth_size:
                depth = image_to_numpy(msg, expected_encodings=("16UC1", "32FC1"))
                height = self.mapper(depth).height
            else:
                raise GoalImageError(
                    f"goal image is {msg.width}x{msg.height} ({msg.encoding}); expected a {self.image_size}x"
                    f"{self.image_size} 32FC1 height map or a {self.depth_size[0]}x{self.depth_size[1]} "
                    f"Kinect depth image (16UC1 mm or 32FC1 m)")
            return check_goal_image(height, self.image_size, self.mask_threshold_m)
        except (ImageFormatError, PerceptionInputError, PolicyInputError) as exc:
            raise GoalImageError(f"goal image refused: {exc}") from exc

    def mask(self, height: np.ndarray) -> np.ndarray:
        """Cloth pixels of a height map (the policy's rule: height above the cloth threshold)."""
        return height > self.mask_threshold_m


class PolicyLoader:
    """What both model nodes (fpm_planner, fam_proposer) declare and load: ``model_dir`` and
    ``device`` (reloaded when set), ``torch_threads`` (applied when set), ``workspace_file`` and
    ``camera_file`` (read-only); ``settings`` are the node's own PolicyConfig fields, declared by the
    node under the same names (the planner's seed and sub-goal sharpening, the proposer's place rule,
    flip averaging, the sub-goal skip and its threshold), reloaded when set as well.
    The IIM's stop on a short action is the coordinator's, so by default the policy here keeps every
    action (min_action_px 0).

    :meth:`handlers` are the parameter handlers (defnet_ros.params.apply_when_set): a set value
    loads the policy anew, refused with the reason when it does not load (a folder without the model
    files, an unknown device); the loaded policy goes to ``on_loaded``, which swaps it in between
    folds."""

    def __init__(self, node, **settings):
        self.node = node
        self.values = {"model_dir": declare(node, "model_dir", "", "model folder: vae.pt, flownet.pt, picknet.pt, "
                                            "lsr.npz ('': the shipped default model); set: reloaded between folds"),
                       "device": declare(node, "device", "cpu", "torch device, cpu or cuda[:N]; set: reloaded"),
                       **settings}
        # one thread by default: the graph runs six processes; torch's default of one thread per core
        # in each model node left its OpenMP threads competing with the simulator for the cores
        torch.set_num_threads(declare(node, "torch_threads", 1, "torch CPU threads for this node's inference",
                                      1, 64))
        workspace_file = declare(node, "workspace_file", "workspace.yaml", "workspace YAML (table pose, ROI)",
                                 read_only=True)
        camera_file = declare(node, "camera_file", "camera.yaml",
                              "camera YAML (depth intrinsics and mount for Kinect goals, cloth threshold)",
                              read_only=True)
        self.workspace, self.kinect = WorkspaceConfig.load(workspace_file), KinectConfig.load(camera_file)
        self.policy = self.load(self.values)

    def load(self, values: dict) -> DeFNetPolicy:
        model_dir = values["model_dir"] or default_model_dir()
        settings = {k: v for k, v in values.items() if k not in ("model_dir", "device")}
        config = PolicyConfig(**{"min_action_px": 0.0, **settings}, device=values["device"],
                              mask_threshold_m=self.kinect.mask_threshold_m)
        self.node.get_logger().info(f"model folder {model_dir}")
        return DeFNetPolicy.load(model_dir, config, self.workspace)

    def handlers(self, on_loaded) -> dict:
        def reload(name):
            def handler(value):
                values = {**self.values, name: value}
                try:
                    policy = self.load(values)
                except Exception as exc:  # noqa: BLE001 - whatever stops it loading refuses the value
                    return f"{value!r} refused, the policy does not load with it: {exc}"

                def apply():
                    self.values = values
                    on_loaded(policy)
                return apply
            return handler

        return {**{name: reload(name) for name in self.values},
                "torch_threads": lambda value: (lambda: torch.set_num_threads(value))}


def split_subgoals(stack: np.ndarray) -> np.ndarray:
    """/defnet/subgoal's image, the plan's sub-goals stacked top to bottom, as (n, S, S)."""
    rows, side = stack.shape
    if side == 0 or rows == 0 or rows % side:
        raise ImageFormatError(f"sub-goal image of {rows}x{side} px is not a stack of {side}x{side} sub-goals")
    return stack.reshape(rows // side, side, side)


# --- pictures ------------------------------------------------------------------------------------
PANEL_PX = 200  # each panel's side in the debug pictures


def height_panel(height: np.ndarray, title: str, vmax_m: float) -> np.ndarray:
    """One height map as a titled bgr8 panel (viridis, 0 .. vmax_m)."""
    scaled = np.clip(np.nan_to_num(height, nan=0.0) / vmax_m * 255.0, 0, 255).astype(np.uint8)
    panel = cv2.applyColorMap(scaled, cv2.COLORMAP_VIRIDIS)
    panel = cv2.resize(panel, (PANEL_PX, PANEL_PX), interpolation=cv2.INTER_NEAREST)
    cv2.putText(panel, title, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    return panel


def panels_image(heights: list[tuple[str, np.ndarray | None]], arrow_uv=None) -> np.ndarray:
    """Height maps side by side (None: a blank panel), one shared colour scale; ``arrow_uv`` =
    (pick_uv, place_uv) in the height maps' pixels, drawn on the first panel."""
    present = [h for _, h in heights if h is not None]
    vmax = max(0.02, max((float(np.max(h)) for h in present), default=0.0))
    panels = []
    for i, (title, height) in enumerate(heights):
        panel = (height_panel(height, title, vmax) if height is not None
                 else height_panel(np.zeros((PANEL_PX, PANEL_PX), np.float32), f"{title}: none", vmax))
        if i == 0 and arrow_uv is not None and height is not None:
            scale = PANEL_PX / height.shape[1]
            pick, place = (tuple(int(round(c * scale)) for c in uv) for uv in arrow_uv)
            cv2.arrowedLine(panel, pick, place, (0, 0, 255), 2, cv2.LINE_AA, tipLength=0.2)
        panels.append(panel)
    return np.ascontiguousarray(np.concatenate(panels, axis=1))

"""The UR5 + PGE-50-26 robot without ROS: kinematics, trajectories, safety, back ends, gripper.

Every pose is in the UR5's ``base_link`` frame unless a name says otherwise (see kinematics.py).
"""

from defnet_core.robot.backends import MotionBackend, RtdeServoBackend, TrajectoryTopicBackend
from defnet_core.robot.config import RobotConfig, UR_JOINT_NAMES
from defnet_core.robot.errors import (EmergencyStopped, ExecutionError, ExecutionTimeout, GripperError, IkError,
                                      SafetyError)
from defnet_core.robot.gripper import Gripper, GripState, Pge50Gripper, TopicGripper
from defnet_core.robot.kinematics import (Ur5Kinematics, base_link_to_rtde_base, grasp_rotation, rtde_base_to_base_link,
                                          rtde_pose_vector)
from defnet_core.robot.pick_place import (ExecutionResult, GripperStep, Outcome, PickPlaceExecutor, PickPlacePlan,
                                          PickPlacePlanner, TrajectoryStep, to_base_link)
from defnet_core.robot.safety import EmergencyStop, SafetyChecker
from defnet_core.robot.trajectory import JointTrajectory, TrajectoryPlanner

__all__ = [
    "EmergencyStop", "EmergencyStopped", "ExecutionError", "ExecutionResult", "ExecutionTimeout", "GripState",
    "Gripper", "GripperError", "GripperStep", "IkError", "JointTrajectory", "MotionBackend", "Outcome",
    "Pge50Gripper", "PickPlaceExecutor", "PickPlacePlan", "PickPlacePlanner", "RobotConfig", "RtdeServoBackend",
    "SafetyChecker", "SafetyError", "TopicGripper", "TrajectoryPlanner", "TrajectoryStep", "TrajectoryTopicBackend",
    "UR_JOINT_NAMES", "Ur5Kinematics", "base_link_to_rtde_base", "grasp_rotation", "rtde_base_to_base_link", "rtde_pose_vector",
    "to_base_link",
]

"""Robot figures: IK success and time, pick-and-place planning time and robot time.

``bench_robot`` uses the shipped config/robot.yaml and config/workspace.yaml. Targets are random
top-down TCP poses over the workspace ROI, as the policy asks for them: x, y uniform over the ROI,
height 0.005-0.30 m over the table, any yaw; IK is seeded from the home joints, as every
pick-and-place's first IK is. Times are wall-clock on this machine (one thread): figures, not tests.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np

from defnet_core.robot.config import RobotConfig
from defnet_core.robot.errors import SafetyError
from defnet_core.robot.kinematics import pose_from, top_down_rotation
from defnet_core.robot.pick_place import PickPlacePlanner
from defnet_core.workspace import WorkspaceConfig

# One pick-and-place per this many IK targets (planning costs ~1000x one IK).
_IK_TARGETS_PER_PICK_PLACE = 50


def _random_table_points(rng, count: int, half_side: float, heights) -> np.ndarray:
    xy = rng.uniform(-half_side, half_side, size=(count, 2))
    return np.column_stack([xy, rng.uniform(*heights, size=count)])


def bench_robot(n: int = 1000, seed: int = 0) -> dict:
    """IK over ``n`` random top-down targets and pick-and-place planning over ``n / 50`` random folds."""
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"n must be a positive int, got {n!r}")
    config = RobotConfig.load()
    workspace = WorkspaceConfig.load()
    planner = PickPlacePlanner(config, workspace)
    kinematics = planner.kinematics
    home = np.asarray(config.motion.home_joints)
    rng = np.random.default_rng(seed)
    half_side = workspace.roi_side_m / 2

    targets = workspace.table_to_base(_random_table_points(rng, n, half_side, (0.005, 0.30)))
    yaws = rng.uniform(-math.pi, math.pi, size=n)
    ik_times, ik_solved, worst_error = [], 0, 0.0
    for position, yaw in zip(targets, yaws):
        target = pose_from(top_down_rotation([math.cos(yaw), math.sin(yaw)]), position)
        started = time.perf_counter()
        try:
            q = kinematics.ik(target, home, half_turn_symmetric=True)
        except SafetyError:
            ik_times.append(time.perf_counter() - started)
            continue
        ik_times.append(time.perf_counter() - started)
        ik_solved += 1
        worst_error = max(worst_error, float(np.linalg.norm(kinematics.fk(q)[:3, 3] - position)))

    folds = max(1, n // _IK_TARGETS_PER_PICK_PLACE)
    plan_times, robot_times, refused = [], [], []
    while len(plan_times) + len(refused) < folds:
        grasp, place = _random_table_points(rng, 2, half_side, (0.01, 0.01))
        if not 0.05 <= np.linalg.norm(place[:2] - grasp[:2]) <= 0.30:  # the policy's fold lengths
            continue
        started = time.perf_counter()
        try:
            plan = planner.plan(grasp, place, home, frame="table")
        except SafetyError as exc:
            refused.append(str(exc))
            continue
        plan_times.append(time.perf_counter() - started)
        robot_times.append(plan.robot_time_s)

    return {
        "ik_targets": n,
        "ik_success_rate": ik_solved / n,
        "ik_median_ms": 1e3 * float(np.median(ik_times)),
        "ik_p99_ms": 1e3 * float(np.percentile(ik_times, 99)),
        "ik_worst_position_error_m": worst_error,
        "pick_place_plans": folds,
        "pick_place_refused": len(refused),
        "pick_place_plan_median_ms": 1e3 * float(np.median(plan_times)) if plan_times else float("nan"),
        "pick_place_robot_time_median_s": float(np.median(robot_times)) if robot_times else float("nan"),
        "pick_place_robot_time_max_s": float(np.max(robot_times)) if robot_times else float("nan"),
        "sample_rate_hz": config.motion.sample_rate_hz,
        "cartesian_speed_m_s": config.motion.cartesian_speed_m_s,
        "transit_velocity_fraction": config.motion.transit_velocity_fraction,
    }


if __name__ == "__main__":
    print(json.dumps(bench_robot(), indent=2))

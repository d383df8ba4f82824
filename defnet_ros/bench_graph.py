"""``defnet bench graph``: a 1-fold and a 2-fold goal through the whole graph on the simulated cell
(issue 6, item 9), each a fresh graph (defnet_ros.demo.run_demo; start-up not counted).

Per goal: the /fold wall time and, from the coordinator's /defnet/step_timing, the shares of the
steps' wall time spent in the arm's motion (the simulator: arm, gripper and cloth), waiting for a
fresh camera frame after the arm is home (settling and the camera's rate: the simulator too), and in
planning + messaging (the planner, the proposer and their messages, plus the coordinator's own
time), and the per-step planning latency at the coordinator (a frame's arrival to its action's).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from defnet_ros.demo import run_demo

GOALS = ("corner_in", "opposite_corners_in")  # tiers 1 and 2 of config/goals.yaml


def step_shares(steps: list[dict]) -> dict:
    """Shares of the summed step wall time: motion, fresh frame, planning + messaging (the rest)."""
    total = sum(s["step_s"] for s in steps)
    motion = sum(s["motion_s"] for s in steps)
    frame = sum(s["observation_s"] for s in steps)
    return {"steps_wall_s": total, "motion_share": motion / total, "fresh_frame_share": frame / total,
            "planning_messaging_share": (total - motion - frame) / total}


def bench_graph(model_dir, goals=GOALS, seed: int = 1, grid: int | None = None, out_dir="out/bench-graph",
                say=print) -> dict:
    figures = {}
    for goal in goals:
        run = run_demo(model_dir, goal, seed=seed, grid=grid, out_dir=Path(out_dir) / goal, say=lambda *_: None)
        planning = [s["planning_s"] for s in run["steps"]]
        figures[goal] = {
            "tier": run["tier"], "grid": run["grid"], "success": run["success"], "answer": run["answer"],
            "fold_wall_s": round(run["fold_wall_s"], 2), "steps": len(run["steps"]),
            "error_mm": round(run["error_after_mm"], 1),
            **({k: round(v, 4) for k, v in step_shares(run["steps"]).items()} if run["steps"] else {}),
            "planning_latency_s_median": round(float(np.median(planning)), 4) if planning else None,
            "planning_latency_s_max": round(float(np.max(planning)), 4) if planning else None,
        }
        say(f"{goal}: {figures[goal]}")
    return figures


def main(argv=None) -> int:
    """``defnet bench graph`` = ``python -m defnet_ros.bench_graph`` (see demo.main)."""
    from defnet_core.config import default_model_dir

    parser = argparse.ArgumentParser(prog="defnet bench graph", description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default=None, help="model folder (default: the shipped models/default)")
    parser.add_argument("--grid", type=int, default=None, help="cloth vertices per side (default: config/sim.yaml)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = parser.parse_args(argv)
    figures = bench_graph(args.model or default_model_dir(), seed=args.seed, grid=args.grid,
                          say=(lambda *_: None) if args.json else print)
    if args.json:
        print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The simulator benchmark behind ``defnet bench sim``: wall time and quality of pick-and-place folds.

Each action starts from a fresh flat towel (``reset(seed + i)``) and is one of the one-fold goals of
the goal library, so the fold error is measured against the ideal mirrored fold
(:func:`sim_bridge.fold_geometry.ideal_mirrored_fold`). Timings are wall seconds on one core (MuJoCo
steps single-threaded); the machine's load shows in them, so compare figures of one run. The CPU
seconds of this process beside them show how much of the wall time was the load of others.
"""

from __future__ import annotations

import dataclasses
import statistics
import time

import numpy as np

from defnet_core.workspace import WorkspaceConfig
from sim_bridge.cloth import ClothSim, SimConfig
from sim_bridge.fold_geometry import ideal_mirrored_fold, pass_through_fraction

# one-fold primitives in cloth-normalised (s, t) (goals.yaml's convention): pick, place
FOLDS = {
    "corner": ((1.0, 1.0), (0.5, 0.5)),    # one corner onto the centre
    "diagonal": ((1.0, 1.0), (0.0, 0.0)),  # one corner onto the opposite corner
}


def bench_sim(grid: int = 25, n_actions: int = 6, seed: int = 0, config: SimConfig | None = None,
              workspace: WorkspaceConfig | None = None) -> dict:
    """Run ``n_actions`` pick-and-place folds (alternating corner and diagonal) on a ``grid`` x
    ``grid`` towel and return the figures as a JSON-ready dict."""
    if not isinstance(grid, int) or isinstance(grid, bool) or not 3 <= grid <= 64:
        raise ValueError(f"grid must be an int in [3, 64], got {grid!r}")
    if not isinstance(n_actions, int) or isinstance(n_actions, bool) or n_actions < 2:
        raise ValueError(f"n_actions must be an int >= 2 (one corner and one diagonal fold), got {n_actions!r}")
    config = config if config is not None else SimConfig.load()
    config = dataclasses.replace(config, cloth=dataclasses.replace(config.cloth, vertices_x=grid, vertices_y=grid))
    sim = ClothSim(config, workspace, seed=seed)
    layer = config.cloth.layer_height_m

    wall, cpu, sim_seconds, steps, pass_through = [], [], [], [], []
    errors_mm = {name: [] for name in FOLDS}
    names = list(FOLDS)
    for i in range(n_actions):
        name = names[i % len(names)]
        pick_st, place_st = FOLDS[name]
        sim.reset(seed + i)
        spacing = min(sim.side_m) / (grid - 1)   # the towel's size is drawn per reset
        flat = sim.particles_table()
        pick, place = sim.start_pose_xy(pick_st), sim.start_pose_xy(place_st)
        started, started_cpu = time.perf_counter(), time.process_time()
        result = sim.pick_and_place(pick, place)
        wall.append(time.perf_counter() - started)
        cpu.append(time.process_time() - started_cpu)
        sim_seconds.append(result.sim_seconds)
        steps.append(result.steps)
        after = sim.particles_table()
        ideal = ideal_mirrored_fold(flat, pick, place, layer)
        errors_mm[name].append(1e3 * float(np.linalg.norm(after - ideal, axis=1).mean()))
        pass_through.append(pass_through_fraction(flat, after, layer, neighbour_radius=spacing / 2))
    return {
        "grid": grid,
        "n_actions": n_actions,
        "timestep_s": config.physics.timestep_s,
        "seconds_per_action_median": statistics.median(wall),
        "seconds_per_action_max": max(wall),
        "cpu_seconds_per_action_median": statistics.median(cpu),
        "sim_seconds_per_action": statistics.mean(sim_seconds),
        "steps_per_action": statistics.mean(steps),
        "realtime_factor": sum(sim_seconds) / sum(wall),
        "pass_through_fraction": max(pass_through),
        "corner_fold_error_mm": statistics.mean(errors_mm["corner"]),
        "diagonal_fold_error_mm": statistics.mean(errors_mm["diagonal"]),
    }


def bench_observation(n_frames: int = 20, grid: int = 25, seed: int = 0) -> dict:
    """Cost of one observation of the simulated cell: the Kinect's depth render (with noise), its
    colour render, and the height map made from the depth (the same code as for the real Kinect)."""
    from sim_bridge.cell import SimCell
    from sim_bridge.oracle import sim_config_for

    cell = SimCell(sim_config_for(grid), seed=seed)
    try:
        timings = {"depth_render_ms": [], "color_render_ms": [], "height_map_ms": []}
        for _ in range(n_frames):
            started = time.perf_counter()
            depth = cell.kinect.render_depth()
            timings["depth_render_ms"].append(1e3 * (time.perf_counter() - started))
            started = time.perf_counter()
            cell.kinect.render_color()
            timings["color_render_ms"].append(1e3 * (time.perf_counter() - started))
            started = time.perf_counter()
            cell.height_mapper(depth)
            timings["height_map_ms"].append(1e3 * (time.perf_counter() - started))
    finally:
        cell.close()
    return {f"{name}_median": statistics.median(values) for name, values in timings.items()}

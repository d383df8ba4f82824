"""The paper's evaluation metrics: mean particle distance error (simulation) and mask IoU (real robot).

Paper, Sec. "Experiments": "Mean Particle Distance Error, computed for each fabric particle position
coordinates between the achieved and goal fabric configuration" (Tables 1 and 3, in mm), and on the
real robot "the mean Intersection-over-Union (MIoU) calculated from the generated fabric masks"
(Table 2).
"""

from __future__ import annotations

import numpy as np


class MetricInputError(ValueError):
    """Arrays handed to a metric are unusable; the message names which and why."""


def _particles(name: str, value) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3 or array.shape[0] == 0:
        raise MetricInputError(f"{name} must be an (N, 3) array of particle positions with N >= 1, "
                               f"got shape {array.shape}")
    bad = ~np.all(np.isfinite(array), axis=1)
    if bad.any():
        raise MetricInputError(f"{name} has non-finite positions at particle(s) {np.flatnonzero(bad)[:10].tolist()}")
    return array


def mean_particle_distance_mm(achieved, goal) -> float:
    """Mean over particles of the Euclidean distance between achieved and goal positions, in mm.

    Both are (N, 3) metres with particle i the same cloth particle in both (the simulator's order).
    """
    achieved = _particles("achieved", achieved)
    goal = _particles("goal", goal)
    if achieved.shape != goal.shape:
        raise MetricInputError(f"achieved and goal must hold the same particles, "
                               f"got shapes {achieved.shape} and {goal.shape}")
    return float(np.linalg.norm(achieved - goal, axis=1).mean() * 1000.0)


def _mask(name: str, value) -> np.ndarray:
    array = np.asarray(value)
    if array.ndim != 2:
        raise MetricInputError(f"{name} must be a 2-D mask, got shape {array.shape}")
    if array.dtype == np.bool_:
        return array
    if array.dtype == np.uint8 and np.all((array == 0) | (array == 255)):
        return array == 255
    raise MetricInputError(f"{name} must be bool or uint8 0/255 (mono8), got dtype {array.dtype} "
                           f"with values {np.unique(array)[:10].tolist()}")


def mask_iou(mask_a, mask_b) -> float:
    """|A and B| / |A or B| of two same-shape masks (bool, or uint8 0/255 as the observation mask).

    Two empty masks are the same (empty) configuration, so their IoU is 1.0: a goal with no cloth in
    view is met exactly by a state with no cloth in view, and never by one with cloth.
    """
    a = _mask("mask_a", mask_a)
    b = _mask("mask_b", mask_b)
    if a.shape != b.shape:
        raise MetricInputError(f"masks must have the same shape, got {a.shape} and {b.shape}")
    union = np.count_nonzero(a | b)
    if union == 0:
        return 1.0
    return np.count_nonzero(a & b) / union

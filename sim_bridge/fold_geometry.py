"""The ideal one-fold result and the layering check a simulated fold is measured against.

A single-arm fold that puts material point ``pick`` onto ``place`` ideally mirrors the part of the
flat towel on the pick side of the perpendicular bisector of pick -> place across that bisector (the
fold line) and lays it one layer higher; the rest does not move.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


class FoldGeometryError(ValueError):
    """Bad input to the fold geometry (wrong shape, NaN, coincident pick and place)."""


def _points(value, name: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3 or not np.all(np.isfinite(array)):
        raise FoldGeometryError(f"{name} must be a finite (N, 3) array, got shape {array.shape}")
    return array


def _xy(value, name: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (2,) or not np.all(np.isfinite(array)):
        raise FoldGeometryError(f"{name} must be two finite numbers, got {value!r}")
    return array


def ideal_mirrored_fold(flat_particles_table, pick_xy, place_xy, layer_height: float) -> np.ndarray:
    """(N, 3) particles after the ideal fold of ``flat_particles_table`` (N, 3, table frame).

    Particles strictly on the pick side of the fold line are reflected across it (pick lands on
    place) and raised by ``layer_height``; the others are unchanged.
    """
    particles = _points(flat_particles_table, "flat_particles_table")
    pick, place = _xy(pick_xy, "pick_xy"), _xy(place_xy, "place_xy")
    if not np.isfinite(layer_height) or layer_height < 0:
        raise FoldGeometryError(f"layer_height must be a finite number >= 0, got {layer_height!r}")
    length = np.linalg.norm(place - pick)
    if length < 1e-9:
        raise FoldGeometryError(f"pick_xy {pick.tolist()} and place_xy {place.tolist()} coincide: no fold line")
    direction = (place - pick) / length
    # signed distance from the fold line, negative on the pick side
    distance = (particles[:, :2] - (pick + place) / 2) @ direction
    folded = particles.copy()
    flap = distance < 0
    folded[flap, :2] -= 2 * distance[flap, None] * direction
    folded[flap, 2] += layer_height
    return folded


def pass_through_fraction(before, after, layer_height: float, moved_threshold: float = 0.02,
                          neighbour_radius: float = 0.006) -> float:
    """Share of moved particles that end below the layer they should rest on.

    A particle moved when its displacement exceeds ``moved_threshold``. A fold lays what moved on
    top of what did not: a moved particle resting on the lower layer lies a layer above the highest
    unmoved particle within ``neighbour_radius`` of it in xy, one at the crease's bend part of a
    layer above. A moved particle less than a quarter layer above (level with or below it) went
    through the cloth. 0.0 when nothing moved.
    """
    before, after = _points(before, "before"), _points(after, "after")
    if before.shape != after.shape:
        raise FoldGeometryError(f"before {before.shape} and after {after.shape} must have the same shape")
    for name, value in (("layer_height", layer_height), ("moved_threshold", moved_threshold),
                        ("neighbour_radius", neighbour_radius)):
        if not np.isfinite(value) or value <= 0:
            raise FoldGeometryError(f"{name} must be a finite number > 0, got {value!r}")
    moved = np.linalg.norm(after - before, axis=1) > moved_threshold
    if not np.any(moved):
        return 0.0
    unmoved = after[~moved]
    if len(unmoved) == 0:
        return 0.0
    tree = cKDTree(unmoved[:, :2])
    passed = 0
    for point, neighbours in zip(after[moved], tree.query_ball_point(after[moved, :2], neighbour_radius)):
        if neighbours and point[2] < unmoved[neighbours, 2].max() + layer_height / 4:
            passed += 1
    return passed / int(moved.sum())

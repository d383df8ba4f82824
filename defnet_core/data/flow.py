"""Ground-truth optical flow of a pick-and-place, from the cloth's particles.

REFERENCE.md (FabricFlowNet): project the particles to pixels before and after the action, drop the
occluded ones (the surface seen at the particle's pixel lies more than 5 mm above the particle: it is
not on the top layer), and put flow = post - pre at each visible particle's pre-action pixel; the
loss mask is 1 where a visible particle sits.

Our observation is an orthographic height map over the workspace ROI, so projecting a particle is
``WorkspaceConfig.table_to_pixel`` of its table-frame (x, y), and its height is its table-frame z.

Dense flow on the cloth (our choice, ``cloth_mask`` given). A 25x25 particle grid over a 0.30 m towel
at 2.5 mm/px puts one particle every ~5 px, so the particle-only flow labels ~4 % of the ~120x120
cloth pixels. We interpolate the visible particles' flow onto every cloth pixel instead:

- linearly (barycentric, over a Delaunay triangulation of the visible particles' pre-action pixels),
  which is exact for flow that is affine over a layer: a translation, a rotation, the reflection of a
  flap folded about a straight crease;
- by the nearest visible particle where a pixel lies outside the triangulation, or where its three
  nearest visible particles differ in height by more than the occlusion tolerance: it lies where two
  layers meet (a flap's edge lying on the layer below), whose motions differ, and blending them would
  be wrong for both;
- only for cloth pixels within one particle spacing (median nearest-neighbour distance of the visible
  particles, in pixels) of a visible particle; other cloth pixels keep no label (mask 0).

The returned mask marks the pixels whose flow is known: the visible particles' pixels (sparse mode)
or the cloth pixels that received a label (dense mode).
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import LinearNDInterpolator
from scipy.spatial import Delaunay, cKDTree

from defnet_core.workspace import WorkspaceConfig


class FlowInputError(ValueError):
    """An input of the ground-truth flow has the wrong shape or holds NaN/inf."""


def _checked(name: str, value, shape: tuple) -> np.ndarray:
    array = np.asarray(value)
    if array.ndim != len(shape) or any(s is not None and a != s for a, s in zip(array.shape, shape)):
        wanted = "x".join("N" if s is None else str(s) for s in shape)
        raise FlowInputError(f"{name} must have shape {wanted}, got {array.shape}")
    if array.dtype.kind not in "fiub":
        raise FlowInputError(f"{name} must be numeric, got dtype {array.dtype}")
    if array.dtype.kind == "f" and not np.all(np.isfinite(array)):
        raise FlowInputError(f"{name} holds NaN or inf at {np.argwhere(~np.isfinite(array))[0].tolist()}")
    return array


def visible_particles(particles: np.ndarray, height_map: np.ndarray, workspace: WorkspaceConfig,
                      occlusion_tol: float = 0.005) -> tuple[np.ndarray, np.ndarray]:
    """Which particles are seen from above, and their pixel (u, v) (float) in the height map.

    A particle is visible when its pixel (rounded) lies inside the image and the height map there is
    at most ``occlusion_tol`` metres above the particle. The tolerance must exceed the particle's
    radius (the rendered surface lies a radius above the particle's centre) and the sensor noise.
    """
    uv = workspace.table_to_pixel(particles[:, :2])
    pixel = np.rint(uv).astype(np.int64)
    size = workspace.image_size_px
    inside = np.all((pixel >= 0) & (pixel < size), axis=1)
    visible = np.zeros(len(particles), dtype=bool)
    u, v = pixel[inside, 0], pixel[inside, 1]
    visible[inside] = height_map[v, u] - particles[inside, 2] <= occlusion_tol
    return visible, uv


def ground_truth_flow(particles_before, particles_after, height_map_before, workspace: WorkspaceConfig,
                      occlusion_tol: float = 0.005, cloth_mask=None) -> tuple[np.ndarray, np.ndarray]:
    """Flow (H, W, 2) float32 in pixels (du, dv) and its mask (H, W) bool; see the module docstring.

    particles_before/after: (N, 3) table-frame positions of the same particles before and after the
    action. height_map_before: (H, W) metres above the table, the observation before the action.
    cloth_mask: (H, W) cloth pixels of that observation; when given the flow is interpolated onto
    them (dense mode), otherwise it is only stored at the visible particles' pixels (FabricFlowNet).
    """
    size = workspace.image_size_px
    before = _checked("particles_before", particles_before, (None, 3)).astype(np.float64)
    after = _checked("particles_after", particles_after, (len(before), 3)).astype(np.float64)
    height_map = _checked("height_map_before", height_map_before, (size, size)).astype(np.float64)
    if not occlusion_tol > 0:
        raise FlowInputError(f"occlusion_tol must be > 0 m, got {occlusion_tol!r}")

    visible, uv_before = visible_particles(before, height_map, workspace, occlusion_tol)
    uv_before = uv_before[visible]
    particle_flow = workspace.table_to_pixel(after[visible, :2]) - uv_before

    flow = np.zeros((size, size, 2), dtype=np.float32)
    mask = np.zeros((size, size), dtype=bool)
    if cloth_mask is None or len(uv_before) < 4:
        # FabricFlowNet's labels (also the fallback when too few particles are seen to interpolate).
        u, v = np.rint(uv_before).astype(np.int64).T
        flow[v, u] = particle_flow
        mask[v, u] = True
        return flow, mask

    cloth = _checked("cloth_mask", cloth_mask, (size, size)).astype(bool)
    rows, cols = np.nonzero(cloth)
    targets = np.column_stack([cols, rows]).astype(np.float64)
    values, known = _interpolate(uv_before, particle_flow, before[visible, 2], targets, occlusion_tol)
    flow[rows[known], cols[known]] = values[known]
    mask[rows[known], cols[known]] = True
    return flow, mask


def _interpolate(points: np.ndarray, values: np.ndarray, heights: np.ndarray, targets: np.ndarray,
                 layer_tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Values at ``targets`` from scattered ``points`` (see the module docstring) and which are known."""
    tree = cKDTree(points)
    spacing = np.median(tree.query(points, k=2)[0][:, 1])
    distance, nearest = tree.query(targets, k=3)
    known = distance[:, 0] <= spacing
    result = values[nearest[:, 0]]
    # "QJ" joggles the input so that degenerate layouts (co-circular grid points, a crumpled line)
    # still triangulate; outside the triangulation the interpolator gives NaN.
    linear = LinearNDInterpolator(Delaunay(points, qhull_options="QJ"), values)(targets)
    one_layer = np.ptp(heights[nearest], axis=1) <= layer_tol
    use_linear = one_layer & np.isfinite(linear[:, 0])
    result[use_linear] = linear[use_linear]
    return result, known

import numpy as np
import pytest

from defnet_core.data.flow import FlowInputError, ground_truth_flow, visible_particles


def test_translation_by_10_px_gives_10_px_everywhere_on_the_mask(cloth):
    before = cloth.grid_particles()
    after = before + [10 * 0.0025, -4 * 0.0025, 0.0]  # +10 px in u, +4 px in v (table -y)
    heights = cloth.height_map(before)

    flow, mask = ground_truth_flow(before, after, heights, cloth.workspace)
    assert mask.sum() == 625  # one pixel per particle, all visible on a flat cloth
    assert mask[100, 100] and mask[100 + 60, 100 - 60] and not mask[101, 100]
    np.testing.assert_allclose(flow[mask], np.tile([10.0, 4.0], (625, 1)), atol=1e-6)
    assert np.all(flow[~mask] == 0)

    cloth_pixels = cloth.cloth_mask(heights)
    dense, dense_mask = ground_truth_flow(before, after, heights, cloth.workspace, cloth_mask=cloth_pixels)
    assert cloth_pixels.sum() == 125 * 125
    np.testing.assert_array_equal(dense_mask, cloth_pixels)  # every cloth pixel is within 1 spacing
    np.testing.assert_allclose(dense[dense_mask], np.tile([10.0, 4.0], (125 * 125, 1)), atol=1e-5)
    assert np.all(dense[~dense_mask] == 0)


def folded_in_half(cloth):
    """The grid's right half (columns 13..24) folded over onto the left half (columns 11..0); the
    crease is column 12. Returns the folded particles (z of the flap: one particle diameter up)."""
    flat = cloth.grid_particles()
    folded = flat.copy()
    column = np.tile(np.arange(25), 25)
    flap = column > 12
    crease_x = flat[12, 0]
    folded[flap, 0] = 2 * crease_x - flat[flap, 0]
    folded[flap, 2] += 2 * cloth.radius
    return flat, folded, column


def test_fold_drops_the_occluded_layer(cloth):
    flat, folded, column = folded_in_half(cloth)
    heights = cloth.height_map(folded)
    visible, _ = visible_particles(folded, heights, cloth.workspace, 0.005)
    # the flap (12 columns) and the crease column are seen; the 12 columns under the flap are not
    np.testing.assert_array_equal(visible, column >= 12)

    # unfolding: the flap goes back, the rest stays. The particles are passed in reverse order, so
    # that a hidden particle would overwrite the flap's label at their shared pixel if it were kept.
    flow, mask = ground_truth_flow(folded[::-1], flat[::-1], heights, cloth.workspace)
    assert mask.sum() == 13 * 25
    # pixel (u=95, v=100) holds bottom particle column 11 (flow 0, hidden) and flap column 13, which
    # goes from u=95 back to u=105: the label is the flap's +10 px, not the hidden layer's 0
    np.testing.assert_allclose(flow[100, 95], [10.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(flow[100, 100], [0.0, 0.0], atol=1e-6)  # the crease does not move
    np.testing.assert_allclose(flow[100, 40], [120.0, 0.0], atol=1e-6)  # far edge: 2 x 60 px
    assert not mask[100, 105]  # the flap's old place on the right is bare table now

    # dense: the unfold is a reflection of the flap, affine, so interpolation is exact inside it
    dense, dense_mask = ground_truth_flow(folded[::-1], flat[::-1], heights, cloth.workspace, cloth_mask=cloth.cloth_mask(heights))
    inside = dense_mask.copy()
    inside[:, 95:] = False   # leave the crease's triangles (they span both layers: nearest there)
    inside[:, :40] = False   # and the border beyond the outermost particles (nearest there too)
    inside[:40] = inside[161:] = False
    v, u = np.nonzero(inside)
    np.testing.assert_allclose(dense[v, u, 0], 2.0 * (100 - u), atol=1e-3)
    np.testing.assert_allclose(dense[v, u, 1], 0.0, atol=1e-3)


def test_a_higher_surface_hides_a_particle_only_beyond_the_tolerance(cloth):
    particle = cloth.grid_particles(n=1)  # one particle on pixel (100, 100), z = 4 mm
    heights = np.zeros((200, 200))
    for surface, seen in [(0.004 + 0.0049, True), (0.004 + 0.0051, False)]:
        heights[100, 100] = surface
        visible, uv = visible_particles(particle, heights, cloth.workspace, 0.005)
        assert visible[0] == seen
        np.testing.assert_allclose(uv[0], [100, 100], atol=1e-9)


def test_particles_outside_the_image_are_dropped(cloth):
    before = cloth.grid_particles(n=3)
    before[0, :2] = [0.26, 0.0]   # beyond the ROI's +x edge (0.25 m)
    before[1, :2] = [0.0, -0.3]
    after = before + [0.01, 0.0, 0.0]
    flow, mask = ground_truth_flow(before, after, np.zeros((200, 200)), cloth.workspace)
    assert mask.sum() == 7
    # the flow of a visible particle may point outside the image: it is kept
    far = before.copy()
    far[2:, 0] += 1.0
    flow, mask = ground_truth_flow(before, far, np.zeros((200, 200)), cloth.workspace)
    np.testing.assert_allclose(flow[mask][:, 0].max(), 400.0, atol=1e-3)


def test_bad_inputs_name_the_argument(cloth):
    before = cloth.grid_particles(n=3)
    heights = np.zeros((200, 200))
    with pytest.raises(FlowInputError, match="particles_after"):
        ground_truth_flow(before, before[:5], heights, cloth.workspace)
    nan = before.copy()
    nan[4, 2] = np.nan
    with pytest.raises(FlowInputError, match=r"particles_before holds NaN.*\[4, 2\]"):
        ground_truth_flow(nan, before, heights, cloth.workspace)
    with pytest.raises(FlowInputError, match="height_map_before must have shape 200x200"):
        ground_truth_flow(before, before, heights[:100], cloth.workspace)
    with pytest.raises(FlowInputError, match="occlusion_tol"):
        ground_truth_flow(before, before, heights, cloth.workspace, occlusion_tol=0.0)


def test_dense_flow_is_not_blended_across_a_flap_edge(cloth):
    # fold columns 19..24 over the crease at column 18: the flap's edge (column 24) lands on column 12
    # (u = 100) of the layer below, next to column 11 (u = 95), which stays where it is
    flat = cloth.grid_particles()
    column = np.tile(np.arange(25), 25)
    folded = flat.copy()
    flap = column > 18
    folded[flap, 0] = 2 * flat[18, 0] - flat[flap, 0]
    folded[flap, 2] += 2 * cloth.radius
    heights = cloth.height_map(folded)
    flow, mask = ground_truth_flow(folded, flat, heights, cloth.workspace, cloth_mask=cloth.cloth_mask(heights))
    # unfolding moves the flap's edge by +60 px; between u = 95 and u = 100 each pixel takes the
    # nearer layer's flow, not a blend of 0 and 60
    np.testing.assert_allclose(flow[50:151, 95:98, 0], 0.0, atol=1e-4)
    np.testing.assert_allclose(flow[50:151, 98:101, 0], 60.0, atol=1e-4)
    assert mask[50:151, 95:101].all()

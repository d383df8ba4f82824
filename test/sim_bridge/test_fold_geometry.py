import numpy as np
import pytest

from sim_bridge.fold_geometry import FoldGeometryError, ideal_mirrored_fold, pass_through_fraction

R = 0.004       # particle radius
LAYER = 2 * R


def test_fold_along_x_mirrors_the_pick_side_only():
    flat = np.array([[0.0, 0.0, R], [0.5, 0.2, R], [1.0, 0.0, R], [3.0, 0.0, R]])
    folded = ideal_mirrored_fold(flat, pick_xy=(0.0, 0.0), place_xy=(2.0, 0.0), layer_height=LAYER)
    # the fold line is x = 1: the pick lands on the place, x = 0.5 on x = 1.5, one layer up
    np.testing.assert_allclose(folded[0], [2.0, 0.0, R + LAYER])
    np.testing.assert_allclose(folded[1], [1.5, 0.2, R + LAYER])
    # on the fold line and beyond it nothing moves
    np.testing.assert_array_equal(folded[2:], flat[2:])


def test_diagonal_fold_reflects_across_the_anti_diagonal():
    flat = np.array([[0.0, 0.0, R], [0.2, 0.0, R], [0.0, 1.0, R], [1.0, 1.0, R]])
    folded = ideal_mirrored_fold(flat, pick_xy=(0.0, 0.0), place_xy=(1.0, 1.0), layer_height=LAYER)
    np.testing.assert_allclose(folded[0], [1.0, 1.0, R + LAYER])
    np.testing.assert_allclose(folded[1], [1.0, 0.8, R + LAYER])   # reflected across x + y = 1
    np.testing.assert_array_equal(folded[2:], flat[2:])             # (0, 1) lies on the fold line


def test_fold_rejects_bad_input():
    flat = np.zeros((3, 3))
    with pytest.raises(FoldGeometryError, match="coincide"):
        ideal_mirrored_fold(flat, (0.1, 0.1), (0.1, 0.1), LAYER)
    with pytest.raises(FoldGeometryError, match="pick_xy"):
        ideal_mirrored_fold(flat, (np.nan, 0.0), (0.1, 0.1), LAYER)
    with pytest.raises(FoldGeometryError, match=r"\(N, 3\)"):
        ideal_mirrored_fold(np.zeros((3, 2)), (0.0, 0.0), (0.1, 0.1), LAYER)


# a particle that stays on the table at the origin, and one that a fold carries over to it
UNDER = [0.0, 0.0, R]
START = [0.1, 0.0, R]


def test_a_moved_particle_on_top_of_the_lower_layer_did_not_pass_through():
    before = np.array([UNDER, START])
    after = np.array([UNDER, [0.002, 0.0, R + LAYER]])
    assert pass_through_fraction(before, after, LAYER) == 0.0


def test_a_moved_particle_level_with_or_below_the_lower_layer_passed_through():
    before = np.array([UNDER, START])
    for z in (R + 0.1 * LAYER, R - 0.1 * LAYER):
        assert pass_through_fraction(before, np.array([UNDER, [0.002, 0.0, z]]), LAYER) == 1.0
    # half a layer up, as at the bend of a crease, it lies on the lower layer's side, not through it
    assert pass_through_fraction(before, np.array([UNDER, [0.005, 0.0, R + 0.5 * LAYER]]), LAYER) == 0.0


def test_fraction_counts_only_moved_particles_over_cloth():
    before = np.array([UNDER, START, [0.2, 0.0, R], [0.3, 0.0, R]])
    after = np.array([UNDER,
                      [0.0, 0.001, R],             # moved onto the origin but level with it: through
                      [0.001, 0.0, R + LAYER],     # moved onto the origin, on top: fine
                      [0.6, 0.0, R]])              # moved onto bare table: nothing to pass through
    assert pass_through_fraction(before, after, LAYER) == pytest.approx(1 / 3)
    # a small jiggle below the moved threshold is not a moved particle
    jiggled = before + np.array([0.0, 0.005, 0.0])
    assert pass_through_fraction(before, jiggled, LAYER) == 0.0


def test_pass_through_rejects_mismatched_shapes_and_nan():
    with pytest.raises(FoldGeometryError, match="same shape"):
        pass_through_fraction(np.zeros((2, 3)), np.zeros((3, 3)), LAYER)
    with pytest.raises(FoldGeometryError, match="after"):
        pass_through_fraction(np.zeros((2, 3)), np.full((2, 3), np.nan), LAYER)
    with pytest.raises(FoldGeometryError, match="layer_height"):
        pass_through_fraction(np.zeros((2, 3)), np.zeros((2, 3)), 0.0)

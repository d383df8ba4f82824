import numpy as np
import pytest

from defnet_core.metrics import MetricInputError, mask_iou, mean_particle_distance_mm


def test_particle_error_of_3_4_5_triangles_is_5_mm():
    goal = np.array([[0.0, 0.0, 0.0], [0.1, 0.2, 0.0], [-0.1, 0.05, 0.01]])
    # each particle displaced by a 3-4-5 triangle (mm) in a different plane
    displacement_mm = np.array([[3.0, 4.0, 0.0], [0.0, -3.0, 4.0], [-4.0, 0.0, -3.0]])
    achieved = goal + displacement_mm / 1000.0
    assert mean_particle_distance_mm(achieved, goal) == pytest.approx(5.0, abs=1e-9)
    assert mean_particle_distance_mm(goal, achieved) == pytest.approx(5.0, abs=1e-9)


def test_particle_error_is_a_mean_not_a_max():
    goal = np.zeros((4, 3))
    achieved = goal.copy()
    achieved[0] = [0.012, 0.0, 0.0]  # one particle 12 mm off, three exact
    assert mean_particle_distance_mm(achieved, goal) == pytest.approx(3.0)
    assert mean_particle_distance_mm(goal, goal) == 0.0


def test_particle_error_bad_inputs_name_the_value():
    good = np.zeros((3, 3))
    with pytest.raises(MetricInputError, match=r"achieved must be an \(N, 3\).*\(3, 2\)"):
        mean_particle_distance_mm(np.zeros((3, 2)), good)
    with pytest.raises(MetricInputError, match=r"goal .*shape \(0, 3\)"):
        mean_particle_distance_mm(good, np.zeros((0, 3)))
    with pytest.raises(MetricInputError, match=r"same particles.*\(3, 3\) and \(4, 3\)"):
        mean_particle_distance_mm(good, np.zeros((4, 3)))
    bad = good.copy()
    bad[2, 1] = np.nan
    with pytest.raises(MetricInputError, match=r"goal has non-finite positions at particle\(s\) \[2\]"):
        mean_particle_distance_mm(good, bad)


def test_iou_of_hand_drawn_masks():
    a = np.zeros((6, 6), bool)
    b = np.zeros((6, 6), bool)
    a[0:2, 0:3] = True   # 6 pixels
    b[1:3, 0:3] = True   # 6 pixels, 3 shared with a
    assert mask_iou(a, b) == pytest.approx(3 / 9)
    assert mask_iou(a, a) == 1.0
    c = np.zeros((6, 6), bool)
    c[4:6, 4:6] = True
    assert mask_iou(a, c) == 0.0


def test_iou_takes_mono8_masks_like_bool_ones():
    a = np.zeros((4, 4), np.uint8)
    b = np.zeros((4, 4), np.uint8)
    a[:2, :] = 255   # 8 pixels
    b[:, :1] = 255   # 4 pixels, 2 shared
    assert mask_iou(a, b) == pytest.approx(2 / 10)
    assert mask_iou(a, b == 255) == pytest.approx(2 / 10)


def test_iou_of_two_empty_masks_is_one_and_of_empty_vs_cloth_zero():
    empty = np.zeros((5, 5), bool)
    cloth = empty.copy()
    cloth[2, 2] = True
    assert mask_iou(empty, empty) == 1.0
    assert mask_iou(empty, cloth) == 0.0


def test_iou_bad_inputs_name_the_value():
    with pytest.raises(MetricInputError, match=r"same shape.*\(4, 4\) and \(4, 5\)"):
        mask_iou(np.zeros((4, 4), bool), np.zeros((4, 5), bool))
    with pytest.raises(MetricInputError, match=r"mask_b must be bool or uint8 0/255.*\[0, 1\]"):
        mask_iou(np.zeros((2, 2), np.uint8), np.array([[0, 1], [1, 0]], np.uint8))
    with pytest.raises(MetricInputError, match=r"mask_a must be a 2-D mask.*\(2, 2, 3\)"):
        mask_iou(np.zeros((2, 2, 3), bool), np.zeros((2, 2), bool))
    with pytest.raises(MetricInputError, match="float64"):
        mask_iou(np.zeros((2, 2)), np.zeros((2, 2), bool))

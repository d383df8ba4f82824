import cv2
import numpy as np
import pytest

from defnet_core.config import ConfigError
from defnet_core.data.augment import (AugmentConfig, FlowSample, apply_transform, augment, compose, mirror_transform,
                                     rigid_transform, sample_transform)

SIZE = 200


def translation_sample(shift=(6.0, -4.0)):
    """A smooth texture on a central square, the same texture moved by ``shift``, and its flow."""
    rng = np.random.default_rng(1)
    texture = cv2.GaussianBlur(rng.uniform(0, 1, (SIZE, SIZE)).astype(np.float32), (0, 0), 4)
    first = np.zeros((SIZE, SIZE), np.float32)
    first[50:150, 50:150] = texture[50:150, 50:150]
    move = np.float64([[1, 0, shift[0]], [0, 1, shift[1]]])
    second = cv2.warpAffine(first, move, (SIZE, SIZE), flags=cv2.INTER_LINEAR)
    mask = np.zeros((SIZE, SIZE), bool)
    mask[50:150, 50:150] = True
    flow = np.zeros((SIZE, SIZE, 2), np.float32)
    flow[mask] = shift
    return FlowSample(images=[first, second], flow=flow, mask=mask)


def test_quarter_turn_by_hand():
    sample = translation_sample(shift=(8.0, 3.0))
    turned = apply_transform(rigid_transform(90.0, (0.0, 0.0), SIZE), sample)
    # 90 deg counter-clockwise as displayed (v down): right (+u) becomes up (-v), down (+v) right
    np.testing.assert_allclose(turned.flow[turned.mask], np.tile([3.0, -8.0], (turned.mask.sum(), 1)), atol=1e-5)
    assert turned.mask.sum() == sample.mask.sum()
    # p' = L (p - c) + c with c = (99.5, 99.5): pixel (u=149, v=50) -> (u=50, v=50), (u=50, v=50) -> (50, 149)
    assert sample.mask[50, 149] and turned.mask[50, 50] and turned.mask[149, 50]
    assert not turned.mask[49, 50] and not turned.mask[50, 150]
    np.testing.assert_allclose(turned.images[0][50, 50], sample.images[0][50, 149], atol=1e-5)


def test_mirror_by_hand():
    sample = translation_sample(shift=(8.0, 3.0))
    mirrored = apply_transform(mirror_transform(SIZE), sample)
    # u' = 199 - u: a move right (+u) becomes a move left, down (+v) stays down
    np.testing.assert_allclose(mirrored.flow[mirrored.mask], np.tile([-8.0, 3.0], (mirrored.mask.sum(), 1)))
    # the square's columns 50-149 map onto 149-50: the same columns; a pixel's value moves across
    np.testing.assert_array_equal(mirrored.mask, sample.mask)
    np.testing.assert_allclose(mirrored.images[0][60, 199 - 70], sample.images[0][60, 70], atol=1e-6)
    # a quarter turn after the mirror: (8, 3) -> (-8, 3) -> (3, 8)
    turned = apply_transform(compose(rigid_transform(90.0, (0.0, 0.0), SIZE), mirror_transform(SIZE)), sample)
    np.testing.assert_allclose(turned.flow[turned.mask], np.tile([3.0, 8.0], (turned.mask.sum(), 1)), atol=1e-5)


def test_warping_by_the_augmented_flow_matches_the_augmented_images():
    sample = translation_sample()
    # 15 deg, more than training draws, so that forgetting to turn the vectors shows clearly
    moved = apply_transform(rigid_transform(15.0, (3.0, -2.0), SIZE), sample)
    first, second = moved.images

    def warp_error(flow):
        # first'(p) should equal second'(p + f'(p)): the texture at p moved to p + f'
        grid_v, grid_u = np.mgrid[0:SIZE, 0:SIZE].astype(np.float32)
        back = cv2.remap(second, grid_u + flow[..., 0], grid_v + flow[..., 1], cv2.INTER_LINEAR)
        interior = cv2.erode(moved.mask.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool)
        return np.abs(back - first)[interior].mean()

    matching = warp_error(moved.flow)
    # the positions moved but the vectors left as they were
    unrotated = (moved.flow @ np.linalg.inv(rigid_transform(15.0, (0, 0), SIZE)[:, :2]).T).astype(np.float32)
    assert matching < 0.1 * warp_error(unrotated)
    assert matching < 2e-3 * first.max()


def test_labelled_points_move_with_the_images():
    image = np.zeros((SIZE, SIZE), np.float32)
    image[30, 160] = 1.0  # a peak at (u=160, v=30)
    sample = FlowSample(images=[image], flow=np.zeros((SIZE, SIZE, 2), np.float32),
                        mask=np.ones((SIZE, SIZE), bool), points=np.array([[160.0, 30.0]]))
    moved = apply_transform(rigid_transform(-4.0, (2.5, -3.0), SIZE), sample)
    v, u = np.unravel_index(np.argmax(moved.images[0]), moved.images[0].shape)
    np.testing.assert_allclose(moved.points[0], [u, v], atol=0.75)


def test_sampling_is_seeded_bounded_and_skips_with_probability_one_minus_p():
    config = AugmentConfig()
    first = [sample_transform(np.random.default_rng(7), config, SIZE) for _ in range(2)]
    np.testing.assert_array_equal(first[0], first[1])

    rng = np.random.default_rng(3)
    drawn = [sample_transform(rng, config, SIZE) for _ in range(1000)]
    applied = [m for m in drawn if m is not None]
    assert 870 <= len(applied) <= 930
    angles = np.degrees([np.arctan2(-m[1, 0], m[0, 0]) for m in applied])
    assert np.abs(angles).max() <= 5.0 and np.abs(angles).max() > 4.9
    centre = np.array([99.5, 99.5])
    shifts = np.array([m[:, :2] @ centre + m[:, 2] - centre for m in applied])  # where the centre goes
    assert np.abs(shifts).max() <= 5.0 and np.abs(shifts).max() > 4.9

    sample = translation_sample()
    assert augment(sample, np.random.default_rng(0), AugmentConfig(probability=0.0)) is sample


def test_dihedral_sampling_draws_every_quarter_turn_and_mirror():
    rng = np.random.default_rng(5)
    linear = [m[:, :2] for m in (sample_transform(rng, AugmentConfig(probability=1.0, dihedral=True), SIZE)
                                 for _ in range(400))]
    # each is one of D4's 8 maps turned by at most 5 deg: round it to the element
    elements = {tuple(np.rint(m).astype(int).ravel()) for m in linear}
    assert len(elements) == 8
    assert sum(np.linalg.det(m) < 0 for m in linear) in range(160, 241)  # mirrored about half the time
    # without it, every map stays within 5 deg of the identity and keeps handedness
    plain = [sample_transform(rng, AugmentConfig(probability=1.0), SIZE)[:, :2] for _ in range(100)]
    assert all(np.linalg.det(m) > 0 and m[0, 0] > 0.99 for m in plain)


def test_bad_config_names_the_field():
    with pytest.raises(ConfigError, match="probability"):
        AugmentConfig(probability=1.5)
    with pytest.raises(ConfigError, match="max_rotation_deg"):
        AugmentConfig(max_rotation_deg=-1.0)
    with pytest.raises(ConfigError, match="max_shift_px"):
        AugmentConfig(max_shift_px=float("nan"))
    with pytest.raises(ConfigError, match="dihedral must be a bool, got 'yes'"):
        AugmentConfig(dihedral="yes")

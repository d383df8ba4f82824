import numpy as np
import pytest
import torch

from defnet_core.config import ConfigError
from defnet_core.models.picknet import (PickNet, PickNetConfig, pick_and_place_from_flow, pick_from_logits,
                                        pick_heatmap_target, pick_loss)


def test_shapes_at_tiny_width_and_default_size():
    tiny = PickNetConfig(image_size=100, grid_size=20, channels=4)
    assert PickNet(tiny)(torch.zeros(3, 2, 100, 100)).shape == (3, 1, 20, 20)
    assert PickNet(PickNetConfig(channels=4))(torch.zeros(1, 2, 200, 200)).shape == (1, 1, 20, 20)
    with pytest.raises(ValueError, match=r"\(B, 2, 100, 100\)"):
        PickNet(tiny)(torch.zeros(1, 2, 200, 200))
    with pytest.raises(ConfigError, match="too small"):
        PickNetConfig(image_size=60, grid_size=20)
    with pytest.raises(ConfigError, match="grid_size"):
        PickNetConfig(grid_size=30)


def test_gaussian_target_peaks_at_the_pick_cell():
    config = PickNetConfig()  # 200 px, 20x20 grid: 10 px cells
    target = pick_heatmap_target(torch.tensor([[57.0, 123.0]]), config)  # u 57 -> column 5, v 123 -> row 12
    assert target.shape == (1, 1, 20, 20)
    row, col = divmod(int(target.flatten().argmax()), 20)
    assert (row, col) == (12, 5)
    assert float(target[0, 0, 12, 5]) == 1.0
    # sigma 2 cells: one cell away exp(-1/8), two cells diagonally exp(-8/8)
    assert float(target[0, 0, 12, 6]) == pytest.approx(np.exp(-1 / 8))
    assert float(target[0, 0, 14, 7]) == pytest.approx(np.exp(-1.0))
    # and the pick read back from a map shaped like the target is that cell's centre pixel
    np.testing.assert_allclose(pick_from_logits(target, config).numpy(), [[54.5, 124.5]])


def test_tiny_picknet_learns_a_pick():
    # full size: the valid convolutions leave a 30x30 map at 200 px (only 4x4 at 100 px)
    config = PickNetConfig(channels=8)
    net = PickNet(config)
    flow = torch.zeros(1, 2, 200, 200)
    flow[0, :, 120:160, 20:60] = 15.0
    pick = torch.tensor([[44.0, 142.0]])  # cell (row 14, column 4), centre (44.5, 144.5)
    optimiser = torch.optim.Adam(net.parameters(), lr=3e-3)
    for _ in range(150):
        loss = pick_loss(net(flow), pick, config)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    predicted = pick_from_logits(net(flow).detach(), config)[0]
    assert torch.dist(predicted, torch.tensor([44.5, 144.5])) <= 10.0  # that cell or a neighbour


def _translation_field(size=200, shift=(30.0, -20.0)):
    mask = np.zeros((size, size), bool)
    mask[80:120, 60:140] = True  # rows (v) 80-119, columns (u) 60-139
    flow = np.zeros((2, size, size))
    flow[0][mask], flow[1][mask] = shift
    return flow, mask


def _logits_at(row, col, grid=20):
    logits = np.full((grid, grid), -5.0)
    logits[row, col] = 5.0
    return logits


def test_pick_and_place_on_a_known_translation():
    flow, mask = _translation_field()
    result = pick_and_place_from_flow(flow, _logits_at(row=9, col=10), mask, min_action_px=10.0)
    # cell (9, 10) centre is pixel (104.5, 94.5) -> a cloth pixel next to it
    assert mask[result.pick_uv[1], result.pick_uv[0]]
    assert np.linalg.norm(result.pick_uv - [104.5, 94.5]) <= 1.0
    np.testing.assert_allclose(result.place_uv - result.pick_uv, [30.0, -20.0])
    assert result.length_px == pytest.approx(np.hypot(30, 20)) and not result.too_short


def test_pick_snaps_to_cloth_and_place_uses_nearest_nonzero_flow_and_is_clipped():
    flow, mask = _translation_field(shift=(-90.0, 0.0))
    flow[:, 80:120, 60:70] = 0.0  # the left strip of the cloth does not move
    result = pick_and_place_from_flow(flow, _logits_at(row=10, col=0), mask, min_action_px=10.0)
    # cell (10, 0) centre (4.5, 104.5) is off the cloth: snapped to the nearest cloth pixel (60, 104)
    np.testing.assert_array_equal(result.pick_uv, [60, 104])
    # no flow there: the nearest moving pixel is (70, 104), flow (-90, 0); 60 - 90 < 0 is clipped to 0
    np.testing.assert_allclose(result.place_uv, [0.0, 104.0])


def test_place_radius_reads_the_largest_flow_near_the_pick():
    flow, mask = _translation_field(shift=(30.0, 0.0))
    pick = pick_and_place_from_flow(flow, _logits_at(row=9, col=10), mask, min_action_px=10.0).pick_uv
    u, v = pick
    flow[:, v, u + 3] = [40.0, 0.0]  # 3 px from the pick: a corner's longer flow
    flow[:, v, u + 6] = [90.0, 0.0]  # 6 px away
    at_pick = pick_and_place_from_flow(flow, _logits_at(9, 10), mask, min_action_px=10.0)
    within_4 = pick_and_place_from_flow(flow, _logits_at(9, 10), mask, min_action_px=10.0, place_radius_px=4.0)
    within_6 = pick_and_place_from_flow(flow, _logits_at(9, 10), mask, min_action_px=10.0, place_radius_px=6.0)
    np.testing.assert_array_equal(within_4.pick_uv, pick)
    np.testing.assert_allclose([at_pick.length_px, within_4.length_px, within_6.length_px], [30.0, 40.0, 90.0])
    np.testing.assert_allclose(within_4.place_uv, pick + [40.0, 0.0])
    with pytest.raises(ValueError, match="place_radius_px must be finite and >= 0, got -1"):
        pick_and_place_from_flow(flow, _logits_at(9, 10), mask, min_action_px=10.0, place_radius_px=-1)


def test_place_gain_scales_the_flow_read_at_the_pick():
    flow, mask = _translation_field(shift=(30.0, -20.0))
    plain = pick_and_place_from_flow(flow, _logits_at(9, 10), mask, min_action_px=10.0)
    scaled = pick_and_place_from_flow(flow, _logits_at(9, 10), mask, min_action_px=10.0, place_gain=1.1)
    np.testing.assert_array_equal(scaled.pick_uv, plain.pick_uv)
    np.testing.assert_allclose(scaled.place_uv - scaled.pick_uv, [33.0, -22.0])  # 1.1 x (30, -20)
    assert scaled.length_px == pytest.approx(1.1 * np.hypot(30, 20))
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="place_gain must be finite and > 0"):
            pick_and_place_from_flow(flow, _logits_at(9, 10), mask, min_action_px=10.0, place_gain=bad)


def test_short_actions_are_reported_and_bad_input_refused():
    flow, mask = _translation_field(shift=(3.0, 4.0))
    assert pick_and_place_from_flow(flow, _logits_at(9, 10), mask, min_action_px=10.0).too_short
    assert not pick_and_place_from_flow(flow, _logits_at(9, 10), mask, min_action_px=4.0).too_short
    still = pick_and_place_from_flow(np.zeros_like(flow), _logits_at(9, 10), mask, min_action_px=1.0)
    assert still.too_short and still.length_px == 0.0
    with pytest.raises(ValueError, match="empty"):
        pick_and_place_from_flow(flow, _logits_at(9, 10), np.zeros_like(mask), min_action_px=10.0)
    with pytest.raises(ValueError, match="NaN"):
        pick_and_place_from_flow(flow * np.nan, _logits_at(9, 10), mask, min_action_px=10.0)
    with pytest.raises(ValueError, match="flow"):
        pick_and_place_from_flow(flow[:, :100], _logits_at(9, 10), mask, min_action_px=10.0)


def test_logits_of_the_wrong_grid_are_refused():
    flow, mask = _translation_field()
    with pytest.raises(ValueError, match=r"logits \(10, 10\)"):
        pick_and_place_from_flow(flow, np.zeros((10, 10)), mask, min_action_px=10.0, config=PickNetConfig())


def test_the_pick_is_the_probability_centroid_around_the_peak():
    config = PickNetConfig()  # 10 px cells, peak window +-2 cells
    logits = torch.full((3, 1, 20, 20), -50.0)  # sigmoid(-50): nothing
    logits[0, 0, 12, 5] = logits[0, 0, 12, 6] = 0.0  # two equal cells: halfway, u = (5.5 + 0.5) * 10 - 0.5
    logits[1, 0, 12, 5], logits[1, 0, 13, 5] = 0.0, np.log(1 / 3)  # weights 1/2 and 1/4 (sigmoid 1/2 and 1/4)
    logits[2, 0, 0, 0] = 5.0  # the corner cell: the window's cells beyond the border weigh nothing
    picks = pick_from_logits(logits, config).numpy()
    np.testing.assert_allclose(picks[0], [59.5, 124.5], atol=1e-4)
    np.testing.assert_allclose(picks[1], [54.5, (12 + 1 / 3 + 0.5) * 10 - 0.5], atol=1e-4)  # v: 12 + (1/4) / (3/4)
    np.testing.assert_allclose(picks[2], [4.5, 4.5], atol=1e-4)
    # a window of 0 cells reads the argmax cell's centre (the first of two equal cells)
    np.testing.assert_allclose(pick_from_logits(logits, PickNetConfig(peak_window_cells=0)).numpy()[:2],
                               [[54.5, 124.5], [54.5, 124.5]])
    # cells beyond the window do not pull the pick
    logits[0, 0, 12, 9] = 0.0
    np.testing.assert_allclose(pick_from_logits(logits, config).numpy()[0], [59.5, 124.5], atol=1e-4)


def test_a_peak_window_of_the_grid_or_more_is_refused():
    with pytest.raises(ValueError, match=r"peak_window_cells must be an int in \[0, grid_size 20\), got 20"):
        PickNetConfig(peak_window_cells=20)
